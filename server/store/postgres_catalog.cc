// The PostgreSQL catalog (catalog.h): one database shared by replicas on several machines.
//
// Two libpq connections, each guarded by its own mutex: one for reads, Add and Delete, one
// for ReplaceEncoding (and the sweep lock). Every data query goes through
// PQexecParams. Where two replicas could race, explicit locks decide:
//   schema creation   pg_advisory_xact_lock(kSchemaLock) around "create if absent"
//   InsertStudy       pg_advisory_xact_lock(kAddLock), then MAX(created_unix_ms): creation
//                     times strictly increase across replicas (and UNIQUE says so)
//   ReplaceEncoding   SELECT ... FOR UPDATE on the study row: one replacement of a study's
//                     rows at a time, and a Delete waits for it (the object is written
//                     before, under a name of its own)
//   InsertStudy quota counted under kAddLock, so two adds of one owner cannot both fit
//   the open sweep    pg_try_advisory_lock(kSweepLock): one replica sweeps, others skip
// A lost connection (class 08, admin shutdown 57P01 after pg_terminate_backend, or
// CONNECTION_BAD), a serialization failure (40001) or a deadlock (40P01) is retried up to
// kAttempts times on a fresh connection, then reported as UNAVAILABLE with the server's
// message. A COMMIT whose answer was lost may have committed: the retried bodies are
// written to be idempotent (InsertStudy finds its own row, DeleteStudy accepts "gone").
#include <libpq-fe.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <map>
#include <mutex>
#include <set>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_replace.h"
#include "absl/strings/strip.h"
#include "common/base/status_macros.h"
#include "server/store/catalog.h"

namespace voxcast {
namespace store_internal {
namespace {

// Version 1: tables voxcast_schema, studies, encodings. Version 2: studies.owner (quotas),
// encodings.unavailable (rows whose object failed the check at open). Version 3: the
// series' identity and the voxels' content hash on studies. An older database is upgraded
// in place, one version after the other; a new one is created at version 2 and upgraded
// like any other.
constexpr int kSchemaVersion = 3;
constexpr int kAttempts = 4;
// Advisory lock keys: "voxc" in the high half, one number per purpose.
constexpr int64_t kLockBase = int64_t{0x766f7863} << 32;
constexpr int64_t kSchemaLock = kLockBase | 1;
constexpr int64_t kAddLock = kLockBase | 2;
constexpr int64_t kSweepLock = kLockBase | 3;

// Run in order inside the schema transaction when voxcast_schema is absent: version 2.
const char* const kSchemaVersion2[] = {
    "CREATE TABLE voxcast_schema (version INTEGER NOT NULL)",
    "INSERT INTO voxcast_schema (version) VALUES (2)",
    R"sql(CREATE TABLE studies (
  seq BIGSERIAL PRIMARY KEY,
  id TEXT NOT NULL UNIQUE,
  name TEXT NOT NULL,
  dim_x BIGINT NOT NULL, dim_y BIGINT NOT NULL, dim_z BIGINT NOT NULL, dim_t BIGINT NOT NULL,
  spacing_x DOUBLE PRECISION NOT NULL, spacing_y DOUBLE PRECISION NOT NULL, spacing_z DOUBLE PRECISION NOT NULL,
  voxel_type TEXT NOT NULL,
  bits_stored INTEGER NOT NULL,
  modality TEXT NOT NULL,
  min_value DOUBLE PRECISION NOT NULL, max_value DOUBLE PRECISION NOT NULL,
  original_bytes BIGINT NOT NULL,
  created_unix_ms BIGINT NOT NULL UNIQUE,
  owner TEXT NOT NULL DEFAULT ''))sql",
    R"sql(CREATE TABLE encodings (
  seq BIGSERIAL PRIMARY KEY,
  study_id TEXT NOT NULL REFERENCES studies(id) ON DELETE CASCADE,
  codec TEXT NOT NULL,
  params TEXT NOT NULL,
  file TEXT NOT NULL,
  bytes BIGINT NOT NULL,
  compression_ratio DOUBLE PRECISION NOT NULL,
  psnr_range_db DOUBLE PRECISION NOT NULL,
  max_abs_err DOUBLE PRECISION NOT NULL,
  created_unix_ms BIGINT NOT NULL,
  unavailable TEXT NOT NULL DEFAULT '',
  UNIQUE (study_id, codec)))sql",
    "CREATE INDEX studies_by_owner ON studies (owner)",
};

// kUpgrades[v - 1] takes a database from version v to v + 1 (each ends by saying so).
const std::vector<std::vector<const char*>> kUpgrades = {
    {
        "ALTER TABLE studies ADD COLUMN IF NOT EXISTS owner TEXT NOT NULL DEFAULT ''",
        "ALTER TABLE encodings ADD COLUMN IF NOT EXISTS unavailable TEXT NOT NULL DEFAULT ''",
        "CREATE INDEX IF NOT EXISTS studies_by_owner ON studies (owner)",
        "UPDATE voxcast_schema SET version = 2",
    },
    {
        "ALTER TABLE studies ADD COLUMN IF NOT EXISTS content_hash TEXT NOT NULL DEFAULT '', "
        "ADD COLUMN IF NOT EXISTS patient_id TEXT NOT NULL DEFAULT '', "
        "ADD COLUMN IF NOT EXISTS patient_name TEXT NOT NULL DEFAULT '', "
        "ADD COLUMN IF NOT EXISTS study_uid TEXT NOT NULL DEFAULT '', "
        "ADD COLUMN IF NOT EXISTS series_uid TEXT NOT NULL DEFAULT '', "
        "ADD COLUMN IF NOT EXISTS study_date TEXT NOT NULL DEFAULT '', "
        "ADD COLUMN IF NOT EXISTS study_time TEXT NOT NULL DEFAULT '', "
        "ADD COLUMN IF NOT EXISTS study_description TEXT NOT NULL DEFAULT '', "
        "ADD COLUMN IF NOT EXISTS series_description TEXT NOT NULL DEFAULT '', "
        "ADD COLUMN IF NOT EXISTS body_part_examined TEXT NOT NULL DEFAULT '', "
        "ADD COLUMN IF NOT EXISTS accession_number TEXT NOT NULL DEFAULT ''",
        // What a re-ingest looks up (FindSame).
        "CREATE INDEX IF NOT EXISTS studies_by_series ON studies (series_uid)",
        "UPDATE voxcast_schema SET version = 3",
    },
};

// StudyFilter as one fixed condition on `studies`: $1 patient_id, $2 study_uid, $3 modality,
// $4 and $5 the date bounds, $6 created after; an empty value matches every study.
constexpr char kFilter[] =
    "($1::text = '' OR patient_id = $1) AND ($2::text = '' OR study_uid = $2) AND ($3::text = '' OR modality = $3) "
    "AND ($4::text = '' OR (study_date <> '' AND study_date >= $4)) "
    "AND ($5::text = '' OR (study_date <> '' AND study_date <= $5)) AND created_unix_ms > $6::bigint";

// The password of `conninfo` (URI or keywords), "" if none or unparsable.
std::string PasswordOf(const std::string& conninfo) {
  char* err = nullptr;
  PQconninfoOption* opts = PQconninfoParse(conninfo.c_str(), &err);
  if (err) PQfreemem(err);
  std::string password;
  for (PQconninfoOption* o = opts; o && o->keyword; ++o) {
    if (std::string(o->keyword) == "password" && o->val) password = o->val;
  }
  if (opts) PQconninfoFree(opts);
  return password;
}

// `url` as error messages show it: any password replaced by "***".
std::string Redact(const std::string& url) {
  std::string out = url;
  if (absl::StartsWith(out, "postgresql://") || absl::StartsWith(out, "postgres://")) {
    const size_t start = out.find("://") + 3;
    const size_t end = std::min(out.find_first_of("/?", start), out.size());
    const size_t at = out.rfind('@', end);
    if (at != std::string::npos && at >= start) {
      const size_t colon = out.find(':', start);
      if (colon != std::string::npos && colon < at) out.replace(colon + 1, at - colon - 1, "***");
    }
  }
  // password=VALUE as a keyword or a URI query parameter.
  for (size_t p = out.find("password"); p != std::string::npos; p = out.find("password", p + 1)) {
    size_t v = p + 8;
    while (v < out.size() && out[v] == ' ') ++v;
    if (v >= out.size() || out[v] != '=') continue;
    ++v;
    while (v < out.size() && out[v] == ' ') ++v;
    size_t e = v;
    if (e < out.size() && out[e] == '\'') {
      for (++e; e < out.size() && out[e] != '\''; ++e) {
        if (out[e] == '\\') ++e;
      }
      e = std::min(e + 1, out.size());
    } else {
      while (e < out.size() && out[e] != ' ' && out[e] != '&') ++e;
    }
    out.replace(v, e - v, "***");
  }
  const std::string password = PasswordOf(url);
  if (!password.empty()) absl::StrReplaceAll({{password, "***"}}, &out);
  return out;
}

// libpq's messages span lines ("...failed: X\n\tIs the server running..."): one line.
std::string OneLine(absl::string_view msg) {
  return absl::StrReplaceAll(absl::StripAsciiWhitespace(msg), {{"\n\t", " "}, {"\n", "; "}});
}

std::string Float(double v) {
  if (std::isnan(v)) return "NaN";
  if (std::isinf(v)) return v > 0 ? "Infinity" : "-Infinity";
  return absl::StrFormat("%.17g", v);
}

// A query's result; cleared when it goes out of scope.
class PgResult {
 public:
  explicit PgResult(PGresult* r) : r_(r) {}
  PgResult(PgResult&& o) noexcept : r_(std::exchange(o.r_, nullptr)) {}
  PgResult& operator=(PgResult&& o) noexcept {
    std::swap(r_, o.r_);
    return *this;
  }
  ~PgResult() {
    if (r_) PQclear(r_);
  }
  int rows() const { return PQntuples(r_); }
  std::string Text(int row, int col) const {
    return std::string(PQgetvalue(r_, row, col), PQgetlength(r_, row, col));
  }
  int64_t Int(int row, int col) const { return std::strtoll(PQgetvalue(r_, row, col), nullptr, 10); }
  double Real(int row, int col) const { return std::strtod(PQgetvalue(r_, row, col), nullptr); }
  bool Bool(int row, int col) const { return PQgetvalue(r_, row, col)[0] == 't'; }
  int64_t Affected() const { return std::strtoll(PQcmdTuples(r_), nullptr, 10); }

 private:
  PGresult* r_;
};

// Row `row` of a result, for StudyFromRow and EncodingFromRow.
class PgRow final : public Row {
 public:
  PgRow(const PgResult& r, int row) : r_(r), row_(row) {}
  std::string Text(int column) const override { return r_.Text(row_, column); }
  int64_t Int(int column) const override { return r_.Int(row_, column); }
  double Real(int column) const override { return r_.Real(row_, column); }

 private:
  const PgResult& r_;
  int row_;
};

// One attempt's statements on a connection; remembers whether a failure was transient.
class PgTx {
 public:
  PgTx(PGconn* conn, bool after_lost_commit) : conn_(conn), after_lost_commit_(after_lost_commit) {}

  // The server's message on failure (the caller adds what and where).
  absl::StatusOr<PgResult> Exec(const char* sql, const std::vector<std::string>& params = {}) {
    std::vector<const char*> values;
    values.reserve(params.size());
    for (const std::string& p : params) values.push_back(p.c_str());
    PGresult* r = PQexecParams(conn_, sql, static_cast<int>(values.size()), nullptr, values.data(), nullptr, nullptr,
                               /*resultFormat=*/0);
    const ExecStatusType st = r ? PQresultStatus(r) : PGRES_FATAL_ERROR;
    if (st == PGRES_COMMAND_OK || st == PGRES_TUPLES_OK) return PgResult(r);
    const char* state = r ? PQresultErrorField(r, PG_DIAG_SQLSTATE) : nullptr;
    const std::string code = state ? state : "";
    std::string msg = OneLine(r ? PQresultErrorMessage(r) : PQerrorMessage(conn_));
    if (msg.empty()) msg = OneLine(PQerrorMessage(conn_));
    if (r) PQclear(r);
    sql_failed_ = true;
    transient_ = PQstatus(conn_) == CONNECTION_BAD || code.empty() || absl::StartsWith(code, "08") ||
                 code == "40001" || code == "40P01" || code == "57P01" || code == "57P02" || code == "57P03";
    return absl::InternalError(msg);
  }

  bool sql_failed() const { return sql_failed_; }
  bool transient() const { return transient_; }
  // A previous attempt's COMMIT got no answer: it may have committed.
  bool after_lost_commit() const { return after_lost_commit_; }

 private:
  PGconn* conn_;
  bool after_lost_commit_;
  bool sql_failed_ = false;
  bool transient_ = false;
};

// One connection and its mutex; reconnects when the connection broke.
class PgSession {
 public:
  PgSession(std::string conninfo, std::string shown) : conninfo_(std::move(conninfo)), shown_(std::move(shown)) {}
  ~PgSession() {
    if (conn_) PQfinish(conn_);
  }
  PgSession(const PgSession&) = delete;
  PgSession& operator=(const PgSession&) = delete;

  // Runs `body` inside `begin` ... COMMIT (no transaction when `begin` is null), retrying
  // transient failures on a fresh connection. `what` names the operation in errors.
  absl::Status Run(const char* begin, absl::string_view what, absl::FunctionRef<absl::Status(PgTx&)> body) {
    std::lock_guard<std::mutex> lock(mu_);
    std::string last;
    bool lost_commit = false;
    for (int attempt = 0; attempt < kAttempts; ++attempt) {
      if (attempt > 0) std::this_thread::sleep_for(std::chrono::milliseconds(25 << (2 * (attempt - 1))));
      if (!conn_ || PQstatus(conn_) != CONNECTION_OK) {
        if (absl::Status c = ConnectLocked(); !c.ok()) {
          last = std::string(c.message());
          continue;
        }
      }
      PgTx tx(conn_, lost_commit);
      absl::Status s;
      if (begin) s = tx.Exec(begin).status();
      if (s.ok()) s = body(tx);
      bool committing = false;
      if (s.ok() && begin) {
        committing = true;
        s = tx.Exec("COMMIT").status();
      }
      if (s.ok()) return s;
      if (begin && PQstatus(conn_) == CONNECTION_OK && PQtransactionStatus(conn_) != PQTRANS_IDLE) {
        PQclear(PQexec(conn_, "ROLLBACK"));
      }
      if (!tx.sql_failed()) return s;  // the body's own answer (NOT_FOUND, a file error)
      if (!tx.transient()) return absl::InternalError(absl::StrCat(shown_, ": ", what, ": ", s.message()));
      lost_commit = lost_commit || committing;
      last = std::string(s.message());
    }
    return absl::UnavailableError(
        absl::StrCat(shown_, ": ", what, ": ", last, " (failed ", kAttempts, " times, the last on a fresh connection)"));
  }

  // Connects now (Open reports a bad URL at once).
  absl::Status Connect() {
    std::lock_guard<std::mutex> lock(mu_);
    return ConnectLocked();
  }

 private:
  absl::Status ConnectLocked() {
    if (conn_) PQfinish(conn_);
    // Defaults before the expanded dbname, so the URL's own values win.
    const char* keys[] = {"connect_timeout", "fallback_application_name", "dbname", nullptr};
    const char* values[] = {"10", "voxcast-server", conninfo_.c_str(), nullptr};
    conn_ = PQconnectdbParams(keys, values, /*expand_dbname=*/1);
    if (conn_ && PQstatus(conn_) == CONNECTION_OK) return absl::OkStatus();
    std::string msg = conn_ ? OneLine(PQerrorMessage(conn_)) : "out of memory";
    const std::string password = PasswordOf(conninfo_);
    if (!password.empty()) absl::StrReplaceAll({{password, "***"}}, &msg);
    if (conn_) PQfinish(conn_);
    conn_ = nullptr;
    return absl::UnavailableError(absl::StrCat(shown_, ": cannot connect: ", msg));
  }

  std::mutex mu_;
  PGconn* conn_ = nullptr;
  const std::string conninfo_;
  const std::string shown_;
};

constexpr char kReadOnly[] = "BEGIN ISOLATION LEVEL REPEATABLE READ READ ONLY";
constexpr char kWrite[] = "BEGIN ISOLATION LEVEL READ COMMITTED";

class PostgresCatalog final : public Catalog {
 public:
  explicit PostgresCatalog(const std::string& url) : shown_(Redact(url)), main_(url, shown_), encode_(url, shown_) {}

  absl::Status Init() {
    VOXCAST_RETURN_IF_ERROR(main_.Connect());
    return main_.Run(kWrite, "creating the schema", [&](PgTx& tx) -> absl::Status {
      VOXCAST_RETURN_IF_ERROR(tx.Exec("SELECT pg_advisory_xact_lock($1::bigint)", {absl::StrCat(kSchemaLock)}).status());
      VOXCAST_ASSIGN_OR_RETURN(PgResult r, tx.Exec("SELECT to_regclass('voxcast_schema') IS NOT NULL"));
      if (!r.Bool(0, 0)) {
        for (const char* sql : kSchemaVersion2) VOXCAST_RETURN_IF_ERROR(tx.Exec(sql).status());
      }
      VOXCAST_ASSIGN_OR_RETURN(PgResult v, tx.Exec("SELECT COALESCE(MAX(version), 0) FROM voxcast_schema"));
      const int64_t version = v.Int(0, 0);
      if (version > kSchemaVersion) {
        return absl::FailedPreconditionError(absl::StrCat(shown_, ": schema version ", version,
                                                          " is newer than this server's (", kSchemaVersion, ")"));
      }
      for (int64_t from = std::max<int64_t>(version, 1); from < kSchemaVersion; ++from) {
        for (const char* sql : kUpgrades[from - 1]) VOXCAST_RETURN_IF_ERROR(tx.Exec(sql).status());
      }
      return absl::OkStatus();
    });
  }

  absl::StatusOr<bool> HasStudy(const std::string& id) const override {
    bool found = false;
    VOXCAST_RETURN_IF_ERROR(main_.Run(nullptr, absl::StrCat("checking study ", id), [&](PgTx& tx) -> absl::Status {
      VOXCAST_ASSIGN_OR_RETURN(PgResult r, tx.Exec("SELECT 1 FROM studies WHERE id = $1", {id}));
      found = r.rows() > 0;
      return absl::OkStatus();
    }));
    return found;
  }

  absl::StatusOr<OwnerUsage> Usage(const std::string& owner) const override {
    OwnerUsage used;
    VOXCAST_RETURN_IF_ERROR(main_.Run(kReadOnly, "counting an owner's studies", [&](PgTx& tx) -> absl::Status {
      VOXCAST_ASSIGN_OR_RETURN(used, UsageIn(tx, owner));
      return absl::OkStatus();
    }));
    return used;
  }

  absl::StatusOr<std::string> InsertStudy(StoredStudy& out, const StudyQuota& quota, bool reuse_same_series) override {
    int64_t created = 0;
    std::string same;
    VOXCAST_RETURN_IF_ERROR(main_.Run(
        kWrite, absl::StrCat("adding study ", out.id, " ('", out.name, "')"), [&](PgTx& tx) -> absl::Status {
          // This call drew the id and made its directory: a row with it is this call's own,
          // committed by an attempt whose COMMIT lost its answer.
          same.clear();
          VOXCAST_ASSIGN_OR_RETURN(PgResult mine, tx.Exec("SELECT created_unix_ms FROM studies WHERE id = $1", {out.id}));
          if (mine.rows() > 0) {
            created = mine.Int(0, 0);
            return absl::OkStatus();
          }
          VOXCAST_RETURN_IF_ERROR(tx.Exec("SELECT pg_advisory_xact_lock($1::bigint)", {absl::StrCat(kAddLock)}).status());
          // Under the add lock, so of two replicas adding one series the second finds the first.
          if (reuse_same_series && !out.content_hash.empty()) {
            VOXCAST_ASSIGN_OR_RETURN(same, FindSameIn(tx, out.owner, out.series_uid, out.content_hash));
            if (!same.empty()) return absl::OkStatus();  // commits nothing
          }
          if (quota.limited()) {  // under the add lock: every replica's adds in turn
            uint64_t adding = 0;
            for (const StoredEncoding& e : out.encodings) adding += e.bytes;
            VOXCAST_ASSIGN_OR_RETURN(const OwnerUsage used, UsageIn(tx, out.owner));
            VOXCAST_RETURN_IF_ERROR(CheckQuota(used, adding, quota));
          }
          VOXCAST_ASSIGN_OR_RETURN(PgResult newest, tx.Exec("SELECT COALESCE(MAX(created_unix_ms), 0) FROM studies"));
          last_created_ms_ = std::max(last_created_ms_, newest.Int(0, 0));
          created = std::max(NowUnixMs(), last_created_ms_ + 1);
          last_created_ms_ = created;  // also if this attempt rolls back: only ever later
          static const std::string kInsert = absl::StrCat(
              "INSERT INTO studies (", kStudyColumns,
              ") VALUES ($1, $2, $3::bigint, $4::bigint, $5::bigint, $6::bigint, $7::float8, $8::float8, $9::float8, "
              "$10, $11::integer, $12::float8, $13::float8, $14::bigint, $15::bigint, $16, $17, $18, $19, $20, $21, "
              "$22, $23, $24, $25, $26, $27, $28)");
          std::vector<std::string> values = {
              out.id, out.name, absl::StrCat(out.dims.x), absl::StrCat(out.dims.y), absl::StrCat(out.dims.z),
              absl::StrCat(out.dims.t), Float(out.spacing[0]), Float(out.spacing[1]), Float(out.spacing[2]),
              std::string(VoxelTypeName(out.type)), absl::StrCat(out.bits_stored), Float(out.min), Float(out.max),
              absl::StrCat(out.original_bytes), absl::StrCat(created), out.owner, out.content_hash};
          for (const std::string* f : IdentityFields(out)) values.push_back(*f);
          VOXCAST_RETURN_IF_ERROR(tx.Exec(kInsert.c_str(), values).status());
          for (StoredEncoding e : out.encodings) {
            e.created_unix_ms = created;
            VOXCAST_RETURN_IF_ERROR(InsertEncoding(tx, out.id, e));
          }
          return absl::OkStatus();
        }));
    if (!same.empty()) return same;
    out.created_unix_ms = created;
    for (StoredEncoding& e : out.encodings) e.created_unix_ms = created;
    return std::string();
  }

  absl::StatusOr<std::string> FindSame(const std::string& owner, const std::string& series_uid,
                                       const std::string& content_hash) const override {
    std::string same;
    VOXCAST_RETURN_IF_ERROR(
        main_.Run(kReadOnly, absl::StrCat("looking for series ", series_uid), [&](PgTx& tx) -> absl::Status {
          VOXCAST_ASSIGN_OR_RETURN(same, FindSameIn(tx, owner, series_uid, content_hash));
          return absl::OkStatus();
        }));
    return same;
  }

  absl::StatusOr<std::vector<StoredStudy>> Query(const std::string& id) const override {
    static const std::string kStudy = absl::StrCat("SELECT ", kStudyColumns, " FROM studies WHERE id = $1");
    static const std::string kEncodings = absl::StrCat(
        "SELECT ", kEncodingColumns, " FROM encodings WHERE study_id = $1 ORDER BY codec <> 'original', seq");
    return Read(absl::StrCat("reading study ", id), kStudy, kEncodings, {id});
  }

  absl::StatusOr<std::vector<StoredStudy>> Find(const StudyFilter& filter) const override {
    static const std::string kStudies =
        absl::StrCat("SELECT ", kStudyColumns, " FROM studies WHERE ", kFilter, " ORDER BY created_unix_ms, seq");
    static const std::string kEncodings =
        absl::StrCat("SELECT ", kEncodingColumns, " FROM encodings WHERE study_id IN (SELECT id FROM studies WHERE ",
                     kFilter, ") ORDER BY codec <> 'original', seq");
    return Read("reading studies", kStudies, kEncodings,
                {filter.patient_id, filter.study_uid, filter.modality, filter.study_date_from, filter.study_date_to,
                 absl::StrCat(filter.created_after_unix_ms)});
  }

  absl::Status DeleteStudy(const std::string& id) override {
    return main_.Run(kWrite, absl::StrCat("deleting study ", id), [&](PgTx& tx) -> absl::Status {
      // The encodings go with the row (ON DELETE CASCADE).
      VOXCAST_ASSIGN_OR_RETURN(PgResult r, tx.Exec("DELETE FROM studies WHERE id = $1", {id}));
      if (r.Affected() == 0 && !tx.after_lost_commit()) return NoSuchStudy(id);
      return absl::OkStatus();
    });
  }

  absl::StatusOr<std::string> ReplaceEncoding(const std::string& id, const StoredEncoding& e) override {
    std::string replaced;
    VOXCAST_RETURN_IF_ERROR(
        encode_.Run(kWrite, absl::StrCat("replacing the ", StoredCodecName(e.codec), " encoding of study ", id),
                    [&](PgTx& tx) -> absl::Status {
                      // The study's row lock until the row commits: a Delete of the study, or
                      // another replica's replacement of this codec, waits.
                      VOXCAST_ASSIGN_OR_RETURN(PgResult r, tx.Exec("SELECT 1 FROM studies WHERE id = $1 FOR UPDATE", {id}));
                      if (r.rows() == 0) return NoSuchStudy(id);
                      VOXCAST_ASSIGN_OR_RETURN(PgResult old, tx.Exec("SELECT file FROM encodings WHERE study_id = $1 AND "
                                                                     "codec = $2",
                                                                     {id, StoredCodecName(e.codec)}));
                      replaced = old.rows() > 0 ? old.Text(0, 0) : "";
                      // A retry after a lost COMMIT finds its own row: nothing was replaced by it.
                      if (tx.after_lost_commit() && replaced == e.FileName()) replaced.clear();
                      VOXCAST_RETURN_IF_ERROR(tx.Exec("DELETE FROM encodings WHERE study_id = $1 AND codec = $2",
                                                      {id, StoredCodecName(e.codec)})
                                                  .status());
                      return InsertEncoding(tx, id, e);
                    }));
    return replaced;
  }

  absl::Status MarkUnavailable(const std::string& id, StoredCodec codec, const std::string& file,
                               const std::string& why) override {
    return main_.Run(kWrite, absl::StrCat("marking study ", id, ": ", file, " unavailable"), [&](PgTx& tx) {
      return tx
          .Exec("UPDATE encodings SET unavailable = $1 WHERE study_id = $2 AND codec = $3 AND file = $4",
                {why, id, StoredCodecName(codec), file})
          .status();
    });
  }

  absl::StatusOr<std::map<std::string, std::set<std::string>>> Files() const override {
    std::map<std::string, std::set<std::string>> files;
    VOXCAST_RETURN_IF_ERROR(main_.Run(kReadOnly, "listing the catalog's files", [&](PgTx& tx) -> absl::Status {
      files.clear();
      VOXCAST_ASSIGN_OR_RETURN(PgResult s, tx.Exec("SELECT id FROM studies"));
      for (int i = 0; i < s.rows(); ++i) files[s.Text(i, 0)];
      VOXCAST_ASSIGN_OR_RETURN(PgResult e, tx.Exec("SELECT study_id, file FROM encodings"));
      for (int i = 0; i < e.rows(); ++i) files[e.Text(i, 0)].insert(e.Text(i, 1));
      return absl::OkStatus();
    }));
    return files;
  }

  absl::Status SweepExclusively(absl::FunctionRef<absl::Status()> sweep) override {
    // A session lock on its own connection (encode_ is idle during Open), held for the sweep.
    bool got = false;
    VOXCAST_RETURN_IF_ERROR(encode_.Run(nullptr, "locking the sweep", [&](PgTx& tx) -> absl::Status {
      VOXCAST_ASSIGN_OR_RETURN(PgResult r, tx.Exec("SELECT pg_try_advisory_lock($1::bigint)", {absl::StrCat(kSweepLock)}));
      got = r.Bool(0, 0);
      return absl::OkStatus();
    }));
    if (!got) return absl::OkStatus();  // another replica is sweeping
    absl::Status s = sweep();
    encode_
        .Run(nullptr, "unlocking the sweep",
             [&](PgTx& tx) { return tx.Exec("SELECT pg_advisory_unlock($1::bigint)", {absl::StrCat(kSweepLock)}).status(); })
        .IgnoreError();  // a lost connection released it already
    return s;
  }

 private:
  absl::Status InsertEncoding(PgTx& tx, const std::string& id, const StoredEncoding& e) const {
    return tx
        .Exec("INSERT INTO encodings (study_id, codec, params, file, bytes, compression_ratio, psnr_range_db, "
              "max_abs_err, created_unix_ms, unavailable) VALUES ($1, $2, $3, $4, $5::bigint, $6::float8, $7::float8, "
              "$8::float8, $9::bigint, $10)",
              {id, StoredCodecName(e.codec), ParamsToJson(e.params), e.FileName(), absl::StrCat(e.bytes),
               Float(e.compression_ratio), Float(e.psnr_range_db), Float(e.max_abs_err),
               absl::StrCat(e.created_unix_ms), e.unavailable})
        .status();
  }

  static absl::StatusOr<OwnerUsage> UsageIn(PgTx& tx, const std::string& owner) {
    VOXCAST_ASSIGN_OR_RETURN(
        PgResult r, tx.Exec("SELECT (SELECT COUNT(*) FROM studies WHERE owner = $1), "
                            "(SELECT COALESCE(SUM(e.bytes), 0) FROM encodings e JOIN studies s ON e.study_id = s.id "
                            "WHERE s.owner = $1)",
                            {owner}));
    return OwnerUsage{r.Int(0, 0), static_cast<uint64_t>(r.Int(0, 1))};
  }

  static absl::StatusOr<std::string> FindSameIn(PgTx& tx, const std::string& owner, const std::string& series_uid,
                                                const std::string& content_hash) {
    VOXCAST_ASSIGN_OR_RETURN(
        PgResult r, tx.Exec("SELECT s.id FROM studies s WHERE s.owner = $1 AND s.series_uid = $2 AND s.content_hash = $3 "
                            "AND NOT EXISTS (SELECT 1 FROM encodings e WHERE e.study_id = s.id AND "
                            "e.codec = 'original' AND e.unavailable <> '') ORDER BY s.created_unix_ms, s.seq LIMIT 1",
                            {owner, series_uid, content_hash}));
    return r.rows() > 0 ? r.Text(0, 0) : std::string();
  }

  // The studies `studies` selects (kStudyColumns) with the encodings `encodings` selects
  // (kEncodingColumns; rows of other studies are skipped), both with `params`, in one
  // read-only snapshot.
  absl::StatusOr<std::vector<StoredStudy>> Read(const std::string& what, const std::string& studies,
                                                const std::string& encodings,
                                                const std::vector<std::string>& params) const {
    std::vector<StoredStudy> out;
    VOXCAST_RETURN_IF_ERROR(main_.Run(kReadOnly, what, [&](PgTx& tx) -> absl::Status {
      out.clear();
      VOXCAST_ASSIGN_OR_RETURN(PgResult st, tx.Exec(studies.c_str(), params));
      std::map<std::string, size_t> at;
      for (int i = 0; i < st.rows(); ++i) {
        VOXCAST_ASSIGN_OR_RETURN(StoredStudy s, StudyFromRow(PgRow(st, i), shown_));
        at[s.id] = out.size();
        out.push_back(std::move(s));
      }
      if (out.empty()) return absl::OkStatus();
      VOXCAST_ASSIGN_OR_RETURN(PgResult se, tx.Exec(encodings.c_str(), params));
      for (int i = 0; i < se.rows(); ++i) {
        auto it = at.find(se.Text(i, 0));
        if (it == at.end()) continue;
        StoredStudy& s = out[it->second];
        VOXCAST_ASSIGN_OR_RETURN(StoredEncoding e, EncodingFromRow(PgRow(se, i), s.id, shown_));
        s.encodings.push_back(std::move(e));
      }
      return absl::OkStatus();
    }));
    return out;
  }

  const std::string shown_;  // the URL without its password
  mutable PgSession main_;    // reads, InsertStudy, DeleteStudy
  mutable PgSession encode_;  // ReplaceEncoding (holds a row lock during the file write), the sweep lock
  int64_t last_created_ms_ = 0;  // the newest creation time this catalog saw (main_'s lock)
};

}  // namespace

absl::StatusOr<std::unique_ptr<Catalog>> OpenPostgresCatalog(const std::string& url) {
  auto catalog = std::make_unique<PostgresCatalog>(url);
  VOXCAST_RETURN_IF_ERROR(catalog->Init());
  return std::unique_ptr<Catalog>(std::move(catalog));
}

}  // namespace store_internal
}  // namespace voxcast
