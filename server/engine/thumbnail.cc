#include "server/engine/thumbnail.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "server/render/image_io.h"

namespace voxcast {
namespace {

// The real values (stored * slope + intercept) of slice `z` of frame 0, in index order.
std::vector<double> SliceValues(const Study& study, int64_t z) {
  const Dims& d = study.dims();
  std::vector<double> v;
  v.reserve(static_cast<size_t>(d.x * d.y));
  for (int64_t y = 0; y < d.y; ++y) {
    for (int64_t x = 0; x < d.x; ++x) {
      v.push_back(study.StoredValue(x, y, z, 0) * study.rescale_slope + study.rescale_intercept);
    }
  }
  return v;
}

// The `percent`-th percentile of `v` by nearest rank: the value of rank ceil(percent * n /
// 100) in ascending order (reorders `v`).
double Percentile(std::vector<double>& v, int percent) {
  const size_t n = v.size();
  const size_t rank = std::max<size_t>(1, (static_cast<size_t>(percent) * n + 99) / 100);
  auto at = v.begin() + static_cast<std::ptrdiff_t>(rank - 1);
  std::nth_element(v.begin(), at, v.end());
  return *at;
}

// A window of the linear VOI function.
struct VoiWindow {
  double centre = 0, width = 1;  // width >= 1
};

// `value` through the linear VOI function of `w` (PS3.3 C.11.2.1.2.1, y_min 0, y_max
// 255), rounded to the nearest level. A width of 1 is a threshold at centre - 0.5.
uint8_t ApplyVoi(double value, const VoiWindow& w) {
  const double c = w.centre - 0.5, half = (w.width - 1) / 2;
  if (value <= c - half) return 0;
  if (value > c + half) return 255;
  const double y = ((value - c) / (w.width - 1) + 0.5) * 255;
  return static_cast<uint8_t>(std::clamp(std::floor(y + 0.5), 0.0, 255.0));
}

// The thumbnail's window for a slice of `values` (a copy: the percentiles reorder it).
VoiWindow WindowOf(const Study& study, std::vector<double> values) {
  // CT in Hounsfield units: the soft-tissue window every viewer opens with.
  if (study.modality == "CT") return VoiWindow{40, 400};
  // Elsewhere the units are arbitrary: the slice's own range, without the outliers.
  const double lo = Percentile(values, 1);
  const double hi = Percentile(values, 99);
  return VoiWindow{(lo + hi) / 2 + 0.5, hi - lo + 1};
}

}  // namespace

std::pair<int, int> ThumbnailSize(int64_t width, int64_t height) {
  const int64_t longest = std::max(width, height);
  if (longest <= kThumbnailSide) return {static_cast<int>(width), static_cast<int>(height)};
  auto scaled = [&](int64_t side) {
    return static_cast<int>(std::max<int64_t>(1, (side * kThumbnailSide + longest / 2) / longest));
  };
  return {scaled(width), scaled(height)};
}

absl::StatusOr<GreyImage> ThumbnailPixels(const Study& study) {
  const Dims& d = study.dims();
  if (!study.has_voxels() || d.VoxelsPerFrame() <= 0 || d.t <= 0) {
    return absl::InvalidArgumentError("thumbnail: the study has no voxels");
  }
  const int64_t z = d.z / 2;
  std::vector<double> values = SliceValues(study, z);
  const VoiWindow window = WindowOf(study, values);
  std::vector<uint8_t> windowed(values.size());
  for (size_t i = 0; i < values.size(); ++i) windowed[i] = ApplyVoi(values[i], window);

  GreyImage out;
  std::tie(out.width, out.height) = ThumbnailSize(d.x, d.y);
  out.pixels.resize(static_cast<size_t>(out.width) * out.height);
  for (int j = 0; j < out.height; ++j) {
    const int64_t y0 = j * d.y / out.height, y1 = (j + 1) * d.y / out.height;
    for (int i = 0; i < out.width; ++i) {
      const int64_t x0 = i * d.x / out.width, x1 = (i + 1) * d.x / out.width;
      uint64_t sum = 0;
      for (int64_t y = y0; y < y1; ++y) {
        for (int64_t x = x0; x < x1; ++x) sum += windowed[static_cast<size_t>(y * d.x + x)];
      }
      const uint64_t n = static_cast<uint64_t>((y1 - y0) * (x1 - x0));
      out.pixels[static_cast<size_t>(j) * out.width + i] = static_cast<uint8_t>((sum + n / 2) / n);
    }
  }
  return out;
}

absl::StatusOr<std::string> MakeThumbnailPng(const Study& study) {
  VOXCAST_ASSIGN_OR_RETURN(const GreyImage image, ThumbnailPixels(study));
  return EncodeGreyPng(image.pixels.data(), image.width, image.height);
}

}  // namespace voxcast
