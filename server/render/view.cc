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

absl::StatusOr<NamedView> ParseNamedView(absl::string_view name) {
  for (NamedView v : {NamedView::kAnterior, NamedView::kPosterior, NamedView::kLeft, NamedView::kRight,
                      NamedView::kSuperior, NamedView::kInferior}) {
    if (name == NamedViewName(v)) return v;
  }
  return absl::InvalidArgumentError(
      absl::StrCat("view '", name, "': use anterior, posterior, left, right, superior or inferior"));
}

absl::string_view NamedViewName(NamedView view) {
  switch (view) {
    case NamedView::kAnterior: return "anterior";
    case NamedView::kPosterior: return "posterior";
    case NamedView::kLeft: return "left";
    case NamedView::kRight: return "right";
    case NamedView::kSuperior: return "superior";
    case NamedView::kInferior: return "inferior";
  }
  return "?";
}

absl::StatusOr<CameraFit> ParseCameraFit(absl::string_view name) {
  for (CameraFit f : {CameraFit::kVisible, CameraFit::kTight, CameraFit::kBox}) {
    if (name == CameraFitName(f)) return f;
  }
  return absl::InvalidArgumentError(absl::StrCat("fit '", name, "': use visible, tight or box"));
}

absl::string_view CameraFitName(CameraFit fit) {
  switch (fit) {
    case CameraFit::kVisible: return "visible";
    case CameraFit::kTight: return "tight";
    case CameraFit::kBox: return "box";
  }
  return "?";
}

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
  // Bounding sphere (centre, radius) of an index box in the world.
  auto sphere = [&](const std::array<double, 3>& lo, const std::array<double, 3>& hi, Vec3d& center) {
    center = to_world({(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2});
    double radius = 0;
    for (int corner = 0; corner < 8; ++corner) {
      const Vec3d w = to_world({corner & 1 ? hi[0] : lo[0], corner & 2 ? hi[1] : lo[1], corner & 4 ? hi[2] : lo[2]});
      const Vec3d e = {w[0] - center[0], w[1] - center[1], w[2] - center[2]};
      radius = std::max(radius, std::sqrt(Dot(e, e)));
    }
    return radius;
  };
  Vec3d box_center;
  const double box_radius = sphere(v.box_lo, v.box_hi, box_center);  // > 0: a box is a voxel thick at least
  // What the fit frames: the visible part inside the crop box, else the crop box.
  std::array<double, 3> fit_lo = v.box_lo, fit_hi = v.box_hi;
  if (r.camera.fit != CameraFit::kBox && r.camera.visible) {
    std::array<double, 3> lo, hi;
    bool empty = false;
    for (int a = 0; a < 3; ++a) {
      lo[a] = std::max(v.box_lo[a], r.camera.visible->lo[a]);
      hi[a] = std::min(v.box_hi[a], r.camera.visible->hi[a]);
      if (!(lo[a] < hi[a])) empty = true;  // NaN too
    }
    if (!empty) fit_lo = lo, fit_hi = hi;
  }
  Vec3d center;
  const double radius = sphere(fit_lo, fit_hi, center);
  // The view's own frame (forward0, right0, up0; patient LPS), then azimuth about up0 and
  // elevation towards up0. For the anterior view this is the orbit the camera always had:
  // forward +y turned about +z.
  Vec3d forward0, right0, up0;
  switch (r.camera.view) {
    case NamedView::kAnterior: forward0 = {0, 1, 0}, right0 = {1, 0, 0}, up0 = {0, 0, 1}; break;
    case NamedView::kPosterior: forward0 = {0, -1, 0}, right0 = {-1, 0, 0}, up0 = {0, 0, 1}; break;
    case NamedView::kLeft: forward0 = {-1, 0, 0}, right0 = {0, 1, 0}, up0 = {0, 0, 1}; break;
    case NamedView::kRight: forward0 = {1, 0, 0}, right0 = {0, -1, 0}, up0 = {0, 0, 1}; break;
    case NamedView::kSuperior: forward0 = {0, 0, -1}, right0 = {-1, 0, 0}, up0 = {0, -1, 0}; break;
    case NamedView::kInferior: forward0 = {0, 0, 1}, right0 = {1, 0, 0}, up0 = {0, -1, 0}; break;
  }
  auto combine = [](double a, const Vec3d& x, double b, const Vec3d& y, double c, const Vec3d& z) {
    return Vec3d{a * x[0] + b * y[0] + c * z[0], a * x[1] + b * y[1] + c * z[1], a * x[2] + b * y[2] + c * z[2]};
  };
  const double az = r.camera.azimuth_deg * M_PI / 180, el = r.camera.elevation_deg * M_PI / 180;
  v.forward = Normalized(combine(std::cos(el) * std::sin(az), right0, std::cos(el) * std::cos(az), forward0,
                                 -std::sin(el), up0));
  Vec3d right = Cross(v.forward, up0);
  // Looking along the up axis: the right the turn by azimuth gives.
  if (std::sqrt(Dot(right, right)) < 1e-9) right = combine(std::cos(az), right0, -std::sin(az), forward0, 0, up0);
  v.right = Normalized(right);
  v.up = Cross(v.right, v.forward);
  const double aspect = static_cast<double>(r.width) / r.height;
  v.perspective = r.camera.perspective;
  if (v.perspective) v.tan_half_fov = std::tan(r.camera.fov_deg * M_PI / 360);
  double distance;
  if (r.camera.fit == CameraFit::kBox) {
    // As before the fit existed: the crop box's sphere fills the image height.
    distance = v.perspective ? radius / std::sin(r.camera.fov_deg * M_PI / 360) / r.camera.zoom : 2 * radius;
    v.half_height = radius / r.camera.zoom;
  } else if (v.perspective) {
    // The sphere inside the narrower of the two fields of view.
    const double tan_half = v.tan_half_fov * std::min(1.0, aspect);
    distance = radius / std::sin(std::atan(tan_half)) / r.camera.zoom;
    v.half_height = radius / r.camera.zoom;  // unused by perspective rays
  } else {
    // Half the extent to show across the image's height and across its width.
    double need_h = radius, need_w = radius;
    if (r.camera.fit == CameraFit::kTight) {
      // A box's projection is symmetric about its centre's: the corners' largest offsets.
      need_h = need_w = 0;
      for (int corner = 0; corner < 8; ++corner) {
        const Vec3d w = to_world({corner & 1 ? fit_hi[0] : fit_lo[0], corner & 2 ? fit_hi[1] : fit_lo[1],
                                  corner & 4 ? fit_hi[2] : fit_lo[2]});
        const Vec3d e = {w[0] - center[0], w[1] - center[1], w[2] - center[2]};
        need_w = std::max(need_w, std::abs(Dot(e, v.right)));
        need_h = std::max(need_h, std::abs(Dot(e, v.up)));
      }
      need_w *= kTightMargin;
      need_h *= kTightMargin;
    }
    v.half_height = std::max(need_h, need_w / aspect) / r.camera.zoom;
    // The image plane outside the crop box's sphere (rays start there).
    const Vec3d off = {center[0] - box_center[0], center[1] - box_center[1], center[2] - box_center[2]};
    distance = std::sqrt(Dot(off, off)) + 2 * box_radius;
  }
  v.half_width = v.half_height * aspect;
  v.pivot_distance = distance;
  v.eye = {center[0] - distance * v.forward[0], center[1] - distance * v.forward[1], center[2] - distance * v.forward[2]};
  const double min_spacing = std::min({study.spacing[0], study.spacing[1], study.spacing[2]});
  v.reference_mm = min_spacing;
  v.step_mm = r.step * min_spacing;
  // No ray crosses more than the crop box's bounding sphere.
  const double samples = static_cast<double>(r.width) * r.height * std::ceil(2 * box_radius / v.step_mm + 1);
  if (!(samples <= kMaxRenderSamples)) {
    return absl::InvalidArgumentError(absl::StrCat("the view asks for about ", samples, " samples (", r.width, "x", r.height,
                                                   " rays at step ", r.step, "); at most ", kMaxRenderSamples,
                                                   ": take a larger step or a smaller frame"));
  }
  return v;
}

ImagePlacement PlacementOf(const ViewSetup& v, int width, int height) {
  ImagePlacement p;
  p.right = v.right;
  p.up = v.up;
  if (width > 0 && height > 0) {
    p.mm_per_pixel = v.perspective ? 2 * v.pivot_distance * v.tan_half_fov / height : 2 * v.half_width / width;
  }
  return p;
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
