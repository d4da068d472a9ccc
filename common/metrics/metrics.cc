#include "common/metrics/metrics.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "absl/strings/str_cat.h"

namespace voxcast {
namespace {

// How a reconstruction's stored values map onto the original's: b' = b * scale + shift
// (identity when both studies rescale alike).
struct Mapping {
  bool identity = true;
  double scale = 1, shift = 0;
};

struct Sums {
  double sum_sq = 0, max_abs = 0;
  int64_t nonfinite = 0;
};

template <typename A, typename B>
void Accumulate(std::span<const A> a, std::span<const B> b, const Mapping& m, Sums& out) {
  // Blocks of partial sums keep the double accumulation accurate on 10^8 voxels.
  constexpr size_t kBlock = 4096;
  for (size_t i0 = 0; i0 < a.size(); i0 += kBlock) {
    const size_t i1 = std::min(a.size(), i0 + kBlock);
    double s = 0;
    for (size_t i = i0; i < i1; ++i) {
      const double bv = m.identity ? static_cast<double>(b[i]) : static_cast<double>(b[i]) * m.scale + m.shift;
      const double d = static_cast<double>(a[i]) - bv;
      if (!std::isfinite(d)) {  // a NaN would vanish from std::max and poison the sum
        ++out.nonfinite;
        continue;
      }
      s += d * d;
      out.max_abs = std::max(out.max_abs, std::abs(d));
    }
    out.sum_sq += s;
  }
}

template <typename A>
void AccumulateAny(std::span<const A> a, const Study& b, int64_t t, const Mapping& m, Sums& out) {
  switch (b.type()) {
    case VoxelType::kU8: Accumulate(a, b.Frame<uint8_t>(t), m, out); break;
    case VoxelType::kI16: Accumulate(a, b.Frame<int16_t>(t), m, out); break;
    case VoxelType::kU16: Accumulate(a, b.Frame<uint16_t>(t), m, out); break;
    case VoxelType::kF32: Accumulate(a, b.Frame<float>(t), m, out); break;
  }
}

Sums FrameSums(const Study& a, const Study& b, int64_t t, const Mapping& m) {
  Sums out;
  switch (a.type()) {
    case VoxelType::kU8: AccumulateAny(a.Frame<uint8_t>(t), b, t, m, out); break;
    case VoxelType::kI16: AccumulateAny(a.Frame<int16_t>(t), b, t, m, out); break;
    case VoxelType::kU16: AccumulateAny(a.Frame<uint16_t>(t), b, t, m, out); break;
    case VoxelType::kF32: AccumulateAny(a.Frame<float>(t), b, t, m, out); break;
  }
  return out;
}

// Real value = stored * slope + intercept for each; b's real value in a's stored units.
Mapping MappingOf(const Study& a, const Study& b) {
  Mapping m;
  if (a.rescale_slope == b.rescale_slope && a.rescale_intercept == b.rescale_intercept) return m;
  if (!(a.rescale_slope != 0) || !std::isfinite(a.rescale_slope) || !std::isfinite(b.rescale_slope)) return m;
  m.identity = false;
  m.scale = b.rescale_slope / a.rescale_slope;
  m.shift = (b.rescale_intercept - a.rescale_intercept) / a.rescale_slope;
  return m;
}

VolumeError Finish(const Sums& sums, int64_t n, double range, int bits) {
  VolumeError e;
  e.voxels = n;
  e.nonfinite = sums.nonfinite;
  e.mse = n > 0 ? sums.sum_sq / static_cast<double>(n) : 0;
  e.max_abs_err = sums.max_abs;
  if (sums.nonfinite > 0) e.mse = e.max_abs_err = std::numeric_limits<double>::infinity();
  e.psnr_range_db = Psnr(e.mse, range > 0 ? range : 1.0);
  e.psnr_bits_db = Psnr(e.mse, std::ldexp(1.0, bits) - 1.0);
  return e;
}

absl::Status CheckSameShape(const Study& a, const Study& b) {
  if (!(a.dims() == b.dims())) {
    const Dims& x = a.dims();
    const Dims& y = b.dims();
    return absl::InvalidArgumentError(absl::StrCat("cannot compare a ", x.x, "x", x.y, "x", x.z, "x", x.t,
                                                   " study with a ", y.x, "x", y.y, "x", y.z, "x", y.t, " one"));
  }
  return absl::OkStatus();
}

}  // namespace

double Psnr(double mse, double peak) {
  if (mse <= 0) return std::numeric_limits<double>::infinity();
  return 10.0 * std::log10(peak * peak / mse);
}

absl::StatusOr<VolumeError> CompareFrames(const Study& original, const Study& reconstruction, int64_t t) {
  if (auto s = CheckSameShape(original, reconstruction); !s.ok()) return s;
  if (t < 0 || t >= original.dims().t) {
    return absl::OutOfRangeError(absl::StrCat("frame ", t, " outside 0..", original.dims().t - 1));
  }
  const Sums sums = FrameSums(original, reconstruction, t, MappingOf(original, reconstruction));
  const auto [lo, hi] = original.StoredRange();
  return Finish(sums, original.dims().VoxelsPerFrame(), hi - lo, original.bits_stored);
}

absl::StatusOr<StudyError> CompareStudies(const Study& original, const Study& reconstruction) {
  if (auto s = CheckSameShape(original, reconstruction); !s.ok()) return s;
  const auto [lo, hi] = original.StoredRange();
  StudyError out;
  const Mapping m = MappingOf(original, reconstruction);
  Sums total;
  for (int64_t t = 0; t < original.dims().t; ++t) {
    const Sums sums = FrameSums(original, reconstruction, t, m);
    out.frames.push_back(Finish(sums, original.dims().VoxelsPerFrame(), hi - lo, original.bits_stored));
    total.sum_sq += sums.sum_sq;
    total.max_abs = std::max(total.max_abs, sums.max_abs);
    total.nonfinite += sums.nonfinite;
  }
  out.total = Finish(total, original.dims().VoxelsPerFrame() * original.dims().t, hi - lo, original.bits_stored);
  return out;
}

absl::StatusOr<ImageError> CompareImages(const ImageView& ref, const ImageView& test, double threshold,
                                         int color_levels) {
  if (ref.width != test.width || ref.height != test.height || ref.channels != test.channels) {
    return absl::InvalidArgumentError(absl::StrCat("cannot compare a ", ref.width, "x", ref.height, "x",
                                                   ref.channels, " image with a ", test.width, "x",
                                                   test.height, "x", test.channels, " one"));
  }
  if (ref.channels < 1 || ref.channels > 4 || color_levels < 2) {
    return absl::InvalidArgumentError(absl::StrCat("unsupported image: ", ref.channels, " channels"));
  }
  const size_t n = static_cast<size_t>(ref.width) * ref.height;
  if (ref.pixels.size() < n * ref.channels || test.pixels.size() < n * test.channels) {
    return absl::InvalidArgumentError("image buffer smaller than its size says");
  }
  const int colour = ref.channels >= 3 ? 3 : 1;  // channels compared (alpha skipped)
  double sum_d = 0, sum_h = 0, sum_sq = 0, max_abs = 0;
  for (size_t i = 0; i < n; ++i) {
    double d = 0;
    for (int c = 0; c < colour; ++c) {
      const double diff = std::abs(static_cast<double>(ref.pixels[i * ref.channels + c]) -
                                   static_cast<double>(test.pixels[i * test.channels + c]));
      d += diff;
      sum_sq += diff * diff;
      max_abs = std::max(max_abs, diff);
    }
    // Eq. 2.9: the mean over r, g, b; a grey pixel has r = g = b.
    d /= colour;
    sum_d += d;
    sum_h += std::max(0.0, d - threshold);  // eq. 2.10
  }
  ImageError e;
  e.e_a = sum_d / (color_levels - 1);
  e.e_t = sum_h / (color_levels - 1);
  e.max_abs_err = max_abs;
  e.psnr_db = Psnr(n > 0 ? sum_sq / static_cast<double>(n * colour) : 0, color_levels - 1);
  return e;
}

}  // namespace voxcast
