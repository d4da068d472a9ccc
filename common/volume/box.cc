#include "common/volume/box.h"

#include <algorithm>
#include <string>

#include "absl/strings/str_cat.h"

namespace voxcast {

Box Intersect(const Box& a, const Box& b) {
  Box r;
  for (int i = 0; i < 3; ++i) {
    r.lo[i] = std::max(a.lo[i], b.lo[i]);
    r.hi[i] = std::max(r.lo[i], std::min(a.hi[i], b.hi[i]));
  }
  return r;
}

Box WholeFrame(const Dims& d) { return Box{{0, 0, 0}, {d.x, d.y, d.z}}; }

namespace {
std::string Lead(absl::string_view name) { return name.empty() ? "" : absl::StrCat(name, ": "); }
}  // namespace

absl::Status CheckFrame(const Dims& d, int64_t t, absl::string_view name) {
  if (t < 0 || t >= d.t) return absl::OutOfRangeError(absl::StrCat(Lead(name), "frame ", t, " outside 0..", d.t - 1));
  return absl::OkStatus();
}

absl::Status CheckBoxInFrame(const Box& box, const Dims& d, absl::string_view name) {
  if (box.empty() || !WholeFrame(d).Contains(box)) {
    return absl::OutOfRangeError(absl::StrCat(Lead(name), "region ", box.lo[0], ",", box.lo[1], ",", box.lo[2], " - ",
                                              box.hi[0], ",", box.hi[1], ",", box.hi[2], " is empty or outside the ",
                                              d.x, "x", d.y, "x", d.z, " frame"));
  }
  return absl::OkStatus();
}

}  // namespace voxcast
