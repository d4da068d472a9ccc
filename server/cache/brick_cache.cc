#include "server/cache/brick_cache.h"

#include <algorithm>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <sstream>

#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "common/codec/container/crc32c.h"
#include "common/volume/box.h"

namespace voxcast {
namespace {

// The brick's samples (kBrickStride^3, apron replicated at the volume's edges, as
// StudyBrickSource cuts them) from a decoded box that covers the brick and its apron
// clamped to the volume.
template <typename T>
void CutBrick(const Study& box_study, const Box& box, const Dims& d, int64_t x0, int64_t y0, int64_t z0,
              float* out) {
  const T* v = box_study.Frame<T>(0).data();
  const int64_t bx = box.size(0), by = box.size(1);
  for (int k = 0; k < kBrickStride; ++k) {
    const int64_t z = std::clamp<int64_t>(z0 - kApron + k, 0, d.z - 1) - box.lo[2];
    for (int j = 0; j < kBrickStride; ++j) {
      const int64_t y = std::clamp<int64_t>(y0 - kApron + j, 0, d.y - 1) - box.lo[1];
      const T* row = v + (z * by + y) * bx;
      float* o = out + (static_cast<size_t>(k) * kBrickStride + j) * kBrickStride;
      for (int i = 0; i < kBrickStride; ++i) {
        const int64_t x = std::clamp<int64_t>(x0 - kApron + i, 0, d.x - 1) - box.lo[0];
        o[i] = static_cast<float>(row[x]);
      }
    }
  }
}

}  // namespace

size_t BrickCache::KeyHash::operator()(const Key& k) const {
  uint64_t h = k.source * 0x9E3779B97F4A7C15ull;
  h = (h ^ static_cast<uint64_t>(k.frame)) * 0x100000001B3ull;
  h = (h ^ static_cast<uint64_t>(k.brick)) * 0x100000001B3ull;
  return static_cast<size_t>(h ^ (h >> 31));
}

BrickCache::BrickCache(uint64_t budget_bytes) : budget_(budget_bytes) { stats_.budget = budget_bytes; }

absl::StatusOr<BrickSamples> BrickCache::Get(uint64_t source, int64_t frame, int64_t brick,
                                             const std::function<absl::StatusOr<BrickSamples>()>& decode,
                                             bool prefetch) {
  const Key key{source, frame, brick};
  {
    std::unique_lock<std::mutex> lock(mu_);
    // Another thread decoding this brick: wait for it rather than decode it twice.
    cv_.wait(lock, [&] { return !pending_.count(key); });
    if (auto it = map_.find(key); it != map_.end()) {
      lru_.splice(lru_.begin(), lru_, it->second);
      if (!prefetch) ++stats_.hits;
      return it->second->samples;
    }
    pending_[key] = 1;
    if (!prefetch) ++stats_.misses;
  }
  absl::StatusOr<BrickSamples> decoded = decode();
  std::lock_guard<std::mutex> lock(mu_);
  pending_.erase(key);
  cv_.notify_all();
  if (!decoded.ok()) return decoded.status();
  ++stats_.decodes;
  if (prefetch) ++stats_.prefetched;
  const uint64_t bytes = (*decoded)->size() * sizeof(float);
  if (bytes + stats_.external <= budget_) {
    lru_.push_front({key, *decoded});
    map_[key] = lru_.begin();
    stats_.bytes += bytes;
    ++stats_.bricks;
    EvictLocked();
  }
  return *decoded;
}

void BrickCache::SetExternal(const std::string& holder, uint64_t bytes) {
  std::lock_guard<std::mutex> lock(mu_);
  auto it = external_.find(holder);
  if (it != external_.end()) stats_.external -= it->second;
  if (bytes == 0) {
    if (it != external_.end()) external_.erase(it);
  } else {
    external_[holder] = bytes;
    stats_.external += bytes;
  }
  EvictLocked();
}

bool BrickCache::ExternalOver(double fraction) const {
  std::lock_guard<std::mutex> lock(mu_);
  return static_cast<double>(stats_.external) > fraction * static_cast<double>(budget_);
}

void BrickCache::EvictLocked() {
  while (stats_.bytes + stats_.external > budget_ && !lru_.empty()) {
    const Entry& e = lru_.back();
    stats_.bytes -= e.samples->size() * sizeof(float);
    --stats_.bricks;
    ++stats_.evictions;
    map_.erase(e.key);
    lru_.pop_back();
  }
}

bool BrickCache::Contains(uint64_t source, int64_t frame, int64_t brick) const {
  std::lock_guard<std::mutex> lock(mu_);
  return map_.count({source, frame, brick}) > 0;
}

void BrickCache::Drop(uint64_t source) {
  std::lock_guard<std::mutex> lock(mu_);
  for (auto it = lru_.begin(); it != lru_.end();) {
    if (it->key.source == source) {
      stats_.bytes -= it->samples->size() * sizeof(float);
      --stats_.bricks;
      map_.erase(it->key);
      it = lru_.erase(it);
    } else {
      ++it;
    }
  }
}

BrickCacheStats BrickCache::stats() const {
  std::lock_guard<std::mutex> lock(mu_);
  return stats_;
}

DecodingBrickSource::DecodingBrickSource(Dims dims, std::pair<double, double> study_range, DecodeRegion decode_region,
                                         BrickCache& cache, ObjectStore* ranges_store, std::string ranges_key,
                                         std::string name)
    : dims_(dims),
      layout_(dims),
      range_(study_range),
      decode_region_(std::move(decode_region)),
      cache_(cache),
      ranges_store_(ranges_store),
      ranges_key_(std::move(ranges_key)),
      name_(std::move(name)) {
  prefetch_thread_ = std::thread([this] { PrefetchLoop(); });
}

DecodingBrickSource::~DecodingBrickSource() {
  {
    std::lock_guard<std::mutex> lock(prefetch_mu_);
    stop_ = true;
    prefetch_queue_.clear();
  }
  prefetch_cv_.notify_all();
  prefetch_thread_.join();
  cache_.Drop(id());
}

absl::Status DecodingBrickSource::EnsureRanges() {
  std::lock_guard<std::mutex> lock(mu_);
  if (ranges_) return absl::OkStatus();
  if (ranges_store_) {
    // A missing or damaged table is recomputed (it is derived data), not trusted.
    absl::StatusOr<std::string> bytes = ranges_store_->Get(ranges_key_);
    if (bytes.ok()) {
      auto parsed = BrickRangeTable::Parse(*bytes, ranges_key_, dims_);
      if (parsed.ok()) {
        ranges_ = std::make_unique<BrickRangeTable>(*std::move(parsed));
        return absl::OkStatus();
      }
    }
  }
  auto table = std::make_unique<BrickRangeTable>();
  table->dims = dims_;
  for (int64_t t = 0; t < dims_.t; ++t) {
    VOXCAST_ASSIGN_OR_RETURN(Study frame, decode_region_(t, WholeFrame(dims_)));
    StudyBrickSource cut(frame, range_);
    VOXCAST_ASSIGN_OR_RETURN(auto r, cut.Ranges(0));
    table->frames.push_back(std::move(r));
  }
  if (ranges_store_) {
    // Derived data: a failure to keep it costs a recomputation, not a wrong render.
    (void)ranges_store_->Put(ranges_key_, table->Serialize());
  }
  ranges_ = std::move(table);
  return absl::OkStatus();
}

absl::StatusOr<std::vector<BrickRange>> DecodingBrickSource::Ranges(int64_t t) {
  if (t < 0 || t >= dims_.t) return absl::OutOfRangeError(absl::StrCat(name_, ": frame ", t, " outside 0..", dims_.t - 1));
  VOXCAST_RETURN_IF_ERROR(EnsureRanges());
  std::lock_guard<std::mutex> lock(mu_);
  return ranges_->frames[t];
}

absl::StatusOr<BrickSamples> DecodingBrickSource::Decode(int64_t t, int64_t brick) {
  const int64_t b[3] = {brick % layout_.bricks[0], (brick / layout_.bricks[0]) % layout_.bricks[1],
                        brick / (layout_.bricks[0] * layout_.bricks[1])};
  const int64_t n[3] = {dims_.x, dims_.y, dims_.z};
  Box box;
  for (int a = 0; a < 3; ++a) {
    box.lo[a] = std::clamp<int64_t>(b[a] * kBrickSize - kApron, 0, n[a] - 1);
    box.hi[a] = std::clamp<int64_t>((b[a] + 1) * kBrickSize + kApron, 1, n[a]);
  }
  VOXCAST_ASSIGN_OR_RETURN(Study region, decode_region_(t, box));
  if (!(region.dims() == Dims{box.size(0), box.size(1), box.size(2), 1})) {
    return absl::InternalError(absl::StrCat(name_, ": decoder returned a box of the wrong size for brick ", brick));
  }
  auto out = std::make_shared<std::vector<float>>(static_cast<size_t>(kBrickStride) * kBrickStride * kBrickStride);
  const int64_t x0 = b[0] * kBrickSize, y0 = b[1] * kBrickSize, z0 = b[2] * kBrickSize;
  switch (region.type()) {
    case VoxelType::kU8: CutBrick<uint8_t>(region, box, dims_, x0, y0, z0, out->data()); break;
    case VoxelType::kI16: CutBrick<int16_t>(region, box, dims_, x0, y0, z0, out->data()); break;
    case VoxelType::kU16: CutBrick<uint16_t>(region, box, dims_, x0, y0, z0, out->data()); break;
    case VoxelType::kF32: CutBrick<float>(region, box, dims_, x0, y0, z0, out->data()); break;
  }
  return BrickSamples(std::move(out));
}

absl::StatusOr<BrickSamples> DecodingBrickSource::Load(int64_t t, int64_t brick) {
  if (t < 0 || t >= dims_.t) return absl::OutOfRangeError(absl::StrCat(name_, ": frame ", t, " outside 0..", dims_.t - 1));
  if (brick < 0 || brick >= layout_.count()) {
    return absl::OutOfRangeError(absl::StrCat(name_, ": brick ", brick, " outside 0..", layout_.count() - 1));
  }
  {
    std::lock_guard<std::mutex> lock(mu_);
    ++loads_;
  }
  return cache_.Get(id(), t, brick, [&] { return Decode(t, brick); });
}

int64_t DecodingBrickSource::loads() const {
  std::lock_guard<std::mutex> lock(mu_);
  return loads_;
}

void DecodingBrickSource::Prefetch(int64_t t, std::vector<uint8_t> needed) {
  if (t < 0 || t >= dims_.t || needed.size() != static_cast<size_t>(layout_.count())) return;
  {
    std::lock_guard<std::mutex> lock(prefetch_mu_);
    prefetch_queue_.clear();  // only the newest prefetch matters
    prefetch_queue_.emplace_back(t, std::move(needed));
  }
  prefetch_cv_.notify_all();
}

void DecodingBrickSource::WaitForPrefetch() {
  std::unique_lock<std::mutex> lock(prefetch_mu_);
  prefetch_cv_.wait(lock, [&] { return prefetch_queue_.empty() && !prefetch_busy_; });
}

void DecodingBrickSource::PrefetchLoop() {
  for (;;) {
    std::pair<int64_t, std::vector<uint8_t>> job;
    {
      std::unique_lock<std::mutex> lock(prefetch_mu_);
      prefetch_cv_.wait(lock, [&] { return stop_ || !prefetch_queue_.empty(); });
      if (stop_) return;
      job = std::move(prefetch_queue_.front());
      prefetch_queue_.pop_front();
      prefetch_busy_ = true;
    }
    for (size_t i = 0; i < job.second.size(); ++i) {
      {
        std::lock_guard<std::mutex> lock(prefetch_mu_);
        if (stop_ || !prefetch_queue_.empty()) break;  // superseded
      }
      if (!job.second[i] || cache_.Contains(id(), job.first, static_cast<int64_t>(i))) continue;
      const int64_t brick = static_cast<int64_t>(i);
      // A failure here shows up again, with its message, when the brick is requested.
      (void)cache_.Get(id(), job.first, brick, [&] { return Decode(job.first, brick); }, /*prefetch=*/true);
    }
    {
      std::lock_guard<std::mutex> lock(prefetch_mu_);
      prefetch_busy_ = false;
    }
    prefetch_cv_.notify_all();
  }
}

}  // namespace voxcast
