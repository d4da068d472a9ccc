// voxcast.v1.RenderService (proto/voxcast/v1/render.proto): one-shot frames and streamed
// render sessions over the studies of a StudyStore.
//
// Rendering runs on render workers (by default one per core), each with its own backends (one
// GL context per worker thread: EGL, else OSMesa, else the CPU ray caster), fed by one
// RenderScheduler (render_scheduler.h): coarse frames of moving sessions first, then
// interactive frames, then large ones, in arrival order within each, so sessions share the
// workers fairly and any worker renders any study. A study's encoding is opened once
// ("volume"); its KeyImages (KeyBlock studies, thesis §2.2.2) live on one worker, where its
// KeyImage renders run. Compressed encodings are decoded on demand, brick by brick, through
// one byte-budgeted BrickCache (server/cache/brick_cache.h); bricks outside the crop box or
// transparent under the transfer function are neither decoded nor sampled. The budget
// counts what the workers' GL backends keep (textures) and the open originals' voxels too:
// decoded bricks are evicted for them, and past half the budget the backends let go.
//
// Sessions: a reader thread keeps only the newest control (older ones are counted as
// dropped); the session renders it, sends the frame, and repeats. While a control says the
// view is moving, frames come at half width and height as JPEG (quarter the pixels); the
// control that ends the motion gets the full frame in the requested format. In 4-D playback
// (frame t + 1 after t) the next frame's bricks are decoded ahead while the current one is
// sent.
#ifndef VOXCAST_SERVER_SERVICE_RENDER_SERVICE_H_
#define VOXCAST_SERVER_SERVICE_RENDER_SERVICE_H_

#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/statusor.h"
#include "server/cache/brick_cache.h"
#include "server/render/render_types.h"
#include "server/service/render_scheduler.h"
#include "server/store/study_store.h"
#include "voxcast/v1/render.grpc.pb.h"

namespace voxcast {

class Authorizer;
class RpcCall;

struct RenderServiceOptions {
  uint64_t cache_bytes = uint64_t{1} << 30;  // decoded bricks, all studies together
  std::string backend;                        // default backend: "" = EGL, else OSMesa, else CPU
  int workers = 0;                            // render workers (GL contexts); 0: the cores available
  int max_open_volumes = 8;                   // opened encodings kept (least recently used go)
  int max_designed_tfs = 4;                   // automatic transfer functions kept (LRU)
  int max_vessel_trees = 4;                   // modelled vessel trees kept (LRU)
  int64_t max_pixels = int64_t{4096} * 4096;  // largest frame (width x height) a request may ask for
};

class RenderServiceImpl final : public v1::RenderService::Service {
 public:
  // `store` and `auth` (may be null: no access control) must outlive the service. Render
  // needs a reader token covering the study; a session checks every control's study, and
  // answers a control it may not render with a frame carrying PERMISSION_DENIED, like any
  // other bad control (server/service/auth.h).
  explicit RenderServiceImpl(StudyStore& store, RenderServiceOptions options = {}, const Authorizer* auth = nullptr);
  ~RenderServiceImpl() override;

  grpc::Status Render(grpc::ServerContext* context, const v1::RenderParams* params, v1::RenderedFrame* frame) override;
  grpc::Status DesignTransferFunction(grpc::ServerContext* context, const v1::DesignTfRequest* request,
                                      v1::DesignedTf* response) override;
  grpc::Status Session(grpc::ServerContext* context,
                       grpc::ServerReaderWriter<v1::RenderedFrame, v1::RenderControl>* stream) override;
  grpc::Status ModelVessels(grpc::ServerContext* context, const v1::ModelVesselsRequest* request,
                            v1::VesselTree* response) override;

  BrickCacheStats cache_stats() const { return cache_.stats(); }
  int workers() const { return scheduler_->workers(); }

  // Forgets an opened study (after it was deleted or re-encoded).
  void Forget(const std::string& study_id);

  struct Volume;
  struct Worker;
  struct DesignedTfState;
  struct VesselTreeState;

 private:
  struct Frame {
    RenderImage image;
    std::string backend;
  };
  // Renders `params` (coarse: half size) and encodes the image into `out`.
  absl::Status RenderFrame(const v1::RenderParams& params, bool coarse, v1::RenderedFrame& out,
                           std::vector<uint8_t>* needed_next);
  absl::StatusOr<std::shared_ptr<Volume>> Open(const std::string& study_id, int codec);
  absl::Status Design(const v1::DesignTfRequest& request, v1::DesignedTf& out);
  absl::Status Model(const v1::ModelVesselsRequest& request, v1::VesselTree& out);
  // Frame `t` of an opened study, decoded whole (t checked by the caller).
  absl::StatusOr<Study> DecodeWholeFrame(Volume& vol, int64_t t);
  // The tree `params.flow` names (checked against the study and frame).
  absl::StatusOr<std::shared_ptr<VesselTreeState>> FlowTree(const v1::RenderParams& params);
  // The per-voxel classification `params.cluster_tf` asks for (a re-cut and edits of a
  // designed transfer function), kept per designed TF while its parameters repeat.
  absl::StatusOr<std::shared_ptr<const VoxelClassification>> ClusterClassification(const v1::RenderParams& params);
  grpc::Status DoSession(grpc::ServerContext* context,
                         grpc::ServerReaderWriter<v1::RenderedFrame, v1::RenderControl>* stream, RpcCall& call);

  StudyStore& store_;
  RenderServiceOptions options_;
  const Authorizer* auth_;
  BrickCache cache_;
  std::string instance_;  // "HOST/PID", in every frame
  std::vector<std::unique_ptr<Worker>> workers_;   // per worker of `scheduler_`
  std::unique_ptr<RenderScheduler> scheduler_;
  std::mutex volumes_mu_;
  std::deque<std::shared_ptr<Volume>> volumes_;  // most recently used first
  std::mutex tfs_mu_;
  std::deque<std::shared_ptr<DesignedTfState>> tfs_;  // most recently used first
  std::mutex trees_mu_;
  std::deque<std::shared_ptr<VesselTreeState>> trees_;  // most recently used first
};

}  // namespace voxcast

#endif  // VOXCAST_SERVER_SERVICE_RENDER_SERVICE_H_
