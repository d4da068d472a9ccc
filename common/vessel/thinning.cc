#include "common/vessel/thinning.h"

#include <algorithm>
#include <bit>
#include <cmath>
#include <limits>
#include <queue>
#include <unordered_map>
#include <unordered_set>

#include "absl/strings/str_cat.h"

namespace voxcast::vessel {
namespace {

using Offset = std::array<int, 3>;

constexpr int Pos(int dx, int dy, int dz) { return (dz + 1) * 9 + (dy + 1) * 3 + (dx + 1); }
constexpr uint32_t Bit(int dx, int dy, int dz) { return 1u << Pos(dx, dy, dz); }
constexpr int kCentre = 13;
Offset PosOffset(int pos) { return {pos % 3 - 1, (pos / 3) % 3 - 1, pos / 9 - 1}; }

uint32_t Bits(std::initializer_list<Offset> offsets) {
  uint32_t m = 0;
  for (const Offset& o : offsets) m |= Bit(o[0], o[1], o[2]);
  return m;
}

// All positions whose offsets satisfy `pred`.
template <typename Pred>
uint32_t Where(Pred pred) {
  uint32_t m = 0;
  for (int p = 0; p < 27; ++p) {
    const Offset o = PosOffset(p);
    if (pred(o[0], o[1], o[2])) m |= 1u << p;
  }
  return m;
}

// T1-T14 for the deletion direction US (up-south, offset (0, -1, +1)), after Palágyi and
// Kuba (1999), fig. 3. Every template has the centre black and its US neighbour white, so
// only US border points can be deleted in this subiteration; T5/T6, T7/T8, T9/T10, T11/T12
// and T13/T14 are mirror pairs in x, and the set is carried onto itself by the reflections
// that fix US (x -> -x, and (y, z) -> (-z, -y)).
std::vector<ThinningTemplate> UpSouthTemplates() {
  std::vector<ThinningTemplate> t;
  const uint32_t centre = 1u << kCentre;
  const uint32_t up_plane = Where([](int, int, int z) { return z == 1; });
  const uint32_t south_plane = Where([](int, int y, int) { return y == -1; });
  auto add = [&](uint32_t black, uint32_t white, uint32_t any, std::vector<uint32_t> not_both,
                 std::vector<uint32_t> exactly_one) {
    t.push_back({black | centre, white, any, std::move(not_both), std::move(exactly_one)});
  };
  // T1: the up plane white, the down neighbour black, something else black below.
  add(Bit(0, 0, -1), up_plane,
      Where([](int x, int y, int z) { return z <= 0 && !(x == 0 && y == 0); }), {}, {});
  // T2: the same with the south plane white and the north neighbour black.
  add(Bit(0, 1, 0), south_plane,
      Where([](int x, int y, int z) { return y >= 0 && !(x == 0 && z == 0); }), {}, {});
  // T3: both planes white, the down-north neighbour black, a side voxel black.
  add(Bit(0, 1, -1), up_plane | south_plane,
      Where([](int x, int y, int z) { return x != 0 && y >= 0 && z <= 0; }), {}, {});
  // T4-T10: down and north black, the US corner region white, side pairs constrained.
  const uint32_t dn = Bit(0, 0, -1) | Bit(0, 1, 0);
  const uint32_t west_pair = Bit(-1, -1, 0) | Bit(-1, 0, 1), east_pair = Bit(1, -1, 0) | Bit(1, 0, 1);
  const uint32_t us_core = Bits({{0, -1, 0}, {0, -1, 1}, {0, 0, 1}});
  const uint32_t usw = Bit(-1, -1, 1), use = Bit(1, -1, 1);
  add(dn, us_core | usw | use, 0, {west_pair, east_pair}, {});                      // T4
  add(dn | use, us_core | usw, 0, {west_pair}, {east_pair});                        // T5
  add(dn | usw, us_core | use, 0, {east_pair}, {west_pair});                        // T6
  add(dn | Bit(1, 0, 0), us_core | usw, 0, {west_pair}, {});                        // T7
  add(dn | Bit(-1, 0, 0), us_core | use, 0, {east_pair}, {});                       // T8
  add(dn | Bit(1, 0, 0) | usw, us_core, 0, {}, {west_pair});                        // T9
  add(dn | Bit(-1, 0, 0) | use, us_core, 0, {}, {east_pair});                       // T10
  // T11-T14: a diagonal pair below and north black, the rest of the US side white.
  add(Bit(1, 0, -1) | Bit(0, 1, -1),
      up_plane | Bits({{-1, -1, -1}, {0, -1, -1}, {-1, -1, 0}, {0, -1, 0}}), 0, {}, {});  // T11
  add(Bit(-1, 0, -1) | Bit(0, 1, -1),
      up_plane | Bits({{1, -1, -1}, {0, -1, -1}, {1, -1, 0}, {0, -1, 0}}), 0, {}, {});   // T12
  add(Bit(0, 1, -1) | Bit(1, 1, 0),
      south_plane | Bits({{-1, 0, 1}, {0, 0, 1}, {-1, 1, 1}, {0, 1, 1}}), 0, {}, {});    // T13
  add(Bit(0, 1, -1) | Bit(-1, 1, 0),
      south_plane | Bits({{1, 0, 1}, {0, 0, 1}, {1, 1, 1}, {0, 1, 1}}), 0, {}, {});     // T14
  return t;
}

// A signed permutation of the axes: out[a] = sign[a] * in[perm[a]].
struct CubeSymmetry {
  std::array<int, 3> perm, sign;
  Offset Apply(const Offset& o) const {
    return {sign[0] * o[perm[0]], sign[1] * o[perm[1]], sign[2] * o[perm[2]]};
  }
  uint32_t Apply(uint32_t mask) const {
    uint32_t out = 0;
    for (int p = 0; p < 27; ++p) {
      if (mask >> p & 1) {
        const Offset o = Apply(PosOffset(p));
        out |= Bit(o[0], o[1], o[2]);
      }
    }
    return out;
  }
};

// A symmetry of the cube that carries US to `d`.
CubeSymmetry SymmetryTo(const Offset& d) {
  std::array<int, 3> perm = {0, 1, 2};
  const Offset us = {0, -1, 1};
  do {
    for (int s = 0; s < 8; ++s) {
      const CubeSymmetry c{perm, {s & 1 ? -1 : 1, s & 2 ? -1 : 1, s & 4 ? -1 : 1}};
      if (c.Apply(us) == d) return c;
    }
  } while (std::next_permutation(perm.begin(), perm.end()));
  return {{0, 1, 2}, {1, 1, 1}};  // unreachable for edge directions
}

ThinningTemplate Transform(const ThinningTemplate& t, const CubeSymmetry& c) {
  ThinningTemplate out{c.Apply(t.black), c.Apply(t.white), c.Apply(t.any), {}, {}};
  for (uint32_t m : t.not_both) out.not_both.push_back(c.Apply(m));
  for (uint32_t m : t.exactly_one) out.exactly_one.push_back(c.Apply(m));
  return out;
}

// Neighbour positions of the 3x3x3 cube (26- and 6-adjacency inside it).
struct CubeGraph {
  std::array<std::vector<int>, 27> adj26, adj6;
  CubeGraph() {
    for (int p = 0; p < 27; ++p) {
      const Offset a = PosOffset(p);
      for (int q = 0; q < 27; ++q) {
        if (q == p) continue;
        const Offset b = PosOffset(q);
        const int dx = std::abs(a[0] - b[0]), dy = std::abs(a[1] - b[1]), dz = std::abs(a[2] - b[2]);
        if (std::max({dx, dy, dz}) == 1) adj26[p].push_back(q);
        if (dx + dy + dz == 1) adj6[p].push_back(q);
      }
    }
  }
};
const CubeGraph& Graph() {
  static const CubeGraph g;
  return g;
}

// Components of the positions in `mask` under adjacency `adj`; when `seeds` is not 0, only
// the components holding a seed position count.
int CountComponents(uint32_t mask, const std::array<std::vector<int>, 27>& adj, uint32_t seeds) {
  int count = 0;
  uint32_t left = mask;
  while (left) {
    const int start = std::countr_zero(left);
    uint32_t comp = 1u << start, frontier = comp;
    while (frontier) {
      const int p = std::countr_zero(frontier);
      frontier &= frontier - 1;
      for (int q : adj[p]) {
        if ((mask >> q & 1) && !(comp >> q & 1)) {
          comp |= 1u << q;
          frontier |= 1u << q;
        }
      }
    }
    left &= ~comp;
    if (!seeds || (comp & seeds)) ++count;
  }
  return count;
}

// A grid padded by one background voxel on every side, so neighbourhoods need no bounds.
struct Padded {
  int64_t px, py, pz;
  std::vector<uint8_t> v;
  std::array<int64_t, 27> offset;
  Padded(const std::vector<uint8_t>& object, const Dims& d)
      : px(d.x + 2), py(d.y + 2), pz(d.z + 2), v(static_cast<size_t>(px * py * pz), 0) {
    for (int64_t z = 0; z < d.z; ++z)
      for (int64_t y = 0; y < d.y; ++y) {
        const uint8_t* src = &object[(z * d.y + y) * d.x];
        uint8_t* dst = &v[Index(0, y, z) + 0];
        for (int64_t x = 0; x < d.x; ++x) dst[x] = src[x] ? 1 : 0;
      }
    for (int p = 0; p < 27; ++p) {
      const Offset o = PosOffset(p);
      offset[p] = (o[2] * py + o[1]) * px + o[0];
    }
  }
  // Padded index of unpadded (x, y, z).
  int64_t Index(int64_t x, int64_t y, int64_t z) const { return ((z + 1) * py + (y + 1)) * px + (x + 1); }
  uint32_t Nb(int64_t i) const {
    uint32_t m = 0;
    for (int p = 0; p < 27; ++p) m |= static_cast<uint32_t>(v[i + offset[p]] != 0) << p;
    return m;
  }
  void CopyOut(std::vector<uint8_t>& object, const Dims& d) const {
    for (int64_t z = 0; z < d.z; ++z)
      for (int64_t y = 0; y < d.y; ++y)
        for (int64_t x = 0; x < d.x; ++x) object[(z * d.y + y) * d.x + x] = v[Index(x, y, z)];
  }
  int Degree(int64_t i) const { return std::popcount(Nb(i) & ~(1u << kCentre)); }
};

absl::Status CheckSize(const std::vector<uint8_t>& object, const Dims& d) {
  if (d.x < 1 || d.y < 1 || d.z < 1 || static_cast<int64_t>(object.size()) != d.x * d.y * d.z) {
    return absl::InvalidArgumentError(absl::StrCat("thinning: a ", d.x, "x", d.y, "x", d.z, " grid needs ",
                                                   d.x * d.y * d.z, " voxels, got ", object.size()));
  }
  return absl::OkStatus();
}

}  // namespace

bool ThinningTemplate::Matches(uint32_t n) const {
  if ((n & black) != black || (n & white) != 0) return false;
  if (any && !(n & any)) return false;
  for (uint32_t m : not_both) {
    if (std::popcount(n & m) > 1) return false;
  }
  for (uint32_t m : exactly_one) {
    if (std::popcount(n & m) != 1) return false;
  }
  return true;
}

const std::array<std::array<int, 3>, 12>& ThinningDirections() {
  // x East, y North, z Up.
  static const std::array<std::array<int, 3>, 12> d = {{{0, -1, 1},   // US
                                                        {1, 1, 0},    // NE
                                                        {-1, 0, -1},  // WD
                                                        {1, -1, 0},   // ES
                                                        {-1, 0, 1},   // UW
                                                        {0, 1, -1},   // ND
                                                        {-1, -1, 0},  // SW
                                                        {0, 1, 1},    // UN
                                                        {1, 0, -1},   // ED
                                                        {-1, 1, 0},   // NW
                                                        {1, 0, 1},    // UE
                                                        {0, -1, -1}}};  // SD
  return d;
}

const std::vector<ThinningTemplate>& DirectionTemplates(int direction) {
  static const std::array<std::vector<ThinningTemplate>, 12> all = [] {
    std::array<std::vector<ThinningTemplate>, 12> out;
    const std::vector<ThinningTemplate> us = UpSouthTemplates();
    for (int k = 0; k < 12; ++k) {
      const CubeSymmetry c = SymmetryTo(ThinningDirections()[k]);
      for (const ThinningTemplate& t : us) out[k].push_back(Transform(t, c));
    }
    return out;
  }();
  return all[std::clamp(direction, 0, 11)];
}

uint32_t Neighbourhood(const std::vector<uint8_t>& object, const Dims& d, int64_t x, int64_t y, int64_t z) {
  uint32_t m = 0;
  for (int p = 0; p < 27; ++p) {
    const Offset o = PosOffset(p);
    const int64_t xq = x + o[0], yq = y + o[1], zq = z + o[2];
    if (xq < 0 || yq < 0 || zq < 0 || xq >= d.x || yq >= d.y || zq >= d.z) continue;
    if (object[(zq * d.y + yq) * d.x + xq]) m |= 1u << p;
  }
  return m;
}

bool IsSimple(uint32_t n) {
  const CubeGraph& g = Graph();
  const uint32_t full = (1u << 27) - 1, centre = 1u << kCentre;
  static const uint32_t n18 =
      Where([](int x, int y, int z) { return std::abs(x) + std::abs(y) + std::abs(z) <= 2; }) & ~centre;
  static const uint32_t n6 = Where([](int x, int y, int z) { return std::abs(x) + std::abs(y) + std::abs(z) == 1; });
  const uint32_t object = n & full & ~centre;
  if (CountComponents(object, g.adj26, 0) != 1) return false;
  const uint32_t background = ~n & n18;
  return CountComponents(background, g.adj6, n6) == 1;
}

absl::StatusOr<ThinningStats> ThinPalagyiKuba(std::vector<uint8_t>& object, const Dims& d) {
  if (absl::Status s = CheckSize(object, d); !s.ok()) return s;
  Padded g(object, d);
  std::vector<int64_t> active;  // object voxels (padded indices)
  for (int64_t z = 0; z < d.z; ++z)
    for (int64_t y = 0; y < d.y; ++y)
      for (int64_t x = 0; x < d.x; ++x) {
        const int64_t i = g.Index(x, y, z);
        if (g.v[i]) active.push_back(i);
      }
  ThinningStats stats;
  std::vector<int64_t> doomed;
  for (;;) {
    ++stats.iterations;
    int64_t deleted = 0;
    for (int k = 0; k < 12; ++k) {
      const Offset& dir = ThinningDirections()[k];
      const int64_t border = g.offset[Pos(dir[0], dir[1], dir[2])];
      const std::vector<ThinningTemplate>& templates = DirectionTemplates(k);
      // Parallel: every voxel is judged on the image as the subiteration found it.
      doomed.clear();
      for (int64_t i : active) {
        if (g.v[i + border]) continue;  // not a border point in this direction
        const uint32_t nb = g.Nb(i);
        for (const ThinningTemplate& t : templates) {
          if (t.Matches(nb)) {
            doomed.push_back(i);
            break;
          }
        }
      }
      for (int64_t i : doomed) g.v[i] = 0;
      deleted += static_cast<int64_t>(doomed.size());
    }
    stats.deleted += deleted;
    if (deleted == 0) break;
    std::erase_if(active, [&](int64_t i) { return g.v[i] == 0; });
  }
  g.CopyOut(object, d);
  return stats;
}

namespace {

// §5.1.2, unit width: the steps below follow the post-processing after thinning (degree,
// crowded joint voxels, crowded regions, entry voxels, the target voxel, shortest paths,
// removal of crowded voxels off every path).

// Crowded joint voxels: of degree above 2 with a neighbour of degree above 2.
void CrowdedVoxels(const Padded& g, const std::vector<int64_t>& voxels, std::vector<int64_t>& out) {
  out.clear();
  for (int64_t i : voxels) {
    if (!g.v[i] || g.Degree(i) <= 2) continue;
    for (int p = 0; p < 27; ++p) {
      if (p != kCentre && g.v[i + g.offset[p]] && g.Degree(i + g.offset[p]) > 2) {
        out.push_back(i);
        break;
      }
    }
  }
}

// The crowded region of `start`: the 26-connected crowded joint voxels around it, each
// marked in `seen`.
std::vector<int64_t> CrowdedRegion(const Padded& g, int64_t start, const std::unordered_set<int64_t>& is_crowded,
                                   std::unordered_set<int64_t>& seen) {
  std::vector<int64_t> region = {start};
  seen.insert(start);
  for (size_t h = 0; h < region.size(); ++h) {
    for (int p = 0; p < 27; ++p) {
      const int64_t q = region[h] + g.offset[p];
      if (p != kCentre && is_crowded.count(q) && seen.insert(q).second) region.push_back(q);
    }
  }
  return region;
}

std::array<double, 3> PaddedCoord(const Padded& g, int64_t i) {
  return std::array<double, 3>{static_cast<double>(i % g.px), static_cast<double>((i / g.px) % g.py),
                               static_cast<double>(i / (g.px * g.py))};
}

// Entry voxels: skeleton voxels outside the region next to one of its voxels, in the order
// the region meets them.
std::vector<int64_t> EntryVoxels(const Padded& g, const std::vector<int64_t>& region,
                                 const std::unordered_set<int64_t>& in_region) {
  std::vector<int64_t> entries;
  std::unordered_set<int64_t> entry_set;
  for (int64_t r : region) {
    for (int p = 0; p < 27; ++p) {
      const int64_t q = r + g.offset[p];
      if (p != kCentre && g.v[q] && !in_region.count(q) && entry_set.insert(q).second) entries.push_back(q);
    }
  }
  return entries;
}

// The target voxel: the region's voxel nearest its centroid (the first of them on a tie).
int64_t TargetVoxel(const Padded& g, const std::vector<int64_t>& region) {
  std::array<double, 3> centroid = {0, 0, 0};
  for (int64_t r : region) {
    const auto c = PaddedCoord(g, r);
    for (int a = 0; a < 3; ++a) centroid[a] += c[a] / region.size();
  }
  int64_t target = region[0];
  double best = std::numeric_limits<double>::infinity();
  for (int64_t r : region) {
    const auto c = PaddedCoord(g, r);
    const double dd = (c[0] - centroid[0]) * (c[0] - centroid[0]) + (c[1] - centroid[1]) * (c[1] - centroid[1]) +
                      (c[2] - centroid[2]) * (c[2] - centroid[2]);
    if (dd < best) {
      best = dd;
      target = r;
    }
  }
  return target;
}

// The length of the step to neighbour p: 1, sqrt 2 or sqrt 3.
double StepLength(int p) {
  const Offset o = PosOffset(p);
  return std::sqrt(static_cast<double>(o[0] * o[0] + o[1] * o[1] + o[2] * o[2]));
}

// Dijkstra from the target over the region: one search gives every entry's shortest path
// (paths are symmetric).
struct RegionPaths {
  std::unordered_map<int64_t, double> dist;
  std::unordered_map<int64_t, int64_t> prev;
};

RegionPaths ShortestPaths(const Padded& g, int64_t target, const std::unordered_set<int64_t>& in_region) {
  RegionPaths s;
  using Item = std::pair<double, int64_t>;
  std::priority_queue<Item, std::vector<Item>, std::greater<>> pq;
  s.dist[target] = 0;
  pq.push({0, target});
  while (!pq.empty()) {
    const auto [dv, v] = pq.top();
    pq.pop();
    if (dv > s.dist[v]) continue;
    for (int p = 0; p < 27; ++p) {
      if (p == kCentre) continue;
      const int64_t q = v + g.offset[p];
      if (!in_region.count(q)) continue;
      const double w = StepLength(p);
      auto it = s.dist.find(q);
      if (it == s.dist.end() || dv + w < it->second) {
        s.dist[q] = dv + w;
        s.prev[q] = v;
        pq.push({dv + w, q});
      }
    }
  }
  return s;
}

// The voxels on some entry's shortest path to the target (the target included), each entry
// joining through its nearest region voxel.
std::unordered_set<int64_t> PathVoxels(const Padded& g, int64_t target, const std::vector<int64_t>& entries,
                                       const std::unordered_set<int64_t>& in_region, const RegionPaths& paths) {
  std::unordered_set<int64_t> keep = {target};
  for (int64_t e : entries) {
    // The region voxel next to the entry on its shortest path to the target.
    int64_t join = -1;
    double jd = std::numeric_limits<double>::infinity();
    for (int p = 0; p < 27; ++p) {
      const int64_t q = e + g.offset[p];
      if (p == kCentre || !in_region.count(q)) continue;
      const double w = StepLength(p);
      const auto it = paths.dist.find(q);
      if (it != paths.dist.end() && it->second + w < jd) {
        jd = it->second + w;
        join = q;
      }
    }
    for (int64_t v = join; v >= 0 && keep.insert(v).second;) {
      const auto it = paths.prev.find(v);
      v = it == paths.prev.end() ? -1 : it->second;
    }
  }
  return keep;
}

// Off-path voxels go one at a time, farthest from the target first, each only while it is
// simple: on a curve skeleton that is all of them; where thinning left a surface (around a
// cavity) or a loop, the voxels that hold it stay. Returns how many went.
int64_t RemoveOffPath(Padded& g, const std::vector<int64_t>& region, const std::unordered_set<int64_t>& keep,
                      const RegionPaths& paths) {
  std::vector<int64_t> off_path;
  for (int64_t r : region) {
    if (!keep.count(r)) off_path.push_back(r);
  }
  auto dist = [&](int64_t v) {
    const auto it = paths.dist.find(v);
    return it == paths.dist.end() ? 0.0 : it->second;
  };
  std::sort(off_path.begin(), off_path.end(), [&](int64_t a, int64_t b) {
    const double da = dist(a), db = dist(b);
    return da != db ? da > db : a < b;
  });
  int64_t removed = 0;
  for (bool again = true; again;) {
    again = false;
    for (int64_t r : off_path) {
      if (g.v[r] && IsSimple(g.Nb(r))) {
        g.v[r] = 0;
        ++removed;
        again = true;
      }
    }
  }
  return removed;
}

// One crowded region reduced to the shortest paths from its entries to its target.
int64_t ReduceCrowdedRegion(Padded& g, const std::vector<int64_t>& region) {
  const std::unordered_set<int64_t> in_region(region.begin(), region.end());
  const std::vector<int64_t> entries = EntryVoxels(g, region, in_region);
  const int64_t target = TargetVoxel(g, region);
  const RegionPaths paths = ShortestPaths(g, target, in_region);
  const std::unordered_set<int64_t> keep = PathVoxels(g, target, entries, in_region, paths);
  return RemoveOffPath(g, region, keep, paths);
}

}  // namespace

absl::Status MakeUnitWidth(std::vector<uint8_t>& skeleton, const Dims& d, ThinningStats* stats) {
  if (absl::Status s = CheckSize(skeleton, d); !s.ok()) return s;
  ThinningStats local;
  ThinningStats& st = stats ? *stats : local;
  Padded g(skeleton, d);
  std::vector<int64_t> voxels;
  for (int64_t i = 0; i < static_cast<int64_t>(g.v.size()); ++i) {
    if (g.v[i]) voxels.push_back(i);
  }
  // Up to 8 rounds: the crowded regions found, each reduced to its paths.
  std::vector<int64_t> crowded;
  for (int round = 0; round < 8; ++round) {
    CrowdedVoxels(g, voxels, crowded);
    if (crowded.empty()) break;
    const std::unordered_set<int64_t> is_crowded(crowded.begin(), crowded.end());
    std::unordered_set<int64_t> seen;
    int64_t removed = 0;
    for (int64_t start : crowded) {
      if (seen.count(start)) continue;
      const std::vector<int64_t> region = CrowdedRegion(g, start, is_crowded, seen);
      ++st.crowded_regions;
      removed += ReduceCrowdedRegion(g, region);
    }
    st.crowded_removed += removed;
    if (removed == 0) break;
  }
  // Corners left where paths meet the target side by side: crowded voxels that are simple
  // and not end points are redundant; removed one at a time, each re-judged after the last.
  for (bool changed = true; changed;) {
    changed = false;
    CrowdedVoxels(g, voxels, crowded);
    for (int64_t i : crowded) {
      if (g.v[i] && g.Degree(i) > 1 && IsSimple(g.Nb(i))) {
        g.v[i] = 0;
        ++st.redundant_removed;
        changed = true;
      }
    }
  }
  g.CopyOut(skeleton, d);
  return absl::OkStatus();
}

absl::StatusOr<std::vector<uint8_t>> Skeletonize(const std::vector<uint8_t>& region, const Dims& d,
                                                 ThinningStats* stats) {
  std::vector<uint8_t> s(region.size());
  for (size_t i = 0; i < region.size(); ++i) s[i] = region[i] ? 1 : 0;
  ThinningStats local;
  ThinningStats& st = stats ? *stats : local;
  absl::StatusOr<ThinningStats> thin = ThinPalagyiKuba(s, d);
  if (!thin.ok()) return thin.status();
  st = *thin;
  if (absl::Status u = MakeUnitWidth(s, d, &st); !u.ok()) return u;
  return s;
}

std::vector<uint32_t> LabelComponents26(const std::vector<uint8_t>& object, const Dims& d,
                                        std::vector<int64_t>* sizes) {
  const int64_t n = d.x * d.y * d.z;
  std::vector<uint32_t> label(n, 0);
  if (sizes) sizes->clear();
  uint32_t next = 0;
  std::vector<int64_t> stack;
  for (int64_t s = 0; s < n; ++s) {
    if (!object[s] || label[s]) continue;
    label[s] = ++next;
    int64_t size = 0;
    stack = {s};
    while (!stack.empty()) {
      const int64_t i = stack.back();
      stack.pop_back();
      ++size;
      const int64_t x = i % d.x, y = (i / d.x) % d.y, z = i / (d.x * d.y);
      for (int dz = -1; dz <= 1; ++dz)
        for (int dy = -1; dy <= 1; ++dy)
          for (int dx = -1; dx <= 1; ++dx) {
            const int64_t xq = x + dx, yq = y + dy, zq = z + dz;
            if (xq < 0 || yq < 0 || zq < 0 || xq >= d.x || yq >= d.y || zq >= d.z) continue;
            const int64_t q = (zq * d.y + yq) * d.x + xq;
            if (object[q] && !label[q]) {
              label[q] = next;
              stack.push_back(q);
            }
          }
    }
    if (sizes) sizes->push_back(size);
  }
  return label;
}

Topology ComputeTopology(const std::vector<uint8_t>& object, const Dims& d) {
  Topology t;
  std::vector<int64_t> sizes;
  LabelComponents26(object, d, &sizes);
  t.object_components = static_cast<int64_t>(sizes.size());
  // Background 6-components on the padded grid (the pad joins everything outside).
  const Padded g(object, d);
  std::vector<uint8_t> seen(g.v.size(), 0);
  const int64_t step[6] = {1, -1, g.px, -g.px, g.px * g.py, -g.px * g.py};
  std::vector<int64_t> stack;
  for (int64_t s = 0; s < static_cast<int64_t>(g.v.size()); ++s) {
    if (g.v[s] || seen[s]) continue;
    ++t.background_components;
    seen[s] = 1;
    stack = {s};
    while (!stack.empty()) {
      const int64_t i = stack.back();
      stack.pop_back();
      const int64_t x = i % g.px, y = (i / g.px) % g.py, z = i / (g.px * g.py);
      const bool lo[6] = {x + 1 < g.px, x > 0, y + 1 < g.py, y > 0, z + 1 < g.pz, z > 0};
      for (int k = 0; k < 6; ++k) {
        if (!lo[k]) continue;
        const int64_t q = i + step[k];
        if (!g.v[q] && !seen[q]) {
          seen[q] = 1;
          stack.push_back(q);
        }
      }
    }
  }
  // Euler characteristic V - E + F - C of the union of closed unit cubes: a cell of the
  // lattice belongs to it when any voxel whose cube holds the cell is object. Cells are
  // indexed on the doubled grid; a cell at doubled coordinates (a, b, c) touches the voxels
  // with x in {(a-1)/2, a/2} per axis (odd: one voxel, even: two).
  auto object_at = [&](int64_t x, int64_t y, int64_t z) {
    if (x < 0 || y < 0 || z < 0 || x >= d.x || y >= d.y || z >= d.z) return false;
    return object[(z * d.y + y) * d.x + x] != 0;
  };
  // The voxels along one axis whose cubes hold doubled coordinate a: odd a = 2x + 1 lies
  // inside voxel x, even a = 2v on the face between voxels v - 1 and v.
  auto span = [](int64_t a) { return (a & 1) ? std::pair<int64_t, int64_t>{(a - 1) / 2, (a - 1) / 2}
                                             : std::pair<int64_t, int64_t>{a / 2 - 1, a / 2}; };
  int64_t chi = 0;
  for (int64_t c = 0; c <= 2 * d.z; ++c)
    for (int64_t b = 0; b <= 2 * d.y; ++b)
      for (int64_t a = 0; a <= 2 * d.x; ++a) {
        const int dim = static_cast<int>(a & 1) + static_cast<int>(b & 1) + static_cast<int>(c & 1);
        const auto [x0, x1] = span(a);
        const auto [y0, y1] = span(b);
        const auto [z0, z1] = span(c);
        bool present = false;
        for (int64_t z = z0; z <= z1 && !present; ++z)
          for (int64_t y = y0; y <= y1 && !present; ++y)
            for (int64_t x = x0; x <= x1 && !present; ++x) present = object_at(x, y, z);
        if (present) chi += (dim % 2 == 0) ? 1 : -1;
      }
  t.euler = chi;
  return t;
}

}  // namespace voxcast::vessel
