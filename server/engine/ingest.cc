#include "server/engine/ingest.h"

#include <fcntl.h>
#include <fnmatch.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <filesystem>
#include <string>
#include <vector>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_replace.h"
#include "absl/strings/str_split.h"
#include "common/base/status_macros.h"
#include "common/volume/volume_io.h"
#include "server/engine/thumbnail.h"
#include "server/pacs/pacs.h"
#include "server/store/random_id.h"

namespace voxcast {

namespace fs = std::filesystem;

namespace {

// A reader's error on client input as the proto promises: NOT_FOUND stays (a missing file or
// series), limits stay RESOURCE_EXHAUSTED, cancellation stays; whatever else the readers say
// about the bytes (DataLoss, Unimplemented, ...) is INVALID_ARGUMENT. The message keeps the
// reader's cause and names `what` when the reader did not.
absl::Status AsInputError(const absl::Status& s, const std::string& what) {
  absl::StatusCode code = s.code();
  if (code != absl::StatusCode::kNotFound && code != absl::StatusCode::kResourceExhausted &&
      code != absl::StatusCode::kCancelled && code != absl::StatusCode::kPermissionDenied) {
    code = absl::StatusCode::kInvalidArgument;
  }
  std::string msg(s.message());
  if (!absl::StrContains(msg, what)) msg = absl::StrCat(what, ": ", msg);
  return absl::Status(code, msg);
}

// `p` as a path inside the upload ("a/./b" -> "a/b"); InvalidArgument for an empty or
// absolute path, a ".." component or a NUL.
absl::StatusOr<std::string> CleanRelativePath(const std::string& p) {
  if (p.empty()) return absl::InvalidArgumentError("upload: a file has an empty relative_path");
  if (p.find('\0') != std::string::npos) return absl::InvalidArgumentError("upload: a relative_path holds a NUL byte");
  if (p.size() > 4096) return absl::InvalidArgumentError(absl::StrCat("upload: relative_path '", p.substr(0, 64), "...' is too long"));
  if (p[0] == '/') {
    return absl::InvalidArgumentError(absl::StrCat("upload: relative_path '", p, "' is absolute"));
  }
  std::vector<std::string> parts;
  for (absl::string_view c : absl::StrSplit(p, '/')) {
    if (c.empty() || c == ".") continue;
    if (c == "..") return absl::InvalidArgumentError(absl::StrCat("upload: relative_path '", p, "' contains '..'"));
    parts.emplace_back(c);
  }
  if (parts.empty()) return absl::InvalidArgumentError(absl::StrCat("upload: relative_path '", p, "' names no file"));
  return absl::StrJoin(parts, "/");
}

bool IsHeaderFile(const std::string& path) {
  const std::string l = absl::AsciiStrToLower(path);
  return absl::EndsWith(l, ".nhdr") || absl::EndsWith(l, ".mhd");
}

// Removes the upload's scratch directory however the call ends.
class ScratchDir {
 public:
  explicit ScratchDir(std::string path) : path_(std::move(path)) {}
  ~ScratchDir() {
    std::error_code ec;
    fs::remove_all(path_, ec);
  }
  const std::string& path() const { return path_; }

 private:
  std::string path_;
};

// The file being received.
struct IncomingFile {
  std::string relative;
  uint64_t size = 0;
  uint64_t received = 0;
  int fd = -1;

  ~IncomingFile() { Close(); }
  void Close() {
    if (fd >= 0) ::close(fd);
    fd = -1;
  }
  absl::Status Finish() {
    if (fd < 0) return absl::OkStatus();
    Close();
    if (received != size) {
      return absl::InvalidArgumentError(absl::StrCat("upload: '", relative, "' ended after ", received, " of the ", size,
                                                     " bytes its header declared"));
    }
    return absl::OkStatus();
  }
};

// IngestRequest.pacs_url: the series is retrieved into a scratch directory under the store
// (removed however the call ends; one a crash leaves goes when the store next opens) and
// loaded from there.
// The host and port a PACS URL connects to (DICOMweb: from the base URL).
std::pair<std::string, int> PacsHostPort(const PacsEndpoint& e) {
  if (e.protocol == PacsEndpoint::Protocol::kDimse) return {e.host, e.port};
  absl::string_view u = e.base_url;
  const bool https = absl::StartsWithIgnoreCase(u, "https://");
  if (auto p = u.find("://"); p != absl::string_view::npos) u.remove_prefix(p + 3);
  u = u.substr(0, u.find('/'));
  if (auto at = u.rfind('@'); at != absl::string_view::npos) u.remove_prefix(at + 1);
  int port = https ? 443 : 80;
  std::string host(u);
  if (!u.empty() && u.front() == '[') {  // [IPv6]:port
    const auto close = u.find(']');
    host = std::string(u.substr(1, close == absl::string_view::npos ? u.size() - 1 : close - 1));
    if (close != absl::string_view::npos && close + 1 < u.size() && u[close + 1] == ':') {
      (void)absl::SimpleAtoi(u.substr(close + 2), &port);
    }
  } else if (auto colon = u.rfind(':'); colon != absl::string_view::npos) {
    host = std::string(u.substr(0, colon));
    (void)absl::SimpleAtoi(u.substr(colon + 1), &port);
  }
  return {host, port};
}

bool PacsAllowed(const std::vector<std::string>& allow, const std::string& host, int port) {
  for (const std::string& entry : allow) {
    std::string pattern = entry;
    int want_port = -1;
    if (auto colon = entry.rfind(':'); colon != std::string::npos && entry.find(']') == std::string::npos &&
                                       std::count(entry.begin(), entry.end(), ':') == 1) {
      pattern = entry.substr(0, colon);
      if (!absl::SimpleAtoi(entry.substr(colon + 1), &want_port)) continue;
    }
    if (want_port >= 0 && want_port != port) continue;
    if (fnmatch(pattern.c_str(), host.c_str(), FNM_CASEFOLD) == 0) return true;
  }
  return false;
}

}  // namespace

absl::Status StudyIngest::CheckRoom(const AddOptions& owner) const {
  if (!owner.quota.limited()) return absl::OkStatus();
  VOXCAST_ASSIGN_OR_RETURN(const OwnerUsage used, store_.Usage(owner.owner));
  // Room for at least one more study of at least one byte.
  return CheckQuota(used, 1, owner.quota);
}

ReadPolicy StudyIngest::Policy(std::vector<std::string> roots, bool plain_data_file_names) const {
  ReadPolicy p;
  p.roots = std::move(roots);
  p.plain_data_file_names = plain_data_file_names;
  p.max_study_bytes = max_study_bytes_;
  return p;
}

absl::StatusOr<Study> StudyIngest::LoadInSlot(const CallLife& life, const std::function<absl::StatusOr<Study>()>& load) {
  {
    std::unique_lock<std::mutex> lock(load_mu_);
    while (loads_running_ >= load_slots_) {
      if (life.cancelled()) return absl::CancelledError("Ingest cancelled while waiting for a load slot");
      if (std::chrono::system_clock::now() >= life.deadline) {
        return absl::DeadlineExceededError(
            absl::StrCat("Ingest: the deadline passed while ", load_slots_, " other studies were being loaded"));
      }
      load_cv_.wait_for(lock, std::chrono::milliseconds(100));
    }
    ++loads_running_;
  }
  absl::StatusOr<Study> study = load();
  {
    std::lock_guard<std::mutex> lock(load_mu_);
    --loads_running_;
  }
  load_cv_.notify_one();
  return study;
}

// The series is retrieved into a scratch directory under the store (removed however the call
// ends; one a crash leaves goes when the store next opens) and loaded from there.
absl::StatusOr<Study> StudyIngest::RetrieveFromPacs(const IngestCall& call, const CallLife& life) {
  if (!call.path.empty()) return absl::InvalidArgumentError("Ingest: give path or pacs_url, not both");
  if (call.study_uid.empty()) return absl::InvalidArgumentError("Ingest: pacs_url needs a study_uid");
  VOXCAST_ASSIGN_OR_RETURN(const PacsEndpoint endpoint, ParsePacsUrl(call.pacs_url));
  const auto [host, port] = PacsHostPort(endpoint);
  if (!PacsAllowed(pacs_allow_, host, port)) {
    return absl::PermissionDeniedError(absl::StrCat("Ingest: PACS ", host, ":", port, " (", endpoint.shown,
                                                    ") is not allowed by the server's --pacs-allow"));
  }
  const ScratchDir dir(absl::StrCat(store_.root(), "/uploads/", RandomHexId()));
  std::error_code ec;
  fs::create_directories(dir.path(), ec);
  if (ec) return absl::InternalError(absl::StrCat(dir.path(), ": cannot create: ", ec.message()));
  PacsOptions options;
  options.cancelled = life.cancelled;
  VOXCAST_ASSIGN_OR_RETURN(const std::string root, CanonicalRoot(dir.path()));
  options.policy = Policy({root}, false);
  return IngestFromPacs({call.pacs_url, call.study_uid, call.series_uid}, dir.path(), options);
}

absl::StatusOr<StoredStudy> StudyIngest::Ingest(const IngestCall& call, const AddOptions& owner, const CallLife& life) {
  // Over quota already: refused before anything is read.
  VOXCAST_RETURN_IF_ERROR(CheckRoom(owner));
  const std::string& path = call.path;
  if (!call.pacs_url.empty()) {
    VOXCAST_ASSIGN_OR_RETURN(Study study, LoadInSlot(life, [&] { return RetrieveFromPacs(call, life); }));
    if (life.cancelled()) return absl::CancelledError("Ingest cancelled by the client");
    return Store(study, call.name.empty() ? call.study_uid : call.name, owner);
  }
  if (path.empty()) return absl::InvalidArgumentError("Ingest: path is empty");
  if (ingest_roots_.empty()) {
    return absl::PermissionDeniedError(
        "Ingest: this server reads no server paths (serve --ingest-root DIR allows a directory); upload the files "
        "instead (voxcast ingest --upload)");
  }
  if (path[0] != '/') return absl::InvalidArgumentError(absl::StrCat("Ingest: path '", path, "' is not absolute"));
  LoadOptions options;
  options.dicom.series_uid = call.series_uid;
  options.policy = Policy(ingest_roots_, false);
  absl::StatusOr<Study> study = LoadInSlot(life, [&] { return LoadStudy(path, options); });
  if (!study.ok()) return AsInputError(study.status(), path);
  if (life.cancelled()) return absl::CancelledError("Ingest cancelled by the client");
  return Store(*study, call.name.empty() ? path : call.name, owner);
}

absl::StatusOr<StoredStudy> StudyIngest::Store(const Study& study, const std::string& name, const AddOptions& owner) {
  AddOptions options = owner;
  // Only within one owner's studies: another owner's copy may be deleted by them, and counts
  // against their quota, not this caller's. A series UID names an acquisition, not its
  // voxels (a reconstruction run again, another subset of its files, another resampling),
  // so the same UID with other voxels is another study, stored as such.
  options.reuse_same_series = true;
  // A thumbnail that cannot be made (it never fails for a study that loaded) is made on
  // first request instead; the study is stored all the same.
  if (absl::StatusOr<std::string> png = MakeThumbnailPng(study); png.ok()) options.derived[kThumbnailName] = *png;
  return store_.Add(study, name, options);
}

absl::StatusOr<std::string> StudyIngest::Thumbnail(const StoredStudy& s, const CallLife& life) {
  const std::string key = DerivedKey(s.id, kThumbnailName);
  absl::StatusOr<std::string> kept = store_.objects().Get(key);
  if (!absl::IsNotFound(kept.status())) return kept;
  VOXCAST_ASSIGN_OR_RETURN(const Study study, LoadInSlot(life, [&] { return store_.LoadOriginal(s.id); }));
  VOXCAST_ASSIGN_OR_RETURN(std::string png, MakeThumbnailPng(study));
  VOXCAST_RETURN_IF_ERROR(store_.objects().Put(key, png));
  // A study deleted meanwhile must not keep an object without a row (its delete may have
  // removed its objects before this one arrived).
  if (absl::IsNotFound(store_.Get(s.id).status())) store_.objects().Delete(key).IgnoreError();
  return png;
}

// ---- Uploads ----------------------------------------------------------------------------------

struct StudyIngest::Upload::State {
  explicit State(std::string dir) : dir(std::move(dir)) {}
  ScratchDir dir;
  std::vector<std::string> files;
  uint64_t declared = 0;
  IncomingFile cur;
};

StudyIngest::Upload::Upload(StudyIngest& ingest, std::unique_ptr<State> state)
    : ingest_(ingest), state_(std::move(state)) {}
StudyIngest::Upload::~Upload() = default;

absl::StatusOr<std::unique_ptr<StudyIngest::Upload>> StudyIngest::BeginUpload(const AddOptions& owner) {
  // Over quota already: refused before a byte is received.
  VOXCAST_RETURN_IF_ERROR(CheckRoom(owner));
  auto state = std::make_unique<Upload::State>(absl::StrCat(store_.root(), "/uploads/", RandomHexId()));
  std::error_code ec;
  fs::create_directories(state->dir.path(), ec);
  if (ec) return absl::InternalError(absl::StrCat(state->dir.path(), ": cannot create: ", ec.message()));
  return std::unique_ptr<Upload>(new Upload(*this, std::move(state)));
}

absl::Status StudyIngest::Upload::File(const std::string& relative_path, uint64_t size) {
  State& st = *state_;
  VOXCAST_RETURN_IF_ERROR(st.cur.Finish());
  VOXCAST_ASSIGN_OR_RETURN(const std::string rel, CleanRelativePath(relative_path));
  if (static_cast<int64_t>(st.files.size()) >= kMaxUploadFiles) {
    return absl::ResourceExhaustedError(absl::StrCat("upload: more than ", kMaxUploadFiles, " files (at '", rel, "')"));
  }
  st.declared += size;
  if (size > kMaxUploadBytes || st.declared > kMaxUploadBytes) {
    return absl::ResourceExhaustedError(absl::StrCat("upload: more than ", kMaxUploadBytes >> 30, " GiB in all (at '", rel, "')"));
  }
  const fs::path target = fs::path(st.dir.path()) / rel;
  std::error_code ec;
  fs::create_directories(target.parent_path(), ec);
  if (ec) {
    return absl::InvalidArgumentError(
        absl::StrCat("upload: cannot place '", rel, "' (a file of that name is in the way): ", ec.message()));
  }
  st.cur.relative = rel;
  st.cur.size = size;
  st.cur.received = 0;
  st.cur.fd = ::open(target.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0600);
  if (st.cur.fd < 0) {
    const int err = errno;
    if (err == EEXIST || err == EISDIR) return absl::InvalidArgumentError(absl::StrCat("upload: '", rel, "' appears twice"));
    return absl::InternalError(absl::StrCat("upload: cannot create '", rel, "': ", std::strerror(err)));
  }
  st.files.push_back(rel);
  return absl::OkStatus();
}

absl::Status StudyIngest::Upload::Data(const std::string& data) {
  State& st = *state_;
  IncomingFile& cur = st.cur;
  if (cur.fd < 0) {
    return absl::InvalidArgumentError(st.files.empty() ? "upload: data before the first file header"
                                                       : absl::StrCat("upload: data after '", st.files.back(),
                                                                      "' had all its bytes"));
  }
  if (data.size() > kMaxChunkBytes) {
    return absl::InvalidArgumentError(absl::StrCat("upload: a chunk of '", cur.relative, "' holds ", data.size(),
                                                   " bytes (at most ", kMaxChunkBytes, ")"));
  }
  if (cur.received + data.size() > cur.size) {
    return absl::InvalidArgumentError(
        absl::StrCat("upload: '", cur.relative, "' has more than the ", cur.size, " bytes its header declared"));
  }
  size_t done = 0;
  while (done < data.size()) {
    const ssize_t n = ::write(cur.fd, data.data() + done, data.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) {
      const int err = errno;
      const absl::StatusCode code = err == ENOSPC ? absl::StatusCode::kResourceExhausted : absl::StatusCode::kInternal;
      return absl::Status(code, absl::StrCat("upload: writing '", cur.relative, "' on the server: ", std::strerror(err)));
    }
    done += static_cast<size_t>(n);
  }
  cur.received += data.size();
  // A file ends with its last byte, so a header may follow at once.
  if (cur.received == cur.size) cur.Close();
  return absl::OkStatus();
}

absl::StatusOr<StoredStudy> StudyIngest::Upload::Finish(std::string name, const std::string& series_uid,
                                                        const AddOptions& owner, const CallLife& life) {
  State& st = *state_;
  VOXCAST_RETURN_IF_ERROR(st.cur.Finish());
  const std::vector<std::string>& files = st.files;
  const std::string& dir = st.dir.path();
  if (files.empty()) return absl::InvalidArgumentError("upload: no files");
  // One file, or the one .nhdr/.mhd header among several (detached data beside it), or else
  // the folder (a DICOM series).
  std::string target = dir, shown = "upload";
  std::vector<std::string> headers;
  for (const std::string& f : files) {
    if (IsHeaderFile(f)) headers.push_back(f);
  }
  if (files.size() == 1) {
    target = absl::StrCat(dir, "/", files[0]);
    shown = files[0];
  } else if (headers.size() == 1) {
    target = absl::StrCat(dir, "/", headers[0]);
    shown = headers[0];
  }
  LoadOptions options;
  options.dicom.series_uid = series_uid;
  // An upload is self-contained: its headers may name only files of the same upload.
  VOXCAST_ASSIGN_OR_RETURN(const std::string root, CanonicalRoot(dir));
  options.policy = ingest_.Policy({root}, /*plain_data_file_names=*/true);
  absl::StatusOr<Study> study = ingest_.LoadInSlot(life, [&] { return LoadStudy(target, options); });
  if (!study.ok()) {
    // Name the client's files, not the server's scratch folder.
    const std::string msg = absl::StrReplaceAll(study.status().message(), {{dir + "/", ""}, {dir, "upload"}});
    return AsInputError(absl::Status(study.status().code(), msg), shown);
  }
  if (life.cancelled()) return absl::CancelledError("Upload cancelled by the client");
  if (name.empty()) name = files.size() == 1 ? files[0] : absl::StrCat("upload of ", files.size(), " files");
  return ingest_.Store(*study, name, owner);
}

}  // namespace voxcast
