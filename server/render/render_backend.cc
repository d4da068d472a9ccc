#include "server/render/render_backend.h"

#include <algorithm>
#include <cfloat>
#include <cmath>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "server/render/view.h"

namespace voxcast {

bool IsSoftwareRasterizer(absl::string_view renderer) {
  const std::string r = absl::AsciiStrToLower(renderer);
  for (const char* soft : {"llvmpipe", "softpipe", "swrast", "software rasterizer", "swiftshader"}) {
    if (absl::StrContains(r, soft)) return true;
  }
  return false;
}

absl::StatusOr<RenderMode> ParseRenderMode(absl::string_view name) {
  if (name == "dvr") return RenderMode::kDvr;
  if (name == "mip") return RenderMode::kMip;
  if (name == "minip") return RenderMode::kMinIp;
  if (name == "avg" || name == "average") return RenderMode::kAverage;
  return absl::InvalidArgumentError(absl::StrCat("render mode '", name, "': use dvr, mip, minip or avg"));
}

absl::string_view RenderModeName(RenderMode mode) {
  switch (mode) {
    case RenderMode::kDvr: return "dvr";
    case RenderMode::kMip: return "mip";
    case RenderMode::kMinIp: return "minip";
    case RenderMode::kAverage: return "avg";
  }
  return "?";
}

std::vector<uint8_t> RenderImage::ToRgba8() const {
  // One pass without a libm call per value: with std::lround and std::isfinite a 512^2 frame
  // took 2.8 ms, twice the JPEG encode after it; this takes 0.5 ms (bench frame-codec). A
  // comparison with NaN is false, so NaN falls to 0; +infinity fails the FLT_MAX test and
  // falls to 0 too, as before.
  std::vector<uint8_t> out(rgba.size());
  const float* in = rgba.data();
  uint8_t* o = out.data();
  for (size_t i = 0, n = rgba.size(); i < n; ++i) {
    const float v = in[i];
    const float u = v > 0.0f ? (v < 1.0f ? v : (v <= FLT_MAX ? 1.0f : 0.0f)) : 0.0f;
    o[i] = static_cast<uint8_t>(u * 255.0f + 0.5f);
  }
  return out;
}

absl::Status RenderBackend::DrawTrails(const std::vector<TrailQuad>& quads, RenderImage& image) {
  if (image.width < 1 || image.height < 1 ||
      image.rgba.size() != static_cast<size_t>(image.width) * image.height * 4) {
    return absl::InvalidArgumentError("trails: the image to draw over has no pixels or a wrong size");
  }
  DrawTrailsCpu(quads, image);
  return absl::OkStatus();
}

TransferLut BakeForRendering(const RenderRequest& request, const Study& study, std::pair<double, double> range) {
  // Opacity is given per smallest-spacing step; samples lie `step` of those apart.
  return TransferLut(request.tf, range.first, range.second, study.rescale_slope, study.rescale_intercept, 4096,
                     request.OpacityStep());
}

namespace {

// Whether brick b (per-axis indices) has samples inside the crop box. Samples in the brick
// lie in [b*B, (b+1)*B) (the first brick from -0.5, the last to n - 0.5); the crop box spans
// [lo - 0.5, hi + 0.5].
bool InsideCrop(const RenderRequest& r, const int64_t n[3], const int64_t b[3]) {
  if (!r.crop) return true;
  for (int a = 0; a < 3; ++a) {
    const double lo = b[a] == 0 ? -0.5 : static_cast<double>(b[a] * kBrickSize);
    const double hi = std::min<double>((b[a] + 1) * kBrickSize, n[a] - 0.5);
    if (hi < r.crop->lo[a] - 0.5 || lo > r.crop->hi[a] + 0.5) return false;
  }
  return true;
}

// OR-s into `visible` the bricks of one frame inside the crop box and, for DVR, not
// transparent under the transfer function or the classification.
void MarkVisible(const RenderRequest& r, const BrickLayout& layout, const std::vector<BrickRange>& ranges,
                 const TransferLut& lut, std::vector<uint8_t>& visible) {
  const Dims& d = layout.dims;
  const int64_t n[3] = {d.x, d.y, d.z};
  for (int64_t bz = 0; bz < layout.bricks[2]; ++bz)
    for (int64_t by = 0; by < layout.bricks[1]; ++by)
      for (int64_t bx = 0; bx < layout.bricks[0]; ++bx) {
        const int64_t b[3] = {bx, by, bz};
        const int64_t i = layout.Index(bx, by, bz);
        if (visible[i] || !InsideCrop(r, n, b)) continue;
        if (r.mode == RenderMode::kDvr) {
          if (r.classification ? !r.classification->brick_visible[i]
                               : lut.MaxOpacity(ranges[i].min, ranges[i].max) <= 0.0f) {
            continue;
          }
        }
        visible[i] = 1;
      }
}

}  // namespace

std::vector<uint8_t> NeededBricks(const RenderRequest& r, const Study& study, const BrickLayout& layout,
                                  const std::vector<BrickRange>& ranges, const TransferLut& lut) {
  std::vector<uint8_t> needed(layout.count(), r.skip_bricks ? 0 : 1);
  if (r.skip_bricks) MarkVisible(r, layout, ranges, lut, needed);
  return needed;
}

bool FitsVisibleBricks(const RenderRequest& r) {
  return r.mode == RenderMode::kDvr && r.camera.fit != CameraFit::kBox;
}

std::optional<IndexBox> BoxOfBricks(const BrickLayout& layout, const std::vector<uint8_t>& bricks) {
  const Dims& d = layout.dims;
  const int64_t n[3] = {d.x, d.y, d.z};
  int64_t lo[3] = {layout.bricks[0], layout.bricks[1], layout.bricks[2]}, hi[3] = {-1, -1, -1};
  for (int64_t bz = 0; bz < layout.bricks[2]; ++bz)
    for (int64_t by = 0; by < layout.bricks[1]; ++by)
      for (int64_t bx = 0; bx < layout.bricks[0]; ++bx) {
        if (!bricks[layout.Index(bx, by, bz)]) continue;
        const int64_t b[3] = {bx, by, bz};
        for (int a = 0; a < 3; ++a) lo[a] = std::min(lo[a], b[a]), hi[a] = std::max(hi[a], b[a]);
      }
  if (hi[0] < 0) return std::nullopt;
  IndexBox box;
  for (int a = 0; a < 3; ++a) {
    box.lo[a] = lo[a] == 0 ? -0.5 : static_cast<double>(lo[a] * kBrickSize);
    box.hi[a] = std::min<double>((hi[a] + 1) * kBrickSize, n[a] - 0.5);
  }
  return box;
}

std::optional<IndexBox> VisibleBoxOfFrames(const RenderRequest& r, const BrickLayout& layout,
                                           const std::vector<const std::vector<BrickRange>*>& frames,
                                           const TransferLut& lut) {
  if (!FitsVisibleBricks(r)) return std::nullopt;
  std::vector<uint8_t> visible(layout.count(), 0);
  for (const std::vector<BrickRange>* ranges : frames) {
    if (static_cast<int64_t>(ranges->size()) != layout.count()) continue;
    MarkVisible(r, layout, *ranges, lut, visible);
    if (r.classification) break;  // one classification for every frame
  }
  return BoxOfBricks(layout, visible);
}

absl::StatusOr<std::optional<IndexBox>> VisibleBox(const RenderRequest& r, BrickSource& source, const TransferLut& lut) {
  if (r.camera.visible) return r.camera.visible;
  if (!FitsVisibleBricks(r)) return std::nullopt;
  const BrickLayout& layout = source.layout();
  const int64_t frames = r.classification ? 1 : std::max<int64_t>(1, layout.dims.t);
  std::vector<std::vector<BrickRange>> ranges;
  ranges.reserve(frames);
  for (int64_t t = 0; t < frames; ++t) {
    VOXCAST_ASSIGN_OR_RETURN(std::vector<BrickRange> f, source.Ranges(t));
    ranges.push_back(std::move(f));
  }
  std::vector<const std::vector<BrickRange>*> pointers;
  for (const auto& f : ranges) pointers.push_back(&f);
  return VisibleBoxOfFrames(r, layout, pointers, lut);
}

namespace {

// Bricks no pixel's ray can reach: those whose projection lies wholly outside the image
// (zoomed-in views). Corners are those of the brick's sample footprint grown by one voxel;
// a perspective brick reaching behind the eye is kept. Rays only ever start at pixel
// centres, so a brick projecting more than a pixel beyond the image is never sampled.
void DropUnseenBricks(const ViewSetup& v, const RenderRequest& r, const BrickLayout& layout,
                      std::vector<uint8_t>& needed) {
  const auto& m = v.inv_axes;  // world -> index; invert once for index -> world
  const double det = m[0] * (m[4] * m[8] - m[5] * m[7]) - m[1] * (m[3] * m[8] - m[5] * m[6]) +
                     m[2] * (m[3] * m[7] - m[4] * m[6]);
  if (!(std::abs(det) > 0)) return;
  const std::array<double, 9> a = {(m[4] * m[8] - m[5] * m[7]) / det, (m[2] * m[7] - m[1] * m[8]) / det,
                                   (m[1] * m[5] - m[2] * m[4]) / det, (m[5] * m[6] - m[3] * m[8]) / det,
                                   (m[0] * m[8] - m[2] * m[6]) / det, (m[2] * m[3] - m[0] * m[5]) / det,
                                   (m[3] * m[7] - m[4] * m[6]) / det, (m[1] * m[6] - m[0] * m[7]) / det,
                                   (m[0] * m[4] - m[1] * m[3]) / det};
  const double w = r.width, h = r.height, aspect = w / h;
  const Dims& d = layout.dims;
  const int64_t n[3] = {d.x, d.y, d.z};
  for (int64_t bz = 0; bz < layout.bricks[2]; ++bz)
    for (int64_t by = 0; by < layout.bricks[1]; ++by)
      for (int64_t bx = 0; bx < layout.bricks[0]; ++bx) {
        const int64_t i = layout.Index(bx, by, bz);
        if (!needed[i]) continue;
        const int64_t b[3] = {bx, by, bz};
        double lo[3], hi[3];
        for (int k = 0; k < 3; ++k) {
          lo[k] = b[k] * kBrickSize - 1.5;
          hi[k] = std::min<double>((b[k] + 1) * kBrickSize, n[k]) + 0.5;
        }
        double u0 = 1e300, u1 = -1e300, v0 = 1e300, v1 = -1e300;
        bool behind = false;
        for (int c = 0; c < 8 && !behind; ++c) {
          const double p[3] = {c & 1 ? hi[0] : lo[0], c & 2 ? hi[1] : lo[1], c & 4 ? hi[2] : lo[2]};
          Vec3d q;
          for (int k = 0; k < 3; ++k) q[k] = a[3 * k] * p[0] + a[3 * k + 1] * p[1] + a[3 * k + 2] * p[2] + v.origin[k] - v.eye[k];
          const double x = q[0] * v.right[0] + q[1] * v.right[1] + q[2] * v.right[2];
          const double y = q[0] * v.up[0] + q[1] * v.up[1] + q[2] * v.up[2];
          double sx, sy;
          if (v.perspective) {
            const double z = q[0] * v.forward[0] + q[1] * v.forward[1] + q[2] * v.forward[2];
            if (!(z > 1e-6)) {
              behind = true;
              break;
            }
            sx = x / (z * v.tan_half_fov * aspect);
            sy = y / (z * v.tan_half_fov);
          } else {
            sx = x / v.half_width;
            sy = y / v.half_height;
          }
          const double px = (sx + 1) * w / 2 - 0.5, py = (1 - sy) * h / 2 - 0.5;
          u0 = std::min(u0, px), u1 = std::max(u1, px), v0 = std::min(v0, py), v1 = std::max(v1, py);
        }
        if (behind) continue;
        if (u1 < -1 || u0 > w || v1 < -1 || v0 > h) needed[i] = 0;
      }
}

}  // namespace

absl::StatusOr<std::shared_ptr<const VoxelClassification>> MakeVoxelClassification(
    Dims dims, std::vector<std::array<uint8_t, 4>> rgba) {
  dims.t = 1;
  if (dims.x <= 0 || dims.y <= 0 || dims.z <= 0 || static_cast<int64_t>(rgba.size()) != dims.VoxelsPerFrame()) {
    return absl::InvalidArgumentError(absl::StrCat("a voxel classification of ", rgba.size(), " voxels for a ", dims.x,
                                                   "x", dims.y, "x", dims.z, " grid"));
  }
  auto c = std::make_shared<VoxelClassification>();
  c->dims = dims;
  const BrickLayout layout(dims);
  c->brick_visible.assign(layout.count(), 0);
  c->cell_visible.assign(layout.count() * kCellsPerBrick3, 0);
  // A visible voxel at x lies in the footprint of the cell holding x and of the cell that
  // ends at x (samples up to one voxel beyond a cell read it).
  for (int64_t z = 0; z < dims.z; ++z)
    for (int64_t y = 0; y < dims.y; ++y)
      for (int64_t x = 0; x < dims.x; ++x) {
        if (rgba[(z * dims.y + y) * dims.x + x][3] == 0) continue;
        const int64_t p[3] = {x, y, z};
        int64_t cells[3][2];
        int count[3];
        for (int a = 0; a < 3; ++a) {
          count[a] = 0;
          cells[a][count[a]++] = p[a] / kCellSize;
          if (p[a] > 0 && p[a] % kCellSize == 0) cells[a][count[a]++] = p[a] / kCellSize - 1;
        }
        for (int i = 0; i < count[0]; ++i)
          for (int j = 0; j < count[1]; ++j)
            for (int k = 0; k < count[2]; ++k) {
              const int64_t cx = cells[0][i], cy = cells[1][j], cz = cells[2][k];
              const int64_t b = layout.Index(cx / kCellsPerBrick, cy / kCellsPerBrick, cz / kCellsPerBrick);
              c->brick_visible[b] = 1;
              c->cell_visible[b * kCellsPerBrick3 +
                              ((cz % kCellsPerBrick) * kCellsPerBrick + cy % kCellsPerBrick) * kCellsPerBrick +
                              cx % kCellsPerBrick] = 1;
            }
      }
  c->rgba = std::move(rgba);
  return std::shared_ptr<const VoxelClassification>(std::move(c));
}

absl::StatusOr<RenderPlan> PlanRender(const Study& study, BrickSource& source, const RenderRequest& req) {
  if (req.frame < 0 || req.frame >= study.dims().t) {
    return absl::OutOfRangeError(absl::StrCat("frame ", req.frame, " outside 0..", study.dims().t - 1));
  }
  if (!(req.early_termination > 0) || req.early_termination > 1) {
    return absl::InvalidArgumentError(absl::StrCat("early termination ", req.early_termination, " outside (0, 1]"));
  }
  auto view = MakeView(study, req);
  if (!view.ok()) return view.status();
  const BrickLayout& layout = source.layout();
  if (!(layout.dims == study.dims())) return absl::InvalidArgumentError("brick source does not match the study");
  if (req.classification) {
    const Dims& c = req.classification->dims;
    if (c.x != study.dims().x || c.y != study.dims().y || c.z != study.dims().z) {
      return absl::InvalidArgumentError("the voxel classification does not match the study's grid");
    }
    if (req.mode != RenderMode::kDvr) return absl::InvalidArgumentError("a voxel classification is for DVR only");
  }
  auto ranges = source.Ranges(req.frame);
  if (!ranges.ok()) return ranges.status();
  const std::pair<double, double> range = source.StudyRange();
  TransferLut lut = BakeForRendering(req, study, range);
  // The camera frames what is visible (Camera::fit): known only now, from the ranges.
  VOXCAST_ASSIGN_OR_RETURN(const std::optional<IndexBox> visible, VisibleBox(req, source, lut));
  if (visible && !req.camera.visible) {
    RenderRequest framed = req;
    framed.camera.visible = visible;
    view = MakeView(study, framed);
    if (!view.ok()) return view.status();
  }
  std::vector<uint8_t> needed = NeededBricks(req, study, layout, *ranges, lut);
  if (req.skip_bricks) DropUnseenBricks(*view, req, layout, needed);
  double wlo, whi;
  StoredWindow(req, study, range, wlo, whi);
  return RenderPlan{*std::move(view), range, wlo, whi, *std::move(ranges), std::move(lut), std::move(needed)};
}

void StoredWindow(const RenderRequest& r, const Study& study, std::pair<double, double> range, double& lo,
                  double& hi) {
  const auto [smin, smax] = range;
  lo = smin;
  hi = smax;
  if (r.window && r.level && study.rescale_slope != 0) {
    const double wlo = *r.level - *r.window / 2, whi = *r.level + *r.window / 2;
    lo = (wlo - study.rescale_intercept) / study.rescale_slope;
    hi = (whi - study.rescale_intercept) / study.rescale_slope;
    if (lo > hi) std::swap(lo, hi);
  }
}

}  // namespace voxcast
