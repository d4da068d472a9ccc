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

// §3.4.2 fast searches. Each evaluates a point once (a memo), stays inside the window and
// counts the distinct points it evaluated.
enum class SearchAlgorithm { kFull, kNtss, kOctahedron };
// 3-D NTSS (Kassim et al. 2005): centre, the 26 points at +-4 and the 26 at +-1; stop at the
// centre, finish around a +-1 winner, else three-step search with steps 2 and 1.
// Octahedron search (OS, the 3-D diamond search): the large pattern LOSP (19 points: the
// centre, 6 at distance 2 on the axes, 12 at (+-1, +-1, 0) and permutations) until the
// centre wins, then the small pattern SOSP (7 points: centre and 6 axis neighbours).
MotionVector MotionSearch(SearchAlgorithm algorithm, const Study& reference, int64_t t_ref, const Cube& current,
                          int64_t x0, int64_t y0, int64_t z0, int window, DistortionMeasure measure);

}  // namespace voxcast::esw

#endif  // VOXCAST_COMMON_CODEC_ESW_MOTION_H_
