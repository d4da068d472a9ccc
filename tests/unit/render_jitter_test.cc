// DVR ray-start jitter (issue 19 item 9, server/render/ray_jitter.h): a deterministic
// per-pixel fraction of a step by which each ray starts late, so slab sampling leaves no
// concentric rings. Checked: the hash, reproducibility, MIP untouched, skipping still
// exact, and that on a smooth shell the jittered image is closer to a 4x oversampled
// reference than the fixed-start one.
#include <cmath>
#include <cstdint>
#include <iostream>
#include <random>
#include <vector>

#include <gtest/gtest.h>

#include "common/metrics/metrics.h"
#include "common/tf/transfer_function.h"
#include "common/volume/bricks.h"
#include "server/render/cpu_raycaster.h"
#include "server/render/gl_backend_loader.h"
#include "server/render/ray_jitter.h"
#include "server/render/image_io.h"
#include <cstdlib>

namespace voxcast {
namespace {

absl::StatusOr<RenderImage> Render(const Study& s, const RenderRequest& r) {
  StudyBrickSource bricks(s);
  CpuRayCaster cpu(2);
  return cpu.Render(s, bricks, r);
}

double Psnr(const RenderImage& ref, const RenderImage& test) {
  const auto a = ref.ToRgba8(), b = test.ToRgba8();
  return CompareImages({ref.width, ref.height, 4, a}, {test.width, test.height, 4, b}).value().psnr_db;
}

// PSNR after a box filter of (2 * radius + 1)^2 pixels over both images: how far apart they
// look from a little further away, where fine noise averages out and rings do not.
double SmoothedPsnr(const RenderImage& ref, const RenderImage& test, int radius) {
  const int w = ref.width, h = ref.height;
  auto blur = [&](const RenderImage& img) {
    const std::vector<uint8_t> px = img.ToRgba8();
    std::vector<double> out(static_cast<size_t>(w) * h * 3, 0);
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x) {
        int n = 0;
        double acc[3] = {0, 0, 0};
        for (int dy = -radius; dy <= radius; ++dy)
          for (int dx = -radius; dx <= radius; ++dx) {
            const int u = x + dx, v = y + dy;
            if (u < 0 || v < 0 || u >= w || v >= h) continue;
            ++n;
            for (int c = 0; c < 3; ++c) acc[c] += px[(static_cast<size_t>(v) * w + u) * 4 + c];
          }
        for (int c = 0; c < 3; ++c) out[(static_cast<size_t>(y) * w + x) * 3 + c] = acc[c] / n;
      }
    return out;
  };
  const auto a = blur(ref), b = blur(test);
  double mse = 0;
  for (size_t i = 0; i < a.size(); ++i) mse += (a[i] - b[i]) * (a[i] - b[i]);
  mse /= a.size();
  return mse > 0 ? 10 * std::log10(255.0 * 255.0 / mse) : INFINITY;
}

TEST(RayJitter, IsAUniformFractionOfAStepSeededPerPixel) {
  constexpr int kEdge = 256;
  std::vector<int> bins(16, 0);
  double sum = 0;
  int same_under_another_seed = 0;
  for (uint32_t y = 0; y < kEdge; ++y)
    for (uint32_t x = 0; x < kEdge; ++x) {
      const float u = RayJitter(x, y, 0);
      ASSERT_GE(u, 0.0f);
      ASSERT_LT(u, 1.0f);
      EXPECT_EQ(u, RayJitter(x, y, 0)) << "deterministic";
      sum += u;
      ++bins[static_cast<int>(u * 16)];
      same_under_another_seed += u == RayJitter(x, y, 1);
    }
  constexpr double kN = kEdge * kEdge;
  EXPECT_NEAR(sum / kN, 0.5, 0.01);
  for (int b : bins) EXPECT_NEAR(b, kN / 16, kN / 16 * 0.1);
  EXPECT_LT(same_under_another_seed, 16) << "a seed is a different pattern";
  // Neighbours are not correlated: no rows or columns of equal offsets.
  EXPECT_NE(RayJitter(10, 10, 0), RayJitter(11, 10, 0));
  EXPECT_NE(RayJitter(10, 10, 0), RayJitter(10, 11, 0));
}

// A CT-like ball: air (-1000 HU) outside, a 3-voxel skin (+40) over fat (-90) over soft
// tissue (+40), each boundary smooth over about a voxel, a little seeded noise: what the
// chest's skin is to ct-soft-tissue. Stored values are HU (slope 1, intercept 0).
Study SmoothShell(uint32_t seed) {
  const Dims d{112, 112, 112, 1};
  auto s = Study::Create(d, VoxelType::kI16).value();
  s.modality = "CT";
  std::mt19937 rng(seed);
  std::normal_distribution<double> noise(0, 3);
  auto step = [](double x) { return 0.5 * (1 + std::tanh(x / 0.3)); };  // 0 -> 1 within a voxel of x = 0
  auto f = s.Frame<int16_t>(0);
  constexpr double kR = 46;
  for (int64_t z = 0; z < d.z; ++z)
    for (int64_t y = 0; y < d.y; ++y)
      for (int64_t x = 0; x < d.x; ++x) {
        const double r = std::sqrt((x - 55.5) * (x - 55.5) + (y - 55.5) * (y - 55.5) + (z - 55.5) * (z - 55.5));
        double v = -1000 + 1040 * step(kR - r);     // air -> skin
        v += -130 * step(kR - 3 - r);               // skin -> fat
        v += 130 * step(kR - 14 - r);               // fat -> soft tissue
        f[s.Index(x, y, z)] = static_cast<int16_t>(std::lround(v + noise(rng)));
      }
  return s;
}

RenderRequest ShellView(bool jitter) {
  RenderRequest r;
  r.mode = RenderMode::kDvr;
  r.width = r.height = 160;
  r.tf = TransferFunction::Preset("ct-soft-tissue").value();
  r.camera.zoom = 2.5;
  r.jitter = jitter;
  return r;
}

TEST(RayJitter, FramesAreReproducibleAndMipIsUntouched) {
  const Study s = SmoothShell(3);
  RenderRequest r = ShellView(true);
  r.width = r.height = 64;
  const RenderImage a = Render(s, r).value(), b = Render(s, r).value();
  EXPECT_EQ(a.rgba, b.rgba) << "a still view does not flicker";
  r.jitter = false;
  const RenderImage fixed = Render(s, r).value();
  EXPECT_NE(a.rgba, fixed.rgba) << "jitter moves DVR samples";
  r.jitter_seed = 5;
  r.jitter = true;
  EXPECT_NE(Render(s, r).value().rgba, a.rgba) << "another seed, another pattern";
  for (RenderMode mode : {RenderMode::kMip, RenderMode::kMinIp, RenderMode::kAverage}) {
    r.mode = mode;
    r.jitter = true;
    const RenderImage on = Render(s, r).value();
    r.jitter = false;
    const RenderImage off = Render(s, r).value();
    EXPECT_EQ(on.rgba, off.rgba) << RenderModeName(mode) << " never jitters";
    EXPECT_EQ(on.stats.samples, off.stats.samples) << RenderModeName(mode);
  }
}

TEST(RayJitter, SkippingStillChangesNoSample) {
  const Study s = SmoothShell(4);
  RenderRequest r = ShellView(true);
  r.width = r.height = 80;
  r.camera.azimuth_deg = 25;
  r.camera.elevation_deg = -15;
  r.want_depth = true;
  const RenderImage on = Render(s, r).value();
  r.skip_bricks = false;
  const RenderImage off = Render(s, r).value();
  EXPECT_EQ(on.rgba, off.rgba);
  EXPECT_EQ(on.depth, off.depth);
  EXPECT_GT(on.stats.bricks_skipped, 0);
}

// The rings (issue 19 item 9): with every ray starting on the same face, the skin is met at
// a phase of the step that changes slowly across the image - bands. Jittered, the same error
// is spread as fine noise. Against the CPU at a quarter step (jittered too, so its own
// residue favours neither), the jittered image must be closer, pixel for pixel (PSNR) and
// more so at the scale where rings are seen (a 7x7 box filter first).
TEST(RayJitter, OnASmoothShellTheJitteredImageIsCloserToTheOversampledReference) {
  const Study s = SmoothShell(19);
  RenderRequest fine = ShellView(true);
  fine.step /= 4;
  const RenderImage reference = Render(s, fine).value();
  const RenderImage jittered = Render(s, ShellView(true)).value();
  const RenderImage fixed = Render(s, ShellView(false)).value();
  if (const char* dir = std::getenv("VOXCAST_JITTER_PNG_DIR")) {
    (void)WriteImage(reference, std::string(dir) + "/shell_ref.png");
    (void)WriteImage(jittered, std::string(dir) + "/shell_jitter.png");
    (void)WriteImage(fixed, std::string(dir) + "/shell_fixed.png");
  }
  const double p_jit = Psnr(reference, jittered), p_fix = Psnr(reference, fixed);
  const double s_jit = SmoothedPsnr(reference, jittered, 3), s_fix = SmoothedPsnr(reference, fixed, 3);
  std::cout << "PSNR vs 4x oversampled: jittered " << p_jit << " dB, fixed start " << p_fix
            << " dB; after a 7x7 box filter: jittered " << s_jit << " dB, fixed start " << s_fix << " dB\n";
  EXPECT_GT(p_jit, p_fix);
  EXPECT_GT(s_jit, s_fix + 3) << "the fixed start's error is structured (rings); the jittered one averages out";
}

// The GL ray caster pastes in the same hash (kRayJitterGlsl): its jittered image is the
// CPU's jittered one, much closer to it than to the CPU's fixed-start image.
TEST(RayJitter, GlBackendsJitterLikeTheCpu) {
  const Study s = SmoothShell(8);
  RenderRequest r = ShellView(true);
  r.width = r.height = 96;
  r.camera.azimuth_deg = 20;
  r.camera.elevation_deg = 10;
  const RenderImage cpu_jittered = Render(s, r).value();
  r.jitter = false;
  const RenderImage cpu_fixed = Render(s, r).value();
  r.jitter = true;
  int tried = 0;
  for (const char* name : {"egl", "osmesa"}) {
    auto backend = LoadGlBackend(name);
    if (!backend.ok()) {
      std::cout << name << " unavailable here: " << backend.status().message() << "\n";
      continue;
    }
    ++tried;
    StudyBrickSource bricks(s);
    const RenderImage gl = (*backend)->Render(s, bricks, r).value();
    const double same = Psnr(cpu_jittered, gl), other = Psnr(cpu_fixed, gl);
    std::cout << name << ": PSNR against the CPU jittered " << same << " dB, fixed start " << other << " dB\n";
    EXPECT_GE(same, 40) << name;
    EXPECT_GT(same, other + 5) << name << ": the same per-pixel offsets";
  }
  if (tried == 0) GTEST_SKIP() << "no GL backend here";
}

}  // namespace
}  // namespace voxcast
