// The study store (server/store): one directory per study under a root, and a catalog of
// studies and their encodings: by default an embedded SQLite database (root/catalog.sqlite),
// or a PostgreSQL database (StoreOptions::catalog_url) when replicas on several machines
// share the root on a volume.
//
//   ROOT/catalog.sqlite
//   ROOT/studies/ID/original.nrrd     the study as ingested (lossless)
//   ROOT/studies/ID/esw.esw           encodings, one file per codec (a new encode of the
//   ROOT/studies/ID/keyblock.kbk      same codec replaces the old one)
//   ROOT/studies/ID/derived/          artefacts computed from the study (TFs, vessel trees)
//   ROOT/uploads/                     scratch for uploads in progress (StudyService)
//   ROOT/.lock                        held (flock, shared) by every StudyStore open on ROOT
//
// Study ids are 16 random lower-case hex digits from the kernel's random source.
// Every write is atomic: a file is written to a temporary name in its directory, fsynced and
// renamed; a study becomes visible only when its catalog row commits, after its files are in
// place, and a delete removes the row first. A crash therefore never leaves a half-visible
// study; Open removes leftover temporaries, study directories without a row and ROOT/uploads
// when it is the only opener (it can take the lock exclusively), so the sweep never removes
// another opener's files in progress. Thread-safe; several processes on one node (replicas
// over one volume) may open one root at once, sharing the SQLite catalog.
#ifndef VOXCAST_SERVER_STORE_STUDY_STORE_H_
#define VOXCAST_SERVER_STORE_STUDY_STORE_H_

#include <array>
#include <cstdint>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/volume/study.h"

namespace voxcast {

enum class StoredCodec { kOriginal, kEsw, kKeyBlock };
const char* StoredCodecName(StoredCodec c);  // "original", "esw", "keyblock"

struct StoredEncoding {
  StoredCodec codec = StoredCodec::kOriginal;
  std::map<std::string, std::string> params;  // encoder flags without dashes
  std::string path;                           // absolute path of the file
  uint64_t bytes = 0;
  double compression_ratio = 1;
  double psnr_range_db = 0;  // 0: lossless
  double max_abs_err = 0;
  int64_t created_unix_ms = 0;
};

struct StoredStudy {
  std::string id;
  std::string name;
  Dims dims;
  std::array<double, 3> spacing = {1, 1, 1};
  VoxelType type = VoxelType::kU16;
  int bits_stored = 16;
  std::string modality;
  double min = 0, max = 0;
  uint64_t original_bytes = 0;
  // Strictly increasing from one Add to the next (never equal for two studies of a store).
  int64_t created_unix_ms = 0;
  std::string dir;                       // absolute path of the study's directory
  std::vector<StoredEncoding> encodings;  // the original first, then by creation time

  // The encoding of `codec`; nullptr when there is none.
  const StoredEncoding* Find(StoredCodec codec) const;
  // The newest compressed encoding; when there is none, nullptr if `compressed_only`, else
  // the original (what a request with an unspecified codec reads).
  const StoredEncoding* Newest(bool compressed_only) const;
};

struct StoreOptions {
  // Where the catalog lives: "" for ROOT/catalog.sqlite; a PostgreSQL connection string
  // ("postgresql://user@host/db" or libpq keywords "host=... dbname=...") for a catalog
  // shared by several replicas. Its schema is created if absent.
  std::string catalog_url;
};

class StudyStore {
 public:
  // Opens (creating if needed) the store at `root`, with the SQLite catalog.
  static absl::StatusOr<std::unique_ptr<StudyStore>> Open(const std::string& root);
  // UNAVAILABLE (naming the URL, never its password) when the PostgreSQL server cannot be
  // reached; FailedPrecondition for a catalog of a newer schema than this server's.
  static absl::StatusOr<std::unique_ptr<StudyStore>> Open(const std::string& root, const StoreOptions& options);
  virtual ~StudyStore() = default;

  const std::string& root() const { return root_; }

  // Stores `study` as a new study (original.nrrd + catalog row) and returns it.
  virtual absl::StatusOr<StoredStudy> Add(const Study& study, const std::string& name) = 0;
  // NOT_FOUND for an unknown id.
  virtual absl::StatusOr<StoredStudy> Get(const std::string& id) const = 0;
  // By creation time, oldest first.
  virtual absl::StatusOr<std::vector<StoredStudy>> List() const = 0;
  virtual absl::Status Delete(const std::string& id) = 0;
  // Stores an encoded file's bytes as the study's encoding of `e.codec` (e.path is set by
  // the store), replacing an earlier one of that codec. NOT_FOUND for an unknown id.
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
