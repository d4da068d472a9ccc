#include "server/service/render_service.h"

#include <cmath>
#include <set>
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

grpc::Status RenderServiceImpl::Measure(grpc::ServerContext* context, const v1::MeasureRequest* request,
                                        v1::MeasureResult* response) {
  return Guarded(auth_, context, "voxcast.v1.RenderService/Measure", Action::kReadStudy, request->study_id(),
                 [&](RpcCall&) -> grpc::Status {
    absl::StatusOr<MeasureResult> result = [&]() -> absl::StatusOr<MeasureResult> {
      VOXCAST_ASSIGN_OR_RETURN(MeasureCall call, MeasureCallFromProto(*request));
      return engine_.Measure(call);
    }();
    if (!result.ok()) return ToGrpc(result.status());
    ToProto(*result, *response);
    return grpc::Status::OK;
  });
}

namespace {

// A session control: its main params, or its views (each id non-empty and unique), and the
// crosshair.
RenderSession::Control SessionControlFromProto(const v1::RenderControl& c) {
  RenderSession::Control out;
  out.id = c.control_id();
  out.moving = c.moving();
  out.accept_preview = c.accept_preview();
  out.frame = c.params().frame();
  out.call = RenderCallFromProto(c.params());
  if (c.crosshair_size() != 0) {
    // A bad crosshair answers the whole control with its error.
    if (c.crosshair_size() != 3) {
      out.call = absl::InvalidArgumentError("crosshair needs x, y, z (patient mm)");
      return out;
    }
    out.crosshair = std::array<double, 3>{c.crosshair(0), c.crosshair(1), c.crosshair(2)};
    for (double x : *out.crosshair) {
      if (!std::isfinite(x)) {
        out.call = absl::InvalidArgumentError("crosshair must be finite");
        out.crosshair.reset();
        return out;
      }
    }
  }
  if (c.views_size() == 0) return out;
  // The main params are a view too when they name a study.
  if (!c.params().study_id().empty()) {
    out.views.push_back(RenderSession::View{"", out.frame, out.call, c.params().SerializeAsString(), false});
  }
  std::set<std::string> ids;
  for (const v1::SessionView& v : c.views()) {
    RenderSession::View view{v.view_id(), v.params().frame(), RenderCallFromProto(v.params()),
                             v.params().SerializeAsString(), v.follow_crosshair()};
    if (v.view_id().empty()) view.call = absl::InvalidArgumentError("views: a view_id is needed");
    else if (!ids.insert(v.view_id()).second) {
      view.call = absl::InvalidArgumentError(absl::StrCat("views: view_id '", v.view_id(), "' given twice"));
    }
    out.views.push_back(std::move(view));
  }
  return out;
}

}  // namespace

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
    while (stream->Read(&c)) session.Offer(SessionControlFromProto(c));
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
        frame.set_view_id(a.view_id);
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
