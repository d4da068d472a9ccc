#include "common/codec/esw/motion.h"

#include <algorithm>
#include <cstdlib>
#include <limits>

namespace voxcast::esw {

Cube ExtractBlock(const Study& study, int64_t t, int64_t x, int64_t y, int64_t z) {
  const Dims& d = study.dims();
  Cube c;
  for (int k = 0; k < kCubeEdge; ++k) {
    const int64_t zz = std::clamp<int64_t>(z + k, 0, d.z - 1);
    for (int j = 0; j < kCubeEdge; ++j) {
      const int64_t yy = std::clamp<int64_t>(y + j, 0, d.y - 1);
      for (int i = 0; i < kCubeEdge; ++i) {
        const int64_t xx = std::clamp<int64_t>(x + i, 0, d.x - 1);
        c[(k * kCubeEdge + j) * kCubeEdge + i] = static_cast<float>(study.StoredValue(xx, yy, zz, t));
      }
    }
  }
  return c;
}

double Distortion(DistortionMeasure m, const Cube& current, const Cube& reference) {
  return m == DistortionMeasure::kVor ? Vor(current, reference) : Mse(current, reference);
}

MotionVector FullSearch(const Study& ref, int64_t t_ref, const Cube& current, int64_t x0, int64_t y0, int64_t z0,
                        int window, DistortionMeasure measure) {
  MotionVector best;
  best.distortion = std::numeric_limits<double>::infinity();
  int best_norm = std::numeric_limits<int>::max();
  for (int dz = -window; dz <= window; ++dz)
    for (int dy = -window; dy <= window; ++dy)
      for (int dx = -window; dx <= window; ++dx) {
        const double dist = Distortion(measure, current, ExtractBlock(ref, t_ref, x0 + dx, y0 + dy, z0 + dz));
        ++best.search_points;
        const int norm = std::abs(dx) + std::abs(dy) + std::abs(dz);
        if (dist < best.distortion || (dist == best.distortion && norm < best_norm)) {
          best.distortion = dist;
          best.d = {dx, dy, dz};
          best_norm = norm;
        }
      }
  return best;
}

}  // namespace voxcast::esw
