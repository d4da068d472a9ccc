#include "common/metrics/metrics.h"

#include <cmath>
#include <cstdint>
#include <limits>
#include <random>
#include <vector>

#include <gtest/gtest.h>

#include "common/volume/study.h"

namespace voxcast {
namespace {

constexpr double kInf = std::numeric_limits<double>::infinity();

Study Make(Dims d, VoxelType type) { return *Study::Create(d, type); }

// --- Psnr ------------------------------------------------------------------------------

TEST(MetricsPsnr, KnownValues) {
  EXPECT_EQ(Psnr(0, 255), kInf);
  EXPECT_DOUBLE_EQ(Psnr(1, 10), 20.0);
  EXPECT_DOUBLE_EQ(Psnr(100, 10), 0.0);
  EXPECT_DOUBLE_EQ(Psnr(65025.0 / 100, 255), 20.0);
}

// --- Volumes ---------------------------------------------------------------------------

TEST(MetricsStudies, IdenticalStudiesHaveZeroErrorAndInfinitePsnr) {
  Study a = Make({5, 7, 3, 2}, VoxelType::kI16);
  std::mt19937 rng(1);
  for (int t = 0; t < 2; ++t)
    for (auto& v : a.Frame<int16_t>(t)) v = static_cast<int16_t>(rng());
  Study b = a;
  auto e = CompareStudies(a, b);
  ASSERT_TRUE(e.ok()) << e.status();
  EXPECT_EQ(e->total.mse, 0);
  EXPECT_EQ(e->total.max_abs_err, 0);
  EXPECT_EQ(e->total.psnr_range_db, kInf);
  EXPECT_EQ(e->total.psnr_bits_db, kInf);
  EXPECT_EQ(e->total.voxels, 5 * 7 * 3 * 2);
  ASSERT_EQ(e->frames.size(), 2u);
  for (const auto& f : e->frames) {
    EXPECT_EQ(f.mse, 0);
    EXPECT_EQ(f.psnr_range_db, kInf);
    EXPECT_EQ(f.voxels, 5 * 7 * 3);
  }
}

TEST(MetricsStudies, KnownDifferences) {
  // Original 0, 10, 20, 100 (range 100); reconstruction off by 0, +1, -2, +3.
  Study a = Make({4, 1, 1, 1}, VoxelType::kU16);
  Study b = Make({4, 1, 1, 1}, VoxelType::kU16);
  const uint16_t av[4] = {0, 10, 20, 100}, bv[4] = {0, 11, 18, 103};
  for (int i = 0; i < 4; ++i) {
    a.Frame<uint16_t>(0)[i] = av[i];
    b.Frame<uint16_t>(0)[i] = bv[i];
  }
  a.bits_stored = 12;
  auto e = CompareStudies(a, b);
  ASSERT_TRUE(e.ok()) << e.status();
  const double mse = (0 + 1 + 4 + 9) / 4.0;  // 3.5
  EXPECT_DOUBLE_EQ(e->total.mse, mse);
  EXPECT_EQ(e->total.max_abs_err, 3);
  EXPECT_DOUBLE_EQ(e->total.psnr_range_db, 10 * std::log10(100.0 * 100.0 / mse));
  EXPECT_DOUBLE_EQ(e->total.psnr_bits_db, 10 * std::log10(4095.0 * 4095.0 / mse));
  EXPECT_EQ(e->total.voxels, 4);
  ASSERT_EQ(e->frames.size(), 1u);
  EXPECT_DOUBLE_EQ(e->frames[0].mse, mse);
  // The bits peak follows the original's bits_stored, not the reconstruction's.
  b.bits_stored = 8;
  EXPECT_DOUBLE_EQ(CompareStudies(a, b)->total.psnr_bits_db, 10 * std::log10(4095.0 * 4095.0 / mse));
}

TEST(MetricsStudies, SignedAndMixedTypes) {
  // i16 original with negatives against an f32 reconstruction.
  Study a = Make({3, 1, 1, 1}, VoxelType::kI16);
  Study b = Make({3, 1, 1, 1}, VoxelType::kF32);
  const int16_t av[3] = {-1000, 0, 1000};
  const float bv[3] = {-1000.5f, 2.0f, 1000.0f};
  for (int i = 0; i < 3; ++i) {
    a.Frame<int16_t>(0)[i] = av[i];
    b.Frame<float>(0)[i] = bv[i];
  }
  auto e = CompareStudies(a, b);
  ASSERT_TRUE(e.ok()) << e.status();
  const double mse = (0.25 + 4.0 + 0.0) / 3.0;
  EXPECT_DOUBLE_EQ(e->total.mse, mse);
  EXPECT_EQ(e->total.max_abs_err, 2);
  EXPECT_DOUBLE_EQ(e->total.psnr_range_db, 10 * std::log10(2000.0 * 2000.0 / mse));
  EXPECT_DOUBLE_EQ(e->total.psnr_bits_db, 10 * std::log10(65535.0 * 65535.0 / mse));
}

TEST(MetricsStudies, ConstantOriginalUsesPeakOne) {
  Study a = Make({2, 2, 1, 1}, VoxelType::kU8);
  for (auto& v : a.Frame<uint8_t>(0)) v = 50;
  Study b = a;
  b.Frame<uint8_t>(0)[3] = 52;  // one voxel off by 2: mse = 4 / 4 = 1
  auto e = CompareStudies(a, b);
  ASSERT_TRUE(e.ok()) << e.status();
  EXPECT_DOUBLE_EQ(e->total.mse, 1.0);
  EXPECT_DOUBLE_EQ(e->total.psnr_range_db, 0.0);  // 10 log10(1^2 / 1)
  EXPECT_DOUBLE_EQ(e->total.psnr_bits_db, 10 * std::log10(255.0 * 255.0));
}

TEST(MetricsStudies, PerFrameAndTotalFor4D) {
  // Two frames of 2 voxels; range over the whole original is 0..200.
  Study a = Make({2, 1, 1, 2}, VoxelType::kI16);
  Study b = Make({2, 1, 1, 2}, VoxelType::kI16);
  a.Frame<int16_t>(0)[0] = 0;
  a.Frame<int16_t>(0)[1] = 100;
  a.Frame<int16_t>(1)[0] = 150;
  a.Frame<int16_t>(1)[1] = 200;
  b.Frame<int16_t>(0)[0] = 0;
  b.Frame<int16_t>(0)[1] = 100;   // frame 0 exact
  b.Frame<int16_t>(1)[0] = 146;   // -4
  b.Frame<int16_t>(1)[1] = 202;   // +2
  a.bits_stored = 10;
  auto e = CompareStudies(a, b);
  ASSERT_TRUE(e.ok()) << e.status();
  ASSERT_EQ(e->frames.size(), 2u);
  EXPECT_EQ(e->frames[0].mse, 0);
  EXPECT_EQ(e->frames[0].psnr_range_db, kInf);
  EXPECT_EQ(e->frames[0].voxels, 2);
  EXPECT_DOUBLE_EQ(e->frames[1].mse, (16 + 4) / 2.0);
  EXPECT_EQ(e->frames[1].max_abs_err, 4);
  // Frame 1's own range is 150..200, but the peak is the whole study's.
  EXPECT_DOUBLE_EQ(e->frames[1].psnr_range_db, 10 * std::log10(200.0 * 200.0 / 10.0));
  EXPECT_DOUBLE_EQ(e->frames[1].psnr_bits_db, 10 * std::log10(1023.0 * 1023.0 / 10.0));
  EXPECT_DOUBLE_EQ(e->total.mse, (16 + 4) / 4.0);
  EXPECT_EQ(e->total.max_abs_err, 4);
  EXPECT_EQ(e->total.voxels, 4);
  EXPECT_DOUBLE_EQ(e->total.psnr_range_db, 10 * std::log10(200.0 * 200.0 / 5.0));

  auto f1 = CompareFrames(a, b, 1);
  ASSERT_TRUE(f1.ok()) << f1.status();
  EXPECT_DOUBLE_EQ(f1->mse, e->frames[1].mse);
  EXPECT_DOUBLE_EQ(f1->psnr_range_db, e->frames[1].psnr_range_db);
  EXPECT_TRUE(absl::IsOutOfRange(CompareFrames(a, b, 2).status()));
  EXPECT_TRUE(absl::IsOutOfRange(CompareFrames(a, b, -1).status()));
}

TEST(MetricsStudies, MismatchedDimsAreInvalidArgument) {
  Study a = Make({4, 4, 4, 1}, VoxelType::kU8);
  for (Dims d : {Dims{4, 4, 3, 1}, Dims{4, 4, 4, 2}, Dims{2, 8, 4, 1}}) {
    Study b = Make(d, VoxelType::kU8);
    EXPECT_TRUE(absl::IsInvalidArgument(CompareStudies(a, b).status()));
    EXPECT_TRUE(absl::IsInvalidArgument(CompareFrames(a, b, 0).status()));
  }
}

TEST(MetricsStudies, LargeVolumeSumIsAccurate) {
  // 2^20 voxels, every one off by exactly 1: mse must be exactly 1.
  Study a = Make({128, 128, 64, 1}, VoxelType::kU16);
  Study b = Make({128, 128, 64, 1}, VoxelType::kU16);
  auto fa = a.Frame<uint16_t>(0);
  auto fb = b.Frame<uint16_t>(0);
  for (size_t i = 0; i < fa.size(); ++i) {
    fa[i] = static_cast<uint16_t>(1 + i % 4000);
    fb[i] = static_cast<uint16_t>(i % 2 ? fa[i] + 1 : fa[i] - 1);
  }
  auto e = CompareStudies(a, b);
  ASSERT_TRUE(e.ok()) << e.status();
  EXPECT_EQ(e->total.mse, 1.0);
  EXPECT_EQ(e->total.max_abs_err, 1.0);
}

// --- Percentiles of |error| -------------------------------------------------------------

// Nearest rank: the p-th percentile of n errors is the ceil(p n)-th smallest.
TEST(MetricsPercentiles, HandComputedRanks) {
  // 2000 voxels, original 1000: 1979 exact, 20 off by 3 (alternating signs), one off by -7.
  // Sorted |errors|: ranks 1..1979 are 0, 1980..1999 are 3, 2000 is 7.
  // p99: rank ceil(0.99 * 2000) = 1980 -> 3. p99.9: rank 1998 -> 3. max 7.
  Study a = Make({50, 40, 1, 1}, VoxelType::kU16);
  Study b = Make({50, 40, 1, 1}, VoxelType::kU16);
  for (auto& v : a.Frame<uint16_t>(0)) v = 1000;
  for (auto& v : b.Frame<uint16_t>(0)) v = 1000;
  for (int i = 0; i < 20; ++i) b.Frame<uint16_t>(0)[37 + 91 * i] = i % 2 ? 1003 : 997;
  b.Frame<uint16_t>(0)[1999] = 993;
  auto e = CompareStudies(a, b);
  ASSERT_TRUE(e.ok()) << e.status();
  EXPECT_EQ(e->total.abs_err_p99, 3);
  EXPECT_EQ(e->total.abs_err_p999, 3);
  EXPECT_EQ(e->total.max_abs_err, 7);
  EXPECT_EQ(e->frames[0].abs_err_p99, 3);

  // Nineteen of the 3s made exact: 1998 zeros, then one 3 and the 7. Ranks 1980 and 1998
  // are now 0, the maximum still 7.
  for (int i = 1; i < 20; ++i) b.Frame<uint16_t>(0)[37 + 91 * i] = 1000;
  e = CompareStudies(a, b);
  ASSERT_TRUE(e.ok()) << e.status();
  EXPECT_EQ(e->total.abs_err_p99, 0);
  EXPECT_EQ(e->total.abs_err_p999, 0);
  EXPECT_EQ(e->total.max_abs_err, 7);
}

TEST(MetricsPercentiles, SmallSetsAndTheSpanFunction) {
  // |errors| 0..9 (n = 10): p99 is rank ceil(9.9) = 10 -> 9; p99.9 rank 10 -> 9; p50 rank 5 -> 4.
  const std::vector<double> ten = {-9, 8, -7, 6, -5, 4, -3, 2, -1, 0};
  EXPECT_EQ(AbsPercentile(ten, 0.99), 9);
  EXPECT_EQ(AbsPercentile(ten, 0.999), 9);
  EXPECT_EQ(AbsPercentile(ten, 0.5), 4);
  EXPECT_EQ(AbsPercentile(ten, 0.1), 0);
  EXPECT_EQ(AbsPercentile(ten, 1.0), 9);
  // 1000 values: 990 zeros, 9 ones, one 5 -> p99 rank 990 = 0, p99.9 rank 999 = 1.
  std::vector<double> k(1000, 0.0);
  for (int i = 0; i < 9; ++i) k[100 + i] = i % 2 ? 1 : -1;
  k[500] = 5;
  EXPECT_EQ(AbsPercentile(k, 0.99), 0);
  EXPECT_EQ(AbsPercentile(k, 0.999), 1);
  // Values that are not integers, across the float bit patterns' high buckets.
  EXPECT_EQ(AbsPercentile(std::vector<double>{0.25, 0.5, 1.5, 2.75, 1e6}, 0.8), 2.75);
  EXPECT_EQ(AbsPercentile(std::vector<double>{}, 0.99), 0);
  EXPECT_EQ(AbsPercentile(std::vector<double>{kInf, 1}, 0.99), kInf);
}

TEST(MetricsPercentiles, PerFrameTotalRescaleAndNonFinite) {
  // Frame 0: |errors| 0, 0, 0, 4; frame 1: 10, 0, 0, 0 (n = 4 each, 8 in total).
  // Per frame p99 = rank 4 = the largest; in total rank ceil(7.92) = 8 -> 10, p99.9 -> 10.
  Study a = Make({4, 1, 1, 2}, VoxelType::kI16);
  Study b = Make({4, 1, 1, 2}, VoxelType::kI16);
  b.Frame<int16_t>(0)[3] = -4;
  b.Frame<int16_t>(1)[0] = 10;
  auto e = CompareStudies(a, b);
  ASSERT_TRUE(e.ok()) << e.status();
  EXPECT_EQ(e->frames[0].abs_err_p99, 4);
  EXPECT_EQ(e->frames[1].abs_err_p99, 10);
  EXPECT_EQ(e->total.abs_err_p99, 10);
  EXPECT_EQ(e->total.abs_err_p999, 10);
  EXPECT_EQ(CompareFrames(a, b, 0)->abs_err_p999, 4);

  // A reconstruction stored with another rescale: compared in the original's stored units.
  // Original 100 (slope 1); reconstruction 51 with slope 2 is 102: error 2, p99 2.
  Study c = Make({1, 1, 1, 1}, VoxelType::kU16);
  Study r = Make({1, 1, 1, 1}, VoxelType::kU16);
  c.Frame<uint16_t>(0)[0] = 100;
  r.Frame<uint16_t>(0)[0] = 51;
  r.rescale_slope = 2;
  EXPECT_EQ(CompareStudies(c, r)->total.abs_err_p99, 2);

  // A NaN voxel is an infinite error: at the top rank, so in p99 of 2 voxels.
  Study f = Make({2, 1, 1, 1}, VoxelType::kF32);
  Study g = Make({2, 1, 1, 1}, VoxelType::kF32);
  g.Frame<float>(0)[1] = std::numeric_limits<float>::quiet_NaN();
  e = CompareStudies(f, g);
  ASSERT_TRUE(e.ok()) << e.status();
  EXPECT_EQ(e->total.abs_err_p99, kInf);
}

// --- Blocks (ESW's cubes) ----------------------------------------------------------------

TEST(MetricsBlocks, CountsOverTheBoundAndListsTheWorst) {
  // 6x5x4 voxels in 4^3 blocks: 2 x 2 x 1 blocks, the last ones cropped (2 and 1 voxels).
  Study a = Make({6, 5, 4, 1}, VoxelType::kU16);
  Study b = Make({6, 5, 4, 1}, VoxelType::kU16);
  for (auto& v : a.Frame<uint16_t>(0)) v = 100;
  b = a;
  b.Frame<uint16_t>(0)[a.Index(1, 1, 1)] = 130;  // block (0,0,0): 30
  b.Frame<uint16_t>(0)[a.Index(5, 0, 2)] = 90;   // block (1,0,0): 10
  b.Frame<uint16_t>(0)[a.Index(5, 4, 3)] = 150;  // block (1,1,0): 50
  auto s = CompareBlocks(a, b, 4, 20, 2);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(s->blocks, 4);
  EXPECT_EQ(s->over_bound, 2);
  ASSERT_EQ(s->worst.size(), 2u);
  EXPECT_EQ(s->worst[0].max_abs_err, 50);
  EXPECT_EQ(s->worst[0].block, (std::array<int64_t, 3>{1, 1, 0}));
  EXPECT_EQ(s->worst[0].size, (std::array<int64_t, 3>{2, 1, 4}));
  EXPECT_EQ(s->worst[0].worst_voxel, (std::array<int64_t, 3>{5, 4, 3}));
  ASSERT_EQ(s->worst[0].original.size(), 8u);
  EXPECT_EQ(s->worst[0].original[7], 100);
  EXPECT_EQ(s->worst[0].reconstruction[7], 150);  // (5,4,3) is the block's last voxel
  EXPECT_EQ(s->worst[1].max_abs_err, 30);
  EXPECT_EQ(s->worst[1].block, (std::array<int64_t, 3>{0, 0, 0}));
  // Bright blocks: (1,1,0)'s 150 passes the original's brightest around it (100) by 50,
  // over 20 and over 10; (0,0,0)'s 130 by 30, over 20 and 10; (1,0,0) is darker.
  EXPECT_EQ(s->bright_over_bound, 2);
  EXPECT_EQ(s->bright_over_half_bound, 2);
  s = CompareBlocks(a, b, 4, 40, 0);
  EXPECT_EQ(s->bright_over_bound, 1);       // only the 50
  EXPECT_EQ(s->bright_over_half_bound, 2);  // 50 and 30 over 20
  // An original as bright as the reconstruction one block away is no speck.
  a.Frame<uint16_t>(0)[a.Index(1, 1, 1)] = 160;
  s = CompareBlocks(a, b, 4, 20, 0);
  EXPECT_EQ(s->bright_over_bound, 0);
  EXPECT_EQ(CompareBlocks(a, b, 4, 60, 0)->over_bound, 0);
  EXPECT_TRUE(absl::IsInvalidArgument(CompareBlocks(a, b, 0, 1, 1).status()));
}

// --- Images (thesis eqs. 2.9-2.10) ---------------------------------------------------

ImageView View(int w, int h, int c, const std::vector<uint8_t>& px) { return {w, h, c, px}; }

TEST(MetricsImages, RgbKnownEaEt) {
  // 2x2 RGB, per-pixel differences 0, 3, 6, 30 in every channel.
  const std::vector<uint8_t> ref = {10, 20, 30, 40, 50, 60, 70, 80, 90, 100, 110, 120};
  const std::vector<uint8_t> test = {10, 20, 30, 43, 53, 63, 64, 74, 84, 130, 140, 150};
  auto e = CompareImages(View(2, 2, 3, ref), View(2, 2, 3, test));
  ASSERT_TRUE(e.ok()) << e.status();
  EXPECT_DOUBLE_EQ(e->e_a, (0 + 3 + 6 + 30) / 255.0);
  EXPECT_DOUBLE_EQ(e->e_t, (0 + 0 + 1 + 25) / 255.0);  // T = 5
  EXPECT_EQ(e->max_abs_err, 30);
  const double mse = (0 + 9 + 36 + 900) / 4.0;
  EXPECT_DOUBLE_EQ(e->psnr_db, 10 * std::log10(255.0 * 255.0 / mse));
}

TEST(MetricsImages, PerChannelMeanAndThreshold) {
  // One pixel, channel differences 3, 6, 12: D = 7, E_A = 7/255, E_T = 2/255.
  const std::vector<uint8_t> ref = {100, 100, 100};
  const std::vector<uint8_t> test = {103, 94, 112};
  auto e = CompareImages(View(1, 1, 3, ref), View(1, 1, 3, test));
  ASSERT_TRUE(e.ok()) << e.status();
  EXPECT_DOUBLE_EQ(e->e_a, 7.0 / 255);
  EXPECT_DOUBLE_EQ(e->e_t, 2.0 / 255);
  EXPECT_EQ(e->max_abs_err, 12);
  EXPECT_DOUBLE_EQ(e->psnr_db, 10 * std::log10(255.0 * 255.0 / ((9 + 36 + 144) / 3.0)));
  // Other T and L_c.
  auto e2 = CompareImages(View(1, 1, 3, ref), View(1, 1, 3, test), /*threshold=*/0, /*color_levels=*/16);
  ASSERT_TRUE(e2.ok()) << e2.status();
  EXPECT_DOUBLE_EQ(e2->e_a, 7.0 / 15);
  EXPECT_DOUBLE_EQ(e2->e_t, 7.0 / 15);
}

TEST(MetricsImages, IdenticalImages) {
  const std::vector<uint8_t> px = {1, 2, 3, 4, 5, 6};
  auto e = CompareImages(View(2, 1, 3, px), View(2, 1, 3, px));
  ASSERT_TRUE(e.ok()) << e.status();
  EXPECT_EQ(e->e_a, 0);
  EXPECT_EQ(e->e_t, 0);
  EXPECT_EQ(e->max_abs_err, 0);
  EXPECT_EQ(e->psnr_db, kInf);
}

TEST(MetricsImages, GreyOneChannel) {
  // A grey pixel counts as r = g = b: D_i is the grey difference itself.
  const std::vector<uint8_t> ref = {0, 100, 200, 255};
  const std::vector<uint8_t> test = {0, 103, 194, 225};
  auto e = CompareImages(View(4, 1, 1, ref), View(4, 1, 1, test));
  ASSERT_TRUE(e.ok()) << e.status();
  EXPECT_DOUBLE_EQ(e->e_a, (0 + 3 + 6 + 30) / 255.0);
  EXPECT_DOUBLE_EQ(e->e_t, (0 + 0 + 1 + 25) / 255.0);
  EXPECT_DOUBLE_EQ(e->psnr_db, 10 * std::log10(255.0 * 255.0 / ((9 + 36 + 900) / 4.0)));
}

TEST(MetricsImages, RgbaAlphaIsIgnored) {
  const std::vector<uint8_t> ref = {10, 20, 30, 255, 40, 50, 60, 255};
  const std::vector<uint8_t> test = {10, 20, 30, 0, 46, 56, 66, 17};
  auto e = CompareImages(View(2, 1, 4, ref), View(2, 1, 4, test));
  ASSERT_TRUE(e.ok()) << e.status();
  EXPECT_DOUBLE_EQ(e->e_a, 6.0 / 255);
  EXPECT_DOUBLE_EQ(e->e_t, 1.0 / 255);
  EXPECT_EQ(e->max_abs_err, 6);  // not 255 from the alpha channel
  EXPECT_DOUBLE_EQ(e->psnr_db, 10 * std::log10(255.0 * 255.0 / ((0 + 36 * 3) / 6.0)));
}

TEST(MetricsImages, MismatchesAreInvalidArgument) {
  const std::vector<uint8_t> px(4 * 4 * 4, 0);
  EXPECT_TRUE(absl::IsInvalidArgument(CompareImages(View(2, 2, 3, px), View(2, 3, 3, px)).status()));
  EXPECT_TRUE(absl::IsInvalidArgument(CompareImages(View(2, 2, 3, px), View(3, 2, 3, px)).status()));
  EXPECT_TRUE(absl::IsInvalidArgument(CompareImages(View(2, 2, 3, px), View(2, 2, 4, px)).status()));
  EXPECT_TRUE(absl::IsInvalidArgument(CompareImages(View(2, 2, 5, px), View(2, 2, 5, px)).status()));
  const std::vector<uint8_t> small(5, 0);
  EXPECT_TRUE(absl::IsInvalidArgument(CompareImages(View(2, 2, 3, small), View(2, 2, 3, px)).status()));
}

}  // namespace
}  // namespace voxcast
