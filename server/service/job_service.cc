#include "server/service/job_service.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <set>
#include <utility>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "common/base/cli_args.h"
#include "common/base/heap.h"
#include "common/base/status_macros.h"
#include "common/codec/container/byte_source.h"
#include "common/codec/esw/decoder.h"
#include "common/codec/esw/encoder.h"
#include "common/codec/keyblock/decoder.h"
#include "common/codec/keyblock/encoder.h"
#include "common/metrics/metrics.h"
#include "server/cache/brick_ranges.h"
#include "server/codec/esw_cli.h"
#include "server/codec/keyblock_cli.h"
#include "server/service/auth.h"
#include "server/service/grpc_status.h"
#include "server/service/study_service.h"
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

bool IsFinal(v1::JobState s) {
  return s == v1::JOB_SUCCEEDED || s == v1::JOB_FAILED || s == v1::JOB_CANCELLED;
}

// PSNR as the proto carries it: 0 for "no error" (lossless, or nothing coded yet), since
// +infinity does not survive every client (JSON).
double FinitePsnr(double db) { return std::isfinite(db) ? db : 0.0; }

// The params map as the command line `voxcast-server encode --codec CODEC` would have
// parsed it: names without dashes, switches with the value "". Unknown names are refused
// here; the values are checked by the codec's own parser.
absl::StatusOr<CliArgs> ParamsAsCliArgs(const google::protobuf::Map<std::string, std::string>& params,
                                        const std::set<std::string>& valued, const std::set<std::string>& flags,
                                        const char* codec) {
  CliArgs args;
  for (const auto& [k, v] : params) {
    if (valued.count(k)) {
      args.options[k] = v;
    } else if (flags.count(k)) {
      if (!v.empty()) {
        return absl::InvalidArgumentError(
            absl::StrCat("parameter '", k, "' of ", codec, " is a switch: give it the value \"\", not '", v, "'"));
      }
      args.switches.insert(k);
    } else {
      std::vector<std::string> known(valued.begin(), valued.end());
      known.insert(known.end(), flags.begin(), flags.end());
      std::sort(known.begin(), known.end());
      return absl::InvalidArgumentError(absl::StrCat("unknown parameter '", k, "' for codec ", codec, " (known: ",
                                                     absl::StrJoin(known, ", "), ")"));
    }
  }
  return args;
}

}  // namespace

struct JobServiceImpl::JobRecord {
  // Fixed at submission (read by the worker without mu_).
  std::string id, study_id;
  v1::Codec codec = v1::CODEC_UNSPECIFIED;
  std::map<std::string, std::string> params;
  esw::EswOptions esw;
  keyblock::KeyBlockOptions keyblock;

  // Guarded by mu_.
  v1::Job job;
  uint64_t version = 0;     // bumped at every change of `job`
  bool committing = false;  // storing the result: too late to cancel
  uint64_t source_bytes = 0;  // voxel bytes of the original, once loaded
  SteadyClock::time_point last_publish{};

  std::atomic<bool> cancel{false};  // read by the encoder's progress callback
};

JobServiceImpl::JobServiceImpl(StudyStore& store, int workers, const Authorizer* auth) : store_(store), auth_(auth) {
  for (int i = 0; i < std::max(1, workers); ++i) workers_.emplace_back([this] { WorkerLoop(); });
}

JobServiceImpl::~JobServiceImpl() { Shutdown(); }

void JobServiceImpl::Shutdown() {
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

size_t JobServiceImpl::JobCount() const {
  std::lock_guard<std::mutex> lock(mu_);
  return jobs_.size();
}

std::vector<v1::Job> JobServiceImpl::Snapshot() const {
  std::lock_guard<std::mutex> lock(mu_);
  std::vector<v1::Job> out;
  out.reserve(jobs_.size());
  for (const auto& [id, r] : jobs_) out.push_back(r->job);
  return out;
}

void JobServiceImpl::Changed(JobRecord& job) {
  ++job.version;
  changed_cv_.notify_all();
}

std::shared_ptr<JobServiceImpl::JobRecord> JobServiceImpl::FindLocked(const std::string& id) const {
  auto it = jobs_.find(id);
  return it == jobs_.end() ? nullptr : it->second;
}

void JobServiceImpl::PruneLocked() {
  for (auto it = order_.begin(); jobs_.size() > kMaxKeptJobs && it != order_.end();) {
    auto j = jobs_.find(*it);
    if (j == jobs_.end()) {
      it = order_.erase(it);
    } else if (IsFinal(j->second->job.state())) {
      jobs_.erase(j);  // a watcher still holding it keeps its copy alive
      it = order_.erase(it);
    } else {
      ++it;
    }
  }
}

grpc::Status JobServiceImpl::SubmitEncode(grpc::ServerContext* context, const v1::SubmitEncodeRequest* request,
                                          v1::Job* response) {
  return Guarded(auth_, context, "voxcast.v1.JobService/SubmitEncode", Action::kWriteStudy, request->study_id(),
                 [&](RpcCall& call) -> grpc::Status {
    grpc::Status s = DoSubmitEncode(request, response);
    if (s.ok()) call.set_job_id(response->job_id());
    return s;
  });
}

grpc::Status JobServiceImpl::DoSubmitEncode(const v1::SubmitEncodeRequest* request, v1::Job* response) {
  auto r = std::make_shared<JobRecord>();
  r->study_id = request->study_id();
  r->codec = request->codec();
  if (r->study_id.empty()) return ToGrpc(absl::InvalidArgumentError("SubmitEncode: study_id is empty"));
  // The same flags and parsers as `voxcast-server encode --codec esw|keyblock`, so a job
  // accepts exactly what the command line accepts and encodes exactly as it does (ESW on a
  // 4-D study: motion compensation on unless no-motion or gop 1).
  if (r->codec == v1::CODEC_ESW) {
    absl::StatusOr<CliArgs> args = ParamsAsCliArgs(request->params(), EswValuedOptions(), EswFlagOptions(), "esw");
    if (!args.ok()) return ToGrpc(args.status());
    absl::StatusOr<esw::EswOptions> o = ParseEswOptions(*args);
    if (!o.ok()) return ToGrpc(absl::InvalidArgumentError(absl::StrCat("esw params: ", o.status().message())));
    r->esw = *std::move(o);
  } else if (r->codec == v1::CODEC_KEYBLOCK) {
    static const std::set<std::string> kNoFlags;
    absl::StatusOr<CliArgs> args = ParamsAsCliArgs(request->params(), KeyBlockValuedOptions(), kNoFlags, "keyblock");
    if (!args.ok()) return ToGrpc(args.status());
    absl::StatusOr<keyblock::KeyBlockOptions> o = ParseKeyBlockOptions(*args);
    if (!o.ok()) return ToGrpc(absl::InvalidArgumentError(absl::StrCat("keyblock params: ", o.status().message())));
    r->keyblock = *std::move(o);
  } else {
    const std::string name = v1::Codec_Name(r->codec);
    return ToGrpc(absl::InvalidArgumentError(absl::StrCat("SubmitEncode: codec must be CODEC_ESW or CODEC_KEYBLOCK, not ",
                                                          name.empty() ? absl::StrCat(r->codec) : name)));
  }
  absl::StatusOr<StoredStudy> study = store_.Get(r->study_id);
  if (!study.ok()) return ToGrpc(study.status());
  if (study->type == VoxelType::kF32) {
    return ToGrpc(absl::InvalidArgumentError(absl::StrCat("study ", r->study_id, " holds float32 voxels; ",
                                                          r->codec == v1::CODEC_ESW ? "ESW" : "KeyBlock",
                                                          " codes 8- to 16-bit integers")));
  }
  for (const auto& [k, v] : request->params()) r->params[k] = v;

  r->job.set_study_id(r->study_id);
  r->job.set_codec(r->codec);
  *r->job.mutable_params() = request->params();
  r->job.set_state(v1::JOB_QUEUED);
  r->job.set_submitted_unix_ms(NowUnixMs());
  {
    std::lock_guard<std::mutex> lock(mu_);
    if (stopping_) return ToGrpc(absl::UnavailableError("SubmitEncode: the server is shutting down"));
    do {
      r->id = RandomHexId();
    } while (jobs_.count(r->id));
    r->job.set_job_id(r->id);
    jobs_[r->id] = r;
    order_.push_back(r->id);
    queue_.push_back(r);
    PruneLocked();
    *response = r->job;
  }
  work_cv_.notify_one();
  return grpc::Status::OK;
}

void JobServiceImpl::WorkerLoop() {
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

void JobServiceImpl::Publish(JobRecord& r, double fraction, uint64_t bytes_in, uint64_t bytes_out, bool has_error,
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

absl::StatusOr<StoredEncoding> JobServiceImpl::Execute(JobRecord& r) {
  auto cancelled = [&](absl::string_view where) {
    return absl::CancelledError(absl::StrCat("job ", r.id, " cancelled ", where));
  };
  auto encode_error = [&](const absl::Status& s, const char* codec) {
    return absl::Status(s.code(), absl::StrCat("study ", r.study_id, ": ", codec, " encode: ", s.message()));
  };
  VOXCAST_ASSIGN_OR_RETURN(Study original, store_.LoadOriginal(r.study_id));
  if (r.cancel) return cancelled("before encoding");

  std::string bytes;
  absl::StatusOr<Study> decoded;
  StoredEncoding e;
  e.params = r.params;
  if (r.codec == v1::CODEC_ESW) {
    e.codec = StoredCodec::kEsw;
    esw::EswOptions o = r.esw;
    o.progress = [&](const esw::EncodeProgress& p) {
      Publish(r, p.fraction, p.bytes_in, p.bytes_out, true, p.psnr_range_db, p.max_abs_err);
      return !r.cancel.load();
    };
    absl::Status s = esw::EncodeEsw(original, o, bytes).status();
    if (!s.ok()) return encode_error(s, "ESW");
    if (r.cancel) return cancelled("after encoding");
    VOXCAST_ASSIGN_OR_RETURN(auto reader, esw::EswReader::Open(container::MemorySource(bytes, r.study_id + ".esw")));
    decoded = reader->DecodeAll();
  } else {
    e.codec = StoredCodec::kKeyBlock;
    keyblock::KeyBlockOptions o = r.keyblock;
    o.progress = [&](const keyblock::EncodeProgress& p) {
      Publish(r, p.fraction, p.bytes_in, p.bytes_out, false, 0, 0);
      return !r.cancel.load();
    };
    absl::Status s = keyblock::EncodeKeyBlock(original, o, bytes).status();
    if (!s.ok()) return encode_error(s, "KeyBlock");
    if (r.cancel) return cancelled("after encoding");
    VOXCAST_ASSIGN_OR_RETURN(auto reader,
                             keyblock::KeyBlockReader::Open(container::MemorySource(bytes, r.study_id + ".kbk")));
    decoded = reader->DecodeAll();
  }
  if (!decoded.ok()) {
    return absl::InternalError(absl::StrCat("study ", r.study_id, ": the new encoding does not decode: ",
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
  VOXCAST_ASSIGN_OR_RETURN(StoredEncoding stored, store_.AddEncoding(r.study_id, std::move(e), bytes));
  // The brick range table of the new file, from the voxels decoded above, so its first render
  // decodes only the bricks it needs. Derived data: a failure here only costs that render a
  // full decode of each frame it shows.
  if (auto study = store_.Get(r.study_id); study.ok()) {
    (void)WriteBrickRanges(*decoded, store_.objects(), BrickRangesKey(study->id, stored));
  }
  return stored;
}

void JobServiceImpl::Finish(JobRecord& r, const absl::StatusOr<StoredEncoding>& result) {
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

absl::StatusOr<std::shared_ptr<JobServiceImpl::JobRecord>> JobServiceImpl::AuthorizedJob(RpcCall& call,
                                                                                        const std::string& id,
                                                                                        Action action) {
  call.set_job_id(id);
  std::shared_ptr<JobRecord> r;
  {
    std::lock_guard<std::mutex> lock(mu_);
    r = FindLocked(id);
  }
  if (!r) return absl::NotFoundError(absl::StrCat("job '", id, "' not found"));
  VOXCAST_RETURN_IF_ERROR(call.Authorize(action, r->study_id));
  return r;
}

grpc::Status JobServiceImpl::GetJob(grpc::ServerContext* context, const v1::GetJobRequest* request,
                                    v1::Job* response) {
  // The token's role is checked first, its study once the job is found.
  return Guarded(auth_, context, "voxcast.v1.JobService/GetJob", Action::kReadStudy, std::nullopt,
                 [&](RpcCall& call) -> grpc::Status {
    absl::StatusOr<std::shared_ptr<JobRecord>> found = AuthorizedJob(call, request->job_id(), Action::kReadStudy);
    if (!found.ok()) return ToGrpc(found.status());
    const std::shared_ptr<JobRecord>& r = *found;
    std::lock_guard<std::mutex> lock(mu_);
    *response = r->job;
    return grpc::Status::OK;
  });
}

grpc::Status JobServiceImpl::WatchJob(grpc::ServerContext* context, const v1::WatchJobRequest* request,
                                      grpc::ServerWriter<v1::Job>* writer) {
  return Guarded(auth_, context, "voxcast.v1.JobService/WatchJob", Action::kReadStudy, std::nullopt,
                 [&](RpcCall& call) -> grpc::Status {
    absl::StatusOr<std::shared_ptr<JobRecord>> found = AuthorizedJob(call, request->job_id(), Action::kReadStudy);
    if (!found.ok()) return ToGrpc(found.status());
    const std::shared_ptr<JobRecord>& r = *found;
    return DoWatchJob(context, r, writer);
  });
}

grpc::Status JobServiceImpl::DoWatchJob(grpc::ServerContext* context, const std::shared_ptr<JobRecord>& r,
                                        grpc::ServerWriter<v1::Job>* writer) {
  const auto deadline = context->deadline();
  uint64_t sent = 0;
  for (bool first = true;; first = false) {
    v1::Job snapshot;
    {
      std::unique_lock<std::mutex> lock(mu_);
      while (!first && r->version == sent) {
        if (context->IsCancelled()) return grpc::Status(grpc::StatusCode::CANCELLED, "WatchJob: the call was cancelled");
        const auto now = std::chrono::system_clock::now();
        if (now >= deadline) {
          return grpc::Status(grpc::StatusCode::DEADLINE_EXCEEDED,
                              absl::StrCat("WatchJob: deadline reached before job ", r->id, " ended"));
        }
        if (stopping_ && !IsFinal(r->job.state())) {
          return grpc::Status(grpc::StatusCode::UNAVAILABLE, "WatchJob: the server is shutting down");
        }
        changed_cv_.wait_for(lock, std::min<std::chrono::system_clock::duration>(kPollInterval, deadline - now));
      }
      snapshot = r->job;
      sent = r->version;
    }
    if (!writer->Write(snapshot)) return grpc::Status(grpc::StatusCode::CANCELLED, "WatchJob: the client went away");
    if (IsFinal(snapshot.state())) return grpc::Status::OK;
  }
}

grpc::Status JobServiceImpl::CancelJob(grpc::ServerContext* context, const v1::CancelJobRequest* request,
                                       v1::Job* response) {
  return Guarded(auth_, context, "voxcast.v1.JobService/CancelJob", Action::kWriteStudy, std::nullopt,
                 [&](RpcCall& call) -> grpc::Status {
    absl::StatusOr<std::shared_ptr<JobRecord>> found = AuthorizedJob(call, request->job_id(), Action::kWriteStudy);
    if (!found.ok()) return ToGrpc(found.status());
    const std::shared_ptr<JobRecord>& r = *found;
    return DoCancelJob(context, r, response);
  });
}

grpc::Status JobServiceImpl::DoCancelJob(grpc::ServerContext* context, const std::shared_ptr<JobRecord>& r,
                                         v1::Job* response) {
  std::unique_lock<std::mutex> lock(mu_);
  if (r->job.state() == v1::JOB_QUEUED) {
    r->job.set_state(v1::JOB_CANCELLED);
    r->job.set_finished_unix_ms(NowUnixMs());
    queue_.erase(std::remove(queue_.begin(), queue_.end(), r), queue_.end());
    Changed(*r);
  } else if (r->job.state() == v1::JOB_RUNNING && !r->committing) {
    r->cancel = true;
    const auto until = std::min<std::chrono::system_clock::time_point>(
        context->deadline(), std::chrono::system_clock::now() + kCancelWait);
    while (!IsFinal(r->job.state()) && !context->IsCancelled() && std::chrono::system_clock::now() < until) {
      changed_cv_.wait_for(lock, kPollInterval);
    }
  }
  *response = r->job;
  return grpc::Status::OK;
}

}  // namespace voxcast
