// NumPy arrays: .npy files and .npz archives (zip, stored or deflated, through libzip).
// C-order shapes (z, y, x) / (t, z, y, x) and Fortran-order (x, y, z[, t]) both map to
// x fastest. NumPy carries no geometry: spacing is 1 mm and the grid axis-aligned.
#ifndef VOXCAST_COMMON_VOLUME_NUMPY_H_
#define VOXCAST_COMMON_VOLUME_NUMPY_H_

#include <string>

#include "absl/status/statusor.h"
#include "common/volume/read_policy.h"
#include "common/volume/study.h"

namespace voxcast {

// `policy` bounds the declared size (common/volume/read_policy.h).
absl::StatusOr<Study> ReadNumpy(const std::string& path, const ReadPolicy& policy = {});

// Parses the bytes of one .npy file; `what` names it in errors.
absl::StatusOr<Study> ParseNpy(const std::string& bytes, const std::string& what, const ReadPolicy& policy = {});

}  // namespace voxcast

#endif  // VOXCAST_COMMON_VOLUME_NUMPY_H_
