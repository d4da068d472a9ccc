// One frame through the thesis's 3-D hierarchical vector quantization (§3.3, Fig. 3.3):
// every 4x4x4 cube is either Type 1 (variance below the threshold: stored as its mean) or
// Type 2 (mean + an index into the level-2 codebook of 8-component residuals + an index
// into the level-1 codebook of 64-component residuals). In memory only; the file format
// (docs/formats/esw.md) and motion compensation build on it.
#ifndef VOXCAST_COMMON_CODEC_ESW_HVQ_H_
#define VOXCAST_COMMON_CODEC_ESW_HVQ_H_

#include <cstdint>
#include <vector>

#include "absl/status/statusor.h"
#include "common/codec/esw/codebook.h"
#include "common/codec/esw/cube.h"
#include "common/volume/study.h"

namespace voxcast::esw {

struct HvqOptions {
  double theta = 300;  // Type 1 threshold on cube variance (θ1 for key frames)
  int level1_size = 4096;
  int level2_size = 4096;
  int lbg_iterations = 0;
};

struct HvqFrame {
  Dims dims;  // of the frame (t = 1)
  std::vector<uint8_t> type2;     // per cube: 0 = Type 1, 1 = Type 2
  std::vector<float> means;       // per cube
  std::vector<uint32_t> index1;   // per Type 2 cube, in cube order
  std::vector<uint32_t> index2;
  Codebook level1, level2;
  int64_t type1_cubes = 0, type2_cubes = 0;
};

absl::StatusOr<HvqFrame> EncodeHvqFrame(const Study& study, int64_t t, const HvqOptions& options);

// Reconstructs the frame into `out` (dims as the frame's, frame `t` of `out`). DataLoss
// when indices or sizes do not fit the codebooks.
absl::Status DecodeHvqFrame(const HvqFrame& frame, Study& out, int64_t t);

}  // namespace voxcast::esw

#endif  // VOXCAST_COMMON_CODEC_ESW_HVQ_H_
