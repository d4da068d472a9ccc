// The ESW file format, version 1 (docs/formats/esw.md is the written spec; keep the two in
// step). Shared by the encoder and the decoder: constants, the index that a reader loads
// first (footer -> index -> metadata), the layout of a brick's payload, and the fixed-point
// codebooks. The container around them (header, footer, units and their CRC-32C, byte
// sources, the metadata unit) is common/codec/container, shared with KeyBlock.
//
//   header (16 B) | metadata unit | per frame: codebook unit, brick units | index | footer (24 B)
//
// Every unit (metadata, codebooks of a frame, one brick of a frame) is independently
// decodable and carries a CRC-32C in the index; a brick is 8x8x8 cubes (32^3 voxels).
#ifndef VOXCAST_COMMON_CODEC_ESW_FORMAT_H_
#define VOXCAST_COMMON_CODEC_ESW_FORMAT_H_

#include <array>
#include <cstdint>
#include <cstring>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "common/codec/container/byte_source.h"
#include "common/codec/container/container.h"
#include "common/codec/container/little_endian.h"
#include "common/codec/container/metadata.h"
#include "common/codec/container/unit.h"
#include "common/codec/esw/cube.h"
#include "common/volume/study.h"

namespace voxcast::esw {

inline constexpr std::array<uint8_t, 8> kMagic = {0x89, 'E', 'S', 'W', '\r', '\n', 0x1A, '\n'};
inline constexpr std::array<uint8_t, 8> kFooterMagic = {'E', 'S', 'W', 'I', 'N', 'D', 'E', 'X'};
inline constexpr uint16_t kVersionMajor = 1;
inline constexpr uint16_t kVersionMinor = 0;
inline constexpr int kBrickCubes = 8;                     // cubes per brick edge
inline constexpr int kBrickEdge = kBrickCubes * kCubeEdge;  // 32 voxels
inline constexpr int kMaxBrickCubes = kBrickCubes * kBrickCubes * kBrickCubes;
inline constexpr int kMaxStages = 3;
inline constexpr int kMaxWindow = 7;  // motion vectors are 3 x 4-bit signed (§3.5)
inline constexpr uint32_t kMaxChain = 255;  // predicted frames after a key frame

// File flags (header and index agree).
inline constexpr uint32_t kFlagZstd = 1u << 0;  // every unit is one zstd frame

// ESW in the shared container.
inline constexpr container::ContainerFormat kEswFormat = {
    kMagic, kFooterMagic, kVersionMajor, kVersionMinor, kFlagZstd, "ESW", "an"};

// The container's names, for ESW's own code (other code names container:: directly).
using container::ApplyMetadataJson;
using container::ByteSource;
using container::CopyStudyMetadata;
using container::FileStartsWith;
using container::kFooterBytes;
using container::kHeaderBytes;
using container::LeReader;
using container::LeWriter;
using container::MemorySource;
using container::MetadataJson;
using container::OpenFileSource;
using container::UnitRef;
using container::WriteFileAtomically;

// Kind of one cube, 2 bits in the brick payload.
enum class CubeKind : uint8_t {
  kMean = 0,  // Type 1 (§3.3): the mean alone (plus the motion vector in predicted frames)
  kVq = 1,    // Type 2: mean + level-2 index + level-1 index per stage
  kRaw = 2,   // every voxel verbatim (the --max-error fallback)
  // A Type 2 record whose cube also has 64 int8 corrections q in the brick's correction
  // section: voxel += q * correction_step (the --max-error residual correction).
  kCorrected = 3,
};

enum class FrameKind : uint8_t { kKey = 0, kPredicted = 1 };

// How one frame is coded: everything a decoder needs besides the units themselves.
struct FrameCoding {
  FrameKind kind = FrameKind::kKey;
  int32_t reference = -1;    // frame predicted from (t - 1), -1 for key frames
  uint8_t mean_bits = 16;    // width of the mean / raw voxel field: 8, 12 or 16
  int32_t mean_offset = 0;   // stored value = field + mean_offset
  uint8_t index_bits = 12;   // width of every codebook index: 8, 12 or 16
  uint8_t stages = 1;        // level-1 codebooks (1 = the thesis; 2-3 = residual stages)
  uint8_t byte_aligned = 1;  // each cube record padded to a whole byte (Fig. 3.8)
  uint8_t frac_bits = 0;     // codewords are integers scaled by 2^frac_bits
  uint8_t window = 7;        // motion search window (decoder checks vectors against it)
  uint32_t level2_size = 0;
  std::array<uint32_t, kMaxStages> level1_size = {0, 0, 0};
  // Informational (what the encoder used); a decoder does not need them.
  float theta = 0;
  uint8_t search = 0, measure = 0;
  // Quantization step of kCorrected cubes (the encoder writes floor(E) + 1 for the default
  // bound E, 2 floor(E) + 1 for --max-error E; the decoder only multiplies); 0: none allowed.
  uint16_t correction_step = 0;
  UnitRef codebooks;
  std::vector<UnitRef> bricks;  // brick order: x fastest, then y, then z
};

// The index: loaded from the end of the file before anything else.
struct EswIndex {
  uint32_t flags = 0;
  Dims dims;
  VoxelType type = VoxelType::kU16;
  uint8_t bits_stored = 16;
  int32_t clamp_lo = 0, clamp_hi = 0;  // decoded voxels never leave the source's range
  UnitRef metadata;
  std::vector<FrameCoding> frames;
};

// Brick grid of a frame: ceil(cubes / 8) per axis.
struct BrickGrid {
  int64_t nx = 0, ny = 0, nz = 0;
  explicit BrickGrid(const Dims& d) {
    const CubeGrid c(d);
    nx = (c.nx + kBrickCubes - 1) / kBrickCubes;
    ny = (c.ny + kBrickCubes - 1) / kBrickCubes;
    nz = (c.nz + kBrickCubes - 1) / kBrickCubes;
  }
  int64_t count() const { return nx * ny * nz; }
};

// The cubes of brick (bx, by, bz) that lie inside the cube grid.
struct BrickCubes {
  int64_t cx0 = 0, cy0 = 0, cz0 = 0;  // first cube
  int nx = 0, ny = 0, nz = 0;         // cubes per axis (1..8)
  int count() const { return nx * ny * nz; }
};
BrickCubes CubesOfBrick(const Dims& dims, int64_t bx, int64_t by, int64_t bz);

// Byte layout of a brick payload (before zstd), computed from the cube kinds:
//   kinds   : count x 2 bits, LSB first, padded to a byte
//   vectors : predicted frames only, count x 12 bits (dx, dy, dz as 4-bit two's complement,
//             dx in the low nibble), LSB first, padded to a byte
//   records : per cube in order, LSB first: mean (mean_bits); kVq: level-2 index then one
//             level-1 index per stage (index_bits each); kRaw: 64 voxels (mean_bits each,
//             absolute values minus mean_offset). Padded to a byte after every record when
//             byte_aligned, and at the end.
//   corrections: 64 int8 per kCorrected cube, in cube order (x fastest within the cube).
size_t KindBytes(int count);
size_t VectorBytes(int count);
// Bits of one record (a kCorrected record is a Type 2 record; its corrections follow the
// records, 64 bytes per corrected cube in cube order).
int RecordBits(const FrameCoding& f, CubeKind kind);

// Fixed-point codebooks of one frame, as the decoder holds them. The unit stores:
// u8 component_bytes (2 or 4), then level-2 codewords (level2_size x 8), then each stage's
// level-1 codewords (level1_size[s] x 64), little-endian signed integers.
struct FrameCodebooks {
  int frac_bits = 0;
  std::vector<int32_t> level2;                       // level2_size x 8
  std::array<std::vector<int32_t>, kMaxStages> level1;  // level1_size[s] x 64
};
std::string SerializeCodebooks(const FrameCoding& f, const FrameCodebooks& cb);
absl::StatusOr<FrameCodebooks> ParseCodebooks(const FrameCoding& f, absl::string_view raw, absl::string_view what);

// Index (de)serialization. ParseIndex validates every count, size and offset
// against `file_size`; errors are DataLoss naming the field.
std::string SerializeIndex(const EswIndex& index);
absl::StatusOr<EswIndex> ParseIndex(absl::string_view bytes, uint64_t file_size);

// The largest error (stored units) every frame's coding guarantees: an encode under
// --max-error E codes each frame with correction_step 2 floor(E) + 1 and leaves no voxel
// further than floor(E) = (step - 1) / 2 from the source (§13, max_error). nullopt when a
// frame has no bound (step 0): nothing in the file says how far it may be.
std::optional<double> MaxErrorBound(const EswIndex& index);

// LSB-first bit packing for brick payloads.
class BitWriter {
 public:
  void Put(uint32_t value, int bits) {
    acc_ |= static_cast<uint64_t>(value & ((bits == 32) ? 0xFFFFFFFFu : ((1u << bits) - 1))) << fill_;
    fill_ += bits;
    while (fill_ >= 8) {
      out_.push_back(static_cast<char>(acc_ & 0xFF));
      acc_ >>= 8;
      fill_ -= 8;
    }
  }
  void AlignToByte() {
    if (fill_ > 0) Put(0, 8 - fill_);
  }
  std::string& bytes() { return out_; }

 private:
  std::string out_;
  uint64_t acc_ = 0;
  int fill_ = 0;
};

// Reads `bits` (<= 25) at bit position `pos` of `data`; the caller guarantees
// pos + bits <= 8 * size and the buffer has 8 readable bytes past pos / 8 (payload buffers are
// over-allocated by kPayloadSlack).
inline constexpr size_t kPayloadSlack = 8;
inline uint32_t GetBits(const uint8_t* data, uint64_t pos, int bits) {
  uint64_t w;
  std::memcpy(&w, data + (pos >> 3), 8);
  return static_cast<uint32_t>((w >> (pos & 7)) & ((1ull << bits) - 1));
}

}  // namespace voxcast::esw

#endif  // VOXCAST_COMMON_CODEC_ESW_FORMAT_H_
