// One interface for every renderer. The CPU ray caster is the reference (simple, exact,
// no GL); the GL backends (EGL, OSMesa) are the fast paths and are checked against it.
#ifndef VOXCAST_SERVER_RENDER_RENDER_BACKEND_H_
#define VOXCAST_SERVER_RENDER_RENDER_BACKEND_H_

#include <algorithm>
#include <array>
#include <cmath>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/tf/transfer_function.h"
#include "common/volume/bricks.h"
#include "common/volume/study.h"
#include "server/render/render_types.h"
#include "server/render/trails.h"
#include "server/render/view.h"

namespace voxcast {

// Blinn-Phong with a headlight, two-sided: colour * (ambient + diffuse * |N.L|) +
// specular * |N.L|^shininess. Shared by every backend.
inline constexpr float kAmbient = 0.3f, kDiffuse = 0.7f, kSpecular = 0.25f, kShininess = 24.0f;
static_assert(kShininess == 24.0f, "the backends raise N.L to the 24th power by squaring");

// The shaded colour of one sample (the CPU ray caster and CPU KeyImages share it; the GLSL
// mirrors it): (gx, gy, gz) is the index-space gradient, `inv_axes` (ViewSetup) takes it to
// the world, `light` is the unit headlight direction. A zero gradient is lit as facing.
inline void ShadeSample(const std::array<double, 9>& m, float gx, float gy, float gz, const Vec3d& light, float& r,
                        float& g, float& b) {
  const double wx = m[0] * gx + m[3] * gy + m[6] * gz;
  const double wy = m[1] * gx + m[4] * gy + m[7] * gz;
  const double wz = m[2] * gx + m[5] * gy + m[8] * gz;
  const double len = std::sqrt(wx * wx + wy * wy + wz * wz);
  float lit = kAmbient + kDiffuse, spec = 0;
  if (len > 1e-6) {
    const float ndl = static_cast<float>(std::abs((wx * light[0] + wy * light[1] + wz * light[2]) / len));
    lit = kAmbient + kDiffuse * ndl;
    const float n2 = ndl * ndl, n4 = n2 * n2, n8 = n4 * n4;
    spec = kSpecular * n8 * n8 * n8;  // ndl^kShininess, kShininess = 24
  }
  r = std::min(1.0f, r * lit + spec);
  g = std::min(1.0f, g * lit + spec);
  b = std::min(1.0f, b * lit + spec);
}

class KeyImageOps;  // server/render/keyimage_ops.h

// Whether `renderer` (GL_RENDERER) is a software rasterizer (Mesa's llvmpipe, softpipe,
// swrast): on the CPU, where the CPU ray caster, which skips what the scene does not need
// brick by brick, is faster.
bool IsSoftwareRasterizer(absl::string_view renderer);

class RenderBackend {
 public:
  virtual ~RenderBackend() = default;
  virtual std::string name() const = 0;
  // What draws: GL_RENDERER for the GL backends ("llvmpipe (LLVM 15.0.6, 256 bits)", "NVIDIA
  // H100 PCIe/PCIe/SSE2"), the CPU ray caster's own name otherwise.
  virtual std::string renderer() const { return name(); }
  // `study` gives geometry and value range; voxels are read through `bricks` only, and only
  // for the bricks the scene needs.
  virtual absl::StatusOr<RenderImage> Render(const Study& study, BrickSource& bricks,
                                             const RenderRequest& request) = 0;
  // KeyImage rendering (thesis §2.2.2) on this backend; null where it has none. Owned by
  // the backend.
  virtual KeyImageOps* keyimage_ops() { return nullptr; }
  // Particle trails (thesis §5.3, server/render/trails.h) composited over `image`, a render
  // of this backend at the same size (hybrid rendering). The CPU rasterizer unless the
  // backend draws them itself; InvalidArgument for an image without pixels.
  virtual absl::Status DrawTrails(const std::vector<TrailQuad>& quads, RenderImage& image);
  // Bytes the backend keeps between renders (textures holding a volume's bricks, its
  // classification, the framebuffer): what the service counts in its cache budget beside
  // the decoded bricks. The CPU ray caster keeps nothing.
  virtual uint64_t resident_bytes() const { return 0; }
  // Lets all of it go (the next render uploads again): called when the budget is passed.
  virtual void ReleaseResident() {}
};

// The transfer function table a DVR backend samples: the request's function baked over the
// study's stored range, its opacities corrected for the sampling distance
// (alpha' = 1 - (1 - alpha)^(step / reference)), so every backend classifies identically.
// `range`: the study's stored range (BrickSource::StudyRange).
TransferLut BakeForRendering(const RenderRequest& request, const Study& study, std::pair<double, double> range);

// Which bricks a request needs: inside the crop box and, for DVR with skipping on, not
// transparent under the transfer function. One flag per brick.
std::vector<uint8_t> NeededBricks(const RenderRequest& request, const Study& study, const BrickLayout& layout,
                                  const std::vector<BrickRange>& ranges, const TransferLut& lut);

// Camera::visible, the part of the volume CameraFit::kVisible and kTight frame. Only DVR
// fits the bricks (FitsVisibleBricks): the other modes frame the crop box, which needs no
// ranges, so a trail overlay or a window change frames alike. The box is over every frame,
// so 4-D playback keeps one view (and KeyImages their reuse).
bool FitsVisibleBricks(const RenderRequest& request);
// The extent of the samples of the marked bricks (one flag per brick) in index space: brick
// b's samples lie in [b*B, (b+1)*B), the first from -0.5, the last to n - 0.5. Unset when no
// brick is marked.
std::optional<IndexBox> BoxOfBricks(const BrickLayout& layout, const std::vector<uint8_t>& bricks);
// The box of the bricks that are inside the crop box and not transparent under `lut` (or the
// classification) in any of `frames` (brick ranges, one table per frame), whatever
// skip_bricks says. Unset where FitsVisibleBricks is false or nothing is visible (MakeView
// then frames the crop box).
std::optional<IndexBox> VisibleBoxOfFrames(const RenderRequest& request, const BrickLayout& layout,
                                           const std::vector<const std::vector<BrickRange>*>& frames,
                                           const TransferLut& lut);
// The same over every frame of `source`; `request.camera.visible` where already set.
absl::StatusOr<std::optional<IndexBox>> VisibleBox(const RenderRequest& request, BrickSource& source,
                                                   const TransferLut& lut);

// What every backend works out before casting a ray: validated request, view, brick
// ranges of the frame, the classification table and the bricks the scene needs. The view
// frames VisibleBox (unless the request says where) under CameraFit::kVisible and kTight.
struct RenderPlan {
  ViewSetup view;
  std::pair<double, double> range;  // the study's stored range
  double window_lo, window_hi;      // MIP/MinIP/average window, stored units
  std::vector<BrickRange> ranges;
  TransferLut lut;
  std::vector<uint8_t> needed;
};
absl::StatusOr<RenderPlan> PlanRender(const Study& study, BrickSource& bricks, const RenderRequest& request);

// Window and level in stored units: from the request (rescaled units) or the data range.
void StoredWindow(const RenderRequest& request, const Study& study, std::pair<double, double> range, double& lo,
                  double& hi);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_RENDER_RENDER_BACKEND_H_
