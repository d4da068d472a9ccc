// Ingest from a PACS: the URL says how to reach it, the study UID what to fetch.
//
//   http://host:8042/dicom-web        DICOMweb: QIDO-RS lists the series, WADO-RS retrieves one
//   https://user:pw@host/dicom-web    (the same over TLS, with HTTP basic auth)
//   dicom://ORTHANC@host:4242         DIMSE: C-FIND lists the series, C-GET retrieves one;
//                                     our calling AE title is VOXCAST
//
// The series is listed first, so a study of several series is refused (InvalidArgument,
// listing them) before anything is retrieved unless `series_uid` picks one. The retrieved
// files are then read by the project's DICOM loader, exactly as a folder of them would be.
#ifndef VOXCAST_SERVER_PACS_PACS_H_
#define VOXCAST_SERVER_PACS_PACS_H_

#include <functional>
#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "common/volume/read_policy.h"
#include "common/volume/study.h"

namespace voxcast {

struct PacsEndpoint {
  enum class Protocol { kDicomWeb, kDimse };
  Protocol protocol = Protocol::kDicomWeb;
  std::string base_url;    // DICOMweb: the URL as given, trailing '/' removed
  std::string called_aet;  // DIMSE: the PACS's AE title
  std::string host;        // DIMSE (IPv6 without brackets)
  int port = 104;          // DIMSE
  std::string shown;       // the URL without user information, for messages
};

// InvalidArgument, quoting the URL (without its password), for an unknown scheme, an empty
// host, a bad port, a missing or over-long (> 16) AE title, or a DIMSE URL with a path.
absl::StatusOr<PacsEndpoint> ParsePacsUrl(absl::string_view url);

struct PacsRequest {
  std::string url;         // as ParsePacsUrl takes it
  std::string study_uid;   // StudyInstanceUID
  std::string series_uid;  // which series, when the study holds several; "" for its only one
};

struct PacsOptions {
  // Polled while DICOMweb transfers run (DIMSE retrieves are bounded by their timeouts).
  std::function<bool()> cancelled;
  // What the loader may read and allocate (its roots: the retrieved files' directory).
  ReadPolicy policy;
};

// Retrieves the chosen series of `request.study_uid` into `dir` (an existing, empty
// directory the caller removes) and loads it. NotFound when the PACS knows no such study or
// series; the transports' errors otherwise (dicomweb_client.h, dimse_client.h); the
// loader's errors, prefixed with the series, for files it cannot read.
absl::StatusOr<Study> IngestFromPacs(const PacsRequest& request, const std::string& dir,
                                     const PacsOptions& options = {});

}  // namespace voxcast

#endif  // VOXCAST_SERVER_PACS_PACS_H_
