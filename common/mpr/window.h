// Grey windows: DICOM's linear VOI function, the named CT presets, and the automatic window
// from a histogram's percentiles (what MR, which has no absolute scale, and projections
// default to). Windows are in real values (stored * rescale slope + intercept: Hounsfield
// units for CT).
#ifndef VOXCAST_COMMON_MPR_WINDOW_H_
#define VOXCAST_COMMON_MPR_WINDOW_H_

#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace voxcast::mpr {

// Window width and centre (DICOM Window Width (0028,1051) and Window Center (0028,1050)).
struct Window {
  double width = 1;
  double centre = 0;
  bool operator==(const Window&) const = default;
};

// DICOM PS3.3 C.11.2.1.2.1, the LINEAR function, to 8 bits:
//   x <= c - 0.5 - (w - 1) / 2  -> 0
//   x >  c - 0.5 + (w - 1) / 2  -> 255
//   else ((x - (c - 0.5)) / (w - 1) + 0.5) * 255, rounded to the nearest level.
// A width below 1 (which DICOM does not allow) acts as 1: a threshold at c - 0.5.
uint8_t VoiLinear8(double x, const Window& w);

// A table of VoiLinear8 over every stored value of an integer type: entry s - lo is the
// grey of stored value s (real value s * slope + intercept), for lo <= s <= hi.
std::vector<uint8_t> VoiTable(const Window& w, double slope, double intercept, int64_t lo, int64_t hi);

// A named preset. CT presets are in Hounsfield units; "auto" is the percentile window of
// what is shown (AutoWindow).
struct WindowPreset {
  const char* name;
  const char* modality;  // "CT", or "" for any
  double width, centre;  // unused for "auto"
};
// lung 1500/-600, mediastinum 350/50, bone 2000/500, brain 80/40, abdomen 400/50,
// liver 150/30 (width/centre, HU), auto.
std::span<const WindowPreset> WindowPresets();
// The preset named `name`; InvalidArgument naming the presets otherwise. `modality` is the
// study's: a CT preset on a study that is not CT is refused (its numbers are Hounsfield
// units), naming the modality.
absl::StatusOr<WindowPreset> FindWindowPreset(absl::string_view name, absl::string_view modality);

// The window spanning the `lo_pct`..`hi_pct` percentiles of `values` (real units; NaNs are
// skipped): MR's default, and every projection's. Width at least 1; nullopt when there is
// no finite value. Exact order statistics (nth_element), not a binned estimate: percentile
// p is the value of nearest rank ceil(p / 100 * n) (1-based, ascending).
std::optional<Window> PercentileWindow(std::vector<float> values, double lo_pct = 1, double hi_pct = 99);

// The window a slice of a study of `modality` gets when the request names none: CT the
// "abdomen" preset (soft tissue, the reading default of most CT protocols); anything else
// (MR, PET, unknown) the 1st-99th percentile window of `shown` (the slice's own real
// values), as MR intensities have no absolute scale.
std::optional<Window> DefaultSliceWindow(absl::string_view modality, std::vector<float> shown);

// The window a slice is shown with: `given` (a request's window/level, or a named preset's)
// when set; "auto" the 1st-99th percentiles of the slice's real values; otherwise the
// modality's default (DefaultSliceWindow). `stored` are the slice's stored values (NaN
// outside the volume), real = stored * slope + intercept.
Window ChooseSliceWindow(const std::optional<Window>& given, absl::string_view preset, absl::string_view modality,
                         std::span<const float> stored, double slope, double intercept);
// The 8-bit grey of each stored value through `w` (VoiLinear8 of the real value); NaN, outside
// the volume, is black.
std::vector<uint8_t> GreyPixels(std::span<const float> stored, const Window& w, double slope, double intercept);

}  // namespace voxcast::mpr

#endif  // VOXCAST_COMMON_MPR_WINDOW_H_
