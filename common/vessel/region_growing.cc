#include "common/vessel/region_growing.h"

#include <limits>

#include <cmath>
#include <cstdlib>

#include "absl/strings/str_cat.h"

namespace voxcast::vessel {

absl::StatusOr<Regions> GrowRegions(const Study& study, int64_t t, const RegionGrowOptions& o) {
  if (!study.has_voxels()) return absl::InvalidArgumentError("region growing needs the study's voxels");
  if (t < 0 || t >= study.dims().t) {
    return absl::InvalidArgumentError(absl::StrCat("frame ", t, " outside 0..", study.dims().t - 1));
  }
  if (!(o.seed_lo <= o.seed_hi) || !(o.allowed_lo <= o.allowed_hi)) {
    return absl::InvalidArgumentError("the seed and allowed ranges need LO <= HI");
  }
  if (!(o.max_difference >= 0)) return absl::InvalidArgumentError("the maximum neighbour difference must be >= 0");
  if (o.connectivity != 6 && o.connectivity != 18 && o.connectivity != 26) {
    return absl::InvalidArgumentError("connectivity must be 6, 18 or 26");
  }
  const Dims full = {study.dims().x, study.dims().y, study.dims().z, 1};
  std::array<int64_t, 6> box = {0, 0, 0, full.x - 1, full.y - 1, full.z - 1};
  if (o.box) {
    box = *o.box;
    const int64_t size[3] = {full.x, full.y, full.z};
    for (int a = 0; a < 3; ++a) {
      if (box[a] < 0 || box[a + 3] >= size[a] || box[a] > box[a + 3]) {
        return absl::InvalidArgumentError(absl::StrCat("region box axis ", a, " [", box[a], ", ", box[a + 3],
                                                       "] outside the volume 0..", size[a] - 1));
      }
    }
  }
  // Everything below works on the box: values, labels, neighbours.
  const Dims d = {box[3] - box[0] + 1, box[4] - box[1] + 1, box[5] - box[2] + 1, 1};
  const int64_t n = d.VoxelsPerFrame();
  std::vector<float> value;
  if (!o.box) {
    value = FrameAsFloat(study, t);
    for (float& v : value) v = static_cast<float>(v * study.rescale_slope + study.rescale_intercept);
  } else {
    value.resize(n);
    for (int64_t z = 0; z < d.z; ++z)
      for (int64_t y = 0; y < d.y; ++y)
        for (int64_t x = 0; x < d.x; ++x) {
          const double v = study.StoredValue(x + box[0], y + box[1], z + box[2], t);
          value[(z * d.y + y) * d.x + x] = static_cast<float>(v * study.rescale_slope + study.rescale_intercept);
        }
  }
  auto seed = [&](int64_t i) { return value[i] >= o.seed_lo && value[i] <= o.seed_hi; };
  auto allowed = [&](int64_t i) { return value[i] >= o.allowed_lo && value[i] <= o.allowed_hi; };
  // The neighbourhood: offsets with 1, 2 or 3 non-zero components.
  struct Offset {
    int dx, dy, dz;
  };
  std::vector<Offset> offsets;
  for (int dz = -1; dz <= 1; ++dz)
    for (int dy = -1; dy <= 1; ++dy)
      for (int dx = -1; dx <= 1; ++dx) {
        const int nonzero = (dx != 0) + (dy != 0) + (dz != 0);
        if (nonzero == 0) continue;
        if ((o.connectivity == 6 && nonzero > 1) || (o.connectivity == 18 && nonzero > 2)) continue;
        offsets.push_back({dx, dy, dz});
      }
  Regions out;
  out.dims = d;
  out.origin = {box[0], box[1], box[2]};
  out.label.assign(n, 0);
  std::vector<int64_t> queue;
  std::vector<Region> found;
  for (int64_t start = 0; start < n; ++start) {
    // §5.1.1 step 1: the next unvisited seed starts a region.
    if (out.label[start] != 0 || !seed(start)) continue;
    const uint32_t id = static_cast<uint32_t>(found.size()) + 1;
    Region r;
    out.label[start] = id;
    queue.assign(1, start);
    // Step 2: breadth first; a neighbour joins when both are seeds, or when it is allowed
    // and close in value to the voxel it is reached from (a rejected one stays unvisited:
    // another voxel of the region may reach it).
    for (size_t head = 0; head < queue.size(); ++head) {
      const int64_t p = queue[head];
      const bool p_seed = seed(p);
      r.voxels += 1;
      r.seeds += p_seed;
      const int64_t x = p % d.x, y = (p / d.x) % d.y, z = p / (d.x * d.y);
      for (const Offset& off : offsets) {
        const int64_t xq = x + off.dx, yq = y + off.dy, zq = z + off.dz;
        if (xq < 0 || yq < 0 || zq < 0 || xq >= d.x || yq >= d.y || zq >= d.z) continue;
        const int64_t q = (zq * d.y + yq) * d.x + xq;
        if (out.label[q] != 0) continue;
        const bool join = (p_seed && seed(q)) || (allowed(q) && std::abs(value[q] - value[p]) <= o.max_difference);
        if (!join) continue;
        out.label[q] = id;
        queue.push_back(q);
      }
    }
    found.push_back(r);
  }
  // Step 4: regions with too few voxels or seeds go; the rest are renumbered in order.
  std::vector<uint32_t> renumber(found.size() + 1, 0);
  for (size_t i = 0; i < found.size(); ++i) {
    if (found[i].voxels >= o.min_voxels && found[i].seeds >= o.min_seeds) {
      out.regions.push_back(found[i]);
      renumber[i + 1] = static_cast<uint32_t>(out.regions.size());
    } else {
      ++out.removed;
    }
  }
  for (uint32_t& l : out.label) l = renumber[l];
  return out;
}

}  // namespace voxcast::vessel
