#include "common/volume/internal/siemens_csa.h"

#include <cstring>
#include <string>
#include <vector>

#include "absl/strings/ascii.h"
#include "absl/strings/numbers.h"

namespace voxcast {
namespace {

bool ReadU32(const uint8_t* data, size_t size, size_t at, uint32_t& v) {
  if (at + 4 > size) return false;
  v = uint32_t{data[at]} | uint32_t{data[at + 1]} << 8 | uint32_t{data[at + 2]} << 16 |
      uint32_t{data[at + 3]} << 24;
  return true;
}

}  // namespace

// Layout: "SV10" 04 03 02 01, uint32 tag count, uint32 (77); per tag: name[64], int32 vm,
// vr[4], int32 syngodt, int32 item count, int32 (77|205); per item: 4 x int32 whose second
// is the value length, then the value padded to a multiple of 4.
SiemensCsa ParseSiemensCsa(const uint8_t* data, size_t size) {
  SiemensCsa out;
  if (!data || size < 16 || std::memcmp(data, "SV10", 4) != 0) return out;
  uint32_t ntags = 0;
  if (!ReadU32(data, size, 8, ntags) || ntags > 1000) return out;
  size_t at = 16;
  for (uint32_t t = 0; t < ntags; ++t) {
    if (at + 84 > size) return out;
    const char* name_ptr = reinterpret_cast<const char*>(data + at);
    const std::string name(name_ptr, strnlen(name_ptr, 64));
    uint32_t nitems = 0;
    ReadU32(data, size, at + 76, nitems);
    at += 84;
    if (nitems > 10000) return out;
    std::vector<std::string> values;
    for (uint32_t i = 0; i < nitems; ++i) {
      uint32_t len = 0;
      if (!ReadU32(data, size, at + 4, len)) return out;
      at += 16;
      if (len > size || at + len > size) return out;
      values.emplace_back(reinterpret_cast<const char*>(data + at), strnlen(reinterpret_cast<const char*>(data + at), len));
      at += (len + 3) / 4 * 4;
    }
    if (name == "NumberOfImagesInMosaic" && !values.empty()) {
      int n = 0;
      if (absl::SimpleAtoi(absl::StripAsciiWhitespace(values[0]), &n) && n > 0) out.number_of_images_in_mosaic = n;
    } else if (name == "SliceNormalVector" && values.size() >= 3) {
      bool ok = true;
      for (int k = 0; k < 3; ++k) {
        ok = ok && absl::SimpleAtod(absl::StripAsciiWhitespace(values[k]), &out.slice_normal[k]);
      }
      out.have_slice_normal = ok;
    }
  }
  return out;
}

}  // namespace voxcast
