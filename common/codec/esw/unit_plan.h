// Unit plans: exactly the byte ranges an EswReader reads to open a file and to decode one
// frame or a box of it, found from the index alone (no voxel is decoded). A client that
// holds only these ranges (sparse_source.h) decodes what the server decodes, bit for bit;
// the planners mirror EswReader's code paths (decoder.cc) and tests hold the two together:
// every planned unit is read, and no unplanned one is.
#ifndef VOXCAST_COMMON_CODEC_ESW_UNIT_PLAN_H_
#define VOXCAST_COMMON_CODEC_ESW_UNIT_PLAN_H_

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/codec/esw/brick_codec.h"
#include "common/codec/esw/format.h"

namespace voxcast::esw {

// One byte range of a file that a reader reads.
struct PlannedUnit {
  uint64_t offset = 0;
  uint32_t bytes = 0;   // stored bytes (before any zstd)
  // CRC-32C of the stored bytes as the index records it (the footer, for the index); 0 for
  // the header and the footer, which carry their own magic.
  uint32_t crc32c = 0;
  std::string what;     // "header", "index", "frame 3 brick 17 (1,2,0)", "frame 0 codebooks"
};

// Total stored bytes of `units`.
uint64_t PlannedBytes(const std::vector<PlannedUnit>& units);

// The footer and the index of a file in either format (both end in an index whose offset,
// size and CRC-32C a 24-byte footer holds, its magic last). DataLoss, naming the source, for
// a short file, a missing footer magic, an index outside the file or an index CRC mismatch.
struct IndexThroughFooter {
  uint64_t index_offset = 0;
  uint32_t index_bytes = 0;
  uint32_t index_crc = 0;
  std::string index;  // its bytes
};
absl::StatusOr<IndexThroughFooter> ReadIndexThroughFooter(const ByteSource& source,
                                                          const std::array<uint8_t, 8>& footer_magic);
// Header, metadata unit, index and footer of a file whose tail is `tail`: what a reader's
// Open reads, in file order.
std::vector<PlannedUnit> LayoutUnits(uint64_t file_bytes, const IndexThroughFooter& tail, const UnitRef& metadata);

// What EswReader::Open reads of `source`: header, metadata unit, index and footer.
absl::StatusOr<std::vector<PlannedUnit>> PlanEswLayout(const ByteSource& source);

// The codebook units that decoding frame `t` (any box of it) reads: its own and those of
// every frame on its reference chain back to the key frame, a unit shared by several frames
// (the shared-codebook mode) once. In file order. OutOfRange for a frame outside the study.
absl::StatusOr<std::vector<PlannedUnit>> PlanEswCodebooks(const EswIndex& index, int64_t t);

// The brick units that decoding `box` of frame `t` reads: the frame's bricks overlapping
// the box and, for a predicted frame, those of its reference overlapping the box's cubes
// grown by the search window (ReferenceBox), recursively back to the key frame. In file
// order. OutOfRange for a frame outside the study or a box empty or outside the frame.
absl::StatusOr<std::vector<PlannedUnit>> PlanEswBricks(const EswIndex& index, int64_t t, const Box& box);

}  // namespace voxcast::esw

#endif  // VOXCAST_COMMON_CODEC_ESW_UNIT_PLAN_H_
