#include "server/vessel/vessel_cli.h"

#include <chrono>
#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <sstream>

#include <nlohmann/json.hpp>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "common/base/status_macros.h"
#include "common/volume/nrrd.h"
#include "server/render/image_io.h"
#include "server/api/render_flags.h"
#include "server/api/requests.h"
#include "server/render/render_cli.h"

namespace voxcast {
namespace {

absl::Status Numbers(const CliArgs& args, const std::string& flag, size_t count, std::vector<double>& out) {
  out.clear();
  for (absl::string_view part : absl::StrSplit(args.Get(flag), ',')) {
    double v;
    if (!absl::SimpleAtod(part, &v) || !std::isfinite(v)) {
      return absl::InvalidArgumentError(absl::StrCat("--", flag, " '", args.Get(flag), "': not a number list"));
    }
    out.push_back(v);
  }
  if (out.size() != count) {
    return absl::InvalidArgumentError(absl::StrCat("--", flag, " '", args.Get(flag), "': needs ", count, " numbers"));
  }
  return absl::OkStatus();
}

absl::Status Number(const CliArgs& args, const std::string& flag, double& out) {
  if (!args.options.count(flag)) return absl::OkStatus();
  if (!absl::SimpleAtod(args.Get(flag), &out) || !std::isfinite(out)) {
    return absl::InvalidArgumentError(absl::StrCat("--", flag, " '", args.Get(flag), "': not a number"));
  }
  return absl::OkStatus();
}

absl::Status WriteText(const std::string& path, const std::string& text) {
  std::ofstream f(path, std::ios::binary | std::ios::trunc);
  f << text;
  f.close();
  if (!f) return absl::UnavailableError(absl::StrCat(path, ": cannot write"));
  return absl::OkStatus();
}

double MsSince(std::chrono::steady_clock::time_point t0) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
}

}  // namespace

const std::set<std::string>& VesselValuedOptions() {
  static const auto* s = new std::set<std::string>{"seed-range", "allowed", "max-diff", "min-voxels", "connectivity",
                                                   "root", "control-spacing", "density", "mesh", "closing", "crop", "region"};
  return *s;
}

const std::set<std::string>& FlowValuedOptions() {
  static const auto* s = new std::set<std::string>{"q0", "v0", "background", "wash-steps", "trail-opacity"};
  return *s;
}

std::string TreeJson(const VesselTreeFile& t) {
  nlohmann::json j;
  j["kind"] = "voxcast-vessel-tree";
  const VolumeGeometry& g = t.geometry;
  j["dims"] = {g.dims.x, g.dims.y, g.dims.z};
  j["spacing"] = g.spacing;
  j["direction"] = g.direction;
  j["origin"] = g.origin;
  nlohmann::json branches = nlohmann::json::array();
  for (const vessel::TreeBranch& b : t.branches) {
    nlohmann::json points = nlohmann::json::array(), radii = nlohmann::json::array();
    // Three decimals: a thousandth of a voxel.
    auto r3 = [](double v) { return std::round(v * 1000) / 1000; };
    for (const vessel::Point3& p : b.points) points.push_back({r3(p[0]), r3(p[1]), r3(p[2])});
    for (double r : b.radii) radii.push_back(r3(r));
    branches.push_back({{"id", b.id}, {"parent", b.parent}, {"points", points}, {"radii", radii}});
  }
  j["branches"] = branches;
  return j.dump() + "\n";
}

absl::StatusOr<VesselTreeFile> ParseTreeJson(const std::string& text, const std::string& name) {
  auto bad = [&](const std::string& why) { return absl::InvalidArgumentError(absl::StrCat(name, ": ", why)); };
  const nlohmann::json j = nlohmann::json::parse(text, nullptr, /*allow_exceptions=*/false);
  if (j.is_discarded() || !j.is_object()) return bad("not a JSON object");
  if (!j.contains("kind") || j["kind"] != "voxcast-vessel-tree") return bad("kind is not \"voxcast-vessel-tree\"");
  auto numbers = [&](const char* key, size_t n, double* out) -> absl::Status {
    if (!j.contains(key) || !j[key].is_array() || j[key].size() != n) return bad(absl::StrCat(key, ": needs ", n, " numbers"));
    for (size_t i = 0; i < n; ++i) {
      if (!j[key][i].is_number() || !std::isfinite(j[key][i].get<double>())) return bad(absl::StrCat(key, ": not a number"));
      out[i] = j[key][i].get<double>();
    }
    return absl::OkStatus();
  };
  VesselTreeFile t;
  double dims[3];
  VOXCAST_RETURN_IF_ERROR(numbers("dims", 3, dims));
  for (double v : dims) {
    if (v < 1 || v > 1e6 || v != std::floor(v)) return bad("dims: not whole numbers in 1..1e6");
  }
  t.geometry.dims = {static_cast<int64_t>(dims[0]), static_cast<int64_t>(dims[1]), static_cast<int64_t>(dims[2]), 1};
  VOXCAST_RETURN_IF_ERROR(numbers("spacing", 3, t.geometry.spacing.data()));
  for (double s : t.geometry.spacing) {
    if (!(s > 0)) return bad("spacing: not positive");
  }
  VOXCAST_RETURN_IF_ERROR(numbers("direction", 9, t.geometry.direction.data()));
  VOXCAST_RETURN_IF_ERROR(numbers("origin", 3, t.geometry.origin.data()));
  const std::array<double, 9>& m = t.geometry.direction;
  const double det = m[0] * (m[4] * m[8] - m[5] * m[7]) - m[1] * (m[3] * m[8] - m[5] * m[6]) + m[2] * (m[3] * m[7] - m[4] * m[6]);
  if (!(std::abs(det) > 1e-6)) return bad("direction: a singular matrix");
  if (!j.contains("branches") || !j["branches"].is_array() || j["branches"].empty()) return bad("branches: none");
  const nlohmann::json& bs = j["branches"];
  for (size_t k = 0; k < bs.size(); ++k) {
    const nlohmann::json& b = bs[k];
    const std::string where = absl::StrCat("branch ", k);
    if (!b.is_object() || !b.contains("id") || !b["id"].is_number_integer() || b["id"].get<int64_t>() != static_cast<int64_t>(k)) {
      return bad(absl::StrCat(where, ": id must be ", k, " (ids in order from 0)"));
    }
    vessel::TreeBranch tb;
    tb.id = static_cast<int>(k);
    if (!b.contains("parent") || !b["parent"].is_number_integer()) return bad(absl::StrCat(where, ": no integer parent"));
    const int64_t parent = b["parent"].get<int64_t>();
    if (parent != -1 && (parent < 0 || parent >= static_cast<int64_t>(k))) {
      return bad(absl::StrCat(where, ": parent ", parent, " is not -1 or an earlier branch"));
    }
    if (parent == -1 && k != 0) return bad(absl::StrCat(where, ": only branch 0 may be the root"));
    tb.parent = static_cast<int>(parent);
    if (!b.contains("points") || !b["points"].is_array() || !b.contains("radii") || !b["radii"].is_array() ||
        b["points"].size() != b["radii"].size() || b["points"].size() < 2) {
      return bad(absl::StrCat(where, ": needs as many points as radii, two or more"));
    }
    for (const nlohmann::json& p : b["points"]) {
      if (!p.is_array() || p.size() != 3) return bad(absl::StrCat(where, ": a point is not [x, y, z]"));
      vessel::Point3 q;
      for (int a = 0; a < 3; ++a) {
        if (!p[a].is_number() || !std::isfinite(p[a].get<double>())) return bad(absl::StrCat(where, ": a point is not finite"));
        q[a] = p[a].get<double>();
      }
      tb.points.push_back(q);
    }
    for (const nlohmann::json& r : b["radii"]) {
      if (!r.is_number() || !(r.get<double>() >= 0) || !std::isfinite(r.get<double>())) {
        return bad(absl::StrCat(where, ": a radius is not a finite number >= 0"));
      }
      tb.radii.push_back(r.get<double>());
    }
    t.branches.push_back(std::move(tb));
  }
  return t;
}

absl::StatusOr<vessel::VesselModelOptions> VesselOptionsFromArgs(const CliArgs& args) {
  vessel::VesselModelOptions o;
  if (!args.Has("seed-range") || !args.Has("allowed")) {
    return absl::InvalidArgumentError("vessels needs --seed-range LO,HI and --allowed LO,HI (real values, HU for CT)");
  }
  std::vector<double> v;
  VOXCAST_RETURN_IF_ERROR(Numbers(args, "seed-range", 2, v));
  o.grow.seed_lo = v[0];
  o.grow.seed_hi = v[1];
  VOXCAST_RETURN_IF_ERROR(Numbers(args, "allowed", 2, v));
  o.grow.allowed_lo = v[0];
  o.grow.allowed_hi = v[1];
  o.grow.max_difference = o.grow.allowed_hi - o.grow.allowed_lo;
  VOXCAST_RETURN_IF_ERROR(Number(args, "max-diff", o.grow.max_difference));
  double min_voxels = 100, connectivity = 26, spacing = o.tree.control_spacing, density = o.tree.samples_per_voxel;
  VOXCAST_RETURN_IF_ERROR(Number(args, "min-voxels", min_voxels));
  VOXCAST_RETURN_IF_ERROR(Number(args, "connectivity", connectivity));
  VOXCAST_RETURN_IF_ERROR(Number(args, "control-spacing", spacing));
  VOXCAST_RETURN_IF_ERROR(Number(args, "density", density));
  double closing = o.closing_radius;
  VOXCAST_RETURN_IF_ERROR(Number(args, "closing", closing));
  for (auto [flag, v] : {std::pair<const char*, double>{"min-voxels", min_voxels}, {"connectivity", connectivity},
                         {"control-spacing", spacing}, {"closing", closing}}) {
    // Whole numbers in a range the casts below can hold; the bounds themselves are checked
    // by ValidateVesselModelOptions, as for the service.
    if (v != std::floor(v) || std::abs(v) > 1e15) return absl::InvalidArgumentError(absl::StrCat("--", flag, ": a whole number"));
  }
  o.grow.min_voxels = static_cast<int64_t>(min_voxels);
  o.grow.connectivity = static_cast<int>(std::clamp(connectivity, -1.0, 1e6));
  o.tree.control_spacing = static_cast<int>(std::clamp(spacing, -1.0, 1e6));
  o.tree.samples_per_voxel = density;
  o.closing_radius = static_cast<int>(std::clamp(closing, -1.0, 1e6));
  if (args.Has("crop")) {
    VOXCAST_RETURN_IF_ERROR(Numbers(args, "crop", 6, v));
    std::array<int64_t, 6> box;
    for (int k = 0; k < 6; ++k) {
      if (v[k] != std::floor(v[k])) return absl::InvalidArgumentError("--crop: whole voxel indices x0,y0,z0,x1,y1,z1");
      box[k] = static_cast<int64_t>(v[k]);
    }
    o.grow.box = box;
  }
  if (args.Has("root")) {
    VOXCAST_RETURN_IF_ERROR(Numbers(args, "root", 3, v));
    o.root = vessel::Point3{v[0], v[1], v[2]};
  }
  VOXCAST_RETURN_IF_ERROR(FieldAsFlag(ValidateVesselModelOptions(o), {{"seed_range", "seed-range"},
                                                                      {"allowed", "allowed"},
                                                                      {"max_diff", "max-diff"},
                                                                      {"min_voxels", "min-voxels"},
                                                                      {"connectivity", "connectivity"},
                                                                      {"closing", "closing"},
                                                                      {"control_spacing", "control-spacing"},
                                                                      {"density", "density"},
                                                                      {"root", "root"}}));
  return o;
}

VesselTreeFile TreeFileOf(const vessel::VesselModel& m) {
  VesselTreeFile t;
  t.geometry.dims = m.dims;
  t.geometry.spacing = m.spacing;
  t.geometry.direction = m.direction;
  t.geometry.origin = m.origin;
  t.branches = m.branches;
  return t;
}

absl::StatusOr<std::string> RunVessels(const Study& study, const CliArgs& args) {
  if (!args.Has("out")) return absl::InvalidArgumentError("vessels needs --out tree.json");
  VOXCAST_ASSIGN_OR_RETURN(const vessel::VesselModelOptions options, VesselOptionsFromArgs(args));
  int64_t frame = 0;
  if (args.Has("frame") && (!absl::SimpleAtoi(args.Get("frame"), &frame) || frame < 0 || frame >= study.dims().t)) {
    return absl::InvalidArgumentError(absl::StrCat("--frame '", args.Get("frame"), "': outside 0..", study.dims().t - 1));
  }
  VOXCAST_ASSIGN_OR_RETURN(const vessel::VesselModel model, vessel::ModelVessels(study, frame, options));
  const VesselTreeFile tree = TreeFileOf(model);
  VOXCAST_RETURN_IF_ERROR(WriteText(args.Get("out"), TreeJson(tree)));
  if (args.Has("mesh")) {
    VOXCAST_RETURN_IF_ERROR(WriteText(args.Get("mesh"), vessel::TreeMeshObj(model.branches, model.spacing)));
  }
  if (args.Has("region")) {
    // The region (1) and its skeleton (2) as a u8 volume on the study's grid.
    VOXCAST_ASSIGN_OR_RETURN(Study mask, Study::Create(model.dims, VoxelType::kU8));
    mask.spacing = study.spacing;
    mask.direction = study.direction;
    mask.origin = study.origin;
    mask.modality = "SEG";
    auto f = mask.Frame<uint8_t>(0);
    const Dims& b = model.box_dims;
    for (int64_t z = 0; z < b.z; ++z)
      for (int64_t y = 0; y < b.y; ++y)
        for (int64_t x = 0; x < b.x; ++x) {
          const int64_t i = (z * b.y + y) * b.x + x;
          const uint8_t v = model.skeleton[i] ? 2 : model.region[i] ? 1 : 0;
          f[mask.Index(x + model.box_lo[0], y + model.box_lo[1], z + model.box_lo[2])] = v;
        }
    VOXCAST_RETURN_IF_ERROR(WriteNrrd(mask, args.Get("region")));
  }
  int64_t samples = 0;
  for (const vessel::TreeBranch& b : model.branches) samples += static_cast<int64_t>(b.points.size());
  nlohmann::json j = {{"out", args.Get("out")},
                      {"branches", model.branches.size()},
                      {"centreline_samples", samples},
                      {"regions", model.regions},
                      {"region_voxels", model.region_voxels},
                      {"skeleton_voxels", model.skeleton_voxels},
                      {"closed_voxels", model.closed_voxels},
                      {"filled_voxels", model.filled_voxels},
                      {"thinning_iterations", model.thinning.iterations},
                      {"crowded_regions", model.thinning.crowded_regions},
                      {"grow_ms", model.grow_ms},
                      {"thin_ms", model.thin_ms},
                      {"tree_ms", model.tree_ms},
                      {"total_ms", model.total_ms}};
  if (args.Has("mesh")) j["mesh"] = args.Get("mesh");
  return j.dump();
}

absl::StatusOr<flow::FlowNetwork> FlowNetworkOf(const VesselTreeFile& tree) {
  const std::array<double, 3>& sp = tree.geometry.spacing;
  std::vector<flow::Vessel> vessels;
  for (const vessel::TreeBranch& b : tree.branches) {
    flow::Vessel v;
    v.parent = b.parent;
    for (size_t i = 0; i < b.points.size(); ++i) {
      v.points.push_back({b.points[i][0] * sp[0], b.points[i][1] * sp[1], b.points[i][2] * sp[2]});
    }
    for (size_t i = 0; i < b.points.size(); ++i) {
      // The spacing across the tangent: the root mean square of the spacings over the
      // directions of the cross-section plane (the voxel size for isotropic grids).
      const size_t lo = i == 0 ? 0 : i - 1, hi = std::min(b.points.size() - 1, i + 1);
      std::array<double, 3> t = {v.points[hi][0] - v.points[lo][0], v.points[hi][1] - v.points[lo][1],
                                 v.points[hi][2] - v.points[lo][2]};
      const double n = std::sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2]);
      double across2 = 0;
      for (int a = 0; a < 3; ++a) {
        const double ta = n > 0 ? t[a] / n : 1 / std::sqrt(3.0);
        across2 += sp[a] * sp[a] * (1 - ta * ta) / 2;
      }
      // A zero radius (a sample that fell outside the region) takes the branch's smallest
      // positive one: the flow needs every cross-section open.
      v.radii.push_back(b.radii[i] * std::sqrt(across2));
    }
    double smallest = 0;
    for (double r : v.radii) {
      if (r > 0 && (smallest == 0 || r < smallest)) smallest = r;
    }
    for (double& r : v.radii) {
      if (!(r > 0)) r = smallest > 0 ? smallest : 0.5 * std::min({sp[0], sp[1], sp[2]});
    }
    vessels.push_back(std::move(v));
  }
  return flow::FlowNetwork::Create(std::move(vessels));
}

absl::StatusOr<FlowScene> FlowScene::Create(const VesselTreeFile& tree, double q0, double v0, int steps) {
  FlowScene s;
  s.geometry_ = tree.geometry;
  VOXCAST_ASSIGN_OR_RETURN(s.network_, FlowNetworkOf(tree));
  // Every step keeps two values per segment: bounded, so a request cannot take the memory.
  constexpr double kMaxValues = 5e7;
  if (static_cast<double>(steps) * static_cast<double>(s.network_.segments().size()) > kMaxValues) {
    return absl::InvalidArgumentError(absl::StrCat(steps, " steps of ", s.network_.segments().size(),
                                                   " segments are more than ", kMaxValues, " values: fewer steps"));
  }
  // mL -> mm^3.
  VOXCAST_ASSIGN_OR_RETURN(s.frames_, s.network_.Simulate(q0 * 1000, v0 * 1000, steps));
  s.arrival_.assign(s.network_.segments().size(), steps);
  for (int k = steps - 1; k >= 0; --k) {
    for (size_t g = 0; g < s.arrival_.size(); ++g) {
      if (s.frames_[k].filled_volume[g] > 0) s.arrival_[g] = k;
    }
  }
  return s;
}

std::vector<TrailSegment> FlowScene::Trails(int step) const {
  std::vector<TrailSegment> out;
  if (step < 0 || step >= steps()) return out;
  const flow::FlowFrame& f = frames_[step];
  const std::array<double, 3>& sp = geometry_.spacing;
  const std::vector<flow::Segment>& segs = network_.segments();
  auto index = [&](const std::array<double, 3>& mm) { return Vec3d{mm[0] / sp[0], mm[1] / sp[1], mm[2] / sp[2]}; };
  for (int b = 0; b < network_.branch_count(); ++b) {
    const std::vector<int>& chain = network_.branch_segments(b);
    for (size_t k = 0; k < chain.size(); ++k) {
      const int g = chain[k];
      if (!(f.filled_length[g] > 0)) continue;
      const flow::Segment& s = segs[g];
      const double frac = std::min(1.0, f.filled_length[g] / s.length);
      TrailSegment t;
      std::array<double, 3> front;
      for (int a = 0; a < 3; ++a) front[a] = s.start[a] + (s.end[a] - s.start[a]) * frac;
      t.a = index(s.start);
      t.b = index(front);
      // Joints with the neighbours in the branch (a partly filled segment's front has none).
      // A child's first quad joins its parent's last at the bifurcation.
      const int parent = network_.parent(b);
      t.before = k > 0 ? index(segs[chain[k - 1]].start)
                 : parent >= 0 && !network_.branch_segments(parent).empty()
                     ? index(segs[network_.branch_segments(parent).back()].start)
                     : t.a;
      t.after = frac >= 1 && k + 1 < chain.size() ? index(segs[chain[k + 1]].end) : t.b;
      t.joined = true;
      t.ra = s.r1;
      t.rb = s.r1 + (s.r2 - s.r1) * frac;
      t.age = step - arrival_[g];
      out.push_back(t);
    }
  }
  return out;
}

absl::Status DrawFlowStep(RenderBackend& backend, const FlowScene& scene, int step, const ViewSetup& view,
                          const TrailStyle& style, RenderImage& image) {
  if (step < 0 || step >= scene.steps()) {
    return absl::OutOfRangeError(absl::StrCat("flow step ", step, " outside 0..", scene.steps() - 1));
  }
  const std::vector<TrailQuad> quads =
      ProjectTrails(scene.geometry(), view, image.width, image.height, scene.Trails(step), style);
  return backend.DrawTrails(quads, image);
}

absl::StatusOr<std::string> RunFlow(const CliArgs& args, const Study* background) {
  if (args.positional.size() < 2) return absl::InvalidArgumentError("flow needs a tree.json");
  if (!args.Has("out")) return absl::InvalidArgumentError("flow needs --out DIR");
  const std::string tree_path = args.positional[1];
  std::ifstream in(tree_path, std::ios::binary);
  if (!in) return absl::NotFoundError(absl::StrCat(tree_path, ": cannot read"));
  std::stringstream text;
  text << in.rdbuf();
  VOXCAST_ASSIGN_OR_RETURN(const VesselTreeFile tree, ParseTreeJson(text.str(), tree_path));
  double q0 = 0, v0 = 0, frames = 0;
  if (!args.Has("q0") || !args.Has("v0") || !args.Has("frames")) {
    return absl::InvalidArgumentError("flow needs --q0 ML_PER_S --v0 ML --frames N");
  }
  VOXCAST_RETURN_IF_ERROR(Number(args, "q0", q0));
  VOXCAST_RETURN_IF_ERROR(Number(args, "v0", v0));
  VOXCAST_RETURN_IF_ERROR(Number(args, "frames", frames));
  if (frames < 1 || frames > 100000 || frames != std::floor(frames)) {
    return absl::InvalidArgumentError("--frames: a whole number in 1..100000");
  }
  TrailStyle style;
  double wash = style.wash_steps, opacity = style.opacity;
  VOXCAST_RETURN_IF_ERROR(Number(args, "wash-steps", wash));
  VOXCAST_RETURN_IF_ERROR(Number(args, "trail-opacity", opacity));
  if (wash < 0 || !(opacity > 0) || opacity > 1) {
    return absl::InvalidArgumentError("--wash-steps >= 0, --trail-opacity in (0, 1]");
  }
  style.wash_steps = wash;
  style.opacity = static_cast<float>(opacity);
  const auto t_model = std::chrono::steady_clock::now();
  VOXCAST_ASSIGN_OR_RETURN(const FlowScene scene, FlowScene::Create(tree, q0, v0, static_cast<int>(frames)));
  const double simulate_ms = MsSince(t_model);
  // The view: the render flags (--size, --azimuth, --elevation, --zoom, --perspective,
  // --window, --level, --backend), over the background's geometry or the tree's.
  if (background) {
    const Dims bd = background->dims();
    if (bd.x != tree.geometry.dims.x || bd.y != tree.geometry.dims.y || bd.z != tree.geometry.dims.z) {
      return absl::InvalidArgumentError(absl::StrCat("--background is ", bd.x, "x", bd.y, "x", bd.z, ", the tree's study ",
                                                     tree.geometry.dims.x, "x", tree.geometry.dims.y, "x",
                                                     tree.geometry.dims.z));
    }
  }
  CliArgs render_args = args;
  render_args.options.erase("frames");
  render_args.options.erase("mode");
  VOXCAST_ASSIGN_OR_RETURN(RenderRequest request, background ? RenderRequestFromArgs(render_args, *background)
                                                              : RenderRequestFromArgs(render_args, 1, "CT"));
  request.mode = RenderMode::kMip;
  VOXCAST_ASSIGN_OR_RETURN(const ViewSetup view, MakeView(background ? GeometryOf(*background) : tree.geometry, request));
  std::string why;
  VOXCAST_ASSIGN_OR_RETURN(std::unique_ptr<RenderBackend> backend, MakeRenderBackend(args.Get("backend"), &why));
  // The MIP once: the view does not move between time steps.
  RenderImage base;
  double mip_ms = 0;
  if (background) {
    const auto t_mip = std::chrono::steady_clock::now();
    StudyBrickSource bricks(*background);
    VOXCAST_ASSIGN_OR_RETURN(base, backend->Render(*background, bricks, request));
    mip_ms = MsSince(t_mip);
  } else {
    base.width = request.width;
    base.height = request.height;
    base.rgba.assign(static_cast<size_t>(base.width) * base.height * 4, 0.0f);
  }
  const std::string dir = args.Get("out");
  std::error_code ec;
  std::filesystem::create_directories(dir, ec);
  if (ec) return absl::UnavailableError(absl::StrCat(dir, ": cannot create (", ec.message(), ")"));
  nlohmann::json frames_json = nlohmann::json::array();
  double draw_total = 0;
  for (int k = 0; k < scene.steps(); ++k) {
    RenderImage image = base;
    const auto t0 = std::chrono::steady_clock::now();
    VOXCAST_RETURN_IF_ERROR(DrawFlowStep(*backend, scene, k, view, style, image));
    const double ms = MsSince(t0);
    draw_total += ms;
    const std::string path = (std::filesystem::path(dir) / absl::StrFormat("frame_%04d.png", k)).string();
    VOXCAST_RETURN_IF_ERROR(WriteImage(image, path));
    const flow::FlowFrame& f = scene.frame(k);
    int64_t filled = 0;
    for (double l : f.filled_length) filled += l > 0;
    frames_json.push_back({{"step", k},
                           {"time_s", f.time},
                           {"injected_ml", f.injected / 1000},
                           {"outflow_ml", f.outflow / 1000},
                           {"segments_with_fluid", filled},
                           {"trails_ms", ms},
                           {"png", path}});
  }
  nlohmann::json summary = {{"out", dir},
                            {"frames", scene.steps()},
                            {"segments", scene.network().segments().size()},
                            {"branches", tree.branches.size()},
                            {"tree_volume_ml", scene.network().TotalVolume() / 1000},
                            {"simulate_ms", simulate_ms},
                            {"mip_ms", mip_ms},
                            {"trails_ms_mean", draw_total / scene.steps()},
                            {"backend", backend->name()}};
  nlohmann::json doc = summary;
  doc["per_frame"] = frames_json;
  VOXCAST_RETURN_IF_ERROR(WriteText((std::filesystem::path(dir) / "flow.json").string(), doc.dump(1) + "\n"));
  return summary.dump();
}

}  // namespace voxcast
