// Batch encodes of stored studies (thesis chs. 2 and 3), whatever front end submits them.
//
// A typed EncodeCall (server/api/requests.h) has its codec and parameters checked by the
// parsers `voxcast-server encode` uses before anything is queued. Worker threads take jobs
// in submission order: load the original, encode in memory with progress reporting, decode
// the result and measure it against the original (common/metrics), and store it as the
// study's encoding of that codec (StudyStore::AddEncoding).
//
// Jobs live in memory only: a restarted server has none (a job that was running stored
// nothing, so it can simply be submitted again). Finished jobs are kept, oldest dropped
// first beyond kMaxKeptJobs. A job's state is its v1::Job record, the form every front end
// reports.
#ifndef VOXCAST_SERVER_ENGINE_ENCODE_JOBS_H_
#define VOXCAST_SERVER_ENGINE_ENCODE_JOBS_H_

#include <atomic>
#include <chrono>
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
#include "server/api/requests.h"
#include "server/api/results.h"
#include "server/store/study_store.h"
#include "voxcast/v1/job.pb.h"

namespace voxcast {

bool IsFinalJobState(v1::JobState s);

class EncodeJobs {
 public:
  // Finished jobs kept; beyond this the oldest finished ones go.
  static constexpr size_t kMaxKeptJobs = 10000;
  static constexpr std::chrono::milliseconds kCancelWait{5000};

  // Starts `workers` (at least 1) threads; `store` must outlive the jobs.
  EncodeJobs(StudyStore& store, int workers);
  // Shutdown().
  ~EncodeJobs();

  // Cancels every queued and running job (a running one stops at its encoder's next
  // progress report), joins the workers and ends open watches. Later submissions are
  // UNAVAILABLE. Idempotent.
  void Shutdown();

  // Queues the job. NOT_FOUND (study) and INVALID_ARGUMENT (a float32 study).
  absl::StatusOr<v1::Job> Submit(EncodeCall call);
  // The study a job encodes (for access control); NOT_FOUND for an unknown job.
  absl::StatusOr<std::string> StudyOf(const std::string& id) const;
  absl::StatusOr<v1::Job> Get(const std::string& id) const;
  // Calls `write` with the job now and after every change (progress at most ~20 times a
  // second) until it ends; CANCELLED when `cancelled()` or `write` returns false,
  // DEADLINE_EXCEEDED at `deadline`, UNAVAILABLE at shutdown.
  absl::Status Watch(const std::string& id, std::chrono::system_clock::time_point deadline,
                     const std::function<bool()>& cancelled, const std::function<bool(const v1::Job&)>& write);
  // A queued job ends CANCELLED at once. A running one is asked to stop; the call waits (up
  // to kCancelWait or `deadline`) for it to end and returns it as it is then: it ends
  // CANCELLED unless it was already storing its result. An ended job is returned as is.
  absl::StatusOr<v1::Job> Cancel(const std::string& id, std::chrono::system_clock::time_point deadline,
                                 const std::function<bool()>& cancelled);

  // Jobs known now (queued, running and kept finished ones), and their states (metrics).
  size_t JobCount() const;
  std::vector<v1::Job> Snapshot() const;

 private:
  struct JobRecord;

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

  StudyStore& store_;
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

#endif  // VOXCAST_SERVER_ENGINE_ENCODE_JOBS_H_
