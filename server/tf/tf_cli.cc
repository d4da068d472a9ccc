#include "server/tf/tf_cli.h"

#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <set>
#include <sstream>

#include <nlohmann/json.hpp>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "common/tf/lh.h"
#include "common/volume/nrrd.h"
#include "common/volume/volume_io.h"
#include "server/api/render_flags.h"
#include "server/api/requests.h"
#include "server/render/image_io.h"

namespace voxcast {
namespace {

absl::Status BadFlag(absl::string_view flag, absl::string_view want) {
  return absl::InvalidArgumentError(absl::StrCat("--", flag, " takes ", want));
}

absl::StatusOr<std::string> ReadText(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::NotFoundError(absl::StrCat(path, ": cannot open"));
  std::ostringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

}  // namespace

const std::set<std::string>& TfValuedOptions() {
  static const auto* s =
      new std::set<std::string>{"labels", "histogram", "clusters", "bandwidth-lh", "bandwidth-xyz", "bins",
                                "gradient-fraction"};
  return *s;
}

const std::set<std::string>& TfFlagOptions() {
  static const auto* s = new std::set<std::string>{"three-step"};
  return *s;
}

absl::StatusOr<AutoTfOptions> AutoTfOptionsFromArgs(const CliArgs& args) {
  AutoTfOptions o;
  if (args.Has("clusters") && !absl::SimpleAtoi(args.Get("clusters"), &o.clusters)) {
    return BadFlag("clusters", "a count from 1 to 65535");
  }
  if (args.Has("bandwidth-lh")) {
    double pct = 0;
    if (!absl::SimpleAtod(args.Get("bandwidth-lh"), &pct)) return BadFlag("bandwidth-lh", "a percentage of max_LH in (0, 100]");
    o.bandwidth_lh = pct / 100;
  }
  if (args.Has("bins") && !absl::SimpleAtoi(args.Get("bins"), &o.bins)) return BadFlag("bins", "a histogram size from 8 to 4096");
  if (args.Has("gradient-fraction") && !absl::SimpleAtod(args.Get("gradient-fraction"), &o.lh.gradient_fraction)) {
    return BadFlag("gradient-fraction", "a fraction in [0, 1)");
  }
  o.three_step = args.Has("three-step");
  if (args.Has("bandwidth-xyz") && !absl::SimpleAtod(args.Get("bandwidth-xyz"), &o.bandwidth_xyz_mm)) {
    return BadFlag("bandwidth-xyz", "a spatial bandwidth in mm");
  }
  // The bounds are the service's (server/api/requests.h), named here by their flags.
  VOXCAST_RETURN_IF_ERROR(FieldAsFlag(ValidateAutoTfOptions(o), {{"clusters", "clusters"},
                                                                 {"bandwidth_lh", "bandwidth-lh"},
                                                                 {"bandwidth_xyz", "bandwidth-xyz"},
                                                                 {"bins", "bins"},
                                                                 {"gradient_fraction", "gradient-fraction"}}));
  return o;
}

absl::StatusOr<std::string> RunTfAuto(const Study& study, const CliArgs& args) {
  if (!args.Has("out")) return absl::InvalidArgumentError("tf auto needs --out tf.json");
  VOXCAST_ASSIGN_OR_RETURN(const AutoTfOptions options, AutoTfOptionsFromArgs(args));
  int64_t frame = 0;
  if (args.Has("frame") && !absl::SimpleAtoi(args.Get("frame"), &frame)) return BadFlag("frame", "a frame index");
  VOXCAST_ASSIGN_OR_RETURN(std::unique_ptr<AutoTf> tf, AutoTf::Design(study, frame, options));
  const std::string out = args.Get("out");
  nlohmann::json j = nlohmann::json::parse(tf->ToJson());
  j["frame"] = frame;
  if (args.Has("labels")) {
    const std::string labels_path = args.Get("labels");
    VOXCAST_ASSIGN_OR_RETURN(Study labels, Study::Create({study.dims().x, study.dims().y, study.dims().z, 1}, VoxelType::kU16));
    labels.spacing = study.spacing;
    labels.origin = study.origin;
    labels.direction = study.direction;
    labels.series_description = "voxcast LH cluster labels";
    const std::vector<uint16_t> l = tf->Labels();
    std::copy(l.begin(), l.end(), labels.Frame<uint16_t>(0).begin());
    VOXCAST_RETURN_IF_ERROR(WriteNrrd(labels, labels_path, {.gzip = true}));
    // Relative to tf.json when both are in one tree, so the pair can be moved together.
    std::error_code ec;
    const auto rel = std::filesystem::relative(std::filesystem::absolute(labels_path),
                                               std::filesystem::absolute(out).parent_path(), ec);
    j["labels"] = ec ? std::filesystem::absolute(labels_path).string() : rel.string();
  }
  {
    std::ofstream f(out, std::ios::binary);
    f << j.dump(1) << "\n";
    if (!f) return absl::PermissionDeniedError(absl::StrCat(out, ": cannot write"));
  }
  if (args.Has("histogram")) {
    VOXCAST_ASSIGN_OR_RETURN(const std::string png, LhHistogramPng(tf->histogram()));
    std::ofstream f(args.Get("histogram"), std::ios::binary);
    f << png;
    if (!f) return absl::PermissionDeniedError(absl::StrCat(args.Get("histogram"), ": cannot write"));
  }
  const AutoTfTimings& t = tf->timings();
  nlohmann::json summary = {{"out", out},
                            {"frame", frame},
                            {"clusters", tf->clusters().size()},
                            {"initial_clusters", tf->initial_clusters()},
                            {"non_boundary_removed", tf->removed_clusters()},
                            {"small_dropped", tf->dropped_clusters()},
                            {"boundary_voxels", tf->field().voxel.size()},
                            {"ms",
                             {{"gradients_lh", t.gradients_lh},
                              {"gradients", tf->field().gradient_ms},
                              {"lh_tracking", tf->field().tracking_ms},
                              {"histogram", t.histogram},
                              {"mean_shift_lh", t.mean_shift_lh},
                              {"mean_shift_xyz", t.mean_shift_xyz},
                              {"neighbours", t.neighbours},
                              {"hierarchy", t.hierarchy},
                              {"visual", t.visual}}}};
  return summary.dump();
}

absl::StatusOr<std::string> LhHistogramPng(const LhHistogram& h) {
  const std::vector<uint8_t> rgb = LhHistogramImage(h);
  RenderImage image;
  image.width = image.height = h.n;
  image.rgba.resize(static_cast<size_t>(h.n) * h.n * 4);
  for (size_t p = 0; p < static_cast<size_t>(h.n) * h.n; ++p) {
    for (int c = 0; c < 3; ++c) image.rgba[p * 4 + c] = rgb[p * 3 + c] / 255.0f;
    image.rgba[p * 4 + 3] = 1;
  }
  return EncodePng(image);
}

bool IsClusterTfFile(const std::string& path) {
  if (!absl::EndsWith(path, ".json")) return false;
  auto text = ReadText(path);
  if (!text.ok()) return false;
  const nlohmann::json j = nlohmann::json::parse(*text, nullptr, false);
  return j.is_object() && j.value("kind", "") == "lh-clusters";
}

absl::StatusOr<ClusterTfFile> ParseClusterTf(const std::string& text, const std::string& tf_path) {
  const nlohmann::json j = nlohmann::json::parse(text, nullptr, false);
  auto bad = [&](absl::string_view why) { return absl::InvalidArgumentError(absl::StrCat(tf_path, ": ", why)); };
  if (!j.is_object() || !j.contains("kind") || !j["kind"].is_string() || j["kind"] != "lh-clusters") {
    return bad("not a cluster transfer function");
  }
  if (!j.contains("labels") || !j["labels"].is_string() || j["labels"].get<std::string>().empty()) {
    return bad("names no label volume (write one with tf auto --labels FILE.nrrd)");
  }
  if (!j.contains("range") || !j["range"].is_array() || j["range"].size() != 2 || !j["range"][0].is_number() ||
      !std::isfinite(j["range"][0].get<double>())) {
    return bad("no value range");
  }
  ClusterTfFile out;
  out.labels = j["labels"].get<std::string>();
  out.vmin = j["range"][0].get<double>();
  if (!j.contains("clusters") || !j["clusters"].is_array()) return bad("no clusters array");
  std::set<int> ids;
  for (const nlohmann::json& c : j["clusters"]) {
    if (!c.is_object() || !c.contains("id") || !c["id"].is_number_integer() || !c.contains("opacity") ||
        !c["opacity"].is_number() || !c.contains("colour") || !c["colour"].is_array() || c["colour"].size() != 3 ||
        !c.contains("max_gradient") || !c["max_gradient"].is_number() || !c.contains("max_value") ||
        !c["max_value"].is_number()) {
      return bad("a cluster without id, opacity, colour, max_gradient and max_value");
    }
    const int64_t id = c["id"].get<int64_t>();
    if (id < 1 || id > 65535 || !ids.insert(static_cast<int>(id)).second) {
      return bad(absl::StrCat("cluster id ", id, " is out of range or repeated"));
    }
    TfCluster t;
    t.id = static_cast<int>(id);
    t.opacity = c["opacity"].get<float>();
    for (int k = 0; k < 3; ++k) {
      if (!c["colour"][k].is_number()) return bad(absl::StrCat("cluster ", t.id, ": colour is not three numbers"));
      t.colour[k] = c["colour"][k].get<float>();
    }
    t.max_gradient = c["max_gradient"].get<float>();
    t.max_value = c["max_value"].get<float>();
    if (!(t.opacity >= 0 && t.opacity <= 1) || !(t.max_gradient >= 0) || !std::isfinite(t.max_gradient) ||
        !std::isfinite(t.max_value)) {
      return bad(absl::StrCat("cluster ", t.id, ": opacity outside 0..1, or a bad max_gradient or max_value"));
    }
    for (float v : t.colour) {
      if (!(v >= 0 && v <= 1)) return bad(absl::StrCat("cluster ", t.id, ": colour outside 0..1"));
    }
    out.clusters.push_back(t);
  }
  return out;
}

absl::StatusOr<std::vector<std::array<uint8_t, 4>>> ApplyClusterTf(const std::string& tf_path, const Study& study,
                                                                  int64_t frame) {
  VOXCAST_ASSIGN_OR_RETURN(const std::string text, ReadText(tf_path));
  VOXCAST_ASSIGN_OR_RETURN(const ClusterTfFile file, ParseClusterTf(text, tf_path));
  const double vmin = file.vmin;
  std::map<int, TfCluster> clusters;
  for (const TfCluster& c : file.clusters) clusters[c.id] = c;
  std::filesystem::path labels_path = file.labels;
  if (labels_path.is_relative()) labels_path = std::filesystem::path(tf_path).parent_path() / labels_path;
  VOXCAST_ASSIGN_OR_RETURN(Study labels, LoadStudy(labels_path.string()));
  const Dims& d = study.dims();
  if (labels.type() != VoxelType::kU16 || labels.dims().x != d.x || labels.dims().y != d.y || labels.dims().z != d.z) {
    return absl::InvalidArgumentError(absl::StrCat(labels_path.string(), ": a u16 label volume of ", d.x, "x", d.y, "x",
                                                   d.z, " is needed for this study"));
  }
  if (frame < 0 || frame >= d.t) return absl::InvalidArgumentError(absl::StrCat("frame ", frame, " outside 0..", d.t - 1));
  const std::vector<float> values = FrameAsFloat(study, frame);
  const std::vector<std::array<float, 3>> g = FitGradients(values, d, study.spacing);
  const auto l = labels.Frame<uint16_t>(0);
  std::vector<std::array<uint8_t, 4>> out(values.size(), {0, 0, 0, 0});
  for (size_t i = 0; i < values.size(); ++i) {
    if (l[i] == 0) continue;
    auto it = clusters.find(l[i]);
    if (it == clusters.end()) {
      return absl::DataLossError(absl::StrCat(labels_path.string(), ": voxel ", i, " has label ", l[i], " that ",
                                              tf_path, " does not define"));
    }
    const float m = std::sqrt(g[i][0] * g[i][0] + g[i][1] * g[i][1] + g[i][2] * g[i][2]);
    out[i] = ClusterVoxelRgba(it->second, m, values[i], vmin);
  }
  return out;
}

}  // namespace voxcast
