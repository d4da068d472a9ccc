// The study store's catalog (internal to server/store): the rows of studies and their
// encodings, behind one interface with two implementations. The store (study_store.cc)
// owns the objects (object_store.h); a catalog owns only rows, and the order in which a row commits relative
// to a file operation is the store's.
//
//   SqliteCatalog    ROOT/catalog.sqlite, the single-node default (sqlite_catalog.cc)
//   PostgresCatalog  a PostgreSQL database shared by replicas on several machines that
//                    share ROOT on a volume (postgres_catalog.cc)
#ifndef VOXCAST_SERVER_STORE_CATALOG_H_
#define VOXCAST_SERVER_STORE_CATALOG_H_

#include <cstdint>
#include <map>
#include <memory>
#include <set>
#include <string>
#include <vector>

#include "absl/functional/function_ref.h"
#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "server/store/study_store.h"

namespace voxcast {
namespace store_internal {

// errno as a status naming `path`: NOT_FOUND, PERMISSION_DENIED, RESOURCE_EXHAUSTED or
// INTERNAL (file_object_store.cc).
absl::Status ErrnoStatus(int err, const std::string& path, absl::string_view what);
absl::Status FsyncDir(const std::string& dir);
// The original's file name, and the stem and extension every encoding of `c` is named by
// ("original" ".nrrd", "esw" ".esw", "keyblock" ".kbk"); encodings since schema 2 are named
// STEM-GENERATION.EXT, earlier ones STEM.EXT.
std::string FileNameOf(StoredCodec c);
std::string FileStemOf(StoredCodec c);
std::string FileExtensionOf(StoredCodec c);
// Whether `name` (a file inside a study's directory, not derived/) is named like an encoding
// of some codec: the sweep removes such files when no row names them.
bool LooksLikeEncodingFile(const std::string& name);
bool ParseCodec(const std::string& name, StoredCodec& out);
// NOT_FOUND "study 'ID' not found".
absl::Status NoSuchStudy(const std::string& id);
int64_t NowUnixMs();
// Encoder flags as the JSON object the catalogs store, and back (DataLoss naming `what`).
std::string ParamsToJson(const std::map<std::string, std::string>& params);
absl::Status ParamsFromJson(const std::string& json, absl::string_view what, std::map<std::string, std::string>& out);

// The columns both catalogs select of `studies` and of `encodings`, in the order
// StudyFromRow and EncodingFromRow read them; the identity columns are in
// kIdentityFieldNames order.
inline constexpr char kStudyColumns[] =
    "id, name, dim_x, dim_y, dim_z, dim_t, spacing_x, spacing_y, spacing_z, voxel_type, bits_stored, min_value, "
    "max_value, original_bytes, created_unix_ms, owner, content_hash, modality, patient_id, patient_name, study_uid, "
    "series_uid, study_date, study_time, study_description, series_description, body_part_examined, accession_number";
inline constexpr int kFirstIdentityColumn = 17;
inline constexpr char kEncodingColumns[] =
    "study_id, codec, params, file, bytes, compression_ratio, psnr_range_db, max_abs_err, created_unix_ms, unavailable";

// One row of a query's result, column by column, as each catalog's client library gives it.
class Row {
 public:
  virtual ~Row() = default;
  virtual std::string Text(int column) const = 0;
  virtual int64_t Int(int column) const = 0;
  virtual double Real(int column) const = 0;
};
// A row of kStudyColumns (no encodings); DataLoss naming `catalog` for a value no server
// writes.
absl::StatusOr<StoredStudy> StudyFromRow(const Row& row, absl::string_view catalog);
// A row of kEncodingColumns of study `study_id`; DataLoss naming `catalog` and the study.
absl::StatusOr<StoredEncoding> EncodingFromRow(const Row& row, const std::string& study_id, absl::string_view catalog);

class Catalog {
 public:
  virtual ~Catalog() = default;

  // Whether study `id` has a row.
  virtual absl::StatusOr<bool> HasStudy(const std::string& id) const = 0;
  // Commits `s`'s row and the rows of `s.encodings` (the original) in one transaction. Sets
  // s.created_unix_ms (and the encodings') inside that transaction to a time after every
  // study's in the catalog, so creation times strictly increase across all writers. With a
  // limited `quota`, RESOURCE_EXHAUSTED when s.owner's studies, with this one, would pass it
  // (counted in the same transaction, so concurrent adds cannot both slip under). With
  // `reuse_same_series` and a content hash, a study FindSame would find (looked for in the
  // same transaction, before the quota) is returned by id and nothing is inserted; "" when
  // `s` was inserted.
  virtual absl::StatusOr<std::string> InsertStudy(StoredStudy& s, const StudyQuota& quota,
                                                  bool reuse_same_series) = 0;
  // The oldest study of `owner` with `series_uid` and `content_hash` whose original is
  // available; "" when there is none.
  virtual absl::StatusOr<std::string> FindSame(const std::string& owner, const std::string& series_uid,
                                               const std::string& content_hash) const = 0;
  // What `owner`'s studies hold.
  virtual absl::StatusOr<OwnerUsage> Usage(const std::string& owner) const = 0;
  // Study `id` with its encodings (none found: empty), the original first, then by
  // creation. Encoding keys are "studies/ID/FILE"; the store fills in dir and path.
  virtual absl::StatusOr<std::vector<StoredStudy>> Query(const std::string& id) const = 0;
  // The same for every study `filter` matches, oldest first; its values are bound as
  // parameters of one fixed statement.
  virtual absl::StatusOr<std::vector<StoredStudy>> Find(const StudyFilter& filter) const = 0;
  // Removes the study's rows (NOT_FOUND when there are none).
  virtual absl::Status DeleteStudy(const std::string& id) = 0;
  // Replaces study `id`'s row of e.codec by `e`, whose object (e.FileName()) is already in
  // place, and returns the file name the replaced row named ("" when there was none).
  // NOT_FOUND when the study has no row.
  virtual absl::StatusOr<std::string> ReplaceEncoding(const std::string& id, const StoredEncoding& e) = 0;
  // Marks the row of study `id`'s encoding of `codec` naming `file` unavailable because of
  // `why` (a row naming another file is left alone: it was replaced meanwhile).
  virtual absl::Status MarkUnavailable(const std::string& id, StoredCodec codec, const std::string& file,
                                       const std::string& why) = 0;
  // Study id -> names of the files its encoding rows reference.
  virtual absl::StatusOr<std::map<std::string, std::set<std::string>>> Files() const = 0;
  // Runs `sweep` unless another opener of the same catalog is running one (then it returns
  // OK without running it).
  virtual absl::Status SweepExclusively(absl::FunctionRef<absl::Status()> sweep) = 0;
};

// ROOT/catalog.sqlite; FailedPrecondition for a schema newer than this server's.
absl::StatusOr<std::unique_ptr<Catalog>> OpenSqliteCatalog(const std::string& path);
// `url`: "postgresql://..." or a libpq keyword string. UNAVAILABLE (naming the URL without
// its password) when the server cannot be reached.
absl::StatusOr<std::unique_ptr<Catalog>> OpenPostgresCatalog(const std::string& url);

}  // namespace store_internal
}  // namespace voxcast

#endif  // VOXCAST_SERVER_STORE_CATALOG_H_
