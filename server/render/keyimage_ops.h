// What a backend does for KeyImage rendering (thesis §2.2.2): ray cast KeyBlocks one at a
// time into partial RGBA images (KeyImages) and compose a frame from them, front to back,
// with the over operator. The bookkeeping (which KeyBlocks a frame uses, which KeyImages are
// still valid, Rules 1 and 2, the order of composition) lives in KeyImageRenderer
// (server/render/keyimage.h); a backend only renders and composes.
//
// Geometry. A KeyImage is rendered with its block placed at the local origin: local index
// coordinates run over [-0.5, m - 0.5] per axis (voxel centres at 0 .. m-1, block edge m),
// clipped to the job's box. Under an orthographic camera every ray has the same direction,
// so moving the block by an index-space offset v only moves its image by P v pixels (P is
// the 2x3 projection below): one KeyImage serves every place and time step the KeyBlock
// occurs at, resampled in 2-D at the sub-pixel offset of each place.
//
//   KeyImage pixel (i, j) of a job is the ray through the local point
//     s = (x0 + i + phase_x) * pixel_x + (y0 + j + phase_y) * pixel_y
//   (a point projecting to (x0 + i + phase_x, y0 + j + phase_y) relative to the projection of
//   the local origin). The caller picks the phase of the first place the KeyImage is used, so
//   there (and wherever the block recurs at the same sub-pixel offset, as it does at one place
//   over time) the KeyImage holds exactly the final image's rays and needs no resampling.
//   The ray runs along +dir (index units per mm); its samples are the ones the regular
//   renderer takes on
//   that ray at the KeyImage's first place: pixel (i, j) coincides there with final-image
//   pixel (px0 + i, py0 + j), whose ray (ViewSetup::Ray) enters the view box (box_lo..box_hi,
//   IntersectBox of ray_box.h, half-open) at t_near; samples lie at
//   t = max(t_near, 0) + k * step_mm, k = 0, 1, ..., before its exit t_far,
//   and those whose position minus the block's `origin` (index coordinates) falls inside
//   the clip box are taken, front to back, with the table's opacity as it is. So wherever
//   the block recurs at that place (one place over time), the KeyImage is exactly the
//   regular render's samples of the block.
//   Samples and gradients are the regular renderer's too: trilinear, central differences
//   one voxel either side, read from the job's voxels, which carry an apron of
//   kKeyImageApron voxels taken from the blocks around the first place (replicated at the
//   volume's edges, as bricks are). At the first place the KeyImage is therefore exactly
//   the regular render of those samples; elsewhere the apron is the first place's, an
//   approximation confined to the faces.
//   A final-image pixel (px, py) sees a placement at (dx, dy) through the local position
//   u = (px - dx, py - dy): it counts only where its own ray (the line through
//   u.x * pixel_x + u.y * pixel_y along dir) passes through the clip box with positive
//   length, and then takes the bilinear interpolation of the KeyImage at
//   (u.x - x0 - phase_x, u.y - y0 - phase_y)
//   over those of the four taps whose rays also pass through the box, weights renormalized
//   to sum to 1 (so a block's image neither bleeds past nor fades at its outline). Then
//   out = out + (1 - out.a) * sample, skipped where out.a has reached early_termination.
#ifndef VOXCAST_SERVER_RENDER_KEYIMAGE_OPS_H_
#define VOXCAST_SERVER_RENDER_KEYIMAGE_OPS_H_

#include <array>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "common/tf/transfer_function.h"
#include "server/render/render_types.h"
#include "server/render/view.h"

namespace voxcast {

// Everything the KeyImages of one view and transfer function share.
struct KeyImageSetup {
  RenderRequest request;  // mode kDvr, orthographic camera
  ViewSetup view;
  std::shared_ptr<const TransferLut> lut;  // BakeForRendering: opacity per step_mm
  std::array<int, 3> block = {16, 16, 16};  // m_x, m_y, m_z
  // Index-space vectors: one pixel to the right (+px), one pixel down (+py), and the ray
  // direction scaled to 1 mm in the world (ViewSetup::Ray's convention).
  Vec3d pixel_x, pixel_y, dir;
  // Continuous pixel coordinates (pixel centres at integers, y down) of index point p:
  //   px = image_x0 + proj_x . p,  py = image_y0 + proj_y . p.
  Vec3d proj_x, proj_y;
  double image_x0 = 0, image_y0 = 0;
  // Unit ray direction in the world (the headlight; two-sided shading).
  Vec3d light_world;
};

// Fills pixel_x, pixel_y, dir, proj_x, proj_y, image_x0, image_y0 and light_world from
// setup.view and setup.request (width, height).
void CompleteKeyImageSetup(KeyImageSetup& setup);

inline constexpr int kKeyImageApron = 2;

// One KeyImage to render.
struct KeyImageJob {
  int slot = 0;                 // the backend's handle for it, 0 <= slot
  // (m_x + 2A) * (m_y + 2A) * (m_z + 2A) stored values, A = kKeyImageApron, x fastest: the
  // KeyBlock's voxel (0, 0, 0) at (A, A, A). Valid during the call.
  const float* voxels = nullptr;
  // Local, within [-0.5, m - 0.5] and inside the view box (a clip box the view box cuts
  // gives transparent pixels that still count as hits).
  std::array<double, 3> clip_lo = {0, 0, 0}, clip_hi = {0, 0, 0};
  int x0 = 0, y0 = 0, w = 0, h = 0;  // the pixel rect, relative to the local origin's projection
  double phase_x = 0, phase_y = 0;    // sub-pixel offset of the rect's rays, in [0, 1)
  // The first place: final pixel of KeyImage pixel (0, 0), and the block's local origin in
  // the volume's index coordinates.
  int px0 = 0, py0 = 0;
  std::array<double, 3> origin = {0, 0, 0};
};

// One use of a KeyImage in the frame being composed: the continuous pixel coordinates of the
// projection of its block's local origin (the centre of the block's voxel (0, 0, 0)).
struct KeyImagePlacement {
  int slot = 0;
  double dx = 0, dy = 0;
};

class KeyImageOps {
 public:
  virtual ~KeyImageOps() = default;
  // Forgets every KeyImage; the ones rendered from now on use `setup`.
  virtual absl::Status Reset(const KeyImageSetup& setup) = 0;
  // Renders the jobs into their slots (a slot already held is overwritten; a slot named by
  // two jobs of one call is refused).
  virtual absl::Status RenderKeyImages(const std::vector<KeyImageJob>& jobs) = 0;
  // True when the slot's KeyImage is known to be transparent everywhere (composition may
  // then skip it); backends that cannot tell cheaply say false.
  virtual bool Empty(int slot) const { return false; }
  virtual void Release(int slot) = 0;
  // Composes the placements, given front to back, over black into `out` (sized and zeroed by
  // the caller: request width x height, rgba only).
  virtual absl::Status Compose(const std::vector<KeyImagePlacement>& placements, RenderImage& out) = 0;
  // Bytes the held KeyImages take.
  virtual uint64_t resident_bytes() const = 0;
};

// The CPU implementation (the reference the GL one is checked against). threads <= 0: one
// per hardware thread.
std::unique_ptr<KeyImageOps> CreateCpuKeyImageOps(int threads = 0);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_RENDER_KEYIMAGE_OPS_H_
