#include "common/codec/esw/unit_plan.h"

#include <algorithm>
#include <cstring>
#include <set>
#include <utility>

#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "common/codec/esw/crc32c.h"

namespace voxcast::esw {
namespace {

// File order, each range once (a unit two frames name is fetched once).
void SortByOffset(std::vector<PlannedUnit>& units) {
  std::stable_sort(units.begin(), units.end(),
                   [](const PlannedUnit& a, const PlannedUnit& b) { return a.offset < b.offset; });
  units.erase(std::unique(units.begin(), units.end(),
                          [](const PlannedUnit& a, const PlannedUnit& b) {
                            return a.offset == b.offset && a.bytes == b.bytes;
                          }),
              units.end());
}

PlannedUnit FromRef(const UnitRef& r, std::string what) {
  return {r.offset, r.stored_bytes, r.crc32c, std::move(what)};
}

absl::Status CheckFrame(const EswIndex& index, int64_t t) {
  if (t < 0 || t >= index.dims.t) {
    return absl::OutOfRangeError(absl::StrCat("frame ", t, " outside 0..", index.dims.t - 1));
  }
  return absl::OkStatus();
}

}  // namespace

uint64_t PlannedBytes(const std::vector<PlannedUnit>& units) {
  uint64_t n = 0;
  for (const PlannedUnit& u : units) n += u.bytes;
  return n;
}

absl::StatusOr<IndexThroughFooter> ReadIndexThroughFooter(const ByteSource& source,
                                                          const std::array<uint8_t, 8>& footer_magic) {
  // Both formats: 16-byte header, 24-byte footer (u64 index offset, u32 bytes, u32 CRC, magic).
  constexpr uint64_t kHeader = kHeaderBytes, kFooter = kFooterBytes;
  const std::string name = source.name();
  const uint64_t size = source.size();
  if (size < kHeader + kFooter) return absl::DataLossError(absl::StrCat(name, ": ", size, " bytes is too short"));
  uint8_t footer[kFooter];
  VOXCAST_RETURN_IF_ERROR(source.Read(size - kFooter, kFooter, footer));
  if (!std::equal(footer_magic.begin(), footer_magic.end(), footer + 16)) {
    return absl::DataLossError(absl::StrCat(name, ": footer missing (file truncated?)"));
  }
  IndexThroughFooter t;
  std::memcpy(&t.index_offset, footer, 8);
  std::memcpy(&t.index_bytes, footer + 8, 4);
  std::memcpy(&t.index_crc, footer + 12, 4);
  if (t.index_offset < kHeader || t.index_offset > size - kFooter || t.index_bytes != size - kFooter - t.index_offset) {
    return absl::DataLossError(absl::StrCat(name, ": footer points at an index outside the file"));
  }
  t.index.resize(t.index_bytes);
  VOXCAST_RETURN_IF_ERROR(source.Read(t.index_offset, t.index_bytes, t.index.data()));
  if (Crc32c(t.index.data(), t.index.size()) != t.index_crc) {
    return absl::DataLossError(absl::StrCat(name, ": index CRC32C mismatch"));
  }
  return t;
}

std::vector<PlannedUnit> LayoutUnits(uint64_t file_bytes, const IndexThroughFooter& tail, const UnitRef& metadata) {
  std::vector<PlannedUnit> units = {
      {0, static_cast<uint32_t>(kHeaderBytes), 0, "header"},
      FromRef(metadata, "metadata"),
      {tail.index_offset, tail.index_bytes, tail.index_crc, "index"},
      {file_bytes - kFooterBytes, static_cast<uint32_t>(kFooterBytes), 0, "footer"},
  };
  SortByOffset(units);
  return units;
}

absl::StatusOr<std::vector<PlannedUnit>> PlanEswLayout(const ByteSource& source) {
  VOXCAST_ASSIGN_OR_RETURN(IndexThroughFooter tail, ReadIndexThroughFooter(source, kFooterMagic));
  auto index = ParseIndex(tail.index, tail.index_offset + kFooterBytes);
  if (!index.ok()) return absl::DataLossError(absl::StrCat(source.name(), ": ", index.status().message()));
  return LayoutUnits(source.size(), tail, index->metadata);
}

absl::StatusOr<std::vector<PlannedUnit>> PlanEswCodebooks(const EswIndex& index, int64_t t) {
  VOXCAST_RETURN_IF_ERROR(CheckFrame(index, t));
  // EswReader::Codebooks reads the unit of every frame its decode visits; frames naming the
  // same unit share one parse (decoder.cc), so a shared unit is read once.
  std::vector<PlannedUnit> units;
  std::set<std::pair<uint64_t, uint32_t>> seen;
  for (int64_t k = t;; k = index.frames[k].reference) {
    const FrameCoding& f = index.frames[k];
    if (seen.insert({f.codebooks.offset, f.codebooks.stored_bytes}).second) {
      units.push_back(FromRef(f.codebooks, absl::StrCat("frame ", k, " codebooks")));
    }
    if (f.kind == FrameKind::kKey || f.reference < 0 || f.reference >= k) break;
  }
  SortByOffset(units);
  return units;
}

absl::StatusOr<std::vector<PlannedUnit>> PlanEswBricks(const EswIndex& index, int64_t t, const Box& box) {
  VOXCAST_RETURN_IF_ERROR(CheckFrame(index, t));
  const Dims& d = index.dims;
  if (box.empty() || !WholeFrame(d).Contains(box)) {
    return absl::OutOfRangeError(absl::StrCat("region ", box.lo[0], ",", box.lo[1], ",", box.lo[2], " - ", box.hi[0],
                                              ",", box.hi[1], ",", box.hi[2], " is empty or outside the ", d.x, "x",
                                              d.y, "x", d.z, " frame"));
  }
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
              FromRef(f.bricks[i], absl::StrCat("frame ", k, " brick ", i, " (", bx, ",", by, ",", bz, ")")));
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
