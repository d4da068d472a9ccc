#include <zstd.h>

#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "common/codec/container/crc32c.h"
#include "common/codec/container/unit_io.h"

namespace voxcast::container {

UnitReader::UnitReader(bool zstd, size_t slack) : zstd_(zstd), slack_(slack) {}

absl::StatusOr<std::string> UnitReader::Read(const ByteSource& source, const UnitRef& ref, absl::string_view what) {
  std::string local;
  std::string& stored = zstd_ ? scratch_ : local;  // compressed bytes only live until inflated
  if (!zstd_) stored.reserve(ref.stored_bytes + slack_);
  stored.resize(ref.stored_bytes);
  VOXCAST_RETURN_IF_ERROR(source.Read(ref.offset, ref.stored_bytes, stored.data()));
  const uint32_t crc = Crc32c(stored.data(), stored.size());
  if (crc != ref.crc32c) {
    return absl::DataLossError(absl::StrCat(source.name(), ": ", what, ": CRC32C mismatch (stored ", ref.crc32c,
                                            ", computed ", crc, ")"));
  }
  if (!zstd_) return local;
  const unsigned long long content = ZSTD_getFrameContentSize(stored.data(), stored.size());
  if (content != ref.raw_bytes) {
    return absl::DataLossError(absl::StrCat(source.name(), ": ", what, ": zstd frame holds ", content,
                                            " bytes, the index says ", ref.raw_bytes));
  }
  std::string raw;
  raw.reserve(ref.raw_bytes + slack_);  // brick payloads get their slack in place
  raw.resize(ref.raw_bytes);
  if (!dctx_) {
    dctx_ = std::unique_ptr<void, void (*)(void*)>(ZSTD_createDCtx(),
                                                   [](void* p) { ZSTD_freeDCtx(static_cast<ZSTD_DCtx*>(p)); });
    if (!dctx_) return absl::ResourceExhaustedError("zstd: cannot create a decompression context");
  }
  const size_t got = ZSTD_decompressDCtx(static_cast<ZSTD_DCtx*>(dctx_.get()), raw.data(), raw.size(), stored.data(),
                                         stored.size());
  if (ZSTD_isError(got) || got != ref.raw_bytes) {
    return absl::DataLossError(absl::StrCat(source.name(), ": ", what, ": zstd: ",
                                            ZSTD_isError(got) ? ZSTD_getErrorName(got) : "short frame"));
  }
  return raw;
}

}  // namespace voxcast::container
