// StudyStore over a directory tree and a catalog (study_store.h, catalog.h).
//
// This file owns the files; the catalog (SQLite or PostgreSQL) owns the rows. File I/O
// happens outside the catalog's connection lock: a large Add does not stall Get and List.
//
// Crash safety, step by step:
//   Add:         mkdir studies/ID -> fsync studies/ -> write .tmp-original-*.nrrd (fsynced)
//                -> rename to original.nrrd -> fsync studies/ID -> commit the rows.
//                A crash before the commit leaves a directory without a row: Open removes it.
//   AddEncoding: write .tmp-CODEC-* (fsynced) -> rename to CODEC's file -> fsync the study
//                directory -> commit the row (the old row of that codec is replaced in the
//                same transaction). A crash between rename and commit leaves a valid file
//                under the previous row's name (or an unreferenced one, which Open removes).
//   Delete:      commit the row's removal -> remove the directory. A crash in between leaves
//                an orphan directory: Open removes it.
//
// The sweep of leftovers: with SQLite only an opener alone on the root (an exclusive flock)
// sweeps, and then everything; with PostgreSQL the root is shared by replicas on several
// machines, which flock cannot see, so one replica at a time sweeps (an advisory lock) and
// only what is older than kSharedSweepAge, which no write in progress is.
#include "server/store/study_store.h"

#include <fcntl.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <filesystem>
#include <map>
#include <set>
#include <utility>

#include <nlohmann/json.hpp>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "common/volume/nrrd.h"
#include "common/volume/volume_io.h"
#include "server/store/catalog.h"
#include "server/store/random_id.h"

namespace voxcast {

namespace fs = std::filesystem;
using store_internal::Catalog;
using store_internal::FileNameOf;
using store_internal::NoSuchStudy;

const char* StoredCodecName(StoredCodec c) {
  switch (c) {
    case StoredCodec::kOriginal: return "original";
    case StoredCodec::kEsw: return "esw";
    case StoredCodec::kKeyBlock: return "keyblock";
  }
  return "?";
}

const StoredEncoding* StoredStudy::Find(StoredCodec codec) const {
  for (const StoredEncoding& e : encodings) {
    if (e.codec == codec) return &e;
  }
  return nullptr;
}

const StoredEncoding* StoredStudy::Newest(bool compressed_only) const {
  // `encodings` is in creation order after the original: the last compressed one is newest.
  for (auto it = encodings.rbegin(); it != encodings.rend(); ++it) {
    if (it->codec != StoredCodec::kOriginal) return &*it;
  }
  return compressed_only ? nullptr : Find(StoredCodec::kOriginal);
}

namespace store_internal {

int64_t NowUnixMs() {
  return std::chrono::duration_cast<std::chrono::milliseconds>(std::chrono::system_clock::now().time_since_epoch())
      .count();
}

std::string FileNameOf(StoredCodec c) {
  switch (c) {
    case StoredCodec::kOriginal: return "original.nrrd";
    case StoredCodec::kEsw: return "esw.esw";
    case StoredCodec::kKeyBlock: return "keyblock.kbk";
  }
  return "unknown";
}

bool ParseCodec(const std::string& name, StoredCodec& out) {
  for (StoredCodec c : {StoredCodec::kOriginal, StoredCodec::kEsw, StoredCodec::kKeyBlock}) {
    if (name == StoredCodecName(c)) {
      out = c;
      return true;
    }
  }
  return false;
}

absl::Status NoSuchStudy(const std::string& id) {
  return absl::NotFoundError(absl::StrCat("study '", id, "' not found"));
}

std::string ParamsToJson(const std::map<std::string, std::string>& params) { return nlohmann::json(params).dump(); }

absl::Status ParamsFromJson(const std::string& json, absl::string_view what, std::map<std::string, std::string>& out) {
  const nlohmann::json params = nlohmann::json::parse(json, nullptr, /*allow_exceptions=*/false);
  if (!params.is_object()) return absl::DataLossError(absl::StrCat(what, " are not a JSON object"));
  for (const auto& [k, v] : params.items()) out[k] = v.is_string() ? v.get<std::string>() : v.dump();
  return absl::OkStatus();
}

}  // namespace store_internal

namespace {

// Names of files being written; the sweep removes whatever still carries it.
constexpr char kTmpPrefix[] = ".tmp-";
constexpr char kLockFile[] = ".lock";
// With a shared catalog, leftovers younger than this may be another replica's write in
// progress (an Add, an encode, an upload): the sweep leaves them.
constexpr auto kSharedSweepAge = std::chrono::hours(1);

// Ids the store hands out are [0-9a-f]; anything that could leave studies/ is refused
// before it reaches a path.
bool IsWellFormedId(const std::string& id) {
  if (id.empty() || id.size() > 64) return false;
  for (char c : id) {
    if (!((c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '-')) return false;
  }
  return true;
}

absl::Status ErrnoStatus(int err, const std::string& path, absl::string_view what) {
  const std::string msg = absl::StrCat(path, ": ", what, ": ", std::strerror(err));
  switch (err) {
    case ENOENT: return absl::NotFoundError(msg);
    case EACCES:
    case EPERM:
    case EROFS: return absl::PermissionDeniedError(msg);
    case ENOSPC:
    case EDQUOT: return absl::ResourceExhaustedError(msg);
    default: return absl::InternalError(msg);
  }
}

absl::Status Annotate(const absl::Status& s, absl::string_view prefix) {
  if (s.ok()) return s;
  return absl::Status(s.code(), absl::StrCat(prefix, ": ", s.message()));
}

// `s`, prefixed by `prefix` unless its message already names study `id`.
absl::Status AboutStudy(const absl::Status& s, const std::string& id, absl::string_view prefix) {
  if (s.ok() || absl::StrContains(s.message(), id)) return s;
  return Annotate(s, prefix);
}

absl::Status FsyncDir(const std::string& dir) {
  const int fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd < 0) return ErrnoStatus(errno, dir, "cannot open directory");
  const int rc = ::fsync(fd);
  const int err = errno;
  ::close(fd);
  if (rc != 0) return ErrnoStatus(err, dir, "fsync failed");
  return absl::OkStatus();
}

// `bytes` as `dir`/`name`: written to a temporary name in `dir`, fsynced, renamed, and the
// directory fsynced, so `name` holds either the old file or all of the new one.
absl::Status WriteFileDurably(const std::string& dir, const std::string& name, const std::string& bytes) {
  const std::string tmp = absl::StrCat(dir, "/", kTmpPrefix, name, "-", RandomHexId(4));
  const std::string path = absl::StrCat(dir, "/", name);
  const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644);
  if (fd < 0) return ErrnoStatus(errno, tmp, "cannot create");
  auto fail = [&](absl::string_view what) {
    const int err = errno;
    ::close(fd);
    ::unlink(tmp.c_str());
    return ErrnoStatus(err, tmp, what);
  };
  size_t done = 0;
  while (done < bytes.size()) {
    const ssize_t n = ::write(fd, bytes.data() + done, bytes.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) return fail("write failed");
    done += static_cast<size_t>(n);
  }
  if (::fsync(fd) != 0) return fail("fsync failed");
  if (::close(fd) != 0) {
    const int err = errno;
    ::unlink(tmp.c_str());
    return ErrnoStatus(err, tmp, "close failed");
  }
  if (std::rename(tmp.c_str(), path.c_str()) != 0) {
    const int err = errno;
    ::unlink(tmp.c_str());
    return ErrnoStatus(err, path, "cannot rename into place");
  }
  return FsyncDir(dir);
}

// The newest modification time of `p` and, for a directory, of everything under it (a
// write in progress deep in an upload touches only its own directory).
fs::file_time_type NewestMtime(const fs::path& p) {
  std::error_code ec;
  fs::file_time_type newest = fs::last_write_time(p, ec);
  if (ec) return fs::file_time_type::max();  // cannot tell: treat as fresh
  if (fs::is_directory(fs::symlink_status(p, ec))) {
    for (auto it = fs::recursive_directory_iterator(p, ec); !ec && it != fs::recursive_directory_iterator();
         it.increment(ec)) {
      const fs::file_time_type t = fs::last_write_time(it->path(), ec);
      if (ec) return fs::file_time_type::max();
      newest = std::max(newest, t);
    }
  }
  return newest;
}

class FileStudyStore final : public StudyStore {
 public:
  FileStudyStore(std::string root, std::unique_ptr<Catalog> catalog, int lock_fd)
      : StudyStore(std::move(root)), catalog_(std::move(catalog)), lock_fd_(lock_fd) {}
  ~FileStudyStore() override {
    catalog_.reset();
    if (lock_fd_ >= 0) ::close(lock_fd_);  // releases the flock
  }

  Catalog& catalog() { return *catalog_; }

  // Removes what a crash can leave behind: temporaries, study directories without a row,
  // encoding files without a row, the upload scratch folder. `min_age` > 0: only what was
  // last modified longer ago than that (the root is shared with writers elsewhere).
  absl::Status Clean(fs::file_time_type::duration min_age) {
    VOXCAST_ASSIGN_OR_RETURN(auto files, catalog_->Files());
    const fs::file_time_type cutoff = fs::file_time_type::clock::now() - min_age;
    auto stale = [&](const fs::path& p) { return min_age.count() == 0 || NewestMtime(p) < cutoff; };
    std::error_code ec;
    const fs::path uploads = fs::path(root_) / "uploads";
    if (min_age.count() == 0) {
      fs::remove_all(uploads, ec);
      if (ec) return absl::InternalError(absl::StrCat(uploads.string(), ": cannot remove: ", ec.message()));
    } else {
      for (const fs::directory_entry& e : fs::directory_iterator(uploads, ec)) {
        if (stale(e.path())) fs::remove_all(e.path(), ec);
      }
      ec.clear();
    }
    for (const fs::directory_entry& e : fs::directory_iterator(root_, ec)) {
      const std::string n = e.path().filename().string();
      if (absl::StartsWith(n, kTmpPrefix) && stale(e.path())) fs::remove_all(e.path(), ec);
    }
    const std::set<std::string> encoding_files = {FileNameOf(StoredCodec::kEsw), FileNameOf(StoredCodec::kKeyBlock)};
    const fs::path studies = fs::path(root_) / "studies";
    for (const fs::directory_entry& e : fs::directory_iterator(studies, ec)) {
      const std::string n = e.path().filename().string();
      auto it = files.find(n);
      if (!e.is_directory(ec) || it == files.end()) {
        if (!stale(e.path())) continue;  // perhaps another replica's Add before its commit
        fs::remove_all(e.path(), ec);    // a temporary, or a study whose row never committed
        if (ec) return absl::InternalError(absl::StrCat(e.path().string(), ": cannot remove: ", ec.message()));
        continue;
      }
      for (const fs::directory_entry& f : fs::directory_iterator(e.path(), ec)) {
        const std::string fn = f.path().filename().string();
        if ((absl::StartsWith(fn, kTmpPrefix) || (encoding_files.count(fn) && !it->second.count(fn))) &&
            stale(f.path())) {
          fs::remove_all(f.path(), ec);
        }
      }
    }
    if (ec) return absl::InternalError(absl::StrCat(studies.string(), ": cleaning failed: ", ec.message()));
    return absl::OkStatus();
  }

  absl::StatusOr<StoredStudy> Add(const Study& study, const std::string& name) override {
    if (study.dims().t <= 0 || study.dims().VoxelsPerFrame() <= 0) {
      return absl::InvalidArgumentError(absl::StrCat("cannot store '", name, "': the study is empty"));
    }
    // A fresh id whose directory this call creates (mkdir is the claim).
    std::string id, dir;
    for (int attempt = 0;; ++attempt) {
      if (attempt == 8) return absl::InternalError("could not draw an unused study id");
      id = RandomHexId();
      dir = StudyDir(id);
      if (::mkdir(dir.c_str(), 0755) != 0) {
        if (errno == EEXIST) continue;
        return ErrnoStatus(errno, dir, "cannot create the study directory");
      }
      absl::StatusOr<bool> taken = catalog_->HasStudy(id);
      if (taken.ok() && !*taken) break;
      ::rmdir(dir.c_str());
      if (!taken.ok()) return Annotate(taken.status(), "checking a new study id");
    }
    auto fail = [&](const absl::Status& s) {
      std::error_code ec;
      fs::remove_all(dir, ec);
      return s;
    };
    const std::string what = absl::StrCat("study ", id, " ('", name, "')");
    if (auto s = FsyncDir(StudiesDir()); !s.ok()) return fail(Annotate(s, what));

    // WriteNrrd renames its own temporary into place but does not sync the directory; a
    // second temporary name keeps "original.nrrd" for a complete, durable file only.
    const std::string tmp = absl::StrCat(dir, "/", kTmpPrefix, "original-", RandomHexId(4), ".nrrd");
    const std::string path = absl::StrCat(dir, "/", FileNameOf(StoredCodec::kOriginal));
    if (auto s = WriteNrrd(study, tmp); !s.ok()) return fail(Annotate(s, absl::StrCat(what, ": writing original.nrrd")));
    if (std::rename(tmp.c_str(), path.c_str()) != 0) return fail(ErrnoStatus(errno, path, "cannot rename into place"));
    if (auto s = FsyncDir(dir); !s.ok()) return fail(Annotate(s, what));
    std::error_code ec;
    const uint64_t file_bytes = fs::file_size(path, ec);
    if (ec) return fail(absl::InternalError(absl::StrCat(path, ": cannot stat: ", ec.message())));

    StoredStudy out;
    out.id = id;
    out.name = name;
    out.dims = study.dims();
    out.spacing = study.spacing;
    out.type = study.type();
    out.bits_stored = study.bits_stored > 0 ? study.bits_stored : static_cast<int>(8 * VoxelSize(study.type()));
    out.modality = study.modality;
    std::tie(out.min, out.max) = study.StoredRange();
    out.original_bytes = study.TotalBytes();
    out.dir = dir;
    StoredEncoding original;
    original.codec = StoredCodec::kOriginal;
    original.path = path;
    original.bytes = file_bytes;
    original.compression_ratio = file_bytes ? static_cast<double>(out.original_bytes) / file_bytes : 1.0;
    out.encodings.push_back(std::move(original));
    // The creation time is taken inside the catalog's write transaction (catalog.h).
    if (auto s = catalog_->InsertStudy(out); !s.ok()) return fail(AboutStudy(s, id, absl::StrCat("adding ", what)));
    return out;
  }

  absl::StatusOr<StoredStudy> Get(const std::string& id) const override {
    if (!IsWellFormedId(id)) return NoSuchStudy(id);
    absl::StatusOr<std::vector<StoredStudy>> v = catalog_->Query(id);
    if (!v.ok()) return AboutStudy(v.status(), id, absl::StrCat("reading study ", id));
    if (v->empty()) return NoSuchStudy(id);
    return std::move((*v)[0]);
  }

  absl::StatusOr<std::vector<StoredStudy>> List() const override {
    absl::StatusOr<std::vector<StoredStudy>> v = catalog_->Query("");
    if (!v.ok()) return Annotate(v.status(), "listing studies");
    return v;
  }

  absl::Status Delete(const std::string& id) override {
    if (!IsWellFormedId(id)) return NoSuchStudy(id);
    if (absl::Status s = catalog_->DeleteStudy(id); !s.ok()) return AboutStudy(s, id, absl::StrCat("deleting study ", id));
    // The study is gone once its row is; a directory left by a failure here is an orphan
    // the next Open removes, so the delete still succeeded.
    std::error_code ec;
    fs::remove_all(StudyDir(id), ec);
    return absl::OkStatus();
  }

  absl::StatusOr<StoredEncoding> AddEncoding(const std::string& id, StoredEncoding e,
                                             const std::string& file_bytes) override {
    if (e.codec == StoredCodec::kOriginal) {
      return absl::InvalidArgumentError(absl::StrCat("study ", id, ": the original is written by Add, not AddEncoding"));
    }
    VOXCAST_RETURN_IF_ERROR(Get(id).status());
    const std::string dir = StudyDir(id);
    const std::string name = FileNameOf(e.codec);
    const std::string what = absl::StrCat("study ", id, ": ", name);
    e.path = absl::StrCat(dir, "/", name);
    e.bytes = file_bytes.size();
    if (e.created_unix_ms == 0) e.created_unix_ms = store_internal::NowUnixMs();
    absl::Status s = catalog_->ReplaceEncoding(id, e, [&]() -> absl::Status {
      if (auto w = WriteFileDurably(dir, name, file_bytes); !w.ok()) {
        if (w.code() == absl::StatusCode::kNotFound) return NoSuchStudy(id);  // deleted meanwhile
        return Annotate(w, what);
      }
      return absl::OkStatus();
    });
    if (!s.ok()) return AboutStudy(s, id, what);
    return e;
  }

  absl::StatusOr<Study> LoadOriginal(const std::string& id) const override {
    VOXCAST_ASSIGN_OR_RETURN(StoredStudy s, Get(id));
    const StoredEncoding* o = s.Find(StoredCodec::kOriginal);
    if (!o) return absl::DataLossError(absl::StrCat("study ", id, ": the catalog has no original"));
    absl::StatusOr<Study> study = LoadStudy(o->path);
    if (!study.ok()) return Annotate(study.status(), absl::StrCat("study ", id, ": loading the original"));
    return study;
  }

 private:
  std::string StudiesDir() const { return root_ + "/studies"; }
  std::string StudyDir(const std::string& id) const { return absl::StrCat(root_, "/studies/", id); }

  std::unique_ptr<Catalog> catalog_;
  int lock_fd_;  // SQLite: the shared flock on ROOT/.lock; -1 with PostgreSQL
};

// Creates ROOT/studies and returns ROOT's absolute path.
absl::StatusOr<std::string> PrepareRoot(const std::string& root) {
  if (root.empty()) return absl::InvalidArgumentError("the store needs a root directory");
  std::error_code ec;
  fs::create_directories(fs::path(root) / "studies", ec);
  if (ec) return absl::PermissionDeniedError(absl::StrCat(root, ": cannot create the store: ", ec.message()));
  const std::string abs = fs::weakly_canonical(fs::absolute(root), ec).string();
  if (ec) return absl::InternalError(absl::StrCat(root, ": cannot resolve: ", ec.message()));
  return abs;
}

absl::StatusOr<std::unique_ptr<StudyStore>> OpenWithSqlite(const std::string& abs) {
  // Several server processes may share one store on one node (replicas over one volume;
  // SQLite's WAL lets them all read and write the catalog). Each holds a shared lock on the
  // store's lock file while it is open; only an opener that can take the lock exclusively -
  // no one else has the store open - sweeps leftovers, so the sweep never deletes another
  // process's files in progress. The lock goes with the file descriptor (also when the
  // process dies).
  const std::string lock_path = abs + "/" + kLockFile;
  const int lock_fd = ::open(lock_path.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (lock_fd < 0) return ErrnoStatus(errno, lock_path, "cannot open the store's lock file");
  bool alone = ::flock(lock_fd, LOCK_EX | LOCK_NB) == 0;
  if (!alone && errno != EWOULDBLOCK) {
    const int err = errno;
    ::close(lock_fd);
    return ErrnoStatus(err, lock_path, "cannot lock");
  }
  if (!alone && ::flock(lock_fd, LOCK_SH) != 0) {  // waits out another opener's sweep
    const int err = errno;
    ::close(lock_fd);
    return ErrnoStatus(err, lock_path, "cannot lock");
  }
  absl::StatusOr<std::unique_ptr<Catalog>> catalog =
      store_internal::OpenSqliteCatalog(abs + "/catalog.sqlite", abs + "/studies");
  if (!catalog.ok()) {
    ::close(lock_fd);
    return catalog.status();
  }
  auto store = std::make_unique<FileStudyStore>(abs, *std::move(catalog), lock_fd);
  if (alone) {
    VOXCAST_RETURN_IF_ERROR(store->Clean(fs::file_time_type::duration::zero()));
    if (::flock(lock_fd, LOCK_SH) != 0) return ErrnoStatus(errno, lock_path, "cannot share the lock");
  }
  return std::unique_ptr<StudyStore>(std::move(store));
}

absl::StatusOr<std::unique_ptr<StudyStore>> OpenWithPostgres(const std::string& abs, const std::string& url) {
  VOXCAST_ASSIGN_OR_RETURN(std::unique_ptr<Catalog> catalog,
                           store_internal::OpenPostgresCatalog(url, abs + "/studies"));
  auto store = std::make_unique<FileStudyStore>(abs, std::move(catalog), -1);
  FileStudyStore* s = store.get();
  VOXCAST_RETURN_IF_ERROR(s->catalog().SweepExclusively([s] {
    return s->Clean(std::chrono::duration_cast<fs::file_time_type::duration>(kSharedSweepAge));
  }));
  return std::unique_ptr<StudyStore>(std::move(store));
}

}  // namespace

absl::StatusOr<std::unique_ptr<StudyStore>> StudyStore::Open(const std::string& root) {
  return Open(root, StoreOptions());
}

absl::StatusOr<std::unique_ptr<StudyStore>> StudyStore::Open(const std::string& root, const StoreOptions& options) {
  VOXCAST_ASSIGN_OR_RETURN(const std::string abs, PrepareRoot(root));
  if (options.catalog_url.empty()) return OpenWithSqlite(abs);
  return OpenWithPostgres(abs, options.catalog_url);
}

}  // namespace voxcast
