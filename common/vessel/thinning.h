// 3-D curve thinning of vessel regions (thesis §5.1.2): the parallel 12-subiteration,
// topology-preserving thinning of Palágyi and Kuba (1999), then the thesis's post-processing
// to a unit-width skeleton (crowded joint voxels and regions, entry voxels, Dijkstra paths
// from each entry to the target voxel, crowded voxels off those paths removed).
//
// Conventions: voxels are on a Dims grid (t ignored), nonzero = object (black), 26-adjacency
// for the object and 6-adjacency for the background. Directions: x grows East, y North,
// z Up. Voxels outside the grid are background.
#ifndef VOXCAST_COMMON_VESSEL_THINNING_H_
#define VOXCAST_COMMON_VESSEL_THINNING_H_

#include <array>
#include <cstdint>
#include <vector>

#include "absl/status/statusor.h"
#include "common/volume/study.h"

namespace voxcast::vessel {

// A deletion template on the 3x3x3 neighbourhood, bit (dz+1)*9 + (dy+1)*3 + (dx+1) per
// position (13 is the centre). It matches when every `black` position is object, every
// `white` one background, at least one of `any` is object (when `any` is not 0), and each
// pair constraint holds: at most one of `not_both`, exactly one of `exactly_one`.
struct ThinningTemplate {
  uint32_t black = 0, white = 0, any = 0;
  std::vector<uint32_t> not_both, exactly_one;  // two-bit masks
  bool Matches(uint32_t neighbourhood) const;
};

// The 12 deletion directions of the algorithm, in its order: US, NE, WD, ES, UW, ND, SW, UN,
// ED, NW, UE, SD (as offsets dx, dy, dz).
const std::array<std::array<int, 3>, 12>& ThinningDirections();

// The 14 templates T1-T14 of direction `direction` (0..11): those of US (Palágyi and Kuba
// 1999, fig. 3) carried to it by a rotation or reflection of the cube.
const std::vector<ThinningTemplate>& DirectionTemplates(int direction);

// The 27-bit neighbourhood of voxel (x, y, z) in `object`.
uint32_t Neighbourhood(const std::vector<uint8_t>& object, const Dims& dims, int64_t x, int64_t y, int64_t z);

// Whether the centre of `neighbourhood` (an object voxel) is simple for (26, 6): deleting it
// changes no topology (one 26-component of object in its 26-neighbourhood less the centre,
// one 6-component of background in its 18-neighbourhood that is 6-adjacent to the centre).
bool IsSimple(uint32_t neighbourhood);

struct ThinningStats {
  int iterations = 0;            // passes of 12 subiterations, the last deleting nothing
  int64_t deleted = 0;           // by the thinning
  int64_t crowded_regions = 0;   // found by the post-processing (all rounds)
  int64_t crowded_removed = 0;   // crowded voxels off every entry-target path, removed
  int64_t redundant_removed = 0; // simple non-end voxels removed after the paths (see below)
};

// Palágyi-Kuba thinning of `object` in place: each iteration runs the 12 directions in order,
// each deleting at once every object voxel that matches one of that direction's templates.
// Ends when an iteration deletes nothing. InvalidArgument when `object` is not dims-sized.
absl::StatusOr<ThinningStats> ThinPalagyiKuba(std::vector<uint8_t>& object, const Dims& dims);

// The §5.1.2 post-processing of a thinned skeleton, in place. Degree: object voxels among the
// 26 neighbours. Crowded joint voxel: degree > 2 with a neighbour of degree > 2. Crowded
// region: a 26-connected set of them. Entry voxels: skeleton voxels outside the region and
// 26-adjacent to it (the branches that reach it). Target: the region voxel nearest its
// centroid. Dijkstra (steps of length 1, sqrt 2, sqrt 3 through the region) joins each entry
// to the target; crowded voxels on no path are removed, one at a time and only while simple,
// so the topology is kept where thinning left a surface or a loop (the thesis assumes curve
// skeletons, on which every off-path voxel goes). Rounds repeat while they remove anything. A last sequential pass removes the crowded voxels that are still simple and not
// end points (two paths that reach the target side by side leave such a corner), so every
// remaining voxel is an end point or needed for the topology.
absl::Status MakeUnitWidth(std::vector<uint8_t>& skeleton, const Dims& dims, ThinningStats* stats);

// Thinning then post-processing: the skeleton of `region` (nonzero voxels).
absl::StatusOr<std::vector<uint8_t>> Skeletonize(const std::vector<uint8_t>& region, const Dims& dims,
                                                 ThinningStats* stats = nullptr);

// Topology of a binary volume, for checks: 26-components of the object, 6-components of the
// background (the unbounded outside counts as one), and the Euler characteristic of the union
// of the object's closed voxel cubes.
struct Topology {
  int64_t object_components = 0, background_components = 0, euler = 0;
  bool operator==(const Topology&) const = default;
};
Topology ComputeTopology(const std::vector<uint8_t>& object, const Dims& dims);

// The 26-connected components of `object`, labelled 1..n in order of their first voxel
// (index order); `sizes[k - 1]` is the size of component k.
std::vector<uint32_t> LabelComponents26(const std::vector<uint8_t>& object, const Dims& dims,
                                        std::vector<int64_t>* sizes);

}  // namespace voxcast::vessel

#endif  // VOXCAST_COMMON_VESSEL_THINNING_H_
