// StudyStore over a directory tree and an SQLite catalog (study_store.h).
//
// The catalog is one SQLite connection guarded by `db_mu_` (SQLite's own locking is not
// relied on), in WAL mode with synchronous=FULL, so a committed row survives a power cut.
// File I/O happens outside that mutex: a large Add does not stall Get and List.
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
#include "server/store/study_store.h"

#include <fcntl.h>
#include <sqlite3.h>
#include <sys/file.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <cstring>
#include <filesystem>
#include <map>
#include <mutex>
#include <set>
#include <utility>

#include <nlohmann/json.hpp>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "common/volume/nrrd.h"
#include "common/volume/volume_io.h"
#include "server/store/random_id.h"

namespace voxcast {

namespace fs = std::filesystem;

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

namespace {

// Catalog schema, kept in PRAGMA user_version. Version 1: tables `studies` and `encodings`.
constexpr int kSchemaVersion = 1;
// Names of files being written; Open removes whatever still carries it.
constexpr char kTmpPrefix[] = ".tmp-";
constexpr char kLockFile[] = ".lock";

const char kSchema[] = R"sql(
CREATE TABLE studies (
  seq INTEGER PRIMARY KEY AUTOINCREMENT,  -- insertion order = creation order
  id TEXT NOT NULL UNIQUE,
  name TEXT NOT NULL,
  dim_x INTEGER NOT NULL, dim_y INTEGER NOT NULL, dim_z INTEGER NOT NULL, dim_t INTEGER NOT NULL,
  spacing_x REAL NOT NULL, spacing_y REAL NOT NULL, spacing_z REAL NOT NULL,
  voxel_type TEXT NOT NULL,               -- VoxelTypeName: u8 i16 u16 f32
  bits_stored INTEGER NOT NULL,
  modality TEXT NOT NULL,
  min_value REAL NOT NULL, max_value REAL NOT NULL,
  original_bytes INTEGER NOT NULL,
  created_unix_ms INTEGER NOT NULL);
CREATE TABLE encodings (
  seq INTEGER PRIMARY KEY AUTOINCREMENT,  -- insertion order; a replacement gets a new one
  study_id TEXT NOT NULL REFERENCES studies(id) ON DELETE CASCADE,
  codec TEXT NOT NULL,                    -- StoredCodecName
  params TEXT NOT NULL,                   -- JSON object of encoder flags
  file TEXT NOT NULL,                     -- name inside the study's directory
  bytes INTEGER NOT NULL,
  compression_ratio REAL NOT NULL,
  psnr_range_db REAL NOT NULL,
  max_abs_err REAL NOT NULL,
  created_unix_ms INTEGER NOT NULL,
  UNIQUE (study_id, codec));
)sql";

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

// Ids the store hands out are [0-9a-f]; anything that could leave studies/ is refused
// before it reaches a path.
bool IsWellFormedId(const std::string& id) {
  if (id.empty() || id.size() > 64) return false;
  for (char c : id) {
    if (!((c >= 'a' && c <= 'z') || (c >= '0' && c <= '9') || c == '-')) return false;
  }
  return true;
}

absl::Status NoSuchStudy(const std::string& id) {
  return absl::NotFoundError(absl::StrCat("study '", id, "' not found"));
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

// One prepared statement; finalized when it goes out of scope.
class Statement {
 public:
  Statement(sqlite3* db, const char* sql) { rc_ = sqlite3_prepare_v2(db, sql, -1, &s_, nullptr); }
  ~Statement() { sqlite3_finalize(s_); }
  Statement(const Statement&) = delete;
  Statement& operator=(const Statement&) = delete;

  bool ok() const { return rc_ == SQLITE_OK; }
  Statement& Bind(int i, const std::string& v) {
    if (ok()) rc_ = sqlite3_bind_text(s_, i, v.data(), static_cast<int>(v.size()), SQLITE_TRANSIENT);
    return *this;
  }
  Statement& Bind(int i, int64_t v) {
    if (ok()) rc_ = sqlite3_bind_int64(s_, i, v);
    return *this;
  }
  Statement& Bind(int i, double v) {
    if (ok()) rc_ = sqlite3_bind_double(s_, i, v);
    return *this;
  }
  // SQLITE_ROW, SQLITE_DONE or an error code.
  int Step() {
    if (!ok()) return rc_;
    return sqlite3_step(s_);
  }
  std::string Text(int i) const {
    const unsigned char* t = sqlite3_column_text(s_, i);
    return t ? std::string(reinterpret_cast<const char*>(t), sqlite3_column_bytes(s_, i)) : std::string();
  }
  int64_t Int(int i) const { return sqlite3_column_int64(s_, i); }
  double Real(int i) const { return sqlite3_column_double(s_, i); }

 private:
  sqlite3_stmt* s_ = nullptr;
  int rc_;
};

class SqliteStudyStore final : public StudyStore {
 public:
  SqliteStudyStore(std::string root, sqlite3* db, int lock_fd)
      : StudyStore(std::move(root)), db_(db), lock_fd_(lock_fd), catalog_(root_ + "/catalog.sqlite") {}
  ~SqliteStudyStore() override {
    sqlite3_close(db_);
    if (lock_fd_ >= 0) ::close(lock_fd_);  // releases the flock
  }

  absl::Status Init() {
    std::lock_guard<std::mutex> lock(db_mu_);
    VOXCAST_RETURN_IF_ERROR(Exec("PRAGMA journal_mode=WAL"));
    VOXCAST_RETURN_IF_ERROR(Exec("PRAGMA synchronous=FULL"));
    VOXCAST_RETURN_IF_ERROR(Exec("PRAGMA foreign_keys=ON"));
    sqlite3_busy_timeout(db_, 5000);
    int version = 0;
    {
      Statement st(db_, "PRAGMA user_version");
      if (st.Step() != SQLITE_ROW) return SqlError("reading the schema version");
      version = static_cast<int>(st.Int(0));
    }
    if (version > kSchemaVersion) {
      return absl::FailedPreconditionError(absl::StrCat(catalog_, ": schema version ", version,
                                                        " is newer than this server's (", kSchemaVersion, ")"));
    }
    if (version > 0) {
      Statement st(db_, "SELECT COALESCE(MAX(created_unix_ms), 0) FROM studies");
      if (st.Step() != SQLITE_ROW) return SqlError("reading the newest creation time");
      last_created_ms_ = st.Int(0);
    }
    if (version == 0) {
      VOXCAST_RETURN_IF_ERROR(Exec("BEGIN IMMEDIATE"));
      absl::Status s = Exec(kSchema);
      if (s.ok()) s = Exec(absl::StrCat("PRAGMA user_version=", kSchemaVersion).c_str());
      if (s.ok()) s = Exec("COMMIT");
      if (!s.ok()) {
        Exec("ROLLBACK").IgnoreError();
        return s;
      }
    }
    return absl::OkStatus();
  }

  // Removes what a crash can leave behind: temporaries, study directories without a row,
  // encoding files without a row, the upload scratch folder.
  absl::Status Clean() {
    std::map<std::string, std::set<std::string>> files;  // study id -> referenced file names
    {
      std::lock_guard<std::mutex> lock(db_mu_);
      Statement st(db_, "SELECT id FROM studies");
      int rc;
      while ((rc = st.Step()) == SQLITE_ROW) files[st.Text(0)];
      if (rc != SQLITE_DONE) return SqlError("listing studies");
      Statement se(db_, "SELECT study_id, file FROM encodings");
      while ((rc = se.Step()) == SQLITE_ROW) files[se.Text(0)].insert(se.Text(1));
      if (rc != SQLITE_DONE) return SqlError("listing encodings");
    }
    std::error_code ec;
    fs::remove_all(fs::path(root_) / "uploads", ec);
    if (ec) return absl::InternalError(absl::StrCat(root_, "/uploads: cannot remove: ", ec.message()));
    for (const fs::directory_entry& e : fs::directory_iterator(root_, ec)) {
      const std::string n = e.path().filename().string();
      if (absl::StartsWith(n, kTmpPrefix)) fs::remove_all(e.path(), ec);
    }
    const std::set<std::string> encoding_files = {FileNameOf(StoredCodec::kEsw), FileNameOf(StoredCodec::kKeyBlock)};
    const fs::path studies = fs::path(root_) / "studies";
    for (const fs::directory_entry& e : fs::directory_iterator(studies, ec)) {
      const std::string n = e.path().filename().string();
      auto it = files.find(n);
      if (!e.is_directory(ec) || it == files.end()) {
        fs::remove_all(e.path(), ec);  // a temporary, or a study whose row never committed
        if (ec) return absl::InternalError(absl::StrCat(e.path().string(), ": cannot remove: ", ec.message()));
        continue;
      }
      for (const fs::directory_entry& f : fs::directory_iterator(e.path(), ec)) {
        const std::string fn = f.path().filename().string();
        if (absl::StartsWith(fn, kTmpPrefix) || (encoding_files.count(fn) && !it->second.count(fn))) {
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
      std::lock_guard<std::mutex> lock(db_mu_);
      Statement st(db_, "SELECT 1 FROM studies WHERE id = ?");
      st.Bind(1, id);
      const int rc = st.Step();
      if (rc == SQLITE_DONE) break;
      ::rmdir(dir.c_str());
      if (rc != SQLITE_ROW) return SqlError("checking a new id");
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

    std::lock_guard<std::mutex> lock(db_mu_);
    // Taken under the catalog lock and made strictly increasing (a millisecond on from the
    // last when the clock has not moved, or moved back), so creation times follow row order
    // and tell studies apart: ListStudies pages by them.
    absl::Status s = Exec("BEGIN IMMEDIATE");
    // Inside the write transaction: other processes sharing the catalog add studies too.
    if (s.ok()) {
      Statement newest(db_, "SELECT COALESCE(MAX(created_unix_ms), 0) FROM studies");
      if (newest.Step() == SQLITE_ROW) last_created_ms_ = std::max(last_created_ms_, newest.Int(0));
    }
    const int64_t created = std::max(NowUnixMs(), last_created_ms_ + 1);
    out.created_unix_ms = original.created_unix_ms = created;
    if (s.ok()) {
      Statement st(db_,
                   "INSERT INTO studies (id, name, dim_x, dim_y, dim_z, dim_t, spacing_x, spacing_y, spacing_z, "
                   "voxel_type, bits_stored, modality, min_value, max_value, original_bytes, created_unix_ms) "
                   "VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)");
      st.Bind(1, id).Bind(2, name).Bind(3, out.dims.x).Bind(4, out.dims.y).Bind(5, out.dims.z).Bind(6, out.dims.t);
      st.Bind(7, out.spacing[0]).Bind(8, out.spacing[1]).Bind(9, out.spacing[2]);
      st.Bind(10, std::string(VoxelTypeName(out.type))).Bind(11, static_cast<int64_t>(out.bits_stored));
      st.Bind(12, out.modality).Bind(13, out.min).Bind(14, out.max);
      st.Bind(15, static_cast<int64_t>(out.original_bytes)).Bind(16, out.created_unix_ms);
      if (st.Step() != SQLITE_DONE) s = SqlError(absl::StrCat("adding ", what));
    }
    if (s.ok()) s = InsertEncoding(id, original);
    if (s.ok()) s = Exec("COMMIT");
    if (!s.ok()) {
      Exec("ROLLBACK").IgnoreError();
      return fail(s);
    }
    last_created_ms_ = created;
    out.encodings.push_back(std::move(original));
    return out;
  }

  absl::StatusOr<StoredStudy> Get(const std::string& id) const override {
    if (!IsWellFormedId(id)) return NoSuchStudy(id);
    std::lock_guard<std::mutex> lock(db_mu_);
    VOXCAST_ASSIGN_OR_RETURN(std::vector<StoredStudy> v, Query(id));
    if (v.empty()) return NoSuchStudy(id);
    return std::move(v[0]);
  }

  absl::StatusOr<std::vector<StoredStudy>> List() const override {
    std::lock_guard<std::mutex> lock(db_mu_);
    return Query("");
  }

  absl::Status Delete(const std::string& id) override {
    if (!IsWellFormedId(id)) return NoSuchStudy(id);
    {
      std::lock_guard<std::mutex> lock(db_mu_);
      VOXCAST_RETURN_IF_ERROR(Exec("BEGIN IMMEDIATE"));
      int changes = 0;
      absl::Status s;
      {
        Statement se(db_, "DELETE FROM encodings WHERE study_id = ?");
        se.Bind(1, id);
        if (se.Step() != SQLITE_DONE) s = SqlError(absl::StrCat("deleting the encodings of study ", id));
      }
      if (s.ok()) {
        Statement st(db_, "DELETE FROM studies WHERE id = ?");
        st.Bind(1, id);
        if (st.Step() != SQLITE_DONE) s = SqlError(absl::StrCat("deleting study ", id));
        changes = sqlite3_changes(db_);
      }
      if (s.ok() && changes == 0) s = NoSuchStudy(id);
      if (s.ok()) s = Exec("COMMIT");
      if (!s.ok()) {
        Exec("ROLLBACK").IgnoreError();
        return s;
      }
    }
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
    // One encoding write at a time, so the file in place and its row come from one call.
    std::lock_guard<std::mutex> write_lock(encoding_mu_);
    if (auto s = WriteFileDurably(dir, name, file_bytes); !s.ok()) {
      if (s.code() == absl::StatusCode::kNotFound) return NoSuchStudy(id);  // deleted meanwhile
      return Annotate(s, what);
    }
    e.path = absl::StrCat(dir, "/", name);
    e.bytes = file_bytes.size();
    std::lock_guard<std::mutex> lock(db_mu_);
    if (e.created_unix_ms == 0) e.created_unix_ms = NowUnixMs();
    absl::Status s = Exec("BEGIN IMMEDIATE");
    if (s.ok()) {
      Statement st(db_, "DELETE FROM encodings WHERE study_id = ? AND codec = ?");
      st.Bind(1, id).Bind(2, std::string(StoredCodecName(e.codec)));
      if (st.Step() != SQLITE_DONE) s = SqlError(absl::StrCat("replacing ", what));
    }
    if (s.ok()) {
      Statement st(db_, "SELECT 1 FROM studies WHERE id = ?");
      st.Bind(1, id);
      const int rc = st.Step();
      if (rc == SQLITE_DONE) s = NoSuchStudy(id);
      else if (rc != SQLITE_ROW) s = SqlError(absl::StrCat("checking study ", id));
    }
    if (s.ok()) s = InsertEncoding(id, e);
    if (s.ok()) s = Exec("COMMIT");
    if (!s.ok()) {
      Exec("ROLLBACK").IgnoreError();
      return s;
    }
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

  absl::Status SqlError(absl::string_view what) const {
    return absl::InternalError(absl::StrCat(catalog_, ": ", what, ": ", sqlite3_errmsg(db_)));
  }

  // Requires db_mu_.
  absl::Status Exec(const char* sql) const {
    char* err = nullptr;
    if (sqlite3_exec(db_, sql, nullptr, nullptr, &err) != SQLITE_OK) {
      absl::Status s = absl::InternalError(absl::StrCat(catalog_, ": ", err ? err : "error", " (in: ", sql, ")"));
      sqlite3_free(err);
      return s;
    }
    return absl::OkStatus();
  }

  // Requires db_mu_ and an open transaction.
  absl::Status InsertEncoding(const std::string& id, const StoredEncoding& e) {
    Statement st(db_,
                 "INSERT INTO encodings (study_id, codec, params, file, bytes, compression_ratio, psnr_range_db, "
                 "max_abs_err, created_unix_ms) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)");
    st.Bind(1, id).Bind(2, std::string(StoredCodecName(e.codec)));
    st.Bind(3, nlohmann::json(e.params).dump()).Bind(4, FileNameOf(e.codec));
    st.Bind(5, static_cast<int64_t>(e.bytes)).Bind(6, e.compression_ratio).Bind(7, e.psnr_range_db);
    st.Bind(8, e.max_abs_err).Bind(9, e.created_unix_ms);
    if (st.Step() != SQLITE_DONE) {
      return SqlError(absl::StrCat("adding the ", StoredCodecName(e.codec), " encoding of study ", id));
    }
    return absl::OkStatus();
  }

  // Studies with their encodings: one (`id`) or all (""), in row order. Requires db_mu_.
  absl::StatusOr<std::vector<StoredStudy>> Query(const std::string& id) const {
    const char* where = id.empty() ? "" : " WHERE id = ?";
    Statement st(db_, absl::StrCat("SELECT id, name, dim_x, dim_y, dim_z, dim_t, spacing_x, spacing_y, spacing_z, "
                                   "voxel_type, bits_stored, modality, min_value, max_value, original_bytes, "
                                   "created_unix_ms FROM studies",
                                   where, " ORDER BY seq")
                          .c_str());
    if (!id.empty()) st.Bind(1, id);
    std::vector<StoredStudy> out;
    std::map<std::string, size_t> at;
    int rc;
    while ((rc = st.Step()) == SQLITE_ROW) {
      StoredStudy s;
      s.id = st.Text(0);
      s.name = st.Text(1);
      s.dims = {st.Int(2), st.Int(3), st.Int(4), st.Int(5)};
      s.spacing = {st.Real(6), st.Real(7), st.Real(8)};
      auto type = ParseVoxelType(st.Text(9));
      if (!type.ok()) return absl::DataLossError(absl::StrCat(catalog_, ": study ", s.id, ": ", type.status().message()));
      s.type = *type;
      s.bits_stored = static_cast<int>(st.Int(10));
      s.modality = st.Text(11);
      s.min = st.Real(12);
      s.max = st.Real(13);
      s.original_bytes = static_cast<uint64_t>(st.Int(14));
      s.created_unix_ms = st.Int(15);
      s.dir = StudyDir(s.id);
      at[s.id] = out.size();
      out.push_back(std::move(s));
    }
    if (rc != SQLITE_DONE) return SqlError("reading studies");
    if (out.empty()) return out;
    // The original first, then by creation (row) order.
    Statement se(db_, absl::StrCat("SELECT study_id, codec, params, file, bytes, compression_ratio, psnr_range_db, "
                                   "max_abs_err, created_unix_ms FROM encodings",
                                   id.empty() ? "" : " WHERE study_id = ?", " ORDER BY codec != 'original', seq")
                          .c_str());
    if (!id.empty()) se.Bind(1, id);
    while ((rc = se.Step()) == SQLITE_ROW) {
      auto it = at.find(se.Text(0));
      if (it == at.end()) continue;
      StoredStudy& s = out[it->second];
      StoredEncoding e;
      if (!ParseCodec(se.Text(1), e.codec)) {
        return absl::DataLossError(absl::StrCat(catalog_, ": study ", s.id, ": unknown codec '", se.Text(1), "'"));
      }
      const nlohmann::json params = nlohmann::json::parse(se.Text(2), nullptr, /*allow_exceptions=*/false);
      if (!params.is_object()) {
        return absl::DataLossError(absl::StrCat(catalog_, ": study ", s.id, ": params of its ", se.Text(1),
                                                " encoding are not a JSON object"));
      }
      for (const auto& [k, v] : params.items()) e.params[k] = v.is_string() ? v.get<std::string>() : v.dump();
      e.path = absl::StrCat(s.dir, "/", se.Text(3));
      e.bytes = static_cast<uint64_t>(se.Int(4));
      e.compression_ratio = se.Real(5);
      e.psnr_range_db = se.Real(6);
      e.max_abs_err = se.Real(7);
      e.created_unix_ms = se.Int(8);
      s.encodings.push_back(std::move(e));
    }
    if (rc != SQLITE_DONE) return SqlError("reading encodings");
    return out;
  }

  mutable std::mutex db_mu_;  // the connection and every statement on it
  std::mutex encoding_mu_;    // AddEncoding's file write + row, one at a time
  sqlite3* db_;
  int lock_fd_;
  std::string catalog_;
  int64_t last_created_ms_ = 0;  // the newest study's created_unix_ms (db_mu_)
};

}  // namespace

absl::StatusOr<std::unique_ptr<StudyStore>> StudyStore::Open(const std::string& root) {
  if (root.empty()) return absl::InvalidArgumentError("the store needs a root directory");
  std::error_code ec;
  fs::create_directories(fs::path(root) / "studies", ec);
  if (ec) return absl::PermissionDeniedError(absl::StrCat(root, ": cannot create the store: ", ec.message()));
  const std::string abs = fs::weakly_canonical(fs::absolute(root), ec).string();
  if (ec) return absl::InternalError(absl::StrCat(root, ": cannot resolve: ", ec.message()));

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

  const std::string catalog = abs + "/catalog.sqlite";
  sqlite3* db = nullptr;
  const int rc = sqlite3_open_v2(catalog.c_str(), &db, SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_NOMUTEX,
                                 nullptr);
  if (rc != SQLITE_OK) {
    const std::string msg = db ? sqlite3_errmsg(db) : sqlite3_errstr(rc);
    sqlite3_close(db);
    ::close(lock_fd);
    return absl::InternalError(absl::StrCat(catalog, ": cannot open the catalog: ", msg));
  }
  auto store = std::make_unique<SqliteStudyStore>(abs, db, lock_fd);
  VOXCAST_RETURN_IF_ERROR(store->Init());
  if (alone) {
    VOXCAST_RETURN_IF_ERROR(store->Clean());
    if (::flock(lock_fd, LOCK_SH) != 0) return ErrnoStatus(errno, lock_path, "cannot share the lock");
  }
  return std::unique_ptr<StudyStore>(std::move(store));
}

}  // namespace voxcast
