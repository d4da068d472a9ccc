// MIP and MinIP skip bricks by value (issue 19 item 5): each ray visits its bricks by
// descending maximum (ascending minimum for MinIP) and passes over those that cannot change
// the running extreme; bricks no ray reads are never decoded. The image must be the one
// skipping off gives, pixel for pixel, with far fewer samples.
#include <cmath>
#include <cstdint>
#include <iostream>
#include <random>

#include <gtest/gtest.h>

#include "common/volume/bricks.h"
#include "common/volume/volume_io.h"
#include "server/render/cpu_raycaster.h"
#include "tests/testing/test_data.h"

namespace voxcast {
namespace {

// A seeded phantom whose extremes lie in a few places: a smooth background with a little
// noise, three balls of different values (two bright, one dark) and a bright rod, so a
// ray's maximum is usually in one brick that the front-to-back order meets late. (Strong
// noise everywhere would defeat any value bound: every brick's maximum would be a noise
// peak no ray's interpolated samples reach.)
Study SeededPhantom(uint32_t seed) {
  const Dims d{90, 76, 70, 1};
  auto s = Study::Create(d, VoxelType::kI16).value();
  s.spacing = {0.8, 0.8, 1.5};
  std::mt19937 rng(seed);
  std::uniform_int_distribution<int> noise(0, 10);
  auto f = s.Frame<int16_t>(0);
  struct Ball {
    double x, y, z, r;
    int16_t v;
  };
  const Ball balls[] = {{25, 30, 40, 12, 1800}, {62, 44, 22, 9, 1400}, {48, 50, 52, 10, -600}};
  for (int64_t z = 0; z < d.z; ++z)
    for (int64_t y = 0; y < d.y; ++y)
      for (int64_t x = 0; x < d.x; ++x) {
        int v = static_cast<int>(300 + 60 * std::sin(x / 7.0) * std::cos(y / 9.0) + 20 * std::sin(z / 5.0)) + noise(rng);
        for (const Ball& b : balls) {
          const double dx = x - b.x, dy = y - b.y, dz = z - b.z;
          if (dx * dx + dy * dy + dz * dz <= b.r * b.r) v = b.v + noise(rng) * 4;
        }
        if (std::abs(x - 70) < 3 && std::abs(z - 50) < 3) v = 1000 + noise(rng);  // a rod along y
        f[s.Index(x, y, z)] = static_cast<int16_t>(v);
      }
  return s;
}

struct Pair {
  RenderImage on, off;
};

Pair RenderBoth(const Study& s, RenderRequest r) {
  Pair p;
  for (bool skip : {true, false}) {
    r.skip_bricks = skip;
    StudyBrickSource bricks(s);
    CpuRayCaster cpu(2);
    auto img = cpu.Render(s, bricks, r);
    EXPECT_TRUE(img.ok()) << img.status();
    if (!img.ok()) return p;
    // The decodes the source saw are the bricks the stats do not count as skipped.
    EXPECT_EQ(bricks.loads(), img->stats.bricks_total - img->stats.bricks_skipped);
    (skip ? p.on : p.off) = *std::move(img);
  }
  return p;
}

TEST(ValueOrderedSkipping, MipAndMinIpImagesEqualSkippingOffOnASeededPhantom) {
  const Study s = SeededPhantom(19);
  struct View {
    double azimuth, elevation, zoom;
    bool perspective;
  };
  for (const View v : {View{0, 0, 1, false}, View{33, -21, 1.2, false}, View{-70, 40, 1.3, true}, View{90, 0, 2.5, false}}) {
    for (RenderMode mode : {RenderMode::kMip, RenderMode::kMinIp}) {
      SCOPED_TRACE(::testing::Message() << RenderModeName(mode) << " azimuth " << v.azimuth << " elevation "
                                      << v.elevation << (v.perspective ? " perspective" : ""));
      RenderRequest r;
      r.mode = mode;
      r.width = 96;
      r.height = 80;
      r.camera.azimuth_deg = v.azimuth;
      r.camera.elevation_deg = v.elevation;
      r.camera.zoom = v.zoom;
      r.camera.perspective = v.perspective;
      const Pair p = RenderBoth(s, r);
      ASSERT_EQ(p.on.rgba.size(), p.off.rgba.size());
      EXPECT_EQ(p.on.rgba, p.off.rgba) << "skipping must change no pixel";
      std::cout << RenderModeName(mode) << " azimuth " << v.azimuth << ": samples " << p.on.stats.samples << " of "
                << p.off.stats.samples << ", bricks skipped " << p.on.stats.bricks_skipped << " of "
                << p.on.stats.bricks_total << "\n";
      // 3x3x3 bricks leave a ray few to order; the chest test below holds the 2x target.
      EXPECT_LT(p.on.stats.samples, p.off.stats.samples * 0.75);
      EXPECT_EQ(p.off.stats.bricks_skipped, 0);
    }
  }
}

TEST(ValueOrderedSkipping, ACropBoxAndAWindowChangeNothingEither) {
  const Study s = SeededPhantom(7);
  for (RenderMode mode : {RenderMode::kMip, RenderMode::kMinIp}) {
    RenderRequest r;
    r.mode = mode;
    r.width = r.height = 64;
    r.camera.azimuth_deg = 20;
    r.camera.elevation_deg = 10;
    r.crop = CropBox{{5, 10, 8}, {80, 60, 66}};
    r.window = 900;
    r.level = 700;
    const Pair p = RenderBoth(s, r);
    EXPECT_EQ(p.on.rgba, p.off.rgba) << RenderModeName(mode);
    EXPECT_LT(p.on.stats.samples, p.off.stats.samples) << RenderModeName(mode);
  }
}

// A brick no ray reads is not decoded. A bright slab across the volume at y 60..67, seen
// from the front (rays along +y): every ray's brightest bricks are the two layers the slab
// lies in (ties keep the front-to-back order), the first of them already holds the slab's
// value, and the other three layers are never read.
TEST(ValueOrderedSkipping, BricksNoRayReadsAreNotDecoded) {
  const Dims d{128, 128, 128, 1};
  auto s = Study::Create(d, VoxelType::kI16).value();
  auto f = s.Frame<int16_t>(0);
  for (int64_t z = 0; z < d.z; ++z)
    for (int64_t y = 0; y < d.y; ++y)
      for (int64_t x = 0; x < d.x; ++x) f[s.Index(x, y, z)] = static_cast<int16_t>(y >= 60 && y < 68 ? 1000 : (x + y + z) % 7);
  RenderRequest r;
  r.mode = RenderMode::kMip;
  r.width = r.height = 64;
  const Pair p = RenderBoth(s, r);
  EXPECT_EQ(p.on.rgba, p.off.rgba);
  ASSERT_EQ(p.on.stats.bricks_total, 64);
  EXPECT_EQ(p.on.stats.bricks_skipped, 48) << "only the layer of bricks at y 32..63 is read";
}

// The real chest CT at 512², default frontal view: identical images, and the samples fall
// by at least 2x against the front-to-back walk this replaces. That walk (commit 150ade9,
// `bench render --backends cpu --sizes 512 --modes mip,minip`) took 19,665,022 of the
// 40,599,552 skipping-off samples for MIP (0.484) and 3,707,810 for MinIP (0.091).
TEST(ValueOrderedSkipping, ChestCtMipAndMinIpAreIdenticalWithFarFewerSamples) {
  VOXCAST_REQUIRE_SHARED_DATA(data);
  auto study = LoadStudy(data + "/ct_chest_lidc0314/dicom");
  if (!study.ok()) GTEST_SKIP() << "the chest CT is not readable here: " << study.status().message();
  for (RenderMode mode : {RenderMode::kMip, RenderMode::kMinIp}) {
    RenderRequest r;
    r.mode = mode;
    r.width = r.height = 512;
    const Pair p = RenderBoth(*study, r);
    EXPECT_EQ(p.on.rgba, p.off.rgba) << RenderModeName(mode);
    ASSERT_EQ(p.off.stats.samples, 40599552) << "not the view the front-to-back counts below were measured on";
    std::cout << RenderModeName(mode) << ": samples " << p.on.stats.samples << " of " << p.off.stats.samples
              << ", bricks skipped " << p.on.stats.bricks_skipped << " of " << p.on.stats.bricks_total << "\n";
    if (mode == RenderMode::kMip) {
      EXPECT_LE(p.on.stats.samples * 2, 19665022) << "at least 2x fewer than front to back";
    } else {
      EXPECT_LE(p.on.stats.samples, 3707810) << "no more than front to back";
    }
  }
}

}  // namespace
}  // namespace voxcast
