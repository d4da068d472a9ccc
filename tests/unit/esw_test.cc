// ESW codec (thesis ch. 3): cube arithmetic and codebook training against known answers.
#include "common/codec/esw/cube.h"
#include "common/codec/esw/codebook.h"
#include "common/codec/esw/motion.h"
#include "common/metrics/metrics.h"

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

TEST(CubeGrid, ExtractCoversSizesNotMultiplesOfFourWithEdgePadding) {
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
  // Every cube voxel is the source voxel, or beyond the edge the nearest edge voxel.
  for (int64_t t = 0; t < 2; ++t)
    for (int64_t cy = 0; cy < grid.ny; ++cy)
      for (int64_t cx = 0; cx < grid.nx; ++cx) {
        const Cube c = ExtractCube(*s, t, cx, cy, 0);
        for (int v = 0; v < kCubeVoxels; ++v) {
          const int64_t x = std::min<int64_t>(cx * 4 + v % 4, d.x - 1), y = std::min<int64_t>(cy * 4 + (v / 4) % 4, d.y - 1),
                        z = std::min<int64_t>(v / 16, d.z - 1);
          ASSERT_EQ(c[v], s->StoredValue(x, y, z, t)) << t << " " << cx << " " << cy << " " << v;
        }
      }
}

TEST(CubeGrid, ConstantEdgePaddingAddsNoVariance) {
  auto s = Study::Create({6, 6, 6, 1}, VoxelType::kU16);
  ASSERT_TRUE(s.ok());
  for (auto& v : s->Frame<uint16_t>(0)) v = 4095;
  EXPECT_EQ(Variance(ExtractCube(*s, 0, 1, 1, 1)), 0.0);
}

}  // namespace
}  // namespace voxcast::esw

// --- Codebooks -------------------------------------------------------------------------


namespace voxcast::esw {
namespace {

std::vector<float> Clustered(int clusters, int per_cluster, int d, float spread, uint32_t seed) {
  std::mt19937 rng(seed);
  std::normal_distribution<float> noise(0, spread);
  std::uniform_real_distribution<float> centre(-500, 500);
  std::vector<float> v;
  for (int c = 0; c < clusters; ++c) {
    std::vector<float> mu(d);
    for (float& x : mu) x = centre(rng);
    for (int p = 0; p < per_cluster; ++p)
      for (int i = 0; i < d; ++i) v.push_back(mu[i] + noise(rng));
  }
  return v;
}

TEST(Codebook, AtMostSizeDistinctVectorsAreRepresentedExactly) {
  const std::vector<float> distinct = Clustered(10, 1, 8, 0, 3);
  std::vector<float> v;
  for (int rep = 0; rep < 7; ++rep) v.insert(v.end(), distinct.begin(), distinct.end());
  auto r = TrainCodebook(v, 8, {.size = 16, .lbg_iterations = 2});
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->codebook.size(), 10);  // identical vectors cannot be split further
  for (double m : r->mse) EXPECT_EQ(m, 0.0);
  for (size_t m = 0; m < v.size() / 8; ++m)
    for (int i = 0; i < 8; ++i) ASSERT_EQ(r->codebook[r->assignment[m]][i], v[m * 8 + i]);
}

TEST(Codebook, LbgNeverIncreasesTheError) {
  const std::vector<float> v = Clustered(40, 50, 64, 30, 4);
  auto r = TrainCodebook(v, 64, {.size = 32, .lbg_iterations = 5, .neighbours = 4});
  ASSERT_TRUE(r.ok());
  ASSERT_EQ(r->mse.size(), 6u);
  for (size_t i = 1; i < r->mse.size(); ++i) EXPECT_LE(r->mse[i], r->mse[i - 1] * (1 + 1e-12)) << i;
  EXPECT_LT(r->mse.back(), r->mse.front());  // 40 clusters into 32 codewords: LBG helps
  // The assignment is each vector's codeword; the stored MSE is what it says.
  double sse = 0;
  for (size_t m = 0; m < v.size() / 64; ++m)
    for (int i = 0; i < 64; ++i) {
      const double x = v[m * 64 + i] - r->codebook[r->assignment[m]][i];
      sse += x * x;
    }
  EXPECT_NEAR(sse / v.size(), r->mse.back(), 1e-6 * r->mse.back());
}

TEST(Codebook, EmptyCellsKeepFiniteCodewords) {
  // Two tight, far-apart clusters and more codewords than the data can fill well: LBG moves
  // vectors between cells and can leave some empty.
  const std::vector<float> v = Clustered(2, 30, 8, 0.5f, 5);
  auto r = TrainCodebook(v, 8, {.size = 40, .lbg_iterations = 5});
  ASSERT_TRUE(r.ok());
  for (float x : r->codebook.codewords) ASSERT_TRUE(std::isfinite(x));
  EXPECT_LE(r->codebook.size(), 40);
  for (size_t i = 1; i < r->mse.size(); ++i) EXPECT_LE(r->mse[i], r->mse[i - 1] * (1 + 1e-12));
}

TEST(Codebook, NearestCodewordAgreesWithTraining) {
  const std::vector<float> v = Clustered(16, 20, 8, 1, 6);
  auto r = TrainCodebook(v, 8, {.size = 16, .lbg_iterations = 3});
  ASSERT_TRUE(r.ok());
  int agree = 0;
  for (size_t m = 0; m < v.size() / 8; ++m) agree += NearestCodeword(r->codebook, &v[m * 8]) == static_cast<int>(r->assignment[m]);
  EXPECT_EQ(agree, static_cast<int>(v.size() / 8));  // well-separated clusters: the restricted search finds the optimum
}

TEST(Codebook, BadInputIsRefused) {
  EXPECT_TRUE(absl::IsInvalidArgument(TrainCodebook({}, 8, {}).status()));
  EXPECT_TRUE(absl::IsInvalidArgument(TrainCodebook(std::vector<float>(10), 8, {}).status()));
  EXPECT_TRUE(absl::IsInvalidArgument(TrainCodebook(std::vector<float>(16), 8, {.size = 0}).status()));
}

}  // namespace
}  // namespace voxcast::esw

// --- Motion estimation -----------------------------------------------------------------

namespace voxcast::esw {
namespace {

// Two frames: frame 1 is frame 0 with its content moved by `shift` (frame1(x) =
// frame0(x - shift)), over a smooth random texture so every block is distinctive.
Study ShiftedPair(std::array<int, 3> shift) {
  const Dims d{40, 36, 32, 2};
  auto s = Study::Create(d, VoxelType::kI16);
  std::mt19937 rng(12);
  std::uniform_real_distribution<double> u(0, 1);
  struct Blob { double x, y, z, r, a; };
  std::vector<Blob> blobs;
  for (int i = 0; i < 60; ++i) blobs.push_back({u(rng) * 40, u(rng) * 36, u(rng) * 32, 1.5 + 3 * u(rng), 200 + 800 * u(rng)});
  auto value = [&](double x, double y, double z) {
    double v = 0;
    for (const Blob& b : blobs) {
      const double r2 = ((x - b.x) * (x - b.x) + (y - b.y) * (y - b.y) + (z - b.z) * (z - b.z)) / (b.r * b.r);
      v += b.a * std::exp(-r2);
    }
    return v;
  };
  for (int t = 0; t < 2; ++t) {
    auto f = s->Frame<int16_t>(t);
    for (int64_t z = 0; z < d.z; ++z)
      for (int64_t y = 0; y < d.y; ++y)
        for (int64_t x = 0; x < d.x; ++x) {
          const double sx = t ? shift[0] : 0, sy = t ? shift[1] : 0, sz = t ? shift[2] : 0;
          f[s->Index(x, y, z)] = static_cast<int16_t>(std::lround(value(x - sx, y - sy, z - sz)));
        }
  }
  return *std::move(s);
}

TEST(MotionEstimation, FullSearchFindsTheKnownShift) {
  const std::array<int, 3> shift = {2, -3, 1};
  const Study s = ShiftedPair(shift);
  for (DistortionMeasure m : {DistortionMeasure::kMse, DistortionMeasure::kVor}) {
    int found = 0, tested = 0;
    for (int64_t cz = 2; cz < 6; ++cz)
      for (int64_t cy = 2; cy < 7; ++cy)
        for (int64_t cx = 2; cx < 8; ++cx) {
          const Cube current = ExtractCube(s, 1, cx, cy, cz);
          if (Variance(current) < 50) continue;  // featureless blocks have no unique match
          const MotionVector mv = FullSearch(s, 0, current, cx * 4, cy * 4, cz * 4, 7, m);
          ++tested;
          EXPECT_EQ(mv.search_points, 15 * 15 * 15);
          found += mv.d == std::array<int, 3>{-shift[0], -shift[1], -shift[2]} && mv.distortion == 0;
        }
    ASSERT_GT(tested, 30);
    EXPECT_EQ(found, tested) << (m == DistortionMeasure::kVor ? "VOR" : "MSE");
  }
}

TEST(MotionEstimation, FastSearchesFindTheKnownShiftOnMostBlocksWithFarFewerPoints) {
  // The fast searches assume the distortion falls towards the true displacement (§3.4.2);
  // on real texture that holds for most blocks, not all, which is what Table 3.3's PSNR gap
  // to FS measures. Here: the seeded blob texture, a shift inside the window, and every
  // textured interior block.
  for (const std::array<int, 3>& shift : {std::array<int, 3>{1, 0, -1}, std::array<int, 3>{2, -3, 1}}) {
    const Study s = ShiftedPair(shift);
    for (SearchAlgorithm a : {SearchAlgorithm::kNtss, SearchAlgorithm::kOctahedron}) {
      int found = 0, tested = 0, points = 0;
      for (int64_t cz = 2; cz < 6; ++cz)
        for (int64_t cy = 2; cy < 7; ++cy)
          for (int64_t cx = 2; cx < 8; ++cx) {
            const Cube current = ExtractCube(s, 1, cx, cy, cz);
            if (Variance(current) < 50) continue;
            const MotionVector mv = MotionSearch(a, s, 0, current, cx * 4, cy * 4, cz * 4, 7, DistortionMeasure::kMse);
            ++tested;
            points += mv.search_points;
            found += mv.d == std::array<int, 3>{-shift[0], -shift[1], -shift[2]};
          }
      ASSERT_GT(tested, 30);
      EXPECT_LT(points / tested, 15 * 15 * 15 / 20);  // FS takes 3375 per block
      const bool small = std::abs(shift[0]) <= 1 && std::abs(shift[1]) <= 1 && std::abs(shift[2]) <= 1;
      if (small) {
        EXPECT_EQ(found, tested) << static_cast<int>(a);  // inside both first patterns' reach: every block
      } else if (a == SearchAlgorithm::kOctahedron) {
        EXPECT_GE(found, tested * 3 / 4);  // measured: 89 of 109
      }
      // NTSS on the larger shift: measured 33 of 109 (its coarse +-4 first step misleads it on
      // texture this fine); recorded, not asserted beyond the point count.
    }
  }
}

TEST(MotionEstimation, StaticBlocksKeepTheZeroVector) {
  const Study s = ShiftedPair({0, 0, 0});
  const MotionVector mv = FullSearch(s, 0, ExtractCube(s, 1, 3, 3, 3), 12, 12, 12, 7, DistortionMeasure::kVor);
  EXPECT_EQ(mv.d, (std::array<int, 3>{0, 0, 0}));
  EXPECT_EQ(mv.distortion, 0.0);
}

}  // namespace
}  // namespace voxcast::esw
