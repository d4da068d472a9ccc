// Reading and writing one unit of either container format: the CRC-32C over the stored
// bytes, checked before anything else, and, where the format's flags say so, one zstd frame
// per unit (docs/formats/container.md, "Units").
#ifndef VOXCAST_COMMON_CODEC_CONTAINER_UNIT_IO_H_
#define VOXCAST_COMMON_CODEC_CONTAINER_UNIT_IO_H_

#include <cstddef>
#include <memory>
#include <string>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "common/codec/container/byte_source.h"
#include "common/codec/container/unit.h"

namespace voxcast::container {

// Reads units of one file. Not thread-safe (it keeps one zstd context and one buffer).
class UnitReader {
 public:
  // `zstd`: every unit is one zstd frame of `raw_bytes`. `slack`: bytes reserved (not
  // sized) past the end of every unit returned, for parsers that read a word past the last
  // byte (ESW brick payloads).
  explicit UnitReader(bool zstd = false, size_t slack = 0);

  // The raw bytes of the unit `ref` of `source`. DataLoss naming the source and `what`
  // ("frame 3 brick 17 (1,2,0)") for a CRC mismatch or a zstd frame that does not hold
  // exactly raw_bytes; a short read is the source's error.
  absl::StatusOr<std::string> Read(const ByteSource& source, const UnitRef& ref, absl::string_view what);

 private:
  bool zstd_;
  size_t slack_;
  std::unique_ptr<void, void (*)(void*)> dctx_{nullptr, nullptr};
  std::string scratch_;  // stored bytes of a zstd unit, only until inflated
};

// Appends units to a file being written and returns where each went.
class UnitWriter {
 public:
  // `zstd`: each unit is compressed into one zstd frame at `level`.
  UnitWriter(std::string& out, bool zstd = false, int level = 0) : out_(out), zstd_(zstd), level_(level) {}
  absl::StatusOr<UnitRef> Write(const std::string& raw);

 private:
  std::string& out_;
  bool zstd_;
  int level_;
  std::string scratch_;
};

}  // namespace voxcast::container

#endif  // VOXCAST_COMMON_CODEC_CONTAINER_UNIT_IO_H_
