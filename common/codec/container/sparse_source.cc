#include "common/codec/container/sparse_source.h"

#include <algorithm>
#include <cstring>
#include <iterator>
#include <vector>

#include "absl/strings/str_cat.h"

namespace voxcast::container {

SparseSource::SparseSource(uint64_t file_bytes, std::string name) : size_(file_bytes), name_(std::move(name)) {}

absl::Status SparseSource::Add(uint64_t offset, absl::string_view bytes) {
  const uint64_t n = bytes.size();
  if (offset > size_ || n > size_ - offset) {
    return absl::OutOfRangeError(
        absl::StrCat(name_, ": bytes [", offset, ", ", offset + n, ") lie past the end of the ", size_, "-byte file"));
  }
  if (n == 0) return absl::OkStatus();
  const uint64_t end = offset + n;
  // Every held range that overlaps [offset, end) or touches it: merged into one.
  auto first = ranges_.upper_bound(offset);
  if (first != ranges_.begin()) {
    auto prev = std::prev(first);
    if (prev->first + prev->second.size() >= offset) first = prev;
  }
  auto last = first;
  uint64_t lo = offset, hi = end;
  for (; last != ranges_.end() && last->first <= end; ++last) {
    const uint64_t rs = last->first, re = rs + last->second.size();
    const uint64_t a = std::max(rs, offset), b = std::min(re, end);
    if (a < b && std::memcmp(last->second.data() + (a - rs), bytes.data() + (a - offset), b - a) != 0) {
      return absl::DataLossError(absl::StrCat(name_, ": bytes [", offset, ", ", end,
                                              ") disagree with the bytes already held at [", a, ", ", b, ")"));
    }
    lo = std::min(lo, rs);
    hi = std::max(hi, re);
  }
  if (first != last && std::next(first) == last && first->first == lo && first->second.size() == hi - lo) {
    return absl::OkStatus();  // already held in full
  }
  std::string merged(hi - lo, '\0');
  for (auto it = first; it != last; ++it) {
    std::memcpy(merged.data() + (it->first - lo), it->second.data(), it->second.size());
    held_ -= it->second.size();
  }
  std::memcpy(merged.data() + (offset - lo), bytes.data(), n);
  ranges_.erase(first, last);
  held_ += merged.size();
  ranges_.emplace(lo, std::move(merged));
  return absl::OkStatus();
}

bool SparseSource::Holds(uint64_t offset, uint64_t n) const {
  if (offset > size_ || n > size_ - offset) return false;
  if (n == 0) return true;
  auto it = ranges_.upper_bound(offset);
  if (it == ranges_.begin()) return false;
  --it;
  return it->first <= offset && offset + n <= it->first + it->second.size();
}

absl::Status SparseSource::Read(uint64_t offset, size_t n, void* dst) const {
  if (offset > size_ || n > size_ - offset) {
    return absl::DataLossError(absl::StrCat(name_, ": read of ", n, " bytes at ", offset, " past the end"));
  }
  if (n == 0) return absl::OkStatus();
  if (!Holds(offset, n)) {
    return absl::DataLossError(absl::StrCat(name_, ": bytes [", offset, ", ", offset + n, ") not fetched"));
  }
  auto it = std::prev(ranges_.upper_bound(offset));
  std::memcpy(dst, it->second.data() + (offset - it->first), n);
  return absl::OkStatus();
}

}  // namespace voxcast::container
