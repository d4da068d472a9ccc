// What the PACS clients (DICOMweb, DIMSE) report about a study, and the checks both apply
// to the UIDs they put into requests.
#ifndef VOXCAST_SERVER_PACS_PACS_TYPES_H_
#define VOXCAST_SERVER_PACS_PACS_TYPES_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/string_view.h"

namespace voxcast {

// One series of a study as a PACS lists it (QIDO-RS or C-FIND at SERIES level).
struct PacsSeries {
  std::string series_uid;   // SeriesInstanceUID (0020,000E)
  std::string modality;     // Modality (0008,0060); "" when not returned
  std::string description;  // SeriesDescription (0008,103E); "" when not returned
  int64_t instances = -1;   // NumberOfSeriesRelatedInstances (0020,1209); -1 when not returned
};

// "1.2.3 (MR, 45 instances, 'EPI')" for each, joined by "; ": what an error lists.
std::string DescribeSeries(const std::vector<PacsSeries>& series);

// InvalidArgument, naming `what`, unless `uid` is a DICOM UID: 1 to 64 characters of digits
// and dots. A UID goes into a URL path or a query dataset, so nothing else may pass.
absl::Status CheckDicomUid(absl::string_view uid, absl::string_view what);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_PACS_PACS_TYPES_H_
