#include "common/volume/internal/text_header.h"

#include <charconv>
#include <cmath>

#include "absl/strings/ascii.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"

namespace voxcast::internal {

absl::StatusOr<std::vector<double>> ParseNumbers(absl::string_view text, absl::string_view field) {
  std::vector<double> out;
  for (absl::string_view tok : absl::StrSplit(text, absl::ByAnyChar(" \t\r\n"), absl::SkipEmpty())) {
    double v;
    if (!absl::SimpleAtod(tok, &v) || !std::isfinite(v)) {
      return absl::InvalidArgumentError(
          absl::StrCat("field '", field, "': '", tok, "' is not a finite number"));
    }
    out.push_back(v);
  }
  return out;
}

absl::StatusOr<std::vector<int64_t>> ParseIntegers(absl::string_view text, absl::string_view field) {
  std::vector<int64_t> out;
  for (absl::string_view tok : absl::StrSplit(text, absl::ByAnyChar(" \t\r\n"), absl::SkipEmpty())) {
    int64_t v;
    if (!absl::SimpleAtoi(tok, &v)) {
      return absl::InvalidArgumentError(
          absl::StrCat("field '", field, "': '", tok, "' is not an integer"));
    }
    out.push_back(v);
  }
  return out;
}

std::string DirectoryOf(const std::string& path) {
  const size_t slash = path.find_last_of('/');
  return slash == std::string::npos ? std::string() : path.substr(0, slash + 1);
}

std::string LowerExtension(const std::string& path) {
  const size_t slash = path.find_last_of('/');
  const std::string name = slash == std::string::npos ? path : path.substr(slash + 1);
  const size_t dot = name.find('.');
  return dot == std::string::npos ? std::string() : absl::AsciiStrToLower(name.substr(dot));
}

}  // namespace voxcast::internal
