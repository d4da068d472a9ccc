// The camera's framing and named views (server/render/view.h, Camera in render_types.h) on
// seeded phantoms with known answers: an opaque object in a known sub-box of a larger
// transparent volume, with anisotropic spacing and a permuted, flipped grid, so the fit's
// extent in pixels is known analytically; markers at the patient's left, anterior and
// superior sides that each named view must show on the side radiologists expect.
#include <algorithm>
#include <cmath>
#include <optional>
#include <tuple>

#include <gtest/gtest.h>

#include "common/tf/transfer_function.h"
#include "common/volume/bricks.h"
#include "server/api/render_flags.h"
#include "server/api/requests.h"
#include "server/render/cpu_raycaster.h"
#include "server/render/render_backend.h"
#include "server/render/view.h"

namespace voxcast {
namespace {

// Index x runs to the patient's right (-x in LPS), index y to superior (+z), index z to
// posterior (+y): a proper rotation that is neither identity nor a plain flip.
constexpr std::array<double, 9> kPermutedFlipped = {-1, 0, 0, 0, 0, 1, 0, 1, 0};

// Value 1000 in the inclusive voxel box [lo, hi] (frame t), 0 elsewhere.
void Fill(Study& s, int64_t t, std::array<int64_t, 3> lo, std::array<int64_t, 3> hi, int16_t value) {
  auto f = s.Frame<int16_t>(t);
  for (int64_t z = lo[2]; z <= hi[2]; ++z)
    for (int64_t y = lo[1]; y <= hi[1]; ++y)
      for (int64_t x = lo[0]; x <= hi[0]; ++x) f[s.Index(x, y, z)] = value;
}

// 224 x 64 x 64 voxels of 0.8 x 1.5 x 1.0 mm; the object is voxels [33, 191] x [33, 63] x
// [33, 63]: bricks 1..5 along x and brick 1 along y and z are visible (brick b reads voxels
// 32b .. 32b + 32, so brick 0 never sees voxel 33 and brick 6 never sees 191), whose samples
// span index [32, 192) x [32, 63.5] x [32, 63.5]: 128 x 47.25 x 31.5 mm in the world.
Study SubBoxPhantom(int64_t frames = 1) {
  Study s = Study::Create({224, 64, 64, frames}, VoxelType::kI16).value();
  s.spacing = {0.8, 1.5, 1.0};
  s.direction = kPermutedFlipped;
  s.origin = {12.5, -40, 7};
  s.modality = "CT";
  Fill(s, 0, {33, 33, 33}, {191, 63, 63}, 1000);
  return s;
}

// Transparent below 500, opaque red at 1000 and above; green from 2000.
TransferFunction Opaque() {
  return TransferFunction::Create(TfSpace::kStored, {{0, {0, 0, 0, 0}},
                                                     {500, {1, 0, 0, 0}},
                                                     {1000, {1, 0, 0, 1}},
                                                     {1500, {1, 0, 0, 1}},
                                                     {2000, {0, 1, 0, 1}}})
      .value();
}

RenderRequest Request(int width, int height) {
  RenderRequest r;
  r.width = width;
  r.height = height;
  r.tf = Opaque();
  r.shading = false;
  return r;
}

RenderImage Render(const Study& s, const RenderRequest& r) {
  StudyBrickSource source(s);
  CpuRayCaster cpu(2);
  auto image = cpu.Render(s, source, r);
  EXPECT_TRUE(image.ok()) << image.status();
  return image.ok() ? *std::move(image) : RenderImage{};
}

struct PixelBox {
  int x0 = 1 << 30, y0 = 1 << 30, x1 = -1, y1 = -1;
  int width() const { return x1 - x0 + 1; }
  int height() const { return y1 - y0 + 1; }
  double cx() const { return (x0 + x1 + 1) / 2.0; }
  double cy() const { return (y0 + y1 + 1) / 2.0; }
  bool empty() const { return x1 < 0; }
};

// Pixels whose opacity reaches 0.5 (an opaque object's edge pixel is half covered).
PixelBox Opaque(const RenderImage& im) {
  PixelBox b;
  for (int y = 0; y < im.height; ++y)
    for (int x = 0; x < im.width; ++x) {
      if (im.rgba[(static_cast<size_t>(y) * im.width + x) * 4 + 3] < 0.5f) continue;
      b.x0 = std::min(b.x0, x), b.x1 = std::max(b.x1, x), b.y0 = std::min(b.y0, y), b.y1 = std::max(b.y1, y);
    }
  return b;
}

// The world extent (mm) of the object's samples above the TF's 500 threshold along index
// x (voxels 33..191: from 32.5 to 191.5) and y, z (33..63: from 32.5 to the face at 63.5).
constexpr double kObjectX = 159 * 0.8, kObjectZ = 31 * 1.5;
// The visible bricks' box: 128 x 47.25 x 31.5 mm; its bounding sphere's diameter.
const double kFitDiameter = std::sqrt(128.0 * 128 + 47.25 * 47.25 + 31.5 * 31.5);
// The whole volume's faces: 179.2 x 96 x 64 mm.
const double kBoxDiameter = std::sqrt(179.2 * 179.2 + 96.0 * 96 + 64.0 * 64);

TEST(ViewFraming, VisibleBoxIsTheBoxOfTheNonTransparentBricks) {
  const Study s = SubBoxPhantom();
  StudyBrickSource source(s);
  const RenderRequest r = Request(128, 128);
  const TransferLut lut = BakeForRendering(r, s, source.StudyRange());
  const auto box = VisibleBox(r, source, lut).value();
  ASSERT_TRUE(box.has_value());
  EXPECT_EQ(box->lo, (std::array<double, 3>{32, 32, 32}));
  EXPECT_EQ(box->hi, (std::array<double, 3>{192, 63.5, 63.5}));
  // Only DVR fits the bricks; the other modes and the box fit frame the crop box.
  RenderRequest mip = r;
  mip.mode = RenderMode::kMip;
  EXPECT_FALSE(VisibleBox(mip, source, lut).value().has_value());
  RenderRequest whole = r;
  whole.camera.fit = CameraFit::kBox;
  EXPECT_FALSE(VisibleBox(whole, source, lut).value().has_value());
}

TEST(ViewFraming, DefaultFitsTheVisiblePartsSphere) {
  const Study s = SubBoxPhantom();
  const int n = 128;
  const PixelBox b = Opaque(Render(s, Request(n, n)));
  ASSERT_FALSE(b.empty());
  // Anterior view: index x (the object's long side) across the image, index y up.
  const double expect_w = kObjectX / kFitDiameter * n, expect_h = kObjectZ / kFitDiameter * n;
  EXPECT_GE(b.width(), 0.8 * n);
  EXPECT_NEAR(b.width(), expect_w, 2.0);
  EXPECT_NEAR(b.height(), expect_h, 2.0);
  // The pivot is the visible part's centre: the object sits in the middle.
  EXPECT_NEAR(b.cx(), n / 2.0, 1.0);
  EXPECT_NEAR(b.cy(), n / 2.0, 1.0);
  // Turned, the sphere keeps the scale: from the side the object's depth (31.5 mm of the
  // same sphere) shows at the same mm per pixel.
  RenderRequest side = Request(n, n);
  side.camera.azimuth_deg = 90;
  const PixelBox c = Opaque(Render(s, side));
  EXPECT_NEAR(c.height(), expect_h, 2.0);
  EXPECT_NEAR(c.width(), 31 * 1.0 / kFitDiameter * n, 2.0);
}

TEST(ViewFraming, TightFitsTheProjectionWithAMargin) {
  const Study s = SubBoxPhantom();
  for (auto [w, h] : {std::pair{128, 128}, {160, 64}, {96, 128}}) {
    RenderRequest r = Request(w, h);
    r.camera.fit = CameraFit::kTight;
    const PixelBox b = Opaque(Render(s, r));
    // The projected box is 128 x 47.25 mm; with the margin it fills the image's width or
    // its height, whichever binds.
    const double scale = std::min(w / (128 * kTightMargin), h / (47.25 * kTightMargin));  // pixels per mm
    EXPECT_NEAR(b.width(), kObjectX * scale, 2.0) << w << "x" << h;
    EXPECT_NEAR(b.height(), kObjectZ * scale, 2.0) << w << "x" << h;
    EXPECT_GE(std::max(b.width() / static_cast<double>(w), b.height() / static_cast<double>(h)), 0.9);
  }
}

TEST(ViewFraming, BoxFitIsTheEarlierView) {
  const Study s = SubBoxPhantom();
  const int n = 128;
  RenderRequest r = Request(n, n);
  r.camera.fit = CameraFit::kBox;
  r.camera.azimuth_deg = 20;
  r.camera.elevation_deg = -15;
  // The earlier camera, worked by hand: the whole volume's centre and bounding sphere, the
  // orbit about +z from +y, the image plane two radii out, the sphere filling the height.
  const ViewSetup v = MakeView(s, r).value();
  const double radius = kBoxDiameter / 2;
  const Vec3d c = {12.5 - 111.5 * 0.8, -40 + 31.5 * 1.0, 7 + 31.5 * 1.5};
  const double az = 20 * M_PI / 180, el = -15 * M_PI / 180;
  const Vec3d f = {std::cos(el) * std::sin(az), std::cos(el) * std::cos(az), -std::sin(el)};
  for (int k = 0; k < 3; ++k) {
    EXPECT_NEAR(v.forward[k], f[k], 1e-12);
    EXPECT_NEAR(v.eye[k], c[k] - 2 * radius * f[k], 1e-9);
  }
  EXPECT_NEAR(v.half_height, radius, 1e-9);
  EXPECT_NEAR(v.half_width, radius, 1e-9);
  // A visible box in the request changes nothing under kBox.
  RenderRequest given = r;
  given.camera.visible = IndexBox{{32, 32, 32}, {192, 63.5, 63.5}};
  const ViewSetup g = MakeView(s, given).value();
  EXPECT_EQ(g.eye, v.eye);
  EXPECT_EQ(g.half_height, v.half_height);
  // Rendered from the front, the object is the smaller band it was.
  r.camera.azimuth_deg = r.camera.elevation_deg = 0;
  const PixelBox b = Opaque(Render(s, r));
  EXPECT_NEAR(b.width(), kObjectX / kBoxDiameter * n, 2.0);
  EXPECT_NEAR(b.height(), kObjectZ / kBoxDiameter * n, 2.0);
  // The object's centre is 16.5 voxels (24.75 mm) above the volume's.
  EXPECT_NEAR(b.cy(), n / 2.0 - 16.5 * 1.5 / kBoxDiameter * n, 1.0);
}

TEST(ViewFraming, PerspectiveFitsTheSphereInTheNarrowerFieldOfView) {
  const Study s = SubBoxPhantom();
  for (auto [w, h] : {std::pair{128, 128}, {64, 128}}) {
    RenderRequest r = Request(w, h);
    r.camera.perspective = true;
    const PixelBox near = Opaque(Render(s, r));
    r.camera.fit = CameraFit::kBox;
    const PixelBox whole = Opaque(Render(s, r));
    ASSERT_FALSE(near.empty());
    // (The box fit fills the height, so in a portrait frame it is cut at the sides.)
    if (w == h) EXPECT_GT(near.width(), whole.width() + 10);
    // The sphere is inside the field of view, so the object is too.
    EXPECT_GT(near.x0, 0);
    EXPECT_LT(near.x1, w - 1);
    EXPECT_GE(near.width(), 0.6 * w);
  }
}

TEST(ViewFraming, CropCutsTheVisibleBox) {
  const Study s = SubBoxPhantom();
  const int n = 128;
  RenderRequest r = Request(n, n);
  r.crop = CropBox{{100, 0, 0}, {223, 63, 63}};
  const PixelBox b = Opaque(Render(s, r));
  // Visible and inside the crop: index [99.5, 192) x [32, 63.5] x [32, 63.5], 74 x 47.25
  // x 31.5 mm; the object's samples run from the crop face 99.5 to 191.5.
  const double d = std::sqrt(74.0 * 74 + 47.25 * 47.25 + 31.5 * 31.5);
  EXPECT_NEAR(b.width(), 92 * 0.8 / d * n, 2.0);
  EXPECT_NEAR(b.cx(), n / 2.0, 1.5);
  EXPECT_GE(b.width(), 0.7 * n);
}

TEST(ViewFraming, TransparentVolumeFallsBackToTheWholeBox) {
  Study s = Study::Create({40, 30, 20, 1}, VoxelType::kI16).value();
  s.spacing = {0.8, 1.5, 1.0};
  s.direction = kPermutedFlipped;
  s.Frame<int16_t>(0)[s.Index(3, 4, 5)] = 300;  // a range, all of it transparent
  StudyBrickSource source(s);
  RenderRequest r = Request(64, 64);
  const TransferLut lut = BakeForRendering(r, s, source.StudyRange());
  EXPECT_FALSE(VisibleBox(r, source, lut).value().has_value());
  const RenderImage im = Render(s, r);
  ASSERT_EQ(im.rgba.size(), 64u * 64 * 4);
  for (float v : im.rgba) ASSERT_EQ(v, 0.0f);
  // The same view as the box fit (a square image), finite everywhere, for every fit.
  RenderRequest box = r;
  box.camera.fit = CameraFit::kBox;
  const ViewSetup a = MakeView(s, r).value(), b = MakeView(s, box).value();
  for (int k = 0; k < 3; ++k) EXPECT_NEAR(a.eye[k], b.eye[k], 1e-9);
  EXPECT_NEAR(a.half_height, b.half_height, 1e-12);
  // An empty or inverted visible box is no box: the crop box again.
  RenderRequest odd = r;
  odd.camera.fit = CameraFit::kTight;
  odd.camera.visible = IndexBox{{10, 10, 10}, {5, 20, 20}};
  const ViewSetup t = MakeView(s, odd).value();
  EXPECT_TRUE(std::isfinite(t.half_height) && t.half_height > 0);
  for (double e : t.eye) EXPECT_TRUE(std::isfinite(e));
}

TEST(ViewFraming, OneSliceVolume) {
  Study s = Study::Create({96, 64, 1, 1}, VoxelType::kI16).value();
  s.spacing = {0.7, 0.7, 3.0};
  Fill(s, 0, {33, 10, 0}, {95, 40, 0}, 1000);  // bricks 1..2 along x, 0..1 along y
  // Visible bricks: x [32, 95.5] (44.45 mm), y [-0.5, 63.5] (44.8 mm), z [-0.5, 0.5] (3 mm);
  // the object's samples run from 32.5 to the face 95.5 along x (44.1 mm).
  for (auto [view, across, up] : {std::tuple{NamedView::kInferior, 44.45, 44.8}, {NamedView::kAnterior, 44.45, 3.0}}) {
    RenderRequest r = Request(96, 96);
    r.camera.view = view;
    r.camera.fit = CameraFit::kTight;
    const ViewSetup v = MakeView(s, r).value();
    EXPECT_TRUE(std::isfinite(v.half_height) && v.half_height > 0);
    const PixelBox b = Opaque(Render(s, r));
    ASSERT_FALSE(b.empty()) << NamedViewName(view);
    const double scale = 96 / (kTightMargin * std::max(across, up));  // pixels per mm
    EXPECT_NEAR(b.width(), 63 * 0.7 * scale, 2.0) << NamedViewName(view);
    EXPECT_NEAR(b.height(), std::min(up, 31 * 0.7) * scale, 2.0) << NamedViewName(view);
  }
}

TEST(ViewFraming, FourDimensionalStudiesKeepOneView) {
  // The object moves between frames: the fit covers both, so playback does not jump.
  Study s = Study::Create({128, 64, 64, 2}, VoxelType::kI16).value();
  Fill(s, 0, {33, 33, 33}, {60, 63, 63}, 1000);
  Fill(s, 1, {70, 33, 33}, {95, 63, 63}, 1000);
  StudyBrickSource source(s);
  RenderRequest r = Request(64, 64);
  const TransferLut lut = BakeForRendering(r, s, source.StudyRange());
  const auto box = VisibleBox(r, source, lut).value();
  ASSERT_TRUE(box.has_value());
  EXPECT_EQ(box->lo[0], 32);
  EXPECT_EQ(box->hi[0], 96);
  CpuRayCaster cpu;
  r.frame = 0;
  const PixelBox a = Opaque(cpu.Render(s, source, r).value());
  r.frame = 1;
  const PixelBox b = Opaque(cpu.Render(s, source, r).value());
  EXPECT_LT(a.x1, b.x0);  // frame 0's object left of frame 1's, in one frame of reference
  EXPECT_NEAR(a.x0, 64 - b.x1 - 1, 2.0);  // the union is centred
}

// ---- Named views -----------------------------------------------------------------------------

enum class Side { kLeft, kRight, kTop, kBottom, kCentre };

// A faint body filling the middle of the volume and an opaque green marker (value 2000)
// outside it on the patient's `marker` side. Same grid orientation as above.
Study MarkerPhantom(char marker) {
  Study s = Study::Create({40, 48, 36, 1}, VoxelType::kI16).value();
  s.spacing = {0.9, 1.3, 1.1};
  s.direction = kPermutedFlipped;
  // The body reaches voxel 32 on every axis, so every brick is visible and the fit's pivot
  // is the volume's centre, as the box fit's.
  Fill(s, 0, {6, 6, 6}, {33, 41, 33}, 600);
  // Index x runs to the patient's right, y to superior, z to posterior.
  switch (marker) {
    case 'L': Fill(s, 0, {1, 22, 16}, {4, 25, 19}, 2000); break;   // the patient's left: low x
    case 'A': Fill(s, 0, {18, 22, 1}, {21, 25, 4}, 2000); break;   // anterior: low z
    case 'S': Fill(s, 0, {18, 43, 16}, {21, 46, 19}, 2000); break;  // superior: high y
  }
  return s;
}

// Where the green pixels lie relative to the image centre.
Side GreenSide(const RenderImage& im) {
  double sx = 0, sy = 0, count = 0;
  for (int y = 0; y < im.height; ++y)
    for (int x = 0; x < im.width; ++x) {
      const float* p = &im.rgba[(static_cast<size_t>(y) * im.width + x) * 4];
      if (p[1] > 0.5f && p[1] > p[0] + 0.2f) sx += x + 0.5, sy += y + 0.5, count += 1;
    }
  if (count == 0) return Side::kCentre;
  const double dx = sx / count - im.width / 2.0, dy = sy / count - im.height / 2.0;
  if (std::abs(dx) < 4 && std::abs(dy) < 4) return Side::kCentre;
  if (std::abs(dx) > std::abs(dy)) return dx > 0 ? Side::kRight : Side::kLeft;
  return dy > 0 ? Side::kBottom : Side::kTop;
}

const char* SideName(Side s) {
  switch (s) {
    case Side::kLeft: return "left";
    case Side::kRight: return "right";
    case Side::kTop: return "top";
    case Side::kBottom: return "bottom";
    case Side::kCentre: return "centre";
  }
  return "?";
}

TEST(NamedViews, MarkersLieOnTheRadiologicalSides) {
  TransferFunction tf = TransferFunction::Create(TfSpace::kStored, {{0, {0, 0, 0, 0}},
                                                                    {500, {1, 0, 0, 0}},
                                                                    {600, {1, 0, 0, 0.005f}},
                                                                    {1000, {1, 0, 0, 0.005f}},
                                                                    {2000, {0, 1, 0, 1}}})
                           .value();
  struct Case {
    NamedView view;
    Side left, anterior, superior;  // where the patient's left, anterior and superior show
  };
  const Case cases[] = {
      {NamedView::kAnterior, Side::kRight, Side::kCentre, Side::kTop},
      {NamedView::kPosterior, Side::kLeft, Side::kCentre, Side::kTop},
      {NamedView::kLeft, Side::kCentre, Side::kLeft, Side::kTop},
      {NamedView::kRight, Side::kCentre, Side::kRight, Side::kTop},
      {NamedView::kSuperior, Side::kLeft, Side::kTop, Side::kCentre},
      {NamedView::kInferior, Side::kRight, Side::kTop, Side::kCentre},
  };
  for (char marker : {'L', 'A', 'S'}) {
    const Study s = MarkerPhantom(marker);
    for (const Case& c : cases) {
      for (CameraFit fit : {CameraFit::kVisible, CameraFit::kBox}) {
        RenderRequest r = Request(64, 64);
        r.tf = tf;
        r.camera.view = c.view;
        r.camera.fit = fit;
        const Side want = marker == 'L' ? c.left : marker == 'A' ? c.anterior : c.superior;
        const Side got = GreenSide(Render(s, r));
        EXPECT_EQ(SideName(got), std::string(SideName(want)))
            << "marker " << marker << " in the " << NamedViewName(c.view) << " view, fit " << CameraFitName(fit);
      }
    }
  }
}

TEST(NamedViews, AzimuthAndElevationAddToTheView) {
  const Study s = MarkerPhantom('L');
  auto view = [&](NamedView v, double az, double el) {
    RenderRequest r = Request(64, 64);
    r.camera.view = v;
    r.camera.azimuth_deg = az;
    r.camera.elevation_deg = el;
    return MakeView(s, r).value();
  };
  auto same = [](const ViewSetup& a, const ViewSetup& b) {
    for (int k = 0; k < 3; ++k) {
      EXPECT_NEAR(a.forward[k], b.forward[k], 1e-12);
      EXPECT_NEAR(a.right[k], b.right[k], 1e-12);
      EXPECT_NEAR(a.up[k], b.up[k], 1e-12);
      EXPECT_NEAR(a.eye[k], b.eye[k], 1e-9);
    }
  };
  // Azimuth 90 from the front is the right view, as it always was; 180 the back.
  same(view(NamedView::kAnterior, 90, 0), view(NamedView::kRight, 0, 0));
  same(view(NamedView::kAnterior, 180, 0), view(NamedView::kPosterior, 0, 0));
  same(view(NamedView::kAnterior, -90, 0), view(NamedView::kLeft, 0, 0));
  same(view(NamedView::kPosterior, 90, 0), view(NamedView::kLeft, 0, 0));
  same(view(NamedView::kLeft, 30, 10), view(NamedView::kAnterior, -60, 10));
  // The superior and inferior views turn about anterior, their up.
  same(view(NamedView::kSuperior, 180, 0), view(NamedView::kInferior, 0, 0));
  // Elevation moves the eye towards the image's top: from the front, over the head.
  const ViewSetup over = view(NamedView::kAnterior, 0, 89.999);
  EXPECT_LT(over.forward[2], -0.99);
  const ViewSetup sup = view(NamedView::kSuperior, 0, 0);
  EXPECT_EQ(sup.forward, (Vec3d{0, 0, -1}));
  EXPECT_NEAR(sup.up[1], -1, 1e-12);  // anterior up
}

TEST(NamedViews, FlagsAndProtoCarryTheViewAndTheFit) {
  CliArgs args;
  args.options = {{"view", "superior"}, {"fit", "tight"}, {"azimuth", "15"}};
  auto call = RenderCallFromFlags(args);
  ASSERT_TRUE(call.ok()) << call.status();
  EXPECT_EQ(call->view.camera.view, NamedView::kSuperior);
  EXPECT_EQ(call->view.camera.fit, CameraFit::kTight);
  EXPECT_EQ(call->view.camera.azimuth_deg, 15);
  const v1::RenderParams p = ToProto(*call);
  EXPECT_EQ(p.view(), "superior");
  EXPECT_EQ(p.fit(), "tight");
  auto back = RenderCallFromProto(p);
  ASSERT_TRUE(back.ok());
  EXPECT_EQ(back->view.camera.view, NamedView::kSuperior);
  EXPECT_EQ(back->view.camera.fit, CameraFit::kTight);
  // Empty fields are the defaults.
  v1::RenderParams empty;
  auto d = RenderCallFromProto(empty);
  ASSERT_TRUE(d.ok());
  EXPECT_EQ(d->view.camera.view, NamedView::kAnterior);
  EXPECT_EQ(d->view.camera.fit, CameraFit::kVisible);
  // Unknown names are refused, naming the field (the flag on the command line) and the choices.
  args.options = {{"view", "frontal"}};
  auto bad = RenderCallFromFlags(args);
  ASSERT_EQ(bad.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(bad.status().message().find("--view 'frontal'"), std::string::npos) << bad.status();
  EXPECT_NE(bad.status().message().find("anterior, posterior"), std::string::npos);
  args.options = {{"fit", "sphere"}};
  EXPECT_NE(RenderCallFromFlags(args).status().message().find("--fit 'sphere': use visible, tight or box"),
            std::string::npos);
  v1::RenderParams q;
  q.set_view("up");
  EXPECT_EQ(RenderCallFromProto(q).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_NE(RenderCallFromProto(q).status().message().find("view 'up'"), std::string::npos);
}

}  // namespace
}  // namespace voxcast
