#include "common/codec/keyblock/unit_plan.h"

#include <algorithm>
#include <cstring>
#include <set>

#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "common/codec/esw/crc32c.h"

namespace voxcast::keyblock {
namespace {

absl::Status CheckFrame(const KeyBlockIndex& index, int64_t t) {
  if (t < 0 || t >= index.dims.t) {
    return absl::OutOfRangeError(absl::StrCat("frame ", t, " outside 0..", index.dims.t - 1));
  }
  return absl::OkStatus();
}

// The group of frames holding frame t (DecodeInto's search).
size_t GroupOfFrame(const KeyBlockIndex& x, int64_t t) {
  size_t g = 0;
  while (g + 1 < x.groups.size() && t >= static_cast<int64_t>(x.groups[g].first_frame) + x.groups[g].frames) ++g;
  return g;
}

}  // namespace

absl::StatusOr<std::vector<PlannedUnit>> PlanKeyBlockLayout(const esw::ByteSource& source) {
  VOXCAST_ASSIGN_OR_RETURN(esw::IndexThroughFooter tail, esw::ReadIndexThroughFooter(source, kFooterMagic));
  auto index = ParseKeyBlockIndex(tail.index, tail.index_offset + kFooterBytes);
  if (!index.ok()) return absl::DataLossError(absl::StrCat(source.name(), ": ", index.status().message()));
  return esw::LayoutUnits(source.size(), tail, index->metadata);
}

absl::StatusOr<std::vector<PlannedUnit>> PlanKeyBlockTable(const KeyBlockIndex& index, int64_t t) {
  VOXCAST_RETURN_IF_ERROR(CheckFrame(index, t));
  const esw::UnitRef& r = index.tables[t];
  return std::vector<PlannedUnit>{{r.offset, r.stored_bytes, r.crc32c, absl::StrCat("frame ", t, " table")}};
}

absl::StatusOr<std::vector<uint32_t>> ReadKeyBlockTable(const KeyBlockIndex& index, int64_t t,
                                                        const esw::ByteSource& source) {
  VOXCAST_RETURN_IF_ERROR(CheckFrame(index, t));
  const esw::UnitRef& r = index.tables[t];
  const uint64_t blocks = static_cast<uint64_t>(BlocksPerFrame(index));
  if (r.stored_bytes != blocks * sizeof(uint32_t)) {
    return absl::DataLossError(absl::StrCat(source.name(), ": frame ", t, " table holds ", r.stored_bytes,
                                            " bytes for ", blocks, " blocks"));
  }
  std::string bytes(r.stored_bytes, '\0');
  VOXCAST_RETURN_IF_ERROR(source.Read(r.offset, r.stored_bytes, bytes.data()));
  if (esw::Crc32c(bytes.data(), bytes.size()) != r.crc32c) {
    return absl::DataLossError(absl::StrCat(source.name(), ": frame ", t, " table: CRC32C mismatch"));
  }
  std::vector<uint32_t> table(blocks);
  std::memcpy(table.data(), bytes.data(), bytes.size());
  return table;
}

absl::StatusOr<std::vector<PlannedUnit>> PlanKeyBlockChunks(const KeyBlockIndex& index, int64_t t, const esw::Box& box,
                                                            const std::vector<uint32_t>& table) {
  VOXCAST_RETURN_IF_ERROR(CheckFrame(index, t));
  const Dims& d = index.dims;
  if (box.empty() || !esw::WholeFrame(d).Contains(box)) {
    return absl::OutOfRangeError(absl::StrCat("region ", box.lo[0], ",", box.lo[1], ",", box.lo[2], " - ", box.hi[0],
                                              ",", box.hi[1], ",", box.hi[2], " is empty or outside the ", d.x, "x",
                                              d.y, "x", d.z, " frame"));
  }
  if (table.size() != static_cast<size_t>(BlocksPerFrame(index))) {
    return absl::InvalidArgumentError(absl::StrCat("frame ", t, " table of ", table.size(), " entries for ",
                                                   BlocksPerFrame(index), " blocks"));
  }
  const size_t group = GroupOfFrame(index, t);
  const GroupOfFrames& g = index.groups[group];
  const auto grid = BlockGrid(index);
  const auto& bs = index.block;
  std::set<uint32_t> chunks;
  for (int64_t bz = box.lo[2] / bs[2]; bz <= (box.hi[2] - 1) / bs[2]; ++bz)
    for (int64_t by = box.lo[1] / bs[1]; by <= (box.hi[1] - 1) / bs[1]; ++by)
      for (int64_t bx = box.lo[0] / bs[0]; bx <= (box.hi[0] - 1) / bs[0]; ++bx) {
        const int64_t b = (bz * grid[1] + by) * grid[0] + bx;
        const uint32_t k = table[b];
        if (k >= g.keyblocks) {
          return absl::DataLossError(absl::StrCat("frame ", t, " block ", b, " refers to KeyBlock ", k, " of ",
                                                  g.keyblocks));
        }
        chunks.insert(k / kChunkKeyBlocks);
      }
  std::vector<PlannedUnit> units;
  for (uint32_t c : chunks) {
    const esw::UnitRef& r = g.chunks[c];
    units.push_back({r.offset, r.stored_bytes, r.crc32c, absl::StrCat("group ", group, " KeyBlock chunk ", c)});
  }
  std::sort(units.begin(), units.end(), [](const PlannedUnit& a, const PlannedUnit& b) { return a.offset < b.offset; });
  return units;
}

}  // namespace voxcast::keyblock
