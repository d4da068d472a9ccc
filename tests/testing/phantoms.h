// Seeded synthetic studies shared by the codec and service tests.
#ifndef VOXCAST_TESTS_TESTING_PHANTOMS_H_
#define VOXCAST_TESTS_TESTING_PHANTOMS_H_

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <random>

#include "common/volume/study.h"

namespace voxcast::testing {

// A smooth blob and a texture plus seeded Gaussian noise, moving by `step` voxels per
// frame, in stored values lo..hi (clamped): predicted ESW frames find real motion in it.
template <typename T>
Study BlobPhantom(Dims d, VoxelType type, int bits, double lo, double hi, uint32_t seed,
                  std::array<int, 3> step = {0, 0, 0}, double noise = 8) {
  Study s = Study::Create(d, type).value();
  s.bits_stored = bits;
  std::mt19937 rng(seed);
  std::normal_distribution<double> n(0, noise);
  for (int64_t t = 0; t < d.t; ++t) {
    auto f = s.Frame<T>(t);
    for (int64_t z = 0; z < d.z; ++z)
      for (int64_t y = 0; y < d.y; ++y)
        for (int64_t x = 0; x < d.x; ++x) {
          const double px = x - step[0] * t, py = y - step[1] * t, pz = z - step[2] * t;
          const double b1 = std::exp(-((px - d.x * 0.4) * (px - d.x * 0.4) + (py - d.y * 0.5) * (py - d.y * 0.5) +
                                       (pz - d.z * 0.5) * (pz - d.z * 0.5)) /
                                     (0.05 * d.x * d.x));
          const double b2 = 0.5 + 0.5 * std::sin(px * 0.35) * std::cos(py * 0.27 + pz * 0.2);
          const double v = lo + (hi - lo) * (0.7 * b1 + 0.3 * b2) + n(rng);
          f[s.Index(x, y, z)] = static_cast<T>(std::clamp(std::round(v), lo, hi));
        }
  }
  return s;
}

}  // namespace voxcast::testing

#endif  // VOXCAST_TESTS_TESTING_PHANTOMS_H_
