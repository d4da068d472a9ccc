// Opened encodings of the store's studies ("volumes"): one reader per encoding, a brick
// source over it that decodes on demand through the shared BrickCache (compressed
// encodings), or the original's voxels counted in the cache's budget. Least recently used
// volumes close first; a volume still in use closes when its last user lets it go.
#ifndef VOXCAST_SERVER_ENGINE_VOLUMES_H_
#define VOXCAST_SERVER_ENGINE_VOLUMES_H_

#include <array>
#include <condition_variable>
#include <deque>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/codec/esw/decoder.h"
#include "common/codec/keyblock/decoder.h"
#include "server/api/requests.h"
#include "server/cache/brick_cache.h"
#include "server/render/keyimage.h"
#include "server/store/study_store.h"

namespace voxcast {

// A frame's coarse level, on the same patient grid as the frame (spacing times `factor`,
// the origin at the first cell's centre), for a first frame drawn before the fine bricks
// decode: ESW's cube means (§3.3's mean pyramid, its first level; factor 4), or the means
// of the KeyBlocks a KeyBlock frame's blocks refer to (one value per block).
struct CoarseLevel {
  Study study;
  std::unique_ptr<StudyBrickSource> source;  // over `study`, with the whole study's range
  std::array<int, 3> factor = {1, 1, 1};     // frame voxels per coarse voxel, per axis
  std::string what;                          // for the frame's note
  double decode_ms = 0;                      // reading the units and taking the means
};

// Readers of one ESW file that decode at once: EswReader serves one request at a time, so
// the bricks of a cold frame, which the renderer's threads load in parallel, decode on as
// many readers as there are cores. Each has its own caches, a share of one reader's.
class EswReaderPool {
 public:
  // `readers` are this pool's to lend; `first` (not owned) is lent too.
  EswReaderPool(esw::EswReader* first, std::vector<std::unique_ptr<esw::EswReader>> more);
  absl::StatusOr<Study> DecodeRegion(int64_t t, const Box& box);
  size_t size() const { return all_.size(); }

 private:
  std::vector<std::unique_ptr<esw::EswReader>> owned_;
  std::vector<esw::EswReader*> all_;
  std::mutex mu_;
  std::condition_variable cv_;
  std::vector<esw::EswReader*> idle_;
};

// An opened encoding of a study.
struct Volume {
  std::string study_id;
  StoredStudy info;
  StoredEncoding encoding;
  Study shell;                       // geometry for the backends (no voxels) ...
  std::unique_ptr<Study> original;   // ... or the original voxels
  std::unique_ptr<esw::EswReader> esw;
  std::unique_ptr<EswReaderPool> esw_pool;  // `esw` and more readers of its file, for bricks
  std::unique_ptr<keyblock::KeyBlockReader> kbk;
  std::mutex reader_mu;              // the KeyBlock reader serves one caller at a time
  std::unique_ptr<BrickSource> source;
  DecodingBrickSource* decoding = nullptr;  // `source` when it decodes on demand
  std::map<std::string, std::unique_ptr<KeyImageRenderer>> keyimages;  // per backend name, on `worker`
  size_t worker = 0;  // where its KeyImages live (KeyBlock renders by KeyImages run there)
  BrickCache* cache = nullptr;  // counts `original`'s voxels in the budget while it lives
  std::string holder;
  // Whether a frame has been rendered from the bricks since the volume opened (then it is
  // not cold: no preview), and the coarse levels made so far (a few recent frames).
  // `coarse_mu` guards both and is never held while decoding; `coarse_build_mu` makes one
  // coarse level at a time.
  std::mutex coarse_mu, coarse_build_mu;
  bool drawn = false;
  std::deque<std::pair<int64_t, std::shared_ptr<const CoarseLevel>>> coarse;

  const Study& study() const { return original ? *original : shell; }
  StudyFacts facts() const { return StudyFacts{info.dims.t, info.modality}; }
  ~Volume();
};

class VolumeSet {
 public:
  // `store` and `cache` outlive the set; KeyImages of a study live on one of `workers`.
  VolumeSet(StudyStore& store, BrickCache& cache, int workers, int max_open);
  ~VolumeSet();

  // The study's encoding `codec` (kNewest: its newest; with `prefer_original`, the original
  // where it is stored and available, else the newest), opened once and shared.
  // FailedPrecondition when the study has no such encoding or it is unavailable.
  absl::StatusOr<std::shared_ptr<Volume>> Open(const std::string& study_id, EncodingChoice codec,
                                               bool prefer_original = false);
  // Whether the volume Open would give for the same arguments is open already and has drawn a
  // frame from its bricks (Volume::drawn). Opens nothing.
  absl::StatusOr<bool> OpenAndDrawn(const std::string& study_id, EncodingChoice codec, bool prefer_original);
  // Forgets a study's volumes (after it was deleted or re-encoded).
  void Forget(const std::string& study_id);

  // Frame `t` of a volume decoded whole, with the study's geometry (t checked by the caller).
  static absl::StatusOr<Study> DecodeWholeFrame(Volume& vol, int64_t t);
  // Frame `t`'s coarse level (made once and kept for the few most recent frames);
  // Unimplemented for the original, which has none.
  static absl::StatusOr<std::shared_ptr<const CoarseLevel>> Coarse(Volume& vol, int64_t t);

 private:
  // The encoding of `info` Open reads for these arguments, checked to be available.
  static absl::StatusOr<const StoredEncoding*> Choose(const StoredStudy& info, EncodingChoice codec,
                                                      bool prefer_original);
  // The open volume of `e`, made the most recently used; null when it is not open.
  std::shared_ptr<Volume> FindLocked(const std::string& study_id, const StoredEncoding& e);

  StudyStore& store_;
  BrickCache& cache_;
  const int workers_;
  const int max_open_;
  std::mutex mu_;
  std::deque<std::shared_ptr<Volume>> volumes_;  // most recently used first
};

}  // namespace voxcast

#endif  // VOXCAST_SERVER_ENGINE_VOLUMES_H_
