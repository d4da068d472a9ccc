// Contrast-flow rendering and the vessels / flow commands (thesis §5.3; server/render/trails.h,
// server/vessel/vessel_cli.h): trail quads where the projection puts them and as wide as the
// vessel, joints shared, grey falling from head to tail, the over operator exactly; GL quads
// against the CPU rasterizer; a filling scene's trails against its flow frames; tree.json
// read back and refused when malformed; the commands on a phantom, on the shared CTA and on
// the chest CT's lung vessels.
#include <cmath>
#include <filesystem>
#include <fstream>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "absl/strings/str_cat.h"
#include "common/volume/nrrd.h"
#include "common/volume/volume_io.h"
#include "common/volume/study.h"
#include "server/render/gl_backend_loader.h"
#include "server/render/image_io.h"
#include "server/render/render_backend.h"
#include "server/render/trails.h"
#include "server/render/view.h"
#include "server/vessel/vessel_cli.h"
#include "tests/testing/test_data.h"

namespace voxcast {
namespace {

// A 64^3 grid of 1 mm voxels, identity direction.
VolumeGeometry Grid64() {
  VolumeGeometry g;
  g.dims = {64, 64, 64, 1};
  return g;
}

ViewSetup FrontView(const VolumeGeometry& g, int w, int h) {
  RenderRequest r;
  r.width = w;
  r.height = h;
  r.mode = RenderMode::kMip;
  return *MakeView(g, r);
}

RenderImage Cleared(int w, int h, float grey, float alpha) {
  RenderImage im;
  im.width = w;
  im.height = h;
  im.rgba.resize(static_cast<size_t>(w) * h * 4);
  for (size_t i = 0; i < im.rgba.size(); i += 4) {
    im.rgba[i] = im.rgba[i + 1] = im.rgba[i + 2] = grey * alpha;
    im.rgba[i + 3] = alpha;
  }
  return im;
}

int64_t Covered(const RenderImage& im, const RenderImage& before) {
  int64_t n = 0;
  for (size_t i = 0; i < im.rgba.size(); i += 4) n += im.rgba[i + 3] != before.rgba[i + 3] || im.rgba[i] != before.rgba[i];
  return n;
}

TEST(Trails, AQuadLiesWhereTheProjectionPutsItAsWideAsTheVessel) {
  const VolumeGeometry g = Grid64();
  const ViewSetup view = FrontView(g, 256, 256);
  // A segment across the volume's middle along x: 40 mm long, radius 3 mm.
  TrailSegment s;
  s.a = {11.5, 31.5, 31.5};  // through the centre (voxel centres 0..63)
  s.b = {51.5, 31.5, 31.5};
  s.ra = s.rb = 3;
  TrailStyle style;
  const std::vector<TrailQuad> quads = ProjectTrails(g, view, 256, 256, {s}, style);
  ASSERT_EQ(quads.size(), 1u);
  const double px_per_mm = 256 / (2 * view.half_height);
  double lo_x = 1e9, hi_x = -1e9, lo_y = 1e9, hi_y = -1e9;
  for (int k = 0; k < 4; ++k) {
    lo_x = std::min<double>(lo_x, quads[0].xy[2 * k]);
    hi_x = std::max<double>(hi_x, quads[0].xy[2 * k]);
    lo_y = std::min<double>(lo_y, quads[0].xy[2 * k + 1]);
    hi_y = std::max<double>(hi_y, quads[0].xy[2 * k + 1]);
  }
  EXPECT_NEAR(hi_x - lo_x, 40 * px_per_mm, 1e-3) << "length along the view";
  EXPECT_NEAR(hi_y - lo_y, 6 * px_per_mm, 1e-3) << "the vessel's projected diameter";
  EXPECT_NEAR((lo_y + hi_y) / 2, 128, 1e-3) << "the volume's centre projects to the image's";
  RenderImage before = Cleared(256, 256, 0, 0), im = before;
  DrawTrailsCpu(quads, im);
  const double area = (hi_x - lo_x) * (hi_y - lo_y);
  EXPECT_NEAR(static_cast<double>(Covered(im, before)), area, 2 * (hi_x - lo_x + hi_y - lo_y)) << "pixel centres inside";
}

TEST(Trails, OverOperatorAndWashOut) {
  const VolumeGeometry g = Grid64();
  const ViewSetup view = FrontView(g, 64, 64);
  TrailStyle style;
  style.head_grey = 1;
  style.tail_grey = 0.2f;
  style.wash_steps = 4;
  style.opacity = 0.8f;
  TrailSegment head, tail;
  head.a = {20, 32, 20};  // apart on screen: the front view's rows follow z
  head.b = {44, 32, 20};
  tail.a = {20, 32, 44};
  tail.b = {44, 32, 44};
  head.ra = head.rb = tail.ra = tail.rb = 4;
  tail.age = 10;  // past the wash-out: tail grey
  const std::vector<TrailQuad> quads = ProjectTrails(g, view, 64, 64, {head, tail}, style);
  ASSERT_EQ(quads.size(), 2u);
  EXPECT_FLOAT_EQ(quads[0].grey, 0.2f) << "oldest drawn first";
  EXPECT_FLOAT_EQ(quads[1].grey, 1.0f) << "the head on top";
  RenderImage im = Cleared(64, 64, 0.5f, 1);
  DrawTrailsCpu(quads, im);
  // Pixel under the head: 0.8 * 1 + 0.2 * 0.5; under the tail: 0.8 * 0.2 + 0.2 * 0.5.
  int head_px = 0, tail_px = 0, other = 0;
  for (size_t i = 0; i < im.rgba.size(); i += 4) {
    const float v = im.rgba[i];
    if (std::abs(v - 0.9f) < 1e-6f) ++head_px;
    else if (std::abs(v - 0.26f) < 1e-6f) ++tail_px;
    else if (std::abs(v - 0.5f) > 1e-6f) ++other;
    EXPECT_FLOAT_EQ(im.rgba[i + 3], 1.0f);
  }
  EXPECT_GT(head_px, 40);
  EXPECT_GT(tail_px, 40);
  EXPECT_EQ(other, 0) << "each pixel is background, head or tail over it";
  // Half-way through the wash-out: the mean grey.
  TrailSegment mid = head;
  mid.age = 2;
  EXPECT_NEAR(ProjectTrails(g, view, 64, 64, {mid}, style)[0].grey, 0.6f, 1e-6);
}

TEST(Trails, JoinedSegmentsShareTheirCornersAndBehindTheEyeIsDropped) {
  const VolumeGeometry g = Grid64();
  const ViewSetup view = FrontView(g, 128, 128);
  TrailSegment s1, s2;
  s1.a = {10, 32, 20};
  s1.b = {30, 32, 30};
  s2.a = s1.b;
  s2.b = {50, 32, 28};
  s1.ra = s1.rb = s2.ra = s2.rb = 2;
  s1.before = s1.a;
  s1.after = s2.b;
  s2.before = s1.a;
  s2.after = s2.b;
  s1.joined = s2.joined = true;
  s2.age = 1;  // draw s2 first, s1 second: order does not matter for the check
  const auto q = ProjectTrails(g, view, 128, 128, {s1, s2}, TrailStyle{});
  ASSERT_EQ(q.size(), 2u);
  const TrailQuad& first = q[1];  // s1 (age 0) drawn last
  const TrailQuad& second = q[0];
  // s1's end corners (1, 2) are s2's start corners (0, 3).
  EXPECT_FLOAT_EQ(first.xy[2], second.xy[0]);
  EXPECT_FLOAT_EQ(first.xy[3], second.xy[1]);
  EXPECT_FLOAT_EQ(first.xy[4], second.xy[6]);
  EXPECT_FLOAT_EQ(first.xy[5], second.xy[7]);
  // Perspective: a segment behind the eye gives no quad.
  RenderRequest r;
  r.width = r.height = 64;
  r.camera.perspective = true;
  r.camera.zoom = 8;
  const ViewSetup persp = *MakeView(g, r);
  TrailSegment behind;
  const Vec3d back = {persp.eye[0] - 50 * persp.forward[0], persp.eye[1] - 50 * persp.forward[1],
                      persp.eye[2] - 50 * persp.forward[2]};
  behind.a = back;  // identity geometry: index = world - origin (origin 0)
  behind.b = {back[0] + 1, back[1], back[2]};
  behind.ra = behind.rb = 1;
  EXPECT_TRUE(ProjectTrails(g, persp, 64, 64, {behind}, TrailStyle{}).empty());
}

class GlTrails : public ::testing::TestWithParam<const char*> {};

TEST_P(GlTrails, GlQuadsMatchTheCpuRasterizer) {
  auto gl = LoadGlBackend(GetParam());
  if (!gl.ok()) GTEST_SKIP() << GetParam() << " unavailable here: " << gl.status().message();
  const VolumeGeometry g = Grid64();
  const ViewSetup view = FrontView(g, 200, 160);
  std::vector<TrailSegment> segs;
  for (int k = 0; k < 40; ++k) {  // a spiral of joined segments of falling radius and rising age
    TrailSegment s;
    const double t0 = k * 0.25, t1 = (k + 1) * 0.25;
    s.a = {32 + 20 * std::cos(t0), 32, 32 + 20 * std::sin(t0)};
    s.b = {32 + 20 * std::cos(t1), 32, 32 + 20 * std::sin(t1)};
    s.ra = 3 - k * 0.05;
    s.rb = 3 - (k + 1) * 0.05;
    s.age = k % 7;
    segs.push_back(s);
  }
  const std::vector<TrailQuad> quads = ProjectTrails(g, view, 200, 160, segs, TrailStyle{});
  RenderImage cpu = Cleared(200, 160, 0.3f, 1), ongl = cpu;
  DrawTrailsCpu(quads, cpu);
  ASSERT_TRUE((*gl)->DrawTrails(quads, ongl).ok());
  int64_t differ = 0, covered = 0;
  for (size_t i = 0; i < cpu.rgba.size(); i += 4) {
    covered += std::abs(cpu.rgba[i] - 0.3f) > 1e-6f;
    differ += std::abs(cpu.rgba[i] - ongl.rgba[i]) > 1e-4f || std::abs(cpu.rgba[i + 3] - ongl.rgba[i + 3]) > 1e-4f;
  }
  ASSERT_GT(covered, 1000);
  // The two rasterizers may give a pixel whose centre lies exactly on an edge to different
  // quads: allowed on at most 1% of the covered pixels.
  EXPECT_LE(differ, covered / 100) << differ << " of " << covered << " covered pixels differ";
}

INSTANTIATE_TEST_SUITE_P(Backends, GlTrails, ::testing::Values("egl", "osmesa"));

// A Y tree in voxel coordinates of a 64^3 grid of 0.5 mm voxels.
VesselTreeFile YTree() {
  VesselTreeFile t;
  t.geometry.dims = {64, 64, 64, 1};
  t.geometry.spacing = {0.5, 0.5, 0.5};
  auto branch = [](int id, int parent, vessel::Point3 a, vessel::Point3 b, double r, int n) {
    vessel::TreeBranch br;
    br.id = id;
    br.parent = parent;
    for (int k = 0; k <= n; ++k) {
      const double s = static_cast<double>(k) / n;
      br.points.push_back({a[0] + s * (b[0] - a[0]), a[1] + s * (b[1] - a[1]), a[2] + s * (b[2] - a[2])});
      br.radii.push_back(r);
    }
    return br;
  };
  t.branches = {branch(0, -1, {4, 32, 32}, {30, 32, 32}, 4, 26), branch(1, 0, {30, 32, 32}, {58, 10, 32}, 2, 28),
                branch(2, 0, {30, 32, 32}, {58, 54, 32}, 3, 28)};
  return t;
}

TEST(FlowScene, TrailsFollowTheFillingAndAgeFromArrival) {
  const VesselTreeFile tree = YTree();
  // Radii of 4, 2, 3 voxels = 2, 1, 1.5 mm; the tree holds about pi (2^2 13 + 1^2 17.8 + 1.5^2
  // 17.8) mm^3 = 0.35 mL. Inject 0.3 mL at 0.1 mL/s in 6 steps.
  auto scene = FlowScene::Create(tree, 0.1, 0.3, 6);
  ASSERT_TRUE(scene.ok()) << scene.status();
  EXPECT_NEAR(scene->network().TotalVolume(), M_PI * (4 * 13 + 1 * std::hypot(14, 11) + 2.25 * std::hypot(14, 11)), 0.5);
  double previous = 0;
  for (int k = 0; k < scene->steps(); ++k) {
    const std::vector<TrailSegment> trails = scene->Trails(k);
    double drawn = 0;  // trail length in mm
    for (const TrailSegment& t : trails) {
      drawn += 0.5 * std::sqrt((t.b[0] - t.a[0]) * (t.b[0] - t.a[0]) + (t.b[1] - t.a[1]) * (t.b[1] - t.a[1]) +
                               (t.b[2] - t.a[2]) * (t.b[2] - t.a[2]));
      EXPECT_GE(t.age, 0);
      EXPECT_LE(t.age, k);
    }
    double filled = 0;
    for (double l : scene->frame(k).filled_length) filled += l;
    EXPECT_NEAR(drawn, filled, 1e-9) << "step " << k << ": trails are the filled lengths";
    EXPECT_GT(drawn, previous) << "the fluid advances";
    previous = drawn;
    EXPECT_FALSE(trails.empty());
    EXPECT_EQ(trails.front().age, k) << "the root's first segment filled at step 0";
  }
  EXPECT_TRUE(scene->Trails(-1).empty());
  EXPECT_TRUE(scene->Trails(6).empty());
  EXPECT_FALSE(FlowScene::Create(tree, 0, 1, 5).ok()) << "Q0 must be positive";
  auto huge = FlowScene::Create(tree, 0.1, 0.3, 1000000);  // a million steps of 82 segments
  EXPECT_EQ(huge.status().code(), absl::StatusCode::kInvalidArgument) << huge.status();
  EXPECT_NE(huge.status().message().find("fewer steps"), absl::string_view::npos) << huge.status();
}

TEST(TreeJson, RoundTripsAndRefusesMalformedTrees) {
  const VesselTreeFile tree = YTree();
  auto back = ParseTreeJson(TreeJson(tree), "tree.json");
  ASSERT_TRUE(back.ok()) << back.status();
  ASSERT_EQ(back->branches.size(), 3u);
  EXPECT_EQ(back->branches[2].parent, 0);
  EXPECT_EQ(back->branches[1].points.size(), tree.branches[1].points.size());
  EXPECT_NEAR(back->branches[1].points[5][1], tree.branches[1].points[5][1], 1e-3);
  EXPECT_EQ(back->geometry.spacing[0], 0.5);
  nlohmann::json j = nlohmann::json::parse(TreeJson(tree));
  auto refused = [&](nlohmann::json bad, const std::string& mention) {
    auto r = ParseTreeJson(bad.dump(), "t.json");
    EXPECT_EQ(r.status().code(), absl::StatusCode::kInvalidArgument) << mention;
    EXPECT_NE(r.status().message().find(mention), absl::string_view::npos) << r.status();
    EXPECT_NE(r.status().message().find("t.json"), absl::string_view::npos) << r.status();
  };
  nlohmann::json b = j;
  b["branches"][1]["parent"] = 2;
  refused(b, "branch 1");
  b = j;
  b["branches"][2]["radii"].erase(0);
  refused(b, "branch 2");
  b = j;
  b["branches"][1]["radii"][3] = -1;
  refused(b, "radius");
  b = j;
  b["branches"][0]["id"] = 7;
  refused(b, "id");
  b = j;
  b["spacing"] = {1, 0, 1};
  refused(b, "spacing");
  b = j;
  b["kind"] = "other";
  refused(b, "kind");
  refused(nlohmann::json::array(), "object");
  EXPECT_FALSE(ParseTreeJson("{\"kind\": \"voxcast-vessel-tree\", ", "t.json").ok());
}

// A CT-like phantom (HU = stored - 1024) of a tube that forks, on 0.8 mm voxels.
Study ForkPhantom() {
  Study s = Study::Create({48, 40, 40, 1}, VoxelType::kI16).value();
  s.rescale_intercept = -1024;
  s.spacing = {0.8, 0.8, 0.8};
  s.modality = "CT";
  auto f = s.Frame<int16_t>(0);
  auto dist = [](double px, double py, double pz, double ax, double ay, double az, double bx, double by, double bz) {
    const double abx = bx - ax, aby = by - ay, abz = bz - az, apx = px - ax, apy = py - ay, apz = pz - az;
    const double t = std::clamp((abx * apx + aby * apy + abz * apz) / (abx * abx + aby * aby + abz * abz), 0.0, 1.0);
    return std::hypot(apx - t * abx, apy - t * aby, apz - t * abz);
  };
  for (int z = 0; z < 40; ++z)
    for (int y = 0; y < 40; ++y)
      for (int x = 0; x < 48; ++x) {
        const double d = std::min({dist(x, y, z, 3, 20, 20, 22, 20, 20) - 4, dist(x, y, z, 22, 20, 20, 44, 6, 20) - 2.5,
                                   dist(x, y, z, 22, 20, 20, 44, 34, 20) - 3});
        f[s.Index(x, y, z)] = static_cast<int16_t>((d <= 0 ? 400 : 0) + 1024);
      }
  return s;
}

CliArgs Args(std::vector<std::string> positional, std::map<std::string, std::string> options) {
  CliArgs a;
  a.positional = std::move(positional);
  a.options = std::move(options);
  return a;
}

TEST(VesselCommands, APhantomForkIsModelledFilledAndRendered) {
  const std::string dir = testing::MakeTempDir("vessels");
  const Study s = ForkPhantom();
  auto summary = RunVessels(s, Args({"vessels", "fork.nrrd"}, {{"seed-range", "300,500"},
                                                               {"allowed", "200,500"},
                                                               {"out", dir + "/tree.json"},
                                                               {"mesh", dir + "/fork.obj"},
                                                               {"region", dir + "/mask.nrrd"}}));
  ASSERT_TRUE(summary.ok()) << summary.status();
  const nlohmann::json j = nlohmann::json::parse(*summary);
  EXPECT_EQ(j["branches"], 3) << *summary;
  auto tree = ParseTreeJson(testing::ReadBytes(dir + "/tree.json"), "tree.json");
  ASSERT_TRUE(tree.ok()) << tree.status();
  EXPECT_EQ(tree->branches[0].parent, -1);
  EXPECT_NEAR(tree->branches[0].points.front()[0], 3, 2.5) << "rooted at the thick end";
  EXPECT_EQ(tree->geometry.spacing[0], 0.8);
  EXPECT_NE(testing::ReadBytes(dir + "/fork.obj").find("\nf "), std::string::npos);
  auto mask = LoadStudy(dir + "/mask.nrrd");
  ASSERT_TRUE(mask.ok()) << mask.status();
  EXPECT_EQ(mask->dims().x, 48);

  // Flow without a background, then over a MIP of the phantom.
  NrrdWriteOptions wo;
  ASSERT_TRUE(WriteNrrd(s, dir + "/fork.nrrd", wo).ok());
  auto flow = RunFlow(Args({"flow", dir + "/tree.json"}, {{"q0", "0.05"}, {"v0", "0.2"}, {"frames", "4"},
                                                          {"out", dir + "/frames"}, {"size", "96x80"},
                                                          {"backend", "cpu"}}),
                      nullptr);
  ASSERT_TRUE(flow.ok()) << flow.status();
  for (int k = 0; k < 4; ++k) {
    EXPECT_TRUE(std::filesystem::exists(absl::StrCat(dir, "/frames/frame_000", k, ".png"))) << k;
  }
  const nlohmann::json doc = nlohmann::json::parse(testing::ReadBytes(dir + "/frames/flow.json"));
  ASSERT_EQ(doc["per_frame"].size(), 4u);
  EXPECT_NEAR(doc["per_frame"][3]["injected_ml"].get<double>(), 0.2, 1e-12);
  EXPECT_GT(doc["per_frame"][3]["segments_with_fluid"].get<int>(), doc["per_frame"][0]["segments_with_fluid"].get<int>());
  auto over = RunFlow(Args({"flow", dir + "/tree.json"}, {{"q0", "0.05"}, {"v0", "0.2"}, {"frames", "2"},
                                                          {"out", dir + "/over"}, {"size", "96x80"},
                                                          {"backend", "cpu"}}),
                      &s);
  ASSERT_TRUE(over.ok()) << over.status();
  EXPECT_GT(nlohmann::json::parse(*over)["mip_ms"].get<double>(), 0);

  // Refusals name the problem.
  auto no_seed = RunVessels(s, Args({"vessels"}, {{"allowed", "0,1"}, {"out", dir + "/x.json"}}));
  EXPECT_NE(no_seed.status().message().find("--seed-range"), absl::string_view::npos) << no_seed.status();
  auto none = RunVessels(s, Args({"vessels"}, {{"seed-range", "3000,4000"}, {"allowed", "3000,4000"},
                                               {"out", dir + "/x.json"}}));
  EXPECT_EQ(none.status().code(), absl::StatusCode::kNotFound) << none.status();
  auto bad_frames = RunFlow(Args({"flow", dir + "/tree.json"}, {{"q0", "1"}, {"v0", "1"}, {"frames", "0"},
                                                                {"out", dir + "/y"}}),
                            nullptr);
  EXPECT_EQ(bad_frames.status().code(), absl::StatusCode::kInvalidArgument);
  testing::WriteBytes(dir + "/broken.json", "{\"kind\": \"voxcast-vessel-tree\"}");
  auto broken = RunFlow(Args({"flow", dir + "/broken.json"}, {{"q0", "1"}, {"v0", "1"}, {"frames", "2"},
                                                              {"out", dir + "/z"}}),
                        nullptr);
  EXPECT_NE(broken.status().message().find("broken.json"), absl::string_view::npos) << broken.status();
  const Study small = Study::Create({8, 8, 8, 1}, VoxelType::kI16).value();
  auto mismatch = RunFlow(Args({"flow", dir + "/tree.json"}, {{"q0", "1"}, {"v0", "1"}, {"frames", "2"},
                                                              {"out", dir + "/w"}}),
                          &small);
  EXPECT_NE(mismatch.status().message().find("--background"), absl::string_view::npos) << mismatch.status();
}

// The shared CTA (abdominal aorta with a stent graft): the lumen's tree, filled and drawn.
TEST(VesselCommands, SharedCtaAortaIsModelledAndRendered) {
  VOXCAST_REQUIRE_SHARED_DATA(data);
  auto study = LoadStudy(data + "/cta_aorta_stent/stent.nhdr");
  ASSERT_TRUE(study.ok()) << study.status();
  const std::string dir = testing::MakeTempDir("cta_vessels");
  // Rooted at the aorta's top, where it leaves the field of view (the inflow).
  auto summary = RunVessels(*study, Args({"vessels"}, {{"seed-range", "375,700"}, {"allowed", "300,700"},
                                                       {"max-diff", "130"}, {"min-voxels", "500"},
                                                       {"root", "65,96,255"}, {"out", dir + "/tree.json"}}));
  ASSERT_TRUE(summary.ok()) << summary.status();
  const nlohmann::json j = nlohmann::json::parse(*summary);
  EXPECT_GT(j["region_voxels"].get<int64_t>(), 50000) << "the lumen: tens of thousands of voxels";
  EXPECT_LT(j["skeleton_voxels"].get<int64_t>(), j["region_voxels"].get<int64_t>() / 20) << "a curve skeleton";
  auto tree = ParseTreeJson(testing::ReadBytes(dir + "/tree.json"), "tree.json");
  ASSERT_TRUE(tree.ok());
  // The root branch is the aorta: a radius of ~10-15 voxels.
  EXPECT_NEAR(tree->branches[0].points.front()[2], 253, 3);
  std::vector<double> r = tree->branches[0].radii;
  std::sort(r.begin(), r.end());
  EXPECT_GT(r[r.size() / 2], 8);
  EXPECT_LT(r[r.size() / 2], 20);
  auto flow = RunFlow(Args({"flow", dir + "/tree.json"}, {{"q0", "5"}, {"v0", "100"}, {"frames", "3"},
                                                          {"out", dir + "/frames"}, {"size", "128x256"},
                                                          {"backend", "cpu"}}),
                      &*study);
  ASSERT_TRUE(flow.ok()) << flow.status();
  // The last frame differs from the MIP where the contrast is.
  auto mip_only = RunFlow(Args({"flow", dir + "/tree.json"}, {{"q0", "5"}, {"v0", "100"}, {"frames", "3"},
                                                              {"out", dir + "/faint"}, {"size", "128x256"},
                                                              {"trail-opacity", "0.000001"}, {"backend", "cpu"}}),
                          &*study);
  ASSERT_TRUE(mip_only.ok());
  EXPECT_NE(testing::ReadBytes(dir + "/frames/frame_0002.png"), testing::ReadBytes(dir + "/faint/frame_0002.png"));
}

// The chest CT's right-lung vessels (non-contrast: vessels at soft-tissue values in air),
// grown inside a box in the lung.
TEST(VesselCommands, ChestCtLungVesselsAreModelled) {
  VOXCAST_REQUIRE_SHARED_DATA(data);
  auto study = LoadStudy(data + "/ct_chest_lidc0314/dicom");
  ASSERT_TRUE(study.ok()) << study.status();
  const std::string dir = testing::MakeTempDir("chest_vessels");
  auto summary = RunVessels(*study, Args({"vessels"}, {{"seed-range", "-100,300"}, {"allowed", "-450,300"},
                                                       {"crop", "135,230,60,180,380,120"}, {"min-voxels", "200"},
                                                       {"out", dir + "/tree.json"}}));
  ASSERT_TRUE(summary.ok()) << summary.status();
  const nlohmann::json j = nlohmann::json::parse(*summary);
  EXPECT_GT(j["branches"].get<int>(), 20) << "a branching tree";
  EXPECT_LT(j["skeleton_voxels"].get<int64_t>(), j["region_voxels"].get<int64_t>() / 4);
  auto tree = ParseTreeJson(testing::ReadBytes(dir + "/tree.json"), "tree.json");
  ASSERT_TRUE(tree.ok());
  for (const vessel::TreeBranch& b : tree->branches) {
    for (const vessel::Point3& p : b.points) {
      ASSERT_GE(p[0], 134);
      ASSERT_LE(p[0], 181);
      ASSERT_GE(p[2], 59);
      ASSERT_LE(p[2], 121);
    }
  }
}

}  // namespace
}  // namespace voxcast
