#include "server/engine/volumes.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <map>

#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "common/codec/container/metadata.h"
#include "server/cache/brick_ranges.h"
#include "server/engine/render_scheduler.h"

namespace voxcast {
namespace {

std::optional<StoredCodec> StoredCodecOf(EncodingChoice c) {
  switch (c) {
    case EncodingChoice::kOriginal: return StoredCodec::kOriginal;
    case EncodingChoice::kEsw: return StoredCodec::kEsw;
    case EncodingChoice::kKeyBlock: return StoredCodec::kKeyBlock;
    case EncodingChoice::kNewest: break;
  }
  return std::nullopt;
}

}  // namespace

EswReaderPool::EswReaderPool(esw::EswReader* first, std::vector<std::unique_ptr<esw::EswReader>> more)
    : owned_(std::move(more)) {
  all_.push_back(first);
  for (const auto& r : owned_) all_.push_back(r.get());
  idle_ = all_;
}

absl::StatusOr<Study> EswReaderPool::DecodeRegion(int64_t t, const Box& box) {
  esw::EswReader* r;
  {
    std::unique_lock<std::mutex> lock(mu_);
    cv_.wait(lock, [&] { return !idle_.empty(); });
    r = idle_.back();
    idle_.pop_back();
  }
  absl::StatusOr<Study> out = r->DecodeRegion(t, box);
  {
    std::lock_guard<std::mutex> lock(mu_);
    idle_.push_back(r);
  }
  cv_.notify_one();
  return out;
}

Volume::~Volume() {
  if (cache && !holder.empty()) cache->SetExternal(holder, 0);
}

VolumeSet::VolumeSet(StudyStore& store, BrickCache& cache, int workers, int max_open)
    : store_(store), cache_(cache), workers_(std::max(1, workers)), max_open_(std::max(1, max_open)) {}

VolumeSet::~VolumeSet() {
  std::lock_guard<std::mutex> lock(mu_);
  volumes_.clear();
}

void VolumeSet::Forget(const std::string& study_id) {
  std::lock_guard<std::mutex> lock(mu_);
  volumes_.erase(std::remove_if(volumes_.begin(), volumes_.end(),
                                [&](const std::shared_ptr<Volume>& v) { return v->study_id == study_id; }),
                 volumes_.end());
}

absl::StatusOr<const StoredEncoding*> VolumeSet::Choose(const StoredStudy& info, EncodingChoice codec,
                                                       bool prefer_original) {
  const std::optional<StoredCodec> wanted = StoredCodecOf(codec);
  const StoredEncoding* e = wanted ? info.Find(*wanted) : nullptr;
  if (!wanted && prefer_original) {
    const StoredEncoding* original = info.Find(StoredCodec::kOriginal);
    if (original && original->unavailable.empty()) e = original;
  }
  if (!wanted && !e) e = info.Newest(false);
  if (!e) {
    return absl::FailedPreconditionError(absl::StrCat("study ", info.id, " has no ",
                                                      StoredCodecName(wanted.value_or(StoredCodec::kOriginal)),
                                                      " encoding (submit an encode job first)"));
  }
  VOXCAST_RETURN_IF_ERROR(CheckAvailable(info.id, *e));
  return e;
}

std::shared_ptr<Volume> VolumeSet::FindLocked(const std::string& study_id, const StoredEncoding& e) {
  for (auto it = volumes_.begin(); it != volumes_.end(); ++it) {
    if ((*it)->study_id == study_id && (*it)->encoding.key == e.key &&
        (*it)->encoding.created_unix_ms == e.created_unix_ms) {
      auto v = *it;
      volumes_.erase(it);
      volumes_.push_front(v);
      return v;
    }
  }
  return nullptr;
}

absl::StatusOr<bool> VolumeSet::OpenAndDrawn(const std::string& study_id, EncodingChoice codec, bool prefer_original) {
  if (study_id.empty()) return absl::InvalidArgumentError("study_id is empty");
  VOXCAST_ASSIGN_OR_RETURN(StoredStudy info, store_.Get(study_id));
  VOXCAST_ASSIGN_OR_RETURN(const StoredEncoding* e, Choose(info, codec, prefer_original));
  std::shared_ptr<Volume> v;
  {
    std::lock_guard<std::mutex> lock(mu_);
    v = FindLocked(study_id, *e);
  }
  if (!v) return false;
  std::lock_guard<std::mutex> lock(v->coarse_mu);
  return v->drawn;
}

absl::StatusOr<std::shared_ptr<Volume>> VolumeSet::Open(const std::string& study_id, EncodingChoice codec,
                                                        bool prefer_original) {
  if (study_id.empty()) return absl::InvalidArgumentError("study_id is empty");
  VOXCAST_ASSIGN_OR_RETURN(StoredStudy info, store_.Get(study_id));
  VOXCAST_ASSIGN_OR_RETURN(const StoredEncoding* e, Choose(info, codec, prefer_original));
  {
    std::lock_guard<std::mutex> lock(mu_);
    if (std::shared_ptr<Volume> v = FindLocked(study_id, *e)) return v;
  }
  auto v = std::make_shared<Volume>();
  v->study_id = study_id;
  v->info = info;
  v->encoding = *e;
  v->worker = std::hash<std::string>()(study_id) % workers_;
  v->cache = &cache_;
  const std::pair<double, double> range = {info.min, info.max};
  const std::string name = absl::StrCat("study ", study_id, " (", StoredCodecName(e->codec), ")");
  // Keyed by the encoding's creation time: a re-encode of the same codec gets a new table
  // (one computed for the old file would skip bricks the new one needs); older ones go.
  ObjectStore& objects = store_.objects();
  const std::string ranges_key = BrickRangesKey(study_id, *e);
  if (e->codec != StoredCodec::kOriginal) (void)RemoveStaleBrickRanges(objects, study_id, *e);  // derived data
  switch (e->codec) {
    case StoredCodec::kOriginal: {
      VOXCAST_ASSIGN_OR_RETURN(Study s, store_.LoadOriginal(study_id));
      v->original = std::make_unique<Study>(std::move(s));
      // The original's voxels are held here, outside the cache: they count in its budget.
      // Named by this object: a volume reopened while an evicted one is still in use holds
      // its own bytes.
      v->holder = absl::StrCat("volume/", reinterpret_cast<uintptr_t>(v.get()));
      cache_.SetExternal(v->holder, v->original->TotalBytes());
      v->source = std::make_unique<StudyBrickSource>(*v->original, range);
      break;
    }
    case StoredCodec::kEsw: {
      VOXCAST_ASSIGN_OR_RETURN(auto bytes, objects.Open(e->key));
      // The readers share the one reader's cache bounds of before between them.
      const int readers = std::max(1, AvailableCores());
      esw::EswReaderOptions ro;
      ro.region_cache_bytes /= static_cast<size_t>(readers);
      ro.brick_cache_bytes /= static_cast<size_t>(readers);
      VOXCAST_ASSIGN_OR_RETURN(v->esw, esw::EswReader::Open(std::move(bytes), ro));
      v->shell = Study::Shell(v->esw->metadata(), v->esw->dims(), v->esw->type());
      std::vector<std::unique_ptr<esw::EswReader>> more;
      for (int i = 1; i < readers; ++i) {
        VOXCAST_ASSIGN_OR_RETURN(auto more_bytes, objects.Open(e->key));
        VOXCAST_ASSIGN_OR_RETURN(auto reader, esw::EswReader::Open(std::move(more_bytes), ro));
        more.push_back(std::move(reader));
      }
      v->esw_pool = std::make_unique<EswReaderPool>(v->esw.get(), std::move(more));
      EswReaderPool* pool = v->esw_pool.get();
      auto source = std::make_unique<DecodingBrickSource>(
          v->esw->dims(), range, [pool](int64_t t, const Box& box) { return pool->DecodeRegion(t, box); }, cache_,
          &objects, ranges_key, name);
      v->decoding = source.get();
      v->source = std::move(source);
      break;
    }
    case StoredCodec::kKeyBlock: {
      VOXCAST_ASSIGN_OR_RETURN(auto bytes, objects.Open(e->key));
      VOXCAST_ASSIGN_OR_RETURN(v->kbk, keyblock::KeyBlockReader::Open(std::move(bytes)));
      v->shell = Study::Shell(v->kbk->metadata(), v->kbk->index().dims, v->kbk->index().type);
      keyblock::KeyBlockReader* r = v->kbk.get();
      Volume* raw = v.get();
      auto source = std::make_unique<DecodingBrickSource>(
          v->kbk->index().dims, range,
          [r, raw](int64_t t, const Box& box) {
            std::lock_guard<std::mutex> lock(raw->reader_mu);
            return r->DecodeRegion(t, box);
          },
          cache_, &objects, ranges_key, name);
      v->decoding = source.get();
      v->source = std::move(source);
      break;
    }
  }
  std::lock_guard<std::mutex> lock(mu_);
  volumes_.push_front(v);
  // Fewer open volumes while what they hold passes the budget (the newest always stays; a
  // volume still in use goes when its last request does).
  while (volumes_.size() > static_cast<size_t>(max_open_) || (volumes_.size() > 1 && cache_.ExternalOver(1.0))) {
    volumes_.pop_back();
  }
  return v;
}

absl::StatusOr<Study> VolumeSet::DecodeWholeFrame(Volume& vol, int64_t t) {
  Study frame;
  if (vol.original) {
    const Study& s = *vol.original;
    VOXCAST_ASSIGN_OR_RETURN(frame, Study::Create({s.dims().x, s.dims().y, s.dims().z, 1}, s.type()));
    std::copy(s.FrameBytesView(t).begin(), s.FrameBytesView(t).end(), frame.FrameBytesMutable(0).begin());
  } else if (vol.esw) {
    VOXCAST_ASSIGN_OR_RETURN(frame, vol.esw->DecodeFrame(t));
  } else {
    std::lock_guard<std::mutex> lock(vol.reader_mu);
    VOXCAST_ASSIGN_OR_RETURN(frame, vol.kbk->DecodeFrame(t));
  }
  // The study's geometry and rescale (the readers copy them too; the original's frame has none).
  container::CopyStudyMetadata(vol.study(), {0, 0, 0}, t, 1, frame);
  return frame;
}

namespace {

template <typename T>
void StoreValues(const std::vector<int32_t>& values, Study& s) {
  auto f = s.Frame<T>(0);
  for (size_t i = 0; i < values.size(); ++i) f[i] = static_cast<T>(values[i]);
}

// The mean of each KeyBlock record `voxels` (count values of the file's type) as lrint.
template <typename T>
int32_t RecordMean(const char* voxels, size_t count) {
  double sum = 0;
  for (size_t i = 0; i < count; ++i) {
    T v;
    std::memcpy(&v, voxels + i * sizeof(T), sizeof(T));
    sum += static_cast<double>(v);
  }
  return static_cast<int32_t>(std::lrint(sum / static_cast<double>(count)));
}

// KeyBlock frame `t` as one value per block: the mean of the KeyBlock the block refers to
// (thesis §2.2.1: every block of a frame is represented by a KeyBlock of its group).
absl::StatusOr<std::vector<int32_t>> KeyBlockMeans(keyblock::KeyBlockReader& r, int64_t t) {
  const keyblock::KeyBlockIndex& x = r.index();
  VOXCAST_ASSIGN_OR_RETURN(std::vector<uint32_t> table, r.FrameTable(t));
  const size_t group = r.GroupOf(t);
  const size_t count = static_cast<size_t>(x.block[0]) * x.block[1] * x.block[2];
  std::map<uint32_t, int32_t> means;  // KeyBlocks are shared by many blocks
  std::vector<int32_t> out(table.size());
  for (size_t i = 0; i < table.size(); ++i) {
    auto it = means.find(table[i]);
    if (it == means.end()) {
      VOXCAST_ASSIGN_OR_RETURN(keyblock::KeyBlockReader::KeyBlockRef k, r.KeyBlock(group, table[i]));
      int32_t m = 0;
      switch (x.type) {
        case VoxelType::kU8: m = RecordMean<uint8_t>(k.voxels, count); break;
        case VoxelType::kI16: m = RecordMean<int16_t>(k.voxels, count); break;
        case VoxelType::kU16: m = RecordMean<uint16_t>(k.voxels, count); break;
        case VoxelType::kF32: m = static_cast<int32_t>(std::lrint(RecordMean<float>(k.voxels, count))); break;
      }
      it = means.emplace(table[i], m).first;
    }
    out[i] = it->second;
  }
  return out;
}

}  // namespace

absl::StatusOr<std::shared_ptr<const CoarseLevel>> VolumeSet::Coarse(Volume& vol, int64_t t) {
  if (!vol.esw && !vol.kbk) {
    return absl::UnimplementedError(absl::StrCat("study ", vol.study_id, ": its ", StoredCodecName(vol.encoding.codec),
                                                 " encoding has no coarse level"));
  }
  auto kept = [&]() -> std::shared_ptr<const CoarseLevel> {
    std::lock_guard<std::mutex> lock(vol.coarse_mu);
    for (const auto& [frame, level] : vol.coarse) {
      if (frame == t) return level;
    }
    return nullptr;
  };
  if (auto level = kept()) return level;
  std::lock_guard<std::mutex> build(vol.coarse_build_mu);
  if (auto level = kept()) return level;  // made while this waited
  const auto t0 = std::chrono::steady_clock::now();
  auto level = std::make_shared<CoarseLevel>();
  std::vector<int32_t> values;
  Dims d;
  VoxelType type;
  const Study* meta;
  if (vol.esw) {
    VOXCAST_ASSIGN_OR_RETURN(esw::Region means, vol.esw->DecodeCubeMeans(t));
    d = Dims{means.box.size(0), means.box.size(1), means.box.size(2), 1};
    values = std::move(means.voxels);
    type = vol.esw->type();
    meta = &vol.esw->metadata();
    level->factor = {esw::kCubeEdge, esw::kCubeEdge, esw::kCubeEdge};
    level->what = "preview from the ESW cube means (a quarter of the resolution per axis); the full frame follows";
  } else {
    std::lock_guard<std::mutex> reader_lock(vol.reader_mu);
    const keyblock::KeyBlockIndex& x = vol.kbk->index();
    if (t < 0 || t >= x.dims.t) return absl::OutOfRangeError(absl::StrCat("frame ", t, " outside 0..", x.dims.t - 1));
    VOXCAST_ASSIGN_OR_RETURN(values, KeyBlockMeans(*vol.kbk, t));
    const std::array<int64_t, 3> g = keyblock::BlockGrid(x);
    d = Dims{g[0], g[1], g[2], 1};
    type = x.type;
    meta = &vol.kbk->metadata();
    level->factor = {x.block[0], x.block[1], x.block[2]};
    level->what = absl::StrCat("preview from the KeyBlock means (one value per ", x.block[0], "x", x.block[1], "x",
                               x.block[2], " block); the full frame follows");
  }
  VOXCAST_ASSIGN_OR_RETURN(level->study, Study::Create(d, type));
  container::CopyStudyMetadata(*meta, {0, 0, 0}, t, 1, level->study);
  // Coarse voxel i covers frame voxels f i .. f i + f - 1: its centre is voxel f i + (f - 1) / 2.
  for (int a = 0; a < 3; ++a) level->study.spacing[a] = meta->spacing[a] * level->factor[a];
  for (int r = 0; r < 3; ++r) {
    for (int a = 0; a < 3; ++a) {
      level->study.origin[r] += meta->direction[3 * a + r] * meta->spacing[a] * (level->factor[a] - 1) / 2.0;
    }
  }
  switch (type) {
    case VoxelType::kU8: StoreValues<uint8_t>(values, level->study); break;
    case VoxelType::kI16: StoreValues<int16_t>(values, level->study); break;
    case VoxelType::kU16: StoreValues<uint16_t>(values, level->study); break;
    case VoxelType::kF32: StoreValues<float>(values, level->study); break;
  }
  level->source = std::make_unique<StudyBrickSource>(level->study, std::make_pair(vol.info.min, vol.info.max));
  level->decode_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  std::lock_guard<std::mutex> lock(vol.coarse_mu);
  vol.coarse.emplace_front(t, level);
  if (vol.coarse.size() > 4) vol.coarse.pop_back();
  return std::shared_ptr<const CoarseLevel>(level);
}

}  // namespace voxcast
