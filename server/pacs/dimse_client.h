// A DIMSE client over DCMTK's DcmSCU: C-FIND to list a study's series and C-GET to retrieve
// them, Study Root information model. C-GET brings the instances back on the same
// association (we act as storage SCP on it), so no port of ours has to be reachable from
// the PACS, as C-MOVE would need.
//
// Errors: Unavailable when the peer cannot be reached or drops the association,
// PermissionDenied when it rejects the association (an AE title it does not know),
// FailedPrecondition when it accepts none of the presentation contexts (no C-GET),
// DeadlineExceeded when it stops answering, Internal/DataLoss for failed sub-operations.
#ifndef VOXCAST_SERVER_PACS_DIMSE_CLIENT_H_
#define VOXCAST_SERVER_PACS_DIMSE_CLIENT_H_

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "server/pacs/pacs_types.h"

namespace voxcast {

struct DimseOptions {
  std::string calling_aet = "VOXCAST";  // our AE title; the PACS must know it for C-GET
  int connect_timeout_s = 10;
  int acse_timeout_s = 30;              // association negotiation and release
  int dimse_timeout_s = 60;             // between two messages of a find or a retrieve
};

class DimseClient {
 public:
  DimseClient(std::string host, int port, std::string called_aet, DimseOptions options = {});

  // C-FIND at SERIES level for `study_uid`: SeriesInstanceUID, Modality, SeriesDescription,
  // NumberOfSeriesRelatedInstances. Empty when the PACS knows no series of that study.
  absl::StatusOr<std::vector<PacsSeries>> FindSeries(const std::string& study_uid) const;

  // C-GET of one series (or of the whole study when `series_uid` is empty) into `dir`.
  // Storage SOP classes are offered in SCP role with uncompressed transfer syntaxes, so the
  // PACS sends (or transcodes to) explicit or implicit little endian. Returns the number of
  // instances received.
  absl::StatusOr<int> GetSeries(const std::string& study_uid, const std::string& series_uid,
                                const std::string& dir) const;

 private:
  std::string host_;
  int port_;
  std::string called_aet_;
  DimseOptions options_;
};

}  // namespace voxcast

#endif  // VOXCAST_SERVER_PACS_DIMSE_CLIENT_H_
