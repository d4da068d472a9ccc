// ESW codec (thesis ch. 3): cube arithmetic against known answers.
#include "common/codec/esw/cube.h"

#include <numeric>
#include <random>

#include <gtest/gtest.h>

namespace voxcast::esw {
namespace {

Cube RandomCube(uint32_t seed, float lo, float hi) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(lo, hi);
  Cube c;
  for (float& v : c) v = std::round(u(rng));
  return c;
}

TEST(MeanPyramid, ReconstructInvertsDecompose) {
  for (uint32_t seed = 0; seed < 50; ++seed) {
    const Cube c = RandomCube(seed, -1024, 3071);
    const Cube r = Reconstruct(Decompose(c));
    for (int i = 0; i < kCubeVoxels; ++i) ASSERT_NEAR(r[i], c[i], 1e-3) << seed << " " << i;
  }
}

TEST(MeanPyramid, OctantConstantCubeHasNoLevel1Residual) {
  // Octant o holds 100 * o: level 1 is zero, level 2 is 100 * o - 350, the mean 350.
  Cube c;
  for (int i = 0; i < kCubeVoxels; ++i) c[i] = 100.0f * OctantOf(i);
  const MeanPyramid p = Decompose(c);
  EXPECT_FLOAT_EQ(p.mean, 350.0f);
  for (int o = 0; o < kLevel2Size; ++o) EXPECT_FLOAT_EQ(p.level2[o], 100.0f * o - 350.0f);
  for (float v : p.level1) EXPECT_FLOAT_EQ(v, 0.0f);
}

TEST(MeanPyramid, ResidualsSumToZeroAtEachLevel) {
  const MeanPyramid p = Decompose(RandomCube(7, 0, 4095));
  EXPECT_NEAR(std::accumulate(p.level2.begin(), p.level2.end(), 0.0), 0.0, 1e-2);
  std::array<double, kLevel2Size> per_octant{};
  for (int i = 0; i < kCubeVoxels; ++i) per_octant[OctantOf(i)] += p.level1[i];
  for (double s : per_octant) EXPECT_NEAR(s, 0.0, 1e-2);
}

TEST(CubeStatistics, VarianceOfConstantAndOfTwoLevelCube) {
  Cube c;
  c.fill(-1000);
  EXPECT_EQ(Variance(c), 0.0);
  for (int i = 0; i < kCubeVoxels; ++i) c[i] = i % 2 ? 10.0f : -10.0f;  // +-10: variance 100
  EXPECT_DOUBLE_EQ(Variance(c), 100.0);
}

TEST(BlockDistortion, VorAndMseRankCandidatesAsEquation31Predicts) {
  const Cube p = RandomCube(11, 0, 2000);
  Cube offset = p, noisy = p;
  for (int i = 0; i < kCubeVoxels; ++i) {
    offset[i] = p[i] - 50;                     // residual constant 50: MSE 2500, VOR 0
    noisy[i] = p[i] + (i % 2 ? 10.0f : -10.0f);  // residual +-10: MSE 100, VOR 100
  }
  EXPECT_DOUBLE_EQ(Mse(p, offset), 2500.0);
  EXPECT_NEAR(Vor(p, offset), 0.0, 1e-9);
  EXPECT_DOUBLE_EQ(ResidualMean(p, offset), 50.0);
  EXPECT_DOUBLE_EQ(Mse(p, noisy), 100.0);
  EXPECT_NEAR(Vor(p, noisy), 100.0, 1e-9);
  // MSE prefers the noisy candidate; VOR the offset one, whose residual the mean pyramid
  // carries in a single value.
  EXPECT_LT(Mse(p, noisy), Mse(p, offset));
  EXPECT_LT(Vor(p, offset), Vor(p, noisy));
}

TEST(CubeGrid, ExtractAndStoreRoundTripOnSizesNotMultiplesOfFour) {
  const Dims d{5, 7, 3, 2};
  auto s = Study::Create(d, VoxelType::kI16);
  ASSERT_TRUE(s.ok());
  for (int64_t t = 0; t < 2; ++t) {
    auto f = s->Frame<int16_t>(t);
    for (size_t i = 0; i < f.size(); ++i) f[i] = static_cast<int16_t>(static_cast<int>(i) * 37 - 2000 + 5 * t);
  }
  const CubeGrid grid(d);
  EXPECT_EQ(grid.nx, 2);
  EXPECT_EQ(grid.ny, 2);
  EXPECT_EQ(grid.nz, 1);
  auto out = Study::Create(d, VoxelType::kI16);
  ASSERT_TRUE(out.ok());
  for (int64_t t = 0; t < 2; ++t)
    for (int64_t cz = 0; cz < grid.nz; ++cz)
      for (int64_t cy = 0; cy < grid.ny; ++cy)
        for (int64_t cx = 0; cx < grid.nx; ++cx) StoreCube(ExtractCube(*s, t, cx, cy, cz), cx, cy, cz, t, *out);
  for (int64_t t = 0; t < 2; ++t) {
    auto a = s->Frame<int16_t>(t), b = out->Frame<int16_t>(t);
    EXPECT_TRUE(std::equal(a.begin(), a.end(), b.begin())) << t;
  }
  // Padding repeats the edge: the last cube along x holds voxel x = 4 in columns 0..3.
  const Cube edge = ExtractCube(*s, 0, 1, 0, 0);
  for (int i = 0; i < kCubeEdge; ++i) EXPECT_EQ(edge[i], s->StoredValue(4, 0, 0, 0));
}

TEST(CubeGrid, ConstantEdgePaddingAddsNoVariance) {
  auto s = Study::Create({6, 6, 6, 1}, VoxelType::kU16);
  ASSERT_TRUE(s.ok());
  for (auto& v : s->Frame<uint16_t>(0)) v = 4095;
  EXPECT_EQ(Variance(ExtractCube(*s, 0, 1, 1, 1)), 0.0);
}

TEST(CubeGrid, StoreClampsToTheVoxelTypeRange) {
  auto s = Study::Create({4, 4, 4, 1}, VoxelType::kI16);
  ASSERT_TRUE(s.ok());
  Cube c;
  c.fill(40000.0f);
  c[1] = -40000.0f;
  c[2] = 12.4f;
  StoreCube(c, 0, 0, 0, 0, *s);
  EXPECT_EQ(s->StoredValue(0, 0, 0, 0), 32767);
  EXPECT_EQ(s->StoredValue(1, 0, 0, 0), -32768);
  EXPECT_EQ(s->StoredValue(2, 0, 0, 0), 12);
}

}  // namespace
}  // namespace voxcast::esw
