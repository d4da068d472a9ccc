// Access control and audit for the voxcast gRPC services (docs/service.md, "Security").
//
// Callers authenticate with bearer tokens (metadata `authorization: Bearer TOKEN`) listed in
// a tokens file, one entry a line:
//
//   # comment
//   TOKEN  ROLE  STUDY-GLOB  [studies=N] [bytes=SIZE]
//
// ROLE is `reader`, `writer`, `admin` or `metrics`; STUDY-GLOB (fnmatch: `*`, `?`, `[...]`,
// literals) says which study ids the entry covers. The options are the entry's quota on
// what it creates: at most N studies, holding at most SIZE bytes (512M, 40G, ...) in all
// their stored files; each study belongs to the token that created it (by the token's
// SHA-256, so reordering the file keeps owners). What each role may do:
//
//   action        RPCs                                                   needs
//   kServerInfo   ServerInfoService/GetServerInfo, grpc.health.v1/Check  any token
//   kListStudies  StudyService/ListStudies (lists only matching studies) any token
//   kReadStudy    GetStudy, BlockService/*, RenderService/*,
//                 JobService/GetJob, WatchJob (the job's study)          reader, glob matches
//   kWriteStudy   JobService/SubmitEncode, CancelJob, StudyService/DeleteStudy
//                                                                        writer, glob matches
//   kCreateStudy  StudyService/Ingest, Upload                            writer, glob `*`
//
// `admin` may do everything on every study (its glob must be `*`). A creation needs the glob
// `*` because the new study's id is not known before it exists. `metrics` (glob `*`) may
// only scrape /metrics (Prometheus, as HTTP basic auth with the token as password) and ask
// for server info and health; an admin token may scrape too.
//
// Only a SHA-256 of each token is kept; a presented token is hashed and compared with every
// entry in constant time. In logs a caller is "#N:HHHHHHHH": its entry's number in the file
// and the first 8 hex digits of its token's SHA-256, never the token.
//
// Every service method runs its body through Guarded(), which authenticates the call,
// authorizes it, and writes its audit line; a service built without an Authorizer (nullptr)
// runs unchecked and unaudited.
#ifndef VOXCAST_SERVER_SERVICE_AUTH_H_
#define VOXCAST_SERVER_SERVICE_AUTH_H_

#include <array>
#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include <grpcpp/grpcpp.h>

#include "absl/functional/function_ref.h"
#include "absl/status/status.h"
#include "server/service/grpc_status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace voxcast {

enum class Role { kReader = 0, kWriter = 1, kAdmin = 2, kMetrics = 3 };
const char* RoleName(Role r);  // "reader", "writer", "admin", "metrics"

// What a call does to what (see the table above).
enum class Action { kServerInfo, kListStudies, kReadStudy, kWriteStudy, kCreateStudy };
const char* ActionName(Action a);  // "read server info", "list studies", "read", "write", "create"

// The caller of one RPC, as authenticated.
struct Principal {
  std::string name;   // "#N:HHHHHHHH", or "anonymous" without access control
  Role role = Role::kReader;
  std::string glob;   // study ids covered
  // Who owns what it creates: "token:" and 16 hex digits of its token's SHA-256; "" for
  // "anonymous".
  std::string owner;
  int64_t max_studies = 0;  // studies=; 0: no limit
  uint64_t max_bytes = 0;   // bytes=; 0: no limit
};

// Whether `glob` covers `study_id` (fnmatch, no flags).
bool GlobMatches(absl::string_view glob, absl::string_view study_id);

// The decision alone, for a known principal: OK, or PERMISSION_DENIED naming the study and
// the role needed. `study_id` nullopt: the study is not known yet (a job's study before the
// job is looked up; a render session before its first control): only the role is checked,
// and the caller checks the study again once it knows it.
absl::Status Permit(const Principal& p, Action a, std::optional<absl::string_view> study_id);

// One JSON line per audited RPC, appended to a file (O_APPEND, one write() a line) or to
// stderr. Thread-safe.
class AuditLog {
 public:
  struct Record {
    std::string principal;  // Principal::name, or "unauthenticated"
    std::string peer;       // grpc::ServerContext::peer()
    std::string method;     // "voxcast.v1.RenderService/Render"
    std::string study_id;   // "" for the catalog; several (a session) joined by ","
    grpc::StatusCode outcome = grpc::StatusCode::OK;
    std::string job_id;     // JobService calls on a job
    int64_t frames = -1;    // sessions: frames rendered; -1: not a session
    int64_t denied = 0;     // sessions: controls refused
  };

  // Appends to `path` (created 0600 if absent).
  static absl::StatusOr<std::unique_ptr<AuditLog>> OpenFile(const std::string& path);
  static std::unique_ptr<AuditLog> Stderr();
  ~AuditLog();

  void Write(const Record& r);
  // Opens the file again by its path (after logrotate moved it; `serve` does it on SIGHUP).
  // A no-op for stderr; on failure the old file stays in use.
  absl::Status Reopen();
  // The line Write appends for `r` at `unix_ms`, without its newline.
  static std::string Line(const Record& r, int64_t unix_ms);

 private:
  AuditLog(int fd, bool owned, std::string path = "") : fd_(fd), owned_(owned), path_(std::move(path)) {}
  std::mutex mu_;
  int fd_;
  bool owned_;
  std::string path_;
};

class Authorizer {
 public:
  // Loads a tokens file. FAILED_PRECONDITION when others may read it (mode & 077), NOT_FOUND
  // when it is absent, INVALID_ARGUMENT naming the file and line for a malformed entry
  // (missing or extra fields, unknown role, a token shorter than kMinTokenChars, a
  // duplicate token, an admin glob other than `*`) or a file with no entries.
  static absl::StatusOr<std::unique_ptr<Authorizer>> FromFile(const std::string& path);
  // The same from the file's text; `name` stands for the file in messages.
  static absl::StatusOr<std::unique_ptr<Authorizer>> FromText(absl::string_view text, const std::string& name);
  // No access control (every call is "anonymous" with every right): for an audit log
  // without a tokens file.
  static std::unique_ptr<Authorizer> AllowAll();

  static constexpr size_t kMinTokenChars = 16;

  // Audit lines go to `log` (none by default).
  void set_audit_log(std::unique_ptr<AuditLog> log) { audit_ = std::move(log); }
  AuditLog* audit_log() const { return audit_.get(); }
  bool enforcing() const { return enforcing_; }
  size_t entries() const { return entries_.size(); }

  // The caller of `ctx`: UNAUTHENTICATED "missing bearer token" (no `authorization: Bearer`
  // metadata) or "unknown bearer token".
  absl::StatusOr<Principal> Authenticate(const grpc::ServerContext& ctx) const;
  // Authenticate, then Permit: the one check every RPC makes.
  absl::Status Check(const grpc::ServerContext& ctx, Action a, std::optional<absl::string_view> study_id) const;
  // Whether `token` may scrape /metrics (a metrics or admin entry). Constant time in the
  // token, like Authenticate.
  bool MayScrapeMetrics(absl::string_view token) const;

  // "#N:HHHHHHHH" for a token (whether or not it is known), as logs name its caller.
  static std::string DisplayName(int entry_number, absl::string_view token);

 private:
  struct Entry {
    std::array<uint8_t, 32> sha256;
    Principal principal;
  };
  Authorizer() = default;

  bool enforcing_ = true;
  std::vector<Entry> entries_;
  std::unique_ptr<AuditLog> audit_;
};

// One RPC under access control, handed to a Guarded() body: further checks once the body
// knows the study (jobs, session controls), the catalog filter, and what the audit line says.
class RpcCall {
 public:
  RpcCall(const Authorizer* auth, const grpc::ServerContext& ctx, absl::string_view method, bool audited);

  // Authenticates (once per call) and permits `a` on `study_id`; the study is named in the
  // audit line whatever the decision.
  absl::Status Authorize(Action a, std::optional<absl::string_view> study_id);
  // ListStudies: whether the caller may see `study_id` (call after a successful Authorize).
  bool CanSee(absl::string_view study_id) const;
  void set_study(absl::string_view study_id);  // a created study's id, once known
  void set_job_id(std::string job_id) { record_.job_id = std::move(job_id); }
  void set_frames(int64_t frames) { record_.frames = frames; }
  const std::optional<Principal>& principal() const { return principal_; }

  // Writes the audit line with `s`'s code (once; audited calls with an audit log only) and
  // returns `s`.
  grpc::Status Finish(grpc::Status s);

 private:
  void NameStudy(absl::string_view study_id);

  const Authorizer* auth_;
  const grpc::ServerContext& ctx_;
  bool audited_;
  bool finished_ = false;
  std::optional<Principal> principal_;
  AuditLog::Record record_;
  std::vector<std::string> studies_;
};

// The top of every service method:
//   return Guarded(auth_, context, "voxcast.v1.StudyService/GetStudy", Action::kReadStudy,
//                  request->study_id(), [&](RpcCall& call) -> grpc::Status { ... });
// Authenticates and authorizes `action` on `study_id` (nullopt: the body authorizes once it
// knows the study), runs `body` only when allowed, and audits the outcome (every action but
// kServerInfo). `auth` nullptr: `body` runs unchecked.
grpc::Status Guarded(const Authorizer* auth, grpc::ServerContext* ctx, absl::string_view method, Action action,
                     std::optional<absl::string_view> study_id, absl::FunctionRef<grpc::Status(RpcCall&)> body);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_SERVICE_AUTH_H_
