// Orientation and scale of frames (issue 20 item 4) and what is burned into them: the
// patient-direction letters of direction vectors (common/mpr/orientation.h, hand-computed),
// the edges of every named view on phantoms acquired straight (LPS), flipped and obliquely,
// where markers at known patient sides must show on the edge that names them; millimetres per
// pixel against a bar of known length; and the burn-in (server/render/overlay.h): what
// changes, what stays, which frames get the LOSSY label, and a missing font.
#include <cmath>
#include <iostream>
#include <string>

#include <gtest/gtest.h>

#include "absl/strings/match.h"
#include "common/mpr/orientation.h"
#include "server/api/source_facts.h"
#include "server/render/cpu_raycaster.h"
#include "server/render/image_io.h"
#include "server/render/overlay.h"
#include "server/render/view.h"
#include "tests/testing/test_data.h"

namespace voxcast {
namespace {

using mpr::EdgeLabels;
using mpr::EdgeLabelsOf;
using mpr::PatientDirectionLabel;

TEST(PatientDirection, AxesAndObliqueDirections) {
  EXPECT_EQ(PatientDirectionLabel({1, 0, 0}), "L");
  EXPECT_EQ(PatientDirectionLabel({-1, 0, 0}), "R");
  EXPECT_EQ(PatientDirectionLabel({0, 1, 0}), "P");
  EXPECT_EQ(PatientDirectionLabel({0, -1, 0}), "A");
  EXPECT_EQ(PatientDirectionLabel({0, 0, 1}), "S");
  EXPECT_EQ(PatientDirectionLabel({0, 0, -1}), "I");
  EXPECT_EQ(PatientDirectionLabel({0, 0, -7.5}), "I") << "any length";
  // 30 degrees off x towards posterior: shares cos 30 = 0.866 and sin 30 = 0.5, both >= 0.3.
  EXPECT_EQ(PatientDirectionLabel({std::cos(M_PI / 6), std::sin(M_PI / 6), 0}), "LP");
  EXPECT_EQ(PatientDirectionLabel({std::cos(M_PI / 6), -std::sin(M_PI / 6), 0}), "LA");
  EXPECT_EQ(PatientDirectionLabel({0.5, -std::cos(M_PI / 6), 0}), "AL") << "the stronger share first";
  // Equal shares keep the axis order x, y, z.
  EXPECT_EQ(PatientDirectionLabel({-1, -1, 0}), "RA");
  EXPECT_EQ(PatientDirectionLabel({0, 1, -1}), "PI");
  // A share of 0.31 counts, 0.28 does not (kOrientationComponent 0.3: about 17.5 degrees).
  EXPECT_EQ(PatientDirectionLabel({std::sqrt(1 - 0.31 * 0.31), 0, 0.31}), "LS");
  EXPECT_EQ(PatientDirectionLabel({std::sqrt(1 - 0.28 * 0.28), 0, 0.28}), "L");
  // Three axes: (0.8, -0.5, 0.33) / 0.9994.
  EXPECT_EQ(PatientDirectionLabel({0.8, -0.5, 0.33}), "LAS");
  EXPECT_EQ(PatientDirectionLabel({0, 0, 0}), "");
  EXPECT_EQ(PatientDirectionLabel({NAN, 0, 1}), "");
  EXPECT_EQ(PatientDirectionLabel({INFINITY, 0, 0}), "");
}

TEST(PatientDirection, EdgesOfAnImage) {
  // An axial slice as radiologists read it: columns to the patient's left, rows posterior.
  EXPECT_EQ(EdgeLabelsOf({1, 0, 0}, {0, 1, 0}), (EdgeLabels{"R", "L", "A", "P"}));
  // A frontal view: columns to the left, rows inferior.
  EXPECT_EQ(EdgeLabelsOf({1, 0, 0}, {0, 0, -1}), (EdgeLabels{"R", "L", "S", "I"}));
  // Columns 30 degrees from the patient's left towards anterior.
  EXPECT_EQ(EdgeLabelsOf({std::cos(M_PI / 6), -std::sin(M_PI / 6), 0}, {0, 0, -1}), (EdgeLabels{"RP", "LA", "S", "I"}));
}

// ---- Named views on acquisitions of three orientations ---------------------------------------

using Mat3 = std::array<double, 9>;  // Study::direction: columns are the index axes (LPS)
constexpr Mat3 kLps = {1, 0, 0, 0, 1, 0, 0, 0, 1};
// Index x runs to the patient's right (direction x = -1): a flipped acquisition.
constexpr Mat3 kFlippedX = {-1, 0, 0, 0, 1, 0, 0, 0, 1};
// The grid turned 30 degrees about z (superior): index x along (cos 30, sin 30, 0), towards
// the patient's left and posterior; y along (-sin 30, cos 30, 0).
const Mat3 kOblique30 = {std::cos(M_PI / 6), std::sin(M_PI / 6), 0, -std::sin(M_PI / 6), std::cos(M_PI / 6), 0, 0, 0, 1};

constexpr int kN = 40;  // voxels per axis; 1 mm spacing, the grid's centre at the patient origin

// A transparent volume with an opaque marker 12 mm from the centre towards the patient's
// `side` ('L', 'A' or 'S'), wherever the grid's axes point.
Study MarkerStudy(const Mat3& direction, char side) {
  Study s = Study::Create({kN, kN, kN, 1}, VoxelType::kI16).value();
  s.direction = direction;
  const double c = (kN - 1) / 2.0;
  for (int r = 0; r < 3; ++r) s.origin[r] = -(direction[r] + direction[3 + r] + direction[6 + r]) * c;
  const std::array<double, 3> marker = side == 'L' ? std::array<double, 3>{12, 0, 0}
                                       : side == 'A' ? std::array<double, 3>{0, -12, 0}
                                                     : std::array<double, 3>{0, 0, 12};
  auto f = s.Frame<int16_t>(0);
  for (int64_t z = 0; z < kN; ++z)
    for (int64_t y = 0; y < kN; ++y)
      for (int64_t x = 0; x < kN; ++x) {
        double d2 = 0;
        for (int r = 0; r < 3; ++r) {
          const double p = s.origin[r] + direction[r] * x + direction[3 + r] * y + direction[6 + r] * z;
          d2 += (p - marker[r]) * (p - marker[r]);
        }
        f[s.Index(x, y, z)] = d2 <= 16 ? 1000 : 0;
      }
  return s;
}

RenderImage RenderMip(const Study& s, RenderRequest r) {
  r.mode = RenderMode::kMip;
  StudyBrickSource source(s);
  CpuRayCaster cpu(2);
  auto image = cpu.Render(s, source, r);
  EXPECT_TRUE(image.ok()) << image.status();
  return image.ok() ? *std::move(image) : RenderImage{};
}

// The edge the bright pixels lie towards: 'l', 'r', 't', 'b', or 'c' near the centre.
char BrightEdge(const RenderImage& im) {
  double sx = 0, sy = 0, n = 0;
  for (int y = 0; y < im.height; ++y)
    for (int x = 0; x < im.width; ++x) {
      if (im.rgba[(static_cast<size_t>(y) * im.width + x) * 4] < 0.5f) continue;
      sx += x + 0.5, sy += y + 0.5, n += 1;
    }
  if (n == 0) return '?';
  const double dx = sx / n - im.width / 2.0, dy = sy / n - im.height / 2.0;
  if (std::abs(dx) < 3 && std::abs(dy) < 3) return 'c';
  if (std::abs(dx) > std::abs(dy)) return dx > 0 ? 'r' : 'l';
  return dy > 0 ? 'b' : 't';
}

const std::string& EdgeOf(const EdgeLabels& e, char edge) {
  return edge == 'l' ? e.left : edge == 'r' ? e.right : edge == 't' ? e.top : e.bottom;
}

EdgeLabels FrameEdges(const RenderImage& im) { return AnnotationsOf(SourceFacts{}, im.placement).edges; }

TEST(FrameEdges, NamedViewsSayWhatRenderTypesDocuments) {
  // render_types.h: what each named view shows on the image's left, right, top and bottom.
  const std::pair<NamedView, EdgeLabels> views[] = {
      {NamedView::kAnterior, {"R", "L", "S", "I"}}, {NamedView::kPosterior, {"L", "R", "S", "I"}},
      {NamedView::kLeft, {"A", "P", "S", "I"}},     {NamedView::kRight, {"P", "A", "S", "I"}},
      {NamedView::kSuperior, {"L", "R", "A", "P"}}, {NamedView::kInferior, {"R", "L", "A", "P"}},
  };
  struct Acquisition {
    const char* name;
    Mat3 direction;
  };
  for (const Acquisition& acq : {Acquisition{"LPS", kLps}, Acquisition{"flipped x", kFlippedX},
                                 Acquisition{"oblique 30 deg about z", kOblique30}}) {
    for (char side : {'L', 'A', 'S'}) {
      const Study s = MarkerStudy(acq.direction, side);
      for (const auto& [view, want] : views) {
        RenderRequest r;
        r.width = r.height = 64;
        r.camera.view = view;
        const RenderImage im = RenderMip(s, r);
        const std::string where = std::string(acq.name) + ", " + std::string(NamedViewName(view)) + " view, marker " + side;
        // The views are the patient's, not the grid's: the same letters for every acquisition.
        EXPECT_EQ(FrameEdges(im), want) << where;
        // And the marker shows on the edge its side's letter names (or at the centre when the
        // view looks along it).
        const char edge = BrightEdge(im);
        if (edge == 'c') {
          for (char e : {'l', 'r', 't', 'b'}) EXPECT_NE(EdgeOf(want, e), std::string(1, side)) << where;
        } else {
          EXPECT_EQ(EdgeOf(want, edge), std::string(1, side)) << where << ": marker on edge " << edge;
        }
      }
    }
  }
}

TEST(FrameEdges, ATurnedViewOfAnObliqueAcquisitionHasTwoLetterEdges) {
  // The anterior view turned 30 degrees (azimuth): its right runs along (cos 30, -sin 30, 0),
  // the patient's left and anterior. Turned -30: along the oblique grid's own rows, (cos 30,
  // sin 30, 0), left and posterior.
  for (const auto& [azimuth, want] : {std::pair{30.0, EdgeLabels{"RP", "LA", "S", "I"}},
                                      std::pair{-30.0, EdgeLabels{"RA", "LP", "S", "I"}}}) {
    const Study s = MarkerStudy(kOblique30, 'L');
    RenderRequest r;
    r.width = r.height = 64;
    r.camera.azimuth_deg = azimuth;
    const RenderImage im = RenderMip(s, r);
    EXPECT_EQ(FrameEdges(im), want) << "azimuth " << azimuth;
    EXPECT_EQ(BrightEdge(im), 'r') << "the patient's left stays on the image right";
  }
}

// ---- Millimetres per pixel -------------------------------------------------------------------

// 80^3 voxels of 0.5 mm (40 mm a side) with a bright bar along the patient's x through the
// centre, 20 mm long (voxels 20..59: from index 19.5 to 59.5).
Study BarStudy() {
  Study s = Study::Create({80, 80, 80, 1}, VoxelType::kI16).value();
  s.spacing = {0.5, 0.5, 0.5};
  auto f = s.Frame<int16_t>(0);
  for (int64_t x = 20; x <= 59; ++x) f[s.Index(x, 40, 40)] = 1000;
  return s;
}

// The bar's length on the image: the pixels of the middle row brighter than half.
int BarPixels(const RenderImage& im) {
  int n = 0;
  int best = 0;
  for (int y = 0; y < im.height; ++y) {
    n = 0;
    for (int x = 0; x < im.width; ++x) n += im.rgba[(static_cast<size_t>(y) * im.width + x) * 4] > 0.5f;
    best = std::max(best, n);
  }
  return best;
}

TEST(FramePixelSize, OrthographicAndPerspectiveAgainstABarOfKnownLength) {
  const Study s = BarStudy();
  // The box fit: the volume's bounding sphere (radius sqrt(3) 40 / 2 mm) fills the height.
  const double radius = std::sqrt(3.0) * 40 / 2;
  for (double zoom : {1.0, 2.0}) {
    RenderRequest r;
    r.width = 200;
    r.height = 160;
    r.camera.fit = CameraFit::kBox;
    r.camera.zoom = zoom;
    const RenderImage ortho = RenderMip(s, r);
    EXPECT_NEAR(ortho.placement.mm_per_pixel, 2 * radius / zoom / 160, 1e-12) << "zoom " << zoom;
    EXPECT_NEAR(BarPixels(ortho) * ortho.placement.mm_per_pixel, 20, 1.5 * ortho.placement.mm_per_pixel)
        << "zoom " << zoom;
    // Perspective: the pivot (the volume's centre, where the bar lies) is radius / sin(fov/2) /
    // zoom from the eye; a pixel there spans 2 d tan(fov/2) / height.
    r.camera.perspective = true;
    r.camera.fov_deg = 30;
    const RenderImage persp = RenderMip(s, r);
    const double d = radius / std::sin(M_PI / 12) / zoom;
    EXPECT_NEAR(persp.placement.mm_per_pixel, 2 * d * std::tan(M_PI / 12) / 160, 1e-9) << "zoom " << zoom;
    EXPECT_NEAR(BarPixels(persp) * persp.placement.mm_per_pixel, 20, 1.5 * persp.placement.mm_per_pixel)
        << "zoom " << zoom;
  }
}

// ---- Burn-in ---------------------------------------------------------------------------------

// An opaque grey ramp, so a changed pixel shows wherever it is.
RenderImage Ramp(int w, int h) {
  RenderImage im;
  im.width = w;
  im.height = h;
  im.rgba.resize(static_cast<size_t>(w) * h * 4);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      float* p = &im.rgba[(static_cast<size_t>(y) * w + x) * 4];
      p[0] = p[1] = p[2] = 0.25f + 0.5f * x / w;
      p[3] = 1;
    }
  return im;
}

FrameAnnotations Lossy() {
  return FrameAnnotations{{"R", "L", "S", "I"}, 0.5, "LOSSY ESW max err 890 HU", true};
}

struct Changes {
  int count = 0;
  int x0 = 1 << 30, y0 = 1 << 30, x1 = -1, y1 = -1;  // their bounding box, inclusive
  bool amber = false, white = false;
};

Changes Diff(const RenderImage& before, const RenderImage& after) {
  Changes c;
  for (int y = 0; y < after.height; ++y)
    for (int x = 0; x < after.width; ++x) {
      const size_t i = (static_cast<size_t>(y) * after.width + x) * 4;
      bool changed = false;
      for (int k = 0; k < 4; ++k) changed |= after.rgba[i + k] != before.rgba[i + k];
      if (!changed) continue;
      ++c.count;
      c.x0 = std::min(c.x0, x), c.x1 = std::max(c.x1, x), c.y0 = std::min(c.y0, y), c.y1 = std::max(c.y1, y);
      const float* p = &after.rgba[i];
      c.amber |= p[0] > 0.95f && p[1] > 0.6f && p[1] < 0.8f && p[2] < 0.05f;
      c.white |= p[0] > 0.97f && p[1] > 0.97f && p[2] > 0.97f;
    }
  return c;
}

TEST(BurnIn, TheLossyLabelChangesTheTopLeftOnly) {
  const RenderImage before = Ramp(256, 256);
  RenderImage im = before;
  ASSERT_TRUE(BurnInAnnotations(im, Lossy(), BurnIn{}).ok());
  const Changes c = Diff(before, im);
  EXPECT_GT(c.count, 300) << "letters cover pixels";
  EXPECT_TRUE(c.amber) << "the label is amber";
  EXPECT_LT(c.x0, 12);
  EXPECT_LT(c.y0, 12);
  EXPECT_LT(c.y1, 40) << "one line at the top";
  EXPECT_LT(c.x1, 250) << "fits the width";
  // Switched off, or on a lossless frame: nothing changes.
  im = before;
  ASSERT_TRUE(BurnInAnnotations(im, Lossy(), BurnIn{.lossy_label = false}).ok());
  EXPECT_EQ(im.rgba, before.rgba);
  FrameAnnotations original = Lossy();
  original.lossy = false;
  original.source_label = "ORIGINAL";
  im = before;
  ASSERT_TRUE(BurnInAnnotations(im, original, BurnIn{}).ok());
  EXPECT_EQ(im.rgba, before.rgba) << "an original frame carries no label unless asked";
  ASSERT_TRUE(BurnInAnnotations(im, original, BurnIn{.source_label = true}).ok());
  const Changes o = Diff(before, im);
  EXPECT_GT(o.count, 100);
  EXPECT_TRUE(o.white && !o.amber) << "a lossless source's label is white";
  EXPECT_LT(o.y1, 40);
}

TEST(BurnIn, EdgeLettersAtTheMiddleOfEachEdge) {
  const RenderImage before = Ramp(256, 256);
  RenderImage im = before;
  ASSERT_TRUE(BurnInAnnotations(im, Lossy(), BurnIn{.lossy_label = false, .orientation = true}).ok());
  // Every changed pixel near one edge's middle, and every edge has some.
  int per_edge[4] = {0, 0, 0, 0};
  for (int y = 0; y < 256; ++y)
    for (int x = 0; x < 256; ++x) {
      const size_t i = (static_cast<size_t>(y) * 256 + x) * 4;
      if (im.rgba[i] == before.rgba[i] && im.rgba[i + 1] == before.rgba[i + 1]) continue;
      const bool mid_row = std::abs(y - 128) < 16, mid_col = std::abs(x - 128) < 16;
      const int edge = x < 30 && mid_row ? 0 : x >= 226 && mid_row ? 1 : y < 30 && mid_col ? 2 : y >= 226 && mid_col ? 3 : -1;
      ASSERT_GE(edge, 0) << "pixel (" << x << ", " << y << ") changed away from the edges' middles";
      ++per_edge[edge];
    }
  for (int e = 0; e < 4; ++e) EXPECT_GT(per_edge[e], 20) << "edge " << e;
}

TEST(BurnIn, ScaleBarIsARoundLengthAboutAFifthOfTheWidth) {
  EXPECT_EQ(ScaleBarMm(62.7), 50);
  EXPECT_EQ(ScaleBarMm(140), 100);
  EXPECT_EQ(ScaleBarMm(160), 200);
  EXPECT_EQ(ScaleBarMm(0.3), 0.2);
  EXPECT_EQ(ScaleBarMm(3.0), 2);
  EXPECT_EQ(ScaleBarMm(4), 5);
  EXPECT_EQ(ScaleBarMm(0), 0);
  EXPECT_EQ(ScaleBarMm(NAN), 0);
  // 0.5 mm a pixel on a 500 px frame: a fifth is 50 mm, 100 pixels of white bar at the bottom
  // right.
  const RenderImage before = Ramp(500, 400);
  RenderImage im = before;
  ASSERT_TRUE(BurnInAnnotations(im, Lossy(), BurnIn{.lossy_label = false, .scale_bar = true}).ok());
  const Changes c = Diff(before, im);
  EXPECT_GT(c.x0, 350);
  EXPECT_GT(c.y0, 300);
  int longest = 0;
  for (int y = 300; y < 400; ++y) {
    int run = 0;
    for (int x = 300; x < 500; ++x) {
      const float* p = &im.rgba[(static_cast<size_t>(y) * 500 + x) * 4];
      run = p[0] > 0.999f && p[1] > 0.999f && p[2] > 0.999f ? run + 1 : 0;
      longest = std::max(longest, run);
    }
  }
  EXPECT_EQ(longest, 100);
  // No pixel size, no bar.
  FrameAnnotations unknown = Lossy();
  unknown.mm_per_pixel = 0;
  im = before;
  ASSERT_TRUE(BurnInAnnotations(im, unknown, BurnIn{.lossy_label = false, .scale_bar = true}).ok());
  EXPECT_EQ(im.rgba, before.rgba);
}

TEST(BurnIn, SmallFramesShrinkTheLabelAndStayInside) {
  for (auto [w, h] : {std::pair{48, 40}, std::pair{8, 8}, std::pair{1, 1}}) {
    const RenderImage before = Ramp(w, h);
    RenderImage im = before;
    ASSERT_TRUE(BurnInAnnotations(im, Lossy(), BurnIn{.orientation = true, .scale_bar = true}).ok()) << w;
    EXPECT_EQ(im.rgba.size(), before.rgba.size());
  }
}

TEST(BurnIn, AMissingFontIsAFailedPreconditionNamingItAndLeavesTheImage) {
  testing::ScopedEnv env("VOXCAST_FONT", "/no/such/font.ttf");
  const RenderImage before = Ramp(64, 64);
  RenderImage im = before;
  const absl::Status s = BurnInAnnotations(im, Lossy(), BurnIn{.orientation = true});
  EXPECT_EQ(s.code(), absl::StatusCode::kFailedPrecondition) << s;
  EXPECT_TRUE(absl::StrContains(s.message(), "/no/such/font.ttf")) << s;
  EXPECT_EQ(im.rgba, before.rgba);
  // Nothing to burn in needs no font.
  EXPECT_TRUE(BurnInAnnotations(im, Lossy(), BurnIn{.lossy_label = false}).ok());
}

// The burned-in frames at 256 and 1024 pixels, written for a look (the test prints where).
TEST(BurnIn, LegibleAt256And1024) {
  const std::string dir = testing::MakeTempDir("burn_in");
  for (int side : {256, 1024}) {
    RenderImage im = Ramp(side, side);
    FrameAnnotations a = Lossy();
    a.edges = {"RP", "LA", "S", "I"};
    a.mm_per_pixel = 160.0 / side;
    ASSERT_TRUE(BurnInAnnotations(im, a, BurnIn{.orientation = true, .scale_bar = true}).ok());
    const std::string path = dir + "/burn_in_" + std::to_string(side) + ".png";
    ASSERT_TRUE(WriteImage(im, path).ok());
    std::cout << "burned-in frame: " << path << "\n";
  }
}

}  // namespace
}  // namespace voxcast
