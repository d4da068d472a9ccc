// Decoded bricks for the render path (server/cache): a byte-budgeted LRU cache shared by all
// studies, and a BrickSource that decodes from a compressed encoding only the bricks a
// render asks for, through that cache.
//
// A render plans first (PlanRender): it reads every brick's value range, drops the bricks
// outside the crop box and those the transfer function leaves transparent, and loads only
// the rest. Ranges of a compressed encoding are not in its file, so they are computed once
// per encoding (one full decode of each frame, the cost of a second encode pass at most)
// and kept in the study's derived/ directory (BrickRangeTable), after which a render
// decodes just the bricks it needs.
#ifndef VOXCAST_SERVER_CACHE_BRICK_CACHE_H_
#define VOXCAST_SERVER_CACHE_BRICK_CACHE_H_

#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <list>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <unordered_map>
#include <vector>

#include "absl/status/statusor.h"
#include "common/volume/box.h"
#include "common/volume/bricks.h"
#include "common/volume/study.h"
#include "server/cache/brick_ranges.h"

namespace voxcast {

struct BrickCacheStats {
  uint64_t hits = 0;
  uint64_t misses = 0;      // loads that had to decode
  uint64_t decodes = 0;     // bricks decoded (misses plus prefetches)
  uint64_t prefetched = 0;  // bricks decoded ahead of a request
  uint64_t evictions = 0;
  uint64_t bytes = 0;       // decoded bricks held now
  uint64_t budget = 0;
  uint64_t bricks = 0;      // held now
  uint64_t external = 0;    // bytes held elsewhere that count in the budget (SetExternal)
};

using BrickSamples = std::shared_ptr<const std::vector<float>>;

class BrickCache {
 public:
  explicit BrickCache(uint64_t budget_bytes);

  // The brick of (source, frame, brick) from the cache, or `decode`'s result, which is then
  // kept (least recently used bricks go first once the budget is passed; a brick larger
  // than the budget is returned but not kept). Concurrent requests for one missing brick
  // decode it once. `prefetch`: counted as a prefetch, not a miss.
  absl::StatusOr<BrickSamples> Get(uint64_t source, int64_t frame, int64_t brick,
                                   const std::function<absl::StatusOr<BrickSamples>()>& decode, bool prefetch = false);
  bool Contains(uint64_t source, int64_t frame, int64_t brick) const;
  // Forgets every brick of `source` (its encoding was replaced or deleted).
  void Drop(uint64_t source);
  BrickCacheStats stats() const;
  // Bytes held outside the cache that count in its budget, under `holder` (a render
  // worker's GL textures, an open study's original voxels); 0 forgets the holder. Decoded
  // bricks are evicted so that bricks and external bytes together stay within the budget.
  void SetExternal(const std::string& holder, uint64_t bytes);
  // Whether the external bytes alone pass `fraction` of the budget (then holders that can
  // let go should).
  bool ExternalOver(double fraction) const;

 private:
  struct Key {
    uint64_t source;
    int64_t frame, brick;
    bool operator==(const Key& o) const { return source == o.source && frame == o.frame && brick == o.brick; }
  };
  struct KeyHash {
    size_t operator()(const Key& k) const;
  };
  struct Entry {
    Key key;
    BrickSamples samples;
  };
  void EvictLocked();

  mutable std::mutex mu_;
  std::condition_variable cv_;
  uint64_t budget_;
  std::list<Entry> lru_;  // most recent first
  std::unordered_map<Key, std::list<Entry>::iterator, KeyHash> map_;
  std::unordered_map<Key, int, KeyHash> pending_;  // being decoded
  std::unordered_map<std::string, uint64_t> external_;  // holder -> bytes
  BrickCacheStats stats_;
};

// Bricks of a compressed encoding, decoded on demand through a BrickCache. `decode_region`
// decodes a box of one frame (EswReader / KeyBlockReader::DecodeRegion); the object
// `ranges_key` of `ranges_store` keeps the range table across restarts (a null store keeps
// it in memory only). Thread-safe.
class DecodingBrickSource final : public BrickSource {
 public:
  using DecodeRegion = std::function<absl::StatusOr<Study>(int64_t t, const Box& box)>;
  DecodingBrickSource(Dims dims, std::pair<double, double> study_range, DecodeRegion decode_region, BrickCache& cache,
                      ObjectStore* ranges_store, std::string ranges_key, std::string name);
  ~DecodingBrickSource() override;

  const BrickLayout& layout() const override { return layout_; }
  std::pair<double, double> StudyRange() override { return range_; }
  absl::StatusOr<std::vector<BrickRange>> Ranges(int64_t t) override;
  absl::StatusOr<BrickSamples> Load(int64_t t, int64_t brick) override;
  int64_t loads() const override;

  // Decodes the flagged bricks of frame `t` into the cache on a background thread (4-D
  // playback: the next frame's bricks while this one is shown). Drops an earlier prefetch
  // not yet started.
  void Prefetch(int64_t t, std::vector<uint8_t> needed);
  // Waits until no prefetch is queued or running (tests).
  void WaitForPrefetch();

 private:
  absl::StatusOr<BrickSamples> Decode(int64_t t, int64_t brick);
  absl::Status EnsureRanges();
  void PrefetchLoop();

  Dims dims_;
  BrickLayout layout_;
  std::pair<double, double> range_;
  DecodeRegion decode_region_;
  BrickCache& cache_;
  ObjectStore* ranges_store_;
  std::string ranges_key_, name_;

  mutable std::mutex mu_;
  std::unique_ptr<BrickRangeTable> ranges_;
  int64_t loads_ = 0;

  std::mutex prefetch_mu_;
  std::condition_variable prefetch_cv_;
  bool prefetch_busy_ = false, stop_ = false;
  std::deque<std::pair<int64_t, std::vector<uint8_t>>> prefetch_queue_;
  std::thread prefetch_thread_;
};

}  // namespace voxcast

#endif  // VOXCAST_SERVER_CACHE_BRICK_CACHE_H_
