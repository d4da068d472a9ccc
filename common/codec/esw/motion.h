// 3-D block motion estimation for ESW intermediate frames (thesis §3.4): for a 4x4x4 cube
// of the current frame, the displacement d within a +-window search volume whose block in
// the reference frame minimises the block distortion (VOR, eqs. 3.1-3.2, or MSE). Full
// search (FS) here; the fast searches of §3.4.2 (NTSS, HEXBS, OS, CCS) are measured against
// it and come next.
#ifndef VOXCAST_COMMON_CODEC_ESW_MOTION_H_
#define VOXCAST_COMMON_CODEC_ESW_MOTION_H_

#include <array>
#include <cstdint>

#include "common/codec/esw/cube.h"
#include "common/volume/study.h"

namespace voxcast::esw {

enum class DistortionMeasure { kVor, kMse };

struct MotionVector {
  std::array<int, 3> d = {0, 0, 0};  // reference block at (cube origin + d)
  double distortion = 0;
  int search_points = 0;  // candidate blocks evaluated
};

// The 4x4x4 block of frame `t` whose first voxel is (x, y, z); voxels beyond the volume
// repeat the nearest edge voxel (as ExtractCube does).
Cube ExtractBlock(const Study& study, int64_t t, int64_t x, int64_t y, int64_t z);

double Distortion(DistortionMeasure m, const Cube& current, const Cube& reference);

// FS over every displacement in [-window, window]^3 (the thesis: window 7, motion vectors of
// 3 x 4 bits). Ties go to the displacement nearest zero, so a static cube keeps d = 0.
MotionVector FullSearch(const Study& reference, int64_t t_ref, const Cube& current, int64_t x0, int64_t y0, int64_t z0,
                        int window, DistortionMeasure measure);

}  // namespace voxcast::esw

#endif  // VOXCAST_COMMON_CODEC_ESW_MOTION_H_
