// ESW 3-D block motion estimation (thesis §3.4.2): the five searches (FS, 3-D NTSS, 3-D HEXBS,
// OS, CCS) on a seeded textured volume moved by known integer vectors, their exact point
// counts on a static block, the window bounds near the volume edge, and the CLI names.
#include "common/codec/esw/motion.h"

#include <cmath>
#include <cstdlib>
#include <map>
#include <string>
#include <random>
#include <vector>

#include <gtest/gtest.h>

#include "common/codec/esw/cube.h"

namespace voxcast::esw {
namespace {

using Vec = std::array<int, 3>;

constexpr int kEdge = 48;
constexpr int kWindow = 7;
// Frame k (k >= 1) is frame 0 moved by kShifts[k - 1]: frame_k(x) = frame_0(x - shift), so
// the block of frame k at x matches frame 0 at x + d with d = -shift.
const std::vector<Vec> kShifts = {{1, 0, -1}, {2, -3, 1}, {0, 0, 5}, {-7, 7, 0}};

constexpr SearchAlgorithm kFast[] = {SearchAlgorithm::kNtss, SearchAlgorithm::kHexbs, SearchAlgorithm::kOctahedron,
                                     SearchAlgorithm::kCcs};

// Smooth large blobs (the anatomy) plus small ones (the texture), evaluated analytically at
// the shifted position so every frame is an exact integer move of frame 0.
const Study& Volume() {
  static const Study* study = [] {
    const Dims d{kEdge, kEdge, kEdge, static_cast<int64_t>(kShifts.size()) + 1};
    auto s = Study::Create(d, VoxelType::kI16);
    std::mt19937 rng(20240611);
    std::uniform_real_distribution<double> u(0, 1);
    struct Blob { double x, y, z, r, a; };
    std::vector<Blob> blobs;
    const double span = kEdge + 16;  // content also beyond the edges, where the shifts reach
    for (int i = 0; i < 40; ++i) blobs.push_back({u(rng) * span - 8, u(rng) * span - 8, u(rng) * span - 8, 5 + 5 * u(rng), 300 + 700 * u(rng)});
    for (int i = 0; i < 400; ++i) blobs.push_back({u(rng) * span - 8, u(rng) * span - 8, u(rng) * span - 8, 1.2 + 1.8 * u(rng), 100 + 300 * u(rng)});
    auto value = [&](double x, double y, double z) {
      double v = 0;
      for (const Blob& b : blobs) {
        const double r2 = ((x - b.x) * (x - b.x) + (y - b.y) * (y - b.y) + (z - b.z) * (z - b.z)) / (b.r * b.r);
        if (r2 < 16) v += b.a * std::exp(-r2);
      }
      return v;
    };
    for (int64_t t = 0; t < d.t; ++t) {
      const Vec sh = t ? kShifts[t - 1] : Vec{0, 0, 0};
      auto f = s->Frame<int16_t>(t);
      for (int64_t z = 0; z < d.z; ++z)
        for (int64_t y = 0; y < d.y; ++y)
          for (int64_t x = 0; x < d.x; ++x)
            f[s->Index(x, y, z)] = static_cast<int16_t>(std::lround(value(x - sh[0], y - sh[1], z - sh[2])));
    }
    return new Study(*std::move(s));
  }();
  return *study;
}

// Cube positions whose whole +-7 search volume lies inside the frame.
std::vector<Vec> InteriorCubes() {
  std::vector<Vec> out;
  for (int cz = 2; cz <= 9; ++cz)
    for (int cy = 2; cy <= 9; ++cy)
      for (int cx = 2; cx <= 9; ++cx) out.push_back({cx, cy, cz});
  return out;
}

bool Textured(const Cube& c) { return Variance(c) >= 50; }

constexpr SearchAlgorithm kAll[] = {SearchAlgorithm::kFull, SearchAlgorithm::kNtss, SearchAlgorithm::kHexbs,
                                    SearchAlgorithm::kOctahedron, SearchAlgorithm::kCcs};

std::string Name(SearchAlgorithm a) { return std::string(SearchAlgorithmName(a)); }

TEST(EswMotion, StaticBlockKeepsTheZeroVectorWithTheExactPatternPointCounts) {
  // A static block stops every search at its first pattern: FS 15^3; NTSS centre + 26 at +-4
  // + 26 at +-1 = 53; HEXBS LSP 11 + SSP's 6 new = 17; OS LOSP 19 + SOSP's 6 new = 25; CCS
  // centre + LCSP 26 + CSP 6 = 33.
  const std::map<SearchAlgorithm, int> expected = {{SearchAlgorithm::kFull, 3375}, {SearchAlgorithm::kNtss, 53},
                                                   {SearchAlgorithm::kHexbs, 17}, {SearchAlgorithm::kOctahedron, 25},
                                                   {SearchAlgorithm::kCcs, 33}};
  const Study& s = Volume();
  int tested = 0;
  for (const Vec& c : {Vec{2, 2, 2}, Vec{5, 6, 7}, Vec{9, 3, 8}, Vec{0, 0, 0}, Vec{11, 11, 11}}) {
    const Cube cur = ExtractCube(s, 0, c[0], c[1], c[2]);
    ASSERT_TRUE(Textured(cur)) << c[0] << "," << c[1] << "," << c[2];
    ++tested;
    for (DistortionMeasure m : {DistortionMeasure::kVor, DistortionMeasure::kMse}) {
      for (SearchAlgorithm a : kAll) {
        const MotionVector mv = MotionSearch(a, s, 0, cur, c[0] * 4, c[1] * 4, c[2] * 4, kWindow, m);
        EXPECT_EQ(mv.d, (Vec{0, 0, 0})) << Name(a);
        EXPECT_EQ(mv.distortion, 0.0) << Name(a);
        EXPECT_EQ(mv.search_points, expected.at(a)) << Name(a);
      }
    }
  }
  EXPECT_EQ(tested, 5);
}

struct ShiftResult {
  int tested = 0;
  std::map<SearchAlgorithm, int> found;   // blocks where the search returned FS's vector
  std::map<SearchAlgorithm, double> mean_points;
  std::map<SearchAlgorithm, int> max_points;
};

ShiftResult RunShift(size_t k, DistortionMeasure m) {
  const Study& s = Volume();
  const Vec truth = {-kShifts[k][0], -kShifts[k][1], -kShifts[k][2]};
  ShiftResult r;
  for (const Vec& c : InteriorCubes()) {
    const Cube cur = ExtractCube(s, k + 1, c[0], c[1], c[2]);
    if (!Textured(cur)) continue;  // featureless blocks have no unique match
    ++r.tested;
    const MotionVector fs = FullSearch(s, 0, cur, c[0] * 4, c[1] * 4, c[2] * 4, kWindow, m);
    EXPECT_EQ(fs.d, truth);  // the content moved exactly, so FS's optimum is the true vector
    EXPECT_EQ(fs.distortion, 0.0);
    for (SearchAlgorithm a : kFast) {
      const MotionVector mv = MotionSearch(a, s, 0, cur, c[0] * 4, c[1] * 4, c[2] * 4, kWindow, m);
      r.found[a] += mv.d == fs.d;
      r.mean_points[a] += mv.search_points;
      r.max_points[a] = std::max(r.max_points[a], mv.search_points);
    }
  }
  for (SearchAlgorithm a : kFast) r.mean_points[a] /= r.tested;
  return r;
}

// Measured with VOR on this seeded volume (blocks found / textured blocks):
//   shift      NTSS     HEXBS    OS       CCS      (FS finds all)
//   (1,0,-1)   510/510  299/510  510/510  461/510
//   (2,-3,1)   178/508  215/508  445/508  263/508
//   (0,0,5)    414/509  270/509  345/509  414/509
//   (-7,7,0)    91/484   85/484  113/484   94/484
// Mean points per block: NTSS 68-105, HEXBS 23-38, OS 34-74, CCS 42-85 (FS 3375).
TEST(EswMotion, FastSearchesAgainstFullSearchOnKnownShiftsWithVor) {
  const auto frac = [](int n, int d) { return static_cast<double>(n) / d; };
  for (size_t k = 0; k < kShifts.size(); ++k) {
    SCOPED_TRACE(testing::Message() << "shift " << kShifts[k][0] << "," << kShifts[k][1] << "," << kShifts[k][2]);
    const ShiftResult r = RunShift(k, DistortionMeasure::kVor);
    ASSERT_GT(r.tested, 400);
    for (SearchAlgorithm a : kFast) {
      EXPECT_LT(r.mean_points.at(a), 3375.0 / 25) << Name(a);
      EXPECT_LE(r.max_points.at(a), 3375 / 10) << Name(a);
    }
    // CCS spends fewer points than NTSS (Table 3.3: ~1.4x), HEXBS fewer than OS.
    EXPECT_LT(r.mean_points.at(SearchAlgorithm::kCcs), r.mean_points.at(SearchAlgorithm::kNtss));
    EXPECT_LT(r.mean_points.at(SearchAlgorithm::kHexbs), r.mean_points.at(SearchAlgorithm::kOctahedron));
    const double ntss = frac(r.found.at(SearchAlgorithm::kNtss), r.tested);
    const double hexbs = frac(r.found.at(SearchAlgorithm::kHexbs), r.tested);
    const double os = frac(r.found.at(SearchAlgorithm::kOctahedron), r.tested);
    const double ccs = frac(r.found.at(SearchAlgorithm::kCcs), r.tested);
    switch (k) {
      case 0:  // (1,0,-1): d = (-1,0,1) lies in NTSS's +-1 cube and in LOSP, so both always see it
        EXPECT_EQ(r.found.at(SearchAlgorithm::kNtss), r.tested);
        EXPECT_EQ(r.found.at(SearchAlgorithm::kOctahedron), r.tested);
        EXPECT_GE(ccs, 0.85);  // via a CSP neighbour then step 2b; misses where the centre wins step 1
        EXPECT_GE(hexbs, 0.50);
        EXPECT_GT(ccs, hexbs);
        EXPECT_GT(r.mean_points.at(SearchAlgorithm::kNtss), 1.4 * r.mean_points.at(SearchAlgorithm::kCcs));
        break;
      case 1:  // (2,-3,1): d = (-2,3,-1)
        EXPECT_GE(os, 0.80);
        EXPECT_GE(ccs, 0.45);
        EXPECT_GE(ntss, 0.28);
        EXPECT_GT(ccs, ntss);
        // LSP's (+-1,+-1,+-1) vertices plus SSP reach vectors with two odd components (the
        // first, planar-hexagon reconstruction found none of these).
        EXPECT_GE(hexbs, 0.35);
        break;
      case 2:  // (0,0,5): d = (0,0,-5)
        EXPECT_GE(ntss, 0.75);
        EXPECT_GE(ccs, 0.75);
        EXPECT_GE(os, 0.60);
        EXPECT_GE(hexbs, 0.30);
        break;
      case 3:  // (-7,7,0): the window's edge; every fast search mostly fails, none always
        for (double f : {ntss, hexbs, os, ccs}) {
          EXPECT_GE(f, 0.08);
          EXPECT_LE(f, 0.40);
        }
        break;
    }
  }
}

TEST(EswMotion, WithMseNtssAndOsStillFindTheUnitShiftEverywhere) {
  // Measured: NTSS 510/510, HEXBS 207/510, OS 510/510, CCS 390/510.
  const ShiftResult r = RunShift(0, DistortionMeasure::kMse);
  ASSERT_GT(r.tested, 400);
  EXPECT_EQ(r.found.at(SearchAlgorithm::kNtss), r.tested);
  EXPECT_EQ(r.found.at(SearchAlgorithm::kOctahedron), r.tested);
  EXPECT_GE(r.found.at(SearchAlgorithm::kCcs), r.tested * 7 / 10);
  EXPECT_GE(r.found.at(SearchAlgorithm::kHexbs), r.tested * 3 / 10);
}

TEST(EswMotion, VectorsAndPointCountsStayInsideTheWindowAtTheVolumeCorners) {
  const Study& s = Volume();
  const size_t k = 3;  // shift (-7,7,0): the true vector (7,-7,0) sits on the window's corner
  for (int window : {7, 3, 1, 0}) {
    const int cube = (2 * window + 1) * (2 * window + 1) * (2 * window + 1);
    for (const Vec& c : {Vec{0, 0, 0}, Vec{11, 11, 11}, Vec{0, 11, 0}, Vec{11, 0, 5}, Vec{0, 5, 11}}) {
      const Cube cur = ExtractCube(s, k + 1, c[0], c[1], c[2]);
      for (SearchAlgorithm a : kAll) {
        for (DistortionMeasure m : {DistortionMeasure::kVor, DistortionMeasure::kMse}) {
          const MotionVector mv = MotionSearch(a, s, 0, cur, c[0] * 4, c[1] * 4, c[2] * 4, window, m);
          for (int i = 0; i < 3; ++i) {
            EXPECT_LE(std::abs(mv.d[i]), window) << Name(a) << " window " << window;
          }
          EXPECT_GE(mv.search_points, 1);
          EXPECT_LE(mv.search_points, cube) << Name(a) << " window " << window;
          if (a == SearchAlgorithm::kFull) {
            EXPECT_EQ(mv.search_points, cube);
          }
          if (window == 0) {
            EXPECT_EQ(mv.search_points, 1) << Name(a);
          }
        }
      }
    }
  }
  // Window 1 leaves only the +-1 points of each pattern: HEXBS keeps LSP's 8 (+-1,+-1,+-1)
  // vertices plus SSP's 6 (15 with the centre); CCS (LCSP at 4) reduces to centre + the cross.
  const Cube cur = ExtractCube(s, 0, 5, 5, 5);
  for (auto [a, points] : {std::pair{SearchAlgorithm::kHexbs, 15}, std::pair{SearchAlgorithm::kCcs, 7}}) {
    const MotionVector mv = MotionSearch(a, s, 0, cur, 20, 20, 20, 1, DistortionMeasure::kVor);
    EXPECT_EQ(mv.d, (Vec{0, 0, 0}));
    EXPECT_EQ(mv.search_points, points) << Name(a);
  }
}

TEST(EswMotion, CliNamesRoundTrip) {
  const std::map<std::string, SearchAlgorithm> names = {{"fs", SearchAlgorithm::kFull},
                                                        {"ntss", SearchAlgorithm::kNtss},
                                                        {"hexbs", SearchAlgorithm::kHexbs},
                                                        {"os", SearchAlgorithm::kOctahedron},
                                                        {"ccs", SearchAlgorithm::kCcs}};
  for (const auto& [n, a] : names) {
    const absl::StatusOr<SearchAlgorithm> parsed = ParseSearchAlgorithm(n);
    ASSERT_TRUE(parsed.ok()) << n;
    EXPECT_EQ(*parsed, a);
    EXPECT_EQ(SearchAlgorithmName(a), n);
  }
  EXPECT_EQ(*ParseSearchAlgorithm("CCS"), SearchAlgorithm::kCcs);
  for (absl::string_view bad : {"", "tss", "ccs ", "full", "hex"}) {
    EXPECT_TRUE(absl::IsInvalidArgument(ParseSearchAlgorithm(bad).status())) << bad;
  }
  EXPECT_EQ(*ParseDistortionMeasure("vor"), DistortionMeasure::kVor);
  EXPECT_EQ(*ParseDistortionMeasure("MSE"), DistortionMeasure::kMse);
  EXPECT_EQ(DistortionMeasureName(DistortionMeasure::kVor), "vor");
  EXPECT_EQ(DistortionMeasureName(DistortionMeasure::kMse), "mse");
  EXPECT_TRUE(absl::IsInvalidArgument(ParseDistortionMeasure("sad").status()));
}

// VOR vs MSE on a constant-offset and a zero-mean-noise residual (eq. 3.1) is covered by
// BlockDistortion.VorAndMseRankCandidatesAsEquation31Predicts in esw_test.cc.

}  // namespace
}  // namespace voxcast::esw

namespace voxcast::esw {
namespace {

// On a paraboloid volume f = 3 |p - c|^2 the residual of a block displaced by e = d - d* is
// linear in the voxel position plus a constant, so VOR(d) = 4 * 9 * var(0..3) |e|^2 = 45 |e|^2
// exactly: an isotropic bowl around the true vector. Every fast search must reach the
// full-search optimum there. Frame 1 is frame 0 shifted by `shift`: the block at p in
// frame 1 matches p - shift in frame 0.
TEST(EswMotion, EverySearchFindsTheFullSearchOptimumOnAParaboloidShiftedByAKnownVector) {
  const int n = 48;
  // VOR, the measure of Table 3.3 (MSE's bowl is not isotropic here: it also pays the
  // residual's mean, which grows with the block's distance from the paraboloid's centre).
  for (DistortionMeasure m : {DistortionMeasure::kVor}) {
    for (const Vec shift : {Vec{2, -1, 1}, Vec{-3, 2, 0}, Vec{1, 1, -2}, Vec{0, -4, 3}, Vec{5, -6, 7}}) {
      Study s = Study::Create({n, n, n, 2}, VoxelType::kU16).value();
      s.bits_stored = 16;
      for (int t = 0; t < 2; ++t)
        for (int z = 0; z < n; ++z)
          for (int y = 0; y < n; ++y)
            for (int x = 0; x < n; ++x) {
              const int px = x - t * shift[0] - 24, py = y - t * shift[1] - 24, pz = z - t * shift[2] - 24;
              s.Frame<uint16_t>(t)[s.Index(x, y, z)] = static_cast<uint16_t>(3 * (px * px + py * py + pz * pz));
            }
      int tested = 0;
      for (int cz = 2; cz < 10; cz += 2)
        for (int cy = 2; cy < 10; cy += 2)
          for (int cx = 2; cx < 10; cx += 2) {
            const Cube cur = ExtractCube(s, 1, cx, cy, cz);
            const MotionVector fs = FullSearch(s, 0, cur, cx * 4, cy * 4, cz * 4, 7, m);
            ASSERT_EQ(fs.d, (Vec{-shift[0], -shift[1], -shift[2]}));
            EXPECT_DOUBLE_EQ(Vor(cur, ExtractBlock(s, 0, cx * 4, cy * 4, cz * 4)),
                             45.0 * (shift[0] * shift[0] + shift[1] * shift[1] + shift[2] * shift[2]));
            ++tested;
            for (SearchAlgorithm a : {SearchAlgorithm::kNtss, SearchAlgorithm::kHexbs, SearchAlgorithm::kOctahedron,
                                      SearchAlgorithm::kCcs}) {
              const MotionVector mv = MotionSearch(a, s, 0, cur, cx * 4, cy * 4, cz * 4, 7, m);
              EXPECT_EQ(mv.d, fs.d) << SearchAlgorithmName(a) << " " << DistortionMeasureName(m) << " block " << cx
                                    << "," << cy << "," << cz;
              EXPECT_LT(mv.search_points, fs.search_points / 20) << SearchAlgorithmName(a);
            }
          }
      EXPECT_EQ(tested, 64);
    }
  }
}

}  // namespace
}  // namespace voxcast::esw
