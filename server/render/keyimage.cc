#include "server/render/keyimage.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstring>
#include <limits>
#include <type_traits>

#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "common/volume/bricks.h"

namespace voxcast {
namespace {

template <typename T>
T VoxelAt(const char* src, size_t i) {
  T v;
  std::memcpy(&v, src + i * sizeof(T), sizeof(T));
  return v;
}

// Smallest and largest of n voxels of a KeyBlock record (the file's type) as stored values;
// false if a float record holds a non-finite value.
template <typename T>
bool MinMax(const char* src, size_t n, float& lo, float& hi) {
  T mn = VoxelAt<T>(src, 0), mx = mn;
  bool finite = true;
  for (size_t i = 0; i < n; ++i) {
    const T v = VoxelAt<T>(src, i);
    if constexpr (std::is_floating_point_v<T>) finite = finite && std::isfinite(v);
    mn = std::min(mn, v);
    mx = std::max(mx, v);
  }
  lo = static_cast<float>(mn);
  hi = static_cast<float>(mx);
  return finite;
}

// The padded voxels of one KeyImage job ((m + 2A)^3, x fastest) as float stored values,
// from the 27 KeyBlocks around its place (`around`, (dz+1)*9 + (dy+1)*3 + (dx+1); null
// beyond the volume). side[a][i] (0, 1, 2 for -1, 0, +1) and local[a][i] say which
// neighbour and which voxel in it padded index i of axis a reads; `inside_x`: the block's
// own voxels along x are its stored rows (the volume does not end inside it).
template <typename T, size_t E>
void Gather(const std::array<const char*, 27>& around, const int m[3], const int pm[3],
            const std::array<std::array<int, E>, 3>& side, const std::array<std::array<int, E>, 3>& local, bool inside_x,
            float* out) {
  const int A = kKeyImageApron;
  for (int k = 0; k < pm[2]; ++k)
    for (int j = 0; j < pm[1]; ++j) {
      const size_t row = (static_cast<size_t>(local[2][k]) * m[1] + local[1][j]) * m[0];
      const int base = side[2][k] * 9 + side[1][j] * 3;
      const char* src[3] = {around[base], around[base + 1], around[base + 2]};
      auto at = [&](int i) { return static_cast<float>(VoxelAt<T>(src[side[0][i]], row + local[0][i])); };
      if (inside_x) {
        for (int i = 0; i < A; ++i) *out++ = at(i);
        for (int i = 0; i < m[0]; ++i) *out++ = static_cast<float>(VoxelAt<T>(src[1], row + i));
        for (int i = A + m[0]; i < pm[0]; ++i) *out++ = at(i);
      } else {
        for (int i = 0; i < pm[0]; ++i) *out++ = at(i);
      }
    }
}

double Dot(const Vec3d& a, const std::array<double, 3>& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

}  // namespace

size_t KeyImageRenderer::ImageKeyHash::operator()(const ImageKey& k) const {
  uint64_t h = k.keyblock * 0x9E3779B97F4A7C15ull;
  for (int16_t c : k.clip2) h = (h ^ static_cast<uint16_t>(c)) * 0x100000001B3ull;
  for (uint32_t n : k.neighbours) h = (h ^ n) * 0x100000001B3ull;
  return static_cast<size_t>(h ^ (h >> 29));
}

KeyImageRenderer::KeyImageRenderer(keyblock::KeyBlockReader& reader, RenderBackend& backend, KeyImageOptions options)
    : reader_(reader), backend_(backend), options_(std::move(options)) {
  const Study& m = reader.metadata();
  geometry_ = GeometryOf(m);
  geometry_.dims = reader.index().dims;
  range_ = options_.range;
}

uint64_t KeyImageRenderer::resident_bytes() const { return ops_ ? ops_->resident_bytes() : 0; }

absl::StatusOr<std::pair<double, double>> KeyImageRenderer::Range() {
  if (range_) return *range_;
  // Every KeyBlock of every group (the reader keeps the chunks it reads).
  double lo = std::numeric_limits<double>::infinity(), hi = -lo;
  const keyblock::KeyBlockIndex& x = reader_.index();
  for (size_t g = 0; g < x.groups.size(); ++g)
    for (uint32_t k = 0; k < x.groups[g].keyblocks; ++k) {
      VOXCAST_ASSIGN_OR_RETURN(const KeyBlockData* d, Data(g, k, /*keep=*/false));
      lo = std::min<double>(lo, d->min);
      hi = std::max<double>(hi, d->max);
    }
  if (!(lo <= hi)) lo = hi = 0;
  range_ = std::make_pair(lo, hi);
  return *range_;
}

absl::StatusOr<const KeyImageRenderer::KeyBlockData*> KeyImageRenderer::Data(size_t group, uint32_t k, bool keep) {
  if (keep) {
    if (auto it = keyblocks_.find(k); it != keyblocks_.end()) return &it->second;
  }
  VOXCAST_ASSIGN_OR_RETURN(auto ref, reader_.KeyBlock(group, k));
  const keyblock::KeyBlockIndex& x = reader_.index();
  const size_t n = static_cast<size_t>(x.block[0]) * x.block[1] * x.block[2];
  KeyBlockData d;
  d.voxels = ref.voxels;
  d.lvn = ref.lvn;
  bool finite = true;
  switch (x.type) {
    case VoxelType::kU8: finite = MinMax<uint8_t>(ref.voxels, n, d.min, d.max); break;
    case VoxelType::kI16: finite = MinMax<int16_t>(ref.voxels, n, d.min, d.max); break;
    case VoxelType::kU16: finite = MinMax<uint16_t>(ref.voxels, n, d.min, d.max); break;
    case VoxelType::kF32: finite = MinMax<float>(ref.voxels, n, d.min, d.max); break;
  }
  if (!finite) return absl::DataLossError(absl::StrCat("KeyBlock ", k, " of group ", group, " holds a non-finite value"));
  if (!keep) {
    scratch_data_ = d;
    return &scratch_data_;
  }
  return &keyblocks_.emplace(k, d).first->second;
}

bool KeyImageRenderer::SameSetup(const RenderRequest& r, const TransferLut& lut) const {
  if (!have_setup_) return false;
  const RenderRequest& p = setup_.request;
  const Camera &a = r.camera, &b = p.camera;
  if (r.width != p.width || r.height != p.height || a.azimuth_deg != b.azimuth_deg ||
      a.elevation_deg != b.elevation_deg || a.zoom != b.zoom || a.perspective != b.perspective || a.view != b.view ||
      a.fit != b.fit || a.visible != b.visible ||
      r.step != p.step || r.early_termination != p.early_termination || r.shading != p.shading ||
      r.crop.has_value() != p.crop.has_value()) {
    return false;
  }
  if (r.crop && (r.crop->lo != p.crop->lo || r.crop->hi != p.crop->hi)) return false;
  // The transfer function as the samples see it: the baked table.
  const auto& x = lut.table();
  const auto& y = setup_.lut->table();
  if (x.size() != y.size() || lut.stored_min() != setup_.lut->stored_min() ||
      lut.stored_max() != setup_.lut->stored_max()) {
    return false;
  }
  for (size_t i = 0; i < x.size(); ++i) {
    if (x[i].r != y[i].r || x[i].g != y[i].g || x[i].b != y[i].b || x[i].a != y[i].a) return false;
  }
  return true;
}

void KeyImageRenderer::ReleaseAll() {
  if (ops_) {
    for (const auto& [key, slot] : slot_of_) ops_->Release(slot);
  }
  slot_of_.clear();
  slots_.clear();
  free_slots_.clear();
  keyblocks_.clear();
}

absl::StatusOr<RenderImage> KeyImageRenderer::RenderRegular(const RenderRequest& request, std::string note) {
  VOXCAST_ASSIGN_OR_RETURN(Study frame, reader_.DecodeFrame(request.frame));
  VOXCAST_ASSIGN_OR_RETURN(auto range, Range());
  StudyBrickSource source(frame, range);
  RenderRequest r = request;
  r.frame = 0;
  VOXCAST_ASSIGN_OR_RETURN(RenderImage out, backend_.Render(frame, source, r));
  out.stats.method = "regular";
  out.stats.note = std::move(note);
  return out;
}

// What steps 2 and 3 find for one frame: the KeyImages to render (with the KeyBlocks each
// gathers its apron from) and the placements to compose, front to back.
struct KeyImageRenderer::FramePlan {
  struct Source {
    std::array<const char*, 27> around;  // the KeyBlocks around the job's first place
    std::array<int64_t, 3> block;
  };
  size_t group = 0;
  std::vector<uint32_t> table;  // the frame's Volume-KeyBlock table
  std::vector<KeyImageJob> jobs;
  std::vector<Source> sources;  // per job
  std::vector<KeyImagePlacement> placements;
  std::vector<uint8_t> used;  // per slot: 1 reused, 2 rendered this frame
  int64_t transparent = 0, outside = 0;
};

absl::StatusOr<std::optional<std::string>> KeyImageRenderer::RegularReason(const RenderRequest& req) const {
  const keyblock::KeyBlockIndex& x = reader_.index();
  if (req.frame < 0 || req.frame >= x.dims.t) {
    return absl::OutOfRangeError(absl::StrCat("frame ", req.frame, " outside 0..", x.dims.t - 1));
  }
  if (req.classification) {
    return absl::UnimplementedError("KeyImages are classified by a 1-D transfer function; render with --no-keyimage");
  }
  if (req.mode != RenderMode::kDvr) {
    return absl::StrCat("KeyImages compose with the over operator (DVR); ", RenderModeName(req.mode),
                        " rendered from the decoded frame");
  }
  if (req.camera.perspective) {
    return std::string("perspective camera: KeyImages need parallel rays; rendered from the decoded frame");
  }
  if (req.want_depth) return std::string("depth requested: rendered from the decoded frame");
  if (std::min({x.block[0], x.block[1], x.block[2]}) < kKeyImageApron) {
    return std::string("blocks thinner than the KeyImage apron: rendered from the decoded frame");
  }
  if (!backend_.keyimage_ops()) return absl::StrCat("backend ", backend_.name(), " has no KeyImage rendering");
  if (!(req.early_termination > 0) || req.early_termination > 1) {
    return absl::InvalidArgumentError(absl::StrCat("early termination ", req.early_termination, " outside (0, 1]"));
  }
  return std::nullopt;
}

absl::Status KeyImageRenderer::ApplyRule2(const RenderRequest& req, const ViewSetup& view,
                                          std::shared_ptr<const TransferLut> lut, KeyImageOps* ops) {
  if (ops == ops_ && SameSetup(req, *lut)) return absl::OkStatus();
  ReleaseAll();
  ops_ = ops;
  const keyblock::KeyBlockIndex& x = reader_.index();
  KeyImageSetup s;
  s.request = req;
  s.view = view;
  s.lut = std::move(lut);
  s.block = {x.block[0], x.block[1], x.block[2]};
  CompleteKeyImageSetup(s);
  VOXCAST_RETURN_IF_ERROR(ops->Reset(s));
  setup_ = std::move(s);
  have_setup_ = true;
  return absl::OkStatus();
}

void KeyImageRenderer::ApplyStep1(int64_t t) {
  const size_t group = reader_.GroupOf(t);
  if (group != group_) {
    ReleaseAll();
    reader_.ReleaseChunksExcept(group);  // the previous group's KeyBlocks go with it
    group_ = group;
  }
  for (auto it = slot_of_.begin(); it != slot_of_.end();) {
    if (slots_[it->second]->lvn < t) {
      ops_->Release(it->second);
      slots_[it->second].reset();
      free_slots_.push_back(it->second);
      it = slot_of_.erase(it);
    } else {
      ++it;
    }
  }
  for (auto it = keyblocks_.begin(); it != keyblocks_.end();) it = it->second.lvn < t ? keyblocks_.erase(it) : std::next(it);
}

absl::StatusOr<KeyImageRenderer::FramePlan> KeyImageRenderer::PlanFrame(int64_t t) {
  const KeyImageSetup& s = setup_;
  FramePlan plan;
  plan.group = group_;
  VOXCAST_ASSIGN_OR_RETURN(plan.table, reader_.FrameTable(t));
  plan.used.assign(slots_.size(), 0);
  const auto grid = keyblock::BlockGrid(reader_.index());
  int64_t first[3], last[3], inc[3];
  for (int a = 0; a < 3; ++a) {
    const bool up = s.dir[a] >= 0;
    first[a] = up ? 0 : grid[a] - 1;
    last[a] = up ? grid[a] : -1;
    inc[a] = up ? 1 : -1;
  }
  for (int64_t bz = first[2]; bz != last[2]; bz += inc[2])
    for (int64_t by = first[1]; by != last[1]; by += inc[1])
      for (int64_t bx = first[0]; bx != last[0]; bx += inc[0]) VOXCAST_RETURN_IF_ERROR(PlanBlock({bx, by, bz}, plan));
  return plan;
}

absl::Status KeyImageRenderer::PlanBlock(const std::array<int64_t, 3>& b, FramePlan& plan) {
  const KeyImageSetup& s = setup_;
  const keyblock::KeyBlockIndex& x = reader_.index();
  const auto grid = keyblock::BlockGrid(x);
  const int m[3] = {x.block[0], x.block[1], x.block[2]};
  const std::array<double, 3> origin = {static_cast<double>(b[0] * m[0]), static_cast<double>(b[1] * m[1]),
                                        static_cast<double>(b[2] * m[2])};
  // The block's box in local coordinates, cut by the volume (padding is not drawn) and the
  // crop box (view.box_lo/hi hold whichever is smaller).
  ImageKey key;
  std::array<double, 3> lo, hi;
  bool empty = false;
  for (int a = 0; a < 3; ++a) {
    lo[a] = std::max(-0.5, s.view.box_lo[a] - origin[a]);
    hi[a] = std::min(m[a] - 0.5, s.view.box_hi[a] - origin[a]);
    if (!(hi[a] > lo[a])) empty = true;
    key.clip2[a] = static_cast<int16_t>(std::lround(2 * lo[a]));
    key.clip2[a + 3] = static_cast<int16_t>(std::lround(2 * hi[a]));
  }
  if (!empty) {
    // Unseen: the block's projection lies wholly outside the image (zoomed views).
    double u0 = std::numeric_limits<double>::infinity(), u1 = -u0, v0 = u0, v1 = -u0;
    for (int c = 0; c < 8; ++c) {
      const std::array<double, 3> p = {origin[0] + (c & 1 ? hi[0] : lo[0]), origin[1] + (c & 2 ? hi[1] : lo[1]),
                                       origin[2] + (c & 4 ? hi[2] : lo[2])};
      const double px = s.image_x0 + Dot(s.proj_x, p), py = s.image_y0 + Dot(s.proj_y, p);
      u0 = std::min(u0, px), u1 = std::max(u1, px), v0 = std::min(v0, py), v1 = std::max(v1, py);
    }
    empty = u1 < -1 || u0 > s.request.width || v1 < -1 || v0 > s.request.height;
  }
  if (empty) {
    ++plan.outside;
    return absl::OkStatus();
  }
  const int64_t bi = (b[2] * grid[1] + b[1]) * grid[0] + b[0];
  key.keyblock = plan.table[bi];
  VOXCAST_ASSIGN_OR_RETURN(const KeyBlockData* data, Data(plan.group, key.keyblock));
  // Samples near a face interpolate into the neighbours: the block is transparent only if
  // they all are over the range of the 27 KeyBlocks.
  float vmin = data->min, vmax = data->max;
  uint32_t lvn = data->lvn;
  int ni = 0;
  for (int dz = -1; dz <= 1; ++dz)
    for (int dy = -1; dy <= 1; ++dy)
      for (int dx = -1; dx <= 1; ++dx) {
        if (dx == 0 && dy == 0 && dz == 0) continue;
        const int64_t q[3] = {b[0] + dx, b[1] + dy, b[2] + dz};
        uint32_t id = kNoBlock;
        if (q[0] >= 0 && q[0] < grid[0] && q[1] >= 0 && q[1] < grid[1] && q[2] >= 0 && q[2] < grid[2]) {
          id = plan.table[(q[2] * grid[1] + q[1]) * grid[0] + q[0]];
          VOXCAST_ASSIGN_OR_RETURN(const KeyBlockData* nd, Data(plan.group, id));
          vmin = std::min(vmin, nd->min);
          vmax = std::max(vmax, nd->max);
          lvn = std::min(lvn, nd->lvn);
        }
        key.neighbours[ni++] = id;
      }
  if (s.lut->MaxOpacity(vmin, vmax) <= 0.0f) {
    ++plan.transparent;
    return absl::OkStatus();
  }
  if (options_.reuse == KeyImageReuse::kKeyBlock) {
    key.neighbours.fill(kNoBlock);
    lvn = data->lvn;
  }
  int slot;
  if (auto it = slot_of_.find(key); it != slot_of_.end()) {
    slot = it->second;
  } else {
    if (!free_slots_.empty()) {
      slot = free_slots_.back();
      free_slots_.pop_back();
    } else {
      slot = static_cast<int>(slots_.size());
      slots_.emplace_back();
      plan.used.push_back(0);
    }
    slots_[slot] = Slot{key, lvn};  // valid while all 27 KeyBlocks are
    slot_of_.emplace(key, slot);
    VOXCAST_RETURN_IF_ERROR(PlanKeyImage(b, origin, lo, hi, slot, plan));
  }
  if (!plan.used[slot]) plan.used[slot] = 1;
  plan.placements.push_back({slot, s.image_x0 + Dot(s.proj_x, origin), s.image_y0 + Dot(s.proj_y, origin)});
  return absl::OkStatus();
}

// A KeyImage to render (Rule 1: its KeyBlock among these neighbours has none yet): its
// pixel rect and phase (keyimage_ops.h) and the KeyBlocks its apron comes from.
absl::Status KeyImageRenderer::PlanKeyImage(const std::array<int64_t, 3>& b, const std::array<double, 3>& origin,
                                            const std::array<double, 3>& lo, const std::array<double, 3>& hi,
                                            int slot, FramePlan& plan) {
  const KeyImageSetup& s = setup_;
  const auto grid = keyblock::BlockGrid(reader_.index());
  // The rect covers the projection of the clip box's corners.
  double xmin = std::numeric_limits<double>::infinity(), xmax = -xmin, ymin = xmin, ymax = -xmin;
  for (int c = 0; c < 8; ++c) {
    const std::array<double, 3> p = {c & 1 ? hi[0] : lo[0], c & 2 ? hi[1] : lo[1], c & 4 ? hi[2] : lo[2]};
    const double px = Dot(s.proj_x, p), py = Dot(s.proj_y, p);
    xmin = std::min(xmin, px);
    xmax = std::max(xmax, px);
    ymin = std::min(ymin, py);
    ymax = std::max(ymax, py);
  }
  // The KeyImage takes this place's rays (the final image's pixel centres lie at local -dx
  // + integers); other places resample it.
  const double dx = s.image_x0 + Dot(s.proj_x, origin), dy = s.image_y0 + Dot(s.proj_y, origin);
  // The KeyBlock's voxels with an apron from the blocks around this place are gathered in
  // GatherAndRender, a batch at a time.
  std::array<const char*, 27> around;
  for (int dz = -1; dz <= 1; ++dz)
    for (int dy = -1; dy <= 1; ++dy)
      for (int dx = -1; dx <= 1; ++dx) {
        const int64_t q[3] = {b[0] + dx, b[1] + dy, b[2] + dz};
        const char*& p = around[(dz + 1) * 9 + (dy + 1) * 3 + (dx + 1)];
        p = nullptr;
        if (q[0] < 0 || q[0] >= grid[0] || q[1] < 0 || q[1] >= grid[1] || q[2] < 0 || q[2] >= grid[2]) continue;
        VOXCAST_ASSIGN_OR_RETURN(const KeyBlockData* nd,
                                 Data(plan.group, plan.table[(q[2] * grid[1] + q[1]) * grid[0] + q[0]]));
        p = nd->voxels;
      }
  plan.sources.push_back({around, {b[0], b[1], b[2]}});
  KeyImageJob job;
  job.slot = slot;
  job.clip_lo = lo;
  job.clip_hi = hi;
  job.phase_x = -dx - std::floor(-dx);
  job.phase_y = -dy - std::floor(-dy);
  job.x0 = static_cast<int>(std::floor(xmin - job.phase_x));
  job.y0 = static_cast<int>(std::floor(ymin - job.phase_y));
  job.w = static_cast<int>(std::ceil(xmax - job.phase_x)) - job.x0 + 1;
  job.h = static_cast<int>(std::ceil(ymax - job.phase_y)) - job.y0 + 1;
  job.px0 = static_cast<int>(std::lround(dx + job.x0 + job.phase_x));
  job.py0 = static_cast<int>(std::lround(dy + job.y0 + job.phase_y));
  job.origin = origin;
  plan.jobs.push_back(job);
  plan.used[slot] = 2;  // rendered this frame
  return absl::OkStatus();
}

// The padded voxels of the new KeyImages live in one scratch buffer the renderer keeps,
// sized for a batch, not for the frame.
absl::Status KeyImageRenderer::GatherAndRender(const FramePlan& plan) {
  const keyblock::KeyBlockIndex& x = reader_.index();
  const int m[3] = {x.block[0], x.block[1], x.block[2]};
  const std::vector<KeyImageJob>& jobs = plan.jobs;
  const int A = kKeyImageApron;
  const int pm[3] = {m[0] + 2 * A, m[1] + 2 * A, m[2] + 2 * A};
  const size_t padded = static_cast<size_t>(pm[0]) * pm[1] * pm[2];
  const size_t batch = std::max<size_t>(1, std::min<size_t>(kGatherBatch, (size_t{8} << 20) / (padded * sizeof(float))));
  if (scratch_.size() < std::min(batch, jobs.size()) * padded) scratch_.resize(std::min(batch, jobs.size()) * padded);
  const int64_t nv[3] = {x.dims.x, x.dims.y, x.dims.z};
  constexpr size_t kMaxEdge = 256 + 2 * kKeyImageApron;  // the format's largest block edge
  std::array<std::array<int, kMaxEdge>, 3> side, local;
  std::vector<KeyImageJob> part;
  for (size_t first_job = 0; first_job < jobs.size(); first_job += batch) {
    const size_t n = std::min(batch, jobs.size() - first_job);
    part.assign(jobs.begin() + first_job, jobs.begin() + first_job + n);
    for (size_t i = 0; i < n; ++i) {
      const FramePlan::Source& src = plan.sources[first_job + i];
      for (int a = 0; a < 3; ++a) {
        for (int p = 0; p < pm[a]; ++p) {
          const int64_t g = std::clamp<int64_t>(src.block[a] * m[a] + p - A, 0, nv[a] - 1);
          side[a][p] = static_cast<int>(g / m[a] - src.block[a]) + 1;
          local[a][p] = static_cast<int>(g - (g / m[a]) * m[a]);
        }
      }
      const bool inside_x = (src.block[0] + 1) * m[0] <= nv[0];
      float* out_v = scratch_.data() + i * padded;
      switch (x.type) {
        case VoxelType::kU8: Gather<uint8_t>(src.around, m, pm, side, local, inside_x, out_v); break;
        case VoxelType::kI16: Gather<int16_t>(src.around, m, pm, side, local, inside_x, out_v); break;
        case VoxelType::kU16: Gather<uint16_t>(src.around, m, pm, side, local, inside_x, out_v); break;
        case VoxelType::kF32: Gather<float>(src.around, m, pm, side, local, inside_x, out_v); break;
      }
      part[i].voxels = out_v;
    }
    VOXCAST_RETURN_IF_ERROR(ops_->RenderKeyImages(part));
  }
  return absl::OkStatus();
}

absl::StatusOr<std::optional<IndexBox>> KeyImageRenderer::VisibleBox(const RenderRequest& req) {
  if (!FitsVisibleBricks(req)) return std::nullopt;
  VOXCAST_ASSIGN_OR_RETURN(auto range, Range());
  const BrickLayout layout(geometry_.dims);
  if (frame_ranges_.empty()) {
    // The exact brick ranges of every decoded frame, as a BrickSource over the series would
    // give them: decoded once, kept for the file's life.
    for (int64_t t = 0; t < geometry_.dims.t; ++t) {
      VOXCAST_ASSIGN_OR_RETURN(Study frame, reader_.DecodeFrame(t));
      StudyBrickSource source(frame, range);
      VOXCAST_ASSIGN_OR_RETURN(std::vector<BrickRange> r, source.Ranges(0));
      frame_ranges_.push_back(std::move(r));
    }
  }
  std::vector<const std::vector<BrickRange>*> frames;
  for (const auto& f : frame_ranges_) frames.push_back(&f);
  return VisibleBoxOfFrames(req, layout, frames, BakeForRendering(req, reader_.metadata(), range));
}

absl::StatusOr<RenderImage> KeyImageRenderer::Render(const RenderRequest& request) {
  const auto start = std::chrono::steady_clock::now();
  VOXCAST_ASSIGN_OR_RETURN(std::optional<std::string> regular, RegularReason(request));
  // Both paths frame the visible part of every frame of the file (Camera::fit); the
  // regular render of one decoded frame could see that frame only.
  RenderRequest req = request;
  if (!req.camera.visible) {
    VOXCAST_ASSIGN_OR_RETURN(req.camera.visible, VisibleBox(req));
  }
  if (regular) return RenderRegular(req, *std::move(regular));
  VOXCAST_ASSIGN_OR_RETURN(ViewSetup view, MakeView(geometry_, req));
  VOXCAST_ASSIGN_OR_RETURN(auto range, Range());
  auto lut = std::make_shared<const TransferLut>(BakeForRendering(req, reader_.metadata(), range));

  // Rule 2: a changed view or transfer function invalidates every KeyImage.
  VOXCAST_RETURN_IF_ERROR(ApplyRule2(req, view, std::move(lut), backend_.keyimage_ops()));
  // Step 1: KeyBlocks of another group, or past their last volume, go with their KeyImages.
  ApplyStep1(req.frame);
  // Steps 2 and 3: visit the blocks front to back; note the KeyImages to render (Rule 1:
  // only those not held) and where each block's goes.
  VOXCAST_ASSIGN_OR_RETURN(const FramePlan plan, PlanFrame(req.frame));
  const auto prepared = std::chrono::steady_clock::now();
  VOXCAST_RETURN_IF_ERROR(GatherAndRender(plan));
  const auto rendered = std::chrono::steady_clock::now();
  int64_t reused = 0;
  for (uint8_t u : plan.used) reused += u == 1;
  std::vector<KeyImagePlacement> visible;
  visible.reserve(plan.placements.size());
  for (const auto& p : plan.placements)
    if (!ops_->Empty(p.slot)) visible.push_back(p);

  RenderImage out;
  out.width = req.width;
  out.height = req.height;
  out.rgba.assign(static_cast<size_t>(req.width) * req.height * 4, 0.0f);
  VOXCAST_RETURN_IF_ERROR(ops_->Compose(visible, out));
  const auto composed = std::chrono::steady_clock::now();
  using Ms = std::chrono::duration<double, std::milli>;
  out.stats.prepare_ms = Ms(prepared - start).count();
  out.stats.keyimage_ms = Ms(rendered - prepared).count();
  out.stats.compose_ms = Ms(composed - rendered).count();
  out.placement = PlacementOf(view, req.width, req.height);
  out.stats.backend = backend_.name();
  out.stats.method = "keyimage";
  out.stats.bricks_total = keyblock::BlocksPerFrame(reader_.index());
  out.stats.bricks_skipped =
      plan.transparent + plan.outside + static_cast<int64_t>(plan.placements.size() - visible.size());
  out.stats.keyimages_rendered = static_cast<int64_t>(plan.jobs.size());
  out.stats.keyimages_reused = reused;
  out.stats.blocks_composed = static_cast<int64_t>(visible.size());
  out.stats.ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
  return out;
}

}  // namespace voxcast
