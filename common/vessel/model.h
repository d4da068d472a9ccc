// Vascular reconstruction as one call (thesis §5.1): region growing (§5.1.1) on a study's
// frame, the largest region thinned by Palágyi-Kuba and made unit width (§5.1.2), the
// skeleton turned into a tree of B-spline centrelines with radii (§5.1.3). Works on the
// region's bounding box only, so the cost follows the vessels, not the volume.
#ifndef VOXCAST_COMMON_VESSEL_MODEL_H_
#define VOXCAST_COMMON_VESSEL_MODEL_H_

#include <array>
#include <cstdint>
#include <optional>
#include <vector>

#include "absl/status/statusor.h"
#include "common/vessel/region_growing.h"
#include "common/vessel/thinning.h"
#include "common/vessel/tree.h"
#include "common/volume/study.h"

namespace voxcast::vessel {

struct VesselModelOptions {
  RegionGrowOptions grow;
  TreeOptions tree;
  // The root (voxel coordinates x, y, z): the tree starts at the skeleton end nearest it.
  // Unset: the widest end on a face of the field of view or of the growing's box (where a
  // vessel enters), else the widest end (the inflow of a tapering tree).
  std::optional<Point3> root;
  // Before thinning (a curve skeleton keeps every tunnel and cavity of the region, so holes
  // from noise or from stent struts in the lumen's wall would turn it into surfaces): a
  // morphological closing by a cube of this half-width (0: none), then the filling of
  // cavities (background not connected to the outside).
  int closing_radius = 1;
  bool fill_cavities = true;
};

struct VesselModel {
  Dims dims;  // of the study (t = 1)
  std::array<double, 3> spacing = {1, 1, 1};
  std::array<double, 9> direction = {1, 0, 0, 0, 1, 0, 0, 0, 1};
  std::array<double, 3> origin = {0, 0, 0};
  std::vector<TreeBranch> branches;  // points in voxel coordinates of the study, radii in voxels
  int64_t regions = 0;               // after removal of small ones
  int64_t region_voxels = 0;         // of the largest, the one modelled
  int64_t skeleton_voxels = 0;
  int64_t closed_voxels = 0, filled_voxels = 0;  // added by the closing and the cavity filling
  ThinningStats thinning;
  double grow_ms = 0, thin_ms = 0, tree_ms = 0, total_ms = 0;
  // The modelled region (after closing and filling) and its skeleton, on the bounding box
  // `box_dims` whose first voxel is `box_lo` in the study.
  std::array<int64_t, 3> box_lo = {0, 0, 0};
  Dims box_dims;
  std::vector<uint8_t> region, skeleton;
};

// NotFound when no region survives the growing; InvalidArgument for bad options or frame.
absl::StatusOr<VesselModel> ModelVessels(const Study& study, int64_t frame, const VesselModelOptions& options);

}  // namespace voxcast::vessel

#endif  // VOXCAST_COMMON_VESSEL_MODEL_H_
