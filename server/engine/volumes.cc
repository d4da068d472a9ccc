#include "server/engine/volumes.h"

#include <algorithm>
#include <chrono>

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

absl::StatusOr<std::shared_ptr<Volume>> VolumeSet::Open(const std::string& study_id, EncodingChoice codec) {
  if (study_id.empty()) return absl::InvalidArgumentError("study_id is empty");
  VOXCAST_ASSIGN_OR_RETURN(StoredStudy info, store_.Get(study_id));
  const std::optional<StoredCodec> wanted = StoredCodecOf(codec);
  const StoredEncoding* e = wanted ? info.Find(*wanted) : info.Newest(false);
  if (!e) {
    return absl::FailedPreconditionError(absl::StrCat("study ", study_id, " has no ",
                                                      StoredCodecName(wanted.value_or(StoredCodec::kOriginal)),
                                                      " encoding (submit an encode job first)"));
  }
  VOXCAST_RETURN_IF_ERROR(CheckAvailable(study_id, *e));
  {
    std::lock_guard<std::mutex> lock(mu_);
    for (auto it = volumes_.begin(); it != volumes_.end(); ++it) {
      if ((*it)->study_id == study_id && (*it)->encoding.key == e->key &&
          (*it)->encoding.created_unix_ms == e->created_unix_ms) {
        auto v = *it;
        volumes_.erase(it);
        volumes_.push_front(v);
        return v;
      }
    }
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
      VOXCAST_ASSIGN_OR_RETURN(v->esw, esw::EswReader::Open(std::move(bytes)));
      v->shell = Study::Shell(v->esw->metadata(), v->esw->dims(), v->esw->type());
      std::vector<std::unique_ptr<esw::EswReader>> more;
      for (int i = 1; i < AvailableCores(); ++i) {
        VOXCAST_ASSIGN_OR_RETURN(auto more_bytes, objects.Open(e->key));
        VOXCAST_ASSIGN_OR_RETURN(auto reader, esw::EswReader::Open(std::move(more_bytes)));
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

absl::StatusOr<std::shared_ptr<const CoarseLevel>> VolumeSet::Coarse(Volume& vol, int64_t t) {
  if (!vol.esw) {
    return absl::UnimplementedError(absl::StrCat("study ", vol.study_id, ": its ", StoredCodecName(vol.encoding.codec),
                                                 " encoding has no coarse level"));
  }
  std::lock_guard<std::mutex> lock(vol.coarse_mu);
  for (const auto& [frame, level] : vol.coarse) {
    if (frame == t) return level;
  }
  const auto t0 = std::chrono::steady_clock::now();
  VOXCAST_ASSIGN_OR_RETURN(esw::Region means, vol.esw->DecodeCubeMeans(t));
  const Dims d{means.box.size(0), means.box.size(1), means.box.size(2), 1};
  auto level = std::make_shared<CoarseLevel>();
  VOXCAST_ASSIGN_OR_RETURN(level->study, Study::Create(d, vol.esw->type()));
  const Study& meta = vol.esw->metadata();
  container::CopyStudyMetadata(meta, {0, 0, 0}, t, 1, level->study);
  // Cube (i, j, k) covers voxels 4i .. 4i + 3: its centre is voxel 4i + 1.5 of the frame.
  for (int a = 0; a < 3; ++a) level->study.spacing[a] = meta.spacing[a] * esw::kCubeEdge;
  for (int r = 0; r < 3; ++r) {
    for (int a = 0; a < 3; ++a) level->study.origin[r] += meta.direction[3 * a + r] * meta.spacing[a] * 1.5;
  }
  Study& s = level->study;
  const size_t n = means.voxels.size();
  switch (s.type()) {
    case VoxelType::kU8: for (size_t i = 0; i < n; ++i) s.Frame<uint8_t>(0)[i] = static_cast<uint8_t>(means.voxels[i]); break;
    case VoxelType::kI16: for (size_t i = 0; i < n; ++i) s.Frame<int16_t>(0)[i] = static_cast<int16_t>(means.voxels[i]); break;
    case VoxelType::kU16: for (size_t i = 0; i < n; ++i) s.Frame<uint16_t>(0)[i] = static_cast<uint16_t>(means.voxels[i]); break;
    case VoxelType::kF32: for (size_t i = 0; i < n; ++i) s.Frame<float>(0)[i] = static_cast<float>(means.voxels[i]); break;
  }
  level->source = std::make_unique<StudyBrickSource>(level->study, std::make_pair(vol.info.min, vol.info.max));
  level->decode_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  vol.coarse.emplace_front(t, level);
  if (vol.coarse.size() > 4) vol.coarse.pop_back();
  return std::shared_ptr<const CoarseLevel>(level);
}

}  // namespace voxcast
