#include "common/codec/esw/cube.h"

#include <algorithm>
#include <cmath>
#include <limits>

namespace voxcast::esw {

MeanPyramid Decompose(const Cube& cube) {
  MeanPyramid p;
  std::array<double, kLevel2Size> octant_sum{};
  for (int i = 0; i < kCubeVoxels; ++i) octant_sum[OctantOf(i)] += cube[i];
  double total = 0;
  std::array<float, kLevel2Size> octant_mean;
  for (int o = 0; o < kLevel2Size; ++o) {
    octant_mean[o] = static_cast<float>(octant_sum[o] / 8.0);  // 2x2x2 average: the down-sampled cube
    total += octant_sum[o];
  }
  p.mean = static_cast<float>(total / kCubeVoxels);  // level 3
  for (int o = 0; o < kLevel2Size; ++o) p.level2[o] = octant_mean[o] - p.mean;
  for (int i = 0; i < kCubeVoxels; ++i) p.level1[i] = cube[i] - octant_mean[OctantOf(i)];
  return p;
}

Cube Reconstruct(const MeanPyramid& p) {
  Cube c;
  for (int i = 0; i < kCubeVoxels; ++i) c[i] = p.mean + p.level2[OctantOf(i)] + p.level1[i];
  return c;
}

double Variance(const Cube& cube) {
  double s = 0, s2 = 0;
  for (float v : cube) {
    s += v;
    s2 += static_cast<double>(v) * v;
  }
  const double mean = s / kCubeVoxels;
  return std::max(0.0, s2 / kCubeVoxels - mean * mean);
}

double ResidualMean(const Cube& p, const Cube& q) {
  double s = 0;
  for (int i = 0; i < kCubeVoxels; ++i) s += static_cast<double>(p[i]) - q[i];
  return s / kCubeVoxels;
}

double Vor(const Cube& p, const Cube& q) {
  const double mu = ResidualMean(p, q);  // eq. 3.2
  return std::max(0.0, Mse(p, q) - mu * mu);  // eq. 3.1
}

double Mse(const Cube& p, const Cube& q) {
  double s = 0;
  for (int i = 0; i < kCubeVoxels; ++i) {
    const double d = static_cast<double>(p[i]) - q[i];
    s += d * d;
  }
  return s / kCubeVoxels;
}

namespace {
template <typename T>
Cube ExtractTyped(const Study& study, int64_t t, int64_t x, int64_t y, int64_t z) {
  const Dims& d = study.dims();
  const T* f = study.Frame<T>(t).data();
  Cube c;
  const bool inside = x >= 0 && y >= 0 && z >= 0 && x + kCubeEdge <= d.x && y + kCubeEdge <= d.y && z + kCubeEdge <= d.z;
  for (int k = 0; k < kCubeEdge; ++k) {
    const int64_t zz = inside ? z + k : std::clamp<int64_t>(z + k, 0, d.z - 1);
    for (int j = 0; j < kCubeEdge; ++j) {
      const int64_t yy = inside ? y + j : std::clamp<int64_t>(y + j, 0, d.y - 1);
      const T* row = f + (zz * d.y + yy) * d.x;
      float* out = &c[(k * kCubeEdge + j) * kCubeEdge];
      if (inside) {
        for (int i = 0; i < kCubeEdge; ++i) out[i] = static_cast<float>(row[x + i]);
      } else {
        for (int i = 0; i < kCubeEdge; ++i) out[i] = static_cast<float>(row[std::clamp<int64_t>(x + i, 0, d.x - 1)]);
      }
    }
  }
  return c;
}
}  // namespace

Cube ExtractBlock(const Study& study, int64_t t, int64_t x, int64_t y, int64_t z) {
  switch (study.type()) {
    case VoxelType::kU8: return ExtractTyped<uint8_t>(study, t, x, y, z);
    case VoxelType::kI16: return ExtractTyped<int16_t>(study, t, x, y, z);
    case VoxelType::kU16: return ExtractTyped<uint16_t>(study, t, x, y, z);
    case VoxelType::kF32: return ExtractTyped<float>(study, t, x, y, z);
  }
  return Cube{};
}

// Same voxels as ExtractBlock at the cube's origin (motion.cc holds the typed reader).
Cube ExtractCube(const Study& study, int64_t t, int64_t cx, int64_t cy, int64_t cz) {
  return ExtractBlock(study, t, cx * kCubeEdge, cy * kCubeEdge, cz * kCubeEdge);
}

}  // namespace voxcast::esw
