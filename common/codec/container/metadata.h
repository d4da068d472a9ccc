// The metadata unit of both container formats: the study's metadata (everything but the
// voxels) as one JSON object (docs/formats/container.md).
#ifndef VOXCAST_COMMON_CODEC_CONTAINER_METADATA_H_
#define VOXCAST_COMMON_CODEC_CONTAINER_METADATA_H_

#include <array>
#include <cstdint>
#include <string>

#include "absl/status/status.h"
#include "absl/strings/string_view.h"
#include "common/volume/study.h"

namespace voxcast::container {

// Study metadata as the JSON of the metadata unit. Applying it checks the values too
// (ValidateGeometry: a NaN rescale, a zero spacing); DataLoss naming `what` (the file) for
// anything wrong.
std::string MetadataJson(const Study& study);
absl::Status ApplyMetadataJson(absl::string_view json, Study& study, absl::string_view what);

// The study's metadata onto `out`, whose first voxel is `lo` of the original grid (origin
// moved accordingly) and whose frames are frames t0 .. t0 + frames - 1 of the original.
void CopyStudyMetadata(const Study& meta, const std::array<int64_t, 3>& lo, int64_t t0, int64_t frames, Study& out);

}  // namespace voxcast::container

#endif  // VOXCAST_COMMON_CODEC_CONTAINER_METADATA_H_
