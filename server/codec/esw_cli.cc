#include "server/codec/esw_cli.h"

#include <cmath>

#include <nlohmann/json.hpp>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "common/base/codec_option_names.h"

namespace voxcast {

const std::set<std::string>& EswValuedOptions() { return EswValuedOptionNames(); }

const std::set<std::string>& EswFlagOptions() { return EswFlagOptionNames(); }

namespace {
absl::Status Int(const CliArgs& a, const std::string& name, int lo, int hi, int& out) {
  if (!a.options.count(name)) return absl::OkStatus();
  int v;
  if (!absl::SimpleAtoi(a.Get(name), &v) || v < lo || v > hi) {
    return absl::InvalidArgumentError(absl::StrCat("--", name, " must be an integer in ", lo, "..", hi, ", not '",
                                                   a.Get(name), "'"));
  }
  out = v;
  return absl::OkStatus();
}
absl::Status Real(const CliArgs& a, const std::string& name, double lo, double& out) {
  if (!a.options.count(name)) return absl::OkStatus();
  double v;
  if (!absl::SimpleAtod(a.Get(name), &v) || !(v >= lo) || !std::isfinite(v)) {
    return absl::InvalidArgumentError(
        absl::StrCat("--", name, " must be a finite number >= ", lo, ", not '", a.Get(name), "'"));
  }
  out = v;
  return absl::OkStatus();
}
}  // namespace

absl::StatusOr<esw::EswOptions> ParseEswOptions(const CliArgs& a) {
  esw::EswOptions o;
  absl::Status s;
  // 8..16 as documented (the thesis's 8..12, and up to 16); the library takes smaller books
  // for experiments.
  if (!(s = Int(a, "codebook-bits", 8, 16, o.codebook_bits)).ok()) return s;
  if (!(s = Real(a, "theta1", 0, o.theta1)).ok()) return s;
  if (!(s = Real(a, "theta2", 0, o.theta2)).ok()) return s;
  if (!(s = Int(a, "gop", 1, static_cast<int>(esw::kMaxChain) + 1, o.gop)).ok()) return s;
  if (!(s = Int(a, "refine", 0, 50, o.refine)).ok()) return s;
  if (!(s = Int(a, "stages", 1, esw::kMaxStages, o.stages)).ok()) return s;
  if (!(s = Int(a, "window", 0, esw::kMaxWindow, o.window)).ok()) return s;
  if (!(s = Int(a, "zstd-level", 1, 22, o.zstd_level)).ok()) return s;
  // --max-error E in stored units, `auto` (the default: 1/16 of the study's range) or `none`
  // (the thesis's scheme, no bound).
  if (a.options.count("max-error") && a.Get("max-error") == "none") {
    o.max_error = -1;
    o.max_error_of_range = 0;
  } else if (a.options.count("max-error") && a.Get("max-error") != "auto") {
    if (!(s = Real(a, "max-error", 0, o.max_error)).ok()) {
      return absl::InvalidArgumentError(absl::StrCat(s.message(), " (or auto, none)"));
    }
  }
  if (a.options.count("search")) {
    auto v = esw::ParseSearchAlgorithm(a.Get("search"));
    if (!v.ok()) return v.status();
    o.search = *v;
  }
  if (a.options.count("measure")) {
    auto v = esw::ParseDistortionMeasure(a.Get("measure"));
    if (!v.ok()) return v.status();
    o.measure = *v;
  }
  if (a.options.count("entropy")) {
    const std::string e = a.Get("entropy");
    if (e != "none" && e != "zstd") return absl::InvalidArgumentError("--entropy must be none or zstd");
    o.zstd = e == "zstd";
  }
  o.compact = a.Has("compact") || o.stages > 1;  // the residual-stages mode stores compact means
  if (a.Has("no-motion")) o.motion = false;
  if (a.Has("share-codebooks")) o.share_codebooks = true;
  return o;
}

std::string EswOptionsJson(const esw::EswOptions& o) {
  nlohmann::json j = {{"codebook_bits", o.codebook_bits},
                      {"theta1", o.theta1},
                      {"theta2", o.theta2},
                      {"motion", o.motion},
                      {"gop", o.gop},
                      {"search", std::string(esw::SearchAlgorithmName(o.search))},
                      {"measure", std::string(esw::DistortionMeasureName(o.measure))},
                      {"window", o.window},
                      {"refine", o.refine},
                      {"entropy", o.zstd ? "zstd" : "none"},
                      {"stages", o.stages},
                      {"compact", o.compact},
                      {"share_codebooks", o.share_codebooks}};
  // Unbounded (the thesis's scheme) has neither key, as before the bound existed.
  if (o.max_error >= 0) {
    j["max_error"] = o.max_error;
  } else if (o.max_error_of_range > 0) {
    j["max_error_of_range"] = o.max_error_of_range;
  }
  return j.dump();
}

}  // namespace voxcast
