#include "common/volume/internal/jpeg2000.h"

#include <openjpeg.h>

#include <algorithm>
#include <cstring>
#include <memory>

#include "absl/strings/str_cat.h"

namespace voxcast::internal {
namespace {

struct MemoryStream {
  const uint8_t* data;
  size_t size;
  size_t pos = 0;
};

OPJ_SIZE_T Read(void* buffer, OPJ_SIZE_T n, void* user) {
  auto* m = static_cast<MemoryStream*>(user);
  if (m->pos >= m->size) return static_cast<OPJ_SIZE_T>(-1);
  const size_t k = std::min<size_t>(n, m->size - m->pos);
  std::memcpy(buffer, m->data + m->pos, k);
  m->pos += k;
  return k;
}
OPJ_OFF_T Skip(OPJ_OFF_T n, void* user) {
  auto* m = static_cast<MemoryStream*>(user);
  const OPJ_OFF_T room = static_cast<OPJ_OFF_T>(m->size - m->pos);
  const OPJ_OFF_T k = std::clamp<OPJ_OFF_T>(n, -static_cast<OPJ_OFF_T>(m->pos), room);
  m->pos += k;
  return k;
}
OPJ_BOOL Seek(OPJ_OFF_T to, void* user) {
  auto* m = static_cast<MemoryStream*>(user);
  if (to < 0 || static_cast<size_t>(to) > m->size) return OPJ_FALSE;
  m->pos = static_cast<size_t>(to);
  return OPJ_TRUE;
}
void Quiet(const char*, void*) {}

}  // namespace

absl::Status DecodeJpeg2000(const uint8_t* data, size_t size, int rows, int cols, int bits_allocated,
                            std::vector<uint8_t>& out, const std::string& what) {
  if (size < 4) return absl::DataLossError(absl::StrCat(what, ": empty JPEG 2000 fragment"));
  // A JP2 file starts with the signature box; a bare codestream with SOC (FF 4F).
  const bool jp2 = size >= 12 && data[0] == 0 && data[1] == 0 && data[2] == 0 && data[3] == 0x0c;
  std::unique_ptr<opj_codec_t, void (*)(opj_codec_t*)> codec(opj_create_decompress(jp2 ? OPJ_CODEC_JP2 : OPJ_CODEC_J2K),
                                                            opj_destroy_codec);
  opj_set_error_handler(codec.get(), Quiet, nullptr);
  opj_set_warning_handler(codec.get(), Quiet, nullptr);
  opj_set_info_handler(codec.get(), Quiet, nullptr);
  opj_dparameters_t params;
  opj_set_default_decoder_parameters(&params);
  if (!opj_setup_decoder(codec.get(), &params)) return absl::InternalError("OpenJPEG setup failed");
  MemoryStream mem{data, size};
  std::unique_ptr<opj_stream_t, void (*)(opj_stream_t*)> stream(opj_stream_create(1 << 16, OPJ_TRUE), opj_stream_destroy);
  opj_stream_set_user_data(stream.get(), &mem, nullptr);
  opj_stream_set_user_data_length(stream.get(), size);
  opj_stream_set_read_function(stream.get(), Read);
  opj_stream_set_skip_function(stream.get(), Skip);
  opj_stream_set_seek_function(stream.get(), Seek);
  opj_image_t* raw = nullptr;
  if (!opj_read_header(stream.get(), codec.get(), &raw) || raw == nullptr) {
    if (raw) opj_image_destroy(raw);
    return absl::DataLossError(absl::StrCat(what, ": corrupt JPEG 2000 header"));
  }
  std::unique_ptr<opj_image_t, void (*)(opj_image_t*)> image(raw, opj_image_destroy);
  if (image->numcomps != 1) {
    return absl::UnimplementedError(absl::StrCat(what, ": JPEG 2000 with ", image->numcomps, " components"));
  }
  if (static_cast<int>(image->x1 - image->x0) != cols || static_cast<int>(image->y1 - image->y0) != rows) {
    return absl::DataLossError(absl::StrCat(what, ": JPEG 2000 image is ", image->x1 - image->x0, "x",
                                            image->y1 - image->y0, ", the header says ", cols, "x", rows));
  }
  if (!opj_decode(codec.get(), stream.get(), image.get()) || !opj_end_decompress(codec.get(), stream.get())) {
    return absl::DataLossError(absl::StrCat(what, ": corrupt JPEG 2000 data"));
  }
  const opj_image_comp_t& c = image->comps[0];
  if (c.data == nullptr || static_cast<int>(c.w) != cols || static_cast<int>(c.h) != rows) {
    return absl::DataLossError(absl::StrCat(what, ": JPEG 2000 component size mismatch"));
  }
  const size_t n = static_cast<size_t>(rows) * cols;
  const size_t bytes = static_cast<size_t>(bits_allocated / 8);
  const size_t at = out.size();
  out.resize(at + n * bytes);
  for (size_t i = 0; i < n; ++i) {
    const uint32_t w = static_cast<uint32_t>(c.data[i]);
    for (size_t b = 0; b < bytes; ++b) out[at + i * bytes + b] = static_cast<uint8_t>(w >> (8 * b));
  }
  return absl::OkStatus();
}

}  // namespace voxcast::internal
