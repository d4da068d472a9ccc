#include "common/codec/keyblock/format.h"

#include <cstring>

#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "common/codec/container/little_endian.h"
#include "common/codec/container/metadata.h"

namespace voxcast::keyblock {
namespace {

using container::kFooterBytes;
using container::kHeaderBytes;
using Writer = container::LeWriter;

absl::Status Loss(absl::string_view what) { return absl::DataLossError(absl::StrCat("KeyBlock index: ", what)); }

}  // namespace

std::array<int64_t, 3> BlockGrid(const KeyBlockIndex& x) {
  return {(x.dims.x + x.block[0] - 1) / x.block[0], (x.dims.y + x.block[1] - 1) / x.block[1],
          (x.dims.z + x.block[2] - 1) / x.block[2]};
}

int64_t BlocksPerFrame(const KeyBlockIndex& x) {
  const auto g = BlockGrid(x);
  return g[0] * g[1] * g[2];
}

size_t KeyBlockRecordBytes(const KeyBlockIndex& x) {
  return static_cast<size_t>(x.block[0]) * x.block[1] * x.block[2] * VoxelSize(x.type) + sizeof(uint32_t);
}

std::string SerializeKeyBlockIndex(const KeyBlockIndex& x) {
  Writer w;
  container::PutVoxelGrid(w, x.dims, x.type, x.bits_stored);
  for (uint16_t b : x.block) w.Put<uint16_t>(b);
  w.Put<double>(x.dthres);
  w.Put<uint16_t>(x.branching);
  w.PutRef(x.metadata);
  w.Put<uint32_t>(static_cast<uint32_t>(x.groups.size()));
  for (const GroupOfFrames& g : x.groups) {
    w.Put<uint32_t>(g.first_frame);
    w.Put<uint32_t>(g.frames);
    w.Put<uint32_t>(g.keyblocks);
    for (const container::UnitRef& r : g.chunks) w.PutRef(r);
  }
  for (const container::UnitRef& r : x.tables) w.PutRef(r);
  return std::move(w.str());
}

absl::StatusOr<KeyBlockIndex> ParseKeyBlockIndex(absl::string_view bytes, uint64_t file_size) {
  container::LeReader r(bytes, "KeyBlock index");
  KeyBlockIndex x;
  uint32_t groups;
  VOXCAST_RETURN_IF_ERROR(container::GetVoxelGrid(r, "KeyBlock index", x.dims, x.type, x.bits_stored));
  if (!(r.Get(x.block[0]) && r.Get(x.block[1]) && r.Get(x.block[2]) && r.Get(x.dthres) && r.Get(x.branching) &&
        r.GetRef(x.metadata) && r.Get(groups))) {
    return Loss("truncated");
  }
  for (uint16_t b : x.block)
    if (b == 0 || b > 256) return Loss(absl::StrCat("block edge ", b));
  const uint64_t data_end = file_size >= kFooterBytes ? file_size - kFooterBytes : 0;
  auto check = [&](const container::UnitRef& u, uint64_t exact, const std::string& what) -> absl::Status {
    if (u.offset < kHeaderBytes || u.offset > data_end || u.stored_bytes > data_end - u.offset) {
      return Loss(absl::StrCat(what, " lies outside the file"));
    }
    if (u.raw_bytes != u.stored_bytes || (exact && u.raw_bytes != exact)) {
      return Loss(absl::StrCat(what, " has ", u.raw_bytes, " bytes, expected ", exact));
    }
    return absl::OkStatus();
  };
  if (auto s = check(x.metadata, 0, "metadata"); !s.ok()) return s;
  if (x.metadata.stored_bytes > (1u << 24)) return Loss("metadata too large");
  if (groups == 0 || groups > x.dims.t) return Loss(absl::StrCat(groups, " groups of frames"));
  const size_t record = KeyBlockRecordBytes(x);
  uint32_t next_frame = 0;
  x.groups.resize(groups);
  for (uint32_t i = 0; i < groups; ++i) {
    GroupOfFrames& g = x.groups[i];
    if (!(r.Get(g.first_frame) && r.Get(g.frames) && r.Get(g.keyblocks))) return Loss("truncated");
    if (g.first_frame != next_frame || g.frames == 0 || g.frames > x.dims.t - next_frame) {
      return Loss(absl::StrCat("group ", i, " does not continue the frames"));
    }
    next_frame += g.frames;
    if (g.keyblocks == 0 || g.keyblocks > static_cast<uint64_t>(BlocksPerFrame(x)) * g.frames) {
      return Loss(absl::StrCat("group ", i, " has ", g.keyblocks, " KeyBlocks"));
    }
    const uint32_t chunks = (g.keyblocks + kChunkKeyBlocks - 1) / kChunkKeyBlocks;
    g.chunks.resize(chunks);
    for (uint32_t c = 0; c < chunks; ++c) {
      if (!r.GetRef(g.chunks[c])) return Loss("truncated");
      const uint32_t n = std::min(kChunkKeyBlocks, g.keyblocks - c * kChunkKeyBlocks);
      if (auto s = check(g.chunks[c], n * record, absl::StrCat("group ", i, " chunk ", c)); !s.ok()) return s;
    }
  }
  if (next_frame != x.dims.t) return Loss("groups do not cover every frame");
  x.tables.resize(x.dims.t);
  const uint64_t table = static_cast<uint64_t>(BlocksPerFrame(x)) * sizeof(uint32_t);
  for (int64_t t = 0; t < x.dims.t; ++t) {
    if (!r.GetRef(x.tables[t])) return Loss("truncated");
    if (auto s = check(x.tables[t], table, absl::StrCat("frame ", t, " table")); !s.ok()) return s;
  }
  if (r.remaining() != 0) return Loss("trailing bytes");
  return x;
}

}  // namespace voxcast::keyblock
