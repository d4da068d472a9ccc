#include "common/volume/bricks.h"

#include <algorithm>
#include <atomic>
#include <limits>

#include "absl/strings/str_cat.h"

namespace voxcast {
namespace {

template <typename T>
void CopyBrick(const T* frame, const Dims& d, int64_t x0, int64_t y0, int64_t z0, float* out) {
  for (int k = 0; k < kBrickStride; ++k) {
    const int64_t z = std::clamp<int64_t>(z0 - kApron + k, 0, d.z - 1);
    for (int j = 0; j < kBrickStride; ++j) {
      const int64_t y = std::clamp<int64_t>(y0 - kApron + j, 0, d.y - 1);
      const T* row = frame + (z * d.y + y) * d.x;
      float* o = out + (static_cast<size_t>(k) * kBrickStride + j) * kBrickStride;
      for (int i = 0; i < kBrickStride; ++i) {
        const int64_t x = std::clamp<int64_t>(x0 - kApron + i, 0, d.x - 1);
        o[i] = static_cast<float>(row[x]);
      }
    }
  }
}

template <typename T>
void FrameRanges(const T* frame, const BrickLayout& l, std::vector<BrickRange>& out) {
  const Dims& d = l.dims;
  out.assign(l.count(), {std::numeric_limits<float>::infinity(), -std::numeric_limits<float>::infinity()});
  // One pass over the voxels; voxel (x, y, z) belongs to the footprint of its own brick
  // and, on a brick's lower face, of the brick below it (whose samples reach one voxel up).
  for (int64_t z = 0; z < d.z; ++z) {
    const int64_t bz = z / kBrickSize;
    const bool zb = z % kBrickSize == 0 && bz > 0;
    for (int64_t y = 0; y < d.y; ++y) {
      const int64_t by = y / kBrickSize;
      const bool yb = y % kBrickSize == 0 && by > 0;
      const T* row = frame + (z * d.y + y) * d.x;
      for (int64_t bx = 0; bx < l.bricks[0]; ++bx) {
        const int64_t x0 = bx * kBrickSize, x1 = std::min<int64_t>(x0 + kBrickSize, d.x);
        T lo = row[x0], hi = row[x0];
        for (int64_t x = x0 + 1; x < x1; ++x) {
          lo = row[x] < lo ? row[x] : lo;
          hi = row[x] > hi ? row[x] : hi;
        }
        const float flo = static_cast<float>(lo), fhi = static_cast<float>(hi);
        // This brick, and the neighbours whose footprint reaches into this row segment.
        for (int dz = 0; dz <= (zb ? 1 : 0); ++dz) {
          for (int dy = 0; dy <= (yb ? 1 : 0); ++dy) {
            BrickRange& r = out[l.Index(bx, by - dy, bz - dz)];
            r.min = std::min(r.min, flo);
            r.max = std::max(r.max, fhi);
            if (bx > 0) {  // the first voxel of this segment is in the footprint of bx - 1
              BrickRange& left = out[l.Index(bx - 1, by - dy, bz - dz)];
              left.min = std::min(left.min, static_cast<float>(row[x0]));
              left.max = std::max(left.max, static_cast<float>(row[x0]));
            }
          }
        }
      }
    }
  }
}

}  // namespace

BrickSource::BrickSource() {
  static std::atomic<uint64_t> next{1};
  id_ = next++;
}

std::array<BrickRange, kCellsPerBrick3> CellRanges(const std::vector<float>& brick, const BrickLayout& layout,
                                                   int64_t brick_index) {
  const int64_t b[3] = {brick_index % layout.bricks[0], (brick_index / layout.bricks[0]) % layout.bricks[1],
                        brick_index / (layout.bricks[0] * layout.bricks[1])};
  const int64_t n[3] = {layout.dims.x, layout.dims.y, layout.dims.z};
  std::array<BrickRange, kCellsPerBrick3> out;
  for (int cz = 0; cz < kCellsPerBrick; ++cz)
    for (int cy = 0; cy < kCellsPerBrick; ++cy)
      for (int cx = 0; cx < kCellsPerBrick; ++cx) {
        const int c[3] = {cx, cy, cz};
        int lo[3], hi[3];  // local sample indices (apron included), inclusive
        for (int a = 0; a < 3; ++a) {
          const int64_t g0 = b[a] * kBrickSize + c[a] * kCellSize;
          const int64_t g1 = std::min<int64_t>(g0 + kCellSize, n[a] - 1);  // one voxel beyond, clipped
          lo[a] = static_cast<int>(std::min<int64_t>(g0, n[a] - 1) - b[a] * kBrickSize + kApron);
          hi[a] = static_cast<int>(g1 - b[a] * kBrickSize + kApron);
        }
        float mn = std::numeric_limits<float>::infinity(), mx = -mn;
        for (int z = lo[2]; z <= hi[2]; ++z)
          for (int y = lo[1]; y <= hi[1]; ++y) {
            const float* row = &brick[(static_cast<size_t>(z) * kBrickStride + y) * kBrickStride];
            for (int x = lo[0]; x <= hi[0]; ++x) {
              mn = std::min(mn, row[x]);
              mx = std::max(mx, row[x]);
            }
          }
        out[(cz * kCellsPerBrick + cy) * kCellsPerBrick + cx] = {mn, mx};
      }
  return out;
}

BrickLayout::BrickLayout(Dims d) : dims(d) {
  bricks = {(d.x + kBrickSize - 1) / kBrickSize, (d.y + kBrickSize - 1) / kBrickSize,
            (d.z + kBrickSize - 1) / kBrickSize};
}

StudyBrickSource::StudyBrickSource(const Study& study)
    : study_(study), layout_(study.dims()), ranges_(study.dims().t) {}

StudyBrickSource::StudyBrickSource(const Study& study, std::pair<double, double> range) : StudyBrickSource(study) {
  study_range_ = range;
}

std::pair<double, double> StudyBrickSource::StudyRange() {
  std::lock_guard<std::mutex> lock(mu_);
  if (!study_range_) study_range_ = study_.StoredRange();
  return *study_range_;
}

absl::StatusOr<std::vector<BrickRange>> StudyBrickSource::Ranges(int64_t t) {
  if (t < 0 || t >= study_.dims().t) {
    return absl::OutOfRangeError(absl::StrCat("frame ", t, " outside 0..", study_.dims().t - 1));
  }
  std::lock_guard<std::mutex> lock(mu_);
  if (ranges_[t].empty()) {
    switch (study_.type()) {
      case VoxelType::kU8: FrameRanges(study_.Frame<uint8_t>(t).data(), layout_, ranges_[t]); break;
      case VoxelType::kI16: FrameRanges(study_.Frame<int16_t>(t).data(), layout_, ranges_[t]); break;
      case VoxelType::kU16: FrameRanges(study_.Frame<uint16_t>(t).data(), layout_, ranges_[t]); break;
      case VoxelType::kF32: FrameRanges(study_.Frame<float>(t).data(), layout_, ranges_[t]); break;
    }
  }
  return ranges_[t];
}

absl::StatusOr<std::shared_ptr<const std::vector<float>>> StudyBrickSource::Load(int64_t t, int64_t brick) {
  if (t < 0 || t >= study_.dims().t) {
    return absl::OutOfRangeError(absl::StrCat("frame ", t, " outside 0..", study_.dims().t - 1));
  }
  if (brick < 0 || brick >= layout_.count()) {
    return absl::OutOfRangeError(absl::StrCat("brick ", brick, " outside 0..", layout_.count() - 1));
  }
  const int64_t bx = brick % layout_.bricks[0];
  const int64_t by = (brick / layout_.bricks[0]) % layout_.bricks[1];
  const int64_t bz = brick / (layout_.bricks[0] * layout_.bricks[1]);
  auto out = std::make_shared<std::vector<float>>(static_cast<size_t>(kBrickStride) * kBrickStride * kBrickStride);
  const Dims& d = study_.dims();
  const int64_t x0 = bx * kBrickSize, y0 = by * kBrickSize, z0 = bz * kBrickSize;
  switch (study_.type()) {
    case VoxelType::kU8: CopyBrick(study_.Frame<uint8_t>(t).data(), d, x0, y0, z0, out->data()); break;
    case VoxelType::kI16: CopyBrick(study_.Frame<int16_t>(t).data(), d, x0, y0, z0, out->data()); break;
    case VoxelType::kU16: CopyBrick(study_.Frame<uint16_t>(t).data(), d, x0, y0, z0, out->data()); break;
    case VoxelType::kF32: CopyBrick(study_.Frame<float>(t).data(), d, x0, y0, z0, out->data()); break;
  }
  std::lock_guard<std::mutex> lock(mu_);
  ++loads_;
  return std::shared_ptr<const std::vector<float>>(std::move(out));
}

int64_t StudyBrickSource::loads() const {
  std::lock_guard<std::mutex> lock(mu_);
  return loads_;
}

}  // namespace voxcast
