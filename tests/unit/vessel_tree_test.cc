// Skeleton to tree (common/vessel/tree.h, thesis §5.1.3) on phantoms with known answers: a
// straight tube and a bifurcating tree of digital centrelines, their B-spline centrelines
// (distance to the true axes), radii by growing circles, the branch structure, the mesh.
#include "common/vessel/tree.h"

#include <algorithm>
#include <cmath>

#include <gtest/gtest.h>

namespace voxcast::vessel {
namespace {

struct Volume {
  Dims d;
  std::vector<uint8_t> skeleton, region;
  explicit Volume(Dims dims) : d(dims), skeleton(dims.x * dims.y * dims.z, 0), region(skeleton.size(), 0) {}
  int64_t Index(int64_t x, int64_t y, int64_t z) const { return (z * d.y + y) * d.x + x; }
  // A 26-connected digital segment a -> b into the skeleton, and a tube of radius r around it
  // into the region.
  void Segment(Point3 a, Point3 b, double r) {
    const int steps = static_cast<int>(std::max({std::abs(b[0] - a[0]), std::abs(b[1] - a[1]), std::abs(b[2] - a[2])}));
    for (int s = 0; s <= steps; ++s) {
      const double t = static_cast<double>(s) / steps;
      skeleton[Index(std::lround(a[0] + t * (b[0] - a[0])), std::lround(a[1] + t * (b[1] - a[1])),
                     std::lround(a[2] + t * (b[2] - a[2])))] = 1;
    }
    for (int64_t z = 0; z < d.z; ++z)
      for (int64_t y = 0; y < d.y; ++y)
        for (int64_t x = 0; x < d.x; ++x) {
          if (DistanceToSegment({double(x), double(y), double(z)}, a, b) <= r) region[Index(x, y, z)] = 1;
        }
  }
  static double DistanceToSegment(const Point3& p, const Point3& a, const Point3& b) {
    double ab[3], ap[3], l2 = 0, t = 0;
    for (int k = 0; k < 3; ++k) {
      ab[k] = b[k] - a[k];
      ap[k] = p[k] - a[k];
      l2 += ab[k] * ab[k];
      t += ab[k] * ap[k];
    }
    t = l2 > 0 ? std::clamp(t / l2, 0.0, 1.0) : 0;
    double d2 = 0;
    for (int k = 0; k < 3; ++k) d2 += (ap[k] - t * ab[k]) * (ap[k] - t * ab[k]);
    return std::sqrt(d2);
  }
};

double Median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

TEST(CubicBSpline, PassesTheEndsAndFollowsAStraightLine) {
  const std::vector<Point3> c = {{0, 0, 0}, {3, 0, 0}, {6, 0, 0}, {9, 0, 0}, {12, 0, 0}};
  const std::vector<Point3> s = CubicBSpline(c, 2.0);
  ASSERT_GE(s.size(), 24u);
  EXPECT_NEAR(s.front()[0], 0, 1e-12);
  EXPECT_NEAR(s.back()[0], 12, 1e-12);
  for (size_t i = 1; i < s.size(); ++i) {
    EXPECT_NEAR(s[i][1], 0, 1e-12);
    EXPECT_GT(s[i][0], s[i - 1][0]) << "monotone along the line";
  }
  EXPECT_EQ(CubicBSpline({{1, 2, 3}}, 1).size(), 1u);
  EXPECT_TRUE(CubicBSpline({}, 1).empty());
}

TEST(VesselTree, AStraightTubeIsOneBranchOnItsAxisWithItsRadius) {
  Volume v({64, 25, 25, 1});
  v.Segment({5, 12, 12}, {58, 12, 12}, 5);
  auto tree = BuildTree(v.skeleton, v.region, v.d, {0, 12, 12});
  ASSERT_TRUE(tree.ok()) << tree.status();
  ASSERT_EQ(tree->size(), 1u);
  const TreeBranch& b = (*tree)[0];
  EXPECT_EQ(b.parent, -1);
  EXPECT_NEAR(b.points.front()[0], 5, 1e-9) << "from the end nearest the hint";
  for (const Point3& p : b.points) EXPECT_LT(Volume::DistanceToSegment(p, {5, 12, 12}, {58, 12, 12}), 1e-9);
  std::vector<double> inner(b.radii.begin() + 2, b.radii.end() - 2);
  EXPECT_NEAR(Median(inner), 5, 0.75) << "within 15%";
}

TEST(VesselTree, ABifurcationGivesThreeBranchesOnTheirAxes) {
  Volume v({64, 64, 32, 1});
  const Point3 root = {4, 32, 16}, fork = {30, 32, 16}, up = {58, 8, 16}, down = {58, 56, 16};
  v.Segment(root, fork, 3);
  v.Segment(fork, up, 3);
  v.Segment(fork, down, 3);
  auto tree = BuildTree(v.skeleton, v.region, v.d, root);
  ASSERT_TRUE(tree.ok()) << tree.status();
  ASSERT_EQ(tree->size(), 3u) << "branch count exact";
  EXPECT_EQ((*tree)[0].parent, -1);
  EXPECT_EQ((*tree)[1].parent, 0);
  EXPECT_EQ((*tree)[2].parent, 0);
  const int64_t fork_voxel = v.Index(30, 32, 16);
  EXPECT_EQ((*tree)[0].voxels.back(), fork_voxel);
  EXPECT_EQ((*tree)[1].voxels.front(), fork_voxel) << "children start at the bifurcation";
  EXPECT_EQ((*tree)[2].voxels.front(), fork_voxel);
  const Point3 axes[3][2] = {{root, fork}, {fork, up}, {fork, down}};
  for (int k = 0; k < 3; ++k) {
    const TreeBranch& b = (*tree)[k];
    // The child's axis: whichever arm its end lies on.
    int arm = k;
    if (k > 0) arm = b.points.back()[1] < 32 ? 1 : 2;
    double mean = 0;
    for (const Point3& p : b.points) mean += Volume::DistanceToSegment(p, axes[arm][0], axes[arm][1]);
    mean /= b.points.size();
    EXPECT_LE(mean, 1.0) << "branch " << k << ": mean centreline distance";
    std::vector<double> inner(b.radii.begin() + b.radii.size() / 4, b.radii.end() - b.radii.size() / 4);
    EXPECT_NEAR(Median(inner), 3, 0.45) << "branch " << k << ": radius within 15%";
  }
  // The mesh: one ring per sample, two triangles per side between rings.
  const std::string obj = TreeMeshObj(*tree, {0.5, 0.5, 1.0}, 12);
  size_t samples = 0, segments = 0;
  for (const TreeBranch& b : *tree) {
    samples += b.points.size();
    segments += b.points.size() - 1;
  }
  size_t vertices = 0, faces = 0;
  for (size_t p = obj.find("\nv "); p != std::string::npos; p = obj.find("\nv ", p + 1)) ++vertices;
  EXPECT_EQ(vertices, samples * 12);
  for (size_t p = obj.find("\nf "); p != std::string::npos; p = obj.find("\nf ", p + 1)) ++faces;
  EXPECT_EQ(faces, segments * 24);
}

TEST(VesselTree, MalformedSkeletonsAreRefused) {
  Volume v({16, 16, 16, 1});
  EXPECT_FALSE(BuildTree(v.skeleton, v.region, v.d, {0, 0, 0}).ok()) << "empty";
  v.Segment({1, 1, 1}, {5, 1, 1}, 1);
  v.Segment({10, 10, 10}, {14, 10, 10}, 1);
  auto two = BuildTree(v.skeleton, v.region, v.d, {0, 0, 0});
  EXPECT_EQ(two.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(two.status().message().find("26-connected"), absl::string_view::npos) << two.status();
  EXPECT_FALSE(BuildTree({1, 0}, v.region, v.d, {0, 0, 0}).ok()) << "wrong size";
  Volume one({16, 16, 16, 1});
  one.Segment({1, 1, 1}, {5, 1, 1}, 1);
  const double nan = std::nan("");
  EXPECT_EQ(BuildTree(one.skeleton, one.region, one.d, {nan, 0, 0}).status().code(), absl::StatusCode::kInvalidArgument)
      << "a root hint that is not a point";
  EXPECT_TRUE(BuildTree(one.skeleton, one.region, one.d, {1e300, -1e300, 0}).ok()) << "far away is still a direction";
}

}  // namespace
}  // namespace voxcast::vessel
