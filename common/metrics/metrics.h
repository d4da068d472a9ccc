// Error metrics for codecs and renderers (docs/design.md "PSNR conventions"; thesis §2.3 eqs.
// 2.9-2.10 for images).
#ifndef VOXCAST_COMMON_METRICS_METRICS_H_
#define VOXCAST_COMMON_METRICS_METRICS_H_

#include <array>
#include <cstdint>
#include <span>
#include <vector>

#include "absl/status/statusor.h"
#include "common/volume/study.h"

namespace voxcast {

// Volume error between an original and a reconstruction, in the original's stored units.
// Where the two map stored values to real ones differently (rescale slope and intercept),
// each voxel is compared as a real value and the difference expressed in the original's
// stored units. A reconstructed voxel that is NaN or infinite counts in `nonfinite` and
// makes max_abs_err and mse +infinity (PSNR -infinity): never a silent zero.
struct VolumeError {
  double mse = 0;
  double max_abs_err = 0;
  // Percentiles of |error| by nearest rank: p99 is the smallest e such that at least
  // ceil(0.99 n) of the n voxels are within e of the original (likewise p99.9). They say how
  // heavy the tail under max_abs_err is, which PSNR averages away: a codec whose p99.9 is
  // far below its maximum has a few isolated bad voxels (docs/results/esw.md, "Speckle").
  // Exact at float precision (exact for integer errors below 2^24); a non-finite voxel
  // counts as an infinite error.
  double abs_err_p99 = 0;
  double abs_err_p999 = 0;
  int64_t nonfinite = 0;
  // Peak = max - min of the original (the whole original study, so frames compare). A
  // constant original has range 0; the peak then falls back to 1, one stored quantum.
  double psnr_range_db = 0;
  // Peak = 2^bits_stored - 1 of the original.
  double psnr_bits_db = 0;
  int64_t voxels = 0;
};

struct StudyError {
  VolumeError total;                 // over every voxel of every frame
  std::vector<VolumeError> frames;   // one per frame
};

// PSNR in dB for a given MSE and peak; +infinity when mse == 0.
double Psnr(double mse, double peak);

// The nearest-rank percentile of VolumeError (the smallest value with at least ceil(p n) of
// the values at or below it) of |values|, for 0 < p <= 1; 0 for no values. The same
// selection CompareStudies runs over voxels, for callers that hold errors already.
double AbsPercentile(std::span<const double> values, double p);

// InvalidArgument when dims differ.
absl::StatusOr<StudyError> CompareStudies(const Study& original, const Study& reconstruction);
absl::StatusOr<VolumeError> CompareFrames(const Study& original, const Study& reconstruction, int64_t t);

// The error of the edge^3 blocks of a reconstruction (edge 4: ESW's cubes, thesis §3.3),
// block (bx, by, bz) of frame t covering voxels [edge bx, edge bx + edge) ... cropped at the
// volume's edge. The codec-independent view of where a block codec goes wrong: a block whose
// largest error passes a bound shows as an isolated speck in a MIP.
struct BlockError {
  int64_t t = 0;
  std::array<int64_t, 3> block = {0, 0, 0};  // block coordinates
  std::array<int64_t, 3> size = {0, 0, 0};   // voxels inside the volume, per axis
  double max_abs_err = 0;
  std::array<int64_t, 3> worst_voxel = {0, 0, 0};  // where max_abs_err is, in voxels
  // Every voxel of the block inside the volume, x fastest: the original's stored values and
  // the reconstruction's in the original's stored units.
  std::vector<double> original, reconstruction;
};

struct BlockErrorSummary {
  int edge = 4;
  double bound = 0;
  int64_t blocks = 0;      // over every frame
  int64_t over_bound = 0;  // blocks whose max_abs_err > bound
  // Isolated bright blocks that are not in the original, what a MIP shows as specks: blocks
  // whose reconstruction's brightest voxel passes the original's brightest voxel in the
  // block and its 26 neighbours (4 voxels around it for edge 4) by more than bound, or than
  // bound / 2.
  int64_t bright_over_bound = 0, bright_over_half_bound = 0;
  std::vector<BlockError> worst;  // the largest max_abs_err first, at most `worst` of them
};

// InvalidArgument when dims differ or edge < 1.
absl::StatusOr<BlockErrorSummary> CompareBlocks(const Study& original, const Study& reconstruction, int edge,
                                                double bound, int worst);

// An 8-bit image, interleaved channels (1 = grey, 3 = RGB, 4 = RGBA), row-major.
struct ImageView {
  int width = 0;
  int height = 0;
  int channels = 0;
  std::span<const uint8_t> pixels;
};

struct ImageError {
  double e_a = 0;  // eq. 2.9
  double e_t = 0;  // eq. 2.10
  double psnr_db = 0;  // over the colour channels, peak 255
  double max_abs_err = 0;
};

// Thesis eq. 2.9-2.10: D_i = (|dr|+|dg|+|db|)/3 per pixel; E_A = sum D_i / (L_c - 1);
// E_T = sum max(D_i - T, 0) / (L_c - 1); the thesis uses T = 5 and L_c = 256. Grey images
// count their one channel as r = g = b. Alpha is not compared (the thesis's images are
// opaque RGB). InvalidArgument for mismatched sizes or channel counts.
absl::StatusOr<ImageError> CompareImages(const ImageView& reference, const ImageView& test,
                                         double threshold = 5.0, int color_levels = 256);

}  // namespace voxcast

#endif  // VOXCAST_COMMON_METRICS_METRICS_H_
