// 3-D block motion estimation for ESW intermediate frames (thesis §3.4): for a 4x4x4 cube
// of the current frame, the displacement d within a +-window search volume whose block in
// the reference frame minimises the block distortion (VOR, eqs. 3.1-3.2, or MSE). Full
// search (FS) here; the fast searches of §3.4.2 (NTSS, HEXBS, OS, CCS) are measured against
// it (MotionSearch below).
#ifndef VOXCAST_COMMON_CODEC_ESW_MOTION_H_
#define VOXCAST_COMMON_CODEC_ESW_MOTION_H_

#include <array>
#include <cstdint>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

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

// §3.4.2 fast searches. Each evaluates a point once (a memo), stays inside the window (a
// point outside it is skipped, never evaluated or counted) and counts the distinct points it
// evaluated. Ties keep the pattern centre, else the earlier point of the pattern.
//
// The thesis's pattern figures (3.5-3.7) are missing from the text we have; NTSS and OS are
// fully given by their point counts, HEXBS and CCS are reconstructed from the §3.4.2 step
// descriptions and checked against Table 3.3's average search points per block (FS ~3190,
// NTSS ~60, HEXBS ~19, OS ~30, CCS ~42: AORTA/ABDOMEN/THORAX/HEART, VOR, window 7).
// Enumerator values are stable (appended only).
enum class SearchAlgorithm { kFull, kNtss, kOctahedron, kHexbs, kCcs };
// 3-D NTSS (Kassim et al. 2005): centre, the 26 points at +-4 and the 26 at +-1; stop at the
// centre, finish around a +-1 winner, else three-step search with steps 2 and 1.
// Static block: 53 points.
// Octahedron search (OS, the 3-D diamond search): the large pattern LOSP (19 points: the
// centre, 6 at distance 2 on the axes, 12 at (+-1, +-1, 0) and permutations) until the
// centre wins, then the small pattern SOSP (7 points: centre and 6 axis neighbours).
// Static block: 19 + 6 = 25 points.
// 3-D HEXBS (3-D extension of Zhu et al. 2002): the large pattern LSP has 11 check points
// (§3.4.2). Reconstruction: the 2-D hexagon (+-2, 0), (+-1, +-2) is elongated along x with
// its other vertices off the axis; in 3-D: the centre, the two long vertices (+-2, 0, 0) and
// the eight (+-1, +-1, +-1) = 1 + 10. LSP moves span the body-centred lattice (all components
// even or all odd), and the final SSP = SOSP (centre + 6 axis neighbours, applied once; its
// MMDP is the vector) reaches every displacement from it. (A first reconstruction, two
// hexagons in the xy and xz planes, could never return a vector with dy and dz both odd.)
// Static block: 11 + 6 = 17 points; consistent with Table 3.3's ~19.
// CCS, cross cube search (the thesis's own method): LCSP = the 26 points of the 3x3x3 cube
// with step 4 around the centre, MCSP = the same with step 2, SCSP = step 1, CSP = the cross
// of the 6 axis neighbours at distance 1. Step 1: centre + LCSP + CSP (33 points); the centre
// wins -> vector 0. MMDP in LCSP -> step 2a: MCSP centred on it, then step 3: SCSP centred
// on MCSP's MMDP; SCSP's MMDP (centre included) is the vector (33 + 26 + 26 points at most).
// MMDP in CSP -> step 2b: CSP re-centred on the MMDP until its centre wins; that is the
// vector (each move adds at most 5 points). Static block: 33 points; the centre-biased
// vectors of §3.4.2 (Fig. 3.4) mostly stop at step 1 or go through the short 2b path, which
// is how the table's ~42 average (~1.4x fewer than NTSS's ~60) comes about.
MotionVector MotionSearch(SearchAlgorithm algorithm, const Study& reference, int64_t t_ref, const Cube& current,
                          int64_t x0, int64_t y0, int64_t z0, int window, DistortionMeasure measure);

// The CLI's names: "fs", "ntss", "hexbs", "os", "ccs" (and "vor", "mse"). Parsing ignores
// ASCII case; anything else is InvalidArgument.
absl::StatusOr<SearchAlgorithm> ParseSearchAlgorithm(absl::string_view name);
absl::string_view SearchAlgorithmName(SearchAlgorithm algorithm);
absl::StatusOr<DistortionMeasure> ParseDistortionMeasure(absl::string_view name);
absl::string_view DistortionMeasureName(DistortionMeasure measure);

}  // namespace voxcast::esw

#endif  // VOXCAST_COMMON_CODEC_ESW_MOTION_H_
