// 3-D region growing (common/vessel/region_growing.h, thesis §5.1.1) on phantoms with exact
// answers: tubes as regions of known voxel counts, growth through a neck only while the
// neighbour differences allow it, small regions removed, connectivity, degenerate volumes.
#include "common/vessel/region_growing.h"

#include <cmath>
#include <set>

#include <gtest/gtest.h>

namespace voxcast::vessel {
namespace {

constexpr int kX = 64, kY = 48, kZ = 40;

bool InTube(int y0, int z0, double r, int x, int y, int z, int x_lo = 2, int x_hi = kX - 3) {
  return x >= x_lo && x <= x_hi && (y - y0) * (y - y0) + (z - z0) * (z - z0) <= r * r;
}

// Tubes A (y 12) and C (y 36) along x, value 300, in a background of 0, rescaled like CT
// (stored - 1024 = HU). A neck at x = 30..31 joins them through values 260, 220, 180, 220,
// 260 along y; a speck of 2x2x2 bright voxels lies apart.
Study Phantom(bool neck) {
  Study s = Study::Create({kX, kY, kZ, 1}, VoxelType::kI16).value();
  s.rescale_intercept = -1024;
  auto f = s.Frame<int16_t>(0);
  for (int z = 0; z < kZ; ++z)
    for (int y = 0; y < kY; ++y)
      for (int x = 0; x < kX; ++x) {
        double hu = 0;
        if (InTube(12, 20, 4, x, y, z) || InTube(36, 20, 4, x, y, z)) hu = 300;
        if (neck && x >= 30 && x <= 31 && z == 20 && y > 16 && y < 32) {
          static const double ramp[] = {260, 220, 180, 220, 260};
          hu = ramp[std::min(4, (y - 17) / 3)];
        }
        if (x >= 50 && x < 52 && y >= 2 && y < 4 && z >= 2 && z < 4) hu = 300;  // the speck
        f[s.Index(x, y, z)] = static_cast<int16_t>(hu + 1024);
      }
  return s;
}

RegionGrowOptions Options(double max_difference) {
  RegionGrowOptions o;
  o.seed_lo = 250;
  o.seed_hi = 400;
  o.allowed_lo = 100;
  o.allowed_hi = 400;
  o.max_difference = max_difference;
  o.min_voxels = 20;
  return o;
}

int64_t TubeVoxels(int y0) {
  int64_t n = 0;
  for (int z = 0; z < kZ; ++z)
    for (int y = 0; y < kY; ++y)
      for (int x = 0; x < kX; ++x) n += InTube(y0, 20, 4, x, y, z);
  return n;
}

TEST(RegionGrowing, SeparateTubesAreRegionsOfTheirExactSizeAndTheSpeckGoes) {
  const Study s = Phantom(/*neck=*/false);
  auto r = GrowRegions(s, 0, Options(60));
  ASSERT_TRUE(r.ok()) << r.status();
  ASSERT_EQ(r->regions.size(), 2u);
  EXPECT_EQ(r->removed, 1) << "the 8-voxel speck is under min_voxels";
  EXPECT_EQ(r->regions[0].voxels, TubeVoxels(12));
  EXPECT_EQ(r->regions[1].voxels, TubeVoxels(36));
  EXPECT_EQ(r->regions[0].seeds, r->regions[0].voxels);
  for (int64_t i = 0; i < static_cast<int64_t>(r->label.size()); ++i) {
    const int x = i % kX, y = (i / kX) % kY, z = i / (kX * kY);
    const uint32_t want = InTube(12, 20, 4, x, y, z) ? 1 : InTube(36, 20, 4, x, y, z) ? 2 : 0;
    ASSERT_EQ(r->label[i], want) << x << "," << y << "," << z;
  }
}

TEST(RegionGrowing, InsideABoxOnlyTheBoxTakesPartAndLabelsCoverIt) {
  const Study s = Phantom(/*neck=*/false);
  RegionGrowOptions o = Options(60);
  o.box = std::array<int64_t, 6>{10, 0, 0, 29, 24, 39};  // half of tube A's length, not C
  auto r = GrowRegions(s, 0, o);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->dims.x, 20);
  EXPECT_EQ(r->dims.y, 25);
  EXPECT_EQ(r->dims.z, 40);
  EXPECT_EQ(r->origin, (std::array<int64_t, 3>{10, 0, 0}));
  ASSERT_EQ(r->regions.size(), 1u);
  int64_t want = 0;
  for (int z = 0; z < kZ; ++z)
    for (int y = 0; y <= 24; ++y)
      for (int x = 10; x <= 29; ++x) want += InTube(12, 20, 4, x, y, z);
  EXPECT_EQ(r->regions[0].voxels, want);
  for (int64_t i = 0; i < static_cast<int64_t>(r->label.size()); ++i) {
    const int x = i % 20 + 10, y = (i / 20) % 25, z = i / (20 * 25);
    ASSERT_EQ(r->label[i], InTube(12, 20, 4, x, y, z) ? 1u : 0u) << x << "," << y << "," << z;
  }
  o.box = std::array<int64_t, 6>{10, 0, 0, 64, 24, 39};
  EXPECT_EQ(GrowRegions(s, 0, o).status().code(), absl::StatusCode::kInvalidArgument) << "outside the volume";
  o.box = std::array<int64_t, 6>{10, 5, 0, 9, 24, 39};
  EXPECT_EQ(GrowRegions(s, 0, o).status().code(), absl::StatusCode::kInvalidArgument) << "empty";
}

TEST(RegionGrowing, GrowthCrossesANeckOnlyWhileTheDifferencesAllowIt) {
  const Study s = Phantom(/*neck=*/true);
  // Steps of 40 along the neck: a maximum difference of 60 crosses it, 30 does not.
  auto joined = GrowRegions(s, 0, Options(60));
  ASSERT_TRUE(joined.ok());
  ASSERT_EQ(joined->regions.size(), 1u);
  EXPECT_GT(joined->regions[0].voxels, TubeVoxels(12) + TubeVoxels(36));
  EXPECT_LT(joined->regions[0].seeds, joined->regions[0].voxels) << "the neck's 220 and 180 are not seeds";
  auto apart = GrowRegions(s, 0, Options(30));
  ASSERT_TRUE(apart.ok());
  EXPECT_EQ(apart->regions.size(), 2u);
  // Without the allowed range reaching 180, even a large difference cannot cross.
  RegionGrowOptions narrow = Options(1000);
  narrow.allowed_lo = 200;
  auto blocked = GrowRegions(s, 0, narrow);
  ASSERT_TRUE(blocked.ok());
  EXPECT_EQ(blocked->regions.size(), 2u);
  // min_seeds: a region needs that many seeds.
  RegionGrowOptions seeds = Options(60);
  seeds.min_seeds = 100000;
  EXPECT_TRUE(GrowRegions(s, 0, seeds)->regions.empty());
}

TEST(RegionGrowing, ConnectivityAndDegenerateVolumes) {
  // A diagonal chain of seeds: one region with 26-neighbours, one per voxel with 6.
  Study chain = Study::Create({8, 8, 8, 1}, VoxelType::kU8).value();
  for (int k = 0; k < 8; ++k) chain.Frame<uint8_t>(0)[chain.Index(k, k, k)] = 200;
  RegionGrowOptions o;
  o.seed_lo = 100;
  o.seed_hi = 255;
  o.allowed_lo = 100;
  o.allowed_hi = 255;
  EXPECT_EQ(GrowRegions(chain, 0, o)->regions.size(), 1u);
  o.connectivity = 18;
  EXPECT_EQ(GrowRegions(chain, 0, o)->regions.size(), 8u);
  o.connectivity = 6;
  EXPECT_EQ(GrowRegions(chain, 0, o)->regions.size(), 8u);
  // Constant: everything one region, or nothing when it is not a seed.
  Study flat = Study::Create({5, 4, 3, 1}, VoxelType::kU8).value();
  for (uint8_t& v : flat.Frame<uint8_t>(0)) v = 150;
  o.connectivity = 26;
  auto all = GrowRegions(flat, 0, o);
  ASSERT_EQ(all->regions.size(), 1u);
  EXPECT_EQ(all->regions[0].voxels, 60);
  o.seed_lo = 200;
  EXPECT_TRUE(GrowRegions(flat, 0, o)->regions.empty());
  // One slice works like any volume.
  Study slice = Study::Create({6, 6, 1, 1}, VoxelType::kU8).value();
  slice.Frame<uint8_t>(0)[slice.Index(1, 1, 0)] = 220;
  slice.Frame<uint8_t>(0)[slice.Index(2, 2, 0)] = 220;
  o.seed_lo = 200;
  EXPECT_EQ(GrowRegions(slice, 0, o)->regions.size(), 1u);
  // Bad options.
  RegionGrowOptions bad = o;
  bad.seed_lo = 300;
  bad.seed_hi = 200;
  EXPECT_EQ(GrowRegions(flat, 0, bad).status().code(), absl::StatusCode::kInvalidArgument);
  bad = o;
  bad.connectivity = 8;
  EXPECT_EQ(GrowRegions(flat, 0, bad).status().code(), absl::StatusCode::kInvalidArgument);
  bad = o;
  bad.max_difference = -1;
  EXPECT_EQ(GrowRegions(flat, 0, bad).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(GrowRegions(flat, 1, o).status().code(), absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace voxcast::vessel
