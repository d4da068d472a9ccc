#include "server/render/render_backend.h"

#include <algorithm>
#include <cmath>

#include "absl/strings/str_cat.h"
#include "server/render/view.h"

namespace voxcast {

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
  std::vector<uint8_t> out(rgba.size());
  for (size_t i = 0; i < rgba.size(); ++i) {
    const float v = rgba[i];
    out[i] = static_cast<uint8_t>(std::lround(std::clamp(std::isfinite(v) ? v : 0.0f, 0.0f, 1.0f) * 255.0f));
  }
  return out;
}

TransferLut BakeForRendering(const RenderRequest& request, const Study& study, std::pair<double, double> range) {
  // Opacity is given per smallest-spacing step; samples lie `step` of those apart.
  return TransferLut(request.tf, range.first, range.second, study.rescale_slope, study.rescale_intercept, 4096,
                     request.step);
}

std::vector<uint8_t> NeededBricks(const RenderRequest& r, const Study& study, const BrickLayout& layout,
                                  const std::vector<BrickRange>& ranges, const TransferLut& lut) {
  std::vector<uint8_t> needed(layout.count(), 1);
  if (!r.skip_bricks) return needed;
  const Dims& d = study.dims();
  const int64_t n[3] = {d.x, d.y, d.z};
  for (int64_t bz = 0; bz < layout.bricks[2]; ++bz)
    for (int64_t by = 0; by < layout.bricks[1]; ++by)
      for (int64_t bx = 0; bx < layout.bricks[0]; ++bx) {
        const int64_t b[3] = {bx, by, bz};
        const int64_t i = layout.Index(bx, by, bz);
        bool inside = true;
        if (r.crop) {
          for (int a = 0; a < 3; ++a) {
            // Samples in the brick lie in [b*B, (b+1)*B) (the first brick from -0.5, the
            // last to n - 0.5); the crop box spans [lo - 0.5, hi + 0.5].
            const double lo = b[a] == 0 ? -0.5 : static_cast<double>(b[a] * kBrickSize);
            const double hi = std::min<double>((b[a] + 1) * kBrickSize, n[a] - 0.5);
            if (hi < r.crop->lo[a] - 0.5 || lo > r.crop->hi[a] + 0.5) inside = false;
          }
        }
        if (!inside) {
          needed[i] = 0;
          continue;
        }
        if (r.mode == RenderMode::kDvr && lut.MaxOpacity(ranges[i].min, ranges[i].max) <= 0.0f) needed[i] = 0;
      }
  return needed;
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
  auto ranges = source.Ranges(req.frame);
  if (!ranges.ok()) return ranges.status();
  const std::pair<double, double> range = source.StudyRange();
  TransferLut lut = BakeForRendering(req, study, range);
  std::vector<uint8_t> needed = NeededBricks(req, study, layout, *ranges, lut);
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
