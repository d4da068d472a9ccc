#include "server/engine/thumbnail.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "common/mpr/window.h"
#include "server/render/image_io.h"

namespace voxcast {
namespace {

// The stored values of slice `z` of frame 0, in index order.
std::vector<float> SliceValues(const Study& study, int64_t z) {
  const Dims& d = study.dims();
  std::vector<float> v;
  v.reserve(static_cast<size_t>(d.x * d.y));
  for (int64_t y = 0; y < d.y; ++y) {
    for (int64_t x = 0; x < d.x; ++x) v.push_back(static_cast<float>(study.StoredValue(x, y, z, 0)));
  }
  return v;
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
  // The window a slice of the study opens with (common/mpr/window.h): CT the abdomen
  // preset, anything else the slice's own 1st-99th percentiles.
  const std::vector<float> values = SliceValues(study, z);
  const mpr::Window window = mpr::ChooseSliceWindow(std::nullopt, "", study.modality, values, study.rescale_slope,
                                                    study.rescale_intercept);
  const std::vector<uint8_t> windowed = mpr::GreyPixels(values, window, study.rescale_slope, study.rescale_intercept);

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
