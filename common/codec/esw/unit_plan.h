// Unit plans: exactly the byte ranges an EswReader reads to open a file and to decode one
// frame or a box of it, found from the index alone (no voxel is decoded). A client that
// holds only these ranges (sparse_source.h) decodes what the server decodes, bit for bit;
// the planners mirror EswReader's code paths (decoder.cc) and tests hold the two together:
// every planned unit is read, and no unplanned one is.
#ifndef VOXCAST_COMMON_CODEC_ESW_UNIT_PLAN_H_
#define VOXCAST_COMMON_CODEC_ESW_UNIT_PLAN_H_

#include <cstdint>
#include <vector>

#include "absl/status/statusor.h"
#include "common/codec/container/unit.h"
#include "common/codec/esw/brick_codec.h"
#include "common/codec/esw/format.h"

namespace voxcast::esw {

// The container's plan types (common/codec/container/unit.h), for ESW's own code.
using container::PlannedBytes;
using container::PlannedUnit;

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
