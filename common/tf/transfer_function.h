// Transfer functions: 1-D piecewise-linear RGBA over stored, rescaled (HU) or normalized
// values, read from JSON or named presets. The renderer consumes a TransferFunction through
// a baked lookup table over the study's stored range, so the per-cluster transfer
// functions of thesis chapter 4 (a label volume plus RGBA per cluster) can plug in as a
// second kind of classification later without changing the samplers.
#ifndef VOXCAST_COMMON_TF_TRANSFER_FUNCTION_H_
#define VOXCAST_COMMON_TF_TRANSFER_FUNCTION_H_

#include <array>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "common/volume/study.h"

namespace voxcast {

struct Rgba {
  float r = 0, g = 0, b = 0, a = 0;
};

// What the control points' values mean.
enum class TfSpace {
  kStored,      // stored voxel values
  kRescaled,    // stored * slope + intercept (Hounsfield units for CT)
  kNormalized,  // 0 = the study's minimum, 1 = its maximum (for MR, whose scale is arbitrary)
};

struct TfPoint {
  double value = 0;
  Rgba color;  // r, g, b in 0..1, a = opacity per reference sampling distance (one voxel)
};

class TransferFunction {
 public:
  TransferFunction() = default;
  // Points need not be sorted; equal values make a step. InvalidArgument for no points,
  // non-finite values or colours outside 0..1.
  static absl::StatusOr<TransferFunction> Create(TfSpace space, std::vector<TfPoint> points);

  // Presets: ct-bone, ct-soft-tissue, ct-angio, ct-lung (Hounsfield units), mr-default
  // (normalized). NotFound for an unknown name.
  static absl::StatusOr<TransferFunction> Preset(absl::string_view name);
  static std::vector<std::string> PresetNames();

  // {"space": "hu"|"stored"|"normalized", "points": [[value, r, g, b, a], ...]}.
  // InvalidArgument naming the problem for anything else.
  static absl::StatusOr<TransferFunction> FromJson(absl::string_view json);
  // A preset name, or else a path to a JSON file.
  static absl::StatusOr<TransferFunction> Load(const std::string& preset_or_path);
  std::string ToJson() const;

  TfSpace space() const { return space_; }
  const std::vector<TfPoint>& points() const { return points_; }

  // Colour and opacity at `value` (in this function's space): linear between points,
  // constant beyond the ends.
  Rgba Evaluate(double value) const;

 private:
  TfSpace space_ = TfSpace::kStored;
  std::vector<TfPoint> points_;  // sorted by value
};

// A transfer function baked for one study: `entries` samples over the stored range
// [stored_min, stored_max], plus the exact maximum opacity over any stored interval, which
// decides whether a brick is transparent.
class TransferLut {
 public:
  // `opacity_exponent` corrects opacity for the sampling distance: alpha' = 1 - (1 -
  // alpha)^exponent with exponent = step / reference distance (1: no correction).
  TransferLut(const TransferFunction& tf, const Study& study, int entries = 4096, double opacity_exponent = 1.0);
  TransferLut(const TransferFunction& tf, double stored_min, double stored_max, double slope,
              double intercept, int entries = 4096, double opacity_exponent = 1.0);

  double stored_min() const { return lo_; }
  double stored_max() const { return hi_; }
  const std::vector<Rgba>& table() const { return table_; }

  // Linear interpolation in the table at a stored value.
  Rgba Lookup(double stored) const {
    double x = (stored - lo_) * scale_;
    if (!(x > 0)) x = 0;  // also catches NaN
    const double last = static_cast<double>(table_.size() - 1);
    if (x >= last) return table_.back();
    const size_t i = static_cast<size_t>(x);
    const float f = static_cast<float>(x - static_cast<double>(i));
    const Rgba& a = table_[i];
    const Rgba& b = table_[i + 1];
    return {a.r + f * (b.r - a.r), a.g + f * (b.g - a.g), a.b + f * (b.b - a.b), a.a + f * (b.a - a.a)};
  }

  // Largest opacity Lookup can return for any stored value in [lo, hi]: the maximum over
  // the table entries that bracket the interval. A brick whose range gives 0 is transparent.
  float MaxOpacity(double stored_lo, double stored_hi) const;

 private:
  TransferLut(const TransferFunction& tf, std::pair<double, double> range, double slope, double intercept,
              int entries, double opacity_exponent);
  TransferFunction tf_;
  double lo_, hi_, scale_;
  double slope_, intercept_;  // stored -> the function's space
  std::vector<Rgba> table_;
  // Sparse table of opacity maxima: max_levels_[k][i] = max alpha over entries [i, i + 2^k),
  // so MaxOpacity is O(1) however wide the interval (it runs per brick and per cell).
  std::vector<std::vector<float>> max_levels_;
  double ToSpace(double stored) const { return stored * slope_ + intercept_; }
};

}  // namespace voxcast

#endif  // VOXCAST_COMMON_TF_TRANSFER_FUNCTION_H_
