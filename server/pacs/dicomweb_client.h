// A DICOMweb client over libcurl: QIDO-RS to list a study's series, WADO-RS to retrieve a
// series' instances into a directory.
//
// Errors carry the URL (user and password removed) and the cause: Unavailable when the
// server cannot be reached or answers 5xx, DeadlineExceeded on a timeout, NotFound for 404,
// Unauthenticated / PermissionDenied for 401 / 403, DataLoss for a body that does not parse,
// ResourceExhausted beyond `max_response_bytes`, Cancelled when `cancelled` says so.
#ifndef VOXCAST_SERVER_PACS_DICOMWEB_CLIENT_H_
#define VOXCAST_SERVER_PACS_DICOMWEB_CLIENT_H_

#include <chrono>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "server/pacs/pacs_types.h"

namespace voxcast {

struct DicomWebOptions {
  std::chrono::milliseconds connect_timeout{10000};
  // A transfer that moves no byte for this long fails (a retrieve of a big series may take
  // long overall, so there is no limit on the whole transfer besides `total_timeout`).
  std::chrono::milliseconds stall_timeout{60000};
  std::chrono::milliseconds total_timeout{30 * 60 * 1000};
  // One response is held in memory whole (the multipart body of a series).
  uint64_t max_response_bytes = uint64_t{4} << 30;
  // Polled during transfers; true aborts them with Cancelled.
  std::function<bool()> cancelled;
};

// "http://user:secret@host/x" -> "http://host/x": what messages show.
std::string RedactUrl(const std::string& url);

class DicomWebClient {
 public:
  // `base_url` is the DICOMweb root (e.g. "http://127.0.0.1:8042/dicom-web"); user
  // information in it ("http://user:password@host/...") is sent as HTTP basic auth.
  explicit DicomWebClient(std::string base_url, DicomWebOptions options = {});

  // QIDO-RS GET {base}/studies/{study_uid}/series (Accept: application/dicom+json). An
  // empty list when the server knows no series of that study.
  absl::StatusOr<std::vector<PacsSeries>> ListSeries(const std::string& study_uid) const;

  // WADO-RS GET {base}/studies/{study_uid}/series/{series_uid} (Accept: multipart/related;
  // type="application/dicom"), each part written to `dir` as instance-NNNNN.dcm. Returns
  // the number of files written; DataLoss when the response holds no DICOM part.
  absl::StatusOr<int> RetrieveSeries(const std::string& study_uid, const std::string& series_uid,
                                     const std::string& dir) const;

 private:
  std::string base_url_;
  DicomWebOptions options_;
};

}  // namespace voxcast

#endif  // VOXCAST_SERVER_PACS_DICOMWEB_CLIENT_H_
