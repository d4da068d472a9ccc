#include "server/service/job_service.h"

#include "common/base/status_macros.h"
#include "server/api/requests.h"
#include "server/service/grpc_status.h"

namespace voxcast {

JobServiceImpl::JobServiceImpl(StudyStore& store, int workers, const Authorizer* auth)
    : auth_(auth), jobs_(store, workers) {}

absl::Status JobServiceImpl::AuthorizeJob(RpcCall& call, const std::string& id, Action action) {
  call.set_job_id(id);
  VOXCAST_ASSIGN_OR_RETURN(const std::string study_id, jobs_.StudyOf(id));
  return call.Authorize(action, study_id);
}

grpc::Status JobServiceImpl::SubmitEncode(grpc::ServerContext* context, const v1::SubmitEncodeRequest* request,
                                          v1::Job* response) {
  return Guarded(auth_, context, "voxcast.v1.JobService/SubmitEncode", Action::kWriteStudy, request->study_id(),
                 [&](RpcCall& call) -> grpc::Status {
    absl::StatusOr<v1::Job> job = [&]() -> absl::StatusOr<v1::Job> {
      VOXCAST_ASSIGN_OR_RETURN(EncodeCall c, EncodeCallFromProto(*request));
      return jobs_.Submit(std::move(c));
    }();
    if (!job.ok()) return ToGrpc(job.status());
    *response = *std::move(job);
    call.set_job_id(response->job_id());
    return grpc::Status::OK;
  });
}

grpc::Status JobServiceImpl::GetJob(grpc::ServerContext* context, const v1::GetJobRequest* request,
                                    v1::Job* response) {
  // The token's role is checked first, its study once the job is found.
  return Guarded(auth_, context, "voxcast.v1.JobService/GetJob", Action::kReadStudy, std::nullopt,
                 [&](RpcCall& call) -> grpc::Status {
    if (absl::Status s = AuthorizeJob(call, request->job_id(), Action::kReadStudy); !s.ok()) return ToGrpc(s);
    absl::StatusOr<v1::Job> job = jobs_.Get(request->job_id());
    if (!job.ok()) return ToGrpc(job.status());
    *response = *std::move(job);
    return grpc::Status::OK;
  });
}

grpc::Status JobServiceImpl::WatchJob(grpc::ServerContext* context, const v1::WatchJobRequest* request,
                                      grpc::ServerWriter<v1::Job>* writer) {
  return Guarded(auth_, context, "voxcast.v1.JobService/WatchJob", Action::kReadStudy, std::nullopt,
                 [&](RpcCall& call) -> grpc::Status {
    if (absl::Status s = AuthorizeJob(call, request->job_id(), Action::kReadStudy); !s.ok()) return ToGrpc(s);
    return ToGrpc(jobs_.Watch(
        request->job_id(), context->deadline(), [&] { return context->IsCancelled(); },
        [&](const v1::Job& j) { return writer->Write(j); }));
  });
}

grpc::Status JobServiceImpl::CancelJob(grpc::ServerContext* context, const v1::CancelJobRequest* request,
                                       v1::Job* response) {
  return Guarded(auth_, context, "voxcast.v1.JobService/CancelJob", Action::kWriteStudy, std::nullopt,
                 [&](RpcCall& call) -> grpc::Status {
    if (absl::Status s = AuthorizeJob(call, request->job_id(), Action::kWriteStudy); !s.ok()) return ToGrpc(s);
    absl::StatusOr<v1::Job> job = jobs_.Cancel(request->job_id(), context->deadline(), [&] { return context->IsCancelled(); });
    if (!job.ok()) return ToGrpc(job.status());
    *response = *std::move(job);
    return grpc::Status::OK;
  });
}

}  // namespace voxcast
