#include "common/mpr/orientation.h"

#include <algorithm>
#include <cmath>

namespace voxcast::mpr {

std::string PatientDirectionLabel(const Vec3& d) {
  const double len = std::sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
  if (!(len > 0) || !std::isfinite(len)) return "";
  static constexpr char kPositive[3] = {'L', 'P', 'S'}, kNegative[3] = {'R', 'A', 'I'};
  std::array<int, 3> order = {0, 1, 2};
  // Stable: equal shares keep the axis order.
  std::stable_sort(order.begin(), order.end(), [&](int a, int b) { return std::abs(d[a]) > std::abs(d[b]); });
  std::string out;
  for (int a : order) {
    const double share = d[a] / len;
    if (std::abs(share) < kOrientationComponent) continue;
    out += share > 0 ? kPositive[a] : kNegative[a];
  }
  return out;
}

EdgeLabels EdgeLabelsOf(const Vec3& right, const Vec3& down) {
  return EdgeLabels{PatientDirectionLabel({-right[0], -right[1], -right[2]}), PatientDirectionLabel(right),
                    PatientDirectionLabel({-down[0], -down[1], -down[2]}), PatientDirectionLabel(down)};
}

}  // namespace voxcast::mpr
