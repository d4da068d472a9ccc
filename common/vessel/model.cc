#include "common/vessel/model.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>

#include "absl/strings/str_cat.h"

namespace voxcast::vessel {
namespace {

// Dilation (grow) or erosion (shrink) by the cube of half-width 1, separably along x, y, z.
// Outside the grid counts as background.
void Morph(std::vector<uint8_t>& v, const Dims& d, bool grow) {
  std::vector<uint8_t> tmp(v.size());
  const int64_t stride[3] = {1, d.x, d.x * d.y}, size[3] = {d.x, d.y, d.z};
  for (int a = 0; a < 3; ++a) {
    for (int64_t i = 0; i < static_cast<int64_t>(v.size()); ++i) {
      const int64_t c = (i / stride[a]) % size[a];
      const uint8_t lo = c > 0 ? v[i - stride[a]] : 0, hi = c + 1 < size[a] ? v[i + stride[a]] : 0;
      tmp[i] = grow ? (v[i] | lo | hi) : (v[i] & lo & hi);
    }
    v.swap(tmp);
  }
}

// Fills background 6-components that do not reach the grid's faces; returns how many voxels.
int64_t FillCavities(std::vector<uint8_t>& v, const Dims& d) {
  std::vector<uint8_t> outside(v.size(), 0);
  std::vector<int64_t> stack;
  auto push = [&](int64_t i) {
    if (!v[i] && !outside[i]) {
      outside[i] = 1;
      stack.push_back(i);
    }
  };
  for (int64_t z = 0; z < d.z; ++z)
    for (int64_t y = 0; y < d.y; ++y)
      for (int64_t x = 0; x < d.x; ++x) {
        if (x == 0 || y == 0 || z == 0 || x == d.x - 1 || y == d.y - 1 || z == d.z - 1) push((z * d.y + y) * d.x + x);
      }
  while (!stack.empty()) {
    const int64_t i = stack.back();
    stack.pop_back();
    const int64_t x = i % d.x, y = (i / d.x) % d.y, z = i / (d.x * d.y);
    if (x > 0) push(i - 1);
    if (x + 1 < d.x) push(i + 1);
    if (y > 0) push(i - d.x);
    if (y + 1 < d.y) push(i + d.x);
    if (z > 0) push(i - d.x * d.y);
    if (z + 1 < d.z) push(i + d.x * d.y);
  }
  int64_t filled = 0;
  for (size_t i = 0; i < v.size(); ++i) {
    if (!v[i] && !outside[i]) {
      v[i] = 1;
      ++filled;
    }
  }
  return filled;
}

double MsSince(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

// The region modelled: the one with most voxels (the first of them on a tie).
uint32_t LargestRegion(const Regions& regions) {
  uint32_t largest = 1;
  for (size_t r = 0; r < regions.regions.size(); ++r) {
    if (regions.regions[r].voxels > regions.regions[largest - 1].voxels) largest = static_cast<uint32_t>(r + 1);
  }
  return largest;
}

// Whether study voxel (x, y, z) is in region `largest` of the label grid (the frame, or the
// growing's box).
bool InRegion(const Regions& regions, uint32_t largest, int64_t x, int64_t y, int64_t z) {
  const Dims& g = regions.dims;
  x -= regions.origin[0];
  y -= regions.origin[1];
  z -= regions.origin[2];
  if (x < 0 || y < 0 || z < 0 || x >= g.x || y >= g.y || z >= g.z) return false;
  return regions.label[(z * g.y + y) * g.x + x] == largest;
}

// The part of the study the later stages work on: the region's bounding box widened by
// `margin` voxels of background (clamped to the study); `lo` is its first voxel.
struct ModelBox {
  std::array<int64_t, 3> lo;
  Dims dims;
};

ModelBox RegionBox(const Regions& regions, uint32_t largest, const Dims& d, int64_t margin) {
  std::array<int64_t, 3> lo = {d.x, d.y, d.z}, hi = {-1, -1, -1};
  const Dims& g = regions.dims;
  const std::array<int64_t, 3>& go = regions.origin;
  for (int64_t z = 0; z < g.z; ++z)
    for (int64_t y = 0; y < g.y; ++y)
      for (int64_t x = 0; x < g.x; ++x) {
        if (regions.label[(z * g.y + y) * g.x + x] != largest) continue;
        lo = {std::min(lo[0], x + go[0]), std::min(lo[1], y + go[1]), std::min(lo[2], z + go[2])};
        hi = {std::max(hi[0], x + go[0]), std::max(hi[1], y + go[1]), std::max(hi[2], z + go[2])};
      }
  for (int a = 0; a < 3; ++a) {
    lo[a] = std::max<int64_t>(0, lo[a] - margin);
    hi[a] = std::min<int64_t>((a == 0 ? d.x : a == 1 ? d.y : d.z) - 1, hi[a] + margin);
  }
  return {lo, {hi[0] - lo[0] + 1, hi[1] - lo[1] + 1, hi[2] - lo[2] + 1, 1}};
}

// Before thinning (ours; a curve skeleton keeps every tunnel and cavity): the region on its
// box, closed by a cube of half-width closing_radius without losing a grown voxel, then its
// cavities filled. The voxels each adds are counted in `m`.
std::vector<uint8_t> RegionBeforeThinning(const Regions& regions, uint32_t largest, const ModelBox& b,
                                          const VesselModelOptions& options, VesselModel& m) {
  const Dims& box = b.dims;
  const std::array<int64_t, 3>& lo = b.lo;
  std::vector<uint8_t> region(box.x * box.y * box.z, 0);
  for (int64_t z = 0; z < box.z; ++z)
    for (int64_t y = 0; y < box.y; ++y)
      for (int64_t x = 0; x < box.x; ++x) {
        region[(z * box.y + y) * box.x + x] = InRegion(regions, largest, x + lo[0], y + lo[1], z + lo[2]) ? 1 : 0;
      }
  int64_t before = 0;
  for (uint8_t v : region) before += v;
  for (int k = 0; k < options.closing_radius; ++k) Morph(region, box, true);
  for (int k = 0; k < options.closing_radius; ++k) Morph(region, box, false);
  // The closing only adds: keep every grown voxel (erosion at the box's faces could drop some).
  for (int64_t z = 0; z < box.z; ++z)
    for (int64_t y = 0; y < box.y; ++y)
      for (int64_t x = 0; x < box.x; ++x) {
        if (InRegion(regions, largest, x + lo[0], y + lo[1], z + lo[2])) region[(z * box.y + y) * box.x + x] = 1;
      }
  int64_t after = 0;
  for (uint8_t v : region) after += v;
  m.closed_voxels = after - before;
  if (options.fill_cavities) m.filled_voxels = FillCavities(region, box);
  return region;
}

// The root when none is given (box coordinates). The inflow: vessels enter the field of view
// (or the growing's box) through its faces, so the root is the widest skeleton end near a
// face; failing one, the widest end anywhere. Widths are measured ignoring the grid's faces
// (a vessel cut by the face is as wide there as inside). A spur's tip inside a wide vessel
// is wide too, which is why ends on the faces come first.
Point3 InflowEnd(const std::vector<uint8_t>& skeleton, const std::vector<uint8_t>& region, const ModelBox& b,
                 const Regions& regions) {
  const Dims& box = b.dims;
  const Dims& g = regions.dims;
  // Within the vessel's width (plus 2) of a face: thinning leaves the end of a tube cut by
  // a face about a radius inside it.
  auto near_face = [&](int64_t x, int64_t y, int64_t z, double width) {
    const int64_t sx = x + b.lo[0] - regions.origin[0], sy = y + b.lo[1] - regions.origin[1],
                  sz = z + b.lo[2] - regions.origin[2];
    const int64_t face = std::min({sx, sy, sz, g.x - 1 - sx, g.y - 1 - sy, g.z - 1 - sz});
    return static_cast<double>(face) <= width + 2;
  };
  double best = -1;
  bool best_on_face = false;
  Point3 root_hint = {0, 0, 0};
  for (int64_t i = 0; i < static_cast<int64_t>(skeleton.size()); ++i) {
    if (!skeleton[i]) continue;
    const int64_t x = i % box.x, y = (i / box.x) % box.y, z = i / (box.x * box.y);
    int degree = 0;
    for (int dz = -1; dz <= 1; ++dz)
      for (int dy = -1; dy <= 1; ++dy)
        for (int dx = -1; dx <= 1; ++dx) {
          const int64_t xq = x + dx, yq = y + dy, zq = z + dz;
          if ((dx || dy || dz) && xq >= 0 && yq >= 0 && zq >= 0 && xq < box.x && yq < box.y && zq < box.z)
            degree += skeleton[(zq * box.y + yq) * box.x + xq] != 0;
        }
    if (degree > 1) continue;
    const double r = InscribedRadius(region, box, i, /*faces_are_outside=*/false);
    const bool on_face = near_face(x, y, z, r);
    if ((on_face && !best_on_face) || (on_face == best_on_face && r > best)) {
      best = r;
      best_on_face = on_face;
      root_hint = {static_cast<double>(x), static_cast<double>(y), static_cast<double>(z)};
    }
  }
  return root_hint;
}

// The skeleton of one region is one piece (thinning keeps connectivity) unless the region
// was 26- but not 6-connected in a way the growing allowed; keep the piece with most voxels.
void KeepLargestPiece(std::vector<uint8_t>& skeleton, const Dims& box) {
  std::vector<int64_t> sizes;
  const std::vector<uint32_t> pieces = LabelComponents26(skeleton, box, &sizes);
  if (sizes.size() > 1) {
    const uint32_t keep = static_cast<uint32_t>(std::max_element(sizes.begin(), sizes.end()) - sizes.begin()) + 1;
    for (size_t i = 0; i < pieces.size(); ++i) {
      if (pieces[i] != keep) skeleton[i] = 0;
    }
  }
}

// The tree from box coordinates to the study's: points shifted by the box's first voxel,
// skeleton voxels re-indexed on the study's grid `d`.
void ToStudyVoxels(std::vector<TreeBranch>& branches, const ModelBox& b, const Dims& d) {
  const Dims& box = b.dims;
  for (TreeBranch& br : branches) {
    for (Point3& p : br.points) {
      for (int a = 0; a < 3; ++a) p[a] += static_cast<double>(b.lo[a]);
    }
    for (int64_t& v : br.voxels) {
      const int64_t x = v % box.x + b.lo[0], y = (v / box.x) % box.y + b.lo[1], z = v / (box.x * box.y) + b.lo[2];
      v = (z * d.y + y) * d.x + x;
    }
  }
}

}  // namespace

// §5.1: region growing (§5.1.1), the closing and filling, thinning and unit width (§5.1.2),
// the tree with its centrelines and radii (§5.1.3).
absl::StatusOr<VesselModel> ModelVessels(const Study& study, int64_t frame, const VesselModelOptions& options) {
  const auto t_start = std::chrono::steady_clock::now();
  VesselModel m;
  const Dims& d = study.dims();
  m.dims = {d.x, d.y, d.z, 1};
  m.spacing = study.spacing;
  m.direction = study.direction;
  m.origin = study.origin;
  absl::StatusOr<Regions> regions = GrowRegions(study, frame, options.grow);
  if (!regions.ok()) return regions.status();
  m.regions = static_cast<int64_t>(regions->regions.size());
  if (regions->regions.empty()) {
    return absl::NotFoundError(absl::StrCat("no region grows from seeds in [", options.grow.seed_lo, ", ",
                                            options.grow.seed_hi, "] (", regions->removed,
                                            " too small were removed)"));
  }
  const uint32_t largest = LargestRegion(*regions);
  m.region_voxels = regions->regions[largest - 1].voxels;
  if (options.closing_radius < 0 || options.closing_radius > 8) {
    return absl::InvalidArgumentError(absl::StrCat("closing radius ", options.closing_radius, " outside 0..8"));
  }
  const ModelBox b = RegionBox(*regions, largest, d, 1 + options.closing_radius);
  std::vector<uint8_t> region = RegionBeforeThinning(*regions, largest, b, options, m);
  m.grow_ms = MsSince(t_start);

  const auto t_thin = std::chrono::steady_clock::now();
  absl::StatusOr<std::vector<uint8_t>> skeleton = Skeletonize(region, b.dims, &m.thinning);
  if (!skeleton.ok()) return skeleton.status();
  for (uint8_t v : *skeleton) m.skeleton_voxels += v != 0;
  m.thin_ms = MsSince(t_thin);

  const auto t_tree = std::chrono::steady_clock::now();
  const Point3 root_hint =
      options.root ? Point3{(*options.root)[0] - b.lo[0], (*options.root)[1] - b.lo[1], (*options.root)[2] - b.lo[2]}
                   : InflowEnd(*skeleton, region, b, *regions);
  KeepLargestPiece(*skeleton, b.dims);
  absl::StatusOr<std::vector<TreeBranch>> tree = BuildTree(*skeleton, region, b.dims, root_hint, options.tree);
  if (!tree.ok()) return tree.status();
  m.branches = *std::move(tree);
  if (m.branches.size() == 1 && m.branches[0].voxels.size() < 2) {
    return absl::InvalidArgumentError(absl::StrCat("the region of ", m.region_voxels,
                                                   " voxels thins to a single voxel: a blob, no vessel to model"));
  }
  ToStudyVoxels(m.branches, b, d);
  m.tree_ms = MsSince(t_tree);
  m.box_lo = b.lo;
  m.box_dims = b.dims;
  m.region = std::move(region);
  m.skeleton = *std::move(skeleton);
  m.total_ms = MsSince(t_start);
  return m;
}

}  // namespace voxcast::vessel
