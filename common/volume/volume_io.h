// One entry point for every input voxcast reads: a DICOM folder or file list, NIfTI-1/2,
// NRRD, MetaImage. The format is told by content where it can be (DICM preamble, NRRD
// magic, NIfTI header), else by extension.
#ifndef VOXCAST_COMMON_VOLUME_VOLUME_IO_H_
#define VOXCAST_COMMON_VOLUME_VOLUME_IO_H_

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/volume/dicom.h"
#include "common/volume/study.h"

namespace voxcast {

struct LoadOptions {
  DicomReadOptions dicom;  // its `policy` is replaced by `policy` below
  // What may be opened and allocated (common/volume/read_policy.h): the server confines
  // reads to its ingest roots or an upload's folder; the offline tools leave it open.
  ReadPolicy policy;
};

// `paths` is one folder, one file, or several DICOM files of one series. Under a confined
// policy every path is resolved first (ResolveAllowed) and the readers open the resolved
// paths.
absl::StatusOr<Study> LoadStudy(const std::vector<std::string>& paths, const LoadOptions& options = {});
absl::StatusOr<Study> LoadStudy(const std::string& path, const LoadOptions& options = {});

// The format LoadStudy would use for `path`: "dicom", "nifti", "nrrd", "metaimage", or
// InvalidArgument naming the file when none fits.
absl::StatusOr<std::string> DetectFormat(const std::string& path);

}  // namespace voxcast

#endif  // VOXCAST_COMMON_VOLUME_VOLUME_IO_H_
