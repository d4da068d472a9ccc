// Rendered images to files and bytes: JPEG (libjpeg-turbo) and WebP (libwebp) for
// streaming, PNG (libpng, 8-bit, straight alpha or opaque) and OpenEXR (half RGBA plus
// float depth "Z" when present). The settings each codec uses, and the measurements that
// chose them, are in docs/service.md ("Frame codecs"); `voxcast-server bench frame-codec`
// reproduces them.
#ifndef VOXCAST_SERVER_RENDER_IMAGE_IO_H_
#define VOXCAST_SERVER_RENDER_IMAGE_IO_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "server/render/render_types.h"

namespace voxcast {

// What a frame is composited over before it is encoded: one colour for every format of a
// session, or none (PNG and WebP then keep the coverage as straight alpha; JPEG, which has
// no alpha, is composited over black).
struct FrameBackground {
  bool transparent = false;
  uint8_t r = 0, g = 0, b = 0;  // when not transparent; the default is black
  bool operator==(const FrameBackground&) const = default;
};
// "" (black), "#RRGGBB" (hex, either case) or "transparent". InvalidArgument naming
// `background` otherwise.
absl::StatusOr<FrameBackground> ParseFrameBackground(absl::string_view text);
// "#RRGGBB" or "transparent": what ParseFrameBackground reads back to the same value.
std::string FrameBackgroundName(const FrameBackground& background);

// ---- 8-bit pixels for the encoders (one pass over the float image) ---------------------

// RGB composited over an opaque colour, 3 bytes per pixel: C + (1 - A) * bg, rounded.
void ToRgb8Over(const RenderImage& image, uint8_t r, uint8_t g, uint8_t b, uint8_t* out);
// Straight (un-premultiplied) RGBA, 4 bytes per pixel: C / A and A, each rounded to the
// nearest level (premultiplied (0.25, 0, 0, 0.5) -> (128, 0, 0, 128)); colour 0 where A = 0.
void ToStraightRgba8(const RenderImage& image, uint8_t* out);

// ---- Encoders --------------------------------------------------------------------------
// Each refuses an image with no pixels, or pixels that do not match its size, with
// InvalidArgument; a codec's failure is Internal with the library's message.

// JPEG through libjpeg's API of libjpeg-turbo (its SIMD paths; the TurboJPEG wrapper,
// libturbojpeg, drives the same compressor, see docs/service.md).
struct JpegSettings {
  int quality = 85;         // 1..100
  bool fast_dct = false;    // JDCT_IFAST instead of JDCT_ISLOW
  bool subsample = true;    // 4:2:0 chroma instead of 4:4:4
  bool optimize = false;    // optimised Huffman tables (a second pass)
};
// What a frame at `quality` is encoded with: the accurate integer DCT (with libjpeg-turbo's
// SIMD it is as fast as JDCT_IFAST on a 512^2 frame, within 0.02 ms, and up to 0.6 dB
// better), Huffman tables as they come (optimising them costs 40% more time for 8% fewer
// bytes), 4:2:0 below quality 90, where the frame is for interaction, and 4:4:4 from 90 up
// (+0.3 ms, +20% bytes, +0.5 dB on the chest CT), where colour edges must survive.
JpegSettings JpegSettingsFor(int quality);
absl::StatusOr<std::string> EncodeJpeg(const RenderImage& image, const JpegSettings& settings,
                                       const FrameBackground& background = {});
// Over `background` (transparent: black), at JpegSettingsFor(quality).
absl::StatusOr<std::string> EncodeJpeg(const RenderImage& image, int quality = 85,
                                       const FrameBackground& background = {});

// PNG through libpng: 8-bit RGB over an opaque background, or straight RGBA over none.
inline constexpr int kPngFilterAdaptive = -1;  // libpng's per-row choice among all five
struct PngSettings {
  int level = 1;       // zlib 0..9; -1: zlib's default (6)
  int filter = 2;      // one PNG filter for every row (0 none, 1 sub, 2 up, 3 average, 4 Paeth) or kPngFilterAdaptive
  bool rle = true;     // zlib's Z_RLE strategy (runs only) instead of the default
};
absl::StatusOr<std::string> EncodePng(const RenderImage& image, const PngSettings& settings,
                                      const FrameBackground& background);
// The frame settings (PngSettings{}): the Up filter on every row, then zlib's RLE strategy at
// level 1. Of the filters and levels 1..3 measured (docs/service.md) it is the fastest that
// filters at all, and smaller than level 1's default strategy: 3.3 ms and 95 KB for the
// chest CT's 512^2 DVR frame, where libpng's defaults took 35-52 ms for 113 KB.
absl::StatusOr<std::string> EncodePng(const RenderImage& image, const FrameBackground& background = {});

// WebP through libwebp: lossy (VP8 at `quality`, alpha losslessly beside it when the
// background is transparent) or lossless (VP8L at `method`'s effort).
struct WebpSettings {
  int quality = 85;       // lossy 1..100
  bool lossless = false;
  // Lossy: libwebp's `method`, 0 (fastest) .. 6; lossless: WebPConfigLosslessPreset's
  // level, 0 (fastest) .. 9.
  int effort = 0;
};
// The frame settings: lossy at `quality` and method 0, or lossless at level 0.
WebpSettings WebpSettingsFor(int quality, bool lossless);
absl::StatusOr<std::string> EncodeWebp(const RenderImage& image, const WebpSettings& settings,
                                       const FrameBackground& background = {});

// Half-float RGBA (premultiplied) plus float "Z" when the image has depth.
absl::StatusOr<std::string> EncodeExr(const RenderImage& image);
absl::Status WriteExr(const RenderImage& image, const std::string& path);

// How a file or a frame is encoded besides its type.
struct ImageEncoding {
  int quality = 85;       // JPEG and lossy WebP, 1..100
  bool lossless = false;  // WebP
  FrameBackground background;
};
// By extension: .png, .jpg/.jpeg, .webp, .exr (EXR ignores `encoding`: premultiplied RGBA).
absl::Status WriteImage(const RenderImage& image, const std::string& path, const ImageEncoding& encoding = {});

// ---- Decoders (tests, image comparisons, the codec benchmark) ---------------------------

struct Rgba8Image {
  int width = 0, height = 0;
  std::vector<uint8_t> rgba;  // straight alpha, as stored
};
// Reads a PNG back.
absl::StatusOr<Rgba8Image> ReadPng(const std::string& path);
// From bytes in memory; DataLoss for bytes that are not an image of the kind. JPEG comes
// back with alpha 255.
absl::StatusOr<Rgba8Image> DecodePng(absl::string_view bytes);
absl::StatusOr<Rgba8Image> DecodeJpeg(absl::string_view bytes);
absl::StatusOr<Rgba8Image> DecodeWebp(absl::string_view bytes);

// ---- Greyscale ------------------------------------------------------------------------------

// An 8-bit greyscale PNG of `width` x `height` pixels, row-major from the top (thumbnails,
// slices), at the frame settings (PngSettings{}). InvalidArgument without pixels.
absl::StatusOr<std::string> EncodeGreyPng(const uint8_t* pixels, int width, int height);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_RENDER_IMAGE_IO_H_
