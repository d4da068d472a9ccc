// BIRCH-based clustering of blocks for the KeyBlock codec (thesis §2.2.1.1, Algorithm 1;
// Zhang et al. 1996). Blocks are vectors of M voxel intensities; the distance is the
// normalized Euclidean distance of eq. 2.1. Clusters live in the leaves of a height-balanced
// CF tree with branching factor F: inner nodes route a block to the child whose centroid is
// nearest, a leaf holds up to F clusters. A block joins its nearest cluster when the radius
// estimated by eq. 2.5 stays within D_thres (the centroid then moves by eq. 2.4, exactly);
// otherwise it starts a new cluster. A node with more than F entries splits around its
// farthest pair of entries. (Algorithm 1's "X_i.size > F -> split" is read as BIRCH's rule,
// a leaf of more than F entries splits; splitting clusters at F blocks would cap how many
// blocks a KeyBlock can stand for.) Two additions: the descent keeps a beam of the nearest
// nodes per level, and exact repeats of a block take that block's cluster unchanged.
//
// The encoder (encoder.h) runs one tree per group of frames; threshold growth under a
// cluster budget (eqs. 2.6-2.7) lives here too.
#ifndef VOXCAST_COMMON_CODEC_KEYBLOCK_BIRCH_H_
#define VOXCAST_COMMON_CODEC_KEYBLOCK_BIRCH_H_

#include <cstdint>
#include <memory>
#include <unordered_map>
#include <vector>

#include "absl/status/statusor.h"

namespace voxcast::keyblock {

// Eq. 2.1: ||a - b|| / M over `m` components.
double BlockDistance(const float* a, const float* b, int m);

// Eq. 2.5: the radius of a cluster of `n` blocks and radius `radius` after a block at
// distance `d` from its centroid joins: max(R + d / (N + 1), d N / (N + 1)). Never below the
// true radius (eq. 2.3) of the grown cluster when `radius` is not below the old one.
double EstimatedRadius(double radius, int64_t n, double d);

struct Cluster {
  int64_t size = 0;
  double radius = 0;              // eq. 2.5 estimate (an upper bound of eq. 2.3)
  std::vector<double> centroid;   // eq. 2.4, exact
};

struct BirchOptions {
  int branching = 8;        // F
  double threshold = 0.15;  // D_thres, in the units of eq. 2.1 on the caller's intensities
  // Nodes kept per level while descending (1: plain BIRCH, one path by nearest centroid).
  int beam = 4;
  // Cluster budget (0: none). When a new cluster would exceed it, D_thres grows by
  // eqs. 2.6-2.7 and the clusters so far are re-inserted into a tree with the new threshold
  // (§2.2.1.2), merging where the merged radius bound stays within it.
  int64_t max_clusters = 0;
  int64_t expected_blocks = 0;  // blocks the scan will insert (for eq. 2.6's estimate)
};

class CfTree {
 public:
  // `dimension`: M, voxels per block. InvalidArgument for bad options.
  static absl::StatusOr<CfTree> Create(int dimension, const BirchOptions& options);

  // Algorithm 1, one block: returns the id of the cluster it joined or started (ids are
  // dense, in order of creation, and stable).
  int64_t Insert(const float* block);

  int dimension() const { return dimension_; }
  int64_t blocks() const { return blocks_; }
  int64_t clusters() const { return static_cast<int64_t>(clusters_.size()); }
  const Cluster& cluster(int64_t id) const { return clusters_[id]; }
  // Threshold growth merges clusters and renumbers them: the current cluster of the i-th
  // block inserted (what a caller stores instead of Insert's return value).
  int64_t ClusterOfBlock(int64_t i) const { return block_cluster_[i]; }
  double threshold() const { return options_.threshold; }
  int rebuilds() const { return rebuilds_; }
  // Levels from the root to the leaves (1: the root is a leaf).
  int height() const;

  CfTree(CfTree&&);
  CfTree& operator=(CfTree&&);
  ~CfTree();

 private:
  struct Node;
  CfTree();
  void SplitIfNeeded(std::vector<Node*>& path);
  // Inserts `n` blocks with centroid `q` and radius `r` (`block`: one block, n 1, r 0, and
  // eq. 2.5 applies); returns the cluster id it joined or started.
  int64_t InsertEntry(const double* q, int64_t n, double r, bool block);
  void GrowThreshold();

  int dimension_ = 0;
  BirchOptions options_;
  std::unique_ptr<Node> root_;
  std::vector<Cluster> clusters_;
  int64_t blocks_ = 0;
  std::unordered_map<uint64_t, int64_t> seen_;  // block content hash -> its cluster
  std::vector<int64_t> block_cluster_;           // every inserted block -> its current cluster
  std::vector<std::pair<int64_t, int64_t>> growth_;  // (blocks, clusters) samples for eq. 2.6
  int rebuilds_ = 0;
};

}  // namespace voxcast::keyblock

#endif  // VOXCAST_COMMON_CODEC_KEYBLOCK_BIRCH_H_
