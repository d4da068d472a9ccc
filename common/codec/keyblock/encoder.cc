#include "common/codec/keyblock/encoder.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <unordered_map>

#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "common/codec/container/byte_source.h"
#include "common/codec/container/container.h"
#include "common/codec/container/metadata.h"
#include "common/codec/container/unit_io.h"
#include "common/codec/keyblock/birch.h"
#include "common/codec/keyblock/format.h"

namespace voxcast::keyblock {
namespace {

template <typename T>
void PutValue(std::string& out, double v) {
  const T x = static_cast<T>(v);
  out.append(reinterpret_cast<const char*>(&x), sizeof(T));
}

}  // namespace

namespace {

// What a KeyBlock encode refuses: float voxels, block edges outside 1..256, a negative or
// infinite D_thres, a negative group of frames, and a study's bad geometry.
absl::Status CheckKeyBlockOptions(const Study& s, const KeyBlockOptions& o) {
  if (s.type() == VoxelType::kF32) return absl::InvalidArgumentError("KeyBlock codes integer voxels; this study holds float32");
  for (int b : o.block)
    if (b < 1 || b > 256) return absl::InvalidArgumentError("--block edges must be 1..256");
  if (!(o.dthres >= 0) || std::isinf(o.dthres)) return absl::InvalidArgumentError("--dthres must be >= 0");
  if (o.gof < 0) return absl::InvalidArgumentError("--gof must be >= 0");
  return ValidateGeometry(s, "KeyBlock encode");
}

// The scan of Algorithm 1 (§2.2.1.1) over a group of frames: every block, in frame, z, y, x
// order, on the 0..255 scale the distances of eq. 2.1 and D_thres are measured on, inserted
// into the CF tree; progress counted over all groups.
struct BlockScan {
  const Study& s;
  const KeyBlockOptions& o;
  const std::string& out;  // the file so far: progress reports its size
  std::array<int64_t, 3> grid;
  int64_t per_frame = 0, total_blocks = 0;
  double lo = 0, scale = 1;
  int64_t done = 0;  // blocks scanned, over all groups
  std::vector<float> block;

  bool Report(double fraction) const {
    EncodeProgress p;
    p.fraction = fraction;
    p.blocks_done = done;
    p.bytes_in = static_cast<uint64_t>(static_cast<double>(s.TotalBytes()) * done / total_blocks);
    p.bytes_out = out.size();
    return o.progress(p);
  }
  absl::Status Cancelled() const {
    return absl::CancelledError(absl::StrCat("KeyBlock encode cancelled after ", done, " of ", total_blocks, " blocks"));
  }

  // Block (bx, by, bz) of frame t; edge blocks replicate the last voxel.
  void ReadBlock(int64_t t, int64_t bx, int64_t by, int64_t bz) {
    const Dims& d = s.dims();
    int v = 0;
    for (int k = 0; k < o.block[2]; ++k) {
      const int64_t z = std::min(d.z - 1, bz * o.block[2] + k);
      for (int j = 0; j < o.block[1]; ++j) {
        const int64_t y = std::min(d.y - 1, by * o.block[1] + j);
        for (int q = 0; q < o.block[0]; ++q) {
          const int64_t xx = std::min(d.x - 1, bx * o.block[0] + q);
          block[v++] = static_cast<float>((s.StoredValue(xx, y, z, t) - lo) * scale);
        }
      }
    }
  }

  // Frames [g0, g1) into `tree`; returns each block's cluster after the scan (threshold
  // growth renumbers clusters as it merges them).
  absl::StatusOr<std::vector<int64_t>> ScanGroup(int64_t g0, int64_t g1, CfTree& tree) {
    for (int64_t t = g0; t < g1; ++t)
      for (int64_t bz = 0; bz < grid[2]; ++bz)
        for (int64_t by = 0; by < grid[1]; ++by)
          for (int64_t bx = 0; bx < grid[0]; ++bx) {
            ReadBlock(t, bx, by, bz);
            tree.Insert(block.data());
            ++done;
            // The scan is nearly all of the work; fraction 1 waits for the file's end.
            if (o.progress && done % kProgressBlocks == 0 &&
                !Report(std::min(0.999, static_cast<double>(done) / total_blocks))) {
              return Cancelled();
            }
          }
    std::vector<int64_t> assign(static_cast<size_t>((g1 - g0) * per_frame));
    for (size_t k = 0; k < assign.size(); ++k) assign[k] = tree.ClusterOfBlock(static_cast<int64_t>(k));
    return assign;
  }
};

// A group's KeyBlocks in order of first use, each with its last-volume number; each block's
// KeyBlock number is appended to its frame's table.
struct GroupKeyBlocks {
  std::vector<int64_t> clusters;
  std::vector<uint32_t> lvn;
};

GroupKeyBlocks OrderKeyBlocks(const std::vector<int64_t>& assign, int64_t g0, int64_t per_frame,
                              std::vector<std::string>& tables) {
  GroupKeyBlocks kb;
  std::unordered_map<int64_t, uint32_t> order;
  for (size_t k = 0; k < assign.size(); ++k) {
    const uint32_t t = static_cast<uint32_t>(g0 + static_cast<int64_t>(k) / per_frame);
    auto [it, fresh] = order.emplace(assign[k], static_cast<uint32_t>(kb.clusters.size()));
    if (fresh) {
      kb.clusters.push_back(assign[k]);
      kb.lvn.push_back(t);
    }
    kb.lvn[it->second] = t;
    const uint32_t idx = it->second;
    tables[t].append(reinterpret_cast<const char*>(&idx), sizeof(idx));
  }
  return kb;
}

// KeyBlocks [c0, c0 + kChunkKeyBlocks): each centroid (eq. 2.4) back in stored units, then
// its last-volume number.
std::string KeyBlockChunk(const CfTree& tree, const GroupKeyBlocks& kb, size_t c0, VoxelType type, double lo,
                          double hi, double scale) {
  std::string chunk;
  for (size_t k = c0; k < std::min(kb.clusters.size(), c0 + kChunkKeyBlocks); ++k) {
    for (double c : tree.cluster(kb.clusters[k]).centroid) {
      const double v = std::clamp(std::nearbyint(c / scale + lo), lo, hi);  // back to stored units
      switch (type) {
        case VoxelType::kU8: PutValue<uint8_t>(chunk, v); break;
        case VoxelType::kI16: PutValue<int16_t>(chunk, v); break;
        case VoxelType::kU16: PutValue<uint16_t>(chunk, v); break;
        case VoxelType::kF32: break;
      }
    }
    chunk.append(reinterpret_cast<const char*>(&kb.lvn[k]), sizeof(uint32_t));
  }
  return chunk;
}

}  // namespace

// §2.2.1: per group of frames, the blocks clustered by BIRCH (Algorithm 1, eqs. 2.1-2.7), the
// KeyBlocks (cluster centroids) written in chunks, each frame's table of KeyBlock numbers,
// the index and the footer; the stats give eq. 2.8's space savings.
absl::StatusOr<KeyBlockStats> EncodeKeyBlock(const Study& s, const KeyBlockOptions& o, std::string& out) {
  const auto t0 = std::chrono::steady_clock::now();
  VOXCAST_RETURN_IF_ERROR(CheckKeyBlockOptions(s, o));
  const Dims& d = s.dims();
  KeyBlockIndex x;
  x.dims = d;
  x.type = s.type();
  x.bits_stored = static_cast<uint8_t>(std::clamp<int>(s.bits_stored, 1, 8 * VoxelSize(s.type())));
  x.block = {static_cast<uint16_t>(o.block[0]), static_cast<uint16_t>(o.block[1]), static_cast<uint16_t>(o.block[2])};
  x.dthres = o.dthres;
  x.branching = static_cast<uint16_t>(o.branching);
  const int64_t per_frame = BlocksPerFrame(x);
  const int m = o.block[0] * o.block[1] * o.block[2];
  const auto [lo, hi] = s.StoredRange();
  const double scale = hi > lo ? 255.0 / (hi - lo) : 1.0;  // distances on the 0..255 scale

  out = container::SerializeHeader(kKeyBlockFormat, 0);
  container::UnitWriter units(out);  // stored as they are: KeyBlock units are never zstd frames
  VOXCAST_ASSIGN_OR_RETURN(x.metadata, units.Write(container::MetadataJson(s)));
  KeyBlockStats st;
  const int64_t gof = o.gof > 0 ? o.gof : d.t;
  std::vector<std::string> tables(d.t);
  BlockScan scan{.s = s, .o = o, .out = out, .grid = BlockGrid(x), .per_frame = per_frame,
                 .total_blocks = per_frame * d.t, .lo = lo, .scale = scale, .block = std::vector<float>(m)};
  for (int64_t g0 = 0; g0 < d.t; g0 += gof) {
    const int64_t g1 = std::min(d.t, g0 + gof);
    VOXCAST_ASSIGN_OR_RETURN(CfTree tree, CfTree::Create(m, {.branching = o.branching,
                                                             .threshold = o.dthres,
                                                             .beam = o.beam,
                                                             .max_clusters = o.max_keyblocks,
                                                             .expected_blocks = (g1 - g0) * per_frame}));
    VOXCAST_ASSIGN_OR_RETURN(const std::vector<int64_t> assign, scan.ScanGroup(g0, g1, tree));
    st.final_dthres = std::max(st.final_dthres, tree.threshold());
    st.rebuilds += tree.rebuilds();
    const GroupKeyBlocks kb = OrderKeyBlocks(assign, g0, per_frame, tables);
    GroupOfFrames g;
    g.first_frame = static_cast<uint32_t>(g0);
    g.frames = static_cast<uint32_t>(g1 - g0);
    g.keyblocks = static_cast<uint32_t>(kb.clusters.size());
    for (size_t c0 = 0; c0 < kb.clusters.size(); c0 += kChunkKeyBlocks) {
      VOXCAST_ASSIGN_OR_RETURN(container::UnitRef ref, units.Write(KeyBlockChunk(tree, kb, c0, s.type(), lo, hi, scale)));
      g.chunks.push_back(ref);
    }
    st.keyblocks += g.keyblocks;
    x.groups.push_back(std::move(g));
  }
  for (int64_t t = 0; t < d.t; ++t) {
    VOXCAST_ASSIGN_OR_RETURN(container::UnitRef ref, units.Write(tables[t]));
    x.tables.push_back(ref);
  }
  container::AppendIndexAndFooter(kKeyBlockFormat, SerializeKeyBlockIndex(x), out);
  if (o.progress && !scan.Report(1.0)) return scan.Cancelled();
  st.bytes = out.size();
  st.blocks = per_frame * d.t;
  st.space_savings = 1.0 - static_cast<double>(out.size()) / static_cast<double>(s.TotalBytes());
  st.encode_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  return st;
}

absl::StatusOr<KeyBlockStats> EncodeKeyBlockFile(const Study& study, const KeyBlockOptions& options,
                                                 const std::string& path) {
  std::string bytes;
  VOXCAST_ASSIGN_OR_RETURN(KeyBlockStats st, EncodeKeyBlock(study, options, bytes));
  VOXCAST_RETURN_IF_ERROR(container::WriteFileAtomically(path, bytes));
  return st;
}

}  // namespace voxcast::keyblock
