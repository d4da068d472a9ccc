// Decoding one ESW brick payload (docs/formats/esw.md, "Brick units"): the arithmetic of the
// thesis's decoder (§3.3, Fig. 3.3: a cube is its mean plus a level-2 and a level-1 codeword,
// a sum of table lookups) and of motion compensation (§3.4, Fig. 3.1: a predicted cube adds
// the block of the reconstructed previous frame that its motion vector points at).
//
// The encoder reconstructs every frame through these same functions, so the reference it
// predicts from is bit for bit the one a decoder will have (closed loop).
#ifndef VOXCAST_COMMON_CODEC_ESW_BRICK_CODEC_H_
#define VOXCAST_COMMON_CODEC_ESW_BRICK_CODEC_H_

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/codec/esw/format.h"
#include "common/volume/box.h"

namespace voxcast::esw {

// The voxel box (common/volume/box.h), under the names ESW's callers have used.
using ::voxcast::Box;
using ::voxcast::Intersect;
using ::voxcast::WholeFrame;

// Dense int32 voxels of a box of a frame, x fastest. What predicted frames read their
// reference blocks from.
struct Region {
  Box box;
  std::vector<int32_t> voxels;
  int32_t at(int64_t x, int64_t y, int64_t z) const {
    return voxels[((z - box.lo[2]) * box.size(1) + (y - box.lo[1])) * box.size(0) + (x - box.lo[0])];
  }
};

// The voxels of the reference frame that predicted cubes in `cubes` (a box of cube-aligned
// voxels) may read: the box grown by the search window, clamped to the frame.
Box ReferenceBox(const Box& cubes, const Dims& dims, int window);

// A brick payload after zstd, checked and indexed: every field of every cube has been read
// and range-checked, so decoding needs no further checks.
struct ParsedBrick {
  BrickCubes cubes;
  std::string payload;  // the payload + kPayloadSlack zero bytes
  const uint8_t* data() const { return reinterpret_cast<const uint8_t*>(payload.data()); }
  std::vector<uint8_t> kinds;  // CubeKind per cube, brick order (x fastest)
  std::vector<uint32_t> record_bit;               // bit offset of each cube's record
  std::vector<uint32_t> correction_at;            // byte offset of a kCorrected cube's corrections
  std::vector<std::array<int8_t, 3>> vectors;     // predicted frames only
  int64_t type1 = 0, type2 = 0, raw = 0;
  int64_t corrected = 0;  // of type2: kCorrected cubes
};

// `what` names the unit in errors ("frame 3 brick 17 (1,2,0)").
absl::StatusOr<ParsedBrick> ParseBrick(const FrameCoding& f, const Dims& dims, int64_t bx, int64_t by, int64_t bz,
                                       std::string payload, absl::string_view what);

struct DecodeContext {
  const FrameCoding* coding = nullptr;
  const FrameCodebooks* codebooks = nullptr;
  const Region* reference = nullptr;  // predicted frames: must contain ReferenceBox of the brick
  Dims dims;
  int32_t lo = 0, hi = 0;  // clamp range of decoded voxels
};

// The mean of cube `i` as stored, clamped to [lo, hi]: the first level of the mean pyramid
// (§3.3, Fig. 3.2) with no codebook and no reference frame. A Type 1 or Type 2 cube's mean
// field (in predicted frames, too: it is the cube's own mean, §3.4), a raw cube's 64 voxels
// averaged (lrint of Σ/64, as the encoder takes a mean).
int32_t CubeMean(const FrameCoding& f, const ParsedBrick& b, int i, int32_t lo, int32_t hi);

// Reconstructs cube `i` of the brick into `out` (64 values, x fastest).
void DecodeCube(const DecodeContext& ctx, const ParsedBrick& b, int i, int32_t* out);

// Writes the voxels of the brick that lie inside `clip` (and inside the frame) into `dst`,
// a buffer holding box `dst_box` with x fastest. T: uint8_t, int16_t, uint16_t or int32_t.
// Returns the number of cubes reconstructed (cubes outside `clip` are skipped).
template <typename T>
int DecodeBrickInto(const DecodeContext& ctx, const ParsedBrick& b, const Box& clip, T* dst, const Box& dst_box);

}  // namespace voxcast::esw

#endif  // VOXCAST_COMMON_CODEC_ESW_BRICK_CODEC_H_
