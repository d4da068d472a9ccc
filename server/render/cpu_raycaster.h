// The reference renderer: a plain CPU ray caster, kept simple on purpose (OpenVDB keeps its
// reference tracer the same way). Every GL image is checked against it.
//
// Per pixel one ray, samples every `step` * (smallest spacing) mm from where the ray enters
// the crop box; trilinear interpolation; DVR: classification through the corrected
// transfer table, Blinn-Phong shading with a headlight from central-difference gradients,
// front-to-back "over" compositing, early termination; MIP / MinIP / average with
// window and level. Bricks the scene does not need are neither loaded nor sampled: a ray
// jumps over them to its next sample beyond, so skipping changes no sample. MIP and MinIP
// visit each ray's bricks by descending maximum (ascending minimum) and pass over those
// that cannot change the running extreme; a brick no ray reads is never decoded. DVR rays
// start at a per-pixel jittered fraction of a step (ray_jitter.h) unless asked not to.
#ifndef VOXCAST_SERVER_RENDER_CPU_RAYCASTER_H_
#define VOXCAST_SERVER_RENDER_CPU_RAYCASTER_H_

#include <array>
#include <memory>
#include <vector>

#include "server/render/keyimage_ops.h"
#include "server/render/render_backend.h"

namespace voxcast {

class CpuRayCaster final : public RenderBackend {
 public:
  // threads <= 0: one per hardware thread.
  explicit CpuRayCaster(int threads = 0) : threads_(threads) {}
  std::string name() const override { return "cpu"; }
  std::string renderer() const override { return "voxcast CPU ray caster"; }
  absl::StatusOr<RenderImage> Render(const Study& study, BrickSource& bricks, const RenderRequest& request) override;
  KeyImageOps* keyimage_ops() override {
    if (!keyimage_) keyimage_ = CreateCpuKeyImageOps(threads_);
    return keyimage_.get();
  }
  // The bricks of the last frame it keeps that no one else holds (those the brick cache
  // evicted): what it adds to the memory beside the cache.
  uint64_t resident_bytes() const override;
  void ReleaseResident() override {
    cache_.clear();
    cached_frame_ = -1;
  }

 private:
  int threads_;
  std::unique_ptr<KeyImageOps> keyimage_;
  // Bricks loaded by earlier renders of the same source and frame (a new transfer function
  // loads only the bricks it newly needs). One render at a time per instance.
  struct CachedBrick {
    std::shared_ptr<const std::vector<float>> samples;
    std::array<BrickRange, kCellsPerBrick3> cells;
  };
  uint64_t cached_source_ = 0;
  int64_t cached_frame_ = -1;
  std::vector<std::unique_ptr<CachedBrick>> cache_;
};

}  // namespace voxcast

#endif  // VOXCAST_SERVER_RENDER_CPU_RAYCASTER_H_
