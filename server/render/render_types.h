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

// Where the camera looks from, by patient direction (DICOM patient coordinates, LPS: +x
// the patient's left, +y posterior, +z superior), before azimuth and elevation turn it.
// The viewer stands on that side of the patient; the image is what they see, never
// mirrored:
//   anterior   looks towards posterior, superior up: the patient's left on the image right
//              (as radiologists read a frontal view);
//   posterior  looks towards anterior, superior up: the patient's left on the image left;
//   left       looks towards the patient's right, superior up: anterior on the image left;
//   right      looks towards the patient's left, superior up: anterior on the image right;
//   superior   looks towards the feet, anterior up: the patient's left on the image left;
//   inferior   looks towards the head, anterior up: the patient's left on the image right
//              (the radiological display of axial slices).
enum class NamedView { kAnterior, kPosterior, kLeft, kRight, kSuperior, kInferior };
// "anterior", "posterior", "left", "right", "superior", "inferior"; InvalidArgument naming
// the choices otherwise.
absl::StatusOr<NamedView> ParseNamedView(absl::string_view name);
absl::string_view NamedViewName(NamedView view);

// What a zoom of 1 frames.
enum class CameraFit {
  // The visible part: DVR, the bricks inside the crop box that are not transparent under
  // the transfer function (or the voxel classification) in any frame; MIP, MinIP and
  // average, the crop box. Its centre is the pivot and its bounding sphere fills the
  // smaller image side, so the object keeps its place and size while the camera turns.
  kVisible,
  // The visible part's projection for this view direction, with a 5 % margin, fills the
  // image (orthographic; perspective frames as kVisible): the tightest still, but the scale
  // changes with the direction.
  kTight,
  // The crop box (the whole volume without one): its bounding sphere fills the image
  // height, as before the fit existed (for reproducing earlier frames).
  kBox,
};
// "visible", "tight", "box".
absl::StatusOr<CameraFit> ParseCameraFit(absl::string_view name);
absl::string_view CameraFitName(CameraFit fit);

// A box in continuous voxel-index space (voxel centres at integers): [lo, hi] per axis.
struct IndexBox {
  std::array<double, 3> lo = {0, 0, 0}, hi = {0, 0, 0};
  bool operator==(const IndexBox&) const = default;
};

// An orbit camera around the centre of what it frames (`fit`). Azimuth and elevation add to
// `view` (0 and 0: `view` itself). Azimuth turns the direction of view about the view's up
// axis (superior for the anterior, posterior, left and right views; anterior for the
// superior and inferior views), positive towards the image's right: azimuth 90 from
// anterior is the right view, as it always was. Elevation moves the eye towards the image's
// top: for the side views, positive looks from above.
struct Camera {
  NamedView view = NamedView::kAnterior;
  double azimuth_deg = 0;    // about the view's up axis
  double elevation_deg = 0;  // positive: the eye towards the image's top
  double zoom = 1;           // 1: what `fit` says fills the image
  bool perspective = false;
  double fov_deg = 30;       // vertical field of view, perspective only
  CameraFit fit = CameraFit::kVisible;
  // Worked out by the renderer, not by the caller (no proto field): the visible part that
  // kVisible and kTight frame, in voxel-index space. PlanRender sets it from the brick
  // ranges when unset; the KeyImage renderer sets it so its KeyImages and its regular
  // fallback frame alike. Unset at MakeView: the crop box.
  std::optional<IndexBox> visible;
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
  // The opacity correction's exponent (1 - (1 - a)^opacity_step per sample): the distance
  // between samples in the units the transfer function's opacity is given in, which are
  // smallest spacings of the study the TF was made for. Unset: `step`. A coarse level drawn
  // in place of its study (spacing x4) sets 4 x step, so its opacity per millimetre is the
  // full frame's.
  std::optional<double> opacity_step;
  double OpacityStep() const { return opacity_step.value_or(step); }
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
  // Where a ray-cast frame's time went (wall time; `ms` is their sum and the rest): the
  // plan (view, transfer-function table, brick ranges and which bricks are needed), the
  // bricks (fetched and decoded through the source, or found cached), the casting. MIP and
  // MinIP on the CPU decode a brick when a ray first reads it: there it is in cast_ms.
  double plan_ms = 0, bricks_ms = 0, cast_ms = 0;
};

// Where an image lies in the patient's frame (DICOM LPS): what its edge letters and a scale
// bar are made from. Set by every backend from the view it cast the image with (which, for
// CameraFit::kVisible and kTight, is known only once the brick ranges are).
struct ImagePlacement {
  std::array<double, 3> right = {0, 0, 0};  // unit: the patient direction of +column
  std::array<double, 3> up = {0, 0, 0};     // unit: of -row (the image's top)
  // Millimetres one pixel spans at the focal plane: anywhere for an orthographic view, at the
  // pivot (the centre of what the camera frames) for a perspective one. 0: unknown.
  double mm_per_pixel = 0;
};

// Premultiplied RGBA in 0..1, row-major from the top-left, composited over black. The
// encoders (image_io.h) turn it into straight alpha or composite it over a background.
struct RenderImage {
  int width = 0;
  int height = 0;
  std::vector<float> rgba;   // 4 per pixel
  std::vector<float> depth;  // 1 per pixel when asked for
  RenderStats stats;
  ImagePlacement placement;

  // 8-bit RGBA (colour premultiplied, i.e. over black; alpha = coverage), each value
  // rounded to the nearest level, NaN and infinities as 0; one pass. For files with alpha
  // use ToStraightRgba8 (image_io.h): PNG and WebP store straight alpha.
  std::vector<uint8_t> ToRgba8() const;
};

}  // namespace voxcast

#endif  // VOXCAST_SERVER_RENDER_RENDER_TYPES_H_
