#include "common/codec/esw/motion.h"

#include <algorithm>
#include <cstdlib>
#include <limits>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/status.h"
#include "absl/strings/ascii.h"
#include "absl/strings/str_cat.h"

namespace voxcast::esw {

double Distortion(DistortionMeasure m, const Cube& current, const Cube& reference) {
  return m == DistortionMeasure::kVor ? Vor(current, reference) : Mse(current, reference);
}

MotionVector FullSearch(const Study& ref, int64_t t_ref, const Cube& current, int64_t x0, int64_t y0, int64_t z0,
                        int window, DistortionMeasure measure) {
  MotionVector best;
  best.distortion = std::numeric_limits<double>::infinity();
  int best_norm = std::numeric_limits<int>::max();
  for (int dz = -window; dz <= window; ++dz)
    for (int dy = -window; dy <= window; ++dy)
      for (int dx = -window; dx <= window; ++dx) {
        const double dist = Distortion(measure, current, ExtractBlock(ref, t_ref, x0 + dx, y0 + dy, z0 + dz));
        ++best.search_points;
        const int norm = std::abs(dx) + std::abs(dy) + std::abs(dz);
        if (dist < best.distortion || (dist == best.distortion && norm < best_norm)) {
          best.distortion = dist;
          best.d = {dx, dy, dz};
          best_norm = norm;
        }
      }
  return best;
}

namespace {

// Evaluates each displacement once and counts the distinct points evaluated.
class Searcher {
 public:
  Searcher(const Study& ref, int64_t t, const Cube& cur, int64_t x0, int64_t y0, int64_t z0, int window,
           DistortionMeasure m)
      : ref_(ref), t_(t), cur_(cur), x0_(x0), y0_(y0), z0_(z0), w_(window), m_(m),
        seen_(static_cast<size_t>(2 * window + 1) * (2 * window + 1) * (2 * window + 1), -1.0) {}

  // Distortion at `d` (infinity outside the window).
  double At(const std::array<int, 3>& d) {
    for (int a = 0; a < 3; ++a) {
      if (d[a] < -w_ || d[a] > w_) return std::numeric_limits<double>::infinity();
    }
    const size_t n = 2 * w_ + 1;
    double& slot = seen_[((d[2] + w_) * n + (d[1] + w_)) * n + (d[0] + w_)];
    if (slot < 0) {
      slot = Distortion(m_, cur_, ExtractBlock(ref_, t_, x0_ + d[0], y0_ + d[1], z0_ + d[2]));
      ++points_;
    }
    return slot;
  }
  // Evaluates `centre` plus each offset; returns the best of them (ties: the earlier).
  std::array<int, 3> Best(const std::array<int, 3>& centre, const std::vector<std::array<int, 3>>& offsets) {
    std::array<int, 3> best = centre;
    double best_d = At(centre);
    for (const auto& o : offsets) {
      const std::array<int, 3> p = {centre[0] + o[0], centre[1] + o[1], centre[2] + o[2]};
      const double d = At(p);
      if (d < best_d) {
        best_d = d;
        best = p;
      }
    }
    return best;
  }
  MotionVector Result(const std::array<int, 3>& d) {
    MotionVector mv;
    mv.d = d;
    mv.distortion = At(d);
    mv.search_points = points_;
    return mv;
  }

 private:
  const Study& ref_;
  int64_t t_;
  const Cube& cur_;
  int64_t x0_, y0_, z0_;
  int w_;
  DistortionMeasure m_;
  std::vector<double> seen_;
  int points_ = 0;
};

// The 26 points of the cube of half-edge `s` around the centre.
std::vector<std::array<int, 3>> CubeShell(int s) {
  std::vector<std::array<int, 3>> out;
  for (int z = -1; z <= 1; ++z)
    for (int y = -1; y <= 1; ++y)
      for (int x = -1; x <= 1; ++x)
        if (x || y || z) out.push_back({x * s, y * s, z * s});
  return out;
}

const std::vector<std::array<int, 3>>& Losp() {
  static const auto* p = [] {
    auto* v = new std::vector<std::array<int, 3>>;
    for (int a = 0; a < 3; ++a)
      for (int s : {-2, 2}) {
        std::array<int, 3> d = {0, 0, 0};
        d[a] = s;
        v->push_back(d);
      }
    for (int a = 0; a < 3; ++a)
      for (int b = a + 1; b < 3; ++b)
        for (int sa : {-1, 1})
          for (int sb : {-1, 1}) {
            std::array<int, 3> d = {0, 0, 0};
            d[a] = sa;
            d[b] = sb;
            v->push_back(d);
          }
    return v;
  }();
  return *p;  // 18 offsets + the centre = 19 points
}

const std::vector<std::array<int, 3>>& Sosp() {
  static const auto* p = new std::vector<std::array<int, 3>>{{1, 0, 0}, {-1, 0, 0}, {0, 1, 0},
                                                             {0, -1, 0}, {0, 0, 1}, {0, 0, -1}};
  return *p;  // 6 offsets + the centre = 7 points
}

// 3-D HEXBS LSP: the two long vertices (+-2, 0, 0) and the eight (+-1, +-1, +-1) (see motion.h).
const std::vector<std::array<int, 3>>& HexLsp() {
  static const auto* p = new std::vector<std::array<int, 3>>{
      {2, 0, 0},   {-2, 0, 0},  {1, 1, 1},  {-1, 1, 1},  {1, -1, 1},
      {-1, -1, 1}, {1, 1, -1},  {-1, 1, -1}, {1, -1, -1}, {-1, -1, -1}};
  return *p;  // 10 offsets + the centre = 11 points
}

// Re-centres `pattern` on its MMDP until the centre wins; returns that centre.
std::array<int, 3> RepeatUntilCentre(Searcher& s, std::array<int, 3> c, const std::vector<std::array<int, 3>>& pattern,
                                     int window) {
  // Each move strictly lowers the distortion, so no point is visited twice as a centre.
  const int limit = (2 * window + 1) * (2 * window + 1) * (2 * window + 1);
  for (int guard = 0; guard < limit; ++guard) {
    const std::array<int, 3> b = s.Best(c, pattern);
    if (b == c) break;
    c = b;
  }
  return c;
}

}  // namespace

MotionVector MotionSearch(SearchAlgorithm algorithm, const Study& ref, int64_t t_ref, const Cube& current, int64_t x0,
                          int64_t y0, int64_t z0, int window, DistortionMeasure measure) {
  if (algorithm == SearchAlgorithm::kFull) return FullSearch(ref, t_ref, current, x0, y0, z0, window, measure);
  Searcher s(ref, t_ref, current, x0, y0, z0, window, measure);
  const std::array<int, 3> zero = {0, 0, 0};
  if (algorithm == SearchAlgorithm::kOctahedron) {
    std::array<int, 3> c = zero;
    for (int guard = 0; guard < 4 * window + 4; ++guard) {  // each move strictly lowers the distortion
      const std::array<int, 3> b = s.Best(c, Losp());
      if (b == c) break;
      c = b;
    }
    return s.Result(s.Best(c, Sosp()));
  }
  if (algorithm == SearchAlgorithm::kHexbs) {
    return s.Result(s.Best(RepeatUntilCentre(s, zero, HexLsp(), window), Sosp()));
  }
  if (algorithm == SearchAlgorithm::kCcs) {
    // Step 1: centre + LCSP (step 4) + CSP.
    std::vector<std::array<int, 3>> first = CubeShell(4);
    first.insert(first.end(), Sosp().begin(), Sosp().end());
    std::array<int, 3> c = s.Best(zero, first);
    if (c == zero) return s.Result(c);
    const bool in_lcsp = std::max({std::abs(c[0]), std::abs(c[1]), std::abs(c[2])}) == 4;
    if (!in_lcsp) return s.Result(RepeatUntilCentre(s, c, Sosp(), window));  // step 2b
    c = s.Best(c, CubeShell(2));                                              // step 2a: MCSP
    return s.Result(s.Best(c, CubeShell(1)));                                 // step 3: SCSP
  }
  // 3-D NTSS.
  std::vector<std::array<int, 3>> first = CubeShell(4);
  const std::vector<std::array<int, 3>> near = CubeShell(1);
  first.insert(first.end(), near.begin(), near.end());
  std::array<int, 3> c = s.Best(zero, first);
  if (c == zero) return s.Result(c);
  if (std::abs(c[0]) <= 1 && std::abs(c[1]) <= 1 && std::abs(c[2]) <= 1) return s.Result(s.Best(c, near));
  for (int step : {2, 1}) c = s.Best(c, CubeShell(step));
  return s.Result(c);
}

namespace {
constexpr std::array<std::pair<SearchAlgorithm, absl::string_view>, 5> kSearchNames = {{
    {SearchAlgorithm::kFull, "fs"},
    {SearchAlgorithm::kNtss, "ntss"},
    {SearchAlgorithm::kHexbs, "hexbs"},
    {SearchAlgorithm::kOctahedron, "os"},
    {SearchAlgorithm::kCcs, "ccs"},
}};
}  // namespace

absl::StatusOr<SearchAlgorithm> ParseSearchAlgorithm(absl::string_view name) {
  const std::string lower = absl::AsciiStrToLower(name);
  for (const auto& [a, n] : kSearchNames) {
    if (lower == n) return a;
  }
  return absl::InvalidArgumentError(
      absl::StrCat("unknown motion search \"", name, "\" (expected fs, ntss, hexbs, os or ccs)"));
}

absl::string_view SearchAlgorithmName(SearchAlgorithm algorithm) {
  for (const auto& [a, n] : kSearchNames) {
    if (a == algorithm) return n;
  }
  return "unknown";
}

absl::StatusOr<DistortionMeasure> ParseDistortionMeasure(absl::string_view name) {
  const std::string lower = absl::AsciiStrToLower(name);
  if (lower == "vor") return DistortionMeasure::kVor;
  if (lower == "mse") return DistortionMeasure::kMse;
  return absl::InvalidArgumentError(absl::StrCat("unknown distortion measure \"", name, "\" (expected vor or mse)"));
}

absl::string_view DistortionMeasureName(DistortionMeasure measure) {
  return measure == DistortionMeasure::kVor ? "vor" : "mse";
}

}  // namespace voxcast::esw
