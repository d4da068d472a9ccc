#include "common/vessel/tree.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>
#include <queue>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "common/base/status_macros.h"

namespace voxcast::vessel {
namespace {

Point3 Sub(const Point3& a, const Point3& b) { return {a[0] - b[0], a[1] - b[1], a[2] - b[2]}; }
double Dot(const Point3& a, const Point3& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
Point3 Cross(const Point3& a, const Point3& b) {
  return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
}
Point3 Normalized(const Point3& a) {
  const double n = std::sqrt(Dot(a, a));
  return n > 0 ? Point3{a[0] / n, a[1] / n, a[2] / n} : Point3{1, 0, 0};
}

// Two unit vectors spanning the plane normal to `t`.
void Basis(const Point3& t, Point3& a, Point3& b) {
  const Point3 helper = std::abs(t[0]) < 0.9 ? Point3{1, 0, 0} : Point3{0, 1, 0};
  a = Normalized(Cross(t, helper));
  b = Normalized(Cross(t, a));
}

Point3 Tangent(const std::vector<Point3>& p, size_t i) {
  if (p.size() < 2) return {1, 0, 0};
  const size_t lo = i == 0 ? 0 : i - 1, hi = std::min(p.size() - 1, i + 1);
  return Normalized(Sub(p[hi], p[lo]));
}

}  // namespace

std::vector<Point3> CubicBSpline(const std::vector<Point3>& control, double samples_per_voxel) {
  if (control.empty()) return {};
  if (control.size() == 1) return {control[0]};
  // Ends tripled: the curve starts and ends on the end points.
  std::vector<Point3> q = {control.front(), control.front()};
  q.insert(q.end(), control.begin(), control.end());
  q.push_back(control.back());
  q.push_back(control.back());
  const int segments = static_cast<int>(q.size()) - 3;
  double length = 0;
  for (size_t i = 1; i < control.size(); ++i) length += std::sqrt(Dot(Sub(control[i], control[i - 1]), Sub(control[i], control[i - 1])));
  const int samples = std::max(2, static_cast<int>(std::ceil(length * std::max(samples_per_voxel, 1e-3))) + 1);
  std::vector<Point3> out;
  out.reserve(samples);
  for (int s = 0; s < samples; ++s) {
    const double u = static_cast<double>(s) / (samples - 1) * segments;
    const int i = std::min(segments - 1, static_cast<int>(u));
    const double t = u - i, t2 = t * t, t3 = t2 * t;
    const double w0 = (1 - t) * (1 - t) * (1 - t) / 6, w1 = (3 * t3 - 6 * t2 + 4) / 6, w2 = (-3 * t3 + 3 * t2 + 3 * t + 1) / 6,
                 w3 = t3 / 6;
    Point3 p;
    for (int a = 0; a < 3; ++a) p[a] = w0 * q[i][a] + w1 * q[i + 1][a] + w2 * q[i + 2][a] + w3 * q[i + 3][a];
    out.push_back(p);
  }
  return out;
}

double CrossSectionRadius(const std::vector<uint8_t>& region, const Dims& d, const Point3& p, const Point3& tangent,
                          double step, int points) {
  Point3 a, b;
  Basis(Normalized(tangent), a, b);
  auto inside = [&](const Point3& q) {
    const int64_t x = std::llround(q[0]), y = std::llround(q[1]), z = std::llround(q[2]);
    if (x < 0 || y < 0 || z < 0 || x >= d.x || y >= d.y || z >= d.z) return false;
    return region[(z * d.y + y) * d.x + x] != 0;
  };
  if (!inside(p)) return 0;
  // Each point of the circle moves out in `step`s until it leaves the region (the boundary
  // lies between its last position in and the first out). A centreline sample a little off
  // the axis shortens the circle on one side as much as it lengthens it on the other, where
  // the largest inscribed circle would only shrink.
  const double limit = static_cast<double>(std::max({d.x, d.y, d.z}));
  std::vector<double> exits(points);
  for (int k = 0; k < points; ++k) {
    const double th = 2 * std::numbers::pi * k / points;
    const Point3 dir = {std::cos(th) * a[0] + std::sin(th) * b[0], std::cos(th) * a[1] + std::sin(th) * b[1],
                        std::cos(th) * a[2] + std::sin(th) * b[2]};
    double r = step;
    while (r <= limit && inside({p[0] + r * dir[0], p[1] + r * dir[1], p[2] + r * dir[2]})) r += step;
    exits[k] = r - step / 2;
  }
  // The median: as symmetric as the mean for a sample off the axis, and not pulled out by
  // the few directions that leak along a side branch or through a gap in the wall.
  std::nth_element(exits.begin(), exits.begin() + points / 2, exits.end());
  const double upper = exits[points / 2];
  if (points % 2) return upper;
  return (upper + *std::max_element(exits.begin(), exits.begin() + points / 2)) / 2;
}

namespace {

// The skeleton's 26-neighbours of voxel i.
void SkeletonNeighbours(const std::vector<uint8_t>& skeleton, const Dims& d, int64_t i, std::vector<int64_t>& out) {
  out.clear();
  const int64_t x = i % d.x, y = (i / d.x) % d.y, z = i / (d.x * d.y);
  for (int dz = -1; dz <= 1; ++dz)
    for (int dy = -1; dy <= 1; ++dy)
      for (int dx = -1; dx <= 1; ++dx) {
        if (!dx && !dy && !dz) continue;
        const int64_t xq = x + dx, yq = y + dy, zq = z + dz;
        if (xq < 0 || yq < 0 || zq < 0 || xq >= d.x || yq >= d.y || zq >= d.z) continue;
        const int64_t q = (zq * d.y + yq) * d.x + xq;
        if (skeleton[q]) out.push_back(q);
      }
}

// Recursive traversal (iterative, with a stack) from `root`: a branch follows the single
// unvisited neighbour until it meets none (an end) or several (a bifurcation, which starts
// one child branch per neighbour). Where the traversal meets itself it stops: a cycle is cut
// there. Returns the branches (voxels and parents) and the number of voxels reached.
std::vector<TreeBranch> Trace(const std::vector<uint8_t>& skeleton, const Dims& d, int64_t root,
                              const std::vector<int64_t>& parent, int64_t* reached) {
  std::vector<uint8_t> visited(skeleton.size(), 0);
  std::vector<TreeBranch> out;
  struct Start {
    int64_t from, first;
    int parent;
  };
  std::vector<Start> stack = {{-1, root, -1}};
  visited[root] = 1;
  *reached = 1;
  std::vector<int64_t> nb, next;
  while (!stack.empty()) {
    const Start s = stack.back();
    stack.pop_back();
    TreeBranch b;
    b.id = static_cast<int>(out.size());
    b.parent = s.parent;
    if (s.from >= 0) b.voxels.push_back(s.from);
    int64_t cur = s.first;
    b.voxels.push_back(cur);
    for (;;) {
      SkeletonNeighbours(skeleton, d, cur, nb);
      next.clear();
      for (int64_t q : nb) {
        if (!visited[q] && parent[q] == cur) next.push_back(q);
      }
      if (next.size() != 1) break;
      cur = next[0];
      visited[cur] = 1;
      ++*reached;
      b.voxels.push_back(cur);
    }
    for (auto it = next.rbegin(); it != next.rend(); ++it) {  // children in index order
      visited[*it] = 1;
      ++*reached;
      stack.push_back({cur, *it, b.id});
    }
    out.push_back(std::move(b));
  }
  return out;
}

// The widest spanning tree of the skeleton from `root` (Prim's algorithm on the 26-adjacency,
// an edge weighing the smaller inscribed radius of its two voxels): where the skeleton holds
// a loop (a side vessel that rejoins, a tunnel the region kept), it is cut at its narrowest
// voxel, so the tree follows the wide vessel. parent[v] is v's predecessor, -1 for the root
// and -2 for voxels it does not reach.
std::vector<int64_t> WidestSpanningTree(const std::vector<uint8_t>& skeleton, const std::vector<uint8_t>& region,
                                        const Dims& d, int64_t root, std::vector<double>& radius_cache) {
  const int64_t n = static_cast<int64_t>(skeleton.size());
  if (static_cast<int64_t>(radius_cache.size()) != n) radius_cache.assign(n, -1);
  auto radius = [&](int64_t v) {
    if (radius_cache[v] < 0) radius_cache[v] = InscribedRadius(region, d, v);
    return radius_cache[v];
  };
  std::vector<int64_t> parent(n, -2);
  struct Item {
    double w;
    int64_t v, from;
    bool operator<(const Item& o) const { return w != o.w ? w < o.w : v > o.v; }
  };
  std::priority_queue<Item> pq;
  std::vector<int64_t> nb;
  auto offer = [&](int64_t from) {
    SkeletonNeighbours(skeleton, d, from, nb);
    for (int64_t q : nb) {
      if (parent[q] != -2) continue;
      // Ties (a tube of one radius) go to the shorter step, so a curve stays a curve.
      const int64_t dx = std::abs(q % d.x - from % d.x), dy = std::abs((q / d.x) % d.y - (from / d.x) % d.y),
                    dz = std::abs(q / (d.x * d.y) - from / (d.x * d.y));
      pq.push({std::min(radius(from), radius(q)) - 1e-3 * static_cast<double>(dx + dy + dz), q, from});
    }
  };
  parent[root] = -1;
  offer(root);
  while (!pq.empty()) {
    const Item it = pq.top();
    pq.pop();
    if (parent[it.v] != -2) continue;
    parent[it.v] = it.from;
    offer(it.v);
  }
  return parent;
}

Point3 VoxelPoint(const Dims& d, int64_t i) {
  return Point3{static_cast<double>(i % d.x), static_cast<double>((i / d.x) % d.y), static_cast<double>(i / (d.x * d.y))};
}

absl::Status CheckTreeInputs(const std::vector<uint8_t>& skeleton, const std::vector<uint8_t>& region, const Dims& d,
                             const Point3& root_hint, const TreeOptions& options) {
  const int64_t n = d.x * d.y * d.z;
  if (static_cast<int64_t>(skeleton.size()) != n || static_cast<int64_t>(region.size()) != n) {
    return absl::InvalidArgumentError("the skeleton and the region must cover the volume's grid");
  }
  if (options.control_spacing < 1 || !(options.samples_per_voxel > 0) || !(options.radius_step > 0) ||
      options.circle_points < 3 || options.min_branch_voxels < 0 || !(options.min_branch_ratio >= 0)) {
    return absl::InvalidArgumentError(
        "tree options: control spacing >= 1, positive density and step, >= 3 circle points, spur limits >= 0");
  }
  if (!std::isfinite(root_hint[0]) || !std::isfinite(root_hint[1]) || !std::isfinite(root_hint[2])) {
    return absl::InvalidArgumentError("the root hint must be finite voxel coordinates");
  }
  return absl::OkStatus();
}

// The root: the end point (one neighbour) nearest the hint, else the voxel nearest it.
int64_t RootVoxel(const std::vector<uint8_t>& skeleton, const Dims& d, const Point3& root_hint) {
  const int64_t n = static_cast<int64_t>(skeleton.size());
  std::vector<int64_t> nb;
  int64_t root = -1;
  double best = std::numeric_limits<double>::infinity();
  for (bool ends_only : {true, false}) {
    for (int64_t v = 0; v < n; ++v) {
      if (!skeleton[v]) continue;
      SkeletonNeighbours(skeleton, d, v, nb);
      if (ends_only && nb.size() != 1) continue;
      const Point3 c = VoxelPoint(d, v);
      const double dist = Dot(Sub(c, root_hint), Sub(c, root_hint));
      if (root < 0 || dist < best) {  // the first candidate even when every distance overflows
        best = dist;
        root = v;
      }
    }
    if (root >= 0) break;
  }
  return root;
}

// Spurs: a terminal branch that does not leave its parent vessel (shorter than
// min_branch_ratio times the vessel's inscribed radius at the bifurcation, or than
// min_branch_voxels) comes from a bump of the region's surface, not from a vessel. Its voxels
// past the bifurcation leave the skeleton; returns whether any did.
bool PruneSpurs(const std::vector<TreeBranch>& branches, const std::vector<uint8_t>& region, const Dims& d,
                const TreeOptions& options, std::vector<uint8_t>& skeleton) {
  std::vector<int> children(branches.size(), 0);
  for (const TreeBranch& b : branches) {
    if (b.parent >= 0) ++children[b.parent];
  }
  bool pruned = false;
  for (const TreeBranch& b : branches) {
    if (b.parent < 0 || children[b.id] > 0) continue;
    const double length = static_cast<double>(b.voxels.size()) - 1;
    const double limit = std::max<double>(options.min_branch_voxels,
                                          options.min_branch_ratio * InscribedRadius(region, d, b.voxels.front()));
    if (length < limit) {
      for (size_t k = 1; k < b.voxels.size(); ++k) skeleton[b.voxels[k]] = 0;
      pruned = true;
    }
  }
  return pruned;
}

// §5.1.3: the centreline, a cubic B-spline through every k-th skeleton voxel, and the radius
// of the cross-section at each of its samples.
void CentrelineAndRadii(TreeBranch& b, const std::vector<uint8_t>& region, const Dims& d,
                        const std::vector<double>& radius_cache, const TreeOptions& options) {
  // Control points every k skeleton voxels; in a wide vessel the skeleton wanders within
  // the lumen, so k grows to the vessel's (median inscribed) radius there.
  size_t k = static_cast<size_t>(options.control_spacing);
  if (options.spacing_follows_radius && b.voxels.size() > 2) {
    std::vector<double> r;
    for (int64_t v : b.voxels) r.push_back(radius_cache[v] >= 0 ? radius_cache[v] : InscribedRadius(region, d, v));
    std::nth_element(r.begin(), r.begin() + r.size() / 2, r.end());
    k = std::max(k, static_cast<size_t>(std::lround(r[r.size() / 2])));
  }
  std::vector<Point3> control;
  for (size_t i = 0; i < b.voxels.size(); i += k) control.push_back(VoxelPoint(d, b.voxels[i]));
  if ((b.voxels.size() - 1) % k != 0) control.push_back(VoxelPoint(d, b.voxels.back()));
  b.points = CubicBSpline(control, options.samples_per_voxel);
  b.radii.resize(b.points.size());
  for (size_t i = 0; i < b.points.size(); ++i) {
    b.radii[i] = CrossSectionRadius(region, d, b.points[i], Tangent(b.points, i), options.radius_step,
                                    options.circle_points);
  }
}

// Near its bifurcation a child's cross-section planes cut the parent: samples closer to the
// bifurcation than the parent's radius there take the first radius beyond.
void SkipTheParent(TreeBranch& b, const TreeBranch& parent) {
  const double reach = parent.radii.back();
  size_t first = 0;
  while (first + 1 < b.points.size() && std::sqrt(Dot(Sub(b.points[first], b.points.front()),
                                                      Sub(b.points[first], b.points.front()))) < reach) {
    ++first;
  }
  for (size_t i = 0; i < first; ++i) b.radii[i] = b.radii[first];
}

// A running median of the positive radii within `radius_median` samples: removes the
// single-sample dips where a plane grazes a wall irregularity.
std::vector<double> RunningMedian(const std::vector<double>& radii, int radius_median) {
  const int half = std::max(0, radius_median / 2);
  std::vector<double> smoothed(radii.size()), window;
  for (size_t i = 0; i < radii.size(); ++i) {
    window.clear();
    for (int k = -half; k <= half; ++k) {
      const int64_t j = static_cast<int64_t>(i) + k;
      if (j >= 0 && j < static_cast<int64_t>(radii.size()) && radii[j] > 0) window.push_back(radii[j]);
    }
    std::sort(window.begin(), window.end());
    smoothed[i] = window.empty() ? 0 : window[window.size() / 2];
  }
  return smoothed;
}

// Dips shorter than the vessel's diameter are not stenoses (a real narrowing is longer than
// the vessel is wide) but planes grazing a wall or a corner the spline cut: a grey-scale
// closing of the profile (running max, then running min) over a window of one diameter
// removes them and keeps longer narrowings.
std::vector<double> CloseDips(const std::vector<double>& radii, double samples_per_voxel) {
  std::vector<double> sorted = radii;
  std::sort(sorted.begin(), sorted.end());
  const double typical = sorted.empty() ? 0 : sorted[sorted.size() / 2];
  const int w = std::max(1, static_cast<int>(std::lround(typical * samples_per_voxel)));
  const int64_t n = static_cast<int64_t>(radii.size());
  std::vector<double> dilated(n), closed(n);
  for (int64_t i = 0; i < n; ++i) {
    double m = 0;
    for (int64_t j = std::max<int64_t>(0, i - w); j <= std::min(n - 1, i + w); ++j) m = std::max(m, radii[j]);
    dilated[i] = m;
  }
  for (int64_t i = 0; i < n; ++i) {
    double m = dilated[i];
    for (int64_t j = std::max<int64_t>(0, i - w); j <= std::min(n - 1, i + w); ++j) m = std::min(m, dilated[j]);
    closed[i] = m;
  }
  return closed;
}

// Samples that fell outside the region (radius 0) take their branch's nearest positive one.
void FillZeroRadii(std::vector<double>& radii) {
  for (size_t i = 0; i < radii.size(); ++i) {
    if (radii[i] > 0) continue;
    for (size_t k = 1; k < radii.size(); ++k) {
      if (i >= k && radii[i - k] > 0) {
        radii[i] = radii[i - k];
        break;
      }
      if (i + k < radii.size() && radii[i + k] > 0) {
        radii[i] = radii[i + k];
        break;
      }
    }
  }
}

}  // namespace

double InscribedRadius(const std::vector<uint8_t>& region, const Dims& d, int64_t i, bool faces_are_outside) {
  const int64_t x = i % d.x, y = (i / d.x) % d.y, z = i / (d.x * d.y);
  const int64_t limit = std::max({d.x, d.y, d.z});
  double best = static_cast<double>(limit);
  for (int64_t k = 1; k <= limit && k < best; ++k) {
    for (int64_t dz = -k; dz <= k; ++dz)
      for (int64_t dy = -k; dy <= k; ++dy)
        for (int64_t dx = -k; dx <= k; ++dx) {
          if (std::max({std::abs(dx), std::abs(dy), std::abs(dz)}) != k) continue;  // the shell only
          const int64_t xq = x + dx, yq = y + dy, zq = z + dz;
          const bool beyond = xq < 0 || yq < 0 || zq < 0 || xq >= d.x || yq >= d.y || zq >= d.z;
          if (beyond ? faces_are_outside : !region[(zq * d.y + yq) * d.x + xq]) {
            best = std::min(best, std::sqrt(static_cast<double>(dx * dx + dy * dy + dz * dz)));
          }
        }
  }
  return best;
}

absl::StatusOr<std::vector<TreeBranch>> BuildTree(const std::vector<uint8_t>& skeleton_in, const std::vector<uint8_t>& region,
                                                  const Dims& d, const Point3& root_hint, const TreeOptions& options) {
  VOXCAST_RETURN_IF_ERROR(CheckTreeInputs(skeleton_in, region, d, root_hint, options));
  const int64_t n = d.x * d.y * d.z;
  std::vector<uint8_t> skeleton(n);
  for (int64_t i = 0; i < n; ++i) skeleton[i] = skeleton_in[i] ? 1 : 0;
  int64_t total = 0;
  for (int64_t i = 0; i < n; ++i) total += skeleton[i];
  if (total == 0) return absl::InvalidArgumentError("the skeleton is empty");
  // §5.1.3: branches and bifurcations by traversal from the root end.
  const int64_t root = RootVoxel(skeleton, d, root_hint);
  int64_t reached = 0;
  std::vector<double> radius_cache;
  std::vector<int64_t> parent = WidestSpanningTree(skeleton, region, d, root, radius_cache);
  std::vector<TreeBranch> out = Trace(skeleton, d, root, parent, &reached);
  if (reached != total) {
    return absl::InvalidArgumentError(absl::StrCat("the skeleton is not one 26-connected piece (", reached, " of ",
                                                   total, " voxels reached from the root)"));
  }
  // Spurs pruned and the skeleton traced again until none is left (the parent and its one
  // remaining child then join).
  for (int round = 0; round < 64; ++round) {
    if (!PruneSpurs(out, region, d, options, skeleton)) break;
    parent = WidestSpanningTree(skeleton, region, d, root, radius_cache);
    out = Trace(skeleton, d, root, parent, &reached);
  }
  for (TreeBranch& b : out) CentrelineAndRadii(b, region, d, radius_cache, options);
  // Radius profiles made robust for the flow model, whose splits follow each branch's
  // narrowest cross-section (eq. 5.11). A parent comes before its children, so each child
  // sees its parent's cleaned profile.
  for (TreeBranch& b : out) {
    if (b.parent >= 0 && !out[b.parent].radii.empty()) SkipTheParent(b, out[b.parent]);
    b.radii = RunningMedian(b.radii, options.radius_median);
    std::vector<double> closed = CloseDips(b.radii, options.samples_per_voxel);
    if (options.close_dips) b.radii = std::move(closed);
    FillZeroRadii(b.radii);
  }
  return out;
}

std::string TreeMeshObj(const std::vector<TreeBranch>& branches, const std::array<double, 3>& spacing, int sides) {
  sides = std::max(3, sides);
  std::string obj = "# voxcast vessel tree: generalized cylinders, conical segments between rings (mm)\n";
  int64_t base = 1;  // OBJ indices start at 1
  for (const TreeBranch& b : branches) {
    if (b.points.size() < 2) continue;
    absl::StrAppend(&obj, "o branch_", b.id, "\n");
    // Frames carried along the branch by projection (rotation-minimizing), so rings never
    // twist where the tangent swings past a fixed helper axis.
    Point3 a, c;
    Basis(Tangent(b.points, 0), a, c);
    for (size_t i = 0; i < b.points.size(); ++i) {
      if (i > 0) {
        const Point3 t = Tangent(b.points, i);
        const double along = Dot(a, t);
        const Point3 projected = {a[0] - along * t[0], a[1] - along * t[1], a[2] - along * t[2]};
        if (Dot(projected, projected) > 1e-12) {
          a = Normalized(projected);
          c = Normalized(Cross(t, a));
        } else {
          Basis(t, a, c);
        }
      }
      const double r = std::max(b.radii[i], 1e-3);
      for (int k = 0; k < sides; ++k) {
        const double th = 2 * std::numbers::pi * k / sides;
        Point3 v;
        for (int ax = 0; ax < 3; ++ax) v[ax] = (b.points[i][ax] + r * (std::cos(th) * a[ax] + std::sin(th) * c[ax])) * spacing[ax];
        absl::StrAppendFormat(&obj, "v %.4f %.4f %.4f\n", v[0], v[1], v[2]);
      }
    }
    for (size_t i = 0; i + 1 < b.points.size(); ++i) {
      for (int k = 0; k < sides; ++k) {
        const int64_t v00 = base + static_cast<int64_t>(i) * sides + k, v01 = base + static_cast<int64_t>(i) * sides + (k + 1) % sides;
        const int64_t v10 = v00 + sides, v11 = v01 + sides;
        absl::StrAppend(&obj, "f ", v00, " ", v01, " ", v11, "\nf ", v00, " ", v11, " ", v10, "\n");
      }
    }
    base += static_cast<int64_t>(b.points.size()) * sides;
  }
  return obj;
}

}  // namespace voxcast::vessel
