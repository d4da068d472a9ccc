// voxcast.v1.JobService (proto/voxcast/v1/job.proto): batch encodes of stored studies. A thin
// adaptor over the engine's EncodeJobs (server/engine/encode_jobs.h): it authorizes each
// call, converts the request to its typed EncodeCall (server/api/requests.h) and reports the
// jobs' records.
#ifndef VOXCAST_SERVER_SERVICE_JOB_SERVICE_H_
#define VOXCAST_SERVER_SERVICE_JOB_SERVICE_H_

#include <chrono>
#include <vector>

#include <grpcpp/grpcpp.h>

#include "server/engine/encode_jobs.h"
#include "server/service/auth.h"
#include "server/store/study_store.h"
#include "voxcast/v1/job.grpc.pb.h"

namespace voxcast {

class JobServiceImpl final : public v1::JobService::Service {
 public:
  static constexpr size_t kMaxKeptJobs = EncodeJobs::kMaxKeptJobs;
  static constexpr std::chrono::milliseconds kCancelWait = EncodeJobs::kCancelWait;

  // Starts `workers` (at least 1) threads. `store` and `auth` (may be null: no access
  // control) must outlive the service. Access (server/service/auth.h): SubmitEncode and
  // CancelJob need a writer, GetJob and WatchJob a reader token covering the job's study.
  explicit JobServiceImpl(StudyStore& store, int workers = 1, const Authorizer* auth = nullptr);

  // EncodeJobs::Shutdown. Call it before grpc::Server::Shutdown(), so that watchers waiting
  // for a change do not hold the server's shutdown up.
  void Shutdown() { jobs_.Shutdown(); }
  size_t JobCount() const { return jobs_.JobCount(); }
  std::vector<v1::Job> Snapshot() const { return jobs_.Snapshot(); }

  // INVALID_ARGUMENT (codec, unknown or malformed parameter, float32 study) and NOT_FOUND
  // (study) before anything is queued.
  grpc::Status SubmitEncode(grpc::ServerContext* context, const v1::SubmitEncodeRequest* request,
                            v1::Job* response) override;
  grpc::Status GetJob(grpc::ServerContext* context, const v1::GetJobRequest* request, v1::Job* response) override;
  // EncodeJobs::Watch: CANCELLED when the client goes away, DEADLINE_EXCEEDED at the call's deadline.
  grpc::Status WatchJob(grpc::ServerContext* context, const v1::WatchJobRequest* request,
                        grpc::ServerWriter<v1::Job>* writer) override;
  // EncodeJobs::Cancel, waiting at most until the call's deadline.
  grpc::Status CancelJob(grpc::ServerContext* context, const v1::CancelJobRequest* request,
                         v1::Job* response) override;

 private:
  // The job `id` once the call may do `action` on its study (NOT_FOUND, PERMISSION_DENIED).
  absl::Status AuthorizeJob(RpcCall& call, const std::string& id, Action action);

  const Authorizer* auth_;
  EncodeJobs jobs_;
};

}  // namespace voxcast

#endif  // VOXCAST_SERVER_SERVICE_JOB_SERVICE_H_
