// Random-access input of both container formats, and the two file helpers their encoders
// and `info` use. The readers see a file only through a ByteSource, so the same reader runs
// on a file, on bytes in memory, on an object store's ranged reads (server/store) and on a
// client's sparse copy (sparse_source.h).
#ifndef VOXCAST_COMMON_CODEC_CONTAINER_BYTE_SOURCE_H_
#define VOXCAST_COMMON_CODEC_CONTAINER_BYTE_SOURCE_H_

#include <array>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace voxcast::container {

// Random-access input: a file read with pread, or bytes in memory.
class ByteSource {
 public:
  virtual ~ByteSource() = default;
  virtual uint64_t size() const = 0;
  // Exactly `n` bytes at `offset` or an error (DataLoss for a short read).
  virtual absl::Status Read(uint64_t offset, size_t n, void* dst) const = 0;
  virtual std::string name() const = 0;
};
absl::StatusOr<std::unique_ptr<ByteSource>> OpenFileSource(const std::string& path);
std::unique_ptr<ByteSource> MemorySource(std::string bytes, std::string name = "<memory>");

// Writes `bytes` to `path` through a temporary file renamed into place.
absl::Status WriteFileAtomically(const std::string& path, const std::string& bytes);
// Whether the file at `path` starts with `magic`.
bool FileStartsWith(const std::string& path, const std::array<uint8_t, 8>& magic);

}  // namespace voxcast::container

#endif  // VOXCAST_COMMON_CODEC_CONTAINER_BYTE_SOURCE_H_
