// Patient directions of image edges: the letters a reading page writes at the middle of each
// edge (DICOM PS3.3 C.7.6.1.1.1, Patient Orientation: L/R, A/P, H/F; voxcast writes S/I for
// head and feet as radiologists' viewers do). Patient coordinates are DICOM's LPS: +x the
// patient's left, +y posterior, +z superior.
#ifndef VOXCAST_COMMON_MPR_ORIENTATION_H_
#define VOXCAST_COMMON_MPR_ORIENTATION_H_

#include <array>
#include <string>

namespace voxcast::mpr {

using Vec3 = std::array<double, 3>;

// A direction's component counts in its label once its share of the unit vector reaches
// this: an axis tilted up to acos(1 - ...) keeps one letter. 0.3 means a second letter
// appears past about 17.5 degrees of obliquity (sin 17.5 deg = 0.3), as viewers show "AL"
// only for a plainly oblique edge, not for a gantry tilt of a few degrees.
inline constexpr double kOrientationComponent = 0.3;

// The letters of the patient direction `d` points to (any length; normalised here), the
// strongest component first: (1, 0, 0) "L", (0, -1, 0) "A", (0.7, -0.7, 0) "LA" (ties by
// the axis order x, y, z), (0, 0, 0) or a non-finite vector "".
std::string PatientDirectionLabel(const Vec3& d);

// The four edges of an image whose columns run along `right` and rows along `down` (patient
// directions of +column and +row).
struct EdgeLabels {
  std::string left, right, top, bottom;
  bool operator==(const EdgeLabels&) const = default;
};
EdgeLabels EdgeLabelsOf(const Vec3& right, const Vec3& down);

}  // namespace voxcast::mpr

#endif  // VOXCAST_COMMON_MPR_ORIENTATION_H_
