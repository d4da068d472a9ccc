#include "server/bench/vessel_bench.h"

#include <algorithm>
#include <chrono>
#include <iostream>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>

#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "common/vessel/model.h"
#include "common/volume/bricks.h"
#include "common/volume/volume_io.h"
#include "server/render/gl_backend_loader.h"
#include "server/render/render_cli.h"
#include "server/render/trails.h"
#include "server/vessel/vessel_cli.h"

namespace voxcast {
namespace {

double MsSince(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

int Fail(const absl::Status& s) {
  std::cerr << "voxcast-server: " << s.message() << "\n";
  return 1;
}

double Median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? 0 : v[v.size() / 2];
}

// The box [lo, lo + size) of frame 0 of `s` as a study of its own (geometry kept).
absl::StatusOr<Study> SubVolume(const Study& s, std::array<int64_t, 3> lo, Dims size) {
  Study out;
  VOXCAST_ASSIGN_OR_RETURN(out, Study::Create({size.x, size.y, size.z, 1}, s.type()));
  out.spacing = s.spacing;
  out.direction = s.direction;
  out.rescale_slope = s.rescale_slope;
  out.rescale_intercept = s.rescale_intercept;
  out.modality = s.modality;
  for (int r = 0; r < 3; ++r) {
    out.origin[r] = s.origin[r];
    for (int c = 0; c < 3; ++c) out.origin[r] += s.direction[3 * c + r] * s.spacing[c] * static_cast<double>(lo[c]);
  }
  const size_t vs = VoxelSize(s.type());
  const auto src = s.FrameBytesView(0);
  auto dst = out.FrameBytesMutable(0);
  for (int64_t z = 0; z < size.z; ++z)
    for (int64_t y = 0; y < size.y; ++y) {
      const size_t from = static_cast<size_t>(s.Index(lo[0], lo[1] + y, lo[2] + z)) * vs;
      const size_t to = static_cast<size_t>(out.Index(0, y, z)) * vs;
      std::copy(src.begin() + from, src.begin() + from + size.x * vs, dst.begin() + to);
    }
  return out;
}

// `s` upsampled 2x in x and y by nearest neighbour, slices [z0, z0 + nz): the CTA at the
// thesis's 256x256x120 with vessels twice as wide in voxels (spacing halved in x, y).
absl::StatusOr<Study> Upsampled(const Study& s, int64_t z0, int64_t nz) {
  Study out;
  const Dims d = s.dims();
  VOXCAST_ASSIGN_OR_RETURN(out, Study::Create({2 * d.x, 2 * d.y, nz, 1}, s.type()));
  out.spacing = {s.spacing[0] / 2, s.spacing[1] / 2, s.spacing[2]};
  out.direction = s.direction;
  out.origin = s.origin;
  out.rescale_slope = s.rescale_slope;
  out.rescale_intercept = s.rescale_intercept;
  out.modality = s.modality;
  const size_t vs = VoxelSize(s.type());
  const auto src = s.FrameBytesView(0);
  auto dst = out.FrameBytesMutable(0);
  for (int64_t z = 0; z < nz; ++z)
    for (int64_t y = 0; y < 2 * d.y; ++y)
      for (int64_t x = 0; x < 2 * d.x; ++x) {
        const size_t from = static_cast<size_t>(s.Index(x / 2, y / 2, z + z0)) * vs;
        std::copy(src.begin() + from, src.begin() + from + vs, dst.begin() + static_cast<size_t>(out.Index(x, y, z)) * vs);
      }
  return out;
}

struct Case {
  std::string dataset;
  const Study* study;
  vessel::VesselModelOptions options;
};

// The four modelling cases (the command lines of docs/results/vessels.md): the CTA's lumen
// inside the stent graft, the same at the thesis's 256x256x120, the chest's right-lung
// vessels, and those in a 256x256x120 part of the chest.
std::vector<Case> VesselCases(const Study& cta, const Study& cta256, const Study& chest, const Study& part) {
  vessel::VesselModelOptions aorta;  // the lumen inside the stent graft
  aorta.grow.seed_lo = 375;
  aorta.grow.seed_hi = 700;
  aorta.grow.allowed_lo = 300;
  aorta.grow.allowed_hi = 700;
  aorta.grow.max_difference = 130;
  aorta.grow.min_voxels = 500;
  aorta.root = vessel::Point3{65, 96, 255};  // the aorta's top, the inflow
  vessel::VesselModelOptions lung;  // vessels at soft-tissue values in the lung's air
  lung.grow.seed_lo = -100;
  lung.grow.seed_hi = 300;
  lung.grow.allowed_lo = -450;
  lung.grow.allowed_hi = 300;
  lung.grow.max_difference = 750;
  lung.grow.min_voxels = 200;
  lung.grow.box = std::array<int64_t, 6>{135, 230, 60, 180, 380, 120};
  vessel::VesselModelOptions lung_part = lung;
  lung_part.grow.box = std::array<int64_t, 6>{135, 102, 56, 180, 252, 116};
  vessel::VesselModelOptions aorta256 = aorta;
  aorta256.grow.min_voxels = 2000;
  aorta256.root = vessel::Point3{144, 132, 119};  // where the aorta crosses the top slice
  return {{"cta_aorta_stent", &cta, aorta},
          {"cta_aorta_stent 2x in x, y, slices 68..187 (256x256x120)", &cta256, aorta256},
          {"ct_chest_lidc0314 (right lung box)", &chest, lung},
          {"ct_chest_lidc0314 256x256x120 part", &part, lung_part}};
}

// §5.1 on one case, three runs: a JSON line of the model and the median stage times; returns
// the last run's model.
absl::StatusOr<vessel::VesselModel> BenchModel(const Case& c) {
  std::vector<double> grow, thin, tree, total;
  vessel::VesselModel m;
  for (int run = 0; run < 3; ++run) {
    VOXCAST_ASSIGN_OR_RETURN(m, vessel::ModelVessels(*c.study, 0, c.options));
    grow.push_back(m.grow_ms);
    thin.push_back(m.thin_ms);
    tree.push_back(m.tree_ms);
    total.push_back(m.total_ms);
  }
  const Dims& d = c.study->dims();
  int64_t samples = 0;
  for (const auto& b : m.branches) samples += static_cast<int64_t>(b.points.size());
  std::cout << nlohmann::json{{"kind", "vessels"},
                              {"dataset", c.dataset},
                              {"dims", {d.x, d.y, d.z}},
                              {"region_voxels", m.region_voxels},
                              {"skeleton_voxels", m.skeleton_voxels},
                              {"branches", m.branches.size()},
                              {"centreline_samples", samples},
                              {"thinning_iterations", m.thinning.iterations},
                              {"grow_ms", Median(grow)},
                              {"thin_ms", Median(thin)},
                              {"tree_ms", Median(tree)},
                              {"model_ms", Median(total)},
                              {"model_ms_first_run", total.front()},
                              {"runs", 3},
                              {"target_model_ms_256x256x120", 1000}}
                   .dump()
            << std::endl;
  return m;
}

// Every k-th centreline sample of each branch (ends kept): about 400 conical segments over
// the whole tree.
void ThinToAbout400Segments(VesselTreeFile& tree) {
  int64_t samples = 0;
  for (const auto& b : tree.branches) samples += static_cast<int64_t>(b.points.size()) - 1;
  const double keep = std::min(1.0, 400.0 / std::max<int64_t>(1, samples));
  for (auto& b : tree.branches) {
    const size_t n = b.points.size();
    const size_t want = std::max<size_t>(2, static_cast<size_t>(std::lround((n - 1) * keep)) + 1);
    std::vector<vessel::Point3> p;
    std::vector<double> r;
    for (size_t k = 0; k < want; ++k) {
      const size_t i = want == 1 ? 0 : k * (n - 1) / (want - 1);
      p.push_back(b.points[i]);
      r.push_back(b.radii[i]);
    }
    b.points = p;
    b.radii = r;
  }
}

// The whole tree as trails (the worst case: every segment opacified), in voxels.
std::vector<TrailSegment> AllSegmentTrails(const FlowScene& scene, const std::array<double, 3>& sp) {
  std::vector<TrailSegment> all;
  for (const flow::Segment& g : scene.network().segments()) {
    TrailSegment t;
    for (int a = 0; a < 3; ++a) {
      t.a[a] = g.start[a] / sp[a];
      t.b[a] = g.end[a] / sp[a];
    }
    t.ra = g.r1;
    t.rb = g.r2;
    all.push_back(t);
  }
  return all;
}

// The flow scene of the CTA's tree, drawn by one backend (§5.3 hybrid rendering).
struct FlowBench {
  static constexpr int kSteps = 64;
  const Study& cta;
  const FlowScene& scene;
  std::vector<TrailSegment> all;  // every segment, for the worst case
  size_t branches = 0;
  double v0_ml = 0, simulate_ms = 0;

  // kSteps frames over a blank image or the CTA's MIP: a JSON line of frame times.
  absl::Status Run(RenderBackend& backend, bool with_mip) const {
    RenderRequest req;
    req.mode = RenderMode::kMip;
    req.width = req.height = 512;
    RenderImage base;
    double mip_ms = 0;
    if (with_mip) {
      StudyBrickSource bricks(cta);
      const auto t0 = std::chrono::steady_clock::now();
      absl::StatusOr<RenderImage> mip = backend.Render(cta, bricks, req);
      if (!mip.ok()) return mip.status();
      mip_ms = MsSince(t0);
      base = *std::move(mip);
    } else {
      base.width = base.height = 512;
      base.rgba.assign(512 * 512 * 4, 0.0f);
    }
    // Each frame: the view turns a degree (the quads' orientation is recomputed) and the
    // fluid advances a step; and, on the same view, the worst case of every segment drawn.
    // The image copy is the frame's clear (or its background).
    std::vector<double> frame_ms, all_ms;
    int64_t quads = 0, quads_sum = 0;
    for (int k = 0; k < kSteps; ++k) {
      req.camera.azimuth_deg = k;
      VOXCAST_ASSIGN_OR_RETURN(const auto view, MakeView(GeometryOf(cta), req));
      auto t0 = std::chrono::steady_clock::now();
      RenderImage image = base;
      VOXCAST_RETURN_IF_ERROR(DrawFlowStep(backend, scene, k, view, TrailStyle{}, image));
      frame_ms.push_back(MsSince(t0));
      t0 = std::chrono::steady_clock::now();
      image = base;
      const std::vector<TrailQuad> q = ProjectTrails(GeometryOf(cta), view, 512, 512, all, TrailStyle{});
      VOXCAST_RETURN_IF_ERROR(backend.DrawTrails(q, image));
      all_ms.push_back(MsSince(t0));
      quads = static_cast<int64_t>(scene.Trails(k).size());
      quads_sum += quads;
    }
    std::sort(all_ms.begin(), all_ms.end());
    std::vector<double> sorted = frame_ms;
    std::sort(sorted.begin(), sorted.end());
    double mean = 0;
    for (double v : frame_ms) mean += v / frame_ms.size();
    std::cout << nlohmann::json{{"kind", "flow"},
                                {"dataset", "cta_aorta_stent tree"},
                                {"backend", backend.name()},
                                {"size", 512},
                                {"segments", scene.network().segments().size()},
                                {"branches", branches},
                                {"steps", kSteps},
                                {"quads_last_frame", quads},
                                {"quads_mean", static_cast<double>(quads_sum) / kSteps},
                                {"v0_ml", v0_ml},
                                {"background", with_mip ? "mip" : "none"},
                                {"mip_ms", mip_ms},
                                {"simulate_ms", simulate_ms},
                                {"frame_ms_mean", mean},
                                {"frame_ms_p50", sorted[sorted.size() / 2]},
                                {"frame_ms_max", sorted.back()},
                                {"all_segments_frame_ms_p50", all_ms[all_ms.size() / 2]},
                                {"all_segments_frame_ms_max", all_ms.back()},
                                {"target_frame_ms", 5}}
                     .dump()
              << std::endl;
    return absl::OkStatus();
  }
};

}  // namespace

// Modelling times (§5.1) on the four cases, then flow frames (§5.3) of the CTA's tree on
// every backend that loads.
int RunVesselBench(const CliArgs& args) {
  const std::string data = args.Get("data", "../shared/data");
  auto cta = LoadStudy(data + "/cta_aorta_stent/stent.nhdr");
  if (!cta.ok()) return Fail(cta.status());
  auto chest = LoadStudy(data + "/ct_chest_lidc0314/dicom");
  if (!chest.ok()) return Fail(chest.status());
  // The chest's right lung: x 0..255, y 128..383, z 4..123 is a 256x256x120 part.
  auto part = SubVolume(*chest, {0, 128, 4}, {256, 256, 120, 1});
  if (!part.ok()) return Fail(part.status());
  auto cta256 = Upsampled(*cta, 68, 120);
  if (!cta256.ok()) return Fail(cta256.status());
  std::optional<vessel::VesselModel> cta_model;
  for (const Case& c : VesselCases(*cta, *cta256, *chest, *part)) {
    auto m = BenchModel(c);
    if (!m.ok()) return Fail(m.status());
    if (c.study == &*cta) cta_model = *std::move(m);
  }

  // Flow frames: the CTA's tree sampled to about 400 segments.
  VesselTreeFile tree = TreeFileOf(*cta_model);
  ThinToAbout400Segments(tree);
  // Three times the tree's volume at 5 mL/s: the tree fills and stays full to the end.
  auto network = FlowNetworkOf(tree);
  if (!network.ok()) return Fail(network.status());
  const double v0_ml = 3 * network->TotalVolume() / 1000;
  const auto t0 = std::chrono::steady_clock::now();
  auto scene = FlowScene::Create(tree, 5, v0_ml, FlowBench::kSteps);
  if (!scene.ok()) return Fail(scene.status());
  const double simulate_ms = MsSince(t0);
  const FlowBench bench{.cta = *cta,
                        .scene = *scene,
                        .all = AllSegmentTrails(*scene, tree.geometry.spacing),
                        .branches = tree.branches.size(),
                        .v0_ml = v0_ml,
                        .simulate_ms = simulate_ms};
  for (const std::string name : {"cpu", "egl", "osmesa"}) {
    std::string why;
    auto backend = MakeRenderBackend(name, &why);
    if (!backend.ok()) {
      std::cerr << "voxcast-server: bench vessels: " << name << " skipped: " << backend.status().message() << "\n";
      continue;
    }
    for (bool with_mip : {false, true}) {
      if (absl::Status s = bench.Run(**backend, with_mip); !s.ok()) return Fail(s);
    }
  }
  return 0;
}

}  // namespace voxcast
