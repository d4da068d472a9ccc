// Multiplanar reading (common/mpr): edge labels, grey windows, plane resolution, sampling
// against stored voxels and an analytic phantom, slabs, measurement.
#include <cmath>
#include <numbers>

#include "common/mpr/orientation.h"
#include "common/mpr/slice.h"
#include "common/mpr/window.h"
#include "gtest/gtest.h"

namespace voxcast::mpr {
namespace {

TEST(Orientation, LettersFromDirectionCosines) {
  EXPECT_EQ(PatientDirectionLabel({1, 0, 0}), "L");
  EXPECT_EQ(PatientDirectionLabel({-1, 0, 0}), "R");
  EXPECT_EQ(PatientDirectionLabel({0, -1, 0}), "A");
  EXPECT_EQ(PatientDirectionLabel({0, 2, 0}), "P");
  EXPECT_EQ(PatientDirectionLabel({0, 0, 1}), "S");
  EXPECT_EQ(PatientDirectionLabel({0, 0, -3}), "I");
  // 45 degrees: both, ties in axis order; the stronger first otherwise.
  EXPECT_EQ(PatientDirectionLabel({1, -1, 0}), "LA");
  EXPECT_EQ(PatientDirectionLabel({-0.5, 0.8, 0}), "PR");
  // A tilt of 10 degrees (sin = 0.17) keeps one letter; 30 degrees (0.5) adds the second.
  const double t10 = 10 * std::numbers::pi / 180, t30 = 30 * std::numbers::pi / 180;
  EXPECT_EQ(PatientDirectionLabel({std::cos(t10), 0, std::sin(t10)}), "L");
  EXPECT_EQ(PatientDirectionLabel({std::cos(t30), 0, -std::sin(t30)}), "LI");
  EXPECT_EQ(PatientDirectionLabel({1, 1, 1}), "LPS");
  EXPECT_EQ(PatientDirectionLabel({0, 0, 0}), "");
  EXPECT_EQ(PatientDirectionLabel({NAN, 0, 0}), "");
  const EdgeLabels e = EdgeLabelsOf({1, 0, 0}, {0, 1, 0});  // radiological axial
  EXPECT_EQ(e, (EdgeLabels{"R", "L", "A", "P"}));
}

TEST(Window, DicomLinearVoiByHand) {
  const Window w{400, 40};
  // Black up to c - 0.5 - (w-1)/2 = -160, white above c - 0.5 + (w-1)/2 = 239.
  EXPECT_EQ(VoiLinear8(-1000, w), 0);
  EXPECT_EQ(VoiLinear8(-160, w), 0);
  EXPECT_EQ(VoiLinear8(-159.9, w), 0);  // ((-199.4 / 399) + 0.5) * 255 = 0.064
  EXPECT_EQ(VoiLinear8(40, w), 128);    // (0.5 / 399 + 0.5) * 255 = 127.82
  EXPECT_EQ(VoiLinear8(239, w), 255);   // (199.5 / 399 + 0.5) * 255 = 255
  EXPECT_EQ(VoiLinear8(239.5, w), 255);
  EXPECT_EQ(VoiLinear8(NAN, w), 0);
  // Width 1: a threshold at c - 0.5.
  EXPECT_EQ(VoiLinear8(9.5, Window{1, 10}), 0);
  EXPECT_EQ(VoiLinear8(9.51, Window{1, 10}), 255);
  // The table over stored values with a rescale: stored s is s * 2 - 1024.
  const std::vector<uint8_t> t = VoiTable(w, 2, -1024, 400, 700);
  for (int64_t s = 400; s <= 700; ++s) EXPECT_EQ(t[s - 400], VoiLinear8(s * 2.0 - 1024, w)) << s;
}

TEST(Window, PresetsAndPercentiles) {
  absl::StatusOr<WindowPreset> lung = FindWindowPreset("lung", "CT");
  ASSERT_TRUE(lung.ok());
  EXPECT_EQ(lung->width, 1500);
  EXPECT_EQ(lung->centre, -600);
  EXPECT_FALSE(FindWindowPreset("lung", "MR").ok());  // HU on an MR study
  EXPECT_TRUE(FindWindowPreset("auto", "MR").ok());
  absl::StatusOr<WindowPreset> bad = FindWindowPreset("lungs", "CT");
  ASSERT_FALSE(bad.ok());
  EXPECT_NE(bad.status().message().find("mediastinum"), std::string::npos);
  for (const char* name : {"mediastinum", "bone", "brain", "abdomen", "liver"}) {
    EXPECT_TRUE(FindWindowPreset(name, "ct").ok()) << name;
  }
  // 0..100 (n = 101): the 1st percentile has nearest rank ceil(1.01) = 2 (the value 1), the
  // 99th ceil(99.99) = 100 (the value 99).
  std::vector<float> v;
  for (int i = 100; i >= 0; --i) v.push_back(static_cast<float>(i));
  v.push_back(NAN);
  const std::optional<Window> w = PercentileWindow(v);
  ASSERT_TRUE(w.has_value());
  EXPECT_EQ(VoiLinear8(1, *w), 0);
  EXPECT_EQ(VoiLinear8(99, *w), 255);
  EXPECT_EQ(VoiLinear8(50, *w), 128);
  // Constant values: width 1, never a division by zero.
  const std::optional<Window> c = PercentileWindow(std::vector<float>(10, 7.0f));
  ASSERT_TRUE(c.has_value());
  EXPECT_EQ(c->width, 1);
  EXPECT_FALSE(PercentileWindow({NAN, NAN}).has_value());
  // The slice defaults: CT abdomen, MR the percentiles of what is shown.
  EXPECT_EQ(*DefaultSliceWindow("CT", {}), (Window{400, 50}));
  EXPECT_EQ(*DefaultSliceWindow("MR", v), *w);
}

// x fastest, value = x + 100 y + 10000 z (distinct per voxel), int16.
Study IndexPhantom(Dims d, std::array<double, 3> spacing, std::array<double, 9> direction = {1, 0, 0, 0, 1, 0, 0, 0, 1}) {
  Study s = *Study::Create(d, VoxelType::kF32);
  std::span<float> f = s.Frame<float>(0);
  for (int64_t z = 0; z < d.z; ++z)
    for (int64_t y = 0; y < d.y; ++y)
      for (int64_t x = 0; x < d.x; ++x) f[s.Index(x, y, z)] = static_cast<float>(x + 100 * y + 10000 * z);
  s.spacing = spacing;
  s.direction = direction;
  s.origin = {-20, 13, 7};
  return s;
}

PlaneSpec Named(NamedPlane p, int64_t index) {
  PlaneSpec s;
  s.named = p;
  s.index = index;
  return s;
}

TEST(Slice, AxialAtNativeSpacingIsTheStoredVoxelsThroughBricksAndVoxels) {
  const Dims d{37, 29, 11, 1};  // not brick multiples
  const Study s = IndexPhantom(d, {0.7, 0.9, 2.5});
  StudyBrickSource bricks(s);
  for (int64_t k : {0, 5, 10}) {
    absl::StatusOr<SlicePlane> p = ResolvePlane(s, Named(NamedPlane::kAxial, k));
    ASSERT_TRUE(p.ok()) << p.status();
    EXPECT_EQ(p->width, 37);
    EXPECT_EQ(p->height, 29);
    EXPECT_DOUBLE_EQ(p->column_mm, 0.7);
    EXPECT_DOUBLE_EQ(p->row_mm, 0.9);
    EXPECT_EQ(p->edges(), (EdgeLabels{"R", "L", "A", "P"}));
    absl::StatusOr<SliceSamples> a = SampleSlice(*p, bricks, 0);
    absl::StatusOr<SliceSamples> b = SampleSlice(*p, s, 0, WholeFrame(d), d);
    ASSERT_TRUE(a.ok() && b.ok());
    EXPECT_EQ(a->bricks_needed, 2);  // 37 x 29 x 11 is two bricks wide, one high and deep
    for (int r = 0; r < 29; ++r)
      for (int c = 0; c < 37; ++c) {
        const float want = static_cast<float>(c + 100 * r + 10000 * k);
        ASSERT_EQ(a->stored[r * 37 + c], want) << c << "," << r << "," << k;
        ASSERT_EQ(b->stored[r * 37 + c], want) << c << "," << r << "," << k;
      }
    // The pixel centres are the voxel centres in patient mm.
    const Vec3 p00 = p->PixelToPatient(0, 0), v00 = IndexToPatient(s, {0, 0, static_cast<double>(k)});
    for (int a2 = 0; a2 < 3; ++a2) EXPECT_NEAR(p00[a2], v00[a2], 1e-12);
  }
}

TEST(Slice, OnlyTheBricksTheSliceCrossesAreRead) {
  const Dims d{64, 64, 64, 1};
  const Study s = IndexPhantom(d, {1, 1, 1});
  StudyBrickSource bricks(s);
  absl::StatusOr<SlicePlane> p = ResolvePlane(s, Named(NamedPlane::kAxial, 40));
  ASSERT_TRUE(p.ok());
  const std::vector<uint8_t> flags = BricksCrossed(*p, bricks.layout());
  int n = 0;
  for (int64_t b = 0; b < bricks.layout().count(); ++b) n += flags[b];
  EXPECT_EQ(n, 4);  // the 2 x 2 bricks of the upper layer
  absl::StatusOr<SliceSamples> a = SampleSlice(*p, bricks, 0);
  ASSERT_TRUE(a.ok());
  EXPECT_EQ(bricks.loads(), 4);
  EXPECT_EQ(VoxelsCrossed(*p, d), (Box{{0, 0, 40}, {64, 64, 41}}));
}

TEST(Slice, FlippedAcquisitionIsShownUnflipped) {
  // +i points to the patient's right, +j anterior: the stored order is mirrored both ways.
  const Dims d{20, 15, 4, 1};
  const Study s = IndexPhantom(d, {1, 1, 3}, {-1, 0, 0, 0, -1, 0, 0, 0, 1});
  absl::StatusOr<SlicePlane> p = ResolvePlane(s, Named(NamedPlane::kAxial, 2));
  ASSERT_TRUE(p.ok());
  EXPECT_EQ(p->edges(), (EdgeLabels{"R", "L", "A", "P"}));
  absl::StatusOr<SliceSamples> a = SampleSlice(*p, s, 0, WholeFrame(d), d);
  ASSERT_TRUE(a.ok());
  for (int r = 0; r < 15; ++r)
    for (int c = 0; c < 20; ++c) ASSERT_EQ(a->stored[r * 20 + c], (19 - c) + 100 * (14 - r) + 20000) << c << "," << r;
}

TEST(Slice, CoronalAndSagittalFollowTheReadingConvention) {
  const Dims d{12, 10, 8, 1};
  const Study s = IndexPhantom(d, {0.5, 0.5, 2});
  absl::StatusOr<SlicePlane> cor = ResolvePlane(s, Named(NamedPlane::kCoronal, 3));
  ASSERT_TRUE(cor.ok());
  EXPECT_EQ(cor->edges(), (EdgeLabels{"R", "L", "S", "I"}));
  EXPECT_EQ(cor->width, 12);
  EXPECT_EQ(cor->height, 8);
  EXPECT_DOUBLE_EQ(cor->row_mm, 2);
  absl::StatusOr<SliceSamples> c = SampleSlice(*cor, s, 0, WholeFrame(d), d);
  ASSERT_TRUE(c.ok());
  // Row 0 is the most superior slice (k = 7).
  EXPECT_EQ(c->stored[0], 0 + 300 + 70000);
  EXPECT_EQ(c->stored[7 * 12 + 11], 11 + 300 + 0);
  absl::StatusOr<SlicePlane> sag = ResolvePlane(s, Named(NamedPlane::kSagittal, 5));
  ASSERT_TRUE(sag.ok());
  EXPECT_EQ(sag->edges(), (EdgeLabels{"A", "P", "S", "I"}));
  absl::StatusOr<SliceSamples> g = SampleSlice(*sag, s, 0, WholeFrame(d), d);
  ASSERT_TRUE(g.ok());
  EXPECT_EQ(g->width, 10);
  EXPECT_EQ(g->stored[0], 5 + 0 + 70000);  // anterior (j = 0) left, superior top
}

TEST(Slice, SlabCombinesSamplesAlongTheNormal) {
  const Dims d{8, 8, 9, 1};
  const Study s = IndexPhantom(d, {1, 1, 2});
  PlaneSpec spec = Named(NamedPlane::kAxial, 4);
  spec.slab_mm = 6;  // three slices, 2 mm apart
  for (auto [mode, want] : {std::pair{SlabMode::kAverage, 40000.0f}, {SlabMode::kMip, 50000.0f}, {SlabMode::kMinIp, 30000.0f}}) {
    spec.mode = mode;
    absl::StatusOr<SlicePlane> p = ResolvePlane(s, spec);
    ASSERT_TRUE(p.ok());
    EXPECT_EQ(p->slab_samples, 3);
    absl::StatusOr<SliceSamples> a = SampleSlice(*p, s, 0, WholeFrame(d), d);
    ASSERT_TRUE(a.ok());
    EXPECT_EQ(a->stored[0], want);
  }
  // A slab reaching past the volume combines the samples inside it only.
  spec = Named(NamedPlane::kAxial, 8);
  spec.slab_mm = 6;
  spec.mode = SlabMode::kAverage;
  absl::StatusOr<SlicePlane> p = ResolvePlane(s, spec);
  absl::StatusOr<SliceSamples> a = SampleSlice(*p, s, 0, WholeFrame(d), d);
  ASSERT_TRUE(a.ok());
  EXPECT_EQ(a->stored[0], 75000.0f);  // (70000 + 80000) / 2
}

// f(p) = 3 px - 2 py + 0.5 pz + 7 in patient mm: trilinear interpolation reproduces a linear
// function exactly, so every oblique sample must equal it.
TEST(Slice, ObliqueTrilinearMatchesAnAnalyticLinearField) {
  const Dims d{40, 36, 20, 1};
  const double t = 30 * std::numbers::pi / 180;
  // Rows and columns turned 30 degrees about z; anisotropic spacing.
  Study s = *Study::Create(d, VoxelType::kF32);
  s.spacing = {0.8, 1.1, 2.0};
  s.direction = {std::cos(t), -std::sin(t), 0, std::sin(t), std::cos(t), 0, 0, 0, 1};
  s.origin = {5, -3, 11};
  auto field = [](const Vec3& p) { return 3 * p[0] - 2 * p[1] + 0.5 * p[2] + 7; };
  std::span<float> f = s.Frame<float>(0);
  for (int64_t z = 0; z < d.z; ++z)
    for (int64_t y = 0; y < d.y; ++y)
      for (int64_t x = 0; x < d.x; ++x)
        f[s.Index(x, y, z)] = static_cast<float>(field(IndexToPatient(s, {double(x), double(y), double(z)})));
  PlaneSpec spec;
  spec.normal = {0.3, -0.5, 0.8};
  spec.up = {0, -1, 0.2};
  spec.pixel_mm = 0.6;
  spec.width = 64;
  spec.height = 48;
  absl::StatusOr<SlicePlane> p = ResolvePlane(s, spec);
  ASSERT_TRUE(p.ok()) << p.status();
  StudyBrickSource bricks(s);
  absl::StatusOr<SliceSamples> a = SampleSlice(*p, bricks, 0);
  absl::StatusOr<SliceSamples> b = SampleSlice(*p, s, 0, WholeFrame(d), d);
  ASSERT_TRUE(a.ok() && b.ok());
  int inside = 0;
  for (int r = 0; r < p->height; ++r)
    for (int c = 0; c < p->width; ++c) {
      const float va = a->stored[r * p->width + c], vb = b->stored[r * p->width + c];
      const Vec3 q = p->PixelToPatient(c, r);
      const Vec3 idx = PatientToIndex(s, q);
      // Clamped edge samples (within half a voxel outside the centres) are not linear.
      const bool strictly = idx[0] >= 0 && idx[1] >= 0 && idx[2] >= 0 && idx[0] <= d.x - 1 && idx[1] <= d.y - 1 &&
                            idx[2] <= d.z - 1;
      if (!strictly) continue;
      ++inside;
      ASSERT_NEAR(va, field(q), 2e-3 * std::max(1.0, std::abs(field(q)))) << c << "," << r;
      ASSERT_EQ(va, vb);
      // A sample at the same point agrees.
      ASSERT_NEAR(SampleAt(s, 0, idx), va, 1e-3);
    }
  EXPECT_GT(inside, 1000);
  // The plane's axes: unit, orthogonal, normal = right x down along the requested normal.
  EXPECT_NEAR(p->right[0] * p->down[0] + p->right[1] * p->down[1] + p->right[2] * p->down[2], 0, 1e-12);
  const double nl = std::sqrt(0.09 + 0.25 + 0.64);
  EXPECT_NEAR(p->normal[2], 0.8 / nl, 1e-12);
}

TEST(Measure, DistanceAndAreaUseSpacingAndDirectionCosines) {
  const Dims d{50, 40, 10, 1};
  const double t = 20 * std::numbers::pi / 180;
  for (std::array<double, 9> dir : {std::array<double, 9>{1, 0, 0, 0, 1, 0, 0, 0, 1},
                                    {std::cos(t), 0, std::sin(t), 0, 1, 0, -std::sin(t), 0, std::cos(t)}}) {
    const Study s = IndexPhantom(d, {0.7, 0.9, 2.5}, dir);
    absl::StatusOr<SlicePlane> ax = ResolvePlane(s, Named(NamedPlane::kAxial, 3));
    ASSERT_TRUE(ax.ok());
    EXPECT_NEAR(PathLengthMm({ax->PixelToPatient(0, 0), ax->PixelToPatient(10, 0)}), 7.0, 1e-12);
    EXPECT_NEAR(PathLengthMm({ax->PixelToPatient(0, 0), ax->PixelToPatient(0, 10)}), 9.0, 1e-12);
    EXPECT_NEAR(PathLengthMm({ax->PixelToPatient(0, 0), ax->PixelToPatient(3, 4)}), std::hypot(2.1, 3.6), 1e-12);
    absl::StatusOr<double> area = PolygonAreaMm2({ax->PixelToPatient(0, 0), ax->PixelToPatient(10, 0),
                                                  ax->PixelToPatient(10, 10), ax->PixelToPatient(0, 10)});
    ASSERT_TRUE(area.ok());
    EXPECT_NEAR(*area, 63.0, 1e-9);
    // A right triangle: half of 7 x 9.
    EXPECT_NEAR(*PolygonAreaMm2({ax->PixelToPatient(0, 0), ax->PixelToPatient(10, 0), ax->PixelToPatient(0, 10)}), 31.5,
                1e-9);
    // Coronal rows run along k: 4 rows are 10 mm.
    absl::StatusOr<SlicePlane> cor = ResolvePlane(s, Named(NamedPlane::kCoronal, 3));
    ASSERT_TRUE(cor.ok());
    EXPECT_NEAR(PathLengthMm({cor->PixelToPatient(2, 1), cor->PixelToPatient(2, 5)}), 10.0, 1e-12);
    // Pixel <-> patient round trip.
    const std::array<double, 2> px = cor->PatientToPixel(cor->PixelToPatient(3.25, 6.5));
    EXPECT_NEAR(px[0], 3.25, 1e-12);
    EXPECT_NEAR(px[1], 6.5, 1e-12);
  }
  EXPECT_FALSE(PolygonAreaMm2({{0, 0, 0}, {1, 0, 0}}).ok());
}

TEST(Slice, BadPlanesAreRefusedNamingTheField) {
  const Study s = IndexPhantom({8, 8, 4, 1}, {1, 1, 1});
  absl::StatusOr<SlicePlane> p = ResolvePlane(s, Named(NamedPlane::kAxial, 4));
  ASSERT_FALSE(p.ok());
  EXPECT_NE(p.status().message().find("index 4"), std::string::npos);
  EXPECT_FALSE(ResolvePlane(s, Named(NamedPlane::kSagittal, -1)).ok());
  PlaneSpec o;
  o.normal = {0, 0, 0};
  EXPECT_NE(ResolvePlane(s, o).status().message().find("normal"), std::string::npos);
  o.normal = {0, 0, 1};
  o.up = {0, 0, 2};
  EXPECT_NE(ResolvePlane(s, o).status().message().find("parallel"), std::string::npos);
  o.up = {0, 1, 0};
  o.pixel_mm = -1;
  EXPECT_FALSE(ResolvePlane(s, o).ok());
  o.pixel_mm = 1e-6;  // a cover at this spacing passes the edge limit
  EXPECT_NE(ResolvePlane(s, o).status().message().find("pixel_mm"), std::string::npos);
  o.pixel_mm = 0;
  o.slab_mm = NAN;
  EXPECT_FALSE(ResolvePlane(s, o).ok());
  o.slab_mm = 0;
  o.centre = Vec3{NAN, 0, 0};
  EXPECT_FALSE(ResolvePlane(s, o).ok());
  // A plane outside the volume samples nothing: every pixel is outside (NaN), no brick read.
  o.centre = Vec3{0, 0, 500};
  o.width = o.height = 16;
  absl::StatusOr<SlicePlane> far = ResolvePlane(s, o);
  ASSERT_TRUE(far.ok());
  StudyBrickSource bricks(s);
  absl::StatusOr<SliceSamples> a = SampleSlice(*far, bricks, 0);
  ASSERT_TRUE(a.ok());
  EXPECT_EQ(bricks.loads(), 0);
  for (float v : a->stored) ASSERT_TRUE(std::isnan(v));
}

}  // namespace
}  // namespace voxcast::mpr
