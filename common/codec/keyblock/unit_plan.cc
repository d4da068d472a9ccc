#include "common/codec/keyblock/unit_plan.h"

#include <algorithm>
#include <cstring>
#include <set>

#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "common/codec/container/container.h"
#include "common/codec/container/unit_io.h"

namespace voxcast::keyblock {
namespace {

// The group of frames holding frame t (DecodeInto's search).
size_t GroupOfFrame(const KeyBlockIndex& x, int64_t t) {
  size_t g = 0;
  while (g + 1 < x.groups.size() && t >= static_cast<int64_t>(x.groups[g].first_frame) + x.groups[g].frames) ++g;
  return g;
}

}  // namespace

absl::StatusOr<std::vector<PlannedUnit>> PlanKeyBlockLayout(const container::ByteSource& source) {
  return container::PlanLayout(source, kKeyBlockFormat, ParseKeyBlockIndex);
}

absl::StatusOr<std::vector<PlannedUnit>> PlanKeyBlockTable(const KeyBlockIndex& index, int64_t t) {
  VOXCAST_RETURN_IF_ERROR(CheckFrame(index.dims, t));
  return std::vector<PlannedUnit>{container::PlanUnit(index.tables[t], absl::StrCat("frame ", t, " table"))};
}

absl::StatusOr<std::vector<uint32_t>> ReadKeyBlockTable(const KeyBlockIndex& index, int64_t t,
                                                        const container::ByteSource& source) {
  VOXCAST_RETURN_IF_ERROR(CheckFrame(index.dims, t));
  const container::UnitRef& r = index.tables[t];
  const uint64_t blocks = static_cast<uint64_t>(BlocksPerFrame(index));
  if (r.stored_bytes != blocks * sizeof(uint32_t)) {
    return absl::DataLossError(absl::StrCat(source.name(), ": frame ", t, " table holds ", r.stored_bytes,
                                            " bytes for ", blocks, " blocks"));
  }
  VOXCAST_ASSIGN_OR_RETURN(std::string bytes,
                           container::UnitReader().Read(source, r, absl::StrCat("frame ", t, " table")));
  std::vector<uint32_t> table(blocks);
  std::memcpy(table.data(), bytes.data(), bytes.size());
  return table;
}

absl::StatusOr<std::vector<PlannedUnit>> PlanKeyBlockChunks(const KeyBlockIndex& index, int64_t t, const Box& box,
                                                            const std::vector<uint32_t>& table) {
  VOXCAST_RETURN_IF_ERROR(CheckFrame(index.dims, t));
  VOXCAST_RETURN_IF_ERROR(CheckBoxInFrame(box, index.dims));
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
    const container::UnitRef& r = g.chunks[c];
    units.push_back(container::PlanUnit(g.chunks[c], absl::StrCat("group ", group, " KeyBlock chunk ", c)));
  }
  container::SortByOffset(units);
  return units;
}

}  // namespace voxcast::keyblock
