// What the engine keeps between requests of one reader for chapters 4 and 5: designed
// transfer functions (a re-cut and edits of one re-classify the voxels, thesis §4.3.4-4.3.5)
// and modelled vessel trees (their flow scenes, §5.2, and the MIP the trails were last drawn
// over, §5.3). Each keeps its most recently used few; ids are random.
#ifndef VOXCAST_SERVER_ENGINE_ANALYSIS_H_
#define VOXCAST_SERVER_ENGINE_ANALYSIS_H_

#include <deque>
#include <memory>
#include <mutex>
#include <string>

#include "absl/status/statusor.h"
#include "common/tf/auto_tf.h"
#include "server/api/requests.h"
#include "server/api/results.h"
#include "server/render/render_types.h"
#include "server/vessel/vessel_cli.h"

namespace voxcast {

// An automatic transfer function designed for one frame of one encoding, with its last
// classification (the cut and edits it was made for).
struct DesignedTfState {
  std::string id, study_id;
  int64_t frame = 0;
  Dims dims;
  AutoTfOptions designed;  // the options it was designed with
  std::mutex mu;
  std::unique_ptr<AutoTf> tf;
  std::string cached_key;
  std::shared_ptr<const VoxelClassification> cached;
};

class TfDesigns {
 public:
  explicit TfDesigns(int keep) : keep_(keep) {}
  // Designs a transfer function for `frame` (a frame decoded whole, of `call`'s study).
  absl::StatusOr<DesignedTfResult> Design(const DesignTfCall& call, const Study& frame);
  // The per-voxel classification `spec` asks for, kept per designed TF while it repeats.
  absl::StatusOr<std::shared_ptr<const VoxelClassification>> Classification(const ClusterTfSpec& spec,
                                                                            const std::string& study_id, int64_t frame);

 private:
  const int keep_;
  std::mutex mu_;
  std::deque<std::shared_ptr<DesignedTfState>> tfs_;  // most recently used first
};

// A modelled vessel tree, its flow scenes and the MIP it was last drawn over.
struct VesselTreeState {
  std::string id, study_id;
  int64_t frame = 0;
  VesselTreeFile tree;
  std::mutex mu;
  std::string scene_key;  // q0, v0, steps of `scene`
  std::shared_ptr<const FlowScene> scene;
  std::string background_key;  // the view and backend of `background`
  std::shared_ptr<const RenderImage> background;
};

class VesselTrees {
 public:
  explicit VesselTrees(int keep) : keep_(keep) {}
  absl::StatusOr<VesselTreeResult> Model(const ModelVesselsCall& call, const Study& frame);
  // The tree `flow` names, checked against the study and frame.
  absl::StatusOr<std::shared_ptr<VesselTreeState>> Find(const FlowSpec& flow, const std::string& study_id,
                                                        int64_t frame);
  // The tree's flow scene for `flow`'s injection (made once per q0, v0, steps).
  static absl::StatusOr<std::shared_ptr<const FlowScene>> Scene(VesselTreeState& tree, const FlowSpec& flow);

 private:
  const int keep_;
  std::mutex mu_;
  std::deque<std::shared_ptr<VesselTreeState>> trees_;  // most recently used first
};

}  // namespace voxcast

#endif  // VOXCAST_SERVER_ENGINE_ANALYSIS_H_
