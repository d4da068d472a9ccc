#include "server/render/view.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "absl/strings/str_cat.h"

namespace voxcast {
namespace {

Vec3d Cross(const Vec3d& a, const Vec3d& b) {
  return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
}
double Dot(const Vec3d& a, const Vec3d& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
Vec3d Normalized(const Vec3d& a) {
  const double n = std::sqrt(Dot(a, a));
  return n > 0 ? Vec3d{a[0] / n, a[1] / n, a[2] / n} : a;
}

// 3x3 row-major inverse; false when singular.
bool Invert(const std::array<double, 9>& m, std::array<double, 9>& inv) {
  const double det = m[0] * (m[4] * m[8] - m[5] * m[7]) - m[1] * (m[3] * m[8] - m[5] * m[6]) +
                     m[2] * (m[3] * m[7] - m[4] * m[6]);
  // Singular relative to the columns' lengths: a grid of 1 um voxels is as regular as one of
  // 1 mm; only (nearly) parallel axes are degenerate.
  double scale = 1;
  for (int c = 0; c < 3; ++c) scale *= std::sqrt(m[c] * m[c] + m[3 + c] * m[3 + c] + m[6 + c] * m[6 + c]);
  if (!(std::abs(det) > 1e-9 * scale) || !std::isfinite(det) || !(scale > 0)) return false;
  inv = {(m[4] * m[8] - m[5] * m[7]) / det, (m[2] * m[7] - m[1] * m[8]) / det, (m[1] * m[5] - m[2] * m[4]) / det,
         (m[5] * m[6] - m[3] * m[8]) / det, (m[0] * m[8] - m[2] * m[6]) / det, (m[2] * m[3] - m[0] * m[5]) / det,
         (m[3] * m[7] - m[4] * m[6]) / det, (m[1] * m[6] - m[0] * m[7]) / det, (m[0] * m[4] - m[1] * m[3]) / det};
  return true;
}

Vec3d Apply(const std::array<double, 9>& m, const Vec3d& v) {
  return {m[0] * v[0] + m[1] * v[1] + m[2] * v[2], m[3] * v[0] + m[4] * v[1] + m[5] * v[2],
          m[6] * v[0] + m[7] * v[1] + m[8] * v[2]};
}

}  // namespace

VolumeGeometry GeometryOf(const Study& s) { return VolumeGeometry{s.dims(), s.spacing, s.direction, s.origin}; }

absl::StatusOr<ViewSetup> MakeView(const Study& study, const RenderRequest& r) { return MakeView(GeometryOf(study), r); }

absl::StatusOr<ViewSetup> MakeView(const VolumeGeometry& study, const RenderRequest& r) {
  if (r.width < 1 || r.height < 1 || r.width > 16384 || r.height > 16384) {
    return absl::InvalidArgumentError(absl::StrCat("image size ", r.width, "x", r.height, " outside 1..16384"));
  }
  if (!(r.step >= kMinRenderStep && r.step <= kMaxRenderStep)) {
    return absl::InvalidArgumentError(
        absl::StrCat("sample step ", r.step, " outside ", kMinRenderStep, "..", kMaxRenderStep, " (smallest spacings)"));
  }
  if (!(r.camera.zoom >= kMinZoom && r.camera.zoom <= kMaxZoom)) {
    return absl::InvalidArgumentError(absl::StrCat("zoom ", r.camera.zoom, " outside ", kMinZoom, "..", kMaxZoom));
  }
  if (!(std::abs(r.camera.azimuth_deg) <= kMaxCameraAngleDeg) || !(std::abs(r.camera.elevation_deg) <= kMaxCameraAngleDeg)) {
    return absl::InvalidArgumentError(absl::StrCat("camera angles must be finite and within +-", kMaxCameraAngleDeg,
                                                   " degrees"));
  }
  if (r.camera.perspective && !(r.camera.fov_deg > 1 && r.camera.fov_deg < 170)) {
    return absl::InvalidArgumentError(absl::StrCat("field of view ", r.camera.fov_deg, " outside (1, 170) degrees"));
  }
  const Dims& d = study.dims;
  ViewSetup v;
  // The box reaches the outer faces of the boundary voxels (half a voxel beyond their
  // centres; samples there clamp to the edge), so a one-voxel crop box has thickness and no
  // ray grazes the box exactly where the voxel centres lie.
  v.box_lo = {-0.5, -0.5, -0.5};
  v.box_hi = {d.x - 0.5, d.y - 0.5, d.z - 0.5};
  if (r.crop) {
    const int64_t n[3] = {d.x, d.y, d.z};
    for (int a = 0; a < 3; ++a) {
      if (r.crop->lo[a] < 0 || r.crop->hi[a] >= n[a] || r.crop->lo[a] > r.crop->hi[a]) {
        return absl::InvalidArgumentError(absl::StrCat("crop box axis ", a, " [", r.crop->lo[a], ", ", r.crop->hi[a],
                                                       "] outside the volume 0..", n[a] - 1));
      }
      v.box_lo[a] = r.crop->lo[a] - 0.5;
      v.box_hi[a] = r.crop->hi[a] + 0.5;
    }
  }
  // Index -> world: p = origin + axes * i, axes = direction columns scaled by spacing.
  std::array<double, 9> axes;
  for (int row = 0; row < 3; ++row)
    for (int col = 0; col < 3; ++col) axes[row * 3 + col] = study.direction[3 * col + row] * study.spacing[col];
  if (!Invert(axes, v.inv_axes)) return absl::InvalidArgumentError("degenerate volume geometry (singular axes)");
  v.origin = study.origin;
  auto to_world = [&](const Vec3d& i) {
    const Vec3d w = Apply(axes, i);
    return Vec3d{study.origin[0] + w[0], study.origin[1] + w[1], study.origin[2] + w[2]};
  };
  const Vec3d c_index = {(v.box_lo[0] + v.box_hi[0]) / 2, (v.box_lo[1] + v.box_hi[1]) / 2,
                         (v.box_lo[2] + v.box_hi[2]) / 2};
  const Vec3d center = to_world(c_index);
  // Bounding-sphere radius of the (cropped) box, at least half a voxel.
  double radius = 0;
  for (int corner = 0; corner < 8; ++corner) {
    const Vec3d ci = {corner & 1 ? v.box_hi[0] : v.box_lo[0], corner & 2 ? v.box_hi[1] : v.box_lo[1],
                      corner & 4 ? v.box_hi[2] : v.box_lo[2]};
    const Vec3d w = to_world(ci);
    radius = std::max(radius, std::sqrt(Dot({w[0] - center[0], w[1] - center[1], w[2] - center[2]},
                                            {w[0] - center[0], w[1] - center[1], w[2] - center[2]})));
  }
  // Orbit: forward is +y (anterior -> posterior) at azimuth 0, turned about +z (superior).
  const double az = r.camera.azimuth_deg * M_PI / 180, el = r.camera.elevation_deg * M_PI / 180;
  const Vec3d horizontal = {std::sin(az), std::cos(az), 0};
  v.forward = Normalized({std::cos(el) * horizontal[0], std::cos(el) * horizontal[1], -std::sin(el)});
  Vec3d right = Cross(v.forward, {0, 0, 1});
  if (std::sqrt(Dot(right, right)) < 1e-9) right = {std::cos(az), -std::sin(az), 0};  // looking straight down/up
  v.right = Normalized(right);
  v.up = Cross(v.right, v.forward);
  const double aspect = static_cast<double>(r.width) / r.height;
  v.perspective = r.camera.perspective;
  double distance = 2 * radius;
  if (v.perspective) {
    v.tan_half_fov = std::tan(r.camera.fov_deg * M_PI / 360);
    distance = radius / std::sin(r.camera.fov_deg * M_PI / 360) / r.camera.zoom;
  }
  v.half_height = radius / r.camera.zoom;
  v.half_width = v.half_height * aspect;
  v.eye = {center[0] - distance * v.forward[0], center[1] - distance * v.forward[1], center[2] - distance * v.forward[2]};
  const double min_spacing = std::min({study.spacing[0], study.spacing[1], study.spacing[2]});
  v.reference_mm = min_spacing;
  v.step_mm = r.step * min_spacing;
  // No ray crosses more than the box's bounding sphere.
  const double samples = static_cast<double>(r.width) * r.height * std::ceil(2 * radius / v.step_mm + 1);
  if (!(samples <= kMaxRenderSamples)) {
    return absl::InvalidArgumentError(absl::StrCat("the view asks for about ", samples, " samples (", r.width, "x", r.height,
                                                   " rays at step ", r.step, "); at most ", kMaxRenderSamples,
                                                   ": take a larger step or a smaller frame"));
  }
  return v;
}

void ViewSetup::Ray(int px, int py, int width, int height, Vec3d& o_index, Vec3d& d_index, Vec3d* dir_world) const {
  const double sx = ((px + 0.5) / width) * 2 - 1;
  const double sy = 1 - ((py + 0.5) / height) * 2;
  Vec3d o, d;
  if (perspective) {
    const double aspect = static_cast<double>(width) / height;
    o = eye;
    d = Normalized({forward[0] + (sx * aspect * right[0] + sy * up[0]) * tan_half_fov,
                    forward[1] + (sx * aspect * right[1] + sy * up[1]) * tan_half_fov,
                    forward[2] + (sx * aspect * right[2] + sy * up[2]) * tan_half_fov});
  } else {
    o = {eye[0] + sx * half_width * right[0] + sy * half_height * up[0],
         eye[1] + sx * half_width * right[1] + sy * half_height * up[1],
         eye[2] + sx * half_width * right[2] + sy * half_height * up[2]};
    d = forward;
  }
  if (dir_world) *dir_world = d;
  o_index = Apply(inv_axes, {o[0] - origin[0], o[1] - origin[1], o[2] - origin[2]});
  d_index = Apply(inv_axes, d);
}

}  // namespace voxcast
