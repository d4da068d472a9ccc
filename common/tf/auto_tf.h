// Automatic transfer-function design (thesis chapter 4): the LH pre-processing of lh.h,
// mean-shift clustering of the LH histogram (§4.3.2), optionally of each LH cluster's voxel
// positions (§4.3.3, the three-step mode), hierarchical clustering by neighbourhood
// relations (§4.3.4, eqs. 4.3-4.8), and the visual parameters of each final cluster
// (§4.3.5, eqs. 4.9-4.16). Mean-shift clusters on the histogram's diagonal (inside one
// material) are discarded before the hierarchy (§4.3.6).
//
// Semi-automatic operation (§4.2.3): SetClusterCount re-cuts the recorded hierarchy and
// re-assigns the visual parameters without clustering again; SetOpacity / SetColour change
// one cluster; SetBandwidths re-clusters without the pre-processing.
#ifndef VOXCAST_COMMON_TF_AUTO_TF_H_
#define VOXCAST_COMMON_TF_AUTO_TF_H_

#include <array>
#include <cstdint>
#include <memory>
#include <string>
#include <unordered_map>
#include <vector>

#include "absl/status/statusor.h"
#include "common/tf/lh.h"
#include "common/tf/lh_polygons.h"
#include "common/volume/study.h"

namespace voxcast {

struct AutoTfOptions {
  LhOptions lh;
  int bins = 512;               // N of the N x N LH histogram (§4.3.1)
  double bandwidth_lh = 0.08;   // B_LH as a fraction of max_LH (§4.3.2: 7-9% work well)
  double rho = 0.001;           // mean-shift convergence: a shift below rho * B (§4.3.2)
  bool three_step = false;      // spatial mean shift inside each LH cluster (§4.3.3)
  double bandwidth_xyz_mm = 20; // B_XYZ for the three-step mode
  int clusters = 8;             // N_C, the cut of the hierarchy (§4.3.4)
  double alpha_min = 0.05, alpha_max = 0.9;  // the opacity range of eq. 4.14
  double k_s = 1, k_d = 1;      // eqs. 4.13 and 4.12 (the thesis uses k_d = 1)
  double diagonal_window = 0.02;  // §4.3.6: width of the non-boundary window on the diagonal
  // Mean-shift clusters of fewer voxels than this (the larger of the two) are dropped as
  // noise before the hierarchy.
  int64_t min_cluster_voxels = 27;
  double min_cluster_fraction = 1e-4;  // of the boundary voxels
  int threads = 0;              // 0: all cores
};

// One merge of the hierarchy (§4.3.4 step 3): clusters `a` and `b` became `merged`.
// Initial clusters are 0..K-1; merge k creates cluster K + k.
struct TfMerge {
  int a = 0, b = 0, merged = 0;
  double similarity = 0;  // s(C_a, C_b), eq. 4.5 (0 for the merges that complete the tree)
};

struct TfCluster {
  int id = 0;                  // 1..N (the label in Labels())
  int64_t voxels = 0;
  std::array<double, 3> centre_mm = {0, 0, 0};  // mu_i, eq. 4.10 (index * spacing)
  double sigma_mm = 0;         // sigma_i, eq. 4.9
  int occludes = 0;            // S_i, the regions R_i occludes (eq. 4.12)
  float opacity = 0;           // alpha_i, eq. 4.13 (0 when not a boundary)
  std::array<float, 3> colour = {0, 0, 0};  // c_i: by size on the cold-to-hot ramp
  float max_gradient = 0;      // max |grad| over its voxels (eq. 4.15's denominator)
  float max_value = 0;         // max stored value over its voxels (eq. 4.16's)
  LhPolygon polygon;           // the LH bounding polygon (stored values), §4.3.6
};

// Stage timings of a Design, in milliseconds.
struct AutoTfTimings {
  double gradients_lh = 0, histogram = 0, mean_shift_lh = 0, mean_shift_xyz = 0, neighbours = 0, hierarchy = 0,
         visual = 0;
};

// Eqs. 4.15-4.16 for one voxel of cluster `c`: opacity alpha_c * |grad| / max |grad| of the
// cluster, colour c_c with its HSV brightness scaled by (value - vmin) / (max value - vmin)
// (values measured from the frame's minimum, so negative CT values work). Premultiplied.
std::array<uint8_t, 4> ClusterVoxelRgba(const TfCluster& c, float gradient_magnitude, float value, double vmin);

class AutoTf {
 public:
  // Designs the transfer function of frame `t`. InvalidArgument for bad options or frame.
  static absl::StatusOr<std::unique_ptr<AutoTf>> Design(const Study& study, int64_t t, const AutoTfOptions& options);

  // Re-cuts the hierarchy to `n` clusters (clamped to 1..initial clusters) and re-assigns
  // the visual parameters; manual opacity and colour edits are dropped.
  absl::Status SetClusterCount(int n);
  // New bandwidths (§4.2.3): the clustering is redone from the kept LH histogram and values,
  // without the pre-processing; then cut to the current N_C. FailedPrecondition after
  // ReleaseVolumeFields dropped what that needs (it keeps it; see there).
  absl::Status SetBandwidths(double bandwidth_lh, bool three_step, double bandwidth_xyz_mm);
  // Edits of one cluster (id 1..N); InvalidArgument for an unknown id or a value outside 0..1.
  absl::Status SetOpacity(int id, float opacity);
  absl::Status SetColour(int id, const std::array<float, 3>& rgb);

  const std::vector<TfCluster>& clusters() const { return clusters_; }
  // Mean-shift clusters kept (off the diagonal), and those discarded on it (§4.3.6).
  int initial_clusters() const { return static_cast<int>(initial_.size()); }
  int removed_clusters() const { return removed_initial_; }
  int dropped_clusters() const { return dropped_small_; }
  const std::vector<TfMerge>& merges() const { return merges_; }
  const LhField& field() const { return field_; }
  const LhHistogram& histogram() const { return histogram_; }
  const AutoTfOptions& options() const { return options_; }
  const AutoTfTimings& timings() const { return timings_; }

  // Per voxel of the frame: its final cluster id (1..N), 0 for voxels on no boundary.
  std::vector<uint16_t> Labels() const;
  // Per voxel premultiplied RGBA8 by eqs. 4.15 (opacity by |grad| relative to the cluster's
  // maximum) and 4.16 (HSV brightness by value relative to the cluster's maximum, values
  // measured from the frame's minimum); 0 for voxels of no shown cluster.
  std::vector<std::array<uint8_t, 4>> VoxelColours() const { return VoxelColours(clusters_); }
  // The same with `clusters` (a copy of clusters() with edits) in place of the current ones.
  std::vector<std::array<uint8_t, 4>> VoxelColours(const std::vector<TfCluster>& clusters) const;

  // Frees the frame-sized pre-processing arrays (values, gradients), keeping what labels,
  // colours, re-cuts and new bandwidths need (~28 bytes per boundary voxel). field() then
  // holds no volume.
  void ReleaseVolumeFields();
  size_t MemoryBytes() const;

  // {"kind": "lh-clusters", ..., "clusters": [{id, voxels, opacity, colour, polygon, ...}]}
  std::string ToJson() const;

 private:
  struct Initial {
    int64_t voxels = 0;
    std::array<double, 3> sum = {0, 0, 0}, sum_sq = {0, 0, 0};
    float max_gradient = 0, max_value = 0;
    std::vector<LhPoint> bins;  // its LH points (bin coordinates)
  };
  AutoTf() = default;
  // Mean shift (and the spatial one), the diagonal and noise filters, the hierarchy: all of
  // the design after the pre-processing, from field_ and histogram_ with options_.
  absl::Status Cluster();
  // Cluster's stages. The LH mean shift with the diagonal and noise filters (§4.3.2,
  // §4.3.6): each bin's initial cluster (-1: none); `k_initial` and the noise bound out.
  std::vector<int> ClusterLhBins(int threads, int& k_initial, int64_t& min_voxels);
  // Each boundary voxel's initial cluster from its bin (and |grad|, value the first time).
  void AssignVoxels(const std::vector<int>& bin_cluster);
  // §4.3.3: each LH cluster's voxels split by a mean shift of their positions.
  absl::Status SplitSpatially(int threads, int64_t min_voxels, int& k_initial);
  // The initial clusters' moments (eqs. 4.9-4.10); the label volume they come from.
  std::vector<int32_t> InitialMoments();
  // Neighbourhood relations NR(C_i, C_j) of `label` (eq. 4.4), one map per worker.
  std::vector<std::unordered_map<uint64_t, uint64_t>> NeighbourRelations(const std::vector<int32_t>& label,
                                                                          int threads) const;
  // §4.3.4: the merge tree over those relations (eqs. 4.3, 4.5-4.8) into merges_.
  void BuildHierarchy(const std::vector<std::unordered_map<uint64_t, uint64_t>>& relations, int k_initial);
  void AssignVisualParameters();

  AutoTfOptions options_;
  LhField field_;
  LhHistogram histogram_;
  std::vector<int32_t> voxel_initial_;  // per boundary voxel (field_.voxel order)
  std::vector<float> voxel_gradient_, voxel_value_;  // |grad| and value per boundary voxel
  std::vector<Initial> initial_;  // the boundary clusters of the mean shift
  int removed_initial_ = 0;        // its clusters on the diagonal (§4.3.6), discarded
  int dropped_small_ = 0;          // and those too small (noise)
  std::vector<TfMerge> merges_;
  std::vector<int> initial_final_;  // initial cluster -> final id (1..N)
  std::vector<TfCluster> clusters_;
  AutoTfTimings timings_;
};

// Mean shift (§4.3.2) over the non-empty bins of an n x n histogram (bin (l, h) at
// [h * n + l]), each weighted by its count, with a flat kernel of radius `bandwidth` bins:
// every bin climbs to its mode (converged when a shift is below rho * bandwidth); modes
// within bandwidth / 2 are one cluster. Returns each bin's cluster (0..K-1, in bin order of
// first appearance), -1 for empty bins. Exposed for tests.
std::vector<int> MeanShiftHistogram(const std::vector<uint32_t>& counts, int n, double bandwidth, double rho,
                                    int threads);

// Mean shift (§4.3.3) over points in mm with a spherical flat kernel of radius `bandwidth`,
// run over cells of bandwidth / 4 weighted by the points in them; modes within bandwidth / 2
// are one cluster. Returns each point's cluster (0..K-1). Exposed for tests.
// InvalidArgument when the cells would number more than kMaxMeanShiftCells (a bandwidth far
// below the points' extent), naming the smallest bandwidth that fits.
inline constexpr int64_t kMaxMeanShiftCells = int64_t{1} << 24;
absl::StatusOr<std::vector<int>> MeanShiftPositions(const std::vector<std::array<float, 3>>& points, double bandwidth,
                                                    double rho, int threads);

}  // namespace voxcast

#endif  // VOXCAST_COMMON_TF_AUTO_TF_H_
