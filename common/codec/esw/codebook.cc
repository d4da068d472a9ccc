#include "common/codec/esw/codebook.h"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numeric>
#include <queue>

#include "absl/strings/str_cat.h"

namespace voxcast::esw {
namespace {

double SquaredDistance(const float* a, const float* b, int d) {
  double s = 0;
  for (int i = 0; i < d; ++i) {
    const double x = static_cast<double>(a[i]) - b[i];
    s += x * x;
  }
  return s;
}

// Partial distance search: stops summing once the running sum reaches `bound`.
double PartialDistance(const float* a, const float* b, int d, double bound) {
  double s = 0;
  for (int i = 0; i < d; ++i) {
    const double x = static_cast<double>(a[i]) - b[i];
    s += x * x;
    if (s >= bound) return s;
  }
  return s;
}

struct Cell {
  std::vector<uint32_t> members;
  std::vector<double> centroid;
  double sse = 0;  // sum of squared distances to the centroid
};

void Summarise(const std::vector<float>& v, int d, Cell& c) {
  c.centroid.assign(d, 0.0);
  for (uint32_t m : c.members)
    for (int i = 0; i < d; ++i) c.centroid[i] += v[static_cast<size_t>(m) * d + i];
  for (double& x : c.centroid) x /= static_cast<double>(c.members.size());
  c.sse = 0;
  for (uint32_t m : c.members)
    for (int i = 0; i < d; ++i) {
      const double x = v[static_cast<size_t>(m) * d + i] - c.centroid[i];
      c.sse += x * x;
    }
}

// Splits `c` through its centroid across its principal axis (power iteration on the
// covariance without forming it). False when every member projects to one side (the members
// are identical, or numerically so).
bool Split(const std::vector<float>& v, int d, int iterations, const Cell& c, Cell& a, Cell& b) {
  std::vector<double> axis(d), next(d), diff(d);
  // Start from the member farthest from the centroid: never orthogonal to a spread set.
  double far = -1;
  for (uint32_t m : c.members) {
    double s = 0;
    for (int i = 0; i < d; ++i) {
      diff[i] = v[static_cast<size_t>(m) * d + i] - c.centroid[i];
      s += diff[i] * diff[i];
    }
    if (s > far) {
      far = s;
      axis = diff;
    }
  }
  if (!(far > 0)) return false;
  for (int it = 0; it < iterations; ++it) {
    std::fill(next.begin(), next.end(), 0.0);
    for (uint32_t m : c.members) {
      double proj = 0;
      for (int i = 0; i < d; ++i) proj += (v[static_cast<size_t>(m) * d + i] - c.centroid[i]) * axis[i];
      for (int i = 0; i < d; ++i) next[i] += proj * (v[static_cast<size_t>(m) * d + i] - c.centroid[i]);
    }
    double n = 0;
    for (double x : next) n += x * x;
    n = std::sqrt(n);
    if (!(n > 0)) break;
    for (int i = 0; i < d; ++i) axis[i] = next[i] / n;
  }
  a.members.clear();
  b.members.clear();
  for (uint32_t m : c.members) {
    double proj = 0;
    for (int i = 0; i < d; ++i) proj += (v[static_cast<size_t>(m) * d + i] - c.centroid[i]) * axis[i];
    (proj > 0 ? a : b).members.push_back(m);
  }
  if (a.members.empty() || b.members.empty()) return false;
  Summarise(v, d, a);
  Summarise(v, d, b);
  return true;
}

}  // namespace

int NearestCodeword(const Codebook& cb, const float* x) {
  int best = 0;
  double best_d = std::numeric_limits<double>::infinity();
  for (int j = 0; j < cb.size(); ++j) {
    const double dist = PartialDistance(x, cb[j], cb.dimension, best_d);
    if (dist < best_d) {
      best_d = dist;
      best = j;
    }
  }
  return best;
}

absl::StatusOr<TrainingResult> TrainCodebook(const std::vector<float>& v, int d, const CodebookOptions& o) {
  if (d < 1 || v.empty() || v.size() % static_cast<size_t>(d) != 0) {
    return absl::InvalidArgumentError(absl::StrCat("training set of ", v.size(), " values for dimension ", d));
  }
  if (o.size < 1 || o.size > (1 << 16) || o.lbg_iterations < 0 || o.neighbours < 1 || o.power_iterations < 1) {
    return absl::InvalidArgumentError("codebook options out of range");
  }
  const size_t n = v.size() / d;
  if (n > std::numeric_limits<uint32_t>::max()) return absl::InvalidArgumentError("training set too large");

  // 1. PCA splitting: always split the cell with the largest squared error.
  std::vector<Cell> cells(1);
  cells[0].members.resize(n);
  std::iota(cells[0].members.begin(), cells[0].members.end(), 0u);
  Summarise(v, d, cells[0]);
  auto worse = [&](int a, int b) { return cells[a].sse < cells[b].sse; };
  std::priority_queue<int, std::vector<int>, decltype(worse)> queue(worse);
  queue.push(0);
  while (static_cast<int>(cells.size()) < o.size && !queue.empty()) {
    const int top = queue.top();
    queue.pop();
    if (!(cells[top].sse > 0)) break;  // the largest error is zero: every cell is exact
    Cell a, b;
    if (!Split(v, d, o.power_iterations, cells[top], a, b)) continue;  // unsplittable; try the next
    cells[top] = std::move(a);
    cells.push_back(std::move(b));
    queue.push(top);
    queue.push(static_cast<int>(cells.size()) - 1);
  }
  TrainingResult r;
  r.codebook.dimension = d;
  r.codebook.codewords.resize(cells.size() * d);
  r.assignment.resize(n);
  double sse = 0;
  for (size_t c = 0; c < cells.size(); ++c) {
    for (int i = 0; i < d; ++i) r.codebook.codewords[c * d + i] = static_cast<float>(cells[c].centroid[i]);
    for (uint32_t m : cells[c].members) r.assignment[m] = static_cast<uint32_t>(c);
  }
  for (size_t m = 0; m < n; ++m) sse += SquaredDistance(&v[m * d], r.codebook[r.assignment[m]], d);
  r.mse.push_back(sse / static_cast<double>(n * d));

  // 2. LBG refinement over the k nearest codewords of each vector's current one.
  const int k_count = r.codebook.size();
  const int k = std::min(o.neighbours, k_count);
  for (int it = 0; it < o.lbg_iterations && k_count > 1; ++it) {
    std::vector<std::vector<int>> near(k_count);
    std::vector<std::pair<double, int>> dist(k_count);
    for (int a = 0; a < k_count; ++a) {
      for (int b = 0; b < k_count; ++b) dist[b] = {SquaredDistance(r.codebook[a], r.codebook[b], d), b};
      std::partial_sort(dist.begin(), dist.begin() + k, dist.end());
      for (int j = 0; j < k; ++j) near[a].push_back(dist[j].second);
    }
    std::vector<double> sums(static_cast<size_t>(k_count) * d, 0.0);
    std::vector<uint32_t> counts(k_count, 0);
    for (size_t m = 0; m < n; ++m) {
      const float* x = &v[m * d];
      int best = static_cast<int>(r.assignment[m]);
      double best_d = SquaredDistance(x, r.codebook[best], d);
      for (int cand : near[r.assignment[m]]) {
        const double dd = PartialDistance(x, r.codebook[cand], d, best_d);
        if (dd < best_d) {
          best_d = dd;
          best = cand;
        }
      }
      r.assignment[m] = static_cast<uint32_t>(best);
      ++counts[best];
      for (int i = 0; i < d; ++i) sums[static_cast<size_t>(best) * d + i] += x[i];
    }
    // New centroids; an empty cell keeps its codeword (nothing is assigned to it, so the
    // error cannot grow).
    for (int c = 0; c < k_count; ++c) {
      if (counts[c] == 0) continue;
      for (int i = 0; i < d; ++i) {
        r.codebook.codewords[static_cast<size_t>(c) * d + i] =
            static_cast<float>(sums[static_cast<size_t>(c) * d + i] / counts[c]);
      }
    }
    sse = 0;
    for (size_t m = 0; m < n; ++m) sse += SquaredDistance(&v[m * d], r.codebook[r.assignment[m]], d);
    r.mse.push_back(sse / static_cast<double>(n * d));
  }
  return r;
}

}  // namespace voxcast::esw
