// Contrast filling of a vessel tree (thesis §5.2): the tree's branches as chains of conical
// segments (from the centreline samples and radii of vascular reconstruction, §5.1.3), an
// injection of volume V0 at flow rate Q0 at the root, and at every bifurcation the split of
// the arriving flow among the subsidiary branches by R_min^4 (eqs. 5.9-5.11), R_min being
// the narrowest cross-section the fluid has passed in that branch so far (updated as the
// branch fills). Each time step yields the filled length of every segment, for rendering.
#ifndef VOXCAST_COMMON_FLOW_NETWORK_H_
#define VOXCAST_COMMON_FLOW_NETWORK_H_

#include <array>
#include <vector>

#include "absl/status/statusor.h"

namespace voxcast::flow {

// One branch: centreline samples from its start (the parent's bifurcation, or the injection
// point for the root) to its end, with the vessel radius at each, in one length unit (mm).
struct Vessel {
  int parent = -1;  // index of the parent branch; -1 for the root (exactly one)
  std::vector<std::array<double, 3>> points;
  std::vector<double> radii;
};

struct Segment {
  int branch = 0;
  double length = 0, r1 = 0, r2 = 0;  // conical: r1 at its start, r2 at its end
  std::array<double, 3> start{}, end{};  // its centreline, in the branches' unit
  double volume = 0;
};

// The state after one time step.
struct FlowFrame {
  double time = 0;                   // since the injection began
  double injected = 0;               // volume injected so far (Q0 * time, at most V0)
  double outflow = 0;                // volume that left through the tree's terminal branches
  std::vector<double> filled_volume; // per segment
  std::vector<double> filled_length; // per segment, from its start
  std::vector<double> branch_rmin;   // per branch: its R_min now (entry radius before any fluid)
};

class FlowNetwork {
 public:
  // InvalidArgument naming the branch for: not exactly one root, a parent out of range or a
  // cycle, fewer than two samples, radii that are not positive and finite, or samples that do
  // not advance (zero-length segments are merged away first, so repeated points are fine).
  static absl::StatusOr<FlowNetwork> Create(std::vector<Vessel> branches);

  const std::vector<Segment>& segments() const { return segments_; }
  // The segments of branch b, in order from its start.
  const std::vector<int>& branch_segments(int b) const { return branch_segments_[b]; }
  const std::vector<int>& children(int b) const { return children_[b]; }
  int root() const { return root_; }
  int parent(int b) const { return parents_[b]; }  // -1 for the root
  int branch_count() const { return static_cast<int>(branch_segments_.size()); }
  double TotalVolume() const;

  // Injects V0 at rate Q0 (> 0) from time 0 and returns the state after each of `steps`
  // equal time steps spanning the injection, T = V0 / Q0 (the last frame is at T).
  absl::StatusOr<std::vector<FlowFrame>> Simulate(double q0, double v0, int steps) const;

 private:
  std::vector<Segment> segments_;
  std::vector<std::vector<int>> branch_segments_, children_;
  std::vector<int> parents_;
  int root_ = -1;
};

}  // namespace voxcast::flow

#endif  // VOXCAST_COMMON_FLOW_NETWORK_H_
