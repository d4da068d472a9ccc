#include "server/render/keyimage_ops.h"

#include <cmath>

namespace voxcast {

void CompleteKeyImageSetup(KeyImageSetup& s) {
  const ViewSetup& v = s.view;
  const auto& m = v.inv_axes;  // world -> index, row-major
  auto to_index = [&](const Vec3d& w) {
    return Vec3d{m[0] * w[0] + m[1] * w[1] + m[2] * w[2], m[3] * w[0] + m[4] * w[1] + m[5] * w[2],
                 m[6] * w[0] + m[7] * w[1] + m[8] * w[2]};
  };
  // axes = inv_axes^-1 (index -> world); proj = scale * axes^T * (image axis).
  const double det = m[0] * (m[4] * m[8] - m[5] * m[7]) - m[1] * (m[3] * m[8] - m[5] * m[6]) +
                     m[2] * (m[3] * m[7] - m[4] * m[6]);
  const std::array<double, 9> a = {(m[4] * m[8] - m[5] * m[7]) / det, (m[2] * m[7] - m[1] * m[8]) / det,
                                   (m[1] * m[5] - m[2] * m[4]) / det, (m[5] * m[6] - m[3] * m[8]) / det,
                                   (m[0] * m[8] - m[2] * m[6]) / det, (m[2] * m[3] - m[0] * m[5]) / det,
                                   (m[3] * m[7] - m[4] * m[6]) / det, (m[1] * m[6] - m[0] * m[7]) / det,
                                   (m[0] * m[4] - m[1] * m[3]) / det};
  auto transpose_times = [&](const Vec3d& w) {
    return Vec3d{a[0] * w[0] + a[3] * w[1] + a[6] * w[2], a[1] * w[0] + a[4] * w[1] + a[7] * w[2],
                 a[2] * w[0] + a[5] * w[1] + a[8] * w[2]};
  };
  const double w = s.request.width, h = s.request.height;
  const double sx = w / (2 * v.half_width), sy = h / (2 * v.half_height);
  const Vec3d px = to_index(v.right), py = to_index(v.up);
  s.pixel_x = {px[0] / sx, px[1] / sx, px[2] / sx};
  s.pixel_y = {-py[0] / sy, -py[1] / sy, -py[2] / sy};
  s.dir = to_index(v.forward);
  const Vec3d cx = transpose_times(v.right), cy = transpose_times(v.up);
  s.proj_x = {cx[0] * sx, cx[1] * sx, cx[2] * sx};
  s.proj_y = {-cy[0] * sy, -cy[1] * sy, -cy[2] * sy};
  const Vec3d e = {v.origin[0] - v.eye[0], v.origin[1] - v.eye[1], v.origin[2] - v.eye[2]};
  const double ex = e[0] * v.right[0] + e[1] * v.right[1] + e[2] * v.right[2];
  const double ey = e[0] * v.up[0] + e[1] * v.up[1] + e[2] * v.up[2];
  s.image_x0 = (ex / v.half_width + 1) * w / 2 - 0.5;
  s.image_y0 = (1 - ey / v.half_height) * h / 2 - 0.5;
  s.light_world = v.forward;
}

}  // namespace voxcast
