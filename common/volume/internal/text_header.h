// Small parsing helpers shared by the text-header formats (NRRD, MetaImage).
#ifndef VOXCAST_COMMON_VOLUME_INTERNAL_TEXT_HEADER_H_
#define VOXCAST_COMMON_VOLUME_INTERNAL_TEXT_HEADER_H_

#include <string>
#include "absl/strings/string_view.h"
#include <vector>

#include "absl/status/statusor.h"

namespace voxcast::internal {

// Splits on whitespace; parses every token as a number. InvalidArgument naming `field`
// when a token is not a finite number.
absl::StatusOr<std::vector<double>> ParseNumbers(absl::string_view text, absl::string_view field);
absl::StatusOr<std::vector<int64_t>> ParseIntegers(absl::string_view text, absl::string_view field);

// Directory part of `path` with a trailing '/', or "" for a bare file name.
std::string DirectoryOf(const std::string& path);
// Lower-cased extension chain after the last '/': "a/b.nii.gz" -> ".nii.gz".
std::string LowerExtension(const std::string& path);

}  // namespace voxcast::internal

#endif  // VOXCAST_COMMON_VOLUME_INTERNAL_TEXT_HEADER_H_
