#include "common/codec/keyblock/birch.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "absl/strings/str_cat.h"

namespace voxcast::keyblock {
namespace {

// Eq. 2.1 between vectors of any two element types, in double.
// Four partial sums, so the additions do not wait on one another.
template <typename A, typename B>
double Distance(const A* a, const B* b, int m) {
  double s[4] = {0, 0, 0, 0};
  int k = 0;
  for (; k + 4 <= m; k += 4) {
    for (int l = 0; l < 4; ++l) {
      const double d = static_cast<double>(a[k + l]) - static_cast<double>(b[k + l]);
      s[l] += d * d;
    }
  }
  for (; k < m; ++k) {
    const double d = static_cast<double>(a[k]) - static_cast<double>(b[k]);
    s[0] += d * d;
  }
  return std::sqrt((s[0] + s[1]) + (s[2] + s[3])) / m;
}

uint64_t Hash(const float* block, int m) {  // FNV-1a over the bytes
  uint64_t h = 1469598103934665603ull;
  const auto* p = reinterpret_cast<const unsigned char*>(block);
  for (size_t i = 0; i < sizeof(float) * static_cast<size_t>(m); ++i) h = (h ^ p[i]) * 1099511628211ull;
  return h;
}

}  // namespace

double BlockDistance(const float* a, const float* b, int m) { return Distance(a, b, m); }

double EstimatedRadius(double radius, int64_t n, double d) {
  const double np1 = static_cast<double>(n) + 1;
  return std::max(radius + d / np1, d * static_cast<double>(n) / np1);
}

// A CF-tree node: its clustering feature (block count and linear sum, whose ratio is the
// centroid the tree routes by) and either clusters (a leaf) or children.
struct CfTree::Node {
  bool leaf = true;
  int64_t n = 0;
  std::vector<double> sum;
  std::vector<int64_t> clusters;
  std::vector<std::unique_ptr<Node>> children;

  std::vector<double> centroid;  // sum / n, kept up to date (the tree routes by it)

  void Centroid(int m, std::vector<double>& out) const {
    out.resize(m);
    for (int k = 0; k < m; ++k) out[k] = n ? sum[k] / static_cast<double>(n) : 0.0;
  }
  void UpdateCentroid(int m) { Centroid(m, centroid); }
};

CfTree::CfTree() = default;
CfTree::CfTree(CfTree&&) = default;
CfTree& CfTree::operator=(CfTree&&) = default;
CfTree::~CfTree() = default;

absl::StatusOr<CfTree> CfTree::Create(int dimension, const BirchOptions& o) {
  if (dimension < 1) return absl::InvalidArgumentError("block dimension must be positive");
  if (o.branching < 2) return absl::InvalidArgumentError("branching factor must be at least 2");
  if (!(o.threshold >= 0) || std::isinf(o.threshold)) {
    return absl::InvalidArgumentError("D_thres must be a finite number >= 0");
  }
  if (o.max_clusters < 0 || o.expected_blocks < 0) return absl::InvalidArgumentError("cluster budget must be >= 0");
  CfTree t;
  t.dimension_ = dimension;
  t.options_ = o;
  t.root_ = std::make_unique<Node>();
  t.root_->sum.assign(dimension, 0.0);
  return t;
}

int CfTree::height() const {
  int h = 1;
  for (const Node* n = root_.get(); !n->leaf; n = n->children.front().get()) ++h;
  return h;
}

int64_t CfTree::Insert(const float* block) {
  const int m = dimension_;
  // An exact repeat of an earlier block (common: air, padding, unchanged frames) takes that
  // block's KeyBlock, verified to be within the cluster's radius, and leaves it unchanged.
  const uint64_t h = Hash(block, m);
  if (auto it = seen_.find(h); it != seen_.end()) {
    const Cluster& x = clusters_[it->second];
    if (Distance(x.centroid.data(), block, m) <= x.radius + 1e-12) {
      ++blocks_;
      block_cluster_.push_back(it->second);
      return it->second;
    }
  }
  const std::vector<double> q(block, block + m);
  const int64_t id = InsertEntry(q.data(), 1, 0.0, /*block=*/true);
  ++blocks_;
  block_cluster_.push_back(id);
  seen_.emplace(h, id);
  if (options_.max_clusters > 0) {
    if ((blocks_ & 63) == 0 || clusters() > options_.max_clusters) growth_.emplace_back(blocks_, clusters());
    if (clusters() > options_.max_clusters) {
      GrowThreshold();
      return block_cluster_.back();
    }
  }
  return id;
}

int64_t CfTree::InsertEntry(const double* q, int64_t n, double r, bool block) {
  const int m = dimension_;
  // Descend with a beam: the `beam` nodes nearest the entry at each level, so it is not
  // lost to one misleading inner centroid.
  std::vector<std::vector<Node*>> paths = {{root_.get()}}, next;
  struct Candidate {
    double d;
    size_t path;
    Node* child;
  };
  std::vector<Candidate> candidates;
  while (!paths.front().back()->leaf) {
    candidates.clear();
    for (size_t p = 0; p < paths.size(); ++p) {
      for (auto& child : paths[p].back()->children) {
        candidates.push_back({Distance(child->centroid.data(), q, m), p, child.get()});
      }
    }
    const size_t keep = std::min(candidates.size(), static_cast<size_t>(std::max(1, options_.beam)));
    std::partial_sort(candidates.begin(), candidates.begin() + keep, candidates.end(),
                      [](const Candidate& x, const Candidate& y) { return x.d < y.d; });
    next.resize(keep);
    for (size_t i = 0; i < keep; ++i) {
      next[i] = paths[candidates[i].path];
      next[i].push_back(candidates[i].child);
    }
    paths.swap(next);
  }
  int64_t nearest = -1;
  double nearest_d = std::numeric_limits<double>::infinity();
  size_t nearest_path = 0;
  for (size_t p = 0; p < paths.size(); ++p) {
    for (int64_t id : paths[p].back()->clusters) {
      const double d = Distance(clusters_[id].centroid.data(), q, m);
      if (d < nearest_d) nearest_d = d, nearest = id, nearest_path = p;
    }
  }
  std::vector<Node*> path = std::move(paths[nearest_path]);
  Node* leaf = path.back();
  // Radius of the merge: eq. 2.5 for one block; for a cluster entry (threshold growth) the
  // triangle-inequality bound max(R1 + |C1 - C|, R2 + |C2 - C|), also never below eq. 2.3.
  double merged = std::numeric_limits<double>::infinity();
  if (nearest >= 0) {
    const Cluster& x = clusters_[nearest];
    if (block) {
      merged = EstimatedRadius(x.radius, x.size, nearest_d);
    } else {
      const double w = static_cast<double>(n) / static_cast<double>(x.size + n);
      merged = std::max(x.radius + w * nearest_d, r + (1 - w) * nearest_d);
    }
  }
  int64_t id;
  if (merged <= options_.threshold) {
    Cluster& x = clusters_[nearest];  // eq. 2.4 (weighted for an entry)
    const double a = static_cast<double>(x.size), b = static_cast<double>(n);
    for (int k = 0; k < m; ++k) x.centroid[k] = (a * x.centroid[k] + b * q[k]) / (a + b);
    x.radius = merged;
    x.size += n;
    id = nearest;
  } else {
    Cluster x;
    x.size = n;
    x.radius = r;
    x.centroid.assign(q, q + m);
    id = static_cast<int64_t>(clusters_.size());
    clusters_.push_back(std::move(x));
    leaf->clusters.push_back(id);
  }
  for (Node* node : path) {
    node->n += n;
    for (int k = 0; k < m; ++k) node->sum[k] += static_cast<double>(n) * q[k];
    node->UpdateCentroid(m);
  }
  SplitIfNeeded(path);
  return id;
}

// §2.2.1.2: the next threshold from the growth of the cluster count (eq. 2.6, a least-squares
// line through the (blocks, clusters) samples, extrapolated to the expected number of
// blocks) and at least the current one plus the distance of the closest pair of clusters
// sharing a leaf (eq. 2.7's D_min); then every cluster is re-inserted as an entry.
void CfTree::GrowThreshold() {
  const int m = dimension_;
  while (clusters() > options_.max_clusters) {
    double sx = 0, sy = 0, sxx = 0, sxy = 0;
    for (const auto& [b, c] : growth_) {
      sx += b, sy += c, sxx += static_cast<double>(b) * b, sxy += static_cast<double>(b) * c;
    }
    const double k = static_cast<double>(growth_.size());
    const double den = k * sxx - sx * sx;
    const double slope = den > 0 ? (k * sxy - sx * sy) / den : 0;
    const double icept = k > 0 ? (sy - slope * sx) / k : 0;
    const double final_blocks = static_cast<double>(std::max<int64_t>(options_.expected_blocks, blocks_));
    const double estimate = std::max(static_cast<double>(clusters()), icept + slope * final_blocks);
    const double by_growth = options_.threshold * estimate / static_cast<double>(options_.max_clusters);
    // D_min: the closest pair of clusters in any leaf.
    double closest = std::numeric_limits<double>::infinity();
    std::vector<const Node*> stack = {root_.get()};
    while (!stack.empty()) {
      const Node* node = stack.back();
      stack.pop_back();
      if (!node->leaf) {
        for (const auto& ch : node->children) stack.push_back(ch.get());
        continue;
      }
      for (size_t i = 0; i < node->clusters.size(); ++i)
        for (size_t j = i + 1; j < node->clusters.size(); ++j)
          closest = std::min(closest, Distance(clusters_[node->clusters[i]].centroid.data(),
                                               clusters_[node->clusters[j]].centroid.data(), m));
    }
    const double d_min = options_.threshold + (std::isfinite(closest) ? closest : options_.threshold + 1e-3);
    options_.threshold = std::max(by_growth, d_min);
    // Re-insert the clusters into a fresh tree with the larger threshold.
    std::vector<Cluster> old = std::move(clusters_);
    clusters_.clear();
    root_ = std::make_unique<Node>();
    root_->sum.assign(m, 0.0);
    std::vector<int64_t> to(old.size());
    for (size_t i = 0; i < old.size(); ++i) {
      to[i] = InsertEntry(old[i].centroid.data(), old[i].size, old[i].radius, /*block=*/false);
    }
    for (int64_t& id : block_cluster_) id = to[id];
    for (auto& [h, id] : seen_) id = to[id];
    ++rebuilds_;
  }
}

// Splits every node on `path` (bottom up) that holds more than F entries: the farthest
// pair of entries seed two nodes, every other entry goes to the nearer seed.
void CfTree::SplitIfNeeded(std::vector<Node*>& path) {
  const int m = dimension_;
  const size_t f = static_cast<size_t>(options_.branching);
  for (int level = static_cast<int>(path.size()) - 1; level >= 0; --level) {
    Node* node = path[level];
    const size_t entries = node->leaf ? node->clusters.size() : node->children.size();
    if (entries <= f) return;
    // Entry centroids and weights.
    std::vector<std::vector<double>> cent(entries);
    std::vector<int64_t> weight(entries);
    for (size_t i = 0; i < entries; ++i) {
      if (node->leaf) {
        cent[i] = clusters_[node->clusters[i]].centroid;
        weight[i] = clusters_[node->clusters[i]].size;
      } else {
        cent[i] = node->children[i]->centroid;
        weight[i] = node->children[i]->n;
      }
    }
    size_t s0 = 0, s1 = 1;
    double far = -1;
    for (size_t i = 0; i < entries; ++i)
      for (size_t j = i + 1; j < entries; ++j) {
        const double d = Distance(cent[i].data(), cent[j].data(), m);
        if (d > far) far = d, s0 = i, s1 = j;
      }
    auto a = std::make_unique<Node>(), b = std::make_unique<Node>();
    for (Node* x : {a.get(), b.get()}) {
      x->leaf = node->leaf;
      x->sum.assign(m, 0.0);
    }
    for (size_t i = 0; i < entries; ++i) {  // (centroids of a and b follow below)
      const bool to_b = i == s1 || (i != s0 && Distance(cent[i].data(), cent[s1].data(), m) <
                                                   Distance(cent[i].data(), cent[s0].data(), m));
      Node* dst = to_b ? b.get() : a.get();
      dst->n += weight[i];
      for (int k = 0; k < m; ++k) dst->sum[k] += cent[i][k] * static_cast<double>(weight[i]);
      if (node->leaf) {
        dst->clusters.push_back(node->clusters[i]);
      } else {
        dst->children.push_back(std::move(node->children[i]));
      }
    }
    a->UpdateCentroid(m);
    b->UpdateCentroid(m);
    if (level == 0) {  // a new root above the two halves: the tree grows by one level
      node->leaf = false;
      node->clusters.clear();
      node->children.clear();
      node->children.push_back(std::move(a));
      node->children.push_back(std::move(b));
      return;
    }
    Node* parent = path[level - 1];
    auto it = std::find_if(parent->children.begin(), parent->children.end(),
                           [&](const std::unique_ptr<Node>& p) { return p.get() == node; });
    *it = std::move(a);  // frees `node`
    parent->children.push_back(std::move(b));
  }
}

}  // namespace voxcast::keyblock
