#include "server/render/image_io.h"

#include <png.h>
#include <webp/decode.h>
#include <webp/encode.h>
#include <zlib.h>
// jpeglib.h needs FILE and size_t declared first.
#include <cstdio>
#include <jpeglib.h>

#include <Imath/half.h>
#include <OpenEXR/ImfChannelList.h>
#include <OpenEXR/ImfFrameBuffer.h>
#include <OpenEXR/ImfHeader.h>
#include <OpenEXR/ImfIO.h>
#include <OpenEXR/ImfOutputFile.h>
#include <OpenEXR/ImfStdIO.h>

#include <algorithm>
#include <cfloat>
#include <csetjmp>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <memory>

#include "absl/strings/ascii.h"
#include "absl/strings/escaping.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"

namespace voxcast {

// ---- Background ---------------------------------------------------------------------------

absl::StatusOr<FrameBackground> ParseFrameBackground(absl::string_view text) {
  FrameBackground bg;
  if (text.empty()) return bg;
  if (absl::EqualsIgnoreCase(text, "transparent")) {
    bg.transparent = true;
    return bg;
  }
  uint32_t rgb = 0;
  if (text.size() == 7 && text[0] == '#' &&
      std::all_of(text.begin() + 1, text.end(), [](char c) { return absl::ascii_isxdigit(static_cast<unsigned char>(c)); }) &&
      absl::SimpleHexAtoi(text.substr(1), &rgb)) {
    bg.r = static_cast<uint8_t>(rgb >> 16), bg.g = static_cast<uint8_t>(rgb >> 8), bg.b = static_cast<uint8_t>(rgb);
    return bg;
  }
  return absl::InvalidArgumentError(absl::StrCat("background '", absl::CEscape(text.substr(0, 32)),
                                                 "': use #RRGGBB (e.g. #000000) or transparent"));
}

std::string FrameBackgroundName(const FrameBackground& bg) {
  if (bg.transparent) return "transparent";
  return absl::StrFormat("#%02X%02X%02X", bg.r, bg.g, bg.b);
}

// ---- 8-bit pixels ---------------------------------------------------------------------------

namespace {

bool HasPixels(const RenderImage& image) {
  return image.width > 0 && image.height > 0 &&
         image.rgba.size() == static_cast<size_t>(image.width) * static_cast<size_t>(image.height) * 4;
}

absl::Status CheckPixels(const RenderImage& image, const char* codec) {
  if (HasPixels(image)) return absl::OkStatus();
  return absl::InvalidArgumentError(absl::StrCat(codec, ": image ", image.width, "x", image.height, " with ",
                                                 image.rgba.size(), " values has no pixels or a wrong size"));
}

// 0..1, with NaN as 0, without a branch (std::max(0, v) is `0 < v ? v : 0`, false for NaN).
// Unlike RenderImage::ToRgba8, +infinity saturates to 1.
inline float Unit(float v) { return std::min(1.0f, std::max(0.0f, v)); }
// 0..255 (a sum that may pass 255 where colour exceeds coverage) to the nearest level, halves up.
inline uint8_t Level(float v255) { return static_cast<uint8_t>(std::min(v255, 255.0f) + 0.5f); }

// Rows [y0, y1) of the image, RGB over (r, g, b), into `out` (3 bytes a pixel).
void RowsRgbOver(const RenderImage& image, int y0, int y1, const float bg[3], uint8_t* out) {
  const float* p = image.rgba.data() + static_cast<size_t>(y0) * image.width * 4;
  const size_t n = static_cast<size_t>(y1 - y0) * image.width;
  for (size_t i = 0; i < n; ++i, p += 4, out += 3) {
    const float k = 1.0f - Unit(p[3]);
    out[0] = Level(255.0f * Unit(p[0]) + k * bg[0]);
    out[1] = Level(255.0f * Unit(p[1]) + k * bg[1]);
    out[2] = Level(255.0f * Unit(p[2]) + k * bg[2]);
  }
}

void RowsStraightRgba(const RenderImage& image, int y0, int y1, uint8_t* out) {
  const float* p = image.rgba.data() + static_cast<size_t>(y0) * image.width * 4;
  const size_t n = static_cast<size_t>(y1 - y0) * image.width;
  for (size_t i = 0; i < n; ++i, p += 4, out += 4) {
    const float a = Unit(p[3]);
    const uint8_t a8 = Level(255.0f * a);
    out[3] = a8;
    if (a8 == 0) {  // A < 1/510: nothing shows; no colour to recover
      out[0] = out[1] = out[2] = 0;
      continue;
    }
    const float s = 255.0f / a;  // a >= 1/510 here
    out[0] = Level(Unit(p[0]) * s);
    out[1] = Level(Unit(p[1]) * s);
    out[2] = Level(Unit(p[2]) * s);
  }
}

// The background as 0..255 floats; transparent composites over black.
void BackgroundLevels(const FrameBackground& bg, float out[3]) {
  out[0] = bg.transparent ? 0.0f : bg.r;
  out[1] = bg.transparent ? 0.0f : bg.g;
  out[2] = bg.transparent ? 0.0f : bg.b;
}

}  // namespace

void ToRgb8Over(const RenderImage& image, uint8_t r, uint8_t g, uint8_t b, uint8_t* out) {
  if (!HasPixels(image)) return;
  const float bg[3] = {static_cast<float>(r), static_cast<float>(g), static_cast<float>(b)};
  RowsRgbOver(image, 0, image.height, bg, out);
}

void ToStraightRgba8(const RenderImage& image, uint8_t* out) {
  if (HasPixels(image)) RowsStraightRgba(image, 0, image.height, out);
}

// ---- JPEG -----------------------------------------------------------------------------------

namespace {
struct JpegError {
  jpeg_error_mgr mgr;
  std::jmp_buf jump;
  char message[JMSG_LENGTH_MAX];
};
void OnJpegError(j_common_ptr c) {
  auto* e = reinterpret_cast<JpegError*>(c->err);
  (*c->err->format_message)(c, e->message);
  std::longjmp(e->jump, 1);
}
void OnJpegMessage(j_common_ptr, int) {}  // warnings: libjpeg would print them to stderr

// Rows converted and handed to the compressor together: one iMCU row of 4:2:0 (16 rows).
constexpr int kJpegRows = 16;

// All state the error path needs lives outside this function's frame (the longjmp target).
bool CompressJpeg(jpeg_compress_struct& c, JpegError& err, const RenderImage& image, const JpegSettings& s,
                  const float bg[3], uint8_t* rows, unsigned char** mem, unsigned long* mem_size) {
  if (setjmp(err.jump)) return false;
  jpeg_create_compress(&c);
  jpeg_mem_dest(&c, mem, mem_size);
  c.image_width = static_cast<JDIMENSION>(image.width);
  c.image_height = static_cast<JDIMENSION>(image.height);
  c.input_components = 3;
  c.in_color_space = JCS_RGB;
  jpeg_set_defaults(&c);
  jpeg_set_quality(&c, std::clamp(s.quality, 1, 100), TRUE);
  c.dct_method = s.fast_dct ? JDCT_IFAST : JDCT_ISLOW;
  c.optimize_coding = s.optimize ? TRUE : FALSE;
  // jpeg_set_defaults gives luma 2x2 (4:2:0); 1x1 is 4:4:4.
  c.comp_info[0].h_samp_factor = c.comp_info[0].v_samp_factor = s.subsample ? 2 : 1;
  jpeg_start_compress(&c, TRUE);
  JSAMPROW pointers[kJpegRows];
  while (c.next_scanline < c.image_height) {
    const int y0 = static_cast<int>(c.next_scanline);
    const int y1 = std::min(y0 + kJpegRows, image.height);
    RowsRgbOver(image, y0, y1, bg, rows);
    for (int y = y0; y < y1; ++y) pointers[y - y0] = rows + static_cast<size_t>(y - y0) * image.width * 3;
    jpeg_write_scanlines(&c, pointers, static_cast<JDIMENSION>(y1 - y0));
  }
  jpeg_finish_compress(&c);
  return true;
}

}  // namespace

JpegSettings JpegSettingsFor(int quality) {
  JpegSettings s;
  s.quality = quality;
  s.fast_dct = false;
  s.subsample = quality < 90;
  return s;
}

absl::StatusOr<std::string> EncodeJpeg(const RenderImage& image, const JpegSettings& settings,
                                       const FrameBackground& background) {
  if (absl::Status s = CheckPixels(image, "JPEG"); !s.ok()) return s;
  if (image.width > JPEG_MAX_DIMENSION || image.height > JPEG_MAX_DIMENSION) {
    return absl::InvalidArgumentError(absl::StrCat("JPEG: image ", image.width, "x", image.height,
                                                   " exceeds its largest side, ", JPEG_MAX_DIMENSION));
  }
  float bg[3];
  BackgroundLevels(background, bg);
  std::unique_ptr<uint8_t[]> rows(new uint8_t[static_cast<size_t>(kJpegRows) * image.width * 3]);
  jpeg_compress_struct c{};
  JpegError err{};
  c.err = jpeg_std_error(&err.mgr);
  err.mgr.error_exit = OnJpegError;
  err.mgr.emit_message = OnJpegMessage;
  unsigned char* mem = nullptr;
  unsigned long mem_size = 0;
  const bool ok = CompressJpeg(c, err, image, settings, bg, rows.get(), &mem, &mem_size);
  std::string out = ok ? std::string(reinterpret_cast<char*>(mem), mem_size) : std::string();
  jpeg_destroy_compress(&c);
  std::free(mem);
  if (!ok) return absl::InternalError(absl::StrCat("JPEG encoding failed: ", err.message));
  return out;
}

absl::StatusOr<std::string> EncodeJpeg(const RenderImage& image, int quality, const FrameBackground& background) {
  return EncodeJpeg(image, JpegSettingsFor(quality), background);
}

namespace {

bool DecompressJpeg(jpeg_decompress_struct& d, JpegError& err, absl::string_view bytes, Rgba8Image& out) {
  if (setjmp(err.jump)) return false;
  jpeg_create_decompress(&d);
  jpeg_mem_src(&d, reinterpret_cast<const unsigned char*>(bytes.data()), static_cast<unsigned long>(bytes.size()));
  jpeg_read_header(&d, TRUE);
  d.out_color_space = JCS_EXT_RGBA;  // libjpeg-turbo: alpha 255
  jpeg_start_decompress(&d);
  out.width = static_cast<int>(d.output_width);
  out.height = static_cast<int>(d.output_height);
  out.rgba.resize(static_cast<size_t>(out.width) * out.height * 4);
  while (d.output_scanline < d.output_height) {
    JSAMPROW row = &out.rgba[static_cast<size_t>(d.output_scanline) * out.width * 4];
    jpeg_read_scanlines(&d, &row, 1);
  }
  jpeg_finish_decompress(&d);
  return true;
}

}  // namespace

absl::StatusOr<Rgba8Image> DecodeJpeg(absl::string_view bytes) {
  jpeg_decompress_struct d{};
  JpegError err{};
  d.err = jpeg_std_error(&err.mgr);
  err.mgr.error_exit = OnJpegError;
  err.mgr.emit_message = OnJpegMessage;
  Rgba8Image out;
  const bool ok = !bytes.empty() && DecompressJpeg(d, err, bytes, out);
  jpeg_destroy_decompress(&d);
  if (!ok) return absl::DataLossError(absl::StrCat("JPEG data unreadable: ", bytes.empty() ? "no bytes" : err.message));
  return out;
}

// ---- PNG ------------------------------------------------------------------------------------

namespace {

struct PngWrite {
  std::string* out;
  char message[256];
};
void OnPngError(png_structp png, png_const_charp message) {
  auto* w = static_cast<PngWrite*>(png_get_error_ptr(png));
  std::snprintf(w->message, sizeof(w->message), "%s", message);
  png_longjmp(png, 1);
}
void OnPngWarning(png_structp, png_const_charp) {}
void PngToString(png_structp png, png_bytep data, png_size_t n) {
  static_cast<PngWrite*>(png_get_error_ptr(png))->out->append(reinterpret_cast<const char*>(data), n);
}
void PngFlush(png_structp) {}

int PngFilterMask(int filter) {
  switch (filter) {
    case 0: return PNG_FILTER_NONE;
    case 1: return PNG_FILTER_SUB;
    case 2: return PNG_FILTER_UP;
    case 3: return PNG_FILTER_AVG;
    case 4: return PNG_FILTER_PAETH;
    default: return PNG_ALL_FILTERS;
  }
}

// Output to the string, the 8-bit header of `color_type` and the settings, then the header
// written: what every PNG encoder here starts with (inside its own setjmp).
void StartPng(png_structp png, png_infop info, int width, int height, int color_type, const PngSettings& s) {
  png_set_write_fn(png, nullptr, PngToString, PngFlush);
  png_set_IHDR(png, info, static_cast<png_uint_32>(width), static_cast<png_uint_32>(height), 8, color_type,
               PNG_INTERLACE_NONE, PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
  png_set_compression_level(png, s.level < 0 ? Z_DEFAULT_COMPRESSION : std::min(s.level, 9));
  if (s.rle) png_set_compression_strategy(png, Z_RLE);
  png_set_filter(png, PNG_FILTER_TYPE_BASE, PngFilterMask(s.filter));
  png_write_info(png, info);
}

// The bytes `compress` writes (its own setjmp and rows; false after a libpng error) on a
// fresh write struct, `reserve` bytes reserved.
template <typename Compress>
absl::StatusOr<std::string> PngBytes(size_t reserve, Compress compress) {
  std::string out;
  PngWrite w{&out, {}};
  png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, &w, OnPngError, OnPngWarning);
  if (!png) return absl::InternalError("PNG encoding failed: no memory for libpng");
  png_infop info = png_create_info_struct(png);
  if (!info) {
    png_destroy_write_struct(&png, nullptr);
    return absl::InternalError("PNG encoding failed: no memory for libpng");
  }
  out.reserve(reserve);
  const bool ok = compress(png, info);
  png_destroy_write_struct(&png, &info);
  if (!ok) return absl::InternalError(absl::StrCat("PNG encoding failed: ", w.message));
  return out;
}

bool CompressPng(png_structp png, png_infop info, const RenderImage& image, const PngSettings& s,
                 const FrameBackground& background, uint8_t* row) {
  if (setjmp(png_jmpbuf(png))) return false;
  const bool alpha = background.transparent;
  StartPng(png, info, image.width, image.height, alpha ? PNG_COLOR_TYPE_RGB_ALPHA : PNG_COLOR_TYPE_RGB, s);
  float bg[3];
  BackgroundLevels(background, bg);
  for (int y = 0; y < image.height; ++y) {
    if (alpha) RowsStraightRgba(image, y, y + 1, row);
    else RowsRgbOver(image, y, y + 1, bg, row);
    png_write_row(png, row);
  }
  png_write_end(png, nullptr);
  return true;
}

}  // namespace

absl::StatusOr<std::string> EncodePng(const RenderImage& image, const PngSettings& settings,
                                      const FrameBackground& background) {
  if (absl::Status s = CheckPixels(image, "PNG"); !s.ok()) return s;
  std::unique_ptr<uint8_t[]> row(new uint8_t[static_cast<size_t>(image.width) * 4]);
  return PngBytes(static_cast<size_t>(image.width) * image.height, [&](png_structp png, png_infop info) {
    return CompressPng(png, info, image, settings, background, row.get());
  });
}

absl::StatusOr<std::string> EncodePng(const RenderImage& image, const FrameBackground& background) {
  return EncodePng(image, PngSettings{}, background);
}

namespace {
absl::StatusOr<Rgba8Image> FinishPngRead(png_image& p, const std::string& what) {
  p.format = PNG_FORMAT_RGBA;
  Rgba8Image out;
  out.width = static_cast<int>(p.width);
  out.height = static_cast<int>(p.height);
  out.rgba.resize(PNG_IMAGE_SIZE(p));
  if (!png_image_finish_read(&p, nullptr, out.rgba.data(), 0, nullptr)) {
    png_image_free(&p);
    return absl::DataLossError(absl::StrCat(what, ": PNG data unreadable (", p.message, ")"));
  }
  return out;
}
}  // namespace

absl::StatusOr<Rgba8Image> ReadPng(const std::string& path) {
  png_image p{};
  p.version = PNG_IMAGE_VERSION;
  if (!png_image_begin_read_from_file(&p, path.c_str())) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": not a readable PNG (", p.message, ")"));
  }
  return FinishPngRead(p, path);
}

absl::StatusOr<Rgba8Image> DecodePng(absl::string_view bytes) {
  png_image p{};
  p.version = PNG_IMAGE_VERSION;
  if (bytes.empty() || !png_image_begin_read_from_memory(&p, bytes.data(), bytes.size())) {
    return absl::DataLossError(absl::StrCat("not a readable PNG (", bytes.empty() ? "no bytes" : p.message, ")"));
  }
  return FinishPngRead(p, "PNG bytes");
}

// ---- WebP -----------------------------------------------------------------------------------

WebpSettings WebpSettingsFor(int quality, bool lossless) {
  WebpSettings s;
  s.quality = quality;
  s.lossless = lossless;
  s.effort = 0;
  return s;
}

absl::StatusOr<std::string> EncodeWebp(const RenderImage& image, const WebpSettings& settings,
                                       const FrameBackground& background) {
  if (absl::Status s = CheckPixels(image, "WebP"); !s.ok()) return s;
  if (image.width > WEBP_MAX_DIMENSION || image.height > WEBP_MAX_DIMENSION) {
    return absl::InvalidArgumentError(absl::StrCat("WebP: image ", image.width, "x", image.height,
                                                   " exceeds its largest side, ", WEBP_MAX_DIMENSION));
  }
  WebPConfig config;
  if (!WebPConfigInit(&config)) return absl::InternalError("WebP: libwebp's version does not match its header");
  if (settings.lossless) {
    if (!WebPConfigLosslessPreset(&config, std::clamp(settings.effort, 0, 9))) {
      return absl::InternalError("WebP: lossless preset refused");
    }
  } else {
    config.quality = static_cast<float>(std::clamp(settings.quality, 1, 100));
    config.method = std::clamp(settings.effort, 0, 6);
  }
  // Lossless means what it says: without `exact` libwebp rewrites the colour of pixels whose
  // alpha is 0 to pack them better. Lossy frames need no such care.
  config.exact = settings.lossless ? 1 : 0;
  const bool alpha = background.transparent;
  const int channels = alpha ? 4 : 3;
  std::unique_ptr<uint8_t[]> pixels(new uint8_t[static_cast<size_t>(image.width) * image.height * channels]);
  float bg[3];
  BackgroundLevels(background, bg);
  if (alpha) RowsStraightRgba(image, 0, image.height, pixels.get());
  else RowsRgbOver(image, 0, image.height, bg, pixels.get());

  WebPPicture pic;
  if (!WebPPictureInit(&pic)) return absl::InternalError("WebP: libwebp's version does not match its header");
  pic.width = image.width;
  pic.height = image.height;
  pic.use_argb = settings.lossless ? 1 : 0;  // VP8L works on ARGB, VP8 on YUV: import straight into it
  WebPMemoryWriter writer;
  WebPMemoryWriterInit(&writer);
  pic.writer = WebPMemoryWrite;
  pic.custom_ptr = &writer;
  const int stride = image.width * channels;
  const int imported = alpha ? WebPPictureImportRGBA(&pic, pixels.get(), stride)
                             : WebPPictureImportRGB(&pic, pixels.get(), stride);
  const bool ok = imported && WebPEncode(&config, &pic);
  const int error = pic.error_code;
  WebPPictureFree(&pic);
  std::string out = ok ? std::string(reinterpret_cast<const char*>(writer.mem), writer.size) : std::string();
  WebPMemoryWriterClear(&writer);
  if (!ok) return absl::InternalError(absl::StrCat("WebP encoding failed: libwebp error ", error));
  return out;
}

absl::StatusOr<Rgba8Image> DecodeWebp(absl::string_view bytes) {
  int w = 0, h = 0;
  const auto* data = reinterpret_cast<const uint8_t*>(bytes.data());
  uint8_t* rgba = bytes.empty() ? nullptr : WebPDecodeRGBA(data, bytes.size(), &w, &h);
  if (!rgba) return absl::DataLossError("WebP data unreadable");
  Rgba8Image out;
  out.width = w;
  out.height = h;
  out.rgba.assign(rgba, rgba + static_cast<size_t>(w) * h * 4);
  WebPFree(rgba);
  return out;
}

// ---- OpenEXR --------------------------------------------------------------------------------

namespace {

// OpenEXR output into a string (frames sent over the network, not written to disk).
class StringOStream final : public Imf::OStream {
 public:
  StringOStream() : Imf::OStream("<memory>") {}
  void write(const char c[], int n) override {
    if (pos_ + n > bytes_.size()) bytes_.resize(pos_ + n);
    std::memcpy(&bytes_[pos_], c, n);
    pos_ += n;
  }
  uint64_t tellp() override { return pos_; }
  void seekp(uint64_t pos) override { pos_ = pos; }
  std::string& bytes() { return bytes_; }

 private:
  std::string bytes_;
  uint64_t pos_ = 0;
};

void WriteExrTo(const RenderImage& image, Imf::OStream& stream) {
  const size_t n = static_cast<size_t>(image.width) * image.height;
  std::vector<Imath::half> planes[4];
  for (int c = 0; c < 4; ++c) {
    planes[c].resize(n);
    for (size_t i = 0; i < n; ++i) planes[c][i] = Imath::half(image.rgba[4 * i + c]);
  }
  Imf::Header header(image.width, image.height);
  const char* names[4] = {"R", "G", "B", "A"};
  for (const char* name : names) header.channels().insert(name, Imf::Channel(Imf::HALF));
  const bool depth = image.depth.size() == n;
  if (depth) header.channels().insert("Z", Imf::Channel(Imf::FLOAT));
  Imf::OutputFile file(stream, header);
  Imf::FrameBuffer fb;
  for (int c = 0; c < 4; ++c) {
    fb.insert(names[c], Imf::Slice(Imf::HALF, reinterpret_cast<char*>(planes[c].data()), sizeof(Imath::half),
                                   sizeof(Imath::half) * image.width));
  }
  if (depth) {
    fb.insert("Z", Imf::Slice(Imf::FLOAT, reinterpret_cast<char*>(const_cast<float*>(image.depth.data())),
                              sizeof(float), sizeof(float) * image.width));
  }
  file.setFrameBuffer(fb);
  file.writePixels(image.height);
}

}  // namespace

absl::StatusOr<std::string> EncodeExr(const RenderImage& image) {
  if (absl::Status s = CheckPixels(image, "EXR"); !s.ok()) return s;
  try {
    StringOStream stream;
    WriteExrTo(image, stream);
    return std::move(stream.bytes());
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat("EXR encode failed: ", e.what()));
  }
}

absl::Status WriteExr(const RenderImage& image, const std::string& path) {
  if (absl::Status s = CheckPixels(image, "EXR"); !s.ok()) return s;
  try {
    Imf::StdOFStream stream(path.c_str());
    WriteExrTo(image, stream);
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat(path, ": EXR write failed: ", e.what()));
  }
  return absl::OkStatus();
}

absl::Status WriteImage(const RenderImage& image, const std::string& path, const ImageEncoding& encoding) {
  if (absl::EndsWithIgnoreCase(path, ".exr")) return WriteExr(image, path);
  absl::StatusOr<std::string> bytes;
  if (absl::EndsWithIgnoreCase(path, ".png")) {
    bytes = EncodePng(image, encoding.background);
  } else if (absl::EndsWithIgnoreCase(path, ".jpg") || absl::EndsWithIgnoreCase(path, ".jpeg")) {
    bytes = EncodeJpeg(image, encoding.quality, encoding.background);
  } else if (absl::EndsWithIgnoreCase(path, ".webp")) {
    bytes = EncodeWebp(image, WebpSettingsFor(encoding.quality, encoding.lossless), encoding.background);
  } else {
    return absl::InvalidArgumentError(absl::StrCat(path, ": unknown image type (use .png, .jpg, .webp or .exr)"));
  }
  if (!bytes.ok()) return bytes.status();
  std::ofstream f(path, std::ios::binary | std::ios::trunc);
  f.write(bytes->data(), static_cast<std::streamsize>(bytes->size()));
  if (!f) return absl::PermissionDeniedError(absl::StrCat(path, ": cannot write"));
  return absl::OkStatus();
}

// ---- Greyscale ------------------------------------------------------------------------------

namespace {
bool CompressGreyPng(png_structp png, png_infop info, const uint8_t* pixels, int width, int height) {
  if (setjmp(png_jmpbuf(png))) return false;
  StartPng(png, info, width, height, PNG_COLOR_TYPE_GRAY, PngSettings{});
  for (int y = 0; y < height; ++y) png_write_row(png, pixels + static_cast<size_t>(y) * width);
  png_write_end(png, nullptr);
  return true;
}
}  // namespace

absl::StatusOr<std::string> EncodeGreyPng(const uint8_t* pixels, int width, int height) {
  if (width <= 0 || height <= 0 || pixels == nullptr) {
    return absl::InvalidArgumentError(absl::StrCat("grey PNG: no pixels (", width, "x", height, ")"));
  }
  return PngBytes(static_cast<size_t>(width) * height / 2, [&](png_structp png, png_infop info) {
    return CompressGreyPng(png, info, pixels, width, height);
  });
}

}  // namespace voxcast
