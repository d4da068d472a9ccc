// Byte sizes as people write them in flags and configuration: "1048576", "512M", "4G".
#ifndef VOXCAST_COMMON_BASE_BYTE_SIZE_H_
#define VOXCAST_COMMON_BASE_BYTE_SIZE_H_

#include <cstdint>

#include "absl/status/statusor.h"
#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/strip.h"

namespace voxcast {

// A positive size in bytes, or with K, M, G or T (binary units; an optional trailing "B" or
// "iB"), at most 2^50. InvalidArgument naming `what` ("--max-study-bytes", "bytes=") otherwise.
inline absl::StatusOr<uint64_t> ParseByteSize(absl::string_view text, absl::string_view what) {
  absl::string_view t = absl::StripAsciiWhitespace(text);
  auto bad = [&] {
    return absl::InvalidArgumentError(
        absl::StrCat(what, " '", text, "': give a positive size in bytes, or with K, M, G or T (binary units)"));
  };
  if (absl::EndsWithIgnoreCase(t, "iB")) {
    t.remove_suffix(2);
  } else if (absl::EndsWithIgnoreCase(t, "B")) {
    t.remove_suffix(1);
  }
  int shift = 0;
  if (!t.empty()) {
    switch (absl::ascii_toupper(t.back())) {
      case 'K': shift = 10; break;
      case 'M': shift = 20; break;
      case 'G': shift = 30; break;
      case 'T': shift = 40; break;
      default: break;
    }
    if (shift) t.remove_suffix(1);
  }
  uint64_t v = 0;
  if (t.empty() || !absl::SimpleAtoi(t, &v) || v == 0) return bad();
  if (v > (uint64_t{1} << (50 - shift))) return bad();
  return v << shift;
}

}  // namespace voxcast

#endif  // VOXCAST_COMMON_BASE_BYTE_SIZE_H_
