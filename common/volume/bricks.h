// Bricks: the unit in which volumes are decoded, uploaded and skipped. A volume is cut into
// kBrickSize^3 bricks; each brick's samples come with an apron of kApron voxels on every
// side (replicated at the volume's edges), so trilinear samples and central-difference
// gradients anywhere inside a brick read that brick alone. Bricks come through a
// BrickSource, so a codec can decode them on demand instead of loading whole volumes.
// Geometry and the source interface only (no renderer, no codec): the decoded-brick cache
// (server/cache) and the renderers (server/render) both sit on it.
#ifndef VOXCAST_COMMON_VOLUME_BRICKS_H_
#define VOXCAST_COMMON_VOLUME_BRICKS_H_

#include <array>
#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "common/volume/study.h"

namespace voxcast {

inline constexpr int kBrickSize = 32;
inline constexpr int kApron = 2;
inline constexpr int kBrickStride = kBrickSize + 2 * kApron;  // samples per brick edge
// Rays skip empty space in cells finer than bricks: a brick is the unit of decoding and
// upload, a cell the unit of skipping samples.
inline constexpr int kCellSize = 8;
inline constexpr int kCellsPerBrick = kBrickSize / kCellSize;  // per axis
inline constexpr int kCellsPerBrick3 = kCellsPerBrick * kCellsPerBrick * kCellsPerBrick;

struct BrickLayout {
  Dims dims;
  std::array<int64_t, 3> bricks = {0, 0, 0};  // per axis
  explicit BrickLayout(Dims d = {});
  int64_t count() const { return bricks[0] * bricks[1] * bricks[2]; }
  int64_t Index(int64_t bx, int64_t by, int64_t bz) const { return (bz * bricks[1] + by) * bricks[0] + bx; }
};

// Stored-value range a brick's trilinear samples can take: over its voxels and one voxel
// beyond on the upper side (the footprint of samples inside it).
struct BrickRange {
  float min = 0, max = 0;
};

// The ranges of the kCellsPerBrick^3 cells of one loaded brick (same footprint rule: a
// cell's voxels and one beyond on the upper side), cell (cx, cy, cz) at
// (cz * kCellsPerBrick + cy) * kCellsPerBrick + cx. `brick` is Load's output.
std::array<BrickRange, kCellsPerBrick3> CellRanges(const std::vector<float>& brick, const BrickLayout& layout,
                                                   int64_t brick_index);

class BrickSource {
 public:
  BrickSource();
  virtual ~BrickSource() = default;
  // Unique per source object for the life of the process (caches key on it, not on an
  // address that a later source may reuse).
  uint64_t id() const { return id_; }
  virtual const BrickLayout& layout() const = 0;
  // Stored range over every frame of the study (what transfer functions in normalized
  // space and default windows refer to, so 4-D playback does not flicker). Kept.
  virtual std::pair<double, double> StudyRange() = 0;
  // Ranges of every brick of frame `t` (cheap; computed once per frame and kept).
  virtual absl::StatusOr<std::vector<BrickRange>> Ranges(int64_t t) = 0;
  // kBrickStride^3 stored values (x fastest), apron included. Thread-safe.
  virtual absl::StatusOr<std::shared_ptr<const std::vector<float>>> Load(int64_t t, int64_t brick) = 0;
  // Bricks handed out by Load since construction.
  virtual int64_t loads() const = 0;

 private:
  uint64_t id_;
};

// Bricks cut from a Study in memory. The study must not change while the source exists
// (ranges are computed once).
class StudyBrickSource final : public BrickSource {
 public:
  explicit StudyBrickSource(const Study& study);
  // `range` stands in for the study's own stored range (a frame cut from a longer series
  // keeps the series' range, so a transfer function means the same in every frame).
  StudyBrickSource(const Study& study, std::pair<double, double> range);
  const BrickLayout& layout() const override { return layout_; }
  std::pair<double, double> StudyRange() override;
  absl::StatusOr<std::vector<BrickRange>> Ranges(int64_t t) override;
  absl::StatusOr<std::shared_ptr<const std::vector<float>>> Load(int64_t t, int64_t brick) override;
  int64_t loads() const override;

 private:
  std::optional<std::pair<double, double>> study_range_;
  const Study& study_;
  BrickLayout layout_;
  mutable std::mutex mu_;
  std::vector<std::vector<BrickRange>> ranges_;  // per frame, empty until asked
  int64_t loads_ = 0;
};

}  // namespace voxcast

#endif  // VOXCAST_COMMON_VOLUME_BRICKS_H_
