// From a unit-width skeleton to a vessel tree (thesis §5.1.3): branches and bifurcations by
// recursive traversal from a root end, a cubic B-spline centreline per branch, the radius
// along it by growing a circle in the cross-section plane to the region's boundary, and a
// generalized-cylinder mesh (OBJ).
#ifndef VOXCAST_COMMON_VESSEL_TREE_H_
#define VOXCAST_COMMON_VESSEL_TREE_H_

#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/volume/study.h"

namespace voxcast::vessel {

using Point3 = std::array<double, 3>;  // voxel coordinates x, y, z

struct TreeBranch {
  int id = 0;
  int parent = -1;                  // -1 for the root branch
  std::vector<int64_t> voxels;      // skeleton voxels in order, from the parent's end point
  std::vector<Point3> points;       // centreline samples (the B-spline)
  std::vector<double> radii;        // voxels, one per sample
};

struct TreeOptions {
  int control_spacing = 3;          // every k-th skeleton voxel is a B-spline control point
  bool spacing_follows_radius = true;  // k at least the branch's median inscribed radius
  double samples_per_voxel = 1;     // centreline sampling density
  double radius_step = 0.25;        // circle growth step, voxels
  int circle_points = 24;           // points tested on each circle
  // Spur pruning: terminal branches shorter than max(min_branch_voxels, min_branch_ratio *
  // the inscribed radius at their bifurcation) are removed (0, 0 keeps every branch).
  int min_branch_voxels = 3;
  double min_branch_ratio = 2.0;
  // Radius profiles: a running median over this many samples (1: none); see BuildTree.
  int radius_median = 5;
  // Dips in a profile shorter than the vessel's diameter closed (a grey-scale closing).
  bool close_dips = true;
};

// The tree of a 26-connected unit-width skeleton (`skeleton`: nonzero voxels on `dims`),
// traversed from the end point nearest `root_hint` (voxel coordinates). Each branch runs
// from a bifurcation (or the root end) to the next bifurcation or an end; the branches at a
// bifurcation share its voxel. Spurs are pruned first (TreeOptions). Radii come from `region`
// (nonzero inside the vessel), each branch's profile cleaned: samples within the parent's
// radius of the bifurcation take the first radius beyond it, a running median, dips shorter
// than a diameter closed, and samples outside the region (0) the nearest positive radius.
// InvalidArgument when the skeleton is empty, not one 26-connected piece, or holds a cycle.
absl::StatusOr<std::vector<TreeBranch>> BuildTree(const std::vector<uint8_t>& skeleton, const std::vector<uint8_t>& region,
                                                  const Dims& dims, const Point3& root_hint,
                                                  const TreeOptions& options = {});

// A uniform cubic B-spline through `control` (ends clamped by repeating them, so the curve
// starts and ends at the first and last control points), sampled so consecutive samples are
// about 1 / samples_per_voxel apart.
std::vector<Point3> CubicBSpline(const std::vector<Point3>& control, double samples_per_voxel);

// The radius (voxels) at `p` in the plane normal to `tangent`: a circle of `points` grown in
// `step`s to the region's boundary, each of its points until it leaves `region`; the median
// of their distances (0 when `p` is outside).
double CrossSectionRadius(const std::vector<uint8_t>& region, const Dims& dims, const Point3& p, const Point3& tangent,
                          double step, int points);

// Distance (voxels) from voxel `index` to the nearest voxel outside `region`: the radius of
// the largest ball about it inside the region. With `faces_are_outside` the space beyond the
// grid counts as outside; without it only the grid's own voxels do (a vessel cut by a face
// is as wide there as inside). At most the grid's largest side.
double InscribedRadius(const std::vector<uint8_t>& region, const Dims& dims, int64_t index,
                       bool faces_are_outside = true);

// The generalized cylinders of `branches` as a Wavefront OBJ (one ring of `sides` vertices
// per centreline sample, conical segments between rings), coordinates scaled by `spacing`
// to millimetres.
std::string TreeMeshObj(const std::vector<TreeBranch>& branches, const std::array<double, 3>& spacing, int sides = 12);

}  // namespace voxcast::vessel

#endif  // VOXCAST_COMMON_VESSEL_TREE_H_
