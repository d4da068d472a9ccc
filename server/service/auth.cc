#include "server/service/auth.h"

#include <fcntl.h>
#include <fnmatch.h>
#include <sys/stat.h>
#include <unistd.h>

#include <openssl/crypto.h>
#include <openssl/sha.h>

#include <cerrno>
#include <chrono>
#include <cstring>
#include <ctime>
#include <map>

#include <nlohmann/json.hpp>

#include "absl/strings/ascii.h"
#include "absl/strings/escaping.h"
#include "common/base/byte_size.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "common/base/iso_time.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "server/service/grpc_status.h"

namespace voxcast {
namespace {

std::array<uint8_t, 32> Sha256(absl::string_view s) {
  std::array<uint8_t, 32> h;
  SHA256(reinterpret_cast<const unsigned char*>(s.data()), s.size(), h.data());
  return h;
}

std::string Hex8(const std::array<uint8_t, 32>& h) {
  return absl::StrFormat("%02x%02x%02x%02x", h[0], h[1], h[2], h[3]);
}

absl::StatusOr<Role> ParseRole(absl::string_view s) {
  if (s == "reader") return Role::kReader;
  if (s == "writer") return Role::kWriter;
  if (s == "admin") return Role::kAdmin;
  if (s == "metrics") return Role::kMetrics;
  // A value as long as a token is not quoted: with the columns swapped it would be one.
  if (s.size() >= Authorizer::kMinTokenChars) {
    return absl::InvalidArgumentError(absl::StrCat("unknown role (a ", s.size(),
                                                   "-character value; is the line TOKEN ROLE STUDY-GLOB?)"));
  }
  return absl::InvalidArgumentError(absl::StrCat("unknown role '", s, "' (reader, writer, admin or metrics)"));
}

Role NeededRole(Action a) {
  switch (a) {
    case Action::kServerInfo:
    case Action::kListStudies:
    case Action::kReadStudy: return Role::kReader;
    case Action::kWriteStudy:
    case Action::kCreateStudy: return Role::kWriter;
  }
  return Role::kAdmin;
}

// ISO 8601 UTC with milliseconds: 2024-05-01T12:34:56.789Z.

}  // namespace

const char* RoleName(Role r) {
  switch (r) {
    case Role::kReader: return "reader";
    case Role::kWriter: return "writer";
    case Role::kAdmin: return "admin";
    case Role::kMetrics: return "metrics";
  }
  return "?";
}

const char* ActionName(Action a) {
  switch (a) {
    case Action::kServerInfo: return "read server info";
    case Action::kListStudies: return "list studies";
    case Action::kReadStudy: return "read";
    case Action::kWriteStudy: return "write";
    case Action::kCreateStudy: return "create";
  }
  return "?";
}


bool GlobMatches(absl::string_view glob, absl::string_view study_id) {
  // fnmatch takes C strings: a NUL inside either never matches.
  if (glob.find('\0') != absl::string_view::npos || study_id.find('\0') != absl::string_view::npos) return false;
  return fnmatch(std::string(glob).c_str(), std::string(study_id).c_str(), 0) == 0;
}

absl::Status Permit(const Principal& p, Action a, std::optional<absl::string_view> study_id) {
  if (p.role == Role::kAdmin) return absl::OkStatus();
  if (p.role == Role::kMetrics) {
    if (a == Action::kServerInfo) return absl::OkStatus();
    return absl::PermissionDeniedError(
        absl::StrCat(ActionName(a), " is not for a metrics token (", p.name, " may scrape /metrics and ask for health only)"));
  }
  const Role needed = NeededRole(a);
  if (static_cast<int>(p.role) < static_cast<int>(needed)) {
    if (study_id) {
      return absl::PermissionDeniedError(absl::StrCat(ActionName(a), " on study '", *study_id, "' needs the ",
                                                      RoleName(needed), " role (", p.name, " is a ", RoleName(p.role),
                                                      ")"));
    }
    return absl::PermissionDeniedError(absl::StrCat(ActionName(a), " needs the ", RoleName(needed), " role (", p.name,
                                                    " is a ", RoleName(p.role), ")"));
  }
  switch (a) {
    case Action::kServerInfo:
    case Action::kListStudies: return absl::OkStatus();
    case Action::kCreateStudy:
      if (p.glob == "*") return absl::OkStatus();
      return absl::PermissionDeniedError(
          absl::StrCat("creating a study needs a writer token for every study (glob '*'); ", p.name, " covers '",
                       p.glob, "' only"));
    case Action::kReadStudy:
    case Action::kWriteStudy:
      // Whether the study exists is not looked at: a study the token cannot see is denied
      // alike whether or not it is there.
      if (!study_id || GlobMatches(p.glob, *study_id)) return absl::OkStatus();
      return absl::PermissionDeniedError(absl::StrCat(ActionName(a), " on study '", *study_id, "' needs a ",
                                                      RoleName(needed), " token for it (", p.name,
                                                      " does not cover it)"));
  }
  return absl::PermissionDeniedError("unknown action");
}

// ---------------------------------------------------------------------------------------
// AuditLog

absl::StatusOr<std::unique_ptr<AuditLog>> AuditLog::OpenFile(const std::string& path) {
  const int fd = ::open(path.c_str(), O_WRONLY | O_APPEND | O_CREAT | O_CLOEXEC, 0600);
  if (fd < 0) {
    const int err = errno;
    return absl::Status(err == ENOENT ? absl::StatusCode::kNotFound : absl::StatusCode::kPermissionDenied,
                        absl::StrCat("--audit-log ", path, ": cannot open for appending: ", std::strerror(err)));
  }
  return std::unique_ptr<AuditLog>(new AuditLog(fd, true, path));
}

absl::Status AuditLog::Reopen() {
  if (!owned_ || path_.empty()) return absl::OkStatus();
  const int fd = ::open(path_.c_str(), O_WRONLY | O_APPEND | O_CREAT | O_CLOEXEC, 0600);
  if (fd < 0) return absl::UnavailableError(absl::StrCat("--audit-log ", path_, ": cannot reopen: ", std::strerror(errno)));
  std::lock_guard<std::mutex> lock(mu_);
  ::close(fd_);
  fd_ = fd;
  return absl::OkStatus();
}

std::unique_ptr<AuditLog> AuditLog::Stderr() { return std::unique_ptr<AuditLog>(new AuditLog(STDERR_FILENO, false)); }

AuditLog::~AuditLog() {
  if (owned_ && fd_ >= 0) ::close(fd_);
}

std::string AuditLog::Line(const Record& r, int64_t unix_ms) {
  nlohmann::ordered_json j = {{"time", IsoTimeUtc(unix_ms)},
                      {"principal", r.principal},
                      {"peer", r.peer},
                      {"method", r.method},
                      {"study_id", r.study_id},
                      {"outcome", GrpcCodeName(r.outcome)}};
  if (!r.job_id.empty()) j["job_id"] = r.job_id;
  if (r.frames >= 0) {
    j["frames"] = r.frames;
    j["denied"] = r.denied;
  }
  // Ids come from clients: bytes that are not UTF-8 are replaced, never thrown on.
  return j.dump(-1, ' ', false, nlohmann::ordered_json::error_handler_t::replace);
}

void AuditLog::Write(const Record& r) {
  const int64_t now =
      std::chrono::duration_cast<std::chrono::milliseconds>(std::chrono::system_clock::now().time_since_epoch())
          .count();
  const std::string line = Line(r, now) + "\n";
  std::lock_guard<std::mutex> lock(mu_);
  // One write() a line: with O_APPEND each line lands whole at the end of the file.
  ssize_t n;
  do {
    n = ::write(fd_, line.data(), line.size());
  } while (n < 0 && errno == EINTR);
}

// ---------------------------------------------------------------------------------------
// Authorizer

std::string Authorizer::DisplayName(int entry_number, absl::string_view token) {
  return absl::StrCat("#", entry_number, ":", Hex8(Sha256(token)));
}

absl::StatusOr<std::unique_ptr<Authorizer>> Authorizer::FromText(absl::string_view text, const std::string& name) {
  std::unique_ptr<Authorizer> a(new Authorizer());
  std::map<std::array<uint8_t, 32>, int> lines;  // token hash -> line
  int line_no = 0;
  for (absl::string_view raw : absl::StrSplit(text, '\n')) {
    ++line_no;
    absl::string_view line = absl::StripAsciiWhitespace(raw);
    if (line.empty() || line.front() == '#') continue;
    const std::vector<absl::string_view> fields = absl::StrSplit(line, absl::ByAnyChar(" \t"), absl::SkipEmpty());
    auto bad = [&](const std::string& why) {
      return absl::InvalidArgumentError(absl::StrCat(name, ":", line_no, ": ", why));
    };
    if (fields.size() < 3) {
      return bad(absl::StrCat("expected TOKEN ROLE STUDY-GLOB, found ", fields.size(),
                              fields.size() == 1 ? " field" : " fields"));
    }
    // Fields after the third are the entry's quota: studies=N, bytes=SIZE.
    int64_t max_studies = 0;
    uint64_t max_bytes = 0;
    for (size_t f = 3; f < fields.size(); ++f) {
      const absl::string_view opt = fields[f];
      // A value as long as a token is never quoted (with the columns mixed up it could be one).
      if (opt.size() >= kMinTokenChars && !absl::StartsWith(opt, "studies=") && !absl::StartsWith(opt, "bytes=")) {
        return bad(absl::StrCat("a ", opt.size(), "-character field where studies=N or bytes=SIZE may go"));
      }
      if (opt.size() >= kMinTokenChars + 6) {  // "bytes=" and a token
        return bad(absl::StrCat("a ", opt.size(), "-character quota field (studies=N or bytes=SIZE)"));
      }
      if (absl::StartsWith(opt, "studies=")) {
        if (!absl::SimpleAtoi(opt.substr(8), &max_studies) || max_studies < 1) {
          return bad(absl::StrCat("'", opt, "': studies= takes a positive count"));
        }
      } else if (absl::StartsWith(opt, "bytes=")) {
        absl::StatusOr<uint64_t> b = ParseByteSize(opt.substr(6), "bytes=");
        if (!b.ok()) return bad(std::string(b.status().message()));
        max_bytes = *b;
      } else {
        return bad(absl::StrCat("unknown field '", opt, "' (expected TOKEN ROLE STUDY-GLOB [studies=N] [bytes=SIZE])"));
      }
    }
    const absl::string_view token = fields[0];
    // Never quote the token itself: messages end up in logs.
    if (token.size() < kMinTokenChars) {
      return bad(absl::StrCat("token of ", token.size(), " characters; at least ", kMinTokenChars, " are needed"));
    }
    absl::StatusOr<Role> role = ParseRole(fields[1]);
    if (!role.ok()) return bad(std::string(role.status().message()));
    if (*role == Role::kMetrics && fields[2] != "*") {
      return bad(absl::StrCat("a metrics entry covers no study: give the glob '*'"));
    }
    if (*role == Role::kAdmin && fields[2] != "*") {
      // (Long values are not quoted: with the columns mixed up they could be a token.)
      return bad(fields[2].size() >= kMinTokenChars
                     ? absl::StrCat("an admin entry covers every study: give the glob '*', not a ", fields[2].size(),
                                    "-character one")
                     : absl::StrCat("an admin entry covers every study: give the glob '*', not '", fields[2], "'"));
    }
    Entry e;
    e.sha256 = Sha256(token);
    if (auto it = lines.find(e.sha256); it != lines.end()) {
      return bad(absl::StrCat("duplicate token (first on line ", it->second, ")"));
    }
    lines[e.sha256] = line_no;
    e.principal.name = absl::StrCat("#", a->entries_.size() + 1, ":", Hex8(e.sha256));
    e.principal.role = *role;
    e.principal.glob = std::string(fields[2]);
    e.principal.owner = absl::StrCat("token:", absl::BytesToHexString(absl::string_view(
                                                   reinterpret_cast<const char*>(e.sha256.data()), 8)));
    e.principal.max_studies = max_studies;
    e.principal.max_bytes = max_bytes;
    a->entries_.push_back(std::move(e));
  }
  if (a->entries_.empty()) return absl::InvalidArgumentError(absl::StrCat(name, ": no token entries"));
  return a;
}

absl::StatusOr<std::unique_ptr<Authorizer>> Authorizer::FromFile(const std::string& path) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC);
  if (fd < 0) {
    const int err = errno;
    return absl::Status(err == ENOENT ? absl::StatusCode::kNotFound : absl::StatusCode::kPermissionDenied,
                        absl::StrCat("--auth-tokens ", path, ": ", std::strerror(err)));
  }
  struct stat st;
  std::string text;
  absl::Status status;
  if (::fstat(fd, &st) != 0) {
    status = absl::InternalError(absl::StrCat("--auth-tokens ", path, ": ", std::strerror(errno)));
  } else if (!S_ISREG(st.st_mode)) {
    status = absl::InvalidArgumentError(absl::StrCat("--auth-tokens ", path, ": not a regular file"));
  } else if ((st.st_mode & 077) != 0) {
    status = absl::FailedPreconditionError(
        absl::StrFormat("--auth-tokens %s: mode %04o lets other users read the tokens; run chmod 600 %s", path,
                        st.st_mode & 07777, path));
  } else if (st.st_size > (int64_t{16} << 20)) {
    status = absl::InvalidArgumentError(absl::StrCat("--auth-tokens ", path, ": larger than 16 MiB"));
  } else {
    char buf[65536];
    for (;;) {
      const ssize_t n = ::read(fd, buf, sizeof buf);
      if (n < 0 && errno == EINTR) continue;
      if (n < 0) {
        status = absl::InternalError(absl::StrCat("--auth-tokens ", path, ": ", std::strerror(errno)));
        break;
      }
      if (n == 0) break;
      text.append(buf, static_cast<size_t>(n));
    }
  }
  ::close(fd);
  if (!status.ok()) return status;
  return FromText(text, path);
}

std::unique_ptr<Authorizer> Authorizer::AllowAll() {
  std::unique_ptr<Authorizer> a(new Authorizer());
  a->enforcing_ = false;
  return a;
}

absl::StatusOr<Principal> Authorizer::Authenticate(const grpc::ServerContext& ctx) const {
  if (!enforcing_) return Principal{"anonymous", Role::kAdmin, "*"};
  const auto& md = ctx.client_metadata();
  auto it = md.find("authorization");
  if (it == md.end()) return absl::UnauthenticatedError("missing bearer token");
  const absl::string_view value(it->second.data(), it->second.size());
  constexpr absl::string_view kScheme = "bearer ";
  if (value.size() <= kScheme.size() || !absl::EqualsIgnoreCase(value.substr(0, kScheme.size()), kScheme)) {
    return absl::UnauthenticatedError("missing bearer token (authorization metadata is not 'Bearer TOKEN')");
  }
  const std::array<uint8_t, 32> h = Sha256(absl::StripAsciiWhitespace(value.substr(kScheme.size())));
  // Every entry is compared, in constant time, whichever matches.
  const Entry* found = nullptr;
  for (const Entry& e : entries_) {
    const bool same = CRYPTO_memcmp(e.sha256.data(), h.data(), h.size()) == 0;
    if (same) found = &e;
  }
  if (!found) return absl::UnauthenticatedError("unknown bearer token");
  return found->principal;
}

bool Authorizer::MayScrapeMetrics(absl::string_view token) const {
  if (!enforcing_) return true;
  const std::array<uint8_t, 32> h = Sha256(token);
  bool allowed = false;
  for (const Entry& e : entries_) {
    const bool same = CRYPTO_memcmp(e.sha256.data(), h.data(), h.size()) == 0;
    allowed = allowed || (same && (e.principal.role == Role::kMetrics || e.principal.role == Role::kAdmin));
  }
  return allowed;
}

absl::Status Authorizer::Check(const grpc::ServerContext& ctx, Action a,
                               std::optional<absl::string_view> study_id) const {
  absl::StatusOr<Principal> p = Authenticate(ctx);
  if (!p.ok()) return p.status();
  return Permit(*p, a, study_id);
}

// ---------------------------------------------------------------------------------------
// RpcCall and Guarded

RpcCall::RpcCall(const Authorizer* auth, const grpc::ServerContext& ctx, absl::string_view method, bool audited)
    : auth_(auth), ctx_(ctx), audited_(audited) {
  record_.method = std::string(method);
}

void RpcCall::NameStudy(absl::string_view study_id) {
  for (const std::string& s : studies_) {
    if (s == study_id) return;
  }
  studies_.emplace_back(study_id);
}

void RpcCall::set_study(absl::string_view study_id) { NameStudy(study_id); }

absl::Status RpcCall::Authorize(Action a, std::optional<absl::string_view> study_id) {
  if (study_id) NameStudy(*study_id);
  if (!auth_) return absl::OkStatus();
  if (!principal_) {
    absl::StatusOr<Principal> p = auth_->Authenticate(ctx_);
    if (!p.ok()) return p.status();
    principal_ = *std::move(p);
  }
  absl::Status s = Permit(*principal_, a, study_id);
  if (!s.ok()) ++record_.denied;
  return s;
}

bool RpcCall::CanSee(absl::string_view study_id) const {
  if (!auth_) return true;
  return principal_ && Permit(*principal_, Action::kReadStudy, study_id).ok();
}

grpc::Status RpcCall::Finish(grpc::Status s) {
  if (finished_ || !audited_ || !auth_ || !auth_->audit_log()) return s;
  finished_ = true;
  record_.principal = principal_ ? principal_->name : "unauthenticated";
  record_.peer = ctx_.peer();
  record_.study_id = absl::StrJoin(studies_, ",");
  record_.outcome = s.error_code();
  auth_->audit_log()->Write(record_);
  return s;
}

grpc::Status Guarded(const Authorizer* auth, grpc::ServerContext* ctx, absl::string_view method, Action action,
                     std::optional<absl::string_view> study_id, absl::FunctionRef<grpc::Status(RpcCall&)> body) {
  RpcCall call(auth, *ctx, method, /*audited=*/action != Action::kServerInfo);
  if (absl::Status s = call.Authorize(action, study_id); !s.ok()) return call.Finish(ToGrpc(s));
  return call.Finish(body(call));
}

}  // namespace voxcast
