// 3-D thinning (common/vessel/thinning.h, thesis §5.1.2): the Palágyi-Kuba templates (they
// delete only simple points, the 12 directions are one set carried by the cube's symmetries),
// topology preserved on shapes with known Betti numbers (solid box, ring, hollow ball, seeded
// random blobs), curves one voxel wide after the post-processing, degenerate inputs.
#include "common/vessel/thinning.h"

#include <array>
#include <bit>
#include <cmath>
#include <random>

#include <gtest/gtest.h>

namespace voxcast::vessel {
namespace {

constexpr uint32_t B(int dx, int dy, int dz) { return 1u << ((dz + 1) * 9 + (dy + 1) * 3 + (dx + 1)); }
constexpr uint32_t kCentre = 1u << 13;

struct Grid {
  Dims d;
  std::vector<uint8_t> v;
  explicit Grid(Dims dims) : d(dims), v(dims.x * dims.y * dims.z, 0) {}
  uint8_t& at(int64_t x, int64_t y, int64_t z) { return v[(z * d.y + y) * d.x + x]; }
  template <typename F>
  void Fill(F inside) {
    for (int64_t z = 0; z < d.z; ++z)
      for (int64_t y = 0; y < d.y; ++y)
        for (int64_t x = 0; x < d.x; ++x) at(x, y, z) = inside(double(x), double(y), double(z)) ? 1 : 0;
  }
  int64_t Count() const {
    int64_t n = 0;
    for (uint8_t b : v) n += b != 0;
    return n;
  }
};

int Degree(const Grid& g, int64_t i) {
  const int64_t x = i % g.d.x, y = (i / g.d.x) % g.d.y, z = i / (g.d.x * g.d.y);
  return std::popcount(Neighbourhood(g.v, g.d, x, y, z) & ~kCentre);
}

// Every skeleton voxel is an end point or needed for the topology: none can go.
void ExpectOneVoxelWide(const Grid& g) {
  for (int64_t i = 0; i < static_cast<int64_t>(g.v.size()); ++i) {
    if (!g.v[i]) continue;
    const int64_t x = i % g.d.x, y = (i / g.d.x) % g.d.y, z = i / (g.d.x * g.d.y);
    const uint32_t nb = Neighbourhood(g.v, g.d, x, y, z);
    if (Degree(g, i) <= 1) continue;
    EXPECT_FALSE(IsSimple(nb)) << "voxel (" << x << ", " << y << ", " << z << ") is redundant: degree " << Degree(g, i);
  }
}

TEST(Thinning, SimplePointsOfKnownNeighbourhoods) {
  EXPECT_FALSE(IsSimple(kCentre)) << "an isolated voxel";
  EXPECT_TRUE(IsSimple(kCentre | B(1, 0, 0))) << "the end of a line";
  EXPECT_FALSE(IsSimple(kCentre | B(1, 0, 0) | B(-1, 0, 0))) << "inside a line";
  EXPECT_TRUE(IsSimple(kCentre | B(1, 0, 0) | B(1, 1, 0) | B(0, 1, 0))) << "a corner of a square";
  EXPECT_FALSE(IsSimple((1u << 27) - 1)) << "an interior voxel";
  uint32_t half = 0;  // the lower half-space: a voxel on a flat face
  for (int dz = -1; dz <= 0; ++dz)
    for (int dy = -1; dy <= 1; ++dy)
      for (int dx = -1; dx <= 1; ++dx) half |= B(dx, dy, dz);
  EXPECT_TRUE(IsSimple(half));
  uint32_t plate = 0;  // the middle of a one-voxel plate: deleting it would make a hole
  for (int dy = -1; dy <= 1; ++dy)
    for (int dx = -1; dx <= 1; ++dx) plate |= B(dx, dy, 0);
  EXPECT_FALSE(IsSimple(plate));
  EXPECT_TRUE(IsSimple(((1u << 27) - 1) & ~B(0, 0, 1))) << "a dent in a solid";
  EXPECT_FALSE(IsSimple(((1u << 27) - 1) & ~B(0, 0, 1) & ~B(0, 0, -1))) << "a pierced solid: a tunnel would open";
}

TEST(Thinning, EveryTemplateKeepsTheCentreAndNeedsItsDirectionWhite) {
  for (int k = 0; k < 12; ++k) {
    const auto& dir = ThinningDirections()[k];
    const auto& ts = DirectionTemplates(k);
    ASSERT_EQ(ts.size(), 14u);
    for (size_t j = 0; j < ts.size(); ++j) {
      EXPECT_TRUE(ts[j].black & kCentre) << "direction " << k << " T" << j + 1;
      EXPECT_TRUE(ts[j].white & B(dir[0], dir[1], dir[2])) << "direction " << k << " T" << j + 1;
      EXPECT_EQ(ts[j].black & ts[j].white, 0u);
    }
  }
}

// Every neighbourhood that a template matches has a simple centre, and no end point or
// isolated voxel matches: checked on random neighbourhoods made to match each template.
TEST(Thinning, TemplatesDeleteOnlySimpleNonEndPoints) {
  std::mt19937 rng(7);
  int64_t matched = 0;
  for (int k = 0; k < 12; ++k) {
    for (const ThinningTemplate& t : DirectionTemplates(k)) {
      for (int trial = 0; trial < 3000; ++trial) {
        uint32_t n = (rng() & ((1u << 27) - 1));
        n = (n | t.black) & ~t.white;
        if (!t.Matches(n)) continue;
        ++matched;
        ASSERT_TRUE(IsSimple(n)) << "direction " << k << " neighbourhood " << n;
        ASSERT_GT(std::popcount(n & ~kCentre), 1) << "an end point matched";
      }
    }
  }
  EXPECT_GT(matched, 12 * 14 * 300) << "enough matching neighbourhoods tried";
}

// The symmetries of the cube that fix the US direction, x -> -x and (y, z) -> (-z, -y),
// carry the US template set onto itself (so carrying it to another direction does not
// depend on which symmetry is used): every neighbourhood matches as its image does.
TEST(Thinning, TheUpSouthSetIsCarriedOntoItselfByTheSymmetriesFixingUs) {
  auto map = [](uint32_t m, auto f) {
    uint32_t out = 0;
    for (int p = 0; p < 27; ++p) {
      if (m >> p & 1) {
        const auto [x, y, z] = f(p % 3 - 1, (p / 3) % 3 - 1, p / 9 - 1);
        out |= B(x, y, z);
      }
    }
    return out;
  };
  auto mirror_x = [](int x, int y, int z) { return std::array<int, 3>{-x, y, z}; };
  auto swap_us = [](int x, int y, int z) { return std::array<int, 3>{x, -z, -y}; };
  const auto& us = DirectionTemplates(0);
  auto matches = [&](uint32_t n) {
    for (const ThinningTemplate& t : us) {
      if (t.Matches(n)) return true;
    }
    return false;
  };
  std::mt19937 rng(11);
  int64_t matched = 0;
  for (int trial = 0; trial < 200000; ++trial) {
    uint32_t n = (rng() & ((1u << 27) - 1)) | kCentre;
    n &= ~B(0, -1, 1);  // a US border point, else nothing matches
    const bool m = matches(n);
    matched += m;
    ASSERT_EQ(m, matches(map(n, mirror_x))) << n;
    ASSERT_EQ(m, matches(map(n, swap_us))) << n;
  }
  EXPECT_GT(matched, 100) << "the check saw matching neighbourhoods";
}

void ExpectThinningKeepsTopology(Grid g, const char* what) {
  const Topology before = ComputeTopology(g.v, g.d);
  const int64_t voxels = g.Count();
  auto stats = ThinPalagyiKuba(g.v, g.d);
  ASSERT_TRUE(stats.ok()) << stats.status();
  EXPECT_EQ(ComputeTopology(g.v, g.d), before) << what << ": thinning";
  EXPECT_LT(g.Count(), voxels) << what;
  ThinningStats st;
  ASSERT_TRUE(MakeUnitWidth(g.v, g.d, &st).ok());
  EXPECT_EQ(ComputeTopology(g.v, g.d), before) << what << ": post-processing";
}

TEST(Thinning, TopologyOfKnownShapesIsKept) {
  Grid box({20, 14, 10, 1});
  box.Fill([](double x, double y, double z) { return x >= 2 && x < 18 && y >= 3 && y < 11 && z >= 2 && z < 8; });
  EXPECT_EQ(ComputeTopology(box.v, box.d), (Topology{1, 1, 1}));
  ExpectThinningKeepsTopology(box, "box");

  Grid ring({32, 32, 12, 1});  // a solid torus: one tunnel, Euler characteristic 0
  ring.Fill([](double x, double y, double z) {
    const double r = std::hypot(x - 15.5, y - 15.5) - 10;
    return r * r + (z - 5.5) * (z - 5.5) <= 9;
  });
  EXPECT_EQ(ComputeTopology(ring.v, ring.d), (Topology{1, 1, 0}));
  ExpectThinningKeepsTopology(ring, "ring");

  Grid shell({20, 20, 20, 1});  // a hollow ball: a cavity, Euler characteristic 2
  shell.Fill([](double x, double y, double z) {
    const double r = std::sqrt((x - 9.5) * (x - 9.5) + (y - 9.5) * (y - 9.5) + (z - 9.5) * (z - 9.5));
    return r >= 4 && r <= 8;
  });
  EXPECT_EQ(ComputeTopology(shell.v, shell.d), (Topology{1, 2, 2}));
  ExpectThinningKeepsTopology(shell, "shell");
}

TEST(Thinning, TopologyOfSeededRandomBlobsIsKept) {
  for (uint32_t seed = 1; seed <= 6; ++seed) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<double> u(0, 1);
    Grid g({24, 24, 24, 1});
    struct Ball { double x, y, z, r; };
    std::vector<Ball> balls;
    for (int k = 0; k < 10; ++k) balls.push_back({3 + 18 * u(rng), 3 + 18 * u(rng), 3 + 18 * u(rng), 1.5 + 3 * u(rng)});
    g.Fill([&](double x, double y, double z) {
      for (const Ball& b : balls) {
        if ((x - b.x) * (x - b.x) + (y - b.y) * (y - b.y) + (z - b.z) * (z - b.z) <= b.r * b.r) return true;
      }
      return false;
    });
    // Random holes: tunnels and cavities of many kinds.
    for (int k = 0; k < 60; ++k) g.at(rng() % 24, rng() % 24, rng() % 24) = 0;
    SCOPED_TRACE(::testing::Message() << "seed " << seed);
    ExpectThinningKeepsTopology(g, "blobs");
  }
}

TEST(Thinning, ATubeThinsToItsAxisOneVoxelWide) {
  Grid g({40, 17, 17, 1});
  g.Fill([](double x, double y, double z) { return x >= 3 && x <= 36 && std::hypot(y - 8, z - 8) <= 4.5; });
  auto s = Skeletonize(g.v, g.d);
  ASSERT_TRUE(s.ok()) << s.status();
  Grid k = g;
  k.v = *s;
  EXPECT_EQ(ComputeTopology(k.v, k.d), (Topology{1, 1, 1}));
  ExpectOneVoxelWide(k);
  int64_t ends = 0;
  for (int64_t i = 0; i < static_cast<int64_t>(k.v.size()); ++i) {
    if (!k.v[i]) continue;
    const int64_t y = (i / k.d.x) % k.d.y, z = i / (k.d.x * k.d.y);
    EXPECT_LE(std::hypot(y - 8.0, z - 8.0), 1.0) << "on the axis";
    ends += Degree(k, i) == 1;
  }
  EXPECT_EQ(ends, 2) << "a curve from end to end";
  EXPECT_GE(k.Count(), 26) << "end points kept: the curve spans most of the tube";
}

TEST(Thinning, PostProcessingMakesACrowdedJunctionOneVoxelWide) {
  // Three unit-width arms meeting in a 2x2x2 block: the block is a crowded region.
  Grid g({21, 21, 21, 1});
  for (int x = 2; x <= 9; ++x) g.at(x, 10, 10) = 1;
  for (int y = 11; y <= 18; ++y) g.at(11, y, 10) = 1;
  for (int z = 11; z <= 18; ++z) g.at(11, 10, z) = 1;
  for (int dz = 0; dz < 2; ++dz)
    for (int dy = 0; dy < 2; ++dy)
      for (int dx = 0; dx < 2; ++dx) g.at(10 + dx, 10 + dy, 10 + dz) = 1;
  const Topology before = ComputeTopology(g.v, g.d);
  ThinningStats st;
  ASSERT_TRUE(MakeUnitWidth(g.v, g.d, &st).ok());
  EXPECT_GE(st.crowded_regions, 1);
  EXPECT_GE(st.crowded_removed + st.redundant_removed, 4);
  EXPECT_EQ(ComputeTopology(g.v, g.d), before);
  ExpectOneVoxelWide(g);
  int ends = 0, junctions = 0;
  for (int64_t i = 0; i < static_cast<int64_t>(g.v.size()); ++i) {
    if (!g.v[i]) continue;
    ends += Degree(g, i) == 1;
    junctions += Degree(g, i) >= 3;
  }
  EXPECT_EQ(ends, 3) << "arms kept";
  EXPECT_EQ(junctions, 1) << "one junction voxel";
}

TEST(Thinning, DegenerateInputs) {
  Grid empty({5, 5, 5, 1});
  auto s = ThinPalagyiKuba(empty.v, empty.d);
  ASSERT_TRUE(s.ok());
  EXPECT_EQ(empty.Count(), 0);
  Grid one({1, 1, 1, 1});
  one.v[0] = 1;
  ASSERT_TRUE(Skeletonize(one.v, one.d).ok());
  EXPECT_EQ((*Skeletonize(one.v, one.d))[0], 1) << "a single voxel stays";
  Grid slab({12, 12, 1, 1});  // one slice: a square thins to a point or a curve, never empty
  slab.Fill([](double x, double y, double) { return x >= 2 && x < 10 && y >= 2 && y < 10; });
  auto k = Skeletonize(slab.v, slab.d);
  ASSERT_TRUE(k.ok());
  Grid t = slab;
  t.v = *k;
  EXPECT_GE(t.Count(), 1);
  EXPECT_EQ(ComputeTopology(t.v, t.d), (Topology{1, 1, 1}));
  std::vector<uint8_t> wrong(7, 1);
  EXPECT_EQ(ThinPalagyiKuba(wrong, {2, 2, 2, 1}).status().code(), absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace voxcast::vessel
