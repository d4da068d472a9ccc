// The 4x4x4 cube of the ESW codec (thesis ch. 3) and the arithmetic both its encoder and
// its decoder need: cutting frames into cubes (edges replicated where a size is not a
// multiple of 4, cropped again on reconstruction), the two-level mean pyramid of §3.3
// (Fig. 3.2), and the block distortion measures of §3.4.1.
//
// Part of the decoder library: the encoder (encoder.h) and the decoder (decoder.h) share it.
#ifndef VOXCAST_COMMON_CODEC_ESW_CUBE_H_
#define VOXCAST_COMMON_CODEC_ESW_CUBE_H_

#include <array>
#include <cstdint>
#include <vector>

#include "absl/status/statusor.h"
#include "common/volume/study.h"

namespace voxcast::esw {

inline constexpr int kCubeEdge = 4;
inline constexpr int kCubeVoxels = kCubeEdge * kCubeEdge * kCubeEdge;  // 64
inline constexpr int kLevel2Size = 8;  // one value per 2x2x2 octant

// Voxels of one cube, x fastest, then y, then z.
using Cube = std::array<float, kCubeVoxels>;

// §3.3, Fig. 3.2: the cube's mean (level 3), the 8-component level-2 residual (each 2x2x2
// octant's mean minus the cube mean), and the 64-component level-1 residual (each voxel
// minus its octant's mean). Reconstruct inverts it exactly: voxel = mean + level2[octant]
// + level1[voxel].
struct MeanPyramid {
  float mean = 0;
  std::array<float, kLevel2Size> level2{};
  std::array<float, kCubeVoxels> level1{};
};

// Octant (0..7, x fastest) of voxel index i (0..63).
constexpr int OctantOf(int i) {
  const int x = i % 4, y = (i / 4) % 4, z = i / 16;
  return (x / 2) + 2 * (y / 2) + 4 * (z / 2);
}

MeanPyramid Decompose(const Cube& cube);
Cube Reconstruct(const MeanPyramid& pyramid);

// Population variance of the cube's voxels; a cube below the threshold (θ1 in key frames,
// θ2 in intermediate frames) is a Type 1 cube, stored as its mean alone (§3.3).
double Variance(const Cube& cube);

// Eq. 3.2: mean of the residual P - Q.
double ResidualMean(const Cube& p, const Cube& q);
// Eqs. 3.1-3.2: VOR = (1/LMN) sum (P - Q)^2 - mu^2, the variance of the residual: how far
// the residual is from constant, which is what the quantizer after motion compensation
// pays for.
double Vor(const Cube& p, const Cube& q);
// The usual block distortion: (1/LMN) sum (P - Q)^2.
double Mse(const Cube& p, const Cube& q);

// The grid of cubes covering a frame: ceil(n / 4) per axis.
struct CubeGrid {
  int64_t nx = 0, ny = 0, nz = 0;
  explicit CubeGrid(const Dims& d)
      : nx((d.x + kCubeEdge - 1) / kCubeEdge), ny((d.y + kCubeEdge - 1) / kCubeEdge),
        nz((d.z + kCubeEdge - 1) / kCubeEdge) {}
  int64_t count() const { return nx * ny * nz; }
};

// Cube (cx, cy, cz) of frame `t`, stored values as float; voxels beyond the volume repeat
// the nearest edge voxel, so padding adds no variance a Type 1 test would see.
Cube ExtractCube(const Study& study, int64_t t, int64_t cx, int64_t cy, int64_t cz);
// The 4x4x4 block of frame `t` whose first voxel is (x, y, z), edges replicated likewise.
Cube ExtractBlock(const Study& study, int64_t t, int64_t x, int64_t y, int64_t z);

}  // namespace voxcast::esw

#endif  // VOXCAST_COMMON_CODEC_ESW_CUBE_H_
