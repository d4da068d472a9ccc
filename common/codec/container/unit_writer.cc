// The writing half of unit_io.h, in its own object so that a decoder-only link (the thin
// client) does not pull in zstd's compressor.
#include <zstd.h>

#include "absl/strings/str_cat.h"
#include "common/codec/container/crc32c.h"
#include "common/codec/container/unit_io.h"

namespace voxcast::container {

absl::StatusOr<UnitRef> UnitWriter::Write(const std::string& raw) {
  UnitRef r;
  r.offset = out_.size();
  r.raw_bytes = static_cast<uint32_t>(raw.size());
  if (zstd_) {
    scratch_.resize(ZSTD_compressBound(raw.size()));
    const size_t n = ZSTD_compress(scratch_.data(), scratch_.size(), raw.data(), raw.size(), level_);
    if (ZSTD_isError(n)) return absl::InternalError(absl::StrCat("zstd: ", ZSTD_getErrorName(n)));
    out_.append(scratch_.data(), n);
    r.stored_bytes = static_cast<uint32_t>(n);
  } else {
    out_.append(raw);
    r.stored_bytes = r.raw_bytes;
  }
  r.crc32c = Crc32c(out_.data() + r.offset, r.stored_bytes);
  return r;
}

}  // namespace voxcast::container
