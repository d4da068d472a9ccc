// A box of voxels of one frame: what a decoder is asked for (a region), what a brick or a
// block covers, what the unit planners and the brick cache key on. Both codecs and the
// service share it.
#ifndef VOXCAST_COMMON_VOLUME_BOX_H_
#define VOXCAST_COMMON_VOLUME_BOX_H_

#include <array>
#include <cstdint>

#include "absl/status/status.h"
#include "absl/strings/string_view.h"
#include "common/volume/study.h"

namespace voxcast {

// A box of voxels [lo, hi) per axis.
struct Box {
  std::array<int64_t, 3> lo = {0, 0, 0}, hi = {0, 0, 0};
  int64_t size(int a) const { return hi[a] - lo[a]; }
  int64_t voxels() const { return size(0) * size(1) * size(2); }
  bool empty() const { return size(0) <= 0 || size(1) <= 0 || size(2) <= 0; }
  bool Contains(const Box& o) const {
    for (int a = 0; a < 3; ++a)
      if (o.lo[a] < lo[a] || o.hi[a] > hi[a]) return false;
    return true;
  }
  bool operator==(const Box&) const = default;
};
Box Intersect(const Box& a, const Box& b);
Box WholeFrame(const Dims& d);

// OutOfRange "frame t outside 0..T-1" for a frame the study does not have; `name` (a file),
// when given, leads the message ("name: frame ...").
absl::Status CheckFrame(const Dims& d, int64_t t, absl::string_view name = "");
// OutOfRange "region x0,y0,z0 - x1,y1,z1 is empty or outside the XxYxZ frame" unless `box`
// is a non-empty box inside the frame; `name` as for CheckFrame.
absl::Status CheckBoxInFrame(const Box& box, const Dims& d, absl::string_view name = "");

}  // namespace voxcast

#endif  // VOXCAST_COMMON_VOLUME_BOX_H_
