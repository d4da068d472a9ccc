#include "common/codec/esw/unit_plan.h"

#include <algorithm>
#include <cstring>
#include <set>
#include <utility>

#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "common/codec/container/container.h"

namespace voxcast::esw {

using container::PlanUnit;
using container::SortByOffset;

absl::StatusOr<std::vector<PlannedUnit>> PlanEswLayout(const ByteSource& source) {
  return container::PlanLayout(source, kEswFormat, ParseIndex);
}

absl::StatusOr<std::vector<PlannedUnit>> PlanEswCodebooks(const EswIndex& index, int64_t t) {
  VOXCAST_RETURN_IF_ERROR(CheckFrame(index.dims, t));
  // EswReader::Codebooks reads the unit of every frame its decode visits; frames naming the
  // same unit share one parse (decoder.cc), so a shared unit is read once.
  std::vector<PlannedUnit> units;
  std::set<std::pair<uint64_t, uint32_t>> seen;
  for (int64_t k = t;; k = index.frames[k].reference) {
    const FrameCoding& f = index.frames[k];
    if (seen.insert({f.codebooks.offset, f.codebooks.stored_bytes}).second) {
      units.push_back(PlanUnit(f.codebooks, absl::StrCat("frame ", k, " codebooks")));
    }
    if (f.kind == FrameKind::kKey || f.reference < 0 || f.reference >= k) break;
  }
  SortByOffset(units);
  return units;
}

absl::StatusOr<std::vector<PlannedUnit>> PlanEswBricks(const EswIndex& index, int64_t t, const Box& box) {
  VOXCAST_RETURN_IF_ERROR(CheckFrame(index.dims, t));
  const Dims& d = index.dims;
  VOXCAST_RETURN_IF_ERROR(CheckBoxInFrame(box, d));
  const BrickGrid g(d);
  std::vector<PlannedUnit> units;
  Box b = box;
  // EswReader::Values: a predicted frame decodes the bricks overlapping its box after the
  // part of frame t - 1 that the box's cubes can reach (ReferenceBox of the cube-aligned
  // box), recursively; a key frame decodes the bricks overlapping its box alone.
  for (int64_t k = t;; ) {
    const FrameCoding& f = index.frames[k];
    for (int64_t bz = b.lo[2] / kBrickEdge; bz <= (b.hi[2] - 1) / kBrickEdge; ++bz)
      for (int64_t by = b.lo[1] / kBrickEdge; by <= (b.hi[1] - 1) / kBrickEdge; ++by)
        for (int64_t bx = b.lo[0] / kBrickEdge; bx <= (b.hi[0] - 1) / kBrickEdge; ++bx) {
          const int64_t i = (bz * g.ny + by) * g.nx + bx;
          // Named as EswReader::Where names it in errors.
          units.push_back(
              PlanUnit(f.bricks[i], absl::StrCat("frame ", k, " brick ", i, " (", bx, ",", by, ",", bz, ")")));
        }
    if (f.kind == FrameKind::kKey || f.reference < 0 || f.reference >= k) break;
    Box cubes = b;
    for (int a = 0; a < 3; ++a) {
      cubes.lo[a] = b.lo[a] / kCubeEdge * kCubeEdge;
      cubes.hi[a] = (b.hi[a] + kCubeEdge - 1) / kCubeEdge * kCubeEdge;
    }
    b = ReferenceBox(cubes, d, f.window);
    k = f.reference;
  }
  SortByOffset(units);
  return units;
}

}  // namespace voxcast::esw
