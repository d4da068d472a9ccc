// voxcast.v1.RenderService (proto/voxcast/v1/render.proto): one-shot frames and streamed
// render sessions over the studies of a StudyStore. A thin adaptor: it authorizes each call,
// converts the proto to its typed request (server/api/requests.h), calls the RenderEngine
// (server/engine/render_engine.h, where rendering, caching and the sessions' state live) and
// converts the result back.
#ifndef VOXCAST_SERVER_SERVICE_RENDER_SERVICE_H_
#define VOXCAST_SERVER_SERVICE_RENDER_SERVICE_H_

#include <string>

#include "server/engine/render_engine.h"
#include "voxcast/v1/render.grpc.pb.h"

namespace voxcast {

class Authorizer;
class RpcCall;

using RenderServiceOptions = RenderEngineOptions;

class RenderServiceImpl final : public v1::RenderService::Service {
 public:
  // `store` and `auth` (may be null: no access control) must outlive the service. Render
  // needs a reader token covering the study; a session checks every control's study, and
  // answers a control it may not render with a frame carrying PERMISSION_DENIED, like any
  // other bad control (server/service/auth.h).
  explicit RenderServiceImpl(StudyStore& store, RenderServiceOptions options = {}, const Authorizer* auth = nullptr);

  grpc::Status Render(grpc::ServerContext* context, const v1::RenderParams* params, v1::RenderedFrame* frame) override;
  grpc::Status DesignTransferFunction(grpc::ServerContext* context, const v1::DesignTfRequest* request,
                                      v1::DesignedTf* response) override;
  grpc::Status Session(grpc::ServerContext* context,
                       grpc::ServerReaderWriter<v1::RenderedFrame, v1::RenderControl>* stream) override;
  grpc::Status Measure(grpc::ServerContext* context, const v1::MeasureRequest* request,
                       v1::MeasureResult* response) override;
  grpc::Status ModelVessels(grpc::ServerContext* context, const v1::ModelVesselsRequest* request,
                            v1::VesselTree* response) override;

  RenderEngine& engine() { return engine_; }
  BrickCacheStats cache_stats() const { return engine_.cache_stats(); }
  int workers() const { return engine_.workers(); }
  // Forgets an opened study (after it was deleted or re-encoded).
  void Forget(const std::string& study_id) { engine_.Forget(study_id); }

 private:
  grpc::Status DoSession(grpc::ServerContext* context,
                         grpc::ServerReaderWriter<v1::RenderedFrame, v1::RenderControl>* stream, RpcCall& call);

  RenderEngine engine_;
  const Authorizer* auth_;
};

}  // namespace voxcast

#endif  // VOXCAST_SERVER_SERVICE_RENDER_SERVICE_H_
