// KeyBlock codec (thesis ch. 2): BIRCH clustering against known answers.
#include "common/codec/container/byte_source.h"
#include "common/codec/container/unit.h"
#include "common/codec/keyblock/birch.h"
#include "common/codec/keyblock/decoder.h"
#include "common/codec/keyblock/encoder.h"
#include "common/volume/box.h"

#include <algorithm>
#include <cmath>
#include <cstring>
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

TEST(CfTree, ThresholdGrowthKeepsTheClusterBudgetAndTheBound) {
  // §2.2.1.2, eqs. 2.6-2.7: 3000 noisy blocks around 60 prototypes, a budget of 40 clusters:
  // D_thres grows, clusters merge, every block stays within the final D_thres of its cluster.
  const int m = 64;
  std::mt19937 rng(21);
  std::vector<std::vector<float>> protos;
  for (int p = 0; p < 60; ++p) protos.push_back(RandomBlock(rng, m, 0, 255));
  std::normal_distribution<float> noise(0, 1);
  auto tree = CfTree::Create(m, {.branching = 4, .threshold = 0.3, .max_clusters = 40, .expected_blocks = 3000}).value();
  std::vector<std::vector<float>> blocks;
  for (int i = 0; i < 3000; ++i) {
    std::vector<float> b = protos[rng() % protos.size()];
    for (float& v : b) v += noise(rng);
    tree.Insert(b.data());
    ASSERT_LE(tree.clusters(), 40);
    blocks.push_back(std::move(b));
  }
  EXPECT_GT(tree.rebuilds(), 0);
  EXPECT_GT(tree.threshold(), 0.3);
  int64_t total = 0;
  for (int64_t c = 0; c < tree.clusters(); ++c) total += tree.cluster(c).size;
  EXPECT_EQ(total, 3000);
  for (size_t i = 0; i < blocks.size(); ++i) {
    const Cluster& c = tree.cluster(tree.ClusterOfBlock(static_cast<int64_t>(i)));
    const std::vector<float> cf(c.centroid.begin(), c.centroid.end());
    ASSERT_LE(BlockDistance(blocks[i].data(), cf.data(), m), tree.threshold() + 1e-6) << i;
    ASSERT_LE(c.radius, tree.threshold());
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

// ---- File format and codec -------------------------------------------------------------

// A 4-D u16 series: a smooth field plus noise; frames 1 and 2 are exact copies of frame 0,
// frame 3 differs in one corner.
Study Series(Dims d) {
  Study s = Study::Create(d, VoxelType::kU16).value();
  s.bits_stored = 12;
  std::mt19937 rng(9);
  std::normal_distribution<double> noise(0, 6);
  auto f0 = s.Frame<uint16_t>(0);
  for (int64_t z = 0; z < d.z; ++z)
    for (int64_t y = 0; y < d.y; ++y)
      for (int64_t x = 0; x < d.x; ++x) {
        const double v = 2000 + 1500 * std::sin(x * 0.2) * std::cos(y * 0.15 + z * 0.1) + noise(rng);
        f0[s.Index(x, y, z)] = static_cast<uint16_t>(std::clamp(v, 0.0, 4095.0));
      }
  for (int64_t t = 1; t < d.t; ++t) {
    auto f = s.Frame<uint16_t>(t);
    std::copy(f0.begin(), f0.end(), f.begin());
  }
  if (d.t > 3) {
    auto f3 = s.Frame<uint16_t>(3);
    for (int64_t z = 0; z < 6; ++z)
      for (int64_t y = 0; y < 6; ++y)
        for (int64_t x = 0; x < 6; ++x) f3[s.Index(x, y, z)] = 4000;
  }
  return s;
}

TEST(KeyBlockCodec, EveryDecodedBlockLiesWithinDThresOfItsOriginal) {
  const Dims d{37, 29, 19, 4};  // not multiples of the (anisotropic) block
  const Study s = Series(d);
  KeyBlockOptions o;
  o.block = {8, 6, 5};
  o.dthres = 0.15;
  std::string bytes;
  auto st = EncodeKeyBlock(s, o, bytes);
  ASSERT_TRUE(st.ok()) << st.status();
  auto r = KeyBlockReader::Open(container::MemorySource(bytes, "t.kbk")).value();
  const auto [lo, hi] = s.StoredRange();
  const double scale = 255.0 / (hi - lo);
  // Rounding the KeyBlock back to stored units moves each voxel by at most 0.5.
  const double slack = 0.5 * scale / std::sqrt(8.0 * 6 * 5);
  for (int64_t t = 0; t < d.t; ++t) {
    const Study f = r->DecodeFrame(t).value();
    for (int64_t bz = 0; bz < 4; ++bz)
      for (int64_t by = 0; by < 5; ++by)
        for (int64_t bx = 0; bx < 5; ++bx) {
          double sum = 0;
          int n = 0;
          for (int64_t z = bz * 5; z < std::min<int64_t>(d.z, bz * 5 + 5); ++z)
            for (int64_t y = by * 6; y < std::min<int64_t>(d.y, by * 6 + 6); ++y)
              for (int64_t x = bx * 8; x < std::min<int64_t>(d.x, bx * 8 + 8); ++x, ++n) {
                const double e = (static_cast<double>(s.Frame<uint16_t>(t)[s.Index(x, y, z)]) -
                                  f.Frame<uint16_t>(0)[s.Index(x, y, z)]) * scale;
                sum += e * e;
              }
          // Eq. 2.1 over the block's M voxels (edge blocks: the part inside, padding replicates it).
          ASSERT_LE(std::sqrt(sum) / (8 * 6 * 5), o.dthres + slack) << t << " " << bx << by << bz;
        }
  }
  EXPECT_GT(st->space_savings, 0.5);
  // A region equals the same box of the frame.
  EXPECT_EQ(r->DecodeRegion(0, Box{{0, 0, 0}, {1 << 30, 1 << 30, 1 << 30}}).status().code(),
            absl::StatusCode::kOutOfRange);
  const Box box{{3, 4, 5}, {30, 20, 17}};
  const Study reg = r->DecodeRegion(2, box).value();
  const Study full = r->DecodeFrame(2).value();
  for (int64_t z = box.lo[2]; z < box.hi[2]; ++z)
    for (int64_t y = box.lo[1]; y < box.hi[1]; ++y)
      for (int64_t x = box.lo[0]; x < box.hi[0]; ++x)
        ASSERT_EQ(reg.Frame<uint16_t>(0)[reg.Index(x - 3, y - 4, z - 5)], full.Frame<uint16_t>(0)[full.Index(x, y, z)]);
}

TEST(KeyBlockCodec, IdenticalFramesShareAllKeyBlocksAndLvnsMarkTheLastUse) {
  const Dims d{32, 32, 16, 4};
  const Study s = Series(d);
  KeyBlockOptions o;
  o.block = {8, 8, 8};
  o.dthres = 0.1;
  std::string bytes;
  auto st = EncodeKeyBlock(s, o, bytes);
  ASSERT_TRUE(st.ok()) << st.status();
  auto r = KeyBlockReader::Open(container::MemorySource(bytes)).value();
  const KeyBlockIndex& x = r->index();
  ASSERT_EQ(x.groups.size(), 1u);
  // Frames 1 and 2 repeat frame 0: no new KeyBlocks, the same table; frame 3 adds the corner.
  const Study f0 = r->DecodeFrame(0).value(), f1 = r->DecodeFrame(1).value(), f3 = r->DecodeFrame(3).value();
  EXPECT_TRUE(std::equal(f0.Frame<uint16_t>(0).begin(), f0.Frame<uint16_t>(0).end(), f1.Frame<uint16_t>(0).begin()));
  EXPECT_EQ(x.tables[0].crc32c, x.tables[1].crc32c);
  EXPECT_EQ(x.tables[0].crc32c, x.tables[2].crc32c);
  EXPECT_NE(x.tables[0].crc32c, x.tables[3].crc32c);
  EXPECT_EQ(f3.Frame<uint16_t>(0)[0], 4000);
  // Every KeyBlock's LVN is the last frame whose table uses it; KeyBlocks are numbered in
  // order of first use; frame 3's corner adds exactly one new KeyBlock (a constant 4000 block).
  auto unit = [&](const container::UnitRef& u) { return bytes.substr(u.offset, u.stored_bytes); };
  const std::string chunk = unit(x.groups[0].chunks[0]);
  const size_t rec = KeyBlockRecordBytes(x);
  const uint32_t n = x.groups[0].keyblocks;
  std::vector<int> last(n, -1);
  uint32_t next = 0;
  for (int64_t t = 0; t < 4; ++t) {
    const std::string table = unit(x.tables[t]);
    for (int64_t b = 0; b < BlocksPerFrame(x); ++b) {
      uint32_t k;
      std::memcpy(&k, table.data() + 4 * b, 4);
      ASSERT_LT(k, n);
      ASSERT_LE(k, next) << "KeyBlocks appear in order of first use";
      next = std::max(next, k + 1);
      last[k] = static_cast<int>(t);
    }
    if (t == 0) {
      EXPECT_EQ(next, n - 1) << "all but the corner KeyBlock are first used in frame 0";
    }
  }
  for (uint32_t k = 0; k < n; ++k) {
    uint32_t lvn;
    std::memcpy(&lvn, chunk.data() + k * rec + rec - 4, 4);
    EXPECT_EQ(static_cast<int>(lvn), last[k]) << k;
  }
  EXPECT_EQ(last[n - 1], 3);
}

TEST(KeyBlockCodec, PlaybackLoadsEachKeyBlockOnceAndReleasesItAfterItsLvn) {
  // A drifting series: frame t shows the field moved by t voxels, so KeyBlocks come and go.
  const Dims d{40, 24, 16, 6};
  Study s = Study::Create(d, VoxelType::kU16).value();
  s.bits_stored = 12;
  for (int64_t t = 0; t < d.t; ++t)
    for (int64_t z = 0; z < d.z; ++z)
      for (int64_t y = 0; y < d.y; ++y)
        for (int64_t x = 0; x < d.x; ++x) {
          const double v = 2000 + 1800 * std::sin((x + 3 * t) * 0.3) * std::cos(y * 0.2 + z * 0.25);
          s.Frame<uint16_t>(t)[s.Index(x, y, z)] = static_cast<uint16_t>(v);
        }
  std::string bytes;
  auto st = EncodeKeyBlock(s, {.block = {8, 8, 8}, .dthres = 0.05, .gof = 4}, bytes);
  ASSERT_TRUE(st.ok()) << st.status();
  auto reader = KeyBlockReader::Open(container::MemorySource(bytes)).value();
  auto random = KeyBlockReader::Open(container::MemorySource(bytes)).value();
  KeyBlockPlayer player(*reader);
  for (int64_t t = 0; t < d.t; ++t) {
    auto f = player.Next();
    ASSERT_TRUE(f.ok()) << f.status();
    const Study g = random->DecodeFrame(t).value();
    ASSERT_TRUE(std::equal(g.Frame<uint16_t>(0).begin(), g.Frame<uint16_t>(0).end(), f->Frame<uint16_t>(0).begin())) << t;
    for (uint32_t lvn : player.ResidentLvns()) EXPECT_GT(lvn, static_cast<uint32_t>(t)) << "released after its LVN";
  }
  EXPECT_EQ(player.resident(), 0);
  EXPECT_EQ(player.loaded(), st->keyblocks) << "each KeyBlock is loaded exactly once";
  EXPECT_LT(player.peak_resident(), st->keyblocks) << "the LVN scheme keeps fewer than all resident";
  EXPECT_GT(player.peak_resident(), 0);
  EXPECT_EQ(player.Next().status().code(), absl::StatusCode::kOutOfRange);
}

TEST(KeyBlockCodec, CorruptOrTruncatedFilesAreDataLoss) {
  const Study s = Series({24, 24, 8, 2});
  std::string bytes;
  ASSERT_TRUE(EncodeKeyBlock(s, {.block = {8, 8, 8}}, bytes).ok());
  for (size_t cut : {size_t{0}, size_t{20}, bytes.size() / 2, bytes.size() - 1}) {
    EXPECT_EQ(KeyBlockReader::Open(container::MemorySource(bytes.substr(0, cut))).status().code(),
              absl::StatusCode::kDataLoss);
  }
  auto good = KeyBlockReader::Open(container::MemorySource(bytes)).value();
  const container::UnitRef chunk = good->index().groups[0].chunks[0];
  std::string bad = bytes;
  bad[chunk.offset + 3] ^= 0x10;
  auto r = KeyBlockReader::Open(container::MemorySource(bad)).value();
  auto f = r->DecodeFrame(1);
  ASSERT_FALSE(f.ok());
  EXPECT_EQ(f.status().code(), absl::StatusCode::kDataLoss);
  EXPECT_NE(std::string(f.status().message()).find("chunk 0"), std::string::npos) << f.status();
  int failures = 0;
  for (size_t i = 0; i < bytes.size(); i += 5) {
    std::string b = bytes;
    b[i] ^= 0x41;
    auto rr = KeyBlockReader::Open(container::MemorySource(b));
    if (!rr.ok()) {
      ++failures;
      continue;
    }
    for (int64_t t = 0; t < 2; ++t) {
      auto ff = (*rr)->DecodeFrame(t);
      if (!ff.ok()) {
        EXPECT_EQ(ff.status().code(), absl::StatusCode::kDataLoss);
        ++failures;
        continue;
      }
      const Study g = good->DecodeFrame(t).value();
      EXPECT_TRUE(std::equal(g.Frame<uint16_t>(0).begin(), g.Frame<uint16_t>(0).end(), ff->Frame<uint16_t>(0).begin()))
          << "byte " << i;
    }
  }
  EXPECT_GT(failures, 0);
}

}  // namespace
}  // namespace voxcast::keyblock
