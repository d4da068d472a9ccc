// Unit plans for KeyBlock files (docs/formats/keyblock.md §3): exactly the byte ranges a
// KeyBlockReader reads to open a file and to decode one frame or a box of it. A box costs
// the frame's Volume-KeyBlock table and the KeyBlock chunks of the blocks it overlaps; the
// table is read (and CRC-checked) to plan, no voxel is decoded. Mirrors
// KeyBlockReader::DecodeInto (decoder.cc). The plan types are the container's
// (common/codec/container/unit.h), shared with the ESW planners.
#ifndef VOXCAST_COMMON_CODEC_KEYBLOCK_UNIT_PLAN_H_
#define VOXCAST_COMMON_CODEC_KEYBLOCK_UNIT_PLAN_H_

#include <cstdint>
#include <vector>

#include "absl/status/statusor.h"
#include "common/codec/container/byte_source.h"
#include "common/codec/container/unit.h"
#include "common/codec/keyblock/format.h"
#include "common/volume/box.h"

namespace voxcast::keyblock {

using container::PlannedUnit;

// What KeyBlockReader::Open reads of `source`: header, metadata unit, index and footer.
absl::StatusOr<std::vector<PlannedUnit>> PlanKeyBlockLayout(const container::ByteSource& source);

// Frame `t`'s table unit (what GetCodebooks serves for KeyBlock). OutOfRange for a frame
// outside the study.
absl::StatusOr<std::vector<PlannedUnit>> PlanKeyBlockTable(const KeyBlockIndex& index, int64_t t);

// Frame `t`'s table read from `source`, its CRC-32C and size checked (DataLoss naming the
// source and the frame); entries are checked by PlanKeyBlockChunks, for the blocks it uses.
absl::StatusOr<std::vector<uint32_t>> ReadKeyBlockTable(const KeyBlockIndex& index, int64_t t,
                                                        const container::ByteSource& source);

// The KeyBlock chunk units that decoding `box` of frame `t` reads, given the frame's table:
// one per chunk holding a KeyBlock of a block the box overlaps, in file order. OutOfRange
// for a frame outside the study or a box empty or outside the frame; InvalidArgument for a
// table of the wrong size; DataLoss for an entry (of a block in the box) beyond the group's
// KeyBlocks, as the decoder would report it.
absl::StatusOr<std::vector<PlannedUnit>> PlanKeyBlockChunks(const KeyBlockIndex& index, int64_t t, const Box& box,
                                                            const std::vector<uint32_t>& table);

}  // namespace voxcast::keyblock

#endif  // VOXCAST_COMMON_CODEC_KEYBLOCK_UNIT_PLAN_H_
