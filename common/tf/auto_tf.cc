#include "common/tf/auto_tf.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <map>
#include <cmath>
#include <numeric>
#include <queue>
#include <unordered_map>

#include <nlohmann/json.hpp>

#include "absl/strings/str_cat.h"
#include "common/base/parallel.h"
#include "common/base/status_macros.h"

namespace voxcast {
namespace {

double MsSince(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

// Union-find over small integer ids.
struct Dsu {
  explicit Dsu(int n) : parent(n) { std::iota(parent.begin(), parent.end(), 0); }
  int Find(int x) {
    while (parent[x] != x) x = parent[x] = parent[parent[x]];
    return x;
  }
  void Join(int a, int b) {
    a = Find(a);
    b = Find(b);
    if (a != b) parent[std::max(a, b)] = std::min(a, b);
  }
  std::vector<int> parent;
};

// HSV <-> RGB, components in 0..1 (for eq. 4.16's brightness scaling).
std::array<double, 3> ToHsv(const std::array<float, 3>& c) {
  const double mx = std::max({c[0], c[1], c[2]}), mn = std::min({c[0], c[1], c[2]}), d = mx - mn;
  double h = 0;
  if (d > 0) {
    if (mx == c[0]) h = std::fmod((c[1] - c[2]) / d + 6, 6.0);
    else if (mx == c[1]) h = (c[2] - c[0]) / d + 2;
    else h = (c[0] - c[1]) / d + 4;
  }
  return {h / 6, mx > 0 ? d / mx : 0, mx};
}
std::array<double, 3> FromHsv(const std::array<double, 3>& hsv) {
  const double h = hsv[0] * 6, s = hsv[1], v = hsv[2];
  const int i = static_cast<int>(std::floor(h)) % 6;
  const double f = h - std::floor(h), p = v * (1 - s), q = v * (1 - s * f), t = v * (1 - s * (1 - f));
  switch (i) {
    case 0: return {v, t, p};
    case 1: return {q, v, p};
    case 2: return {p, v, t};
    case 3: return {p, q, v};
    case 4: return {t, p, v};
    default: return {v, p, q};
  }
}

}  // namespace

std::vector<int> MeanShiftHistogram(const std::vector<uint32_t>& counts, int n, double bandwidth, double rho,
                                    int threads) {
  std::vector<int> out(counts.size(), -1);
  if (n <= 0 || counts.size() != static_cast<size_t>(n) * n || !(bandwidth > 0)) return out;
  // Row prefix sums of w and w*l: a disc's weighted sums cost one lookup pair per row.
  std::vector<double> pw(static_cast<size_t>(n) * (n + 1), 0), pl(pw.size(), 0);
  std::vector<int> bins;
  for (int h = 0; h < n; ++h) {
    for (int l = 0; l < n; ++l) {
      const double w = counts[static_cast<size_t>(h) * n + l];
      const size_t at = static_cast<size_t>(h) * (n + 1) + l;
      pw[at + 1] = pw[at] + w;
      pl[at + 1] = pl[at] + w * l;
      if (w > 0) bins.push_back(h * n + l);
    }
  }
  const double b2 = bandwidth * bandwidth;
  std::vector<LhPoint> modes(bins.size());
  // Trajectories merge: once a path enters a bin whose own path has converged, it adopts
  // that bin's mode (the paths differ by under a bin there, far below the B/2 at which
  // modes are merged anyway). known[bin] = 1 + the index of that bin's converged point.
  std::unique_ptr<std::atomic<int32_t>[]> known(new std::atomic<int32_t>[static_cast<size_t>(n) * n]);
  for (size_t b = 0; b < static_cast<size_t>(n) * n; ++b) known[b].store(0, std::memory_order_relaxed);
  ParallelFor(0, static_cast<int64_t>(bins.size()), threads, 64, [&](int64_t lo, int64_t hi, int) {
    std::vector<size_t> path;
    for (int64_t k = lo; k < hi; ++k) {
      double cl = bins[k] % n, ch = bins[k] / n;
      LhPoint mode;
      bool adopted = false;
      path.clear();
      for (int it = 0; it < 500; ++it) {
        double sw = 0, sl = 0, sh = 0;
        const int r0 = std::max(0, static_cast<int>(std::ceil(ch - bandwidth)));
        const int r1 = std::min(n - 1, static_cast<int>(std::floor(ch + bandwidth)));
        for (int r = r0; r <= r1; ++r) {
          const double half = std::sqrt(std::max(0.0, b2 - (r - ch) * (r - ch)));
          const int c0 = std::max(0, static_cast<int>(std::ceil(cl - half)));
          const int c1 = std::min(n - 1, static_cast<int>(std::floor(cl + half)));
          if (c0 > c1) continue;
          const size_t row = static_cast<size_t>(r) * (n + 1);
          const double w = pw[row + c1 + 1] - pw[row + c0];
          sw += w;
          sl += pl[row + c1 + 1] - pl[row + c0];
          sh += w * r;
        }
        if (sw <= 0) break;
        const double nl = sl / sw, nh = sh / sw;
        const double shift = std::hypot(nl - cl, nh - ch);
        cl = nl;
        ch = nh;
        if (shift < rho * bandwidth) break;
        const int bl = std::clamp(static_cast<int>(std::lround(cl)), 0, n - 1);
        const int bh = std::clamp(static_cast<int>(std::lround(ch)), 0, n - 1);
        const size_t at = static_cast<size_t>(bh) * n + bl;
        const int32_t j = known[at].load(std::memory_order_acquire);
        if (j > 0) {
          mode = modes[j - 1];
          adopted = true;
          break;
        }
        path.push_back(at);
      }
      modes[k] = adopted ? mode : LhPoint{cl, ch};
      known[bins[k]].store(static_cast<int32_t>(k + 1), std::memory_order_release);
      // The bins this path crossed lead where it led: later paths entering them stop there.
      for (size_t at : path) {
        int32_t expected = 0;
        known[at].compare_exchange_strong(expected, static_cast<int32_t>(k + 1), std::memory_order_release);
      }
    }
  });
  // Modes within bandwidth / 2 are one cluster (§4.3.2 step 6). Most paths adopted another's
  // mode, so the distinct modes are few: join those (a grid of cell B/2, each mode against
  // its cell and the 8 around it), then map every bin through its mode.
  const double link = bandwidth / 2;
  std::map<std::pair<double, double>, int> distinct;
  std::vector<int> mode_of(modes.size());
  std::vector<LhPoint> unique;
  for (size_t k = 0; k < modes.size(); ++k) {
    auto [it, fresh] = distinct.emplace(std::make_pair(modes[k].l, modes[k].h), static_cast<int>(unique.size()));
    if (fresh) unique.push_back(modes[k]);
    mode_of[k] = it->second;
  }
  Dsu modes_dsu(static_cast<int>(unique.size()));
  std::unordered_map<int64_t, std::vector<int>> grid;
  auto cell = [&](double v) { return static_cast<int64_t>(std::floor(v / link)); };
  for (size_t u = 0; u < unique.size(); ++u) grid[cell(unique[u].l) * 1000003 + cell(unique[u].h)].push_back(static_cast<int>(u));
  for (size_t u = 0; u < unique.size(); ++u) {
    const int64_t cx = cell(unique[u].l), cy = cell(unique[u].h);
    for (int64_t dx = -1; dx <= 1; ++dx)
      for (int64_t dy = -1; dy <= 1; ++dy) {
        auto it = grid.find((cx + dx) * 1000003 + cy + dy);
        if (it == grid.end()) continue;
        for (int j : it->second) {
          if (j < static_cast<int>(u) && std::hypot(unique[j].l - unique[u].l, unique[j].h - unique[u].h) <= link) {
            modes_dsu.Join(j, static_cast<int>(u));
          }
        }
      }
  }
  Dsu dsu(static_cast<int>(modes.size()));
  std::vector<int> first_of_root(unique.size(), -1);
  for (size_t k = 0; k < modes.size(); ++k) {
    const int r = modes_dsu.Find(mode_of[k]);
    if (first_of_root[r] < 0) first_of_root[r] = static_cast<int>(k);
    dsu.Join(first_of_root[r], static_cast<int>(k));
  }
  std::unordered_map<int, int> number;
  for (size_t k = 0; k < bins.size(); ++k) {
    const int root = dsu.Find(static_cast<int>(k));
    auto [it, fresh] = number.emplace(root, static_cast<int>(number.size()));
    out[bins[k]] = it->second;
  }
  return out;
}

namespace {

// §4.3.3: the spatial step runs "the same algorithm ... with the appropriate change of feature
// domain and bandwidth" as the LH step. Points are binned into cells of bandwidth / 4, and the
// mean shift runs over the occupied cells, each weighted by its points, as the LH step runs
// over histogram bins; per (z, y) row, prefix sums of the weights and of weight times x let
// the flat spherical kernel sum a row's span in O(1).
struct PositionCells {
  double cell = 0;                // mm per cell
  std::array<float, 3> lo{};      // the points' lower corner
  int64_t n[3] = {0, 0, 0};       // cells along x, y, z
  std::vector<int64_t> point_cell;  // each point's cell
  std::vector<double> pw, px;     // per row: prefix sums of w and w * x over x (cell coordinates)
  std::vector<int64_t> occupied;  // cells holding a point, in index order
  std::vector<int64_t> index_of;  // a cell's place in `occupied`, -1 when empty
};

// The points' bounding box, refused (InvalidArgument, naming the smallest bandwidth that
// fits) when the grid over it would be dense beyond kMaxMeanShiftCells.
absl::StatusOr<PositionCells> BinPositions(const std::vector<std::array<float, 3>>& points, double bandwidth) {
  PositionCells g;
  const double cell = g.cell = bandwidth / 4;
  std::array<float, 3> lo = points[0], hi = points[0];
  for (const auto& p : points) {
    for (int a = 0; a < 3; ++a) {
      lo[a] = std::min(lo[a], p[a]);
      hi[a] = std::max(hi[a], p[a]);
    }
  }
  g.lo = lo;
  double cells_wanted = 1;
  for (int a = 0; a < 3; ++a) cells_wanted *= std::floor((hi[a] - lo[a]) / cell) + 1;
  if (!(cells_wanted <= static_cast<double>(kMaxMeanShiftCells))) {
    // The grid is dense: a bandwidth far below the points' extent would take gigabytes.
    double smallest = bandwidth;
    for (int i = 0; i < 200; ++i) {
      smallest *= 1.1;
      double c = 1;
      for (int a = 0; a < 3; ++a) c *= std::floor((hi[a] - lo[a]) / (smallest / 4)) + 1;
      if (c <= static_cast<double>(kMaxMeanShiftCells)) break;
    }
    return absl::InvalidArgumentError(absl::StrCat("the spatial bandwidth B_XYZ ", bandwidth, " mm is too small for a cluster ",
                                                   hi[0] - lo[0], "x", hi[1] - lo[1], "x", hi[2] - lo[2], " mm across (",
                                                   cells_wanted, " cells of B_XYZ/4); use at least ",
                                                   std::ceil(smallest * 100) / 100, " mm"));
  }
  int64_t* n = g.n;
  for (int a = 0; a < 3; ++a) n[a] = static_cast<int64_t>(std::floor((hi[a] - lo[a]) / cell)) + 1;
  auto cell_of = [&](const std::array<float, 3>& p) {
    int64_t c[3];
    for (int a = 0; a < 3; ++a) c[a] = std::clamp<int64_t>(static_cast<int64_t>((p[a] - lo[a]) / cell), 0, n[a] - 1);
    return (c[2] * n[1] + c[1]) * n[0] + c[0];
  };
  const int64_t cells = n[0] * n[1] * n[2];
  std::vector<double> w(cells, 0);
  g.point_cell.resize(points.size());
  for (size_t k = 0; k < points.size(); ++k) {
    g.point_cell[k] = cell_of(points[k]);
    w[g.point_cell[k]] += 1;
  }
  const int64_t rows = n[1] * n[2];
  g.pw.assign(rows * (n[0] + 1), 0);
  g.px.assign(g.pw.size(), 0);
  for (int64_t r = 0; r < rows; ++r) {
    for (int64_t x = 0; x < n[0]; ++x) {
      const double v = w[r * n[0] + x];
      g.pw[r * (n[0] + 1) + x + 1] = g.pw[r * (n[0] + 1) + x] + v;
      g.px[r * (n[0] + 1) + x + 1] = g.px[r * (n[0] + 1) + x] + v * x;
      if (v > 0) g.occupied.push_back(r * n[0] + x);
    }
  }
  g.index_of.assign(cells, -1);
  for (size_t k = 0; k < g.occupied.size(); ++k) g.index_of[g.occupied[k]] = static_cast<int64_t>(k);
  return g;
}

// The mean shift from one occupied cell with a flat spherical kernel of `radius` cells: the
// weighted mean of the cells within it, up to 300 steps, until a step is below rho * radius.
std::array<double, 3> ShiftToMode(const PositionCells& g, int64_t start, double radius, double rho) {
  const int64_t* n = g.n;
  double c[3] = {static_cast<double>(start % n[0]), static_cast<double>((start / n[0]) % n[1]),
                 static_cast<double>(start / (n[0] * n[1]))};
  for (int it = 0; it < 300; ++it) {
    double sw = 0, sx = 0, sy = 0, sz = 0;
    const int64_t z0 = std::max<int64_t>(0, static_cast<int64_t>(std::ceil(c[2] - radius)));
    const int64_t z1 = std::min<int64_t>(n[2] - 1, static_cast<int64_t>(std::floor(c[2] + radius)));
    for (int64_t z = z0; z <= z1; ++z) {
      const double rz2 = radius * radius - (z - c[2]) * (z - c[2]);
      const double ry = std::sqrt(std::max(0.0, rz2));
      const int64_t y0 = std::max<int64_t>(0, static_cast<int64_t>(std::ceil(c[1] - ry)));
      const int64_t y1 = std::min<int64_t>(n[1] - 1, static_cast<int64_t>(std::floor(c[1] + ry)));
      for (int64_t y = y0; y <= y1; ++y) {
        const double rx = std::sqrt(std::max(0.0, rz2 - (y - c[1]) * (y - c[1])));
        const int64_t x0 = std::max<int64_t>(0, static_cast<int64_t>(std::ceil(c[0] - rx)));
        const int64_t x1 = std::min<int64_t>(n[0] - 1, static_cast<int64_t>(std::floor(c[0] + rx)));
        if (x0 > x1) continue;
        const int64_t row = (z * n[1] + y) * (n[0] + 1);
        const double ww = g.pw[row + x1 + 1] - g.pw[row + x0];
        sw += ww;
        sx += g.px[row + x1 + 1] - g.px[row + x0];
        sy += ww * y;
        sz += ww * z;
      }
    }
    if (sw <= 0) break;
    const double nx = sx / sw, ny = sy / sw, nz = sz / sw;
    const double shift = std::sqrt((nx - c[0]) * (nx - c[0]) + (ny - c[1]) * (ny - c[1]) + (nz - c[2]) * (nz - c[2]));
    c[0] = nx;
    c[1] = ny;
    c[2] = nz;
    if (shift < rho * radius) break;
  }
  return {c[0], c[1], c[2]};
}

// Modes within `link` of each other are joined into one cluster (a grid of link-sized cells
// finds the candidates).
void LinkModes(const std::vector<std::array<double, 3>>& modes, double link, Dsu& dsu) {
  std::unordered_map<int64_t, std::vector<int>> grid;
  auto key = [&](const std::array<double, 3>& m, int dx, int dy, int dz) {
    const int64_t gx = static_cast<int64_t>(std::floor(m[0] / link)) + dx;
    const int64_t gy = static_cast<int64_t>(std::floor(m[1] / link)) + dy;
    const int64_t gz = static_cast<int64_t>(std::floor(m[2] / link)) + dz;
    return (gz * 1000003 + gy) * 1000003 + gx;
  };
  for (size_t k = 0; k < modes.size(); ++k) grid[key(modes[k], 0, 0, 0)].push_back(static_cast<int>(k));
  for (size_t k = 0; k < modes.size(); ++k) {
    for (int dz = -1; dz <= 1; ++dz)
      for (int dy = -1; dy <= 1; ++dy)
        for (int dx = -1; dx <= 1; ++dx) {
          auto it = grid.find(key(modes[k], dx, dy, dz));
          if (it == grid.end()) continue;
          for (int j : it->second) {
            if (j >= static_cast<int>(k)) continue;
            const double ddx = modes[j][0] - modes[k][0], ddy = modes[j][1] - modes[k][1], ddz = modes[j][2] - modes[k][2];
            if (ddx * ddx + ddy * ddy + ddz * ddz <= link * link) dsu.Join(j, static_cast<int>(k));
          }
        }
  }
}

}  // namespace

// §4.3.3 spatial mean shift: bin the points, shift each occupied cell to its mode, join
// modes within bandwidth / 2, and number the clusters in the order of the points.
absl::StatusOr<std::vector<int>> MeanShiftPositions(const std::vector<std::array<float, 3>>& points, double bandwidth,
                                                    double rho, int threads) {
  std::vector<int> out(points.size(), 0);
  if (points.empty() || !(bandwidth > 0)) return out;
  VOXCAST_ASSIGN_OR_RETURN(const PositionCells g, BinPositions(points, bandwidth));
  const double radius = bandwidth / g.cell;  // 4 cells
  std::vector<std::array<double, 3>> modes(g.occupied.size());
  ParallelFor(0, static_cast<int64_t>(g.occupied.size()), threads, 64, [&](int64_t b, int64_t e, int) {
    for (int64_t k = b; k < e; ++k) modes[k] = ShiftToMode(g, g.occupied[k], radius, rho);
  });
  // Modes within bandwidth / 2 (2 cells) are one cluster.
  Dsu dsu(static_cast<int>(modes.size()));
  LinkModes(modes, radius / 2, dsu);
  std::unordered_map<int, int> number;
  for (size_t k = 0; k < points.size(); ++k) {
    const int root = dsu.Find(static_cast<int>(g.index_of[g.point_cell[k]]));
    auto [it, fresh] = number.emplace(root, static_cast<int>(number.size()));
    out[k] = it->second;
  }
  return out;
}

namespace {

// A voxel's position in mm (index times spacing), as the spatial mean shift and the
// moments see it.
std::array<float, 3> VoxelPosition(const LhField& f, int64_t i) {
  const Dims& d = f.dims;
  return std::array<float, 3>{static_cast<float>((i % d.x) * f.spacing[0]),
                              static_cast<float>(((i / d.x) % d.y) * f.spacing[1]),
                              static_cast<float>((i / (d.x * d.y)) * f.spacing[2])};
}

}  // namespace

absl::Status AutoTf::Cluster() {
  const int threads = ThreadCount(options_.threads);
  initial_.clear();
  merges_.clear();
  removed_initial_ = dropped_small_ = 0;
  int k_initial = 0;
  int64_t min_voxels = 0;
  auto t0 = std::chrono::steady_clock::now();
  const std::vector<int> bin_cluster = ClusterLhBins(threads, k_initial, min_voxels);
  timings_.mean_shift_lh = MsSince(t0);

  // Each boundary voxel's LH cluster; in the three-step mode (§4.3.3) each LH cluster's
  // voxels are split by a mean shift of their positions, and the spatial clusters are the
  // hierarchy's initial clusters.
  AssignVoxels(bin_cluster);
  if (options_.three_step) {
    t0 = std::chrono::steady_clock::now();
    VOXCAST_RETURN_IF_ERROR(SplitSpatially(threads, min_voxels, k_initial));
    timings_.mean_shift_xyz = MsSince(t0);
  }
  t0 = std::chrono::steady_clock::now();
  const std::vector<int32_t> label = InitialMoments();
  const auto relations = NeighbourRelations(label, threads);
  timings_.neighbours = MsSince(t0);

  t0 = std::chrono::steady_clock::now();
  BuildHierarchy(relations, k_initial);
  timings_.hierarchy = MsSince(t0);
  return absl::OkStatus();
}

std::vector<int> AutoTf::ClusterLhBins(int threads, int& k_initial, int64_t& min_voxels) {
  // §4.3.2: B_LH is a fraction of max_LH; on the histogram's axes that is the fraction of n.
  const LhHistogram& h = histogram_;
  // Bins inside the diagonal window hold voxels within one material (§4.3.6): they are left
  // out of the mean shift, so a boundary's blob is not pulled into the diagonal's (on CT,
  // the bright in-material ridge would otherwise absorb whole boundaries, whose clusters the
  // per-cluster test below would then discard).
  const LhPolygon window = DiagonalWindow(h.n, h.n, options_.diagonal_window);
  auto on_diagonal = [&](double l, double hh) { return Contains(window, {l, hh}); };
  std::vector<uint32_t> off_diagonal = h.count;
  for (int b = 0; b < h.n * h.n; ++b) {
    if (off_diagonal[b] && on_diagonal(b % h.n + 0.5, b / h.n + 0.5)) off_diagonal[b] = 0;
  }
  std::vector<int> bin_cluster =
      MeanShiftHistogram(off_diagonal, h.n, options_.bandwidth_lh * h.n, options_.rho, threads);
  int k_found = 0;
  for (int c : bin_cluster) k_found = std::max(k_found, c + 1);
  std::vector<std::vector<LhPoint>> points(k_found);
  for (int b = 0; b < h.n * h.n; ++b) {
    if (bin_cluster[b] >= 0) points[bin_cluster[b]].push_back({b % h.n + 0.5, b / h.n + 0.5});
  }
  // §4.3.6: mean-shift clusters with a hull vertex in the diagonal window hold voxels inside
  // one material, not on a boundary: they are discarded (their voxels get no label) before
  // the hierarchy, so no boundary cluster absorbs them. The window is in bin coordinates,
  // max_L = max_H = n, its width options_.diagonal_window of the range.
  // Clusters of a handful of voxels are noise: isolated ones (no 26-neighbour of another
  // cluster) would otherwise sit at the top of the hierarchy, merged last, and take places
  // of the N_C from real boundaries. They are dropped like the diagonal's.
  std::vector<int64_t> cluster_voxels(k_found, 0);
  int64_t boundary_voxels = 0;
  for (int b = 0; b < h.n * h.n; ++b) {
    if (bin_cluster[b] >= 0) {
      cluster_voxels[bin_cluster[b]] += off_diagonal[b];
      boundary_voxels += off_diagonal[b];
    }
  }
  min_voxels =
      std::max<int64_t>(options_.min_cluster_voxels, std::llround(options_.min_cluster_fraction * boundary_voxels));
  std::vector<int> keep(k_found, -1);
  k_initial = 0;
  for (int c = 0; c < k_found; ++c) {
    if (IsNonBoundary(ConvexHull(points[c]), window)) {
      ++removed_initial_;
      continue;
    }
    if (cluster_voxels[c] < min_voxels) {
      ++dropped_small_;
      continue;
    }
    keep[c] = k_initial++;
  }
  initial_.resize(k_initial);
  for (int c = 0; c < k_found; ++c) {
    if (keep[c] >= 0) initial_[keep[c]].bins = std::move(points[c]);
  }
  for (int& c : bin_cluster) c = c >= 0 ? keep[c] : -1;
  return bin_cluster;
}

void AutoTf::AssignVoxels(const std::vector<int>& bin_cluster) {
  const LhField& f = field_;
  const LhHistogram& h = histogram_;
  voxel_initial_.resize(f.voxel.size());
  const bool first = voxel_gradient_.size() != f.voxel.size();  // a re-clustering has them
  if (first) {
    voxel_gradient_.resize(f.voxel.size());
    voxel_value_.resize(f.voxel.size());
  }
  for (size_t k = 0; k < f.voxel.size(); ++k) {
    voxel_initial_[k] = bin_cluster[static_cast<size_t>(h.Bin(f.high[k])) * h.n + h.Bin(f.low[k])];
    if (first) {
      voxel_gradient_[k] = f.GradientMagnitude(f.voxel[k]);
      voxel_value_[k] = f.value[f.voxel[k]];
    }
  }
}

absl::Status AutoTf::SplitSpatially(int threads, int64_t min_voxels, int& k_initial) {
  const LhField& f = field_;
  const LhHistogram& h = histogram_;
  std::vector<std::vector<size_t>> members(k_initial);
  for (size_t k = 0; k < f.voxel.size(); ++k) {
    if (voxel_initial_[k] >= 0) members[voxel_initial_[k]].push_back(k);
  }
  int next = 0;
  std::vector<int64_t> sub_voxels;
  for (int c = 0; c < k_initial; ++c) {
    std::vector<std::array<float, 3>> pos(members[c].size());
    for (size_t m = 0; m < members[c].size(); ++m) pos[m] = VoxelPosition(f, f.voxel[members[c][m]]);
    VOXCAST_ASSIGN_OR_RETURN(const std::vector<int> sub,
                             MeanShiftPositions(pos, options_.bandwidth_xyz_mm, options_.rho, threads));
    int count = 0;
    for (int v : sub) count = std::max(count, v + 1);
    sub_voxels.resize(next + count, 0);
    for (size_t m = 0; m < members[c].size(); ++m) {
      voxel_initial_[members[c][m]] = next + sub[m];
      sub_voxels[next + sub[m]] += 1;
    }
    next += count;
  }
  // Spatial clusters of a handful of voxels are noise, as in the LH step.
  std::vector<int> renumber(next, -1);
  int kept = 0;
  for (int c = 0; c < next; ++c) {
    if (sub_voxels[c] >= min_voxels) renumber[c] = kept++;
    else ++dropped_small_;
  }
  for (int32_t& c : voxel_initial_) c = c >= 0 ? renumber[c] : -1;
  k_initial = kept;
  initial_.assign(k_initial, Initial());
  // Each spatial cluster's LH points: the distinct bins of its voxels.
  std::vector<std::pair<int, int>> cluster_bin;
  for (size_t k = 0; k < f.voxel.size(); ++k) {
    if (voxel_initial_[k] >= 0) {
      cluster_bin.push_back({voxel_initial_[k], h.Bin(f.high[k]) * h.n + h.Bin(f.low[k])});
    }
  }
  std::sort(cluster_bin.begin(), cluster_bin.end());
  cluster_bin.erase(std::unique(cluster_bin.begin(), cluster_bin.end()), cluster_bin.end());
  for (const auto& [c, b] : cluster_bin) initial_[c].bins.push_back({b % h.n + 0.5, b / h.n + 0.5});
  return absl::OkStatus();
}

// Eqs. 4.9-4.10 need only sums, so merged clusters' sizes come from these without touching
// voxels.
std::vector<int32_t> AutoTf::InitialMoments() {
  const LhField& f = field_;
  std::vector<int32_t> label(static_cast<size_t>(f.dims.VoxelsPerFrame()), -1);
  for (size_t k = 0; k < f.voxel.size(); ++k) {
    const int c = voxel_initial_[k];
    if (c < 0) continue;  // a non-boundary or noise cluster's voxel
    const int64_t i = f.voxel[k];
    label[i] = c;
    Initial& in = initial_[c];
    const std::array<float, 3> p = VoxelPosition(f, i);
    in.voxels += 1;
    for (int a = 0; a < 3; ++a) {
      in.sum[a] += p[a];
      in.sum_sq[a] += static_cast<double>(p[a]) * p[a];
    }
    in.max_gradient = std::max(in.max_gradient, voxel_gradient_[k]);
    in.max_value = std::max(in.max_value, voxel_value_[k]);
  }
  return label;
}

// Each unordered 26-neighbour pair once, through the 13 forward offsets, counted for both
// clusters.
std::vector<std::unordered_map<uint64_t, uint64_t>> AutoTf::NeighbourRelations(const std::vector<int32_t>& label,
                                                                                int threads) const {
  const Dims d = field_.dims;
  std::vector<std::unordered_map<uint64_t, uint64_t>> partial(threads);
  ParallelForEach(0, d.z, threads, [&](int64_t z, int w) {
    auto& nr = partial[w];
    for (int64_t y = 0; y < d.y; ++y)
      for (int64_t x = 0; x < d.x; ++x) {
        const int32_t a = label[(z * d.y + y) * d.x + x];
        if (a < 0) continue;
        for (int o = 0; o < 13; ++o) {
          // Offsets after (0,0,0) in (dz, dy, dx) order: 13 of the 26.
          const int code = 14 + o;
          const int dx = code % 3 - 1, dy = (code / 3) % 3 - 1, dz = code / 9 - 1;
          const int64_t xi = x + dx, yi = y + dy, zi = z + dz;
          if (xi < 0 || yi < 0 || zi >= d.z || xi >= d.x || yi >= d.y) continue;
          const int32_t b = label[(zi * d.y + yi) * d.x + xi];
          if (b < 0 || b == a) continue;
          nr[static_cast<uint64_t>(std::min(a, b)) << 32 | static_cast<uint32_t>(std::max(a, b))] += 1;
        }
      }
  });
  return partial;
}

// With a priority queue and the incremental updates of eqs. 4.6-4.8.
void AutoTf::BuildHierarchy(const std::vector<std::unordered_map<uint64_t, uint64_t>>& relations, int k_initial) {
  const int total = std::max(1, 2 * k_initial - 1);
  std::vector<std::unordered_map<int, double>> adj(total);
  std::vector<double> nr_total(total, 0);
  std::vector<int64_t> size(total, 0);
  std::vector<char> alive(total, 0);
  for (int c = 0; c < k_initial; ++c) {
    alive[c] = 1;
    size[c] = initial_[c].voxels;
  }
  for (const auto& part : relations) {
    for (const auto& [key, v] : part) {
      const int a = static_cast<int>(key >> 32), b = static_cast<int>(key & 0xFFFFFFFFu);
      adj[a][b] += static_cast<double>(v);
      adj[b][a] += static_cast<double>(v);
    }
  }
  for (int c = 0; c < k_initial; ++c) {
    for (const auto& [k, v] : adj[c]) nr_total[c] += v;  // eq. 4.3
  }
  auto similarity = [&](int a, int b, double nr_ab) {  // eq. 4.5 / 4.8
    const double sa = nr_total[a] > 0 ? nr_ab / nr_total[a] : 0, sb = nr_total[b] > 0 ? nr_ab / nr_total[b] : 0;
    return std::max(sa, sb);
  };
  struct Entry {
    double s;
    int a, b;
    bool operator<(const Entry& o) const {  // max-heap on s; ties: the smaller ids first
      if (s != o.s) return s < o.s;
      if (a != o.a) return a > o.a;
      return b > o.b;
    }
  };
  std::priority_queue<Entry> queue;
  for (int a = 0; a < k_initial; ++a) {
    for (const auto& [b, v] : adj[a]) {
      if (a < b) queue.push({similarity(a, b, v), a, b});
    }
  }
  int active = k_initial;
  auto merge = [&](int a, int b, double s) {
    const int c = k_initial + static_cast<int>(merges_.size());
    merges_.push_back({a, b, c, s});
    const double nr_ab = adj[a].count(b) ? adj[a][b] : 0;
    nr_total[c] = nr_total[a] + nr_total[b] - 2 * nr_ab;  // eq. 4.6
    size[c] = size[a] + size[b];
    for (int from : {a, b}) {
      for (const auto& [k, v] : adj[from]) {
        if (k != a && k != b) adj[c][k] += v;  // eq. 4.7
      }
    }
    for (const auto& [k, v] : adj[c]) {
      adj[k].erase(a);
      adj[k].erase(b);
      adj[k][c] = v;
      queue.push({similarity(c, k, v), std::min(c, k), std::max(c, k)});  // eq. 4.8
    }
    adj[a].clear();
    adj[b].clear();
    alive[a] = alive[b] = 0;
    alive[c] = 1;
    --active;
  };
  while (active > 1 && !queue.empty()) {
    const Entry e = queue.top();
    queue.pop();
    if (!alive[e.a] || !alive[e.b]) continue;  // one side merged since: a newer entry exists
    merge(e.a, e.b, e.s);
  }
  // Clusters with no relations left (not touching any other): the tree is completed by
  // merging them, largest first, with similarity 0, so every cut from 1 to K exists.
  std::vector<int> rest;
  for (int c = 0; c < total; ++c) {
    if (alive[c]) rest.push_back(c);
  }
  std::sort(rest.begin(), rest.end(), [&](int x, int y) { return size[x] != size[y] ? size[x] > size[y] : x < y; });
  while (rest.size() > 1) {
    const int a = rest[0], b = rest.back();
    rest.pop_back();
    merge(a, b, 0);
    rest[0] = k_initial + static_cast<int>(merges_.size()) - 1;
  }
}

absl::Status AutoTf::SetBandwidths(double bandwidth_lh, bool three_step, double bandwidth_xyz_mm) {
  if (!(bandwidth_lh > 0 && bandwidth_lh <= 1)) return absl::InvalidArgumentError("the LH bandwidth must be a fraction in (0, 1]");
  if (three_step && !(bandwidth_xyz_mm > 0)) return absl::InvalidArgumentError("the spatial bandwidth B_XYZ must be positive (mm)");
  if (field_.low.size() != field_.voxel.size()) {
    return absl::FailedPreconditionError("the LH values were released; design again to change the bandwidths");
  }
  options_.bandwidth_lh = bandwidth_lh;
  options_.three_step = three_step;
  options_.bandwidth_xyz_mm = bandwidth_xyz_mm;
  VOXCAST_RETURN_IF_ERROR(Cluster());
  return SetClusterCount(options_.clusters);
}

absl::StatusOr<std::unique_ptr<AutoTf>> AutoTf::Design(const Study& study, int64_t t, const AutoTfOptions& options) {
  if (options.bins < 8 || options.bins > 4096) return absl::InvalidArgumentError("bins must be 8..4096");
  if (!(options.bandwidth_lh > 0 && options.bandwidth_lh <= 1)) {
    return absl::InvalidArgumentError("the LH bandwidth must be a fraction in (0, 1]");
  }
  if (!(options.rho > 0 && options.rho < 1)) return absl::InvalidArgumentError("rho must be in (0, 1)");
  if (options.clusters < 1) return absl::InvalidArgumentError("the number of clusters must be at least 1");
  if (!(options.alpha_min >= 0 && options.alpha_min <= options.alpha_max && options.alpha_max <= 1)) {
    return absl::InvalidArgumentError("need 0 <= alpha_min <= alpha_max <= 1");
  }
  if (!(options.k_s > 0) || !(options.k_d >= 1)) return absl::InvalidArgumentError("need k_s > 0 and k_d >= 1");
  if (!(options.diagonal_window >= 0 && options.diagonal_window < 1)) {
    return absl::InvalidArgumentError("the diagonal window must be a fraction in [0, 1)");
  }
  if (options.three_step && !(options.bandwidth_xyz_mm > 0)) {
    return absl::InvalidArgumentError("the spatial bandwidth B_XYZ must be positive (mm)");
  }
  std::unique_ptr<AutoTf> tf(new AutoTf());
  tf->options_ = options;
  const int threads = ThreadCount(options.threads);
  auto t0 = std::chrono::steady_clock::now();
  LhOptions lo = options.lh;
  lo.threads = threads;
  VOXCAST_ASSIGN_OR_RETURN(tf->field_, ComputeLh(study, t, lo));
  tf->timings_.gradients_lh = MsSince(t0);

  t0 = std::chrono::steady_clock::now();
  tf->histogram_ = BuildLhHistogram(tf->field_, options.bins);
  tf->timings_.histogram = MsSince(t0);

  VOXCAST_RETURN_IF_ERROR(tf->Cluster());
  VOXCAST_RETURN_IF_ERROR(tf->SetClusterCount(options.clusters));
  return tf;
}

absl::Status AutoTf::SetClusterCount(int n) {
  const auto t0 = std::chrono::steady_clock::now();
  const int k = initial_clusters();
  options_.clusters = std::max(1, n);
  n = std::clamp(n, std::min(1, k), k);
  // §4.3.4 step 6: cutting the top links until n remain = replaying the first k - n merges.
  std::vector<int> parent(std::max(1, 2 * k - 1));
  std::iota(parent.begin(), parent.end(), 0);
  for (int m = 0; m < k - n; ++m) parent[merges_[m].a] = parent[merges_[m].b] = merges_[m].merged;
  std::vector<int> root(k);
  std::unordered_map<int, int64_t> voxels;
  for (int c = 0; c < k; ++c) {
    int r = c;
    while (parent[r] != r) r = parent[r];
    root[c] = r;
    voxels[r] += initial_[c].voxels;
  }
  std::vector<int> roots;
  for (const auto& [r, v] : voxels) roots.push_back(r);
  std::sort(roots.begin(), roots.end(),
            [&](int a, int b) { return voxels[a] != voxels[b] ? voxels[a] > voxels[b] : a < b; });
  std::unordered_map<int, int> id_of;
  for (size_t i = 0; i < roots.size(); ++i) id_of[roots[i]] = static_cast<int>(i) + 1;
  initial_final_.assign(k, 0);
  for (int c = 0; c < k; ++c) initial_final_[c] = id_of[root[c]];
  AssignVisualParameters();
  timings_.visual = MsSince(t0);
  return absl::OkStatus();
}

void AutoTf::AssignVisualParameters() {
  const int n = initial_final_.empty() ? 0 : *std::max_element(initial_final_.begin(), initial_final_.end());
  clusters_.assign(n, TfCluster());
  std::vector<std::array<double, 3>> sum(n, {0, 0, 0}), sum_sq(n, {0, 0, 0});
  std::vector<std::vector<LhPoint>> bins(n);
  for (int c = 0; c < initial_clusters(); ++c) {
    const Initial& in = initial_[c];
    const int i = initial_final_[c] - 1;
    TfCluster& out = clusters_[i];
    out.id = i + 1;
    out.voxels += in.voxels;
    out.max_gradient = std::max(out.max_gradient, in.max_gradient);
    out.max_value = std::max(out.max_value, in.max_value);
    for (int a = 0; a < 3; ++a) {
      sum[i][a] += in.sum[a];
      sum_sq[i][a] += in.sum_sq[a];
    }
    bins[i].insert(bins[i].end(), in.bins.begin(), in.bins.end());
  }
  const int hn = histogram_.n;
  std::vector<LhPolygon> hulls(n);
  for (int i = 0; i < n; ++i) {
    TfCluster& c = clusters_[i];
    double var = 0;
    for (int a = 0; a < 3; ++a) {
      c.centre_mm[a] = c.voxels ? sum[i][a] / c.voxels : 0;                       // eq. 4.10
      var += c.voxels ? sum_sq[i][a] / c.voxels - c.centre_mm[a] * c.centre_mm[a] : 0;
    }
    c.sigma_mm = std::sqrt(std::max(0.0, var));                                   // eq. 4.9
    hulls[i] = ConvexHull(bins[i]);
  }
  // Occlusion (eqs. 4.11-4.12) and opacity (eqs. 4.13-4.14).
  double smin = 0, smax = 0;
  for (size_t i = 0; i < clusters_.size(); ++i) {
    smin = i ? std::min(smin, clusters_[i].sigma_mm) : clusters_[i].sigma_mm;
    smax = i ? std::max(smax, clusters_[i].sigma_mm) : clusters_[i].sigma_mm;
  }
  for (TfCluster& c : clusters_) {
    c.occludes = 0;
    for (const TfCluster& o : clusters_) {
      if (&o == &c) continue;
      const double dist = std::hypot(c.centre_mm[0] - o.centre_mm[0], c.centre_mm[1] - o.centre_mm[1],
                                     c.centre_mm[2] - o.centre_mm[2]);  // eq. 4.11
      if (c.sigma_mm > o.sigma_mm && c.sigma_mm > options_.k_d * dist) ++c.occludes;  // eq. 4.12
    }
    const double star = smax > smin ? (smax - c.sigma_mm) / (smax - smin) * (options_.alpha_max - options_.alpha_min) +
                                          options_.alpha_min
                                    : options_.alpha_max;                       // eq. 4.14
    c.opacity = static_cast<float>(std::clamp(star / (options_.k_s * (c.occludes + 1)), 0.0, 1.0));  // eq. 4.13
    // Colour by size: the smallest hot (red), the largest cold (blue).
    c.colour = ColdToHot(smax > smin ? (smax - c.sigma_mm) / (smax - smin) : 1.0);
  }
  // The LH polygons, disambiguated (§4.3.6 step 3), in stored values.
  hulls = Disambiguate(std::move(hulls));
  for (int i = 0; i < n; ++i) {
    for (const LhPoint& p : hulls[i]) {
      clusters_[i].polygon.push_back({histogram_.vmin + p.l / hn * (histogram_.vmax - histogram_.vmin),
                                      histogram_.vmin + p.h / hn * (histogram_.vmax - histogram_.vmin)});
    }
  }
}

absl::Status AutoTf::SetOpacity(int id, float opacity) {
  if (id < 1 || id > static_cast<int>(clusters_.size())) return absl::InvalidArgumentError(absl::StrCat("no cluster ", id));
  if (!(opacity >= 0 && opacity <= 1)) return absl::InvalidArgumentError("opacity must be in 0..1");
  clusters_[id - 1].opacity = opacity;
  return absl::OkStatus();
}

absl::Status AutoTf::SetColour(int id, const std::array<float, 3>& rgb) {
  if (id < 1 || id > static_cast<int>(clusters_.size())) return absl::InvalidArgumentError(absl::StrCat("no cluster ", id));
  for (float v : rgb) {
    if (!(v >= 0 && v <= 1)) return absl::InvalidArgumentError("colour components must be in 0..1");
  }
  clusters_[id - 1].colour = rgb;
  return absl::OkStatus();
}

std::vector<uint16_t> AutoTf::Labels() const {
  std::vector<uint16_t> out(static_cast<size_t>(field_.dims.VoxelsPerFrame()), 0);
  for (size_t k = 0; k < field_.voxel.size(); ++k) {
    if (voxel_initial_[k] >= 0) out[field_.voxel[k]] = static_cast<uint16_t>(initial_final_[voxel_initial_[k]]);
  }
  return out;
}

std::array<uint8_t, 4> ClusterVoxelRgba(const TfCluster& c, float gradient_magnitude, float value, double vmin) {
  if (!(c.opacity > 0) || !(c.max_gradient > 0)) return {0, 0, 0, 0};
  const double a = std::clamp(c.opacity * gradient_magnitude / c.max_gradient, 0.0f, 1.0f);  // eq. 4.15
  const double span = c.max_value - vmin;
  const double scale = span > 0 ? std::clamp((value - vmin) / span, 0.0, 1.0) : 1.0;
  std::array<double, 3> hsv = ToHsv(c.colour);
  hsv[2] *= scale;  // eq. 4.16: brightness only, hue and saturation stay the cluster's
  const std::array<double, 3> rgb = FromHsv(hsv);
  std::array<uint8_t, 4> out;
  for (int ch = 0; ch < 3; ++ch) out[ch] = static_cast<uint8_t>(std::lround(255 * std::clamp(rgb[ch] * a, 0.0, 1.0)));
  out[3] = static_cast<uint8_t>(std::lround(255 * a));
  return out;
}

std::vector<std::array<uint8_t, 4>> AutoTf::VoxelColours(const std::vector<TfCluster>& clusters) const {
  std::vector<std::array<uint8_t, 4>> out(static_cast<size_t>(field_.dims.VoxelsPerFrame()), {0, 0, 0, 0});
  for (size_t k = 0; k < field_.voxel.size(); ++k) {
    if (voxel_initial_[k] < 0) continue;
    const int id = initial_final_[voxel_initial_[k]];
    if (id < 1 || id > static_cast<int>(clusters.size())) continue;
    out[field_.voxel[k]] = ClusterVoxelRgba(clusters[id - 1], voxel_gradient_[k], voxel_value_[k], field_.vmin);
  }
  return out;
}

void AutoTf::ReleaseVolumeFields() {
  std::vector<float>().swap(field_.value);
  std::vector<std::array<float, 3>>().swap(field_.gradient);
  std::vector<float>().swap(field_.weight);  // already in the histogram
}

size_t AutoTf::MemoryBytes() const {
  return field_.value.capacity() * sizeof(float) + field_.gradient.capacity() * sizeof(field_.gradient[0]) +
         (field_.low.capacity() + field_.high.capacity() + field_.weight.capacity()) * sizeof(float) +
         field_.voxel.capacity() * sizeof(int64_t) + voxel_initial_.capacity() * sizeof(int32_t) +
         (voxel_gradient_.capacity() + voxel_value_.capacity()) * sizeof(float) +
         histogram_.weight.capacity() * sizeof(double) + histogram_.count.capacity() * sizeof(uint32_t);
}

std::string AutoTf::ToJson() const {
  nlohmann::json j;
  j["kind"] = "lh-clusters";
  j["bins"] = histogram_.n;
  j["range"] = {histogram_.vmin, histogram_.vmax};
  j["bandwidth_lh"] = options_.bandwidth_lh;
  j["initial_clusters"] = initial_clusters();
  j["non_boundary_clusters_removed"] = removed_initial_;
  j["small_clusters_dropped"] = dropped_small_;
  j["boundary_voxels"] = field_.voxel.size();
  nlohmann::json cs = nlohmann::json::array();
  for (const TfCluster& c : clusters_) {
    nlohmann::json poly = nlohmann::json::array();
    for (const LhPoint& p : c.polygon) poly.push_back({p.l, p.h});
    cs.push_back({{"id", c.id},
                  {"voxels", c.voxels},
                  {"opacity", c.opacity},
                  {"colour", {c.colour[0], c.colour[1], c.colour[2]}},
                  {"sigma_mm", c.sigma_mm},
                  {"centre_mm", {c.centre_mm[0], c.centre_mm[1], c.centre_mm[2]}},
                  {"occludes", c.occludes},
                  {"max_gradient", c.max_gradient},
                  {"max_value", c.max_value},
                  {"polygon", poly}});
  }
  j["clusters"] = cs;
  return j.dump(1);
}

}  // namespace voxcast
