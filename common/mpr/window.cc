#include "common/mpr/window.h"

#include <algorithm>
#include <array>
#include <cmath>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"

namespace voxcast::mpr {

uint8_t VoiLinear8(double x, const Window& win) {
  const double w = std::max(1.0, win.width), c = win.centre;
  if (!(x > c - 0.5 - (w - 1) / 2)) return 0;  // NaN goes to 0 too
  if (x > c - 0.5 + (w - 1) / 2) return 255;
  const double y = ((x - (c - 0.5)) / (w - 1) + 0.5) * 255.0;
  return static_cast<uint8_t>(std::clamp(std::lround(y), 0L, 255L));
}

std::vector<uint8_t> VoiTable(const Window& w, double slope, double intercept, int64_t lo, int64_t hi) {
  std::vector<uint8_t> t(static_cast<size_t>(std::max<int64_t>(0, hi - lo + 1)));
  for (int64_t s = lo; s <= hi; ++s) t[s - lo] = VoiLinear8(static_cast<double>(s) * slope + intercept, w);
  return t;
}

std::span<const WindowPreset> WindowPresets() {
  // Width/centre in HU as the common reading presets give them (lung, mediastinum, bone,
  // brain, abdomen soft tissue, liver).
  static constexpr std::array<WindowPreset, 7> kPresets = {{
      {"lung", "CT", 1500, -600},
      {"mediastinum", "CT", 350, 50},
      {"bone", "CT", 2000, 500},
      {"brain", "CT", 80, 40},
      {"abdomen", "CT", 400, 50},
      {"liver", "CT", 150, 30},
      {"auto", "", 0, 0},
  }};
  return kPresets;
}

absl::StatusOr<WindowPreset> FindWindowPreset(absl::string_view name, absl::string_view modality) {
  std::vector<std::string> names;
  for (const WindowPreset& p : WindowPresets()) {
    names.push_back(p.name);
    if (name != p.name) continue;
    if (*p.modality && !absl::EqualsIgnoreCase(modality, p.modality)) {
      return absl::InvalidArgumentError(absl::StrCat("window preset '", name, "' is for ", p.modality,
                                                     " (Hounsfield units); this study's modality is '", modality,
                                                     "': use --window/--level or 'auto'"));
    }
    return p;
  }
  return absl::InvalidArgumentError(
      absl::StrCat("unknown window preset '", name, "'; presets: ", absl::StrJoin(names, ", ")));
}

std::optional<Window> PercentileWindow(std::vector<float> values, double lo_pct, double hi_pct) {
  values.erase(std::remove_if(values.begin(), values.end(), [](float v) { return !std::isfinite(v); }), values.end());
  if (values.empty()) return std::nullopt;
  // Nearest rank: the value of rank ceil(p / 100 * n) in ascending order (1-based).
  const auto rank = [&](double pct) {
    const double r = std::ceil(std::clamp(pct, 0.0, 100.0) / 100.0 * static_cast<double>(values.size()) - 1e-9);
    return static_cast<size_t>(std::clamp(r, 1.0, static_cast<double>(values.size()))) - 1;
  };
  const size_t r_lo = rank(lo_pct), r_hi = rank(hi_pct);
  std::nth_element(values.begin(), values.begin() + r_lo, values.end());
  const double lo = values[r_lo];
  std::nth_element(values.begin(), values.begin() + r_hi, values.end());
  const double hi = values[r_hi];
  // VoiLinear8 maps [c - 0.5 - (w-1)/2, c - 0.5 + (w-1)/2] onto 0..255: centre and width
  // chosen so that interval is [lo, hi]: lo is black, hi white.
  const double w = std::max(1.0, hi - lo + 1);
  return Window{w, lo + 0.5 + (w - 1) / 2};
}

std::optional<Window> DefaultSliceWindow(absl::string_view modality, std::vector<float> shown) {
  if (absl::EqualsIgnoreCase(modality, "CT")) {
    absl::StatusOr<WindowPreset> p = FindWindowPreset("abdomen", "CT");
    return Window{p->width, p->centre};
  }
  return PercentileWindow(std::move(shown));
}

Window ChooseSliceWindow(const std::optional<Window>& given, absl::string_view preset, absl::string_view modality,
                         std::span<const float> stored, double slope, double intercept) {
  if (given) return *given;
  std::vector<float> real;
  real.reserve(stored.size());
  for (float v : stored)
    if (!std::isnan(v)) real.push_back(static_cast<float>(v * slope + intercept));
  const std::optional<Window> w =
      preset == "auto" ? PercentileWindow(std::move(real)) : DefaultSliceWindow(modality, std::move(real));
  return w.value_or(Window{1, 0});
}

std::vector<uint8_t> GreyPixels(std::span<const float> stored, const Window& w, double slope, double intercept) {
  std::vector<uint8_t> out(stored.size());
  for (size_t i = 0; i < stored.size(); ++i) out[i] = std::isnan(stored[i]) ? 0 : VoiLinear8(stored[i] * slope + intercept, w);
  return out;
}

}  // namespace voxcast::mpr
