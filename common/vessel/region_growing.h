// 3-D region growing (thesis §5.1.1): the first step of vascular reconstruction. Voxels in a
// seed range start regions; a region grows to a neighbour when both are seeds, or when the
// neighbour is in the allowed range and differs from the voxel it is reached from by at most
// a maximum difference. Regions with too few voxels or seeds are removed.
#ifndef VOXCAST_COMMON_VESSEL_REGION_GROWING_H_
#define VOXCAST_COMMON_VESSEL_REGION_GROWING_H_

#include <array>
#include <cstdint>
#include <optional>
#include <vector>

#include "absl/status/statusor.h"
#include "common/volume/study.h"

namespace voxcast::vessel {

struct RegionGrowOptions {
  // Ranges in the study's real values (stored * slope + intercept: HU for CT), inclusive.
  double seed_lo = 0, seed_hi = 0;
  double allowed_lo = 0, allowed_hi = 0;
  double max_difference = 0;   // |f(q) - f(p)| for growth from p to a non-seed q
  int64_t min_voxels = 1;      // §5.1.1 step 4: smaller regions are removed
  int64_t min_seeds = 1;
  int connectivity = 26;       // 6, 18 or 26
  // Only voxels in this box (x0, y0, z0, x1, y1, z1, inclusive) take part; unset: all.
  std::optional<std::array<int64_t, 6>> box;
};

struct Region {
  int64_t voxels = 0, seeds = 0;
};

struct Regions {
  // The grid of `label`: the frame (t = 1), or the box when one was given, whose first
  // voxel is `origin` in the frame.
  Dims dims;
  std::array<int64_t, 3> origin = {0, 0, 0};
  std::vector<uint32_t> label;    // per voxel of `dims`: 1..regions.size(), 0 for none
  std::vector<Region> regions;    // in order of their first seed (index order)
  int64_t removed = 0;            // regions removed by step 4
};

// Frame `t`. InvalidArgument for a bad frame, ranges that are not ordered, a negative
// difference, a connectivity other than 6, 18, 26, or a box outside the volume.
absl::StatusOr<Regions> GrowRegions(const Study& study, int64_t t, const RegionGrowOptions& options);

}  // namespace voxcast::vessel

#endif  // VOXCAST_COMMON_VESSEL_REGION_GROWING_H_
