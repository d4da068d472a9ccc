#include "server/service/study_service.h"

#include <fcntl.h>
#include <fnmatch.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <filesystem>
#include <set>
#include <string>
#include <vector>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_replace.h"
#include "absl/strings/str_split.h"
#include "common/base/heap.h"
#include "common/base/status_macros.h"
#include "common/volume/volume_io.h"
#include "server/pacs/pacs.h"
#include "server/service/auth.h"
#include "server/service/grpc_status.h"
#include "server/store/random_id.h"

namespace voxcast {

namespace fs = std::filesystem;

v1::Codec ToProtoCodec(StoredCodec c) {
  switch (c) {
    case StoredCodec::kOriginal: return v1::CODEC_ORIGINAL;
    case StoredCodec::kEsw: return v1::CODEC_ESW;
    case StoredCodec::kKeyBlock: return v1::CODEC_KEYBLOCK;
  }
  return v1::CODEC_UNSPECIFIED;
}

const char* ProtoDtype(VoxelType t) {
  switch (t) {
    case VoxelType::kU8: return "uint8";
    case VoxelType::kI16: return "int16";
    case VoxelType::kU16: return "uint16";
    case VoxelType::kF32: return "float32";
  }
  return "";
}

void ToProto(const StoredEncoding& e, v1::Encoding* out) {
  out->set_codec(ToProtoCodec(e.codec));
  for (const auto& [k, v] : e.params) (*out->mutable_params())[k] = v;
  out->set_bytes(e.bytes);
  out->set_compression_ratio(e.compression_ratio);
  out->set_psnr_range_db(e.psnr_range_db);
  out->set_max_abs_err(e.max_abs_err);
  out->set_created_unix_ms(e.created_unix_ms);
  out->set_unavailable(e.unavailable);
}

void ToProto(const StoredStudy& s, v1::StudyInfo* out) {
  out->set_study_id(s.id);
  out->set_name(s.name);
  for (int64_t d : {s.dims.x, s.dims.y, s.dims.z, s.dims.t}) out->add_dims(d);
  for (double v : s.spacing) out->add_spacing(v);
  out->set_dtype(ProtoDtype(s.type));
  out->set_bits_stored(s.bits_stored);
  out->set_modality(s.modality);
  out->set_min(s.min);
  out->set_max(s.max);
  out->set_original_bytes(s.original_bytes);
  out->set_created_unix_ms(s.created_unix_ms);
  for (const StoredEncoding& e : s.encodings) ToProto(e, out->add_encodings());
}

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

absl::StatusOr<Study> RetrieveFromPacs(const StudyStore& store, const v1::IngestRequest& request,
                                       grpc::ServerContext* context, const std::vector<std::string>& allow,
                                       ReadPolicy policy) {
  if (!request.path().empty()) return absl::InvalidArgumentError("Ingest: give path or pacs_url, not both");
  if (request.study_uid().empty()) return absl::InvalidArgumentError("Ingest: pacs_url needs a study_uid");
  VOXCAST_ASSIGN_OR_RETURN(const PacsEndpoint endpoint, ParsePacsUrl(request.pacs_url()));
  const auto [host, port] = PacsHostPort(endpoint);
  if (!PacsAllowed(allow, host, port)) {
    return absl::PermissionDeniedError(absl::StrCat("Ingest: PACS ", host, ":", port, " (", endpoint.shown,
                                                    ") is not allowed by the server's --pacs-allow"));
  }
  const ScratchDir dir(absl::StrCat(store.root(), "/uploads/", RandomHexId()));
  std::error_code ec;
  fs::create_directories(dir.path(), ec);
  if (ec) return absl::InternalError(absl::StrCat(dir.path(), ": cannot create: ", ec.message()));
  PacsOptions options;
  options.cancelled = [context] { return context->IsCancelled(); };
  VOXCAST_ASSIGN_OR_RETURN(const std::string root, CanonicalRoot(dir.path()));
  policy.roots = {root};
  options.policy = policy;
  return IngestFromPacs({request.pacs_url(), request.study_uid(), request.series_uid()}, dir.path(), options);
}

}  // namespace

StudyServiceImpl::StudyServiceImpl(StudyStore& store, const Authorizer* auth) : store_(store), auth_(auth) {}

AddOptions StudyServiceImpl::OwnerOf(const RpcCall& call) {
  AddOptions o;
  if (const std::optional<Principal>& p = call.principal()) {
    o.owner = p->owner;
    o.quota.max_studies = p->max_studies;
    o.quota.max_bytes = p->max_bytes;
  }
  return o;
}

absl::Status StudyServiceImpl::CheckRoom(const AddOptions& owner) const {
  if (!owner.quota.limited()) return absl::OkStatus();
  VOXCAST_ASSIGN_OR_RETURN(const OwnerUsage used, store_.Usage(owner.owner));
  // Room for at least one more study of at least one byte.
  return CheckQuota(used, 1, owner.quota);
}

ReadPolicy StudyServiceImpl::Policy(std::vector<std::string> roots, bool plain_data_file_names) const {
  ReadPolicy p;
  p.roots = std::move(roots);
  p.plain_data_file_names = plain_data_file_names;
  p.max_study_bytes = max_study_bytes_;
  return p;
}

absl::StatusOr<Study> StudyServiceImpl::LoadInSlot(grpc::ServerContext* context,
                                                   const std::function<absl::StatusOr<Study>()>& load) {
  {
    std::unique_lock<std::mutex> lock(load_mu_);
    while (loads_running_ >= load_slots_) {
      if (context->IsCancelled()) return absl::CancelledError("Ingest cancelled while waiting for a load slot");
      if (std::chrono::system_clock::now() >= context->deadline()) {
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

grpc::Status StudyServiceImpl::Ingest(grpc::ServerContext* context, const v1::IngestRequest* request,
                                      v1::StudyInfo* response) {
  return Guarded(auth_, context, "voxcast.v1.StudyService/Ingest", Action::kCreateStudy, std::nullopt,
                 [&](RpcCall& call) {
                   grpc::Status s = DoIngest(context, request, response, OwnerOf(call));
                   ReturnFreedMemory();  // the loaded study is gone; its pages go back
                   if (s.ok()) call.set_study(response->study_id());
                   return s;
                 });
}

grpc::Status StudyServiceImpl::Upload(grpc::ServerContext* context, grpc::ServerReader<v1::UploadChunk>* reader,
                                      v1::StudyInfo* response) {
  // Checked before a byte of the upload is read.
  return Guarded(auth_, context, "voxcast.v1.StudyService/Upload", Action::kCreateStudy, std::nullopt,
                 [&](RpcCall& call) {
                   grpc::Status s = DoUpload(context, reader, response, OwnerOf(call));
                   ReturnFreedMemory();  // the loaded study is gone; its pages go back
                   if (s.ok()) call.set_study(response->study_id());
                   return s;
                 });
}

grpc::Status StudyServiceImpl::DoIngest(grpc::ServerContext* context, const v1::IngestRequest* request,
                                        v1::StudyInfo* response, const AddOptions& owner) {
  // Over quota already: refused before anything is read.
  if (absl::Status q = CheckRoom(owner); !q.ok()) return ToGrpc(q);
  const std::string& path = request->path();
  if (!request->pacs_url().empty()) {
    absl::StatusOr<Study> study =
        LoadInSlot(context, [&] { return RetrieveFromPacs(store_, *request, context, pacs_allow_, Policy({}, false)); });
    if (!study.ok()) return ToGrpc(study.status());
    if (context->IsCancelled()) return grpc::Status(grpc::StatusCode::CANCELLED, "Ingest cancelled by the client");
    absl::StatusOr<StoredStudy> stored =
        store_.Add(*study, request->name().empty() ? request->study_uid() : request->name(), owner);
    if (!stored.ok()) return ToGrpc(stored.status());
    ToProto(*stored, response);
    return grpc::Status::OK;
  }
  if (path.empty()) return ToGrpc(absl::InvalidArgumentError("Ingest: path is empty"));
  if (ingest_roots_.empty()) {
    return ToGrpc(absl::PermissionDeniedError(
        "Ingest: this server reads no server paths (serve --ingest-root DIR allows a directory); upload the files "
        "instead (voxcast ingest --upload)"));
  }
  if (path[0] != '/') {
    return ToGrpc(absl::InvalidArgumentError(absl::StrCat("Ingest: path '", path, "' is not absolute")));
  }
  LoadOptions options;
  options.dicom.series_uid = request->series_uid();
  options.policy = Policy(ingest_roots_, false);
  absl::StatusOr<Study> study = LoadInSlot(context, [&] { return LoadStudy(path, options); });
  if (!study.ok()) return ToGrpc(AsInputError(study.status(), path));
  if (context->IsCancelled()) return grpc::Status(grpc::StatusCode::CANCELLED, "Ingest cancelled by the client");
  absl::StatusOr<StoredStudy> stored = store_.Add(*study, request->name().empty() ? path : request->name(), owner);
  if (!stored.ok()) return ToGrpc(stored.status());
  ToProto(*stored, response);
  return grpc::Status::OK;
}

grpc::Status StudyServiceImpl::DoUpload(grpc::ServerContext* context, grpc::ServerReader<v1::UploadChunk>* reader,
                                        v1::StudyInfo* response, const AddOptions& owner) {
  // Over quota already: refused before a byte is received.
  if (absl::Status q = CheckRoom(owner); !q.ok()) return ToGrpc(q);
  const ScratchDir dir(absl::StrCat(store_.root(), "/uploads/", RandomHexId()));
  std::error_code ec;
  fs::create_directories(dir.path(), ec);
  if (ec) return ToGrpc(absl::InternalError(absl::StrCat(dir.path(), ": cannot create: ", ec.message())));

  std::string name, series_uid;
  std::vector<std::string> files;
  uint64_t declared = 0;
  IncomingFile cur;
  v1::UploadChunk chunk;
  for (bool first = true; reader->Read(&chunk); first = false) {
    if (context->IsCancelled()) return grpc::Status(grpc::StatusCode::CANCELLED, "Upload cancelled by the client");
    if (first) {
      name = chunk.name();
      series_uid = chunk.series_uid();
    }
    switch (chunk.kind_case()) {
      case v1::UploadChunk::kFile: {
        if (auto s = cur.Finish(); !s.ok()) return ToGrpc(s);
        absl::StatusOr<std::string> rel = CleanRelativePath(chunk.file().relative_path());
        if (!rel.ok()) return ToGrpc(rel.status());
        if (static_cast<int64_t>(files.size()) >= kMaxUploadFiles) {
          return ToGrpc(absl::ResourceExhaustedError(
              absl::StrCat("upload: more than ", kMaxUploadFiles, " files (at '", *rel, "')")));
        }
        declared += chunk.file().size();
        if (chunk.file().size() > kMaxUploadBytes || declared > kMaxUploadBytes) {
          return ToGrpc(absl::ResourceExhaustedError(absl::StrCat("upload: more than ", kMaxUploadBytes >> 30,
                                                                  " GiB in all (at '", *rel, "')")));
        }
        const fs::path target = fs::path(dir.path()) / *rel;
        fs::create_directories(target.parent_path(), ec);
        if (ec) {
          return ToGrpc(absl::InvalidArgumentError(
              absl::StrCat("upload: cannot place '", *rel, "' (a file of that name is in the way): ", ec.message())));
        }
        cur.relative = *rel;
        cur.size = chunk.file().size();
        cur.received = 0;
        cur.fd = ::open(target.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0600);
        if (cur.fd < 0) {
          const int err = errno;
          if (err == EEXIST || err == EISDIR) {
            return ToGrpc(absl::InvalidArgumentError(absl::StrCat("upload: '", *rel, "' appears twice")));
          }
          return ToGrpc(absl::InternalError(absl::StrCat("upload: cannot create '", *rel, "': ", std::strerror(err))));
        }
        files.push_back(*rel);
        break;
      }
      case v1::UploadChunk::kData: {
        const std::string& data = chunk.data();
        if (cur.fd < 0) {
          return ToGrpc(absl::InvalidArgumentError(
              files.empty() ? "upload: data before the first file header"
                            : absl::StrCat("upload: data after '", files.back(), "' had all its bytes")));
        }
        if (data.size() > kMaxChunkBytes) {
          return ToGrpc(absl::InvalidArgumentError(absl::StrCat("upload: a chunk of '", cur.relative, "' holds ",
                                                                data.size(), " bytes (at most ", kMaxChunkBytes, ")")));
        }
        if (cur.received + data.size() > cur.size) {
          return ToGrpc(absl::InvalidArgumentError(absl::StrCat("upload: '", cur.relative, "' has more than the ",
                                                                cur.size, " bytes its header declared")));
        }
        size_t done = 0;
        while (done < data.size()) {
          const ssize_t n = ::write(cur.fd, data.data() + done, data.size() - done);
          if (n < 0 && errno == EINTR) continue;
          if (n <= 0) {
            const int err = errno;
            absl::Status s = err == ENOSPC ? absl::ResourceExhaustedError("") : absl::InternalError("");
            return ToGrpc(absl::Status(s.code(), absl::StrCat("upload: writing '", cur.relative,
                                                              "' on the server: ", std::strerror(err))));
          }
          done += static_cast<size_t>(n);
        }
        cur.received += data.size();
        // A file ends with its last byte, so a header may follow at once.
        if (cur.received == cur.size) cur.Close();
        break;
      }
      case v1::UploadChunk::KIND_NOT_SET:
        if (!first) return ToGrpc(absl::InvalidArgumentError("upload: a chunk after the first holds neither file nor data"));
        break;
    }
  }
  if (context->IsCancelled()) return grpc::Status(grpc::StatusCode::CANCELLED, "Upload cancelled by the client");
  if (auto s = cur.Finish(); !s.ok()) return ToGrpc(s);
  if (files.empty()) return ToGrpc(absl::InvalidArgumentError("upload: no files"));

  // One file, or the one .nhdr/.mhd header among several (detached data beside it), or else
  // the folder (a DICOM series).
  std::string target = dir.path(), shown = "upload";
  std::vector<std::string> headers;
  for (const std::string& f : files) {
    if (IsHeaderFile(f)) headers.push_back(f);
  }
  if (files.size() == 1) {
    target = absl::StrCat(dir.path(), "/", files[0]);
    shown = files[0];
  } else if (headers.size() == 1) {
    target = absl::StrCat(dir.path(), "/", headers[0]);
    shown = headers[0];
  }
  LoadOptions options;
  options.dicom.series_uid = series_uid;
  // An upload is self-contained: its headers may name only files of the same upload.
  absl::StatusOr<std::string> root = CanonicalRoot(dir.path());
  if (!root.ok()) return ToGrpc(root.status());
  options.policy = Policy({*root}, /*plain_data_file_names=*/true);
  absl::StatusOr<Study> study = LoadInSlot(context, [&] { return LoadStudy(target, options); });
  if (!study.ok()) {
    // Name the client's files, not the server's scratch folder.
    const std::string msg = absl::StrReplaceAll(study.status().message(), {{dir.path() + "/", ""}, {dir.path(), "upload"}});
    return ToGrpc(AsInputError(absl::Status(study.status().code(), msg), shown));
  }
  if (context->IsCancelled()) return grpc::Status(grpc::StatusCode::CANCELLED, "Upload cancelled by the client");
  if (name.empty()) name = files.size() == 1 ? files[0] : absl::StrCat("upload of ", files.size(), " files");
  absl::StatusOr<StoredStudy> stored = store_.Add(*study, name, owner);
  if (!stored.ok()) return ToGrpc(stored.status());
  ToProto(*stored, response);
  return grpc::Status::OK;
}

// A page token is the created_unix_ms of the last study returned; the store makes those
// strictly increasing, so the next page starts at the first study created after it, whether
// or not that study still exists.
grpc::Status StudyServiceImpl::ListStudies(grpc::ServerContext* context, const v1::ListStudiesRequest* request,
                                           v1::ListStudiesResponse* response) {
  return Guarded(auth_, context, "voxcast.v1.StudyService/ListStudies", Action::kListStudies, std::nullopt,
                 [&](RpcCall& call) -> grpc::Status {
    if (request->page_size() < 0) {
      return ToGrpc(absl::InvalidArgumentError(absl::StrCat("ListStudies: page_size ", request->page_size(), " < 0")));
    }
    int64_t after = 0;
    if (!request->page_token().empty() && !absl::SimpleAtoi(request->page_token(), &after)) {
      return ToGrpc(absl::InvalidArgumentError(
          absl::StrCat("ListStudies: page_token '", request->page_token(), "' is not one this server gave")));
    }
    absl::StatusOr<std::vector<StoredStudy>> listed = store_.List();
    if (!listed.ok()) return ToGrpc(listed.status());
    // Only the studies the caller may see, before paging (a page token is a creation time,
    // so pages of the filtered list stay consistent).
    std::vector<StoredStudy> all;
    for (StoredStudy& s : *listed) {
      if (call.CanSee(s.id)) all.push_back(std::move(s));
    }
    size_t start = 0;
    if (!request->page_token().empty()) {
      auto it = std::find_if(all.begin(), all.end(), [&](const StoredStudy& s) { return s.created_unix_ms > after; });
      start = static_cast<size_t>(it - all.begin());
    }
    const size_t n = all.size();
    const size_t end = request->page_size() == 0 ? n : std::min(n, start + static_cast<size_t>(request->page_size()));
    for (size_t i = start; i < end; ++i) ToProto(all[i], response->add_studies());
    if (end < n && end > start) {
      response->set_next_page_token(absl::StrCat(all[end - 1].created_unix_ms));
    }
    return grpc::Status::OK;
  });
}

grpc::Status StudyServiceImpl::GetStudy(grpc::ServerContext* context, const v1::GetStudyRequest* request,
                                        v1::StudyInfo* response) {
  return Guarded(auth_, context, "voxcast.v1.StudyService/GetStudy", Action::kReadStudy, request->study_id(),
                 [&](RpcCall&) -> grpc::Status {
    if (request->study_id().empty()) return ToGrpc(absl::InvalidArgumentError("GetStudy: study_id is empty"));
    absl::StatusOr<StoredStudy> s = store_.Get(request->study_id());
    if (!s.ok()) return ToGrpc(s.status());
    ToProto(*s, response);
    return grpc::Status::OK;
  });
}

grpc::Status StudyServiceImpl::DeleteStudy(grpc::ServerContext* context, const v1::DeleteStudyRequest* request,
                                           v1::DeleteStudyResponse*) {
  return Guarded(auth_, context, "voxcast.v1.StudyService/DeleteStudy", Action::kWriteStudy, request->study_id(),
                 [&](RpcCall&) -> grpc::Status {
    if (request->study_id().empty()) return ToGrpc(absl::InvalidArgumentError("DeleteStudy: study_id is empty"));
    return ToGrpc(store_.Delete(request->study_id()));
  });
}

}  // namespace voxcast
