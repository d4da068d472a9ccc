#include "common/tf/transfer_function.h"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <sstream>

#include <nlohmann/json.hpp>

#include "absl/strings/str_cat.h"

namespace voxcast {
namespace {

struct PresetDef {
  const char* name;
  TfSpace space;
  std::vector<std::array<double, 5>> points;  // value, r, g, b, a
};

// Opacities are per one-voxel step; colours follow the usual radiology palettes.
const std::vector<PresetDef>& Presets() {
  static const auto* presets = new std::vector<PresetDef>{
      {"ct-bone",
       TfSpace::kRescaled,
       {{-1000, 0, 0, 0, 0}, {150, 0.80, 0.55, 0.35, 0}, {300, 0.95, 0.85, 0.70, 0.15},
        {700, 1.0, 0.97, 0.90, 0.60}, {3000, 1.0, 1.0, 1.0, 0.90}}},
      {"ct-soft-tissue",
       TfSpace::kRescaled,
       {{-1000, 0, 0, 0, 0}, {-200, 0.60, 0.30, 0.20, 0}, {-50, 0.85, 0.55, 0.40, 0.04},
        {60, 0.90, 0.40, 0.35, 0.20}, {200, 1.0, 0.85, 0.75, 0.30}, {1000, 1.0, 1.0, 0.95, 0.60},
        {3000, 1.0, 1.0, 1.0, 0.80}}},
      {"ct-angio",
       TfSpace::kRescaled,
       {{-1000, 0, 0, 0, 0}, {100, 0.70, 0.10, 0.10, 0}, {200, 0.90, 0.20, 0.15, 0.30},
        {400, 1.0, 0.60, 0.50, 0.70}, {1000, 1.0, 1.0, 0.95, 0.90}, {3000, 1.0, 1.0, 1.0, 0.95}}},
      {"ct-lung",
       TfSpace::kRescaled,
       {{-1000, 0, 0, 0, 0}, {-920, 0.55, 0.65, 0.90, 0}, {-750, 0.70, 0.80, 0.95, 0.04},
        {-500, 0.85, 0.75, 0.75, 0.06}, {-300, 0.90, 0.50, 0.40, 0}, {3000, 0.90, 0.50, 0.40, 0}}},
      {"mr-default",
       TfSpace::kNormalized,
       {{0, 0, 0, 0, 0}, {0.08, 0.30, 0.30, 0.30, 0}, {0.30, 0.65, 0.60, 0.55, 0.08},
        {0.70, 0.95, 0.90, 0.85, 0.40}, {1.0, 1.0, 1.0, 1.0, 0.80}}},
  };
  return *presets;
}

bool InUnit(float v) { return v >= 0.0f && v <= 1.0f; }

}  // namespace

absl::StatusOr<TransferFunction> TransferFunction::Create(TfSpace space, std::vector<TfPoint> points) {
  if (points.empty()) return absl::InvalidArgumentError("transfer function has no points");
  for (const TfPoint& p : points) {
    if (!std::isfinite(p.value)) return absl::InvalidArgumentError("transfer function point value is not finite");
    if (!InUnit(p.color.r) || !InUnit(p.color.g) || !InUnit(p.color.b) || !InUnit(p.color.a)) {
      return absl::InvalidArgumentError(absl::StrCat("transfer function point at ", p.value,
                                                     ": colour and opacity must lie in 0..1"));
    }
  }
  std::stable_sort(points.begin(), points.end(), [](const TfPoint& a, const TfPoint& b) { return a.value < b.value; });
  TransferFunction tf;
  tf.space_ = space;
  tf.points_ = std::move(points);
  return tf;
}

std::vector<std::string> TransferFunction::PresetNames() {
  std::vector<std::string> out;
  for (const PresetDef& p : Presets()) out.push_back(p.name);
  return out;
}

absl::StatusOr<TransferFunction> TransferFunction::Preset(absl::string_view name) {
  for (const PresetDef& p : Presets()) {
    if (name != p.name) continue;
    std::vector<TfPoint> pts;
    for (const auto& v : p.points) {
      pts.push_back({v[0], {static_cast<float>(v[1]), static_cast<float>(v[2]), static_cast<float>(v[3]),
                            static_cast<float>(v[4])}});
    }
    return Create(p.space, std::move(pts));
  }
  return absl::NotFoundError(absl::StrCat("no transfer function preset '", name, "'"));
}

absl::StatusOr<TransferFunction> TransferFunction::FromJson(absl::string_view text) {
  nlohmann::json j = nlohmann::json::parse(text.begin(), text.end(), nullptr, /*allow_exceptions=*/false);
  if (j.is_discarded() || !j.is_object()) return absl::InvalidArgumentError("transfer function is not a JSON object");
  TfSpace space = TfSpace::kStored;
  if (j.contains("space")) {
    if (!j["space"].is_string()) return absl::InvalidArgumentError("transfer function 'space' must be a string");
    const std::string s = j["space"].get<std::string>();
    if (s == "hu" || s == "rescaled") space = TfSpace::kRescaled;
    else if (s == "normalized") space = TfSpace::kNormalized;
    else if (s != "stored") {
      return absl::InvalidArgumentError(absl::StrCat("transfer function space '", s, "': use hu, stored or normalized"));
    }
  }
  if (!j.contains("points") || !j["points"].is_array()) {
    return absl::InvalidArgumentError("transfer function needs a 'points' array");
  }
  if (j["points"].size() > 65536) return absl::InvalidArgumentError("transfer function has too many points");
  std::vector<TfPoint> pts;
  for (const auto& p : j["points"]) {
    if (!p.is_array() || p.size() != 5) {
      return absl::InvalidArgumentError("each transfer function point is [value, r, g, b, a]");
    }
    double v[5];
    for (int i = 0; i < 5; ++i) {
      if (!p[i].is_number()) return absl::InvalidArgumentError("transfer function point entries must be numbers");
      v[i] = p[i].get<double>();
    }
    pts.push_back({v[0], {static_cast<float>(v[1]), static_cast<float>(v[2]), static_cast<float>(v[3]),
                          static_cast<float>(v[4])}});
  }
  return Create(space, std::move(pts));
}

absl::StatusOr<TransferFunction> TransferFunction::Load(const std::string& preset_or_path) {
  auto preset = Preset(preset_or_path);
  if (preset.ok()) return preset;
  std::ifstream f(preset_or_path);
  if (!f) {
    return absl::NotFoundError(absl::StrCat("'", preset_or_path, "' is neither a transfer function preset (",
                                            [] {
                                              std::string s;
                                              for (const auto& n : PresetNames()) s += (s.empty() ? "" : ", ") + n;
                                              return s;
                                            }(),
                                            ") nor a readable file"));
  }
  std::stringstream ss;
  ss << f.rdbuf();
  auto tf = FromJson(ss.str());
  if (!tf.ok()) return absl::InvalidArgumentError(absl::StrCat(preset_or_path, ": ", tf.status().message()));
  return tf;
}

std::string TransferFunction::ToJson() const {
  nlohmann::json j;
  j["space"] = space_ == TfSpace::kRescaled ? "hu" : space_ == TfSpace::kNormalized ? "normalized" : "stored";
  j["points"] = nlohmann::json::array();
  for (const TfPoint& p : points_) j["points"].push_back({p.value, p.color.r, p.color.g, p.color.b, p.color.a});
  return j.dump();
}

Rgba TransferFunction::Evaluate(double value) const {
  if (points_.empty()) return {};
  if (!(value > points_.front().value)) return points_.front().color;  // NaN too
  if (value >= points_.back().value) return points_.back().color;
  auto it = std::upper_bound(points_.begin(), points_.end(), value,
                             [](double v, const TfPoint& p) { return v < p.value; });
  const TfPoint& b = *it;
  const TfPoint& a = *(it - 1);
  const double span = b.value - a.value;
  const float f = span > 0 ? static_cast<float>((value - a.value) / span) : 1.0f;
  return {a.color.r + f * (b.color.r - a.color.r), a.color.g + f * (b.color.g - a.color.g),
          a.color.b + f * (b.color.b - a.color.b), a.color.a + f * (b.color.a - a.color.a)};
}

TransferLut::TransferLut(const TransferFunction& tf, const Study& study, int entries, double opacity_exponent)
    : TransferLut(tf, study.StoredRange(), study.rescale_slope, study.rescale_intercept, entries, opacity_exponent) {}

TransferLut::TransferLut(const TransferFunction& tf, std::pair<double, double> range, double slope, double intercept,
                         int entries, double opacity_exponent)
    : TransferLut(tf, range.first, range.second, slope, intercept, entries, opacity_exponent) {}

TransferLut::TransferLut(const TransferFunction& tf, double stored_min, double stored_max, double slope,
                         double intercept, int entries, double opacity_exponent)
    : tf_(tf), lo_(stored_min), hi_(std::max(stored_min, stored_max)) {
  switch (tf.space()) {
    case TfSpace::kStored: slope_ = 1; intercept_ = 0; break;
    case TfSpace::kRescaled: slope_ = slope; intercept_ = intercept; break;
    case TfSpace::kNormalized:
      slope_ = hi_ > lo_ ? 1.0 / (hi_ - lo_) : 0.0;
      intercept_ = hi_ > lo_ ? -lo_ / (hi_ - lo_) : 0.0;
      break;
  }
  entries = std::max(entries, 2);
  table_.resize(entries);
  for (int i = 0; i < entries; ++i) {
    const double stored = lo_ + (hi_ - lo_) * i / (entries - 1);
    table_[i] = tf_.Evaluate(ToSpace(stored));
    if (opacity_exponent != 1.0 && table_[i].a > 0) {
      table_[i].a = static_cast<float>(1.0 - std::pow(1.0 - std::min(table_[i].a, 1.0f), opacity_exponent));
    }
  }
  scale_ = hi_ > lo_ ? (entries - 1) / (hi_ - lo_) : 0.0;
  max_levels_.emplace_back(entries);
  for (int i = 0; i < entries; ++i) max_levels_[0][i] = table_[i].a;
  for (int k = 1; (1 << k) <= entries; ++k) {
    const std::vector<float>& prev = max_levels_[k - 1];
    std::vector<float> level(entries - (1 << k) + 1);
    for (size_t i = 0; i < level.size(); ++i) level[i] = std::max(prev[i], prev[i + (1 << (k - 1))]);
    max_levels_.push_back(std::move(level));
  }
}

float TransferLut::MaxOpacity(double stored_lo, double stored_hi) const {
  // Over the table entries that Lookup interpolates between for any value in the interval,
  // so a brick is skipped exactly when every sample in it would be transparent.
  if (stored_lo > stored_hi) std::swap(stored_lo, stored_hi);
  const double last = static_cast<double>(table_.size() - 1);
  double x0 = std::clamp((stored_lo - lo_) * scale_, 0.0, last);
  double x1 = std::clamp((stored_hi - lo_) * scale_, 0.0, last);
  if (std::isnan(x0) || std::isnan(x1)) {  // a NaN range (float volumes): assume anything
    x0 = 0;
    x1 = last;
  }
  const size_t i0 = static_cast<size_t>(std::floor(x0));
  const size_t i1 = std::min(static_cast<size_t>(std::ceil(x1)), table_.size() - 1);
  const size_t len = i1 - i0 + 1;
  const int k = 63 - __builtin_clzll(len);  // floor(log2(len))
  return std::max(max_levels_[k][i0], max_levels_[k][i1 + 1 - (size_t{1} << k)]);
}

}  // namespace voxcast
