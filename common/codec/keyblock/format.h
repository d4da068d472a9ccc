// The KeyBlock file format, version 1 (thesis §2.2.1.3; docs/formats/keyblock.md is the
// written spec). A header, then per group of frames (GOF) the KeyBlock data in order of first
// use, each KeyBlock with its last-volume number (LVN), in chunks; per frame its
// Volume-KeyBlock table; then an index and a footer. Every chunk and table is a unit with a
// CRC-32C in the index, so any block of any frame is read through one table and one chunk.
//
// The container (header, footer, units and their CRC-32C, byte sources, the metadata JSON)
// is common/codec/container, shared with the ESW format.
#ifndef VOXCAST_COMMON_CODEC_KEYBLOCK_FORMAT_H_
#define VOXCAST_COMMON_CODEC_KEYBLOCK_FORMAT_H_

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "common/codec/container/container.h"
#include "common/codec/container/unit.h"
#include "common/volume/study.h"

namespace voxcast::keyblock {

inline constexpr std::array<uint8_t, 8> kMagic = {0x89, 'K', 'B', 'K', '\r', '\n', 0x1A, '\n'};
inline constexpr std::array<uint8_t, 8> kFooterMagic = {'K', 'B', 'K', 'I', 'N', 'D', 'E', 'X'};
inline constexpr uint16_t kVersionMajor = 1;
inline constexpr uint16_t kVersionMinor = 0;
inline constexpr uint32_t kChunkKeyBlocks = 1024;  // KeyBlocks per chunk unit

// KeyBlock in the shared container; the format defines no header flags.
inline constexpr container::ContainerFormat kKeyBlockFormat = {
    kMagic, kFooterMagic, kVersionMajor, kVersionMinor, 0, "KeyBlock", "a"};

struct GroupOfFrames {
  uint32_t first_frame = 0, frames = 0;
  uint32_t keyblocks = 0;                 // in order of first use within the group
  std::vector<container::UnitRef> chunks;  // ceil(keyblocks / kChunkKeyBlocks) units
};

struct KeyBlockIndex {
  Dims dims;
  VoxelType type = VoxelType::kU16;
  uint8_t bits_stored = 16;
  std::array<uint16_t, 3> block = {16, 16, 16};  // voxels per block edge (anisotropic allowed)
  double dthres = 0;                              // informative: D_thres on the 0-255 scale
  uint16_t branching = 0;                         // informative: F
  container::UnitRef metadata;
  std::vector<GroupOfFrames> groups;
  std::vector<container::UnitRef> tables;  // one per frame: u32 KeyBlock index per block
};

// Blocks per axis: ceil(dims / block).
std::array<int64_t, 3> BlockGrid(const KeyBlockIndex& x);
int64_t BlocksPerFrame(const KeyBlockIndex& x);
// Bytes of one KeyBlock record in a chunk: its voxels (x fastest, the voxel type's size)
// followed by its u32 LVN.
size_t KeyBlockRecordBytes(const KeyBlockIndex& x);

std::string SerializeKeyBlockIndex(const KeyBlockIndex& x);
absl::StatusOr<KeyBlockIndex> ParseKeyBlockIndex(absl::string_view bytes, uint64_t file_size);

}  // namespace voxcast::keyblock

#endif  // VOXCAST_COMMON_CODEC_KEYBLOCK_FORMAT_H_
