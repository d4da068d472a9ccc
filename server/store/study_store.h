// The study store (server/store): the objects of each study behind a storage interface
// (object_store.h: files under ROOT, or an S3-compatible object store), and a catalog of
// studies and their encodings: by default an embedded SQLite database (ROOT/catalog.sqlite),
// or a PostgreSQL database (StoreOptions::catalog_url) when replicas on several machines
// share the objects (on a volume, or in a bucket).
//
//   studies/ID/original.nrrd           the study as ingested (lossless)
//   studies/ID/esw-GGGGGGGGGGGGGGGG.esw      encodings, one per codec, each under a name of
//   studies/ID/keyblock-GGGGGGGGGGGGGGGG.kbk its own (16 random hex digits): a new encode of
//                                      a codec is written beside the old one, the catalog
//                                      switches to it, and only then is the old one removed
//   studies/ID/derived/NAME            artefacts computed from the study; an encoding's own
//                                      are named after its file (derived/esw-G....ranges)
//                                      and go with it; the study's own (its thumbnail,
//                                      derived/thumbnail.png) stay with the study
//
// and on the local disk, always:
//
//   ROOT/catalog.sqlite          the SQLite catalog
//   ROOT/studies/                the objects, unless StoreOptions::objects_url names others
//   ROOT/uploads/                scratch for uploads in progress and staged files
//   ROOT/.lock                   held (flock, shared) by every StudyStore open on ROOT
//
// Study ids are 16 random lower-case hex digits from the kernel's random source.
// Every write is atomic (an object is replaced whole); a study becomes visible only when its
// catalog row commits, after its objects are in place, and a delete removes the row first. A
// row never names a file other than the one it describes: a crash or a failed commit leaves
// the old row and its file as they were (and at most an unreferenced new file). Open, when it
// is the only opener (it can take the lock exclusively; with PostgreSQL, the replica that
// holds the sweep lock), removes leftover temporaries, objects without a row and
// ROOT/uploads, so the sweep never removes another opener's files in progress, and checks
// every row against its object (present, of the size the row says, and for local files a
// header the codec reads): a row that fails is marked unavailable with the reason, and is
// never served.
// Thread-safe; several processes on one node (replicas over one volume) may open one root at
// once, sharing the SQLite catalog.
#ifndef VOXCAST_SERVER_STORE_STUDY_STORE_H_
#define VOXCAST_SERVER_STORE_STUDY_STORE_H_

#include <array>
#include <functional>
#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/codec/container/byte_source.h"
#include "common/volume/study.h"
#include "server/store/object_store.h"

namespace voxcast {

enum class StoredCodec { kOriginal, kEsw, kKeyBlock };
const char* StoredCodecName(StoredCodec c);  // "original", "esw", "keyblock"

struct StoredEncoding {
  StoredCodec codec = StoredCodec::kOriginal;
  std::map<std::string, std::string> params;  // encoder flags without dashes
  std::string key;                            // the object: "studies/ID/esw-0123456789abcdef.esw"
  std::string path;                           // its file when the objects are files, else ""
  uint64_t bytes = 0;
  double compression_ratio = 1;
  double psnr_range_db = 0;  // 0: lossless
  double max_abs_err = 0;
  int64_t created_unix_ms = 0;
  // Why the encoding cannot be served ("" when it can): set when the store found its object
  // missing, of another size than the row says, or unreadable. Requests for it fail with
  // FAILED_PRECONDITION saying so; Newest() passes it over.
  std::string unavailable;

  // Its object's name inside the study ("esw-0123456789abcdef.esw").
  std::string FileName() const;
};

// What a principal may own (the tokens file's studies= and bytes=; 0: no limit). Checked
// when a study is added, inside the catalog's write transaction.
struct StudyQuota {
  int64_t max_studies = 0;
  uint64_t max_bytes = 0;  // stored bytes of every encoding of the owner's studies
  bool limited() const { return max_studies > 0 || max_bytes > 0; }
};

// What an owner's studies hold now.
struct OwnerUsage {
  int64_t studies = 0;
  uint64_t bytes = 0;  // every encoding's object, the originals included
};

// OK, or RESOURCE_EXHAUSTED naming the limit when `used` plus one more study of `adding`
// bytes would pass `quota`.
absl::Status CheckQuota(const OwnerUsage& used, uint64_t adding, const StudyQuota& quota);

struct AddOptions {
  std::string owner;  // who created it (a principal's stable id); "" without access control
  StudyQuota quota;   // the owner's limits (unchecked when !quota.limited())
  // Return a study already stored instead of a new one when it has the same owner, the same
  // (non-empty) series UID and the same voxels (StoredStudy::content_hash), and its original
  // is available; it comes back with `existing` set and nothing is written. Decided inside
  // the catalog's write transaction, so two concurrent adds of one series store it once.
  bool reuse_same_series = false;
  // Artefacts of the new study (name -> bytes), put as derived/NAME (DerivedKey) with the
  // original, before its row commits: the study never appears without them.
  std::map<std::string, std::string> derived;
};

// Which studies List returns: each non-empty field must match exactly (dates: inclusive
// bounds on study_date, DICOM DA, YYYYMMDD; a study without a date matches no bound).
struct StudyFilter {
  std::string patient_id;
  std::string study_uid;
  std::string modality;
  std::string study_date_from, study_date_to;
  int64_t created_after_unix_ms = 0;  // only studies created after this (a page token)
};

struct StoredStudy {
  std::string id;
  std::string name;
  Dims dims;
  std::array<double, 3> spacing = {1, 1, 1};
  VoxelType type = VoxelType::kU16;
  int bits_stored = 16;
  // The series' identity (common/volume/study.h, kIdentityFieldNames), as CleanIdentity
  // leaves it: columns of the catalog (schema 3), so they survive a restart whatever the
  // original's format keeps.
  std::string modality, patient_id, patient_name, study_uid, series_uid, study_date, study_time, study_description,
      series_description, body_part_examined, accession_number;
  // SHA-256 (64 hex digits) of the dims, the voxel type and every voxel, taken at Add for a
  // study with a series UID ("" otherwise, and for studies stored before schema 3): what
  // AddOptions::reuse_same_series compares.
  std::string content_hash;
  // Set by an Add that returned this study, already stored, instead of a new one; not a
  // catalog column.
  bool existing = false;
  double min = 0, max = 0;
  uint64_t original_bytes = 0;
  // Strictly increasing from one Add to the next (never equal for two studies of a store).
  int64_t created_unix_ms = 0;
  std::string dir;                       // the study's directory when objects are files, else ""
  std::string owner;                      // AddOptions::owner
  std::vector<StoredEncoding> encodings;  // the original first, then by creation time

  // The encoding of `codec`; nullptr when there is none (an unavailable one is returned:
  // check StoredEncoding::unavailable).
  const StoredEncoding* Find(StoredCodec codec) const;
  // The newest available compressed encoding; when there is none, nullptr if
  // `compressed_only`, else the original (what a request with an unspecified codec reads).
  const StoredEncoding* Newest(bool compressed_only) const;
};

// FAILED_PRECONDITION "study ID: its CODEC encoding is unavailable (WHY)" for an encoding
// marked unavailable, else OK.
absl::Status CheckAvailable(const std::string& study_id, const StoredEncoding& e);

// The object key of a derived artefact of encoding `e` ("studies/ID/derived/STEM.SUFFIX", STEM
// its file name without the extension): removed with the encoding.
std::string DerivedKeyOf(const std::string& study_id, const StoredEncoding& e, const std::string& suffix);

struct StoreOptions {
  // Where the catalog lives: "" for ROOT/catalog.sqlite; a PostgreSQL connection string
  // ("postgresql://user@host/db" or libpq keywords "host=... dbname=...") for a catalog
  // shared by several replicas. Its schema is created if absent.
  std::string catalog_url;
  // Where the studies' objects live: "" for files under ROOT/studies; "s3://BUCKET/PREFIX
  // ?endpoint=URL" for an S3-compatible object store (OpenS3ObjectStore in object_store.h).
  std::string objects_url;
  // Checks that an encoding's object is what its codec reads (its header and index and their
  // CRCs), for the check of every row at Open; local files only (a remote object is checked
  // for presence and size). Unset: sizes only.
  std::function<absl::Status(StoredCodec, std::unique_ptr<container::ByteSource>)> verify_encoding;
};

// The object key of a study's derived artefact `name` ("studies/ID/derived/NAME"), and the
// prefix of them all.
std::string DerivedKey(const std::string& study_id, const std::string& name);
std::string DerivedPrefix(const std::string& study_id);

class StudyStore {
 public:
  // Opens (creating if needed) the store at `root`, with the SQLite catalog.
  static absl::StatusOr<std::unique_ptr<StudyStore>> Open(const std::string& root);
  // UNAVAILABLE (naming the URL, never its password) when the PostgreSQL server cannot be
  // reached; FailedPrecondition for a catalog of a newer schema than this server's.
  static absl::StatusOr<std::unique_ptr<StudyStore>> Open(const std::string& root, const StoreOptions& options);
  virtual ~StudyStore() = default;

  const std::string& root() const { return root_; }
  // The studies' objects: encodings are read through Open(encoding.key) (ranged reads),
  // derived artefacts written and read under DerivedKey.
  virtual ObjectStore& objects() const = 0;

  // Stores `study` as a new study (original.nrrd, options.derived, catalog row) and returns
  // it, or the equal study already stored (options.reuse_same_series). RESOURCE_EXHAUSTED
  // naming the limit when it would take the owner past `options.quota`.
  virtual absl::StatusOr<StoredStudy> Add(const Study& study, const std::string& name,
                                          const AddOptions& options) = 0;
  absl::StatusOr<StoredStudy> Add(const Study& study, const std::string& name) { return Add(study, name, AddOptions()); }
  // What `owner`'s studies hold.
  virtual absl::StatusOr<OwnerUsage> Usage(const std::string& owner) const = 0;
  // NOT_FOUND for an unknown id.
  virtual absl::StatusOr<StoredStudy> Get(const std::string& id) const = 0;
  // By creation time, oldest first; those `filter` matches (the values are bound as SQL
  // parameters; a caller validates them: StudyFilterFromProto in server/api/requests.h).
  virtual absl::StatusOr<std::vector<StoredStudy>> List(const StudyFilter& filter) const = 0;
  absl::StatusOr<std::vector<StoredStudy>> List() const { return List(StudyFilter()); }
  virtual absl::Status Delete(const std::string& id) = 0;
  // Stores an encoded file's bytes as the study's encoding of `e.codec` (e.key and e.path
  // are set by the store), replacing an earlier one of that codec: the new object under a new
  // name, then the row, then the old object and its derived artefacts are removed. A failure
  // before the row commits leaves the old row and object exactly as they were. NOT_FOUND for
  // an unknown id.
  virtual absl::StatusOr<StoredEncoding> AddEncoding(const std::string& id, StoredEncoding e,
                                                     const std::string& file_bytes) = 0;
  // The original voxels.
  virtual absl::StatusOr<Study> LoadOriginal(const std::string& id) const = 0;

 protected:
  explicit StudyStore(std::string root) : root_(std::move(root)) {}
  std::string root_;
};

}  // namespace voxcast

#endif  // VOXCAST_SERVER_STORE_STUDY_STORE_H_
