#include "server/engine/frame_encoding.h"

#include <algorithm>
#include <vector>

#include "server/render/image_io.h"

namespace voxcast {

absl::StatusOr<std::string> EncodeFrame(const RenderImage& image, const RenderCall& call, bool coarse,
                                        FrameFormat& format) {
  format = coarse ? (call.format == FrameFormat::kWebp ? FrameFormat::kWebp : FrameFormat::kJpeg)
           : call.format == FrameFormat::kAuto ? FrameFormat::kPng
                                               : call.format;
  return format == FrameFormat::kJpeg   ? EncodeJpeg(image, call.jpeg_quality, call.background)
         : format == FrameFormat::kWebp ? EncodeWebp(image, WebpSettingsFor(call.jpeg_quality, call.lossless && !coarse),
                                                     call.background)
         : format == FrameFormat::kExr  ? EncodeExr(image)
                                        : EncodePng(image, call.background);
}

RenderImage GreyRenderImage(int width, int height, const std::vector<uint8_t>& grey) {
  RenderImage image;
  image.width = width;
  image.height = height;
  image.rgba.resize(grey.size() * 4);
  for (size_t i = 0; i < grey.size(); ++i) {
    float* px = &image.rgba[4 * i];
    px[0] = px[1] = px[2] = grey[i] / 255.0f;
    px[3] = 1;
  }
  return image;
}

std::optional<mpr::Window> NamedWindow(const RenderCall& call) {
  if (call.view.window && call.view.level) return mpr::Window{*call.view.window, *call.view.level};
  if (call.window_preset.empty() || call.window_preset == "auto") return std::nullopt;
  absl::StatusOr<mpr::WindowPreset> p = mpr::FindWindowPreset(call.window_preset, "CT");
  if (!p.ok()) return std::nullopt;  // validated before: unreachable
  return mpr::Window{p->width, p->centre};
}

std::optional<mpr::Window> AutoWindowProjection(RenderImage& image, std::pair<double, double> range,
                                                const Study& study) {
  const size_t n = static_cast<size_t>(image.width) * image.height;
  const double lo = range.first, span = range.second - range.first;
  auto real = [&](float grey) { return (lo + grey * span) * study.rescale_slope + study.rescale_intercept; };
  std::vector<float> values;
  values.reserve(n);
  for (size_t i = 0; i < n; ++i)
    if (image.rgba[4 * i + 3] > 0) values.push_back(static_cast<float>(real(image.rgba[4 * i] / image.rgba[4 * i + 3])));
  const std::optional<mpr::Window> w = mpr::PercentileWindow(std::move(values));
  if (!w) return std::nullopt;
  for (size_t i = 0; i < n; ++i) {
    float* px = &image.rgba[4 * i];
    if (!(px[3] > 0)) continue;
    // Premultiplied: the grey is scaled by the pixel's coverage (1 for projections).
    const float g = static_cast<float>(mpr::VoiLinear8(real(px[0] / px[3]), *w)) / 255.0f * px[3];
    px[0] = px[1] = px[2] = g;
  }
  return w;
}

}  // namespace voxcast
