// NIfTI-1 and NIfTI-2 (.nii, .nii.gz, .hdr/.img) reader through nifticlib. Geometry comes
// from the sform where set, else the qform, else pixdim, and is converted from NIfTI's RAS
// to the LPS patient coordinates the Study model uses.
#ifndef VOXCAST_COMMON_VOLUME_NIFTI_H_
#define VOXCAST_COMMON_VOLUME_NIFTI_H_

#include <string>

#include "absl/status/statusor.h"
#include "common/volume/read_policy.h"
#include "common/volume/study.h"

namespace voxcast {

// `policy` confines the .img beside a .hdr (common/volume/read_policy.h) and bounds the
// declared size.
absl::StatusOr<Study> ReadNifti(const std::string& path, const ReadPolicy& policy = {});

}  // namespace voxcast

#endif  // VOXCAST_COMMON_VOLUME_NIFTI_H_
