// GL KeyImage rendering and composition (thesis §2.2.2) against the CPU reference
// (keyimage_cpu.cc) on seeded synthetic KeyBlocks, for each GL backend that loads here.
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <iostream>
#include <limits>
#include <random>

#include <gtest/gtest.h>

#include "absl/strings/match.h"
#include "common/tf/transfer_function.h"
#include "server/render/gl_backend_loader.h"
#include "server/render/keyimage_ops.h"
#include "server/render/render_backend.h"
#include "server/render/view.h"

namespace voxcast {
namespace {

// A KeyBlock like CT (stored = HU + 1024) with its apron: soft tissue around a bright ball,
// a slope across the block and seeded noise, so gradients, shading and classification all
// vary.
std::vector<float> Block(std::array<int, 3> m, std::array<double, 3> centre, double radius, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> noise(-25, 25);
  const int A = kKeyImageApron;
  std::vector<float> v(static_cast<size_t>(m[0] + 2 * A) * (m[1] + 2 * A) * (m[2] + 2 * A));
  size_t i = 0;
  for (int z = -A; z < m[2] + A; ++z)
    for (int y = -A; y < m[1] + A; ++y)
      for (int x = -A; x < m[0] + A; ++x, ++i) {
        const double dx = x - centre[0], dy = y - centre[1], dz = z - centre[2];
        const double r2 = (dx * dx + dy * dy + dz * dz) / (radius * radius);
        const double hu = 40 + 900 * std::exp(-2 * r2) + 15 * x - 8 * z + noise(rng);
        v[i] = static_cast<float>(std::round(hu + 1024));
      }
  return v;
}

TransferFunction Tf() {
  return *TransferFunction::Create(TfSpace::kRescaled, {{-1000, {0, 0, 0, 0}},
                                                        {60, {0.9f, 0.5f, 0.4f, 0}},
                                                        {250, {0.95f, 0.7f, 0.5f, 0.12f}},
                                                        {600, {1.0f, 0.9f, 0.8f, 0.5f}},
                                                        {1200, {1, 1, 1, 0.95f}}});
}

struct Scene {
  Study study;  // geometry only
  KeyImageSetup setup;
};

// A study of `dims` voxels of anisotropic spacing, viewed at (azimuth, elevation).
Scene MakeScene(std::array<int, 3> block, double azimuth, double elevation, int size = 192, double zoom = 1.0,
                Dims dims = {64, 48, 40, 1}, bool shading = true) {
  Scene s;
  s.study = *Study::Create(dims, VoxelType::kI16);
  s.study.spacing = {0.8, 0.8, 1.25};
  s.study.rescale_intercept = -1024;
  RenderRequest& r = s.setup.request;
  r.width = r.height = size;
  r.camera.azimuth_deg = azimuth;
  r.camera.elevation_deg = elevation;
  r.camera.zoom = zoom;
  r.tf = Tf();
  r.step = 0.5;
  r.early_termination = 0.99;
  r.shading = shading;
  auto view = MakeView(s.study, r);
  EXPECT_TRUE(view.ok()) << view.status();
  s.setup.view = *view;
  s.setup.lut = std::make_shared<const TransferLut>(BakeForRendering(r, s.study, {0, 3000}));
  s.setup.block = block;
  CompleteKeyImageSetup(s.setup);
  return s;
}

double Dot(const Vec3d& a, const std::array<double, 3>& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

// The job of a block whose local origin sits at index point `origin`, that place being its
// first (as KeyImageRenderer picks phase and px0/py0), its rect covering the projected clip
// box with a pixel to spare on every side. The clip box is cut by the view box.
KeyImageJob Job(const KeyImageSetup& s, int slot, const std::vector<float>& voxels, std::array<double, 3> lo,
                std::array<double, 3> hi, std::array<double, 3> origin = {0, 0, 0}) {
  for (int a = 0; a < 3; ++a) {
    lo[a] = std::max(lo[a], s.view.box_lo[a] - origin[a]);
    hi[a] = std::min(hi[a], s.view.box_hi[a] - origin[a]);
  }
  double xmin = std::numeric_limits<double>::infinity(), xmax = -xmin, ymin = xmin, ymax = -xmin;
  for (int c = 0; c < 8; ++c) {
    const std::array<double, 3> p = {c & 1 ? hi[0] : lo[0], c & 2 ? hi[1] : lo[1], c & 4 ? hi[2] : lo[2]};
    xmin = std::min(xmin, Dot(s.proj_x, p));
    xmax = std::max(xmax, Dot(s.proj_x, p));
    ymin = std::min(ymin, Dot(s.proj_y, p));
    ymax = std::max(ymax, Dot(s.proj_y, p));
  }
  const double dx = s.image_x0 + Dot(s.proj_x, origin), dy = s.image_y0 + Dot(s.proj_y, origin);
  KeyImageJob j;
  j.slot = slot;
  j.voxels = voxels.data();
  j.clip_lo = lo;
  j.clip_hi = hi;
  j.phase_x = -dx - std::floor(-dx);
  j.phase_y = -dy - std::floor(-dy);
  j.x0 = static_cast<int>(std::floor(xmin - j.phase_x)) - 1;
  j.y0 = static_cast<int>(std::floor(ymin - j.phase_y)) - 1;
  j.w = static_cast<int>(std::ceil(xmax - j.phase_x)) + 1 - j.x0 + 1;
  j.h = static_cast<int>(std::ceil(ymax - j.phase_y)) + 1 - j.y0 + 1;
  j.px0 = static_cast<int>(std::lround(dx + j.x0 + j.phase_x));
  j.py0 = static_cast<int>(std::lround(dy + j.y0 + j.phase_y));
  j.origin = origin;
  return j;
}

std::array<double, 3> Full(const std::array<int, 3>& m) { return {m[0] - 0.5, m[1] - 0.5, m[2] - 0.5}; }
constexpr std::array<double, 3> kLo = {-0.5, -0.5, -0.5};

std::array<double, 3> At(const std::array<int, 3>& m, int bx, int by, int bz) {
  return {static_cast<double>(bx * m[0]), static_cast<double>(by * m[1]), static_cast<double>(bz * m[2])};
}

// The placement of a block whose local origin sits at index point `origin`, plus a shift.
KeyImagePlacement Place(const KeyImageSetup& s, int slot, std::array<double, 3> origin, double sx = 0, double sy = 0) {
  return {slot, s.image_x0 + Dot(s.proj_x, origin) + sx, s.image_y0 + Dot(s.proj_y, origin) + sy};
}

struct Diff {
  double max = 0, mean = 0;  // over all channels
  double max_channel[4] = {0, 0, 0, 0};
  double alpha_sum = 0;       // of the reference
  int64_t opaque = 0;         // reference pixels at or past early termination
};

Diff Compare(const RenderImage& ref, const RenderImage& test) {
  Diff d;
  EXPECT_EQ(ref.rgba.size(), test.rgba.size());
  if (ref.rgba.size() != test.rgba.size() || ref.rgba.empty()) return d;
  double sum = 0;
  for (size_t i = 0; i < ref.rgba.size(); ++i) {
    const double e = std::abs(static_cast<double>(ref.rgba[i]) - test.rgba[i]);
    if (!std::isfinite(test.rgba[i])) d.max = std::numeric_limits<double>::infinity();
    d.max = std::max(d.max, e);
    d.max_channel[i % 4] = std::max(d.max_channel[i % 4], e);
    sum += e;
    if (i % 4 == 3) {
      d.alpha_sum += ref.rgba[i];
      d.opaque += ref.rgba[i] >= 0.99f;
    }
  }
  d.mean = sum / static_cast<double>(ref.rgba.size());
  return d;
}

RenderImage Blank(const KeyImageSetup& s) {
  RenderImage img;
  img.width = s.request.width;
  img.height = s.request.height;
  img.rgba.assign(static_cast<size_t>(img.width) * img.height * 4, 0.0f);
  return img;
}

class GlKeyImages : public ::testing::TestWithParam<const char*> {
 public:
  void SetUp() override {
    auto b = LoadGlBackend(GetParam());
    if (!b.ok()) GTEST_SKIP() << GetParam() << " unavailable here: " << b.status().message();
    backend_ = *std::move(b);
    gl_ = backend_->keyimage_ops();
    ASSERT_NE(gl_, nullptr) << GetParam() << " offers no KeyImage ops";
    cpu_ = CreateCpuKeyImageOps(2);
  }

  // Both implementations: the same setup, jobs and placements; the images must agree.
  Diff RenderBoth(const KeyImageSetup& s, const std::vector<KeyImageJob>& jobs,
                  const std::vector<KeyImagePlacement>& placements, const char* what, bool reset = true) {
    if (reset) {
      EXPECT_TRUE(gl_->Reset(s).ok());
      EXPECT_TRUE(cpu_->Reset(s).ok());
    }
    absl::Status st = gl_->RenderKeyImages(jobs);
    EXPECT_TRUE(st.ok()) << st;
    st = cpu_->RenderKeyImages(jobs);
    EXPECT_TRUE(st.ok()) << st;
    return ComposeBoth(s, placements, what);
  }

  Diff ComposeBoth(const KeyImageSetup& s, const std::vector<KeyImagePlacement>& placements, const char* what) {
    RenderImage ref = Blank(s), img = Blank(s);
    absl::Status st = cpu_->Compose(placements, ref);
    EXPECT_TRUE(st.ok()) << st;
    st = gl_->Compose(placements, img);
    EXPECT_TRUE(st.ok()) << st;
    const Diff d = Compare(ref, img);
    std::cout << "[ " << GetParam() << " ] " << what << ": max |GL - CPU| " << d.max << " (r " << d.max_channel[0]
              << ", g " << d.max_channel[1] << ", b " << d.max_channel[2] << ", a " << d.max_channel[3]
              << "), mean " << d.mean << "; reference coverage " << d.alpha_sum << ", " << d.opaque
              << " pixels >= 0.99\n";
    EXPECT_LE(d.max, 2e-3) << what;
    EXPECT_LE(d.mean, 2e-4) << what;
    return d;
  }

  std::unique_ptr<RenderBackend> backend_;
  KeyImageOps* gl_ = nullptr;
  std::unique_ptr<KeyImageOps> cpu_;
};

// Full and clipped boxes of two blocks, one cut by the view box, each composed at its first
// place (where the KeyImage holds the final image's rays), elsewhere on the block grid, at
// sub-pixel shifts and on top of each other.
void CheckScene(GlKeyImages& t, const KeyImageSetup& s, const char* what, Diff* out = nullptr) {
  const std::array<int, 3> m = s.block;
  const auto a = Block(m, {m[0] * 0.45, m[1] * 0.55, m[2] * 0.5}, m[0] * 0.35, 1);
  const auto b = Block(m, {m[0] * 0.9, m[1] * 0.2, m[2] * 0.7}, m[0] * 0.6, 2);
  const std::array<double, 3> full = Full(m);
  const std::array<double, 3> clip_lo = {m[0] * 0.2 - 0.5, -0.5, std::floor(m[2] * 0.3) - 0.5};
  const std::array<double, 3> clip_hi = {m[0] * 0.8 - 0.5, std::floor(m[1] * 0.6) - 0.5, m[2] - 0.5};
  // The study is 64 x 48 x 40 voxels: the last origin's block sticks out of it.
  const std::array<std::array<double, 3>, 4> first = {At(m, 0, 0, 0), At(m, 1, 1, 0), At(m, 2, 0, 1),
                                                      {64.0 - m[0], 48.0 - m[1] / 2, 40.0 - m[2] / 2}};
  std::vector<KeyImageJob> jobs = {Job(s, 0, a, kLo, full, first[0]), Job(s, 1, a, clip_lo, clip_hi, first[1]),
                                   Job(s, 2, b, kLo, full, first[2]), Job(s, 3, b, kLo, full, first[3])};
  std::vector<KeyImagePlacement> places;
  for (int k = 0; k < 4; ++k) places.push_back(Place(s, k, first[k]));
  int k = 0;
  for (int z = 0; z < 2; ++z)
    for (int y = 0; y < 2; ++y)
      for (int x = 0; x < 3; ++x, ++k) places.push_back(Place(s, k % 4, At(m, x, y, z)));
  places.push_back(Place(s, 0, first[0], 3.37, -2.81));
  places.push_back(Place(s, 2, first[2], -5.5, 4.25));
  places.push_back(Place(s, 1, first[1], 0.013, 0.987));
  places.push_back(Place(s, 3, first[3], 1e-8, -3e-7));  // within the snapping of the first place
  for (int i = 0; i < 6; ++i) places.push_back(Place(s, 3 - i % 4, first[0], 1.7 * i - 4.1, -1.3 * i + 3.3));
  const Diff d = t.RenderBoth(s, jobs, places, what);
  EXPECT_GT(d.alpha_sum, 100) << what << ": the scene should not be empty";
  if (out) *out = d;
}

TEST_P(GlKeyImages, MatchesCpuOblique) {
  Diff d;
  CheckScene(*this, MakeScene({16, 16, 16}, 30, 20).setup, "oblique 16^3", &d);
  EXPECT_GT(d.opaque, 0) << "early termination in composition is not exercised";
}

TEST_P(GlKeyImages, MatchesCpuAxisAligned) {
  CheckScene(*this, MakeScene({16, 16, 16}, 0, 0).setup, "axis-aligned 16^3");
  CheckScene(*this, MakeScene({16, 16, 16}, 90, 0, 160).setup, "side 16^3");
}

TEST_P(GlKeyImages, MatchesCpuAnisotropicBlock) {
  CheckScene(*this, MakeScene({8, 12, 5}, 30, 20).setup, "oblique 8x12x5");
  CheckScene(*this, MakeScene({8, 12, 5}, -65, -35, 200, 1.7).setup, "steep 8x12x5, zoom 1.7");
}

TEST_P(GlKeyImages, MatchesCpuWithoutShading) {
  CheckScene(*this, MakeScene({16, 16, 16}, 30, 20, 160, 1.0, {64, 48, 40, 1}, false).setup, "unshaded 16^3");
}

TEST_P(GlKeyImages, OverwriteAndRelease) {
  const KeyImageSetup s = MakeScene({16, 16, 16}, 30, 20).setup;
  const auto a = Block(s.block, {7, 8, 8}, 5, 3), b = Block(s.block, {3, 12, 4}, 9, 4);
  const std::vector<KeyImagePlacement> places = {Place(s, 0, {0, 0, 0}), Place(s, 1, {16, 0, 0}, 0.4, 0.2),
                                                 Place(s, 0, {0, 16, 0}, -0.25, 0.5)};
  RenderBoth(s, {Job(s, 0, a, kLo, Full(s.block)), Job(s, 1, b, kLo, Full(s.block))}, places, "before overwrite");
  const uint64_t held = gl_->resident_bytes();
  EXPECT_GT(held, 0u);
  // Slot 0 now holds another block and box; slot 1 is released and its tile reused.
  gl_->Release(1);
  cpu_->Release(1);
  EXPECT_LT(gl_->resident_bytes(), held);
  RenderImage img = Blank(s);
  const absl::Status gone = gl_->Compose(places, img);
  EXPECT_TRUE(absl::IsInvalidArgument(gone)) << gone;
  EXPECT_TRUE(absl::StrContains(gone.message(), "slot 1")) << gone;
  RenderBoth(s, {Job(s, 0, b, {1.5, -0.5, 3.5}, {12.5, 9.5, 15.5}, {16, 16, 0}), Job(s, 2, a, kLo, Full(s.block))},
             {Place(s, 0, {0, 0, 0}), Place(s, 2, {16, 0, 0}, 0.4, 0.2), Place(s, 0, {0, 16, 0}, -0.25, 0.5)},
             "after overwrite", /*reset=*/false);
  // A slot given twice in one call is refused by both.
  EXPECT_TRUE(absl::IsInvalidArgument(
      gl_->RenderKeyImages({Job(s, 5, a, kLo, Full(s.block)), Job(s, 5, b, kLo, Full(s.block))})));
  EXPECT_TRUE(absl::IsInvalidArgument(
      cpu_->RenderKeyImages({Job(s, 5, a, kLo, Full(s.block)), Job(s, 5, b, kLo, Full(s.block))})));
  ASSERT_TRUE(gl_->RenderKeyImages({Job(s, 5, b, kLo, Full(s.block))}).ok());
  ASSERT_TRUE(cpu_->RenderKeyImages({Job(s, 5, b, kLo, Full(s.block))}).ok());
  ComposeBoth(s, {Place(s, 5, {0, 0, 0}, 0.5, 0.5)}, "slot given once");
  gl_->Release(0);
  gl_->Release(2);
  gl_->Release(5);
  gl_->Release(7);  // never held: nothing happens
  EXPECT_EQ(gl_->resident_bytes(), 0u);
  ASSERT_TRUE(gl_->Reset(s).ok());
  EXPECT_EQ(gl_->resident_bytes(), 0u);
}

TEST_P(GlKeyImages, RefusesMalformedJobs) {
  const KeyImageSetup s = MakeScene({16, 16, 16}, 30, 20).setup;
  ASSERT_TRUE(gl_->Reset(s).ok());
  const auto a = Block(s.block, {7, 8, 8}, 5, 3);
  KeyImageJob good = Job(s, 4, a, kLo, Full(s.block));
  KeyImageJob no_voxels = good, no_width = good, negative = good, huge = good;
  no_voxels.voxels = nullptr;
  no_width.w = 0;
  negative.slot = -3;
  huge.w = huge.h = 1 << 13;
  for (const KeyImageJob& bad : {no_voxels, no_width, negative, huge}) {
    const absl::Status st = gl_->RenderKeyImages({good, bad});
    EXPECT_TRUE(absl::IsInvalidArgument(st)) << st;
    EXPECT_TRUE(absl::StrContains(st.message(), absl::StrCat("slot ", bad.slot))) << st;
  }
  // Nothing of a refused call is kept.
  EXPECT_EQ(gl_->resident_bytes(), 0u);
  RenderImage img = Blank(s);
  EXPECT_TRUE(absl::IsInvalidArgument(gl_->Compose({Place(s, 4, {0, 0, 0})}, img)));
  // A rect beyond an atlas page is refused too, as resource exhaustion.
  KeyImageJob wide = good;
  wide.w = 1 << 14;
  wide.h = 16;
  EXPECT_TRUE(absl::IsResourceExhausted(gl_->RenderKeyImages({wide})));
  EXPECT_TRUE(gl_->RenderKeyImages({good}).ok());
  EXPECT_TRUE(gl_->Compose({Place(s, 4, {0, 0, 0})}, img).ok());
}

// Big KeyImages (a deep zoom) fill an atlas layer; the next ones grow the atlas, and the
// earlier ones must survive the copy.
TEST_P(GlKeyImages, AtlasGrowsAndKeepsItsKeyImages) {
  const KeyImageSetup s = MakeScene({16, 16, 16}, 30, 20, 512, 9, {64, 48, 40, 1}, false).setup;
  const auto a = Block(s.block, {7, 8, 8}, 5, 3), b = Block(s.block, {3, 12, 4}, 9, 4);
  std::vector<KeyImageJob> first, second;
  for (int i = 0; i < 4; ++i) {
    // Thin slabs keep the rays short (the test is about storage, not sampling).
    const double z = 2.5 + 3 * i;
    first.push_back(Job(s, i, i % 2 ? a : b, {-0.5, -0.5, z}, {15.5, 15.5, z + 1}, {24, 16, 12}));
    second.push_back(Job(s, 4 + i, i % 2 ? b : a, {-0.5, -0.5, z + 1}, {15.5, 15.5, z + 2}, {24, 16, 12}));
  }
  ASSERT_GT(first[0].w, 600) << "KeyImages meant to be large";
  std::vector<KeyImagePlacement> places;
  for (int i = 0; i < 8; ++i) places.push_back(Place(s, i, {24, 16, 12}, -220.0 + 61.3 * i, -150.0 + 41.7 * i));
  RenderBoth(s, first, {places.begin(), places.begin() + 4}, "first layer");
  RenderBoth(s, second, places, "after atlas growth", /*reset=*/false);
}

INSTANTIATE_TEST_SUITE_P(Backends, GlKeyImages, ::testing::Values("egl", "osmesa"),
                         [](const auto& info) { return std::string(info.param); });

// Not a test: times 500 KeyImages of 16^3 and 1000 placements at 512x512 on each backend
// and on the CPU. Run with --gtest_also_run_disabled_tests --gtest_filter=*Timing*.
TEST(GlKeyImagesTiming, DISABLED_Timing) {
  const KeyImageSetup s = MakeScene({16, 16, 16}, 30, 20, 512, 1.0, {256, 256, 160, 1}).setup;
  std::vector<std::vector<float>> pool;
  for (int i = 0; i < 16; ++i) pool.push_back(Block(s.block, {3.0 + i % 9, 12.0 - i % 7, 8}, 4 + i % 6, 10 + i));
  std::vector<KeyImageJob> jobs;
  std::mt19937 rng(7);
  auto random_origin = [&] {
    return std::array<double, 3>{double(rng() % 16 * 16), double(rng() % 16 * 16), double(rng() % 10 * 16)};
  };
  for (int i = 0; i < 500; ++i) jobs.push_back(Job(s, i, pool[i % pool.size()], kLo, Full(s.block), random_origin()));
  std::vector<KeyImagePlacement> places;
  for (int i = 0; i < 1000; ++i) places.push_back(Place(s, static_cast<int>(rng() % 500), random_origin()));
  auto time = [&](KeyImageOps& ops, const char* name) {
    ASSERT_TRUE(ops.Reset(s).ok());
    auto t0 = std::chrono::steady_clock::now();
    ASSERT_TRUE(ops.RenderKeyImages(jobs).ok());
    RenderImage img = Blank(s);
    auto t1 = std::chrono::steady_clock::now();
    ASSERT_TRUE(ops.Compose(places, img).ok());
    auto t2 = std::chrono::steady_clock::now();
    img = Blank(s);
    ASSERT_TRUE(ops.Compose(places, img).ok());
    auto t3 = std::chrono::steady_clock::now();
    auto ms = [](auto a, auto b) { return std::chrono::duration<double, std::milli>(b - a).count(); };
    std::cout << name << ": render 500 KeyImages " << ms(t0, t1) << " ms, compose 1000 placements " << ms(t1, t2)
              << " ms (again " << ms(t2, t3) << " ms), " << ops.resident_bytes() / 1024 << " KiB held\n";
  };
  auto cpu = CreateCpuKeyImageOps(0);
  time(*cpu, "cpu");
  for (const char* which : {"egl", "osmesa"}) {
    auto b = LoadGlBackend(which);
    if (!b.ok()) continue;
    time(*(*b)->keyimage_ops(), which);
  }
}

}  // namespace
}  // namespace voxcast
