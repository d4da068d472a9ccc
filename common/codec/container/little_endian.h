// Little-endian fields of headers and indices of both container formats (x86-64 and aarch64
// hosts are little-endian; docs/formats/container.md says so once for every format).
#ifndef VOXCAST_COMMON_CODEC_CONTAINER_LITTLE_ENDIAN_H_
#define VOXCAST_COMMON_CODEC_CONTAINER_LITTLE_ENDIAN_H_

#include <cstddef>
#include <cstdint>
#include <cstring>
#include <string>
#include <type_traits>

#include "absl/status/status.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/string_view.h"
#include "common/codec/container/unit.h"

namespace voxcast::container {

class LeWriter {
 public:
  template <typename T>
  void Put(T v) {
    static_assert(std::is_trivially_copyable_v<T>);
    char b[sizeof(T)];
    std::memcpy(b, &v, sizeof(T));
    out_.append(b, sizeof(T));
  }
  void PutRef(const UnitRef& r) {
    Put<uint64_t>(r.offset);
    Put<uint32_t>(r.stored_bytes);
    Put<uint32_t>(r.raw_bytes);
    Put<uint32_t>(r.crc32c);
  }
  void PutBytes(const void* p, size_t n) { out_.append(static_cast<const char*>(p), n); }
  std::string& str() { return out_; }

 private:
  std::string out_;
};

class LeReader {
 public:
  LeReader(absl::string_view b, absl::string_view what) : b_(b), what_(what) {}
  template <typename T>
  bool Get(T& v) {
    if (b_.size() - pos_ < sizeof(T)) return false;
    std::memcpy(&v, b_.data() + pos_, sizeof(T));
    pos_ += sizeof(T);
    return true;
  }
  bool GetRef(UnitRef& r) { return Get(r.offset) && Get(r.stored_bytes) && Get(r.raw_bytes) && Get(r.crc32c); }
  size_t remaining() const { return b_.size() - pos_; }
  absl::Status Truncated() const { return absl::DataLossError(absl::StrCat(what_, ": truncated")); }

 private:
  absl::string_view b_;
  absl::string_view what_;
  size_t pos_ = 0;
};

}  // namespace voxcast::container

#endif  // VOXCAST_COMMON_CODEC_CONTAINER_LITTLE_ENDIAN_H_
