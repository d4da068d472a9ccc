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

absl::StatusOr<KeyBlockStats> EncodeKeyBlock(const Study& s, const KeyBlockOptions& o, std::string& out) {
  const auto t0 = std::chrono::steady_clock::now();
  if (s.type() == VoxelType::kF32) return absl::InvalidArgumentError("KeyBlock codes integer voxels; this study holds float32");
  for (int b : o.block)
    if (b < 1 || b > 256) return absl::InvalidArgumentError("--block edges must be 1..256");
  if (!(o.dthres >= 0) || std::isinf(o.dthres)) return absl::InvalidArgumentError("--dthres must be >= 0");
  if (o.gof < 0) return absl::InvalidArgumentError("--gof must be >= 0");
  VOXCAST_RETURN_IF_ERROR(ValidateGeometry(s, "KeyBlock encode"));
  const Dims& d = s.dims();
  KeyBlockIndex x;
  x.dims = d;
  x.type = s.type();
  x.bits_stored = static_cast<uint8_t>(std::clamp<int>(s.bits_stored, 1, 8 * VoxelSize(s.type())));
  x.block = {static_cast<uint16_t>(o.block[0]), static_cast<uint16_t>(o.block[1]), static_cast<uint16_t>(o.block[2])};
  x.dthres = o.dthres;
  x.branching = static_cast<uint16_t>(o.branching);
  const auto grid = BlockGrid(x);
  const int64_t per_frame = BlocksPerFrame(x);
  const int m = o.block[0] * o.block[1] * o.block[2];
  const auto [lo, hi] = s.StoredRange();
  const double scale = hi > lo ? 255.0 / (hi - lo) : 1.0;  // distances on the 0..255 scale

  out = container::SerializeHeader(kKeyBlockFormat, 0);
  container::UnitWriter units(out);  // stored as they are: KeyBlock units are never zstd frames
  VOXCAST_ASSIGN_OR_RETURN(x.metadata, units.Write(container::MetadataJson(s)));
  KeyBlockStats st;
  const int64_t gof = o.gof > 0 ? o.gof : d.t;
  std::vector<float> block(m);
  std::vector<std::string> tables(d.t);
  const int64_t total_blocks = per_frame * d.t;
  int64_t done = 0;  // blocks scanned, over all groups
  auto report = [&](double fraction) {
    EncodeProgress p;
    p.fraction = fraction;
    p.blocks_done = done;
    p.bytes_in = static_cast<uint64_t>(static_cast<double>(s.TotalBytes()) * done / total_blocks);
    p.bytes_out = out.size();
    return o.progress(p);
  };
  auto cancelled = [&] {
    return absl::CancelledError(absl::StrCat("KeyBlock encode cancelled after ", done, " of ", total_blocks, " blocks"));
  };
  for (int64_t g0 = 0; g0 < d.t; g0 += gof) {
    const int64_t g1 = std::min(d.t, g0 + gof);
    VOXCAST_ASSIGN_OR_RETURN(CfTree tree, CfTree::Create(m, {.branching = o.branching,
                                                             .threshold = o.dthres,
                                                             .beam = o.beam,
                                                             .max_clusters = o.max_keyblocks,
                                                             .expected_blocks = (g1 - g0) * per_frame}));
    std::vector<int64_t> assign(static_cast<size_t>((g1 - g0) * per_frame));
    size_t i = 0;
    for (int64_t t = g0; t < g1; ++t)
      for (int64_t bz = 0; bz < grid[2]; ++bz)
        for (int64_t by = 0; by < grid[1]; ++by)
          for (int64_t bx = 0; bx < grid[0]; ++bx, ++i) {
            int v = 0;
            for (int k = 0; k < o.block[2]; ++k) {
              const int64_t z = std::min(d.z - 1, bz * o.block[2] + k);  // edge blocks: replicated
              for (int j = 0; j < o.block[1]; ++j) {
                const int64_t y = std::min(d.y - 1, by * o.block[1] + j);
                for (int q = 0; q < o.block[0]; ++q) {
                  const int64_t xx = std::min(d.x - 1, bx * o.block[0] + q);
                  block[v++] = static_cast<float>((s.StoredValue(xx, y, z, t) - lo) * scale);
                }
              }
            }
            tree.Insert(block.data());
            ++done;
            // The scan is nearly all of the work; fraction 1 waits for the file's end.
            if (o.progress && done % kProgressBlocks == 0 &&
                !report(std::min(0.999, static_cast<double>(done) / total_blocks))) {
              return cancelled();
            }
          }
    for (size_t k = 0; k < assign.size(); ++k) assign[k] = tree.ClusterOfBlock(static_cast<int64_t>(k));
    st.final_dthres = std::max(st.final_dthres, tree.threshold());
    st.rebuilds += tree.rebuilds();
    // KeyBlocks in order of first use, each with its last-volume number.
    std::unordered_map<int64_t, uint32_t> order;
    std::vector<int64_t> clusters;
    std::vector<uint32_t> lvn;
    for (size_t k = 0; k < assign.size(); ++k) {
      const uint32_t t = static_cast<uint32_t>(g0 + static_cast<int64_t>(k) / per_frame);
      auto [it, fresh] = order.emplace(assign[k], static_cast<uint32_t>(clusters.size()));
      if (fresh) {
        clusters.push_back(assign[k]);
        lvn.push_back(t);
      }
      lvn[it->second] = t;
      const uint32_t idx = it->second;
      tables[t].append(reinterpret_cast<const char*>(&idx), sizeof(idx));
    }
    GroupOfFrames g;
    g.first_frame = static_cast<uint32_t>(g0);
    g.frames = static_cast<uint32_t>(g1 - g0);
    g.keyblocks = static_cast<uint32_t>(clusters.size());
    for (size_t c0 = 0; c0 < clusters.size(); c0 += kChunkKeyBlocks) {
      std::string chunk;
      for (size_t k = c0; k < std::min(clusters.size(), c0 + kChunkKeyBlocks); ++k) {
        for (double c : tree.cluster(clusters[k]).centroid) {
          const double v = std::clamp(std::nearbyint(c / scale + lo), lo, hi);  // back to stored units
          switch (s.type()) {
            case VoxelType::kU8: PutValue<uint8_t>(chunk, v); break;
            case VoxelType::kI16: PutValue<int16_t>(chunk, v); break;
            case VoxelType::kU16: PutValue<uint16_t>(chunk, v); break;
            case VoxelType::kF32: break;
          }
        }
        chunk.append(reinterpret_cast<const char*>(&lvn[k]), sizeof(uint32_t));
      }
      VOXCAST_ASSIGN_OR_RETURN(container::UnitRef ref, units.Write(chunk));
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
  if (o.progress && !report(1.0)) return cancelled();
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
