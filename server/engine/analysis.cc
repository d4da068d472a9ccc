#include "server/engine/analysis.h"

#include <algorithm>
#include <chrono>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "common/base/status_macros.h"
#include "server/store/random_id.h"
#include "server/tf/tf_cli.h"

namespace voxcast {
namespace {

using Clock = std::chrono::steady_clock;

double MsSince(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }

// The entry named `id` of a most-recently-used list, moved to its front; null when absent.
template <typename T>
std::shared_ptr<T> TakeFront(std::deque<std::shared_ptr<T>>& list, const std::string& id) {
  for (auto it = list.begin(); it != list.end(); ++it) {
    if ((*it)->id == id) {
      std::shared_ptr<T> found = *it;
      list.erase(it);
      list.push_front(found);
      return found;
    }
  }
  return nullptr;
}

// What a classification depends on (a repeat of it reuses the last one).
std::string ClassificationKey(const ClusterTfSpec& s) {
  // Every number at full precision (%.17g): two requests that differ only past the sixth
  // digit are different requests.
  std::string key = absl::StrFormat("%d/%.17g/%d/%.17g", s.clusters, s.bandwidth_lh_percent, s.three_step,
                                    s.bandwidth_xyz_mm);
  for (const ClusterEditSpec& e : s.edits) {
    absl::StrAppendFormat(&key, ";%d:%s", e.id, e.opacity ? absl::StrFormat("%.9g", *e.opacity) : "-");
    if (e.colour) absl::StrAppendFormat(&key, ",%.9g,%.9g,%.9g", (*e.colour)[0], (*e.colour)[1], (*e.colour)[2]);
  }
  return key;
}

}  // namespace

absl::StatusOr<DesignedTfResult> TfDesigns::Design(const DesignTfCall& call, const Study& frame) {
  const AutoTfOptions o = call.Options();
  const auto t0 = Clock::now();
  VOXCAST_ASSIGN_OR_RETURN(std::unique_ptr<AutoTf> tf, AutoTf::Design(frame, 0, o));
  DesignedTfResult out;
  out.design_ms = MsSince(t0);
  if (call.want_histogram) {
    VOXCAST_ASSIGN_OR_RETURN(out.histogram_png, LhHistogramPng(tf->histogram()));
  }
  tf->ReleaseVolumeFields();
  auto state = std::make_shared<DesignedTfState>();
  state->id = RandomHexId();
  state->study_id = call.study_id;
  state->frame = call.frame;
  state->dims = frame.dims();
  state->designed = o;
  out.tf_id = state->id;
  out.study_id = state->study_id;
  out.frame = call.frame;
  out.tf_json = tf->ToJson();
  out.clusters = static_cast<int>(tf->clusters().size());
  out.initial_clusters = tf->initial_clusters();
  out.boundary_voxels = static_cast<int64_t>(tf->field().voxel.size());
  state->tf = std::move(tf);
  std::lock_guard<std::mutex> lock(mu_);
  tfs_.push_front(std::move(state));
  while (tfs_.size() > static_cast<size_t>(std::max(1, keep_))) tfs_.pop_back();
  return out;
}

absl::StatusOr<std::shared_ptr<const VoxelClassification>> TfDesigns::Classification(const ClusterTfSpec& p,
                                                                                   const std::string& study_id,
                                                                                   int64_t frame) {
  std::shared_ptr<DesignedTfState> state;
  {
    std::lock_guard<std::mutex> lock(mu_);
    state = TakeFront(tfs_, p.tf_id);
  }
  if (!state) {
    return absl::NotFoundError(absl::StrCat("cluster_tf: transfer function '", p.tf_id, "' not found (the server keeps the ",
                                            keep_, " most recently used)"));
  }
  if (state->study_id != study_id) {
    return absl::InvalidArgumentError(absl::StrCat("cluster_tf: transfer function ", p.tf_id, " is of another study"));
  }
  if (state->frame != frame) {
    return absl::InvalidArgumentError(
        absl::StrCat("cluster_tf: transfer function ", p.tf_id, " was designed for frame ", state->frame));
  }
  const std::string key = ClassificationKey(p);
  std::lock_guard<std::mutex> lock(state->mu);
  if (state->cached && state->cached_key == key) return state->cached;  // the TF did not change
  const int n = p.clusters > 0 ? p.clusters : state->designed.clusters;
  // Bandwidths: as asked, else as designed; a change re-clusters (§4.2.3).
  const double bw = p.bandwidth_lh_percent != 0 ? p.bandwidth_lh_percent / 100 : state->designed.bandwidth_lh;
  const bool three = p.three_step || (p.bandwidth_xyz_mm == 0 && state->designed.three_step);
  const double bxyz = p.bandwidth_xyz_mm != 0 ? p.bandwidth_xyz_mm : state->designed.bandwidth_xyz_mm;
  const AutoTfOptions& now = state->tf->options();
  if (bw != now.bandwidth_lh || three != now.three_step || (three && bxyz != now.bandwidth_xyz_mm)) {
    VOXCAST_RETURN_IF_ERROR(state->tf->SetBandwidths(bw, three, bxyz));
  }
  VOXCAST_RETURN_IF_ERROR(state->tf->SetClusterCount(n));
  std::vector<TfCluster> clusters = state->tf->clusters();
  for (const ClusterEditSpec& e : p.edits) {
    if (e.id < 1 || e.id > static_cast<int>(clusters.size())) {
      return absl::InvalidArgumentError(absl::StrCat("cluster_tf.edits: no cluster ", e.id, " in a cut of ", clusters.size()));
    }
    TfCluster& c = clusters[e.id - 1];
    if (e.opacity) c.opacity = *e.opacity;
    if (e.colour) {
      for (int k = 0; k < 3; ++k) c.colour[k] = (*e.colour)[k];
    }
  }
  VOXCAST_ASSIGN_OR_RETURN(state->cached, MakeVoxelClassification(state->dims, state->tf->VoxelColours(clusters)));
  state->cached_key = key;
  return state->cached;
}

absl::StatusOr<VesselTreeResult> VesselTrees::Model(const ModelVesselsCall& call, const Study& frame) {
  VOXCAST_ASSIGN_OR_RETURN(const vessel::VesselModel model, vessel::ModelVessels(frame, 0, call.options));
  auto state = std::make_shared<VesselTreeState>();
  state->id = RandomHexId();
  state->study_id = call.study_id;
  state->frame = call.frame;
  state->tree = TreeFileOf(model);
  VOXCAST_ASSIGN_OR_RETURN(const flow::FlowNetwork network, FlowNetworkOf(state->tree));
  VesselTreeResult out;
  out.tree_id = state->id;
  out.study_id = state->study_id;
  out.frame = call.frame;
  out.tree_json = TreeJson(state->tree);
  out.branches = static_cast<int>(model.branches.size());
  out.region_voxels = model.region_voxels;
  out.skeleton_voxels = model.skeleton_voxels;
  out.model_ms = model.total_ms;
  out.volume_ml = network.TotalVolume() / 1000;
  out.segments = static_cast<int>(network.segments().size());
  std::lock_guard<std::mutex> lock(mu_);
  trees_.push_front(std::move(state));
  while (trees_.size() > static_cast<size_t>(std::max(1, keep_))) trees_.pop_back();
  return out;
}

absl::StatusOr<std::shared_ptr<VesselTreeState>> VesselTrees::Find(const FlowSpec& f, const std::string& study_id,
                                                                   int64_t frame) {
  std::shared_ptr<VesselTreeState> state;
  {
    std::lock_guard<std::mutex> lock(mu_);
    state = TakeFront(trees_, f.tree_id);
  }
  if (!state) {
    return absl::NotFoundError(absl::StrCat("flow: vessel tree '", f.tree_id, "' not found (the server keeps the ",
                                            keep_, " most recent)"));
  }
  if (state->study_id != study_id) {
    return absl::InvalidArgumentError(absl::StrCat("flow: vessel tree ", f.tree_id, " is of another study"));
  }
  if (state->frame != frame) {
    return absl::InvalidArgumentError(absl::StrCat("flow: vessel tree ", state->id, " was modelled on frame ", state->frame));
  }
  return state;
}

absl::StatusOr<std::shared_ptr<const FlowScene>> VesselTrees::Scene(VesselTreeState& tree, const FlowSpec& f) {
  const std::string key = absl::StrFormat("%.17g/%.17g/%d", f.q0_ml_per_s, f.v0_ml, f.steps);
  std::lock_guard<std::mutex> lock(tree.mu);
  if (tree.scene_key != key || !tree.scene) {
    VOXCAST_ASSIGN_OR_RETURN(FlowScene made, FlowScene::Create(tree.tree, f.q0_ml_per_s, f.v0_ml, f.steps));
    tree.scene = std::make_shared<const FlowScene>(std::move(made));
    tree.scene_key = key;
  }
  return tree.scene;
}

}  // namespace voxcast
