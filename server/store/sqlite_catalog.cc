// The SQLite catalog (catalog.h): ROOT/catalog.sqlite, the single-node default.
//
// One SQLite connection guarded by `db_mu_` (SQLite's own locking is not relied on between
// threads), in WAL mode with synchronous=FULL, so a committed row survives a power cut.
// Several processes on one node may share the file (WAL); writes take BEGIN IMMEDIATE.
#include <sqlite3.h>

#include <algorithm>
#include <iterator>
#include <map>
#include <mutex>
#include <set>
#include <utility>

#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "server/store/catalog.h"

namespace voxcast {
namespace store_internal {
namespace {

// Catalog schema, kept in PRAGMA user_version. Version 1: tables `studies` and `encodings`.
// Version 2: studies.owner (quotas), encodings.unavailable (rows whose object failed the
// check at open); encodings are named STEM-GENERATION.EXT. Version 3: the series' identity
// (patient, study and series attributes) and the voxels' content hash on studies. An older
// catalog is upgraded in place, one version after the other (version 1 rows keep their
// STEM.EXT names, which still read; rows from before 3 have empty identities and no hash);
// a new one is created at version 2 and upgraded like any other.
constexpr int kSchemaVersion = 3;

const char kSchemaVersion2[] = R"sql(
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
  created_unix_ms INTEGER NOT NULL,
  owner TEXT NOT NULL DEFAULT '');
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
  unavailable TEXT NOT NULL DEFAULT '',   -- why the object cannot be served; '' when it can
  UNIQUE (study_id, codec));
CREATE INDEX studies_by_owner ON studies (owner);
)sql";

const char kUpgradeFrom1[] = R"sql(
ALTER TABLE studies ADD COLUMN owner TEXT NOT NULL DEFAULT '';
ALTER TABLE encodings ADD COLUMN unavailable TEXT NOT NULL DEFAULT '';
CREATE INDEX studies_by_owner ON studies (owner);
)sql";

// studies_by_series: what a re-ingest looks up (FindSame).
const char kUpgradeFrom2[] = R"sql(
ALTER TABLE studies ADD COLUMN content_hash TEXT NOT NULL DEFAULT '';
ALTER TABLE studies ADD COLUMN patient_id TEXT NOT NULL DEFAULT '';
ALTER TABLE studies ADD COLUMN patient_name TEXT NOT NULL DEFAULT '';
ALTER TABLE studies ADD COLUMN study_uid TEXT NOT NULL DEFAULT '';
ALTER TABLE studies ADD COLUMN series_uid TEXT NOT NULL DEFAULT '';
ALTER TABLE studies ADD COLUMN study_date TEXT NOT NULL DEFAULT '';
ALTER TABLE studies ADD COLUMN study_time TEXT NOT NULL DEFAULT '';
ALTER TABLE studies ADD COLUMN study_description TEXT NOT NULL DEFAULT '';
ALTER TABLE studies ADD COLUMN series_description TEXT NOT NULL DEFAULT '';
ALTER TABLE studies ADD COLUMN body_part_examined TEXT NOT NULL DEFAULT '';
ALTER TABLE studies ADD COLUMN accession_number TEXT NOT NULL DEFAULT '';
CREATE INDEX studies_by_series ON studies (series_uid);
)sql";

// kUpgrades[v - 1] takes a catalog from version v to v + 1.
const char* const kUpgrades[] = {kUpgradeFrom1, kUpgradeFrom2};
static_assert(std::size(kUpgrades) == kSchemaVersion - 1);

// StudyFilter as one fixed condition on `studies`: ?1 patient_id, ?2 study_uid, ?3 modality,
// ?4 and ?5 the date bounds, ?6 created after; an empty value matches every study.
const char kFilter[] =
    "(?1 = '' OR patient_id = ?1) AND (?2 = '' OR study_uid = ?2) AND (?3 = '' OR modality = ?3) AND "
    "(?4 = '' OR (study_date <> '' AND study_date >= ?4)) AND (?5 = '' OR (study_date <> '' AND study_date <= ?5)) "
    "AND created_unix_ms > ?6";

// One prepared statement; finalized when it goes out of scope. Its current row is a Row.
class Statement final : public Row {
 public:
  Statement(sqlite3* db, const char* sql) { rc_ = sqlite3_prepare_v2(db, sql, -1, &s_, nullptr); }
  ~Statement() override { sqlite3_finalize(s_); }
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
  std::string Text(int i) const override {
    const unsigned char* t = sqlite3_column_text(s_, i);
    return t ? std::string(reinterpret_cast<const char*>(t), sqlite3_column_bytes(s_, i)) : std::string();
  }
  int64_t Int(int i) const override { return sqlite3_column_int64(s_, i); }
  double Real(int i) const override { return sqlite3_column_double(s_, i); }

 private:
  sqlite3_stmt* s_ = nullptr;
  int rc_;
};

class SqliteCatalog final : public Catalog {
 public:
  SqliteCatalog(sqlite3* db, std::string path) : db_(db), catalog_(std::move(path)) {}
  ~SqliteCatalog() override { sqlite3_close(db_); }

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
    if (version == kSchemaVersion) return absl::OkStatus();
    VOXCAST_RETURN_IF_ERROR(Exec("BEGIN IMMEDIATE"));
    absl::Status s = UpgradeLocked();
    if (s.ok()) s = Exec("COMMIT");
    if (!s.ok()) {
      Exec("ROLLBACK").IgnoreError();
      return s;
    }
    return absl::OkStatus();
  }

  // Creates (version 0) or upgrades the schema to kSchemaVersion. Requires db_mu_ and the
  // write transaction: the version is read again inside it, since another process sharing
  // the file may have upgraded it meanwhile.
  absl::Status UpgradeLocked() {
    int version = 0;
    {
      Statement st(db_, "PRAGMA user_version");
      if (st.Step() != SQLITE_ROW) return SqlError("reading the schema version");
      version = static_cast<int>(st.Int(0));
    }
    if (version >= kSchemaVersion) return absl::OkStatus();
    if (version == 0) {
      VOXCAST_RETURN_IF_ERROR(Exec(kSchemaVersion2));
      version = 2;
    }
    for (; version < kSchemaVersion; ++version) VOXCAST_RETURN_IF_ERROR(Exec(kUpgrades[version - 1]));
    return Exec(absl::StrCat("PRAGMA user_version=", kSchemaVersion).c_str());
  }

  absl::StatusOr<bool> HasStudy(const std::string& id) const override {
    std::lock_guard<std::mutex> lock(db_mu_);
    Statement st(db_, "SELECT 1 FROM studies WHERE id = ?");
    st.Bind(1, id);
    const int rc = st.Step();
    if (rc == SQLITE_ROW) return true;
    if (rc == SQLITE_DONE) return false;
    return SqlError(absl::StrCat("checking study ", id));
  }

  absl::StatusOr<OwnerUsage> Usage(const std::string& owner) const override {
    std::lock_guard<std::mutex> lock(db_mu_);
    return UsageLocked(owner);
  }

  absl::StatusOr<std::string> InsertStudy(StoredStudy& out, const StudyQuota& quota, bool reuse_same_series) override {
    const std::string what = absl::StrCat("study ", out.id, " ('", out.name, "')");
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
    // Inside the write transaction, so of two adds of one series the second finds the first.
    if (s.ok() && reuse_same_series && !out.content_hash.empty()) {
      absl::StatusOr<std::string> same = FindSameLocked(out.owner, out.series_uid, out.content_hash);
      if (!same.ok()) s = same.status();
      else if (!same->empty()) {
        Exec("ROLLBACK").IgnoreError();  // nothing was written
        return same;
      }
    }
    if (s.ok() && quota.limited()) {
      uint64_t adding = 0;
      for (const StoredEncoding& e : out.encodings) adding += e.bytes;
      absl::StatusOr<OwnerUsage> used = UsageLocked(out.owner);
      if (!used.ok()) s = used.status();
      else s = CheckQuota(*used, adding, quota);
    }
    const int64_t created = std::max(NowUnixMs(), last_created_ms_ + 1);
    out.created_unix_ms = created;
    for (StoredEncoding& e : out.encodings) e.created_unix_ms = created;
    if (s.ok()) {
      static const std::string kInsert = absl::StrCat(
          "INSERT INTO studies (", kStudyColumns,
          ") VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)");
      Statement st(db_, kInsert.c_str());
      st.Bind(1, out.id).Bind(2, out.name).Bind(3, out.dims.x).Bind(4, out.dims.y).Bind(5, out.dims.z);
      st.Bind(6, out.dims.t).Bind(7, out.spacing[0]).Bind(8, out.spacing[1]).Bind(9, out.spacing[2]);
      st.Bind(10, std::string(VoxelTypeName(out.type))).Bind(11, static_cast<int64_t>(out.bits_stored));
      st.Bind(12, out.min).Bind(13, out.max).Bind(14, static_cast<int64_t>(out.original_bytes));
      st.Bind(15, out.created_unix_ms).Bind(16, out.owner).Bind(17, out.content_hash);
      const auto identity = IdentityFields(out);
      for (size_t i = 0; i < identity.size(); ++i) st.Bind(kFirstIdentityColumn + 1 + static_cast<int>(i), *identity[i]);
      if (st.Step() != SQLITE_DONE) s = SqlError(absl::StrCat("adding ", what));
    }
    for (const StoredEncoding& e : out.encodings) {
      if (s.ok()) s = InsertEncoding(out.id, e);
    }
    if (s.ok()) s = Exec("COMMIT");
    if (!s.ok()) {
      Exec("ROLLBACK").IgnoreError();
      return s;
    }
    last_created_ms_ = created;
    return std::string();
  }

  absl::StatusOr<std::string> FindSame(const std::string& owner, const std::string& series_uid,
                                       const std::string& content_hash) const override {
    std::lock_guard<std::mutex> lock(db_mu_);
    return FindSameLocked(owner, series_uid, content_hash);
  }

  absl::StatusOr<std::vector<StoredStudy>> Query(const std::string& id) const override {
    static const std::string kStudy = absl::StrCat("SELECT ", kStudyColumns, " FROM studies WHERE id = ?1");
    static const std::string kEncodings = absl::StrCat("SELECT ", kEncodingColumns,
                                                       " FROM encodings WHERE study_id = ?1 ORDER BY codec != 'original', seq");
    std::lock_guard<std::mutex> lock(db_mu_);
    Statement st(db_, kStudy.c_str()), se(db_, kEncodings.c_str());
    st.Bind(1, id);
    se.Bind(1, id);
    return ReadLocked(st, se);
  }

  absl::StatusOr<std::vector<StoredStudy>> Find(const StudyFilter& filter) const override {
    static const std::string kStudies = absl::StrCat("SELECT ", kStudyColumns, " FROM studies WHERE ", kFilter, " ORDER BY seq");
    static const std::string kEncodings =
        absl::StrCat("SELECT ", kEncodingColumns, " FROM encodings WHERE study_id IN (SELECT id FROM studies WHERE ",
                     kFilter, ") ORDER BY codec != 'original', seq");
    std::lock_guard<std::mutex> lock(db_mu_);
    Statement st(db_, kStudies.c_str()), se(db_, kEncodings.c_str());
    for (Statement* s : {&st, &se}) {
      s->Bind(1, filter.patient_id).Bind(2, filter.study_uid).Bind(3, filter.modality);
      s->Bind(4, filter.study_date_from).Bind(5, filter.study_date_to).Bind(6, filter.created_after_unix_ms);
    }
    return ReadLocked(st, se);
  }

  absl::Status DeleteStudy(const std::string& id) override {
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
    return absl::OkStatus();
  }

  absl::StatusOr<std::string> ReplaceEncoding(const std::string& id, const StoredEncoding& e) override {
    const std::string what = absl::StrCat("study ", id, ": ", e.FileName());
    std::lock_guard<std::mutex> lock(db_mu_);
    absl::Status s = Exec("BEGIN IMMEDIATE");
    std::string replaced;
    if (s.ok()) {
      Statement st(db_, "SELECT 1 FROM studies WHERE id = ?");
      st.Bind(1, id);
      const int rc = st.Step();
      if (rc == SQLITE_DONE) s = NoSuchStudy(id);
      else if (rc != SQLITE_ROW) s = SqlError(absl::StrCat("checking study ", id));
    }
    if (s.ok()) {
      Statement st(db_, "SELECT file FROM encodings WHERE study_id = ? AND codec = ?");
      st.Bind(1, id).Bind(2, std::string(StoredCodecName(e.codec)));
      const int rc = st.Step();
      if (rc == SQLITE_ROW) replaced = st.Text(0);
      else if (rc != SQLITE_DONE) s = SqlError(absl::StrCat("reading ", what));
    }
    if (s.ok()) {
      Statement st(db_, "DELETE FROM encodings WHERE study_id = ? AND codec = ?");
      st.Bind(1, id).Bind(2, std::string(StoredCodecName(e.codec)));
      if (st.Step() != SQLITE_DONE) s = SqlError(absl::StrCat("replacing ", what));
    }
    if (s.ok()) s = InsertEncoding(id, e);
    if (s.ok()) s = Exec("COMMIT");
    if (!s.ok()) {
      Exec("ROLLBACK").IgnoreError();
      return s;
    }
    return replaced;
  }

  absl::Status MarkUnavailable(const std::string& id, StoredCodec codec, const std::string& file,
                               const std::string& why) override {
    std::lock_guard<std::mutex> lock(db_mu_);
    Statement st(db_, "UPDATE encodings SET unavailable = ? WHERE study_id = ? AND codec = ? AND file = ?");
    st.Bind(1, why).Bind(2, id).Bind(3, std::string(StoredCodecName(codec))).Bind(4, file);
    if (st.Step() != SQLITE_DONE) return SqlError(absl::StrCat("marking study ", id, ": ", file, " unavailable"));
    return absl::OkStatus();
  }

  absl::StatusOr<std::map<std::string, std::set<std::string>>> Files() const override {
    std::map<std::string, std::set<std::string>> files;
    std::lock_guard<std::mutex> lock(db_mu_);
    Statement st(db_, "SELECT id FROM studies");
    int rc;
    while ((rc = st.Step()) == SQLITE_ROW) files[st.Text(0)];
    if (rc != SQLITE_DONE) return SqlError("listing studies");
    Statement se(db_, "SELECT study_id, file FROM encodings");
    while ((rc = se.Step()) == SQLITE_ROW) files[se.Text(0)].insert(se.Text(1));
    if (rc != SQLITE_DONE) return SqlError("listing encodings");
    return files;
  }

  // The store decides with its lock file whether it is alone (study_store.cc).
  absl::Status SweepExclusively(absl::FunctionRef<absl::Status()> sweep) override { return sweep(); }

 private:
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

  // Requires db_mu_.
  absl::StatusOr<OwnerUsage> UsageLocked(const std::string& owner) const {
    Statement st(db_,
                 "SELECT (SELECT COUNT(*) FROM studies WHERE owner = ?1), "
                 "(SELECT COALESCE(SUM(e.bytes), 0) FROM encodings e JOIN studies s ON e.study_id = s.id "
                 "WHERE s.owner = ?1)");
    st.Bind(1, owner);
    if (st.Step() != SQLITE_ROW) return SqlError("counting an owner's studies");
    return OwnerUsage{st.Int(0), static_cast<uint64_t>(st.Int(1))};
  }

  // Requires db_mu_ and an open transaction.
  absl::Status InsertEncoding(const std::string& id, const StoredEncoding& e) {
    Statement st(db_,
                 "INSERT INTO encodings (study_id, codec, params, file, bytes, compression_ratio, psnr_range_db, "
                 "max_abs_err, created_unix_ms, unavailable) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)");
    st.Bind(1, id).Bind(2, std::string(StoredCodecName(e.codec)));
    st.Bind(3, ParamsToJson(e.params)).Bind(4, e.FileName());
    st.Bind(5, static_cast<int64_t>(e.bytes)).Bind(6, e.compression_ratio).Bind(7, e.psnr_range_db);
    st.Bind(8, e.max_abs_err).Bind(9, e.created_unix_ms).Bind(10, e.unavailable);
    if (st.Step() != SQLITE_DONE) {
      return SqlError(absl::StrCat("adding the ", StoredCodecName(e.codec), " encoding of study ", id));
    }
    return absl::OkStatus();
  }

  // Requires db_mu_.
  absl::StatusOr<std::string> FindSameLocked(const std::string& owner, const std::string& series_uid,
                                             const std::string& content_hash) const {
    Statement st(db_,
                 "SELECT s.id FROM studies s WHERE s.owner = ?1 AND s.series_uid = ?2 AND s.content_hash = ?3 AND "
                 "NOT EXISTS (SELECT 1 FROM encodings e WHERE e.study_id = s.id AND e.codec = 'original' AND "
                 "e.unavailable <> '') ORDER BY s.seq LIMIT 1");
    st.Bind(1, owner).Bind(2, series_uid).Bind(3, content_hash);
    const int rc = st.Step();
    if (rc == SQLITE_ROW) return st.Text(0);
    if (rc == SQLITE_DONE) return std::string();
    return SqlError(absl::StrCat("looking for series ", series_uid));
  }

  // The studies `st` selects (kStudyColumns) with the encodings `se` selects
  // (kEncodingColumns; rows of other studies are skipped). Requires db_mu_.
  absl::StatusOr<std::vector<StoredStudy>> ReadLocked(Statement& st, Statement& se) const {
    std::vector<StoredStudy> out;
    std::map<std::string, size_t> at;
    int rc;
    while ((rc = st.Step()) == SQLITE_ROW) {
      VOXCAST_ASSIGN_OR_RETURN(StoredStudy s, StudyFromRow(st, catalog_));
      at[s.id] = out.size();
      out.push_back(std::move(s));
    }
    if (rc != SQLITE_DONE) return SqlError("reading studies");
    if (out.empty()) return out;
    while ((rc = se.Step()) == SQLITE_ROW) {
      auto it = at.find(se.Text(0));
      if (it == at.end()) continue;
      StoredStudy& s = out[it->second];
      VOXCAST_ASSIGN_OR_RETURN(StoredEncoding e, EncodingFromRow(se, s.id, catalog_));
      s.encodings.push_back(std::move(e));
    }
    if (rc != SQLITE_DONE) return SqlError("reading encodings");
    return out;
  }

  mutable std::mutex db_mu_;  // the connection and every statement on it
  sqlite3* db_;
  std::string catalog_;
  int64_t last_created_ms_ = 0;  // the newest study's created_unix_ms (db_mu_)
};

}  // namespace

absl::StatusOr<std::unique_ptr<Catalog>> OpenSqliteCatalog(const std::string& path) {
  sqlite3* db = nullptr;
  const int rc =
      sqlite3_open_v2(path.c_str(), &db, SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_NOMUTEX, nullptr);
  if (rc != SQLITE_OK) {
    const std::string msg = db ? sqlite3_errmsg(db) : sqlite3_errstr(rc);
    sqlite3_close(db);
    return absl::InternalError(absl::StrCat(path, ": cannot open the catalog: ", msg));
  }
  auto catalog = std::make_unique<SqliteCatalog>(db, path);
  VOXCAST_RETURN_IF_ERROR(catalog->Init());
  return std::unique_ptr<Catalog>(std::move(catalog));
}

}  // namespace store_internal
}  // namespace voxcast
