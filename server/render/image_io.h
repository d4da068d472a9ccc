// Rendered images to files and bytes: PNG (8-bit RGBA, libpng), JPEG (libjpeg-turbo, for
// streaming), OpenEXR (half RGBA plus float depth "Z" when present).
#ifndef VOXCAST_SERVER_RENDER_IMAGE_IO_H_
#define VOXCAST_SERVER_RENDER_IMAGE_IO_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "server/render/render_types.h"

namespace voxcast {

absl::StatusOr<std::string> EncodePng(const RenderImage& image);
// RGB over black, quality 1..100.
absl::StatusOr<std::string> EncodeJpeg(const RenderImage& image, int quality = 90);
// Half-float RGBA (premultiplied) plus float "Z" when the image has depth.
absl::StatusOr<std::string> EncodeExr(const RenderImage& image);
absl::Status WriteExr(const RenderImage& image, const std::string& path);

// By extension: .png, .jpg/.jpeg, .exr.
absl::Status WriteImage(const RenderImage& image, const std::string& path);

struct Rgba8Image {
  int width = 0, height = 0;
  std::vector<uint8_t> rgba;
};
// Reads a PNG back (for tests and image comparisons).
absl::StatusOr<Rgba8Image> ReadPng(const std::string& path);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_RENDER_IMAGE_IO_H_
