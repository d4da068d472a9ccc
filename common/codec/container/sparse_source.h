// A sparse copy of a file: the byte ranges a client fetched (proto/voxcast/v1/block.proto),
// each at its offset in a file of known size. The readers (EswReader, KeyBlockReader) run
// on it unchanged, so a client's decode of fetched units equals the server's decode of the
// whole file bit for bit, and a unit the planner forgot is an error, never zeros.
#ifndef VOXCAST_COMMON_CODEC_CONTAINER_SPARSE_SOURCE_H_
#define VOXCAST_COMMON_CODEC_CONTAINER_SPARSE_SOURCE_H_

#include <cstdint>
#include <map>
#include <string>

#include "absl/status/status.h"
#include "absl/strings/string_view.h"
#include "common/codec/container/byte_source.h"

namespace voxcast::container {

class SparseSource final : public ByteSource {
 public:
  // A file of `file_bytes` bytes of which nothing is held yet; `name` names it in errors.
  SparseSource(uint64_t file_bytes, std::string name);

  // Holds `bytes` at `offset`. Ranges may overlap or repeat where their bytes agree; they
  // are merged with adjacent and overlapping ranges. OutOfRange for a range past the end of
  // the file, DataLoss (and nothing added) where the bytes disagree with bytes already held.
  // Not safe to call while another thread reads.
  absl::Status Add(uint64_t offset, absl::string_view bytes);

  // Whether every byte of [offset, offset + n) is held.
  bool Holds(uint64_t offset, uint64_t n) const;
  uint64_t held_bytes() const { return held_; }
  // Disjoint, non-adjacent held ranges.
  size_t ranges() const { return ranges_.size(); }

  uint64_t size() const override { return size_; }
  // DataLoss naming the byte range, the source's name and "not fetched" for a range not
  // (fully) held; DataLoss "past the end" beyond the file.
  absl::Status Read(uint64_t offset, size_t n, void* dst) const override;
  std::string name() const override { return name_; }

 private:
  uint64_t size_;
  std::string name_;
  std::map<uint64_t, std::string> ranges_;  // first byte -> bytes; disjoint, never adjacent
  uint64_t held_ = 0;
};

}  // namespace voxcast::container

#endif  // VOXCAST_COMMON_CODEC_CONTAINER_SPARSE_SOURCE_H_
