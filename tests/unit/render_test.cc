// Renderer: transfer functions, bricks, the CPU reference on phantoms with known answers,
// stability cases, and the GL backends against the CPU reference on the real chest CT.
#include <cmath>
#include <iostream>
#include <random>

#include <gtest/gtest.h>

#include "absl/strings/match.h"
#include "common/metrics/metrics.h"
#include "common/tf/transfer_function.h"
#include "common/volume/bricks.h"
#include "common/volume/volume_io.h"
#include "server/render/cpu_raycaster.h"
#include "server/render/gl_backend_loader.h"
#include "server/render/image_io.h"
#include "server/render/ray_box.h"
#include "server/render/render_cli.h"
#include "tests/testing/test_data.h"

namespace voxcast {
namespace {

Study Phantom(Dims d, VoxelType type = VoxelType::kI16) {
  auto s = Study::Create(d, type);
  EXPECT_TRUE(s.ok());
  return *std::move(s);
}

// A ball of `value` (radius r voxels, centre c) in a background of `background`.
Study Ball(Dims d, std::array<double, 3> c, double r, int16_t value, int16_t background = 0) {
  Study s = Phantom(d);
  auto f = s.Frame<int16_t>(0);
  for (int64_t z = 0; z < d.z; ++z)
    for (int64_t y = 0; y < d.y; ++y)
      for (int64_t x = 0; x < d.x; ++x) {
        const double dx = x - c[0], dy = y - c[1], dz = z - c[2];
        f[s.Index(x, y, z)] = dx * dx + dy * dy + dz * dz <= r * r ? value : background;
      }
  return s;
}

TransferFunction Ramp(double lo, double hi, float alpha = 0.8f) {
  return *TransferFunction::Create(TfSpace::kStored, {{lo, {1, 1, 1, 0}}, {hi, {1, 1, 1, alpha}}});
}

RenderRequest Request(int size, RenderMode mode, const TransferFunction& tf) {
  RenderRequest r;
  r.width = r.height = size;
  r.mode = mode;
  r.tf = tf;
  return r;
}

absl::StatusOr<RenderImage> RenderCpu(const Study& s, const RenderRequest& r) {
  StudyBrickSource bricks(s);
  CpuRayCaster cpu;
  return cpu.Render(s, bricks, r);
}

bool AllFinite(const RenderImage& img) {
  for (float v : img.rgba) {
    if (!std::isfinite(v)) return false;
  }
  return true;
}

// --- Transfer functions ----------------------------------------------------------------

TEST(TransferFunction, EvaluatesPiecewiseLinearWithClampedEnds) {
  auto tf = TransferFunction::Create(TfSpace::kStored, {{100, {0, 0, 0, 0}}, {0, {1, 0, 0, 0.5f}}, {200, {0, 0, 1, 1}}});
  ASSERT_TRUE(tf.ok());
  EXPECT_FLOAT_EQ(tf->Evaluate(-50).a, 0.5f);  // below the first point
  EXPECT_FLOAT_EQ(tf->Evaluate(50).a, 0.25f);
  EXPECT_FLOAT_EQ(tf->Evaluate(50).r, 0.5f);
  EXPECT_FLOAT_EQ(tf->Evaluate(150).b, 0.5f);
  EXPECT_FLOAT_EQ(tf->Evaluate(1e9).a, 1.0f);
  EXPECT_FLOAT_EQ(tf->Evaluate(std::nan("")).a, 0.5f);  // NaN reads as the lowest point
}

TEST(TransferFunction, JsonRoundTripAndGarbage) {
  auto tf = TransferFunction::FromJson(R"({"space": "hu", "points": [[-1000, 0, 0, 0, 0], [500, 1, 0.5, 0.25, 0.75]]})");
  ASSERT_TRUE(tf.ok()) << tf.status();
  EXPECT_EQ(tf->space(), TfSpace::kRescaled);
  auto back = TransferFunction::FromJson(tf->ToJson());
  ASSERT_TRUE(back.ok());
  EXPECT_FLOAT_EQ(back->Evaluate(500).g, 0.5f);
  for (const char* bad : {"", "[]", "{", R"({"points": 3})", R"({"points": [[1, 2, 3]]})",
                          R"({"points": [[0, 2, 0, 0, 0]]})", R"({"space": "xyz", "points": [[0, 0, 0, 0, 0]]})",
                          R"({"points": []})", R"({"points": [["a", 0, 0, 0, 0]]})"}) {
    auto r = TransferFunction::FromJson(bad);
    EXPECT_TRUE(absl::IsInvalidArgument(r.status())) << bad << " -> " << r.status();
  }
}

TEST(TransferFunction, PresetsLoadAndUnknownNamesAreNotFound) {
  for (const std::string& name : TransferFunction::PresetNames()) {
    EXPECT_TRUE(TransferFunction::Preset(name).ok()) << name;
  }
  EXPECT_EQ(TransferFunction::PresetNames().size(), 5u);
  EXPECT_TRUE(absl::IsNotFound(TransferFunction::Preset("ct-nothing").status()));
  EXPECT_FALSE(TransferFunction::Load("/nonexistent/tf.json").ok());
}

TEST(TransferLut, MaxOpacityBoundsEveryLookupInTheInterval) {
  auto tf = TransferFunction::Create(TfSpace::kRescaled,
                                     {{-1000, {0, 0, 0, 0}}, {200, {1, 1, 1, 0}}, {210, {1, 1, 1, 0.6f}}, {400, {1, 1, 1, 0}}});
  const TransferLut lut(*tf, 0, 3000, 1, -1000, 4096);
  std::mt19937 rng(5);
  std::uniform_real_distribution<double> u(0, 3000);
  for (int i = 0; i < 2000; ++i) {
    double a = u(rng), b = u(rng);
    if (a > b) std::swap(a, b);
    const float m = lut.MaxOpacity(a, b);
    float seen = 0;
    for (int k = 0; k <= 64; ++k) seen = std::max(seen, lut.Lookup(a + (b - a) * k / 64).a);
    EXPECT_GE(m + 1e-6f, seen) << a << ".." << b;
  }
  // Entirely below the ramp (stored 1150 = 150 HU): exactly transparent.
  EXPECT_EQ(lut.MaxOpacity(0, 1150), 0.0f);
  EXPECT_GT(lut.MaxOpacity(1150, 1250), 0.5f);
}

TEST(TransferLut, OpacityCorrectionFollowsTheSamplingDistance) {
  auto tf = TransferFunction::Create(TfSpace::kStored, {{0, {1, 1, 1, 0.5f}}, {10, {1, 1, 1, 0.5f}}});
  const TransferLut half(*tf, 0, 10, 1, 0, 16, 0.5);
  EXPECT_NEAR(half.Lookup(5).a, 1 - std::sqrt(0.5), 1e-6);  // two half steps compose to one
}

// --- Bricks ----------------------------------------------------------------------------

TEST(Bricks, RangesAndCellsMatchBruteForceOnOddSizes) {
  const Dims d{45, 33, 70, 1};
  Study s = Phantom(d);
  std::mt19937 rng(9);
  for (auto& v : s.Frame<int16_t>(0)) v = static_cast<int16_t>(static_cast<int>(rng() % 4000) - 2000);
  StudyBrickSource src(s);
  const BrickLayout& l = src.layout();
  EXPECT_EQ(l.bricks, (std::array<int64_t, 3>{2, 2, 3}));
  auto ranges = src.Ranges(0);
  ASSERT_TRUE(ranges.ok());
  for (int64_t i = 0; i < l.count(); ++i) {
    const int64_t b[3] = {i % 2, (i / 2) % 2, i / 4};
    float mn = 1e9f, mx = -1e9f;
    for (int64_t z = b[2] * 32; z <= std::min<int64_t>(b[2] * 32 + 32, d.z - 1); ++z)
      for (int64_t y = b[1] * 32; y <= std::min<int64_t>(b[1] * 32 + 32, d.y - 1); ++y)
        for (int64_t x = b[0] * 32; x <= std::min<int64_t>(b[0] * 32 + 32, d.x - 1); ++x) {
          mn = std::min<float>(mn, s.StoredValue(x, y, z, 0));
          mx = std::max<float>(mx, s.StoredValue(x, y, z, 0));
        }
    EXPECT_EQ((*ranges)[i].min, mn) << i;
    EXPECT_EQ((*ranges)[i].max, mx) << i;
    auto brick = src.Load(0, i);
    ASSERT_TRUE(brick.ok());
    // Apron replicates the edge: sample (-2, -2, -2) of brick 0 is voxel (0, 0, 0).
    if (i == 0) EXPECT_EQ((**brick)[0], s.StoredValue(0, 0, 0, 0));
    const auto cells = CellRanges(**brick, l, i);
    for (int c = 0; c < kCellsPerBrick3; ++c) {
      EXPECT_GE(cells[c].min, mn);
      EXPECT_LE(cells[c].max, mx);
    }
  }
  EXPECT_TRUE(absl::IsOutOfRange(src.Load(0, l.count()).status()));
  EXPECT_TRUE(absl::IsOutOfRange(src.Ranges(1).status()));
}

// --- CPU reference ---------------------------------------------------------------------

TEST(CpuRayCaster, MipOfABallIsItsValueWithinItsSilhouette) {
  const Study s = Ball({40, 40, 40, 1}, {19.5, 19.5, 19.5}, 10, 1000);
  RenderRequest r = Request(64, RenderMode::kMip, Ramp(0, 1));
  r.window = 1000;
  r.level = 500;
  auto img = RenderCpu(s, r);
  ASSERT_TRUE(img.ok()) << img.status();
  auto at = [&](int x, int y, int c) { return img->rgba[(y * 64 + x) * 4 + c]; };
  EXPECT_FLOAT_EQ(at(32, 32, 0), 1.0f);  // through the centre
  // The volume's bounding sphere (radius ~34.6 voxels) fills the height; the ball's
  // silhouette has radius 10 / 34.6 * 32 px ~ 9 px.
  EXPECT_FLOAT_EQ(at(32, 32 + 15, 0), 0.0f);
  EXPECT_FLOAT_EQ(at(32 + 15, 32, 0), 0.0f);
  EXPECT_FLOAT_EQ(at(1, 1, 3), 0.0f);  // rays that miss the volume stay empty
}

TEST(CpuRayCaster, SkippingChangesNoPixel) {
  Study s = Ball({70, 50, 45, 1}, {30, 20, 22}, 12, 900, 10);
  std::mt19937 rng(2);
  for (auto& v : s.Frame<int16_t>(0)) v = static_cast<int16_t>(v + rng() % 50);
  for (RenderMode mode : {RenderMode::kDvr, RenderMode::kMip, RenderMode::kMinIp, RenderMode::kAverage}) {
    RenderRequest r = Request(48, mode, Ramp(400, 900));
    r.camera.azimuth_deg = 33;
    r.camera.elevation_deg = -21;
    auto on = RenderCpu(s, r);
    r.skip_bricks = false;
    auto off = RenderCpu(s, r);
    ASSERT_TRUE(on.ok() && off.ok());
    EXPECT_EQ(on->rgba, off->rgba) << RenderModeName(mode);
    if (mode == RenderMode::kDvr) {
      EXPECT_GT(on->stats.bricks_skipped, 0);
      EXPECT_LT(on->stats.samples, off->stats.samples);
    }
  }
}

TEST(CpuRayCaster, BricksOutsideAZoomedViewAreNeitherLoadedNorChangeAPixel) {
  // 100x90x70 voxels: 4x3x3 bricks; zoomed in 3x on one corner of the volume, most bricks
  // project outside the image, in both camera models.
  Study s = Ball({100, 90, 70, 1}, {50, 45, 35}, 30, 900, 10);
  std::mt19937 rng(4);
  for (auto& v : s.Frame<int16_t>(0)) v = static_cast<int16_t>(v + rng() % 50);
  for (bool perspective : {false, true})
    for (RenderMode mode : {RenderMode::kDvr, RenderMode::kMip}) {
      SCOPED_TRACE(perspective ? "perspective" : "orthographic");
      RenderRequest r = Request(64, mode, Ramp(0, 900));
      r.camera.azimuth_deg = 20;
      r.camera.elevation_deg = 10;
      r.camera.perspective = perspective;
      r.camera.zoom = 3;
      StudyBrickSource zoomed_source(s), full_source(s);
      CpuRayCaster a(2), b(2);
      auto on = a.Render(s, zoomed_source, r);
      RenderRequest off_req = r;
      off_req.skip_bricks = false;
      auto off = b.Render(s, full_source, off_req);
      ASSERT_TRUE(on.ok() && off.ok());
      EXPECT_EQ(on->rgba, off->rgba) << RenderModeName(mode);
      EXPECT_GT(on->stats.bricks_skipped, 0) << RenderModeName(mode) << ": every brick is visible in ramp(0, 900)";
      EXPECT_LT(zoomed_source.loads(), full_source.loads());
    }
}

TEST(CpuRayCaster, PatientLeftIsOnTheRightAndSuperiorOnTop) {
  // A bright block at high x (patient left, LPS) and high z (superior).
  Study s = Phantom({32, 32, 32, 1});
  auto f = s.Frame<int16_t>(0);
  for (int z = 24; z < 30; ++z)
    for (int y = 10; y < 20; ++y)
      for (int x = 24; x < 30; ++x) f[s.Index(x, y, z)] = 1000;
  auto img = RenderCpu(s, Request(64, RenderMode::kMip, Ramp(0, 1)));
  ASSERT_TRUE(img.ok());
  double cx = 0, cy = 0, w = 0;
  for (int y = 0; y < 64; ++y)
    for (int x = 0; x < 64; ++x) {
      const float v = img->rgba[(y * 64 + x) * 4];
      cx += v * x;
      cy += v * y;
      w += v;
    }
  ASSERT_GT(w, 0);
  EXPECT_GT(cx / w, 32);  // right half
  EXPECT_LT(cy / w, 32);  // top half
}

TEST(CpuRayCaster, AnisotropicSpacingIsDrawnToScale) {
  // 20 x 20 x 10 voxels of 1 x 1 x 2 mm: a 20 mm cube, so a square in the frontal view.
  Study s = Phantom({20, 20, 10, 1});
  for (auto& v : s.Frame<int16_t>(0)) v = 1000;
  s.spacing = {1, 1, 2};
  auto img = RenderCpu(s, Request(101, RenderMode::kMip, Ramp(0, 1)));
  ASSERT_TRUE(img.ok());
  int w = 0, h = 0;
  for (int i = 0; i < 101; ++i) {
    w += img->rgba[(50 * 101 + i) * 4 + 3] > 0;
    h += img->rgba[(i * 101 + 50) * 4 + 3] > 0;
  }
  EXPECT_GT(w, 20);
  EXPECT_NEAR(w, h, 1);
}

TEST(CpuRayCaster, ConstantVolumeAndZeroGradientsGiveNoNaN) {
  Study s = Phantom({33, 17, 9, 1});
  for (auto& v : s.Frame<int16_t>(0)) v = 500;
  for (bool perspective : {false, true}) {
    RenderRequest r = Request(40, RenderMode::kDvr, Ramp(0, 1000, 0.2f));
    r.camera.perspective = perspective;
    r.camera.azimuth_deg = 20;
    r.want_depth = true;
    auto img = RenderCpu(s, r);
    ASSERT_TRUE(img.ok()) << img.status();
    EXPECT_TRUE(AllFinite(*img));
    // Zero gradients shade as facing the light: colour = ambient + diffuse = 1 per unit.
    const float* centre = &img->rgba[(20 * 40 + 20) * 4];
    EXPECT_GT(centre[3], 0.5f);
    EXPECT_NEAR(centre[0], centre[3], 1e-5);  // white, premultiplied
    EXPECT_TRUE(std::isfinite(img->depth[20 * 40 + 20]));
  }
}

TEST(CpuRayCaster, TransparentTransferFunctionSamplesNothing) {
  const Study s = Ball({64, 64, 64, 1}, {32, 32, 32}, 20, 800);
  auto tf = *TransferFunction::Create(TfSpace::kStored, {{0, {1, 1, 1, 0}}, {1000, {1, 1, 1, 0}}});
  auto img = RenderCpu(s, Request(32, RenderMode::kDvr, tf));
  ASSERT_TRUE(img.ok());
  EXPECT_EQ(img->stats.bricks_skipped, img->stats.bricks_total);
  EXPECT_EQ(img->stats.samples, 0);
  for (float v : img->rgba) ASSERT_EQ(v, 0.0f);
}

TEST(CpuRayCaster, OneSliceVolumeRenders) {
  Study s = Phantom({16, 16, 1, 1});
  auto f = s.Frame<int16_t>(0);
  for (size_t i = 0; i < f.size(); ++i) f[i] = static_cast<int16_t>(i * 4);
  for (RenderMode mode : {RenderMode::kDvr, RenderMode::kMip}) {
    RenderRequest r = Request(32, mode, Ramp(0, 1024));
    r.camera.elevation_deg = 60;
    auto img = RenderCpu(s, r);
    ASSERT_TRUE(img.ok()) << img.status();
    EXPECT_TRUE(AllFinite(*img));
    float total = 0;
    for (size_t i = 3; i < img->rgba.size(); i += 4) total += img->rgba[i];
    EXPECT_GT(total, 0) << RenderModeName(mode);
  }
}

TEST(CpuRayCaster, OneVoxelCropBoxSamplesOneBrick) {
  const Study s = Ball({96, 96, 96, 1}, {48, 48, 48}, 40, 1000);
  RenderRequest r = Request(64, RenderMode::kMip, Ramp(0, 1));
  r.crop = CropBox{{48, 48, 48}, {48, 48, 48}};
  auto img = RenderCpu(s, r);
  ASSERT_TRUE(img.ok()) << img.status();
  EXPECT_EQ(img->stats.bricks_skipped, img->stats.bricks_total - 1);
  // The camera frames the crop box: its bounding sphere (radius sqrt(3)/2 voxel) fills the
  // height, so the voxel's square face spans 64 / sqrt(3) ~ 37 pixels a side, every one of
  // them the voxel's value (1000, the top of the default window).
  int lit = 0;
  for (size_t i = 0; i < img->rgba.size(); i += 4) {
    if (img->rgba[i + 3] == 0) continue;
    ++lit;
    ASSERT_FLOAT_EQ(img->rgba[i], 1.0f);
  }
  const double side = 64 / std::sqrt(3.0);
  EXPECT_NEAR(lit, side * side, 0.15 * side * side);
}

TEST(CpuRayCaster, BadRequestsAreRefused) {
  const Study s = Ball({16, 16, 16, 1}, {8, 8, 8}, 4, 100);
  RenderRequest r = Request(0, RenderMode::kDvr, Ramp(0, 100));
  EXPECT_TRUE(absl::IsInvalidArgument(RenderCpu(s, r).status()));
  r = Request(16, RenderMode::kDvr, Ramp(0, 100));
  r.crop = CropBox{{0, 0, 0}, {16, 3, 3}};
  EXPECT_TRUE(absl::IsInvalidArgument(RenderCpu(s, r).status()));
  r.crop.reset();
  r.frame = 1;
  EXPECT_TRUE(absl::IsOutOfRange(RenderCpu(s, r).status()));
  r.frame = 0;
  r.step = 0;
  EXPECT_TRUE(absl::IsInvalidArgument(RenderCpu(s, r).status()));
  r.step = 0.5;
  r.camera.zoom = -1;
  EXPECT_TRUE(absl::IsInvalidArgument(RenderCpu(s, r).status()));
}

// --- Image files -----------------------------------------------------------------------

TEST(ImageIo, PngRoundTripsAndExrCarriesDepth) {
  const Study s = Ball({24, 24, 24, 1}, {12, 12, 12}, 8, 900);
  RenderRequest r = Request(20, RenderMode::kDvr, Ramp(100, 900));
  r.want_depth = true;
  auto img = RenderCpu(s, r);
  ASSERT_TRUE(img.ok());
  const std::string dir = testing::MakeTempDir("img");
  // PNG keeps straight alpha over no background, and is the premultiplied colour, opaque,
  // over the default black.
  ASSERT_TRUE(WriteImage(*img, dir + "/a.png", ImageEncoding{.background = {.transparent = true}}).ok());
  auto back = ReadPng(dir + "/a.png");
  ASSERT_TRUE(back.ok()) << back.status();
  std::vector<uint8_t> straight(img->rgba.size());
  ToStraightRgba8(*img, straight.data());
  EXPECT_EQ(back->rgba, straight);
  ASSERT_TRUE(WriteImage(*img, dir + "/a.png").ok());
  back = ReadPng(dir + "/a.png");
  ASSERT_TRUE(back.ok()) << back.status();
  std::vector<uint8_t> over_black = img->ToRgba8();
  for (size_t i = 3; i < over_black.size(); i += 4) over_black[i] = 255;
  EXPECT_EQ(back->rgba, over_black);
  ASSERT_TRUE(WriteImage(*img, dir + "/a.exr").ok());
  const std::string exr = testing::ReadBytes(dir + "/a.exr");
  ASSERT_GT(exr.size(), 100u);
  EXPECT_EQ(static_cast<unsigned char>(exr[0]), 0x76);  // EXR magic 76 2f 31 01
  EXPECT_NE(exr.find("Z"), std::string::npos);
  ASSERT_TRUE(WriteImage(*img, dir + "/a.jpg").ok());
  const std::string jpg = testing::ReadBytes(dir + "/a.jpg");
  EXPECT_EQ(static_cast<unsigned char>(jpg[0]), 0xFF);
  EXPECT_EQ(static_cast<unsigned char>(jpg[1]), 0xD8);
  EXPECT_TRUE(absl::IsInvalidArgument(WriteImage(*img, dir + "/a.bmp")));
}

// --- The ray/box rule (server/render/ray_box.h) -----------------------------------------

using Box3 = std::array<double, 3>;
constexpr Box3 kLo = {0, 0, 0}, kHi = {4, 4, 4};

TEST(RayBox, ParallelRaysOnTheLowerFaceAreInsideOnTheUpperOutside) {
  double t0, t1;
  ASSERT_TRUE(IntersectBox({-1, 0, 2}, {1, 0, 0}, kLo, kHi, t0, t1));  // along y = lo
  EXPECT_EQ(t0, 1);
  EXPECT_EQ(t1, 5);
  EXPECT_FALSE(IntersectBox({-1, 4, 2}, {1, 0, 0}, kLo, kHi, t0, t1));  // along y = hi
  EXPECT_FALSE(IntersectBox({-1, 2, 4}, {1, 0, -0.0}, kLo, kHi, t0, t1));  // -0 is 0
  // Two zero components: a line along an edge belongs to the box only at (lo, lo).
  EXPECT_TRUE(IntersectBox({0, 0, -2}, {0, 0, 1}, kLo, kHi, t0, t1));
  EXPECT_EQ(t0, 2);
  EXPECT_EQ(t1, 6);
  EXPECT_FALSE(IntersectBox({4, 0, -2}, {0, 0, 1}, kLo, kHi, t0, t1));
  EXPECT_FALSE(IntersectBox({0, 4, -2}, {0, 0, 1}, kLo, kHi, t0, t1));
  EXPECT_FALSE(IntersectBox({-1e-3, 0, -2}, {0, 0, 1}, kLo, kHi, t0, t1));  // beside the box
  // A face position rounded by far less than kRayFaceSlack decides as the exact face, and a
  // component a 90-degree rotation leaves (cos(pi/2) = 6e-17) counts as zero.
  EXPECT_TRUE(IntersectBox({-1, -1e-12, 2}, {1, 0, 0}, kLo, kHi, t0, t1));
  EXPECT_FALSE(IntersectBox({-1, 4 - 1e-12, 2}, {1, 0, 0}, kLo, kHi, t0, t1));
  EXPECT_FALSE(IntersectBox({-1, 4, 2}, {1, std::cos(M_PI / 2), 0}, kLo, kHi, t0, t1));
  EXPECT_TRUE(IntersectBox({-1, 0, 2}, {1, -std::cos(M_PI / 2), 0}, kLo, kHi, t0, t1));
  // Two boxes sharing the face y = 4 hold a ray along it exactly once.
  const Box3 lo2 = {0, 4, 0}, hi2 = {4, 8, 4};
  for (double y : {4.0, 4 + 1e-13, 4 - 1e-13}) {
    const bool a = IntersectBox({-1, y, 2}, {1, 0, 0}, kLo, kHi, t0, t1);
    const bool b = IntersectBox({-1, y, 2}, {1, 0, 0}, lo2, hi2, t0, t1);
    EXPECT_NE(a, b) << y;
    EXPECT_TRUE(b) << y;
  }
}

TEST(RayBox, CrossingRaysNegativeDirectionsAndCorners) {
  double t0, t1;
  ASSERT_TRUE(IntersectBox({5, 2, 2}, {-1, 0, 0}, kLo, kHi, t0, t1));  // enters at hi
  EXPECT_EQ(t0, 1);
  EXPECT_EQ(t1, 5);
  ASSERT_TRUE(IntersectBox({-1, -1, -1}, {1, 1, 1}, kLo, kHi, t0, t1));  // corner to corner
  EXPECT_EQ(t0, 1);
  EXPECT_EQ(t1, 5);
  ASSERT_TRUE(IntersectBox({5, 5, 5}, {-2, -2, -2}, kLo, kHi, t0, t1));
  EXPECT_EQ(t0, 0.5);
  EXPECT_EQ(t1, 2.5);
  ASSERT_TRUE(IntersectBox({2, 2, 2}, {0, 0, -2}, kLo, kHi, t0, t1));  // starts inside
  EXPECT_EQ(t0, -1);
  EXPECT_EQ(t1, 1);
  // Touching only an edge or a corner: no length inside, a miss.
  EXPECT_FALSE(IntersectBox({-1, 1, 2}, {1, -1, 0}, kLo, kHi, t0, t1));  // edge (0, 0)
  EXPECT_FALSE(IntersectBox({5, 3, 2}, {-1, 1, 0}, kLo, kHi, t0, t1));   // edge (4, 4)
  EXPECT_FALSE(IntersectBox({-1, 1, 5}, {1, -1, -1}, kLo, kHi, t0, t1));  // corner (0, 0, 4)
  EXPECT_FALSE(IntersectBox({-1, 5, 2}, {1, 1, 0}, kLo, kHi, t0, t1));   // passes by
  // Samples from t0 lie in [t0, t1): the one on the exit face belongs to the next box.
  EXPECT_EQ(SampleAtOrAfter(0, 4, 0.5), 8);
  EXPECT_EQ(SampleAtOrAfter(0, 4 - 1e-12, 0.5), 8);
  EXPECT_EQ(SampleAtOrAfter(0, 4 + 1e-6, 0.5), 9);
  EXPECT_EQ(SampleAtOrAfter(1, 1, 0.5), 0);
}

TEST(RayBox, TheGlslIsTheSameText) {
  const std::string glsl = kRayBoxGlsl;
  EXPECT_TRUE(absl::StrContains(glsl, "bool IntersectBox(dvec3 o, dvec3 d, dvec3 lo, dvec3 hi"));
  EXPECT_TRUE(absl::StrContains(glsl, "if (abs(d[a]) < kRayParallel)"));
  EXPECT_TRUE(absl::StrContains(glsl, "lo[a] - kRayFaceSlack <= o[a] && o[a] < hi[a] - kRayFaceSlack"));
  EXPECT_TRUE(absl::StrContains(glsl, "return t_near < t_far;"));
  EXPECT_TRUE(absl::StrContains(glsl, "return ceil((t - t0) / step - kRaySampleSlack);"));
}

// Rays exactly along faces, on every backend that loads here. An orthographic view along +y
// (azimuth 0, elevation 0) at zoom 1.5 of a grid whose half extents form a Pythagorean
// quadruple, so the bounding sphere's radius, the image plane and every pixel ray are exact
// in binary: the GL shaders and the CPU see the same coordinates.
struct FaceCase {
  const char* what;
  Dims dims;
  int size;             // square image
  int16_t (*value)(int64_t x);
  int on_face;          // pixel column whose rays lie in the face
  double face_x;        // the plane it lies in (index x)
  double want_gray;     // its MIP, window 0..200; < 0: a miss (alpha 0)
};

// 32 x 64 x 64 (half extents 16, 32, 32; radius 48), 6 x 6 pixels of 32 voxels: columns 1
// and 4 lie in x = -0.5 and x = 31.5, the volume's lower and upper faces. Slab x = 0 holds
// 100, slab x = 31 200, the rest 50.
int16_t EdgeSlabs(int64_t x) { return x == 0 ? 100 : x == 31 ? 200 : 50; }
// 64 x 64 x 32 (half extents 32, 32, 16; radius 48), 64 x 64 pixels of one voxel: column 32
// lies in x = 32, the face between bricks 0 and 1 (32 voxels each); 50 below it, 200 from it.
int16_t HalfBright(int64_t x) { return x >= 32 ? 200 : 50; }

const FaceCase kFaceCases[] = {
    {"lower volume face", {32, 64, 64, 1}, 6, EdgeSlabs, 1, -0.5, 0.5},   // inside: slab 0's 100
    {"upper volume face", {32, 64, 64, 1}, 6, EdgeSlabs, 4, 31.5, -1},    // outside: no sample
    {"brick face", {64, 64, 32, 1}, 64, HalfBright, 32, 32.0, 1.0},        // brick 1's voxel 32
};

TEST(RayBoxFaces, RaysAlongFacesSeeTheHalfOpenSideOnEveryBackend) {
  std::vector<std::pair<std::string, std::unique_ptr<RenderBackend>>> backends;
  backends.emplace_back("cpu", std::make_unique<CpuRayCaster>());
  for (const char* name : {"egl", "osmesa"}) {
    auto b = LoadGlBackend(name);
    if (b.ok()) backends.emplace_back(name, *std::move(b));
    else std::cerr << name << " unavailable here: " << b.status().message() << "\n";
  }
  for (const FaceCase& c : kFaceCases) {
    Study s = Phantom(c.dims);
    auto f = s.Frame<int16_t>(0);
    for (int64_t z = 0; z < c.dims.z; ++z)
      for (int64_t y = 0; y < c.dims.y; ++y)
        for (int64_t x = 0; x < c.dims.x; ++x) f[s.Index(x, y, z)] = c.value(x);
    RenderRequest r = Request(c.size, RenderMode::kMip, Ramp(0, 200));
    r.camera.zoom = 1.5;
    r.window = 200;
    r.level = 100;
    // The face ray is where the test says, exactly.
    auto view = MakeView(s, r);
    ASSERT_TRUE(view.ok()) << view.status();
    Vec3d o, d;
    view->Ray(c.on_face, c.size / 2, c.size, c.size, o, d);
    ASSERT_EQ(o[0], c.face_x) << c.what;
    ASSERT_EQ(d[0], 0) << c.what;
    std::vector<float> reference;
    for (auto& [name, backend] : backends) {
      StudyBrickSource bricks(s);
      auto img = backend->Render(s, bricks, r);
      ASSERT_TRUE(img.ok()) << name << ": " << img.status();
      for (int py = 0; py < c.size; ++py) {
        view->Ray(c.on_face, py, c.size, c.size, o, d);
        if (!(o[2] > view->box_lo[2] + 0.5 && o[2] < view->box_hi[2] - 0.5)) continue;  // above or below the grid
        const float* px = &img->rgba[(static_cast<size_t>(py) * c.size + c.on_face) * 4];
        if (c.want_gray < 0) {
          EXPECT_EQ(px[3], 0) << name << ", " << c.what << ", row " << py;
        } else {
          EXPECT_EQ(px[3], 1) << name << ", " << c.what << ", row " << py;
          EXPECT_NEAR(px[0], c.want_gray, 1.0 / 255) << name << ", " << c.what << ", row " << py;
        }
      }
      if (reference.empty()) {
        reference = img->rgba;
        continue;
      }
      // Every pixel as the CPU's (8-bit quantization of the GL read-back aside).
      ASSERT_EQ(img->rgba.size(), reference.size());
      double worst = 0;
      for (size_t i = 0; i < reference.size(); ++i) worst = std::max<double>(worst, std::abs(img->rgba[i] - reference[i]));
      EXPECT_LE(worst, 1.0 / 255) << name << " against cpu, " << c.what;
    }
  }
}

// --- GL backends against the CPU reference ---------------------------------------------

class GlBackend : public ::testing::TestWithParam<const char*> {
 protected:
  void SetUp() override {
    auto b = LoadGlBackend(GetParam());
    if (!b.ok()) GTEST_SKIP() << GetParam() << " unavailable here: " << b.status().message();
    backend_ = *std::move(b);
  }
  std::unique_ptr<RenderBackend> backend_;
};

ImageError Compare(const RenderImage& ref, const RenderImage& test) {
  const auto a = ref.ToRgba8(), b = test.ToRgba8();
  return *CompareImages({ref.width, ref.height, 4, a}, {test.width, test.height, 4, b});
}

// Renders `r` on the backend under test and on the CPU reference; the GL image must match
// (PSNR >= 40 dB, E_T <= 1) and skip the same bricks (MIP and MinIP: no more than the CPU). Returns the reference's statistics
// (bricks_total -1 when a render failed).
RenderStats ExpectMatchesCpu(RenderBackend& backend, const Study& s, const RenderRequest& r) {
  auto ref = RenderCpu(s, r);
  StudyBrickSource bricks(s);
  auto gl = backend.Render(s, bricks, r);
  RenderStats failed;
  failed.bricks_total = -1;
  EXPECT_TRUE(ref.ok()) << ref.status();
  EXPECT_TRUE(gl.ok()) << gl.status();
  if (!ref.ok() || !gl.ok()) return failed;
  const ImageError e = Compare(*ref, *gl);
  EXPECT_GE(e.psnr_db, 40) << RenderModeName(r.mode);
  EXPECT_LE(e.e_t, 1.0) << RenderModeName(r.mode);
  if (r.skip_bricks && (r.mode == RenderMode::kMip || r.mode == RenderMode::kMinIp)) {
    // The CPU visits a ray's bricks by value and decodes only those some ray reads; GL
    // uploads every brick the plan keeps.
    EXPECT_GE(ref->stats.bricks_skipped, gl->stats.bricks_skipped) << RenderModeName(r.mode);
  } else {
    EXPECT_EQ(gl->stats.bricks_skipped, ref->stats.bricks_skipped) << RenderModeName(r.mode);
  }
  return ref->stats;
}

// A per-voxel classification (the cluster transfer functions of thesis ch. 4): two shells of
// different colours and opacities around a ball, nothing elsewhere; the GL image matches the
// CPU's and both skip the bricks no visible voxel reaches.
TEST_P(GlBackend, VoxelClassificationMatchesTheCpuReference) {
  const Dims d{70, 50, 45, 1};
  Study s = Ball(d, {30, 20, 22}, 12, 900, 10);
  s.spacing = {0.8, 0.8, 1.5};
  std::vector<std::array<uint8_t, 4>> rgba(static_cast<size_t>(d.VoxelsPerFrame()), {0, 0, 0, 0});
  for (int64_t z = 0; z < d.z; ++z)
    for (int64_t y = 0; y < d.y; ++y)
      for (int64_t x = 0; x < d.x; ++x) {
        const double r = std::sqrt((x - 30.0) * (x - 30) + (y - 20.0) * (y - 20) + (z - 22.0) * (z - 22));
        auto& v = rgba[s.Index(x, y, z)];
        if (std::abs(r - 12) < 1.5) v = {200, 40, 20, 210};           // outer shell: red, dense
        else if (std::abs(r - 6) < 1.5) v = {10, 60, 120, 128};       // inner shell: blue, half
      }
  RenderRequest r = Request(96, RenderMode::kDvr, Ramp(400, 900));
  r.camera.azimuth_deg = 40;
  r.camera.elevation_deg = 25;
  r.classification = MakeVoxelClassification(d, rgba).value();
  const RenderStats st = ExpectMatchesCpu(*backend_, s, r);
  EXPECT_GT(st.bricks_skipped, 0) << "bricks with no visible voxel are not sampled";
  // The classification, not the ramp, decides: a classification with nothing visible
  // renders nothing although the ramp would show the ball.
  std::fill(rgba.begin(), rgba.end(), std::array<uint8_t, 4>{0, 0, 0, 0});
  r.classification = MakeVoxelClassification(d, rgba).value();
  StudyBrickSource bricks(s);
  auto none = backend_->Render(s, bricks, r);
  ASSERT_TRUE(none.ok()) << none.status();
  for (float v : none->rgba) ASSERT_EQ(v, 0);
}

TEST_P(GlBackend, PhantomMatchesTheCpuReference) {
  Study s = Ball({70, 50, 45, 1}, {30, 20, 22}, 12, 900, 10);
  s.spacing = {0.8, 0.8, 1.5};  // anisotropic, as CT is
  for (bool perspective : {false, true})
  for (RenderMode mode : {RenderMode::kDvr, RenderMode::kMip, RenderMode::kMinIp, RenderMode::kAverage}) {
    SCOPED_TRACE(perspective ? "perspective" : "orthographic");
    RenderRequest r = Request(96, mode, Ramp(400, 900));
    r.camera.azimuth_deg = 33;
    r.camera.elevation_deg = -21;
    r.camera.perspective = perspective;
    r.camera.zoom = perspective ? 1.3 : 1.0;
    ExpectMatchesCpu(*backend_, s, r);
  }
}

TEST_P(GlBackend, CropBoxMatchesTheCpuReference) {
  Study s = Ball({80, 70, 66, 1}, {40, 35, 33}, 25, 900, 10);
  for (RenderMode mode : {RenderMode::kDvr, RenderMode::kMip}) {
    RenderRequest r = Request(64, mode, Ramp(400, 900));
    r.camera.azimuth_deg = 50;
    r.camera.elevation_deg = 25;
    r.crop = CropBox{{10, 5, 30}, {45, 60, 40}};
    EXPECT_GT(ExpectMatchesCpu(*backend_, s, r).bricks_skipped, 0);
  }
}

TEST_P(GlBackend, TransparentTransferFunctionUploadsNothing) {
  const Study s = Ball({64, 64, 64, 1}, {32, 32, 32}, 20, 800);
  auto tf = *TransferFunction::Create(TfSpace::kStored, {{0, {1, 1, 1, 0}}, {1000, {1, 1, 1, 0}}});
  StudyBrickSource bricks(s);
  auto img = backend_->Render(s, bricks, Request(32, RenderMode::kDvr, tf));
  ASSERT_TRUE(img.ok()) << img.status();
  EXPECT_EQ(img->stats.bricks_skipped, img->stats.bricks_total);
  EXPECT_EQ(bricks.loads(), 0);
  for (float v : img->rgba) ASSERT_EQ(v, 0.0f);
}

TEST_P(GlBackend, ChestCtAgreesWithTheCpuReference) {
  VOXCAST_REQUIRE_SHARED_DATA(data);
  auto study = LoadStudy(data + "/ct_chest_lidc0314/dicom");
  ASSERT_TRUE(study.ok()) << study.status();
  for (RenderMode mode : {RenderMode::kDvr, RenderMode::kMip}) {
    RenderRequest r = Request(512, mode, *TransferFunction::Preset("ct-bone"));
    // An oblique view: exactly grid-aligned rays are where float (GL) and double (CPU)
    // positions can land on different sides of a voxel, which is not what this checks.
    r.camera.azimuth_deg = 30;
    r.camera.elevation_deg = 15;
    ExpectMatchesCpu(*backend_, *study, r);
  }
}

INSTANTIATE_TEST_SUITE_P(Plugins, GlBackend, ::testing::Values("egl", "osmesa"));

}  // namespace
}  // namespace voxcast

namespace voxcast {
namespace {

// Backend choice by speed, not by order (issue 19 item 2): a software rasterizer is never
// the default; named, it is used.
TEST(BackendChoice, SoftwareRasterizersAreRecognised) {
  EXPECT_TRUE(IsSoftwareRasterizer("llvmpipe (LLVM 15.0.6, 256 bits)"));
  EXPECT_TRUE(IsSoftwareRasterizer("Mesa softpipe"));
  EXPECT_TRUE(IsSoftwareRasterizer("Software Rasterizer"));
  EXPECT_TRUE(IsSoftwareRasterizer("swrast"));
  EXPECT_FALSE(IsSoftwareRasterizer("NVIDIA H100 PCIe/PCIe/SSE2"));
  EXPECT_FALSE(IsSoftwareRasterizer("AMD Radeon RX 7900 XTX (radeonsi, navi31, LLVM 15.0.6, DRM 3.54)"));
  EXPECT_FALSE(IsSoftwareRasterizer("voxcast CPU ray caster"));
}

TEST(BackendChoice, TheDefaultIsNeverASoftwareRasterizer) {
  std::string why;
  auto b = MakeRenderBackend("", &why);
  ASSERT_TRUE(b.ok()) << b.status();
  EXPECT_FALSE(IsSoftwareRasterizer((*b)->renderer())) << (*b)->renderer();
  auto egl = LoadGlBackend("egl");
  if (egl.ok() && IsSoftwareRasterizer((*egl)->renderer())) {
    // This machine's EGL is Mesa's llvmpipe: passed over, saying why, for the CPU ray caster.
    EXPECT_EQ((*b)->name(), "cpu");
    EXPECT_TRUE(absl::StrContains(why, "egl: " + (*egl)->renderer() + " is a software rasterizer")) << why;
    // Named, it is what renders.
    auto named = MakeRenderBackend("egl", nullptr);
    ASSERT_TRUE(named.ok()) << named.status();
    EXPECT_EQ((*named)->name(), "egl");
    EXPECT_EQ((*named)->renderer(), (*egl)->renderer());
  }
  EXPECT_EQ(MakeRenderBackend("cpu", nullptr).value()->renderer(), "voxcast CPU ray caster");
}

}  // namespace
}  // namespace voxcast
