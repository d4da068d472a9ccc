// MetaImage (ITK's .mhd header + raw file, or single-file .mha) reader: 2-4 dimensional
// scalar images, raw or zlib-compressed (CompressedData), either byte order.
#ifndef VOXCAST_COMMON_VOLUME_METAIMAGE_H_
#define VOXCAST_COMMON_VOLUME_METAIMAGE_H_

#include <string>

#include "absl/status/statusor.h"
#include "common/volume/read_policy.h"
#include "common/volume/study.h"

namespace voxcast {

// `policy` confines a detached ElementDataFile (common/volume/read_policy.h) and bounds the
// declared size.
absl::StatusOr<Study> ReadMetaImage(const std::string& path, const ReadPolicy& policy = {});

}  // namespace voxcast

#endif  // VOXCAST_COMMON_VOLUME_METAIMAGE_H_
