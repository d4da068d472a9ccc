// Vascular reconstruction end to end (thesis §5.1) on seeded tube-tree phantoms with known
// answers: CT-like volumes of tapering tubes that bifurcate, blurred at their walls and with
// noise, through region growing, Palágyi-Kuba thinning, the unit-width post-processing and
// the skeleton-to-tree step. Checked: the branch count exactly, the mean distance of the
// B-spline centrelines to the true axes (<= 1 voxel), the radius error (<= 15%), a skeleton
// one voxel wide with the region's topology.
#include <algorithm>
#include <bit>
#include <cmath>
#include <random>

#include <gtest/gtest.h>

#include "common/vessel/model.h"
#include "common/vessel/region_growing.h"
#include "common/vessel/thinning.h"
#include "common/vessel/tree.h"

namespace voxcast::vessel {
namespace {

struct Axis {
  Point3 a, b;
  double ra, rb;  // radius at a and at b
};

// Distance from p to the axis segment, the parameter of the nearest point, and the true
// radius there.
double AxisDistance(const Axis& s, const Point3& p, double* t_out = nullptr, double* r_out = nullptr) {
  double ab[3], ap[3], l2 = 0, t = 0;
  for (int k = 0; k < 3; ++k) {
    ab[k] = s.b[k] - s.a[k];
    ap[k] = p[k] - s.a[k];
    l2 += ab[k] * ab[k];
    t += ab[k] * ap[k];
  }
  t = std::clamp(t / l2, 0.0, 1.0);
  double d2 = 0;
  for (int k = 0; k < 3; ++k) d2 += (ap[k] - t * ab[k]) * (ap[k] - t * ab[k]);
  if (t_out) *t_out = t;
  if (r_out) *r_out = s.ra + t * (s.rb - s.ra);
  return std::sqrt(d2);
}

struct Phantom {
  Dims dims;
  std::vector<Axis> axes;
  std::vector<Point3> forks;
  Study study;
};

// A tree of 5 branches: a root that forks into two, one of which forks again. Tubes of 350 HU
// in 0 HU, walls blurred (a logistic edge of width ~0.6 voxel), Gaussian noise of sigma 15 HU.
Phantom TubeTree(uint32_t seed, double scale) {
  Phantom p;
  p.dims = {96, 96, 64, 1};
  const Point3 root = {6, 48, 32}, fork = {40, 48, 32}, a_end = {86, 14, 42}, b_end = {80, 84, 22};
  const Point3 mid = {63, 31, 37}, sub_end = {80, 50, 56};
  p.axes = {{root, fork, 5 * scale, 4.6 * scale}, {fork, mid, 3.8 * scale, 3.4 * scale},
            {mid, a_end, 3.2 * scale, 2.6 * scale}, {mid, sub_end, 2.8 * scale, 2.4 * scale},
            {fork, b_end, 4.0 * scale, 3.0 * scale}};
  p.forks = {fork, mid};
  p.study = Study::Create(p.dims, VoxelType::kI16).value();
  p.study.rescale_intercept = -1024;
  std::mt19937 rng(seed);
  std::normal_distribution<double> noise(0, 15);
  auto f = p.study.Frame<int16_t>(0);
  for (int64_t z = 0; z < p.dims.z; ++z)
    for (int64_t y = 0; y < p.dims.y; ++y)
      for (int64_t x = 0; x < p.dims.x; ++x) {
        double inside = 0;
        for (const Axis& s : p.axes) {
          double r;
          const double dist = AxisDistance(s, {double(x), double(y), double(z)}, nullptr, &r);
          inside = std::max(inside, 1 / (1 + std::exp((dist - r) / 0.35)));
        }
        f[p.study.Index(x, y, z)] = static_cast<int16_t>(std::lround(350 * inside + noise(rng) + 1024));
      }
  return p;
}

struct Extraction {
  std::vector<uint8_t> region, skeleton;
  std::vector<TreeBranch> tree;
};

Extraction Extract(const Phantom& p) {
  Extraction e;
  RegionGrowOptions o;
  o.seed_lo = 250;
  o.seed_hi = 2000;
  o.allowed_lo = 175;
  o.allowed_hi = 2000;
  o.max_difference = 200;
  o.min_voxels = 200;
  auto regions = GrowRegions(p.study, 0, o);
  EXPECT_TRUE(regions.ok()) << regions.status();
  if (!regions.ok()) return e;
  EXPECT_EQ(regions->regions.size(), 1u) << "one vessel tree";
  e.region.resize(regions->label.size());
  for (size_t i = 0; i < e.region.size(); ++i) e.region[i] = regions->label[i] != 0;
  auto skeleton = Skeletonize(e.region, p.dims);
  EXPECT_TRUE(skeleton.ok()) << skeleton.status();
  if (!skeleton.ok()) return e;
  e.skeleton = *skeleton;
  auto tree = BuildTree(e.skeleton, e.region, p.dims, p.axes[0].a);
  EXPECT_TRUE(tree.ok()) << tree.status();
  if (tree.ok()) e.tree = *tree;
  return e;
}

void Validate(const Phantom& p, const Extraction& e) {
  EXPECT_EQ(e.tree.size(), p.axes.size()) << "branch count exact";
  // Topology: the skeleton is one piece without cavities or loops, like the region.
  const Topology region_topology = ComputeTopology(e.region, p.dims);
  EXPECT_EQ(region_topology, (Topology{1, 1, 1}));
  EXPECT_EQ(ComputeTopology(e.skeleton, p.dims), region_topology);
  // One voxel wide: every voxel is an end or needed for the topology.
  int64_t voxels = 0;
  for (int64_t i = 0; i < static_cast<int64_t>(e.skeleton.size()); ++i) {
    if (!e.skeleton[i]) continue;
    ++voxels;
    const int64_t x = i % p.dims.x, y = (i / p.dims.x) % p.dims.y, z = i / (p.dims.x * p.dims.y);
    const uint32_t nb = Neighbourhood(e.skeleton, p.dims, x, y, z);
    if (std::popcount(nb) - 1 > 1) EXPECT_FALSE(IsSimple(nb)) << "redundant voxel " << x << " " << y << " " << z;
  }
  // Centrelines: the mean distance of all samples to the nearest true axis.
  double sum = 0, rel_sum = 0;
  int64_t samples = 0, radius_samples = 0;
  for (const TreeBranch& b : e.tree) {
    for (size_t i = 0; i < b.points.size(); ++i) {
      double best = 1e9, t = 0, r = 0;
      for (const Axis& s : p.axes) {
        double ts, rs;
        const double dd = AxisDistance(s, b.points[i], &ts, &rs);
        if (dd < best) {
          best = dd;
          t = ts;
          r = rs;
        }
      }
      sum += best;
      ++samples;
      // Radii away from forks and ends, where a cross-section cuts one tube only.
      bool clear = true;
      for (const Point3& f : p.forks) {
        const double df = std::hypot(b.points[i][0] - f[0], b.points[i][1] - f[1], b.points[i][2] - f[2]);
        clear &= df > 2.5 * r;
      }
      clear &= t > 0.05 && t < 0.95;
      if (clear) {
        rel_sum += std::abs(b.radii[i] - r) / r;
        ++radius_samples;
      }
    }
  }
  ASSERT_GT(samples, 100);
  ASSERT_GT(radius_samples, 50);
  EXPECT_LE(sum / samples, 1.0) << "mean centreline distance (voxels)";
  EXPECT_LE(rel_sum / radius_samples, 0.15) << "mean relative radius error";
  ::testing::Test::RecordProperty("centreline_mean_distance", std::to_string(sum / samples));
  ::testing::Test::RecordProperty("radius_mean_relative_error", std::to_string(rel_sum / radius_samples));
  ::testing::Test::RecordProperty("skeleton_voxels", std::to_string(voxels));
}

TEST(VesselPipeline, TubeTreePhantomsAreReconstructed) {
  for (uint32_t seed : {1u, 2u, 3u}) {
    SCOPED_TRACE(::testing::Message() << "seed " << seed);
    const Phantom p = TubeTree(seed, 1.0);
    const Extraction e = Extract(p);
    Validate(p, e);
  }
}

TEST(VesselPipeline, ThinTubesAreReconstructed) {
  // Radii of 1.6-3.2 voxels: the skeleton is close to the grid's resolution.
  const Phantom p = TubeTree(9, 0.65);
  const Extraction e = Extract(p);
  Validate(p, e);
}

TEST(VesselPipeline, ABlobIsRefusedAndTheModelFollowsTheRegionsBox) {
  Study s = Study::Create({40, 40, 40, 1}, VoxelType::kI16).value();
  auto f = s.Frame<int16_t>(0);
  for (int64_t z = 0; z < 40; ++z)
    for (int64_t y = 0; y < 40; ++y)
      for (int64_t x = 0; x < 40; ++x) {
        const bool ball = (x - 20) * (x - 20) + (y - 20) * (y - 20) + (z - 20) * (z - 20) <= 36;
        f[s.Index(x, y, z)] = ball ? 500 : 0;
      }
  VesselModelOptions o;
  o.grow.seed_lo = 400;
  o.grow.seed_hi = 600;
  o.grow.allowed_lo = 400;
  o.grow.allowed_hi = 600;
  o.grow.max_difference = 200;
  auto m = ModelVessels(s, 0, o);
  EXPECT_EQ(m.status().code(), absl::StatusCode::kInvalidArgument) << m.status();
  EXPECT_NE(m.status().message().find("blob"), absl::string_view::npos) << m.status();
  // A tube: modelled on its bounding box, the tree back in the study's coordinates.
  for (int64_t z = 0; z < 40; ++z)
    for (int64_t y = 0; y < 40; ++y)
      for (int64_t x = 0; x < 40; ++x) {
        const bool tube = x >= 5 && x <= 34 && (y - 30) * (y - 30) + (z - 9) * (z - 9) <= 9;
        f[s.Index(x, y, z)] = tube ? 500 : 0;
      }
  m = ModelVessels(s, 0, o);
  ASSERT_TRUE(m.ok()) << m.status();
  ASSERT_EQ(m->branches.size(), 1u);
  for (const Point3& p : m->branches[0].points) {
    EXPECT_NEAR(p[1], 30, 1.0);
    EXPECT_NEAR(p[2], 9, 1.0);
  }
  EXPECT_EQ(m->box_dims.x, 30 + 2 * 2) << "the tube's extent and a margin of 2 (closing + 1)";
  o.grow.seed_lo = 900;
  o.grow.seed_hi = 1000;
  EXPECT_EQ(ModelVessels(s, 0, o).status().code(), absl::StatusCode::kNotFound) << "no seeds";
}

TEST(VesselPipeline, DegenerateVolumesGiveAnErrorOrATreeNeverACrash) {
  VesselModelOptions o;
  o.grow.seed_lo = o.grow.allowed_lo = -2000;
  o.grow.seed_hi = o.grow.allowed_hi = 70000;
  o.grow.max_difference = 1e9;
  // A constant volume: one region, the whole grid, thins to a curve or a point.
  for (Dims d : {Dims{17, 13, 9, 1}, Dims{1, 1, 1, 1}, Dims{30, 20, 1, 1}, Dims{40, 1, 1, 1}}) {
    Study s = Study::Create(d, VoxelType::kU16).value();
    for (uint16_t& v : s.Frame<uint16_t>(0)) v = 65535;  // the full 16-bit range's top
    auto m = ModelVessels(s, 0, o);
    if (m.ok()) {
      ASSERT_FALSE(m->branches.empty());
      for (const TreeBranch& b : m->branches) {
        EXPECT_EQ(b.points.size(), b.radii.size());
        for (const Point3& p : b.points) {
          for (int a = 0; a < 3; ++a) EXPECT_TRUE(std::isfinite(p[a]));
        }
      }
    } else {
      EXPECT_EQ(m.status().code(), absl::StatusCode::kInvalidArgument) << d.x << "x" << d.y << "x" << d.z << ": " << m.status();
    }
  }
  // A line of one voxel's width along x: one branch along it.
  Study line = Study::Create({40, 1, 1, 1}, VoxelType::kI16).value();
  for (int16_t& v : line.Frame<int16_t>(0)) v = 100;
  auto m = ModelVessels(line, 0, o);
  ASSERT_TRUE(m.ok()) << m.status();
  ASSERT_EQ(m->branches.size(), 1u);
  EXPECT_NEAR(m->branches[0].points.front()[0] + m->branches[0].points.back()[0], 39, 1e-9) << "end to end";
  EXPECT_FALSE(ModelVessels(line, 1, o).ok()) << "a frame outside the study";
}

}  // namespace
}  // namespace voxcast::vessel
