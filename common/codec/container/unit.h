// Units of both container formats (docs/formats/container.md): independently decodable byte
// ranges, each found through the index and checked by its CRC-32C, and the byte ranges a
// reader reads (unit plans: what a client fetches to decode what the server decodes).
#ifndef VOXCAST_COMMON_CODEC_CONTAINER_UNIT_H_
#define VOXCAST_COMMON_CODEC_CONTAINER_UNIT_H_

#include <cstdint>
#include <string>
#include <vector>

namespace voxcast::container {

// Where a unit lies and how to check it.
struct UnitRef {
  uint64_t offset = 0;
  uint32_t stored_bytes = 0;  // in the file
  uint32_t raw_bytes = 0;     // after zstd (== stored_bytes without it)
  uint32_t crc32c = 0;        // of the stored bytes
};

// One byte range of a file that a reader reads.
struct PlannedUnit {
  uint64_t offset = 0;
  uint32_t bytes = 0;   // stored bytes (before any zstd)
  // CRC-32C of the stored bytes as the index records it (the footer, for the index); 0 for
  // the header and the footer, which carry their own magic.
  uint32_t crc32c = 0;
  std::string what;     // "header", "index", "frame 3 brick 17 (1,2,0)", "frame 0 codebooks"
};

inline PlannedUnit PlanUnit(const UnitRef& r, std::string what) {
  return {r.offset, r.stored_bytes, r.crc32c, std::move(what)};
}

// Total stored bytes of `units`.
inline uint64_t PlannedBytes(const std::vector<PlannedUnit>& units) {
  uint64_t n = 0;
  for (const PlannedUnit& u : units) n += u.bytes;
  return n;
}

// File order, each range once (a unit two frames name is fetched once).
void SortByOffset(std::vector<PlannedUnit>& units);

}  // namespace voxcast::container

#endif  // VOXCAST_COMMON_CODEC_CONTAINER_UNIT_H_
