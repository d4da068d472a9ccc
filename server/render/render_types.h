// What a render request says and what a backend returns, shared by every backend (CPU
// reference, GL through EGL, GL through OSMesa).
#ifndef VOXCAST_SERVER_RENDER_RENDER_TYPES_H_
#define VOXCAST_SERVER_RENDER_RENDER_TYPES_H_

#include <array>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "common/tf/transfer_function.h"
#include "common/volume/study.h"

namespace voxcast {

enum class RenderMode { kDvr, kMip, kMinIp, kAverage };
absl::StatusOr<RenderMode> ParseRenderMode(absl::string_view name);
absl::string_view RenderModeName(RenderMode mode);

// An orbit camera around the centre of the volume (or of the crop box). Azimuth 0 and
// elevation 0 look from the patient's front (anterior) towards the back with superior up,
// so the patient's left is on the image's right, as radiologists read.
struct Camera {
  double azimuth_deg = 0;    // about the patient's superior axis
  double elevation_deg = 0;  // positive: from above
  double zoom = 1;           // 1: the volume's bounding sphere fills the image height
  bool perspective = false;
  double fov_deg = 30;       // vertical field of view, perspective only
};

// Crop box in voxel indices, inclusive; empty optional: the whole volume.
struct CropBox {
  std::array<int64_t, 3> lo = {0, 0, 0};
  std::array<int64_t, 3> hi = {0, 0, 0};
};

// DVR classified per voxel instead of by a 1-D transfer function: the cluster transfer
// functions of thesis ch. 4 (a label volume plus RGBA per cluster, baked per voxel by eqs.
// 4.15-4.16). Premultiplied RGBA8 of every voxel of the rendered frame, sampled
// trilinearly; the opacity is per smallest-spacing step, as a TransferFunction's.
struct VoxelClassification {
  Dims dims;  // x, y, z of the study
  std::vector<std::array<uint8_t, 4>> rgba;
  // Whether any voxel of a brick's or a cell's sample footprint (its voxels and one beyond
  // on the upper side, as BrickRange) is visible: bricks of a layout over `dims`, and
  // kCellsPerBrick^3 cells per brick in CellRanges' order.
  std::vector<uint8_t> brick_visible, cell_visible;
};
// Fills brick_visible and cell_visible; InvalidArgument when rgba does not match dims.
absl::StatusOr<std::shared_ptr<const VoxelClassification>> MakeVoxelClassification(
    Dims dims, std::vector<std::array<uint8_t, 4>> rgba);

// Bounds every render request is checked against (the CLI's flags, the service's params and
// MakeView alike): a finite camera, a sample step of at least kMinRenderStep smallest
// spacings, and at most kMaxRenderSamples samples over all rays (a tiny step on a large frame
// would otherwise run for hours or overflow the sample count).
inline constexpr double kMaxCameraAngleDeg = 1e6;  // beyond this the angle has no precision left
inline constexpr double kMinRenderStep = 0.01, kMaxRenderStep = 100;
inline constexpr double kMinZoom = 1e-3, kMaxZoom = 1e4;
inline constexpr double kMaxRenderSamples = 34359738368.0;  // 2^35
inline constexpr int kMaxImageEdge = 16384;  // largest image side a request may ask for

struct RenderRequest {
  RenderMode mode = RenderMode::kDvr;
  int width = 512;
  int height = 512;
  Camera camera;
  int64_t frame = 0;
  std::optional<CropBox> crop;
  TransferFunction tf;  // DVR
  // DVR by per-voxel classification instead of `tf` (null: `tf`). Not for KeyImages.
  std::shared_ptr<const VoxelClassification> classification;
  // Window and level (rescaled units) for MIP, MinIP and average; unset: the data range.
  std::optional<double> window, level;
  // Distance between samples along a ray, in units of the smallest voxel spacing.
  double step = 0.5;
  // DVR stops a ray once its accumulated opacity reaches this.
  double early_termination = 0.99;
  bool shading = true;
  // Skip bricks the scene does not need (transparent, cropped, or unable to change a MIP).
  // MIP and MinIP visit a ray's bricks by descending brick maximum (ascending minimum), so
  // the running extreme rises early and most bricks are passed over - and those no ray
  // samples are never decoded. The image is the same either way.
  bool skip_bricks = true;
  // DVR: start each ray's samples a per-pixel fraction of a step late (server/render/
  // ray_jitter.h), a deterministic hash of the pixel and `jitter_seed`, so slab sampling
  // leaves no concentric rings. Off: every ray samples from where it enters the box (the
  // old behaviour, for tests that need samples on a known grid). MIP, MinIP and average
  // never jitter: their images stay exact projections of the same samples.
  bool jitter = true;
  uint32_t jitter_seed = 0;
  // Also produce the depth (distance from the image plane, mm) where accumulated opacity
  // first reaches 0.5; +infinity where it never does.
  bool want_depth = false;
};

struct RenderStats {
  int64_t bricks_total = 0;
  int64_t bricks_skipped = 0;  // neither decoded nor sampled
  int64_t samples = -1;        // volume samples taken; -1 where the backend does not count (GL)
  double ms = 0;
  std::string backend;
  // KeyImage rendering (thesis §2.2.2): "keyimage", or "regular" with `note` saying why the
  // KeyImages were not used. Empty for plain renders.
  std::string method;
  std::string note;
  int64_t keyimages_rendered = -1;  // this frame (Rules 1 and 2)
  int64_t keyimages_reused = -1;    // from earlier frames
  int64_t blocks_composed = -1;     // placements composed
  // Where a KeyImage frame's time went: visiting the table and gathering the new KeyImages'
  // voxels, ray casting them, composing.
  double prepare_ms = 0, keyimage_ms = 0, compose_ms = 0;
};

// Premultiplied RGBA in 0..1, row-major from the top-left, composited over black.
struct RenderImage {
  int width = 0;
  int height = 0;
  std::vector<float> rgba;   // 4 per pixel
  std::vector<float> depth;  // 1 per pixel when asked for
  RenderStats stats;

  // 8-bit RGBA (colour premultiplied, i.e. over black; alpha = coverage).
  std::vector<uint8_t> ToRgba8() const;
};

}  // namespace voxcast

#endif  // VOXCAST_SERVER_RENDER_RENDER_TYPES_H_
