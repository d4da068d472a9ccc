// The geometry every backend shares: where each pixel's ray starts and goes, in the
// volume's continuous voxel-index space (voxel centres at integers), and how far apart
// samples lie. Backends that sample the same rays at the same distances agree to within
// interpolation precision; that is what the accuracy tests check.
#ifndef VOXCAST_SERVER_RENDER_VIEW_H_
#define VOXCAST_SERVER_RENDER_VIEW_H_

#include <array>

#include "absl/status/statusor.h"
#include "common/volume/study.h"
#include "server/render/ray_box.h"  // IntersectBox: every backend's ray/box rule
#include "server/render/render_types.h"

namespace voxcast {

using Vec3d = std::array<double, 3>;

struct ViewSetup {
  // Patient (world, mm) frame of the camera.
  Vec3d eye, forward, right, up;
  double half_width = 1, half_height = 1;  // orthographic: of the image plane, mm
  double tan_half_fov = 0;                 // perspective: tan(fov / 2); 0 for orthographic
  bool perspective = false;
  double pivot_distance = 0;               // from the eye to the pivot along `forward`, mm
  // World (mm) -> voxel index: index = inv_axes * (p - origin).
  std::array<double, 9> inv_axes;
  // Index -> world for gradients: world gradient = inv_axes^T * index gradient.
  Vec3d origin;
  double step_mm = 0.5;  // sample spacing along a ray
  double reference_mm = 1;  // opacity is given per this distance (the smallest spacing)
  // Crop box in voxel index space: from the lower face of the first voxel to the upper face
  // of the last (centre -/+ 0.5).
  std::array<double, 3> box_lo, box_hi;

  // The ray of pixel (px, py): start and direction in index space, the direction scaled so
  // that a parameter step of 1 is 1 mm in the world.
  // `dir_world` (optional) receives the unit direction in the world frame.
  void Ray(int px, int py, int width, int height, Vec3d& origin_index, Vec3d& dir_index,
           Vec3d* dir_world = nullptr) const;
};

// What a view needs of a study: its grid and where it lies (no voxels), so a renderer that
// reads a codec's blocks directly need not hold a frame.
struct VolumeGeometry {
  Dims dims;
  std::array<double, 3> spacing = {1, 1, 1};
  std::array<double, 9> direction = {1, 0, 0, 0, 1, 0, 0, 0, 1};
  std::array<double, 3> origin = {0, 0, 0};
};
VolumeGeometry GeometryOf(const Study& study);

// CameraFit::kTight: the projection's extent times this fills the image.
inline constexpr double kTightMargin = 1.05;

// The camera of `request` (render_types.h: Camera): its pivot is the centre of what
// `camera.fit` frames (`camera.visible` inside the crop box, else the crop box), oriented by
// `camera.view` turned by azimuth and elevation. Orthographic: the image plane lies beyond
// the crop box's bounding sphere, half_height by the fit; perspective: the eye at the
// distance where the fitted sphere fills the narrower field of view (kBox: the vertical).
// InvalidArgument for a crop box outside the volume or a degenerate camera.
absl::StatusOr<ViewSetup> MakeView(const VolumeGeometry& geometry, const RenderRequest& request);
absl::StatusOr<ViewSetup> MakeView(const Study& study, const RenderRequest& request);

// Where a `width` x `height` image cast with `view` lies (RenderImage::placement): its right
// and up, and the pixel size at the focal plane (orthographic: 2 half_width / width;
// perspective: 2 d tan(fov / 2) / height at the pivot's distance d, square pixels).
ImagePlacement PlacementOf(const ViewSetup& view, int width, int height);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_RENDER_VIEW_H_
