#include "server/render/image_io.h"

#include <png.h>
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

#include <csetjmp>
#include <cstring>
#include <fstream>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"

namespace voxcast {

absl::StatusOr<std::string> EncodePng(const RenderImage& image) {
  const std::vector<uint8_t> rgba = image.ToRgba8();
  png_image p{};
  p.version = PNG_IMAGE_VERSION;
  p.width = static_cast<png_uint_32>(image.width);
  p.height = static_cast<png_uint_32>(image.height);
  p.format = PNG_FORMAT_RGBA;
  png_alloc_size_t size = 0;
  if (!png_image_write_to_memory(&p, nullptr, &size, 0, rgba.data(), 0, nullptr)) {
    return absl::InternalError(absl::StrCat("PNG encoding failed: ", p.message));
  }
  std::string out(size, '\0');
  if (!png_image_write_to_memory(&p, out.data(), &size, 0, rgba.data(), 0, nullptr)) {
    return absl::InternalError(absl::StrCat("PNG encoding failed: ", p.message));
  }
  out.resize(size);
  return out;
}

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
}  // namespace

absl::StatusOr<std::string> EncodeJpeg(const RenderImage& image, int quality) {
  const std::vector<uint8_t> rgba = image.ToRgba8();
  std::vector<uint8_t> rgb(static_cast<size_t>(image.width) * image.height * 3);
  for (size_t i = 0, n = rgb.size() / 3; i < n; ++i) {
    rgb[3 * i] = rgba[4 * i];
    rgb[3 * i + 1] = rgba[4 * i + 1];
    rgb[3 * i + 2] = rgba[4 * i + 2];
  }
  jpeg_compress_struct c{};
  JpegError err{};
  c.err = jpeg_std_error(&err.mgr);
  err.mgr.error_exit = OnJpegError;
  unsigned char* mem = nullptr;
  unsigned long mem_size = 0;
  if (setjmp(err.jump)) {
    jpeg_destroy_compress(&c);
    std::free(mem);
    return absl::InternalError(absl::StrCat("JPEG encoding failed: ", err.message));
  }
  jpeg_create_compress(&c);
  jpeg_mem_dest(&c, &mem, &mem_size);
  c.image_width = static_cast<JDIMENSION>(image.width);
  c.image_height = static_cast<JDIMENSION>(image.height);
  c.input_components = 3;
  c.in_color_space = JCS_RGB;
  jpeg_set_defaults(&c);
  jpeg_set_quality(&c, std::clamp(quality, 1, 100), TRUE);
  jpeg_start_compress(&c, TRUE);
  while (c.next_scanline < c.image_height) {
    JSAMPROW row = &rgb[static_cast<size_t>(c.next_scanline) * image.width * 3];
    jpeg_write_scanlines(&c, &row, 1);
  }
  jpeg_finish_compress(&c);
  std::string out(reinterpret_cast<char*>(mem), mem_size);
  jpeg_destroy_compress(&c);
  std::free(mem);
  return out;
}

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
  if (image.width <= 0 || image.height <= 0 || image.rgba.size() != static_cast<size_t>(image.width) * image.height * 4) {
    return absl::InvalidArgumentError("EXR: image is empty or its pixels do not match its size");
  }
  try {
    StringOStream stream;
    WriteExrTo(image, stream);
    return std::move(stream.bytes());
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat("EXR encode failed: ", e.what()));
  }
}

absl::Status WriteExr(const RenderImage& image, const std::string& path) {
  try {
    Imf::StdOFStream stream(path.c_str());
    WriteExrTo(image, stream);
  } catch (const std::exception& e) {
    return absl::InternalError(absl::StrCat(path, ": EXR write failed: ", e.what()));
  }
  return absl::OkStatus();
}

absl::Status WriteImage(const RenderImage& image, const std::string& path) {
  if (absl::EndsWithIgnoreCase(path, ".exr")) return WriteExr(image, path);
  absl::StatusOr<std::string> bytes;
  if (absl::EndsWithIgnoreCase(path, ".png")) bytes = EncodePng(image);
  else if (absl::EndsWithIgnoreCase(path, ".jpg") || absl::EndsWithIgnoreCase(path, ".jpeg")) bytes = EncodeJpeg(image);
  else return absl::InvalidArgumentError(absl::StrCat(path, ": unknown image type (use .png, .jpg or .exr)"));
  if (!bytes.ok()) return bytes.status();
  std::ofstream f(path, std::ios::binary | std::ios::trunc);
  f.write(bytes->data(), static_cast<std::streamsize>(bytes->size()));
  if (!f) return absl::PermissionDeniedError(absl::StrCat(path, ": cannot write"));
  return absl::OkStatus();
}

absl::StatusOr<Rgba8Image> ReadPng(const std::string& path) {
  png_image p{};
  p.version = PNG_IMAGE_VERSION;
  if (!png_image_begin_read_from_file(&p, path.c_str())) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": not a readable PNG (", p.message, ")"));
  }
  p.format = PNG_FORMAT_RGBA;
  Rgba8Image out;
  out.width = static_cast<int>(p.width);
  out.height = static_cast<int>(p.height);
  out.rgba.resize(PNG_IMAGE_SIZE(p));
  if (!png_image_finish_read(&p, nullptr, out.rgba.data(), 0, nullptr)) {
    return absl::DataLossError(absl::StrCat(path, ": PNG data unreadable (", p.message, ")"));
  }
  return out;
}

}  // namespace voxcast
