#include "server/service/render_service.h"

#include <thread>

#include "common/base/status_macros.h"
#include "server/api/requests.h"
#include "server/api/results.h"
#include "server/engine/render_session.h"
#include "server/service/auth.h"
#include "server/service/grpc_status.h"

namespace voxcast {

RenderServiceImpl::RenderServiceImpl(StudyStore& store, RenderServiceOptions options, const Authorizer* auth)
    : engine_(store, std::move(options)), auth_(auth) {}

grpc::Status RenderServiceImpl::Render(grpc::ServerContext* context, const v1::RenderParams* params,
                                       v1::RenderedFrame* frame) {
  return Guarded(auth_, context, "voxcast.v1.RenderService/Render", Action::kReadStudy, params->study_id(),
                 [&](RpcCall&) -> grpc::Status {
    if (context->IsCancelled()) return grpc::Status(grpc::StatusCode::CANCELLED, "cancelled");
    absl::StatusOr<FrameResult> result = [&]() -> absl::StatusOr<FrameResult> {
      VOXCAST_ASSIGN_OR_RETURN(RenderCall call, RenderCallFromProto(*params));
      return engine_.Render(std::move(call), /*coarse=*/false, /*prefetch_next=*/false);
    }();
    if (!result.ok()) return ToGrpc(result.status());
    frame->set_frame_id(1);
    ToProto(*std::move(result), *frame);
    return grpc::Status::OK;
  });
}

grpc::Status RenderServiceImpl::DesignTransferFunction(grpc::ServerContext* context, const v1::DesignTfRequest* request,
                                                       v1::DesignedTf* response) {
  return Guarded(auth_, context, "voxcast.v1.RenderService/DesignTransferFunction", Action::kReadStudy,
                 request->study_id(), [&](RpcCall&) -> grpc::Status {
    absl::StatusOr<DesignedTfResult> result = [&]() -> absl::StatusOr<DesignedTfResult> {
      VOXCAST_ASSIGN_OR_RETURN(DesignTfCall call, DesignTfCallFromProto(*request));
      return engine_.DesignTf(call);
    }();
    if (!result.ok()) return ToGrpc(result.status());
    ToProto(*std::move(result), *response);
    return grpc::Status::OK;
  });
}

grpc::Status RenderServiceImpl::ModelVessels(grpc::ServerContext* context, const v1::ModelVesselsRequest* request,
                                             v1::VesselTree* response) {
  return Guarded(auth_, context, "voxcast.v1.RenderService/ModelVessels", Action::kReadStudy, request->study_id(),
                 [&](RpcCall&) -> grpc::Status {
    absl::StatusOr<VesselTreeResult> result = [&]() -> absl::StatusOr<VesselTreeResult> {
      VOXCAST_ASSIGN_OR_RETURN(ModelVesselsCall call, ModelVesselsCallFromProto(*request));
      return engine_.ModelVessels(call);
    }();
    if (!result.ok()) return ToGrpc(result.status());
    ToProto(*std::move(result), *response);
    return grpc::Status::OK;
  });
}

grpc::Status RenderServiceImpl::Session(grpc::ServerContext* context,
                                        grpc::ServerReaderWriter<v1::RenderedFrame, v1::RenderControl>* stream) {
  // The token is checked before any control is read; each control's study when it comes.
  return Guarded(auth_, context, "voxcast.v1.RenderService/Session", Action::kReadStudy, std::nullopt,
                 [&](RpcCall& call) { return DoSession(context, stream, call); });
}

grpc::Status RenderServiceImpl::DoSession(grpc::ServerContext* context,
                                          grpc::ServerReaderWriter<v1::RenderedFrame, v1::RenderControl>* stream,
                                          RpcCall& call) {
  RenderSession session(engine_);
  std::thread reader([&] {
    v1::RenderControl c;
    while (stream->Read(&c)) {
      session.Offer(RenderSession::Control{c.control_id(), c.moving(), c.accept_preview(), c.params().frame(),
                                           RenderCallFromProto(c.params())});
    }
    session.Close();
  });
  const bool cancelled = session.Run(
      [&](const std::string& study_id) { return call.Authorize(Action::kReadStudy, study_id); },
      [&](RenderSession::Answer& a) {
        v1::RenderedFrame frame;
        if (a.result.ok()) {
          ToProto(*std::move(a.result), frame);
        } else {
          // A bad control (a typo in a transfer function, a frame past the end) must not end
          // an interactive session: the viewer shows the error and sends the next control.
          frame.set_frame(a.frame);
          frame.set_error_code(static_cast<int32_t>(a.result.status().code()));
          frame.set_error(std::string(a.result.status().message()));
        }
        frame.set_frame_id(a.frame_id);
        frame.set_control_id(a.control_id);
        frame.set_queue_ms(a.queue_ms);
        frame.set_dropped_controls(a.dropped);
        return stream->Write(frame);
      },
      [&] { return context->IsCancelled(); });
  // The reader ends when the client half-closes or the call ends (a cancelled call, or a
  // client that stopped reading: then cancel it so the reader's Read returns).
  if (!session.closed()) context->TryCancel();
  reader.join();
  call.set_frames(session.frames_rendered());
  return cancelled ? grpc::Status(grpc::StatusCode::CANCELLED, "session cancelled") : grpc::Status::OK;
}

}  // namespace voxcast
