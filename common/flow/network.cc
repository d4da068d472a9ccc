#include "common/flow/network.h"

#include <algorithm>
#include <cmath>
#include <functional>

#include "absl/strings/str_cat.h"
#include "common/flow/poiseuille.h"

namespace voxcast::flow {

absl::StatusOr<FlowNetwork> FlowNetwork::Create(std::vector<Vessel> branches) {
  FlowNetwork n;
  const int count = static_cast<int>(branches.size());
  auto bad = [](int b, absl::string_view why) {
    return absl::InvalidArgumentError(absl::StrCat("vessel branch ", b, ": ", why));
  };
  n.children_.assign(count, {});
  n.parents_.assign(count, -1);
  for (int b = 0; b < count; ++b) {
    const Vessel& v = branches[b];
    if (v.parent == -1) {
      if (n.root_ >= 0) return bad(b, absl::StrCat("a second root (branch ", n.root_, " is one)"));
      n.root_ = b;
    } else if (v.parent < 0 || v.parent >= count || v.parent == b) {
      return bad(b, absl::StrCat("parent ", v.parent, " is not another branch"));
    } else {
      n.children_[v.parent].push_back(b);
      n.parents_[b] = v.parent;
    }
    if (v.points.size() != v.radii.size()) return bad(b, "points and radii differ in count");
    for (size_t i = 0; i < v.points.size(); ++i) {
      if (!(v.radii[i] > 0) || !std::isfinite(v.radii[i])) return bad(b, absl::StrCat("radius ", i, " is not positive"));
      for (double c : v.points[i]) {
        if (!std::isfinite(c)) return bad(b, absl::StrCat("point ", i, " is not finite"));
      }
    }
  }
  if (n.root_ < 0) return absl::InvalidArgumentError("the vessel tree has no root (a branch with parent -1)");
  // Every branch reachable from the root exactly once: no cycles, nothing detached.
  std::vector<int> order = {n.root_}, seen(count, 0);
  seen[n.root_] = 1;
  for (size_t i = 0; i < order.size(); ++i) {
    for (int c : n.children_[order[i]]) {
      if (seen[c]++) return bad(c, "reached twice (a cycle)");
      order.push_back(c);
    }
  }
  for (int b = 0; b < count; ++b) {
    if (!seen[b]) return bad(b, "not connected to the root (its parents form a cycle)");
  }
  n.branch_segments_.assign(count, {});
  for (int b = 0; b < count; ++b) {
    const Vessel& v = branches[b];
    int made = 0;
    for (size_t i = 1; i < v.points.size(); ++i) {
      const double dx = v.points[i][0] - v.points[i - 1][0], dy = v.points[i][1] - v.points[i - 1][1],
                   dz = v.points[i][2] - v.points[i - 1][2];
      const double length = std::sqrt(dx * dx + dy * dy + dz * dz);
      if (!(length > 1e-12)) continue;  // a repeated sample
      Segment s;
      s.branch = b;
      s.length = length;
      s.r1 = v.radii[i - 1];
      s.r2 = v.radii[i];
      s.start = v.points[i - 1];
      s.end = v.points[i];
      s.volume = ConeVolume(length, s.r1, s.r2, length);
      n.branch_segments_[b].push_back(static_cast<int>(n.segments_.size()));
      n.segments_.push_back(s);
      ++made;
    }
    if (made == 0) return bad(b, "needs two or more distinct centreline samples");
  }
  return n;
}

double FlowNetwork::TotalVolume() const {
  double v = 0;
  for (const Segment& s : segments_) v += s.volume;
  return v;
}

absl::StatusOr<std::vector<FlowFrame>> FlowNetwork::Simulate(double q0, double v0, int steps) const {
  if (!(q0 > 0) || !std::isfinite(q0)) return absl::InvalidArgumentError("the flow rate Q0 must be positive");
  if (!(v0 > 0) || !std::isfinite(v0)) return absl::InvalidArgumentError("the injected volume V0 must be positive");
  if (steps < 1 || steps > 1000000) return absl::InvalidArgumentError("steps must be 1..1000000");
  const int nb = static_cast<int>(branch_segments_.size());
  std::vector<double> filled(segments_.size(), 0);
  std::vector<size_t> front(nb, 0);  // index into branch_segments_ of the first segment not full
  std::vector<double> rmin(nb);
  for (int b = 0; b < nb; ++b) rmin[b] = segments_[branch_segments_[b][0]].r1;  // the entry radius
  double outflow = 0;
  // Pours `v` into branch b: its segments fill in order; R_min follows the front; what a full
  // branch passes on splits among its children by R_min^4 (eqs. 5.9, 5.11), or leaves.
  std::function<void(int, double)> pour = [&](int b, double v) {
    const std::vector<int>& segs = branch_segments_[b];
    while (v > 0 && front[b] < segs.size()) {
      const int s = segs[front[b]];
      const Segment& g = segments_[s];
      const double take = std::min(v, g.volume - filled[s]);
      filled[s] += take;
      v -= take;
      const double l = ConeFilledLength(g.length, g.r1, g.r2, filled[s]);
      rmin[b] = std::min(rmin[b], g.r1 + (g.r2 - g.r1) * l / g.length);
      if (filled[s] >= g.volume) {
        filled[s] = g.volume;
        ++front[b];
      }
    }
    if (!(v > 0)) return;
    const std::vector<int>& kids = children_[b];
    if (kids.empty()) {
      outflow += v;
      return;
    }
    double sum = 0;
    for (int c : kids) sum += std::pow(rmin[c], 4);
    // Each child's share; the last takes the rest, so the shares add up to v exactly
    // (continuity, eq. 5.10, to the last bit).
    double left = v;
    for (size_t i = 0; i < kids.size(); ++i) {
      const double share = i + 1 == kids.size() ? left : v * std::pow(rmin[kids[i]], 4) / sum;
      left -= share;
      pour(kids[i], share);
    }
  };
  const double total_time = v0 / q0;
  std::vector<FlowFrame> frames;
  frames.reserve(steps);
  double injected = 0;
  for (int k = 1; k <= steps; ++k) {
    const double target = k == steps ? v0 : v0 * k / steps;
    pour(root_, target - injected);
    injected = target;
    FlowFrame f;
    f.time = total_time * k / steps;
    f.injected = injected;
    f.outflow = outflow;
    f.filled_volume = filled;
    f.filled_length.resize(segments_.size());
    for (size_t s = 0; s < segments_.size(); ++s) {
      const Segment& g = segments_[s];
      f.filled_length[s] = filled[s] >= g.volume ? g.length : ConeFilledLength(g.length, g.r1, g.r2, filled[s]);
    }
    f.branch_rmin = rmin;
    frames.push_back(std::move(f));
  }
  return frames;
}

}  // namespace voxcast::flow
