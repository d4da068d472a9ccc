// The metadata unit of both container formats: the study's metadata (everything but the
// voxels) as one JSON object (docs/formats/container.md).
#ifndef VOXCAST_COMMON_CODEC_CONTAINER_METADATA_H_
#define VOXCAST_COMMON_CODEC_CONTAINER_METADATA_H_

#include <array>
#include <cstdint>
#include <string>

#include <nlohmann/json.hpp>

#include "absl/status/status.h"
#include "absl/strings/string_view.h"
#include "common/codec/container/little_endian.h"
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

// The voxel grid every index records, in this order: x, y, z, t (u64 each), the voxel type
// (u8) and the bits stored (u8).
void PutVoxelGrid(LeWriter& w, const Dims& dims, VoxelType type, uint8_t bits_stored);
// Reads them and checks what every format requires: each spatial axis 1..2^20, t 1..65536,
// at most 2^36 voxels a frame, an integer voxel type, 1 to 8 x its size bits stored.
// DataLoss "`what`: ..." (what: "ESW index").
absl::Status GetVoxelGrid(LeReader& r, absl::string_view what, Dims& dims, VoxelType& type, uint8_t& bits_stored);

// The keys of `voxcast info` that every container file has: path, format, codec_version,
// dims, spacing, dtype, bits_stored, modality, frame_times_s. The codec adds its own.
nlohmann::json SummaryJsonHead(const std::string& path, const char* format, uint16_t version_major,
                               uint16_t version_minor, const Study& metadata, const Dims& dims, VoxelType type,
                               int bits_stored);

}  // namespace voxcast::container

#endif  // VOXCAST_COMMON_CODEC_CONTAINER_METADATA_H_
