// Particle trails of contrast flow (thesis §5.3): every filled stretch of a conical vessel
// segment is one quadrilateral aligned with the view (a cylindrical billboard: its long
// axis the segment's projection, its width the vessel's projected diameter at either end),
// semitransparent, its grey falling from the head of the flow to the tail as the contrast
// washes out. Composited over a MIP of the volume (hybrid rendering), on every backend: the
// CPU rasterizer here, and GL quads with premultiplied blending in the GL plugins.
#ifndef VOXCAST_SERVER_RENDER_TRAILS_H_
#define VOXCAST_SERVER_RENDER_TRAILS_H_

#include <array>
#include <vector>

#include "absl/status/status.h"
#include "server/render/render_types.h"
#include "server/render/view.h"

namespace voxcast {

// One filled stretch of a segment, in the volume's voxel-index coordinates (x, y, z), from
// its start `a` to the end of the fluid in it `b`, with the radius (mm) at each, and how
// many time steps ago the fluid first entered the segment (0 at the head).
struct TrailSegment {
  Vec3d a, b;
  double ra = 0, rb = 0;
  double age = 0;
  // The centreline points before `a` and after `b` (equal to `a` and `b` at a branch's
  // ends): each end of the quad lies across the mean of the two directions that meet
  // there, so consecutive quads share their corners and a branch's trail is one ribbon.
  Vec3d before, after;
  bool joined = false;  // before / after are set
};

struct TrailStyle {
  float head_grey = 1.0f;  // grey where the fluid arrived this step
  float tail_grey = 0.3f;  // grey once washed out
  double wash_steps = 8;   // steps over which grey falls from head to tail; 0: no fall-off
  float opacity = 0.85f;   // of every quad
  float min_width_px = 1;  // quads never thinner than this
};

// A convex quadrilateral in pixel coordinates (x right, y down, pixel (i, j) covering
// [i, i + 1) x [j, j + 1)), corners in order around it, with its premultiplied grey.
struct TrailQuad {
  std::array<float, 8> xy;
  float grey = 1, alpha = 1;
};

// The quads of `segments` under `view` at `width` x `height` (the image the MIP has), in
// drawing order: oldest first, and far before near among equals, so the head lies on top.
// `geometry` maps index coordinates to the patient frame. Segments behind a perspective
// eye are left out.
std::vector<TrailQuad> ProjectTrails(const VolumeGeometry& geometry, const ViewSetup& view, int width, int height,
                                     const std::vector<TrailSegment>& segments, const TrailStyle& style);

// Composites `quads` over `image` with the premultiplied over operator, each pixel whose
// centre lies inside a quad taking it (edges shared by two quads go to one of them). The
// CPU reference; the GL backends draw the same quads with the same rule.
void DrawTrailsCpu(const std::vector<TrailQuad>& quads, RenderImage& image);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_RENDER_TRAILS_H_
