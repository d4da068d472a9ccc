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

// Thin bright structures in air, the pattern behind the ESW speckle (issue 20): a lung-like
// background (stored 100, seeded noise of `noise`) crossed by `vessels` one-voxel-wide
// straight segments of soft tissue (stored 1100, a blurred edge of 600 on the six
// neighbours), at seeded random positions and directions, 8 to 40 voxels long, and `frames`
// frames moving by `step` voxels per frame. u16, 12 bits stored, spacing 1.
inline Study ThinVesselsPhantom(Dims d, uint32_t seed, int vessels = 60, double noise = 20,
                                std::array<int, 3> step = {0, 0, 0}) {
  Study s = Study::Create(d, VoxelType::kU16).value();
  s.bits_stored = 12;
  std::mt19937 rng(seed);
  std::uniform_real_distribution<double> u(0, 1);
  std::normal_distribution<double> n(0, noise);
  // The vessels once, in the coordinates of frame 0.
  Study lines = Study::Create({d.x, d.y, d.z, 1}, VoxelType::kU16).value();
  auto l = lines.Frame<uint16_t>(0);
  for (int k = 0; k < vessels; ++k) {
    double p[3] = {u(rng) * d.x, u(rng) * d.y, u(rng) * d.z};
    double dir[3] = {n(rng), n(rng), n(rng)};
    const double norm = std::sqrt(dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2]) + 1e-9;
    const double length = 8 + 32 * u(rng);
    for (double w = 0; w < length; w += 0.25) {
      const int64_t x = std::lround(p[0] + w * dir[0] / norm), y = std::lround(p[1] + w * dir[1] / norm),
                    z = std::lround(p[2] + w * dir[2] / norm);
      if (x < 0 || y < 0 || z < 0 || x >= d.x || y >= d.y || z >= d.z) break;
      l[lines.Index(x, y, z)] = 1100;
      const int64_t nb[6][3] = {{x - 1, y, z}, {x + 1, y, z}, {x, y - 1, z}, {x, y + 1, z}, {x, y, z - 1}, {x, y, z + 1}};
      for (const auto& q : nb) {
        if (q[0] < 0 || q[1] < 0 || q[2] < 0 || q[0] >= d.x || q[1] >= d.y || q[2] >= d.z) continue;
        uint16_t& v = l[lines.Index(q[0], q[1], q[2])];
        v = std::max<uint16_t>(v, 600);
      }
    }
  }
  for (int64_t t = 0; t < d.t; ++t) {
    auto f = s.Frame<uint16_t>(t);
    for (int64_t z = 0; z < d.z; ++z)
      for (int64_t y = 0; y < d.y; ++y)
        for (int64_t x = 0; x < d.x; ++x) {
          const int64_t sx = std::clamp<int64_t>(x - step[0] * t, 0, d.x - 1);
          const int64_t sy = std::clamp<int64_t>(y - step[1] * t, 0, d.y - 1);
          const int64_t sz = std::clamp<int64_t>(z - step[2] * t, 0, d.z - 1);
          const double base = std::max<double>(100, l[lines.Index(sx, sy, sz)]);
          f[s.Index(x, y, z)] = static_cast<uint16_t>(std::clamp(std::round(base + n(rng)), 0.0, 4095.0));
        }
  }
  return s;
}

// Nested spheres of three materials in a background (automatic transfer functions, thesis
// ch. 4): background kNestedValue[0], then A, B and C inside out, boundary k at radius
// kNestedRadius[k], each step blurred by a unit Gaussian (a scanner's point spread) plus
// seeded noise. u16, kNestedSize^3, spacing 1.
inline constexpr int kNestedSize = 72;
inline constexpr double kNestedRadius[3] = {30, 19, 9};
inline constexpr double kNestedValue[4] = {100, 1100, 2600, 1700};

inline Study NestedSpheresPhantom(uint32_t seed, double noise = 15) {
  Study s = Study::Create({kNestedSize, kNestedSize, kNestedSize, 1}, VoxelType::kU16).value();
  std::mt19937 rng(seed);
  std::normal_distribution<double> n(0, noise);
  auto f = s.Frame<uint16_t>(0);
  const double c = (kNestedSize - 1) / 2.0;
  auto step = [](double r, double radius, double rise) { return rise * 0.5 * std::erfc((r - radius) / std::sqrt(2.0)); };
  for (int z = 0; z < kNestedSize; ++z)
    for (int y = 0; y < kNestedSize; ++y)
      for (int x = 0; x < kNestedSize; ++x) {
        const double r = std::sqrt((x - c) * (x - c) + (y - c) * (y - c) + (z - c) * (z - c));
        double v = kNestedValue[0];  // the steps are far apart compared with the blur
        for (int k = 0; k < 3; ++k) v += step(r, kNestedRadius[k], kNestedValue[k + 1] - kNestedValue[k]);
        f[s.Index(x, y, z)] = static_cast<uint16_t>(std::clamp(std::lround(v + n(rng)), 0L, 65535L));
      }
  return s;
}

// The boundary voxel `i` of NestedSpheresPhantom lies on (within `band` voxels of its
// radius), or -1.
inline int NestedSpheresBoundary(int64_t i, double band) {
  const double c = (kNestedSize - 1) / 2.0;
  const double x = i % kNestedSize - c, y = (i / kNestedSize) % kNestedSize - c, z = i / (kNestedSize * kNestedSize) - c;
  const double r = std::sqrt(x * x + y * y + z * z);
  for (int k = 0; k < 3; ++k) {
    if (std::abs(r - kNestedRadius[k]) <= band) return k;
  }
  return -1;
}

}  // namespace voxcast::testing

#endif  // VOXCAST_TESTS_TESTING_PHANTOMS_H_
