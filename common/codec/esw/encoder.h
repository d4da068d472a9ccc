// The ESW encoder (thesis ch. 3): 3-D hierarchical vector quantization of 4x4x4 cubes
// (§3.3) with 3-D block motion compensation between frames (§3.2, §3.4), written in the
// format of docs/formats/esw.md.
//
// Frames are coded in order. A key frame every `gop` frames is coded alone; the frames
// between are predicted, closed loop (Fig. 3.1), from the previous frame as the decoder will
// reconstruct it: every frame is decoded back through brick_codec.h before the next one is
// predicted from it.
//
// The thesis's scheme with one addition by default: a per-voxel error bound of 1/16 of the
// study's stored range (`max_error_of_range`; `max_error_of_range = 0` is the thesis's scheme
// alone). Without it, the VQ's rare worst cubes (high-variance cubes at air-tissue-bone
// edges, thin vessels in the lung) take codewords trained on other cubes and come back with
// octant offsets or voxel peaks the source does not have: isolated bright specks in a MIP,
// up to 890 stored units (HU) off on the chest CT (docs/results/esw.md, "Speckle"). The other
// named modes go beyond the thesis and are measured against it: residual stages (`stages` >
// 1, with `compact` means), a fixed maximum-error bound (`max_error`) and shared codebooks.
#ifndef VOXCAST_COMMON_CODEC_ESW_ENCODER_H_
#define VOXCAST_COMMON_CODEC_ESW_ENCODER_H_

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/codec/esw/format.h"
#include "common/codec/esw/motion.h"
#include "common/volume/study.h"

namespace voxcast::esw {

// What the encoder reports after each frame it has coded (encode jobs stream it to clients).
struct EncodeProgress {
  double fraction = 0;     // of the frames, 0..1
  uint64_t bytes_in = 0;   // source voxel bytes of the frames coded so far
  uint64_t bytes_out = 0;  // file bytes written so far (header, metadata, units)
  int64_t frames_done = 0;
  // The frames coded so far against the source, as the decoder will reconstruct them (the
  // encoder is closed loop, so it holds that reconstruction anyway): PSNR with peak = max -
  // min of the whole study (DESIGN.md; +infinity while exact) and the largest absolute error.
  double psnr_range_db = 0;
  double max_abs_err = 0;
};

// The default bound, as a fraction of the study's stored range: 1/16 (172 HU on the 12-bit
// chest CT). Measured on the chest CT (docs/results/esw.md, "Speckle"): it takes the worst
// voxel from 890 to 172 and p99.9 from 298 to 132 for 21 % of the ratio (CR 28.7 -> 22.7,
// 38.2 -> 41.3 dB), where JPEG 2000's worst at that ratio is 138; 1/8 keeps 32 130 cubes off
// by more than 172 for 5 %; 1/32 costs 43 %. On the 4-D MR series with motion compensation
// it costs 1-4 % of the ratio for 2.4-6.4 dB.
inline constexpr double kDefaultMaxErrorOfRange = 1.0 / 16;

struct EswOptions {
  // Level-1 and level-2 codebooks of up to 2^codebook_bits entries (8..12 in the thesis; up
  // to 16 accepted), capped at one codeword per `cubes_per_codeword` Type 2 cubes so a small
  // frame does not carry a codebook larger than itself.
  int codebook_bits = 12;
  double cubes_per_codeword = 8;
  // Type 1 thresholds on cube variance (§3.3): θ1 in key frames, θ2 (on the residual's
  // variance) in predicted frames. The thesis's experiment 5 settings.
  double theta1 = 100;
  double theta2 = 300;
  // Motion compensation (§3.4) for studies with more than one frame.
  bool motion = true;
  int gop = 8;  // key-frame interval; 1 codes every frame alone
  SearchAlgorithm search = SearchAlgorithm::kCcs;
  DistortionMeasure measure = DistortionMeasure::kVor;
  int window = kMaxWindow;
  int refine = 1;  // LBG iterations after PCA splitting (§3.3; experiment 5: one is the sweet spot)
  // Lossless stage over every unit (in place of the thesis's arithmetic coder).
  bool zstd = true;
  int zstd_level = 9;
  // Beyond the thesis. `stages` level-1 codebooks, each quantizing what the previous left.
  int stages = 1;
  // Means and raw voxels at the width of the data's actual range, records not padded to a
  // byte (the thesis stores them at 8, 12 or 16 bits by the data's bit depth, byte-aligned).
  bool compact = false;
  // Maximum-error bound (beyond the thesis): cubes whose reconstruction is further than the
  // bound from the source anywhere are re-coded (Type 1 -> Type 2 -> Type 2 with a residual
  // correction -> raw) until every voxel is within it. The bound is
  //   max_error, in stored units, when max_error >= 0;
  //   otherwise floor(max_error_of_range x (max - min of the study's stored values)), at
  //   least 1, when max_error_of_range > 0 (the default, 1/16: see MaxErrorBound);
  //   none when both are off (max_error < 0, max_error_of_range = 0): the thesis's scheme.
  double max_error = -1;
  double max_error_of_range = kDefaultMaxErrorOfRange;
  // How corrected cubes land: within about half the bound E (step floor(E) + 1) or anywhere
  // within it (step 2 floor(E) + 1, the fewest bytes). The whole-bound step turns a voxel
  // too dark by more than E into one too bright by up to E, so under the default bound it
  // adds moderately bright cubes while it removes the worst (chest CT, bound 172: cubes
  // brighter than the original around them by more than 86 go from 1274 to 2464, against
  // 193 with the half step, for 10 % of the ratio, CR 25.3 -> 22.7; docs/results/esw.md,
  // "Speckle").
  // Under a tight bound set for its own sake most cubes are corrected and the half step only
  // costs bytes (bound 13: CR 5.5 -> 4.3). kAuto: the half step for the default bound
  // (max_error_of_range), the whole one for a bound in stored units (max_error, the
  // near-lossless mode, as before issue 20).
  enum class Corrections { kAuto, kHalfBound, kWholeBound };
  Corrections corrections = Corrections::kAuto;
  // Beyond the thesis: one codebook set per key-frame interval instead of one per frame,
  // trained on the key frame and on the (open-loop) residuals of the frames it predicts;
  // predicted frames store no codebooks and use the key frame's unit.
  bool share_codebooks = false;
  // Keep every cube's motion vector in the stats (benchmarks compare them to known motion).
  bool keep_vectors = false;
  // Called after every frame; returning false cancels the encode (EncodeEsw then returns
  // CancelledError and `out` holds a partial file). Empty: no call and no error tracking;
  // the file is the same either way.
  std::function<bool(const EncodeProgress&)> progress = nullptr;
};

struct EswFrameStats {
  FrameKind kind = FrameKind::kKey;
  int64_t type1 = 0, type2 = 0, raw = 0;
  int64_t recoded = 0;            // re-codings the max-error bound made
  int64_t corrected = 0;          // of type2: cubes with a residual correction
  double search_points = 0;       // mean per cube (predicted frames)
  uint32_t level1_size = 0, level2_size = 0;
  uint64_t bytes = 0, raw_bytes = 0;  // units of the frame as stored / before zstd
  uint64_t codebook_bytes = 0;
  double search_s = 0, train_s = 0, total_s = 0;
  std::vector<std::array<int8_t, 3>> vectors;  // per cube in cube order, with keep_vectors
};

struct EswEncodeStats {
  double max_error = -1;   // the bound the encode kept (MaxErrorBound), -1 for none
  uint64_t bytes = 0;      // the whole file
  uint64_t raw_bytes = 0;  // the whole file had every unit been stored without zstd
  std::vector<EswFrameStats> frames;
  double encode_s = 0;
};

// The maximum-error bound `options` give for `study` in stored units (EswOptions::max_error,
// max_error_of_range), or -1 for none.
double MaxErrorBound(const Study& study, const EswOptions& options);

// Encodes every frame of `study` (8- to 16-bit integer voxels) into `out`.
absl::StatusOr<EswEncodeStats> EncodeEsw(const Study& study, const EswOptions& options, std::string& out);
absl::StatusOr<EswEncodeStats> EncodeEswFile(const Study& study, const EswOptions& options, const std::string& path);

}  // namespace voxcast::esw

#endif  // VOXCAST_COMMON_CODEC_ESW_ENCODER_H_
