// QIDO-RS responses (DICOM PS3.18 §10.6, the DICOM JSON model of PS3.18 Annex F): the
// series of a study as `GET {base}/studies/{StudyUID}/series` lists them.
#ifndef VOXCAST_SERVER_PACS_QIDO_H_
#define VOXCAST_SERVER_PACS_QIDO_H_

#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "server/pacs/pacs_types.h"

namespace voxcast {

// The series in a QIDO-RS series response: a JSON array of datasets keyed by tag
// ("0020000E": {"vr": "UI", "Value": ["1.2..."]}). An empty body (HTTP 204) is no series.
// DataLoss, naming the entry, for text that is not such an array or an entry without a
// valid SeriesInstanceUID. IS values may come as numbers or strings (servers differ).
absl::StatusOr<std::vector<PacsSeries>> ParseQidoSeries(absl::string_view json);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_PACS_QIDO_H_
