// KeyBlock codec (thesis ch. 2): BIRCH clustering against known answers.
#include "common/codec/keyblock/birch.h"

#include <cmath>
#include <random>
#include <vector>

#include <gtest/gtest.h>

namespace voxcast::keyblock {
namespace {

std::vector<float> RandomBlock(std::mt19937& rng, int m, float lo, float hi) {
  std::uniform_real_distribution<float> u(lo, hi);
  std::vector<float> b(m);
  for (float& v : b) v = u(rng);
  return b;
}

TEST(BlockDistance, IsTheNormalizedEuclideanDistanceOfEquation21) {
  const float a[4] = {0, 0, 0, 0}, b[4] = {3, 4, 0, 0};
  EXPECT_DOUBLE_EQ(BlockDistance(a, b, 4), 5.0 / 4);
  EXPECT_DOUBLE_EQ(BlockDistance(a, a, 4), 0.0);
}

TEST(EstimatedRadius, IsEquation25) {
  // R = 0.1, N = 3, d = 0.4: r1 = 0.1 + 0.4 / 4 = 0.2, r2 = 0.4 * 3 / 4 = 0.3.
  EXPECT_DOUBLE_EQ(EstimatedRadius(0.1, 3, 0.4), 0.3);
  EXPECT_DOUBLE_EQ(EstimatedRadius(0.5, 3, 0.4), 0.6);
  EXPECT_DOUBLE_EQ(EstimatedRadius(0, 0, 0.7), 0.7);  // a first block is its own centroid
}

TEST(CfTree, IncrementalCentroidOfEquation24EqualsTheMeanOfEquation22) {
  const int m = 27;
  auto tree = CfTree::Create(m, {.branching = 4, .threshold = 1e9}).value();
  std::mt19937 rng(3);
  std::vector<double> mean(m, 0.0);
  const int n = 200;
  for (int i = 0; i < n; ++i) {
    const auto b = RandomBlock(rng, m, 0, 255);
    ASSERT_EQ(tree.Insert(b.data()), 0);
    for (int k = 0; k < m; ++k) mean[k] += b[k];
  }
  ASSERT_EQ(tree.clusters(), 1);
  for (int k = 0; k < m; ++k) EXPECT_NEAR(tree.cluster(0).centroid[k], mean[k] / n, 1e-9);
  EXPECT_EQ(tree.cluster(0).size, n);
}

TEST(CfTree, EstimatedRadiusNeverFallsBelowTheTrueRadiusOfEquation23) {
  const int m = 16;
  for (uint32_t seed = 0; seed < 20; ++seed) {
    auto tree = CfTree::Create(m, {.branching = 4, .threshold = 1e9}).value();
    std::mt19937 rng(seed);
    std::vector<std::vector<float>> blocks;
    for (int i = 0; i < 60; ++i) {
      // Mixed scales so some insertions land far from the centroid, some near.
      blocks.push_back(RandomBlock(rng, m, 0, i % 7 == 0 ? 255.0f : 40.0f));
      tree.Insert(blocks.back().data());
      const Cluster& c = tree.cluster(0);
      double truth = 0;
      for (const auto& b : blocks) {
        double s = 0;
        for (int k = 0; k < m; ++k) s += (b[k] - c.centroid[k]) * (b[k] - c.centroid[k]);
        truth = std::max(truth, std::sqrt(s) / m);
      }
      ASSERT_GE(c.radius, truth - 1e-12) << "seed " << seed << " after " << blocks.size() << " blocks";
    }
  }
}

TEST(CfTree, EveryBlockEndsWithinDThresOfItsKeyBlock) {
  // Blocks around 30 prototypes: clusters form, the tree splits, and every block stays within
  // D_thres of its cluster's final centroid (eq. 2.5 bounds the true radius).
  const int m = 64;
  std::mt19937 rng(11);
  std::vector<std::vector<float>> protos;
  for (int p = 0; p < 30; ++p) protos.push_back(RandomBlock(rng, m, 0, 255));
  // Noise of 1 per voxel: a block sits about sqrt(64)/64 = 0.125 from its prototype, so
  // eq. 2.5's estimate (which grows like d ln N) admits ~100 blocks before a cluster is full.
  std::normal_distribution<float> noise(0, 1);
  const double dthres = 0.6;
  auto tree = CfTree::Create(m, {.branching = 4, .threshold = dthres}).value();
  std::vector<std::vector<float>> blocks;
  std::vector<int64_t> ids;
  for (int i = 0; i < 3000; ++i) {
    std::vector<float> b = protos[rng() % protos.size()];
    for (float& v : b) v += noise(rng);
    ids.push_back(tree.Insert(b.data()));
    blocks.push_back(std::move(b));
  }
  EXPECT_GE(tree.clusters(), 30);
  EXPECT_LT(tree.clusters(), 300);  // the prototypes are found, not one cluster per block
  EXPECT_GE(tree.height(), 3);      // 30+ clusters with F = 4 need several levels
  EXPECT_EQ(tree.blocks(), 3000);
  int64_t total = 0;
  for (int64_t c = 0; c < tree.clusters(); ++c) total += tree.cluster(c).size;
  EXPECT_EQ(total, 3000);
  for (size_t i = 0; i < blocks.size(); ++i) {
    std::vector<float> c(tree.cluster(ids[i]).centroid.begin(), tree.cluster(ids[i]).centroid.end());
    ASSERT_LE(BlockDistance(blocks[i].data(), c.data(), m), dthres + 1e-6) << i;
    ASSERT_LE(tree.cluster(ids[i]).radius, dthres);
  }
}

TEST(CfTree, IdenticalBlocksShareOneClusterEvenAtThresholdZero) {
  const int m = 8;
  auto tree = CfTree::Create(m, {.branching = 3, .threshold = 0}).value();
  std::mt19937 rng(5);
  std::vector<std::vector<float>> distinct;
  for (int i = 0; i < 20; ++i) distinct.push_back(RandomBlock(rng, m, 0, 255));
  std::vector<int64_t> first(20);
  for (int i = 0; i < 20; ++i) first[i] = tree.Insert(distinct[i].data());
  for (int rep = 0; rep < 3; ++rep)
    for (int i = 0; i < 20; ++i) EXPECT_EQ(tree.Insert(distinct[i].data()), first[i]);
  EXPECT_EQ(tree.clusters(), 20);
  for (int64_t c = 0; c < 20; ++c) EXPECT_EQ(tree.cluster(c).radius, 0.0);
}

TEST(CfTree, BadOptionsAreRefused) {
  EXPECT_FALSE(CfTree::Create(0, {}).ok());
  EXPECT_FALSE(CfTree::Create(8, {.branching = 1}).ok());
  EXPECT_FALSE(CfTree::Create(8, {.branching = 4, .threshold = -1}).ok());
  EXPECT_FALSE(CfTree::Create(8, {.branching = 4, .threshold = NAN}).ok());
}

}  // namespace
}  // namespace voxcast::keyblock
