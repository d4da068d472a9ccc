// Bringing studies into the store, whatever front end asks: a server path inside the
// ingest roots, a PACS (DICOMweb or DIMSE, server/pacs/pacs.h), or an upload assembled file
// by file in a scratch folder under the store. Every input is hostile until checked
// (common/volume/read_policy.h): paths stay inside their roots, sizes are checked before
// allocation, at most `load slots` studies load at once, and a failure leaves the store as
// it was (the scratch folder goes however the call ends). Every path stores the same way:
// with its thumbnail (thumbnail.h), and a series the caller has stored already (same series
// UID, same voxels) is answered with that study, flagged `existing`, storing nothing.
#ifndef VOXCAST_SERVER_ENGINE_INGEST_H_
#define VOXCAST_SERVER_ENGINE_INGEST_H_

#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/volume/read_policy.h"
#include "server/store/study_store.h"

namespace voxcast {

// Ingest of a path or from a PACS (v1::IngestRequest).
struct IngestCall {
  std::string path;        // an absolute server path (inside an ingest root) ...
  std::string pacs_url;    // ... or a PACS to retrieve `study_uid` from
  std::string study_uid, series_uid;
  std::string name;        // display name; default: the path or the study UID
};

// How long a call may wait, and whether it was given up.
struct CallLife {
  std::function<bool()> cancelled = [] { return false; };
  std::chrono::system_clock::time_point deadline = std::chrono::system_clock::time_point::max();
};

class StudyIngest {
 public:
  // Limits on one upload (RESOURCE_EXHAUSTED beyond them) and on one data chunk
  // (INVALID_ARGUMENT).
  static constexpr uint64_t kMaxUploadBytes = uint64_t{4} << 30;
  static constexpr int64_t kMaxUploadFiles = 100000;
  static constexpr size_t kMaxChunkBytes = size_t{4} << 20;

  explicit StudyIngest(StudyStore& store) : store_(store) {}

  // PACS hosts ingest may connect to: "HOST" or "HOST:PORT", HOST a glob (fnmatch, case
  // blind). Empty (the default): ingest from a PACS is refused.
  void set_pacs_allowlist(std::vector<std::string> allow) { pacs_allow_ = std::move(allow); }
  // Directories a path may be read from, canonical (CanonicalRoot). Empty (the default): a
  // path is refused.
  void set_ingest_roots(std::vector<std::string> roots) { ingest_roots_ = std::move(roots); }
  // The largest decoded study an ingest may allocate. 0: the readers' own 2^40.
  void set_max_study_bytes(uint64_t bytes) { max_study_bytes_ = bytes; }
  uint64_t max_study_bytes() const { return max_study_bytes_; }
  // Studies loaded at once (path, upload and PACS together); later ones wait for a slot.
  void set_max_concurrent_loads(int n) { load_slots_ = std::max(1, n); }

  // RESOURCE_EXHAUSTED when `owner` has no room left for another study.
  absl::Status CheckRoom(const AddOptions& owner) const;
  absl::StatusOr<StoredStudy> Ingest(const IngestCall& call, const AddOptions& owner, const CallLife& life);

  // One upload: files announced one by one (relative path and size), then their bytes.
  class Upload {
   public:
    ~Upload();
    absl::Status File(const std::string& relative_path, uint64_t size);
    absl::Status Data(const std::string& data);
    // Loads what arrived (one file, the one .nhdr/.mhd header among several, or else the
    // folder as a DICOM series) and adds it to the store.
    absl::StatusOr<StoredStudy> Finish(std::string name, const std::string& series_uid, const AddOptions& owner,
                                       const CallLife& life);

   private:
    friend class StudyIngest;
    struct State;
    explicit Upload(StudyIngest& ingest, std::unique_ptr<State> state);
    StudyIngest& ingest_;
    std::unique_ptr<State> state_;
  };
  // A new upload in its own scratch folder (refused at once when `owner` has no room).
  absl::StatusOr<std::unique_ptr<Upload>> BeginUpload(const AddOptions& owner);

  // Study `s`'s thumbnail PNG: the one made at ingest, or, for a study stored before
  // thumbnails were (or whose thumbnail write was lost), one made now from its original (in
  // a load slot) and kept.
  absl::StatusOr<std::string> Thumbnail(const StoredStudy& s, const CallLife& life);

 private:
  // Runs `load` once a load slot is free (waiting while the call lives).
  absl::StatusOr<Study> LoadInSlot(const CallLife& life, const std::function<absl::StatusOr<Study>()>& load);
  ReadPolicy Policy(std::vector<std::string> roots, bool plain_data_file_names) const;
  absl::StatusOr<Study> RetrieveFromPacs(const IngestCall& call, const CallLife& life);
  // Adds a loaded study for `owner` with its thumbnail, or finds it stored already.
  absl::StatusOr<StoredStudy> Store(const Study& study, const std::string& name, const AddOptions& owner);

  StudyStore& store_;
  std::vector<std::string> pacs_allow_;
  std::vector<std::string> ingest_roots_;
  uint64_t max_study_bytes_ = 0;
  int load_slots_ = 2;
  std::mutex load_mu_;
  std::condition_variable load_cv_;
  int loads_running_ = 0;
};

}  // namespace voxcast

#endif  // VOXCAST_SERVER_ENGINE_INGEST_H_
