// Error metrics for codecs and renderers (docs/design.md "PSNR conventions"; thesis §2.3 eqs.
// 2.9-2.10 for images).
#ifndef VOXCAST_COMMON_METRICS_METRICS_H_
#define VOXCAST_COMMON_METRICS_METRICS_H_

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

// InvalidArgument when dims differ.
absl::StatusOr<StudyError> CompareStudies(const Study& original, const Study& reconstruction);
absl::StatusOr<VolumeError> CompareFrames(const Study& original, const Study& reconstruction, int64_t t);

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
