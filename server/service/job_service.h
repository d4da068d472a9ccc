// voxcast.v1.JobService (proto/voxcast/v1/job.proto): batch encodes of stored studies.
//
// SubmitEncode checks the codec and its parameters with the parsers `voxcast-server encode`
// uses (server/codec/esw_cli.h, keyblock_cli.h) before anything is queued. Worker threads
// take jobs in submission order: load the original, encode in memory with progress
// reporting, decode the result and measure it against the original (common/metrics), and
// store it as the study's encoding of that codec (StudyStore::AddEncoding).
//
// Jobs live in memory only: a restarted server has none (a job that was running stored
// nothing, so it can simply be submitted again). Finished jobs are kept, oldest dropped
// first beyond kMaxKeptJobs.
#ifndef VOXCAST_SERVER_SERVICE_JOB_SERVICE_H_
#define VOXCAST_SERVER_SERVICE_JOB_SERVICE_H_

#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include <grpcpp/grpcpp.h>

#include "absl/status/statusor.h"
#include "server/service/auth.h"
#include "server/store/study_store.h"
#include "voxcast/v1/job.grpc.pb.h"

namespace voxcast {


class JobServiceImpl final : public v1::JobService::Service {
 public:
  // Finished jobs kept for GetJob/WatchJob; beyond this the oldest finished ones go.
  static constexpr size_t kMaxKeptJobs = 10000;

  // Starts `workers` (at least 1) threads. `store` and `auth` (may be null: no access
  // control) must outlive the service. Access (server/service/auth.h): SubmitEncode and
  // CancelJob need a writer, GetJob and WatchJob a reader token covering the job's study.
  explicit JobServiceImpl(StudyStore& store, int workers = 1, const Authorizer* auth = nullptr);
  // Shutdown().
  ~JobServiceImpl() override;

  // Cancels every queued and running job (a running one stops at its encoder's next
  // progress report), joins the workers and ends open WatchJob streams. Later submissions
  // are UNAVAILABLE. Call it before grpc::Server::Shutdown(), so that watchers waiting for
  // a change do not hold the server's shutdown up. Idempotent.
  void Shutdown();

  // Jobs known now (queued, running and kept finished ones).
  size_t JobCount() const;
  // Their states now (metrics).
  std::vector<v1::Job> Snapshot() const;

  // INVALID_ARGUMENT (codec, unknown or malformed parameter, float32 study) and NOT_FOUND
  // (study) before anything is queued.
  grpc::Status SubmitEncode(grpc::ServerContext* context, const v1::SubmitEncodeRequest* request,
                            v1::Job* response) override;
  grpc::Status GetJob(grpc::ServerContext* context, const v1::GetJobRequest* request, v1::Job* response) override;
  // Writes the job now and after every change (progress at most ~20 times a second) until
  // it ends; CANCELLED when the client goes away, DEADLINE_EXCEEDED at the call's deadline.
  grpc::Status WatchJob(grpc::ServerContext* context, const v1::WatchJobRequest* request,
                        grpc::ServerWriter<v1::Job>* writer) override;
  // A queued job ends CANCELLED at once. A running one is asked to stop; the call waits (up
  // to kCancelWait or the call's deadline) for it to end and returns it as it is then: it
  // ends CANCELLED unless it was already storing its result. An ended job is returned as is.
  grpc::Status CancelJob(grpc::ServerContext* context, const v1::CancelJobRequest* request,
                         v1::Job* response) override;

  static constexpr std::chrono::milliseconds kCancelWait{5000};

 private:
  struct JobRecord;

  // The methods' bodies, once the call is authorized.
  grpc::Status DoSubmitEncode(const v1::SubmitEncodeRequest* request, v1::Job* response);
  grpc::Status DoWatchJob(grpc::ServerContext* context, const std::shared_ptr<JobRecord>& r,
                          grpc::ServerWriter<v1::Job>* writer);
  grpc::Status DoCancelJob(grpc::ServerContext* context, const std::shared_ptr<JobRecord>& r, v1::Job* response);

  void WorkerLoop();
  // Load, encode, measure, store; CancelledError when the job was cancelled.
  absl::StatusOr<StoredEncoding> Execute(JobRecord& job);
  // The encoder's progress as the job's fields (throttled; requires !mu_).
  void Publish(JobRecord& job, double fraction, uint64_t bytes_in, uint64_t bytes_out, bool has_error,
               double psnr_range_db, double max_abs_err);
  void Finish(JobRecord& job, const absl::StatusOr<StoredEncoding>& result);
  // Marks a change of `job` for watchers (requires mu_).
  void Changed(JobRecord& job);
  void PruneLocked();
  std::shared_ptr<JobRecord> FindLocked(const std::string& id) const;
  // The job `id` once the call may do `action` on its study (NOT_FOUND, PERMISSION_DENIED).
  absl::StatusOr<std::shared_ptr<JobRecord>> AuthorizedJob(RpcCall& call, const std::string& id, Action action);

  StudyStore& store_;
  const Authorizer* auth_;
  mutable std::mutex mu_;
  std::condition_variable work_cv_;     // queue_ or stopping_ changed
  std::condition_variable changed_cv_;  // some job changed
  std::map<std::string, std::shared_ptr<JobRecord>> jobs_;
  std::deque<std::string> order_;                   // job ids by submission
  std::deque<std::shared_ptr<JobRecord>> queue_;    // waiting, FIFO
  bool stopping_ = false;
  std::vector<std::thread> workers_;
};

}  // namespace voxcast

#endif  // VOXCAST_SERVER_SERVICE_JOB_SERVICE_H_
