#include "server/engine/encode_jobs.h"

#include <algorithm>
#include <cmath>
#include <utility>

#include "absl/strings/str_cat.h"
#include "common/base/heap.h"
#include "common/base/status_macros.h"
#include "common/codec/esw/decoder.h"
#include "common/codec/keyblock/decoder.h"
#include "common/metrics/metrics.h"
#include "server/cache/brick_ranges.h"
#include "server/store/random_id.h"

namespace voxcast {

namespace {

using SteadyClock = std::chrono::steady_clock;

// Progress messages at most this often (the last one of a job, its final state, always goes).
constexpr auto kPublishInterval = std::chrono::milliseconds(50);
// Watchers and cancellers look at their call's state this often while nothing changes.
constexpr auto kPollInterval = std::chrono::milliseconds(100);
// Share of `percent` the encoder's own progress covers; decoding, measuring and storing the
// result take the rest.
constexpr double kEncodeShare = 95.0;

int64_t NowUnixMs() {
  return std::chrono::duration_cast<std::chrono::milliseconds>(std::chrono::system_clock::now().time_since_epoch())
      .count();
}

// PSNR as the proto carries it: 0 for "no error" (lossless, or nothing coded yet), since
// +infinity does not survive every client (JSON).
double FinitePsnr(double db) { return std::isfinite(db) ? db : 0.0; }

}  // namespace

bool IsFinalJobState(v1::JobState s) {
  return s == v1::JOB_SUCCEEDED || s == v1::JOB_FAILED || s == v1::JOB_CANCELLED;
}

struct EncodeJobs::JobRecord {
  // Fixed at submission (read by the worker without mu_).
  std::string id;
  EncodeCall call;

  // Guarded by mu_.
  v1::Job job;
  uint64_t version = 0;     // bumped at every change of `job`
  bool committing = false;  // storing the result: too late to cancel
  uint64_t source_bytes = 0;  // voxel bytes of the original, once loaded
  SteadyClock::time_point last_publish{};

  std::atomic<bool> cancel{false};  // read by the encoder's progress callback
};

EncodeJobs::EncodeJobs(StudyStore& store, int workers) : store_(store) {
  for (int i = 0; i < std::max(1, workers); ++i) workers_.emplace_back([this] { WorkerLoop(); });
}

EncodeJobs::~EncodeJobs() { Shutdown(); }

void EncodeJobs::Shutdown() {
  std::vector<std::thread> workers;
  {
    std::lock_guard<std::mutex> lock(mu_);
    stopping_ = true;
    for (const auto& r : queue_) {
      if (r->job.state() != v1::JOB_QUEUED) continue;
      r->job.set_state(v1::JOB_CANCELLED);
      r->job.set_error("the server shut down before the job started");
      r->job.set_finished_unix_ms(NowUnixMs());
      Changed(*r);
    }
    queue_.clear();
    for (const auto& [id, r] : jobs_) {
      if (r->job.state() == v1::JOB_RUNNING) r->cancel = true;
    }
    workers.swap(workers_);
  }
  work_cv_.notify_all();
  changed_cv_.notify_all();
  for (std::thread& t : workers) t.join();
  changed_cv_.notify_all();
}

size_t EncodeJobs::JobCount() const {
  std::lock_guard<std::mutex> lock(mu_);
  return jobs_.size();
}

std::vector<v1::Job> EncodeJobs::Snapshot() const {
  std::lock_guard<std::mutex> lock(mu_);
  std::vector<v1::Job> out;
  out.reserve(jobs_.size());
  for (const auto& [id, r] : jobs_) out.push_back(r->job);
  return out;
}

void EncodeJobs::Changed(JobRecord& job) {
  ++job.version;
  changed_cv_.notify_all();
}

std::shared_ptr<EncodeJobs::JobRecord> EncodeJobs::FindLocked(const std::string& id) const {
  auto it = jobs_.find(id);
  return it == jobs_.end() ? nullptr : it->second;
}

void EncodeJobs::PruneLocked() {
  for (auto it = order_.begin(); jobs_.size() > kMaxKeptJobs && it != order_.end();) {
    auto j = jobs_.find(*it);
    if (j == jobs_.end()) {
      it = order_.erase(it);
    } else if (IsFinalJobState(j->second->job.state())) {
      jobs_.erase(j);  // a watcher still holding it keeps its copy alive
      it = order_.erase(it);
    } else {
      ++it;
    }
  }
}

absl::StatusOr<v1::Job> EncodeJobs::Submit(EncodeCall call) {
  absl::StatusOr<StoredStudy> study = store_.Get(call.study_id);
  if (!study.ok()) return study.status();
  if (study->type == VoxelType::kF32) {
    return absl::InvalidArgumentError(absl::StrCat("study ", call.study_id, " holds float32 voxels; ",
                                                   call.codec == EncodingChoice::kEsw ? "ESW" : "KeyBlock",
                                                   " codes 8- to 16-bit integers"));
  }
  auto r = std::make_shared<JobRecord>();
  r->call = std::move(call);
  r->job.set_study_id(r->call.study_id);
  r->job.set_codec(ToProto(r->call.codec));
  for (const auto& [k, v] : r->call.params) (*r->job.mutable_params())[k] = v;
  r->job.set_state(v1::JOB_QUEUED);
  r->job.set_submitted_unix_ms(NowUnixMs());
  v1::Job submitted;
  {
    std::lock_guard<std::mutex> lock(mu_);
    if (stopping_) return absl::UnavailableError("SubmitEncode: the server is shutting down");
    do {
      r->id = RandomHexId();
    } while (jobs_.count(r->id));
    r->job.set_job_id(r->id);
    jobs_[r->id] = r;
    order_.push_back(r->id);
    queue_.push_back(r);
    PruneLocked();
    submitted = r->job;
  }
  work_cv_.notify_one();
  return submitted;
}

absl::StatusOr<std::string> EncodeJobs::StudyOf(const std::string& id) const {
  std::lock_guard<std::mutex> lock(mu_);
  std::shared_ptr<JobRecord> r = FindLocked(id);
  if (!r) return absl::NotFoundError(absl::StrCat("job '", id, "' not found"));
  return r->call.study_id;
}

absl::StatusOr<v1::Job> EncodeJobs::Get(const std::string& id) const {
  std::lock_guard<std::mutex> lock(mu_);
  std::shared_ptr<JobRecord> r = FindLocked(id);
  if (!r) return absl::NotFoundError(absl::StrCat("job '", id, "' not found"));
  return r->job;
}

void EncodeJobs::WorkerLoop() {
  for (;;) {
    std::shared_ptr<JobRecord> r;
    {
      std::unique_lock<std::mutex> lock(mu_);
      work_cv_.wait(lock, [&] { return stopping_ || !queue_.empty(); });
      if (stopping_) return;
      r = std::move(queue_.front());
      queue_.pop_front();
      if (r->job.state() != v1::JOB_QUEUED) continue;  // cancelled while it waited
      r->job.set_state(v1::JOB_RUNNING);
      Changed(*r);
    }
    Finish(*r, Execute(*r));
    ReturnFreedMemory();  // the study, its encoding and its decode are gone
  }
}

void EncodeJobs::Publish(JobRecord& r, double fraction, uint64_t bytes_in, uint64_t bytes_out, bool has_error,
                             double psnr_range_db, double max_abs_err) {
  const auto now = SteadyClock::now();
  std::lock_guard<std::mutex> lock(mu_);
  if (now - r.last_publish < kPublishInterval) return;
  r.last_publish = now;
  r.job.set_percent(std::max(r.job.percent(), std::clamp(fraction, 0.0, 1.0) * kEncodeShare));
  r.job.set_bytes_in(bytes_in);
  r.job.set_bytes_out(bytes_out);
  if (has_error) {
    r.job.set_psnr_range_db(FinitePsnr(psnr_range_db));
    r.job.set_max_abs_err(max_abs_err);
  }
  Changed(r);
}

absl::StatusOr<StoredEncoding> EncodeJobs::Execute(JobRecord& r) {
  auto cancelled = [&](absl::string_view where) {
    return absl::CancelledError(absl::StrCat("job ", r.id, " cancelled ", where));
  };
  auto encode_error = [&](const absl::Status& s, const char* codec) {
    return absl::Status(s.code(), absl::StrCat("study ", r.call.study_id, ": ", codec, " encode: ", s.message()));
  };
  VOXCAST_ASSIGN_OR_RETURN(Study original, store_.LoadOriginal(r.call.study_id));
  if (r.cancel) return cancelled("before encoding");

  std::string bytes;
  absl::StatusOr<Study> decoded;
  StoredEncoding e;
  e.params = r.call.params;
  if (r.call.codec == EncodingChoice::kEsw) {
    e.codec = StoredCodec::kEsw;
    esw::EswOptions o = r.call.esw;
    o.progress = [&](const esw::EncodeProgress& p) {
      Publish(r, p.fraction, p.bytes_in, p.bytes_out, true, p.psnr_range_db, p.max_abs_err);
      return !r.cancel.load();
    };
    absl::Status s = esw::EncodeEsw(original, o, bytes).status();
    if (!s.ok()) return encode_error(s, "ESW");
    if (r.cancel) return cancelled("after encoding");
    VOXCAST_ASSIGN_OR_RETURN(auto reader, esw::EswReader::Open(esw::MemorySource(bytes, r.call.study_id + ".esw")));
    decoded = reader->DecodeAll();
  } else {
    e.codec = StoredCodec::kKeyBlock;
    keyblock::KeyBlockOptions o = r.call.keyblock;
    o.progress = [&](const keyblock::EncodeProgress& p) {
      Publish(r, p.fraction, p.bytes_in, p.bytes_out, false, 0, 0);
      return !r.cancel.load();
    };
    absl::Status s = keyblock::EncodeKeyBlock(original, o, bytes).status();
    if (!s.ok()) return encode_error(s, "KeyBlock");
    if (r.cancel) return cancelled("after encoding");
    VOXCAST_ASSIGN_OR_RETURN(auto reader,
                             keyblock::KeyBlockReader::Open(esw::MemorySource(bytes, r.call.study_id + ".kbk")));
    decoded = reader->DecodeAll();
  }
  if (!decoded.ok()) {
    return absl::InternalError(absl::StrCat("study ", r.call.study_id, ": the new encoding does not decode: ",
                                            decoded.status().message()));
  }
  VOXCAST_ASSIGN_OR_RETURN(StudyError err, CompareStudies(original, *decoded));
  e.compression_ratio = static_cast<double>(original.TotalBytes()) / static_cast<double>(bytes.size());
  e.psnr_range_db = FinitePsnr(err.total.psnr_range_db);
  e.max_abs_err = err.total.max_abs_err;
  {
    std::lock_guard<std::mutex> lock(mu_);
    if (r.cancel) return cancelled("before storing");
    r.committing = true;
    r.source_bytes = original.TotalBytes();
  }
  VOXCAST_ASSIGN_OR_RETURN(StoredEncoding stored, store_.AddEncoding(r.call.study_id, std::move(e), bytes));
  // The brick range table of the new file, from the voxels decoded above, so its first render
  // decodes only the bricks it needs. Derived data: a failure here only costs that render a
  // full decode of each frame it shows.
  if (auto study = store_.Get(r.call.study_id); study.ok()) {
    (void)WriteBrickRanges(*decoded, store_.objects(), BrickRangesKey(study->id, stored));
  }
  return stored;
}

void EncodeJobs::Finish(JobRecord& r, const absl::StatusOr<StoredEncoding>& result) {
  std::lock_guard<std::mutex> lock(mu_);
  v1::Job& j = r.job;
  if (result.ok()) {
    j.set_state(v1::JOB_SUCCEEDED);
    j.set_percent(100);
    j.set_bytes_in(r.source_bytes);
    j.set_bytes_out(result->bytes);
    j.set_psnr_range_db(result->psnr_range_db);
    j.set_max_abs_err(result->max_abs_err);
    ToProto(*result, j.mutable_result());
  } else if (result.status().code() == absl::StatusCode::kCancelled && r.cancel) {
    j.set_state(v1::JOB_CANCELLED);
  } else {
    j.set_state(v1::JOB_FAILED);
    j.set_error(std::string(result.status().message()));
  }
  j.set_finished_unix_ms(NowUnixMs());
  Changed(r);
}

absl::Status EncodeJobs::Watch(const std::string& id, std::chrono::system_clock::time_point deadline,
                               const std::function<bool()>& cancelled, const std::function<bool(const v1::Job&)>& write) {
  std::shared_ptr<JobRecord> r;
  {
    std::lock_guard<std::mutex> lock(mu_);
    r = FindLocked(id);
  }
  if (!r) return absl::NotFoundError(absl::StrCat("job '", id, "' not found"));
  uint64_t sent = 0;
  for (bool first = true;; first = false) {
    v1::Job snapshot;
    {
      std::unique_lock<std::mutex> lock(mu_);
      while (!first && r->version == sent) {
        if (cancelled()) return absl::CancelledError("WatchJob: the call was cancelled");
        const auto now = std::chrono::system_clock::now();
        if (now >= deadline) {
          return absl::DeadlineExceededError(absl::StrCat("WatchJob: deadline reached before job ", r->id, " ended"));
        }
        if (stopping_ && !IsFinalJobState(r->job.state())) {
          return absl::UnavailableError("WatchJob: the server is shutting down");
        }
        changed_cv_.wait_for(lock, std::min<std::chrono::system_clock::duration>(kPollInterval, deadline - now));
      }
      snapshot = r->job;
      sent = r->version;
    }
    if (!write(snapshot)) return absl::CancelledError("WatchJob: the client went away");
    if (IsFinalJobState(snapshot.state())) return absl::OkStatus();
  }
}

absl::StatusOr<v1::Job> EncodeJobs::Cancel(const std::string& id, std::chrono::system_clock::time_point deadline,
                                           const std::function<bool()>& cancelled) {
  std::shared_ptr<JobRecord> r;
  {
    std::lock_guard<std::mutex> lock(mu_);
    r = FindLocked(id);
  }
  if (!r) return absl::NotFoundError(absl::StrCat("job '", id, "' not found"));
  std::unique_lock<std::mutex> lock(mu_);
  if (r->job.state() == v1::JOB_QUEUED) {
    r->job.set_state(v1::JOB_CANCELLED);
    r->job.set_finished_unix_ms(NowUnixMs());
    queue_.erase(std::remove(queue_.begin(), queue_.end(), r), queue_.end());
    Changed(*r);
  } else if (r->job.state() == v1::JOB_RUNNING && !r->committing) {
    r->cancel = true;
    const auto until = std::min<std::chrono::system_clock::time_point>(deadline, std::chrono::system_clock::now() + kCancelWait);
    while (!IsFinalJobState(r->job.state()) && !cancelled() && std::chrono::system_clock::now() < until) {
      changed_cv_.wait_for(lock, kPollInterval);
    }
  }
  return r->job;
}

}  // namespace voxcast
