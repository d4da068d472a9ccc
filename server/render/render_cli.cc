#include "server/render/render_cli.h"

#include <cmath>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "common/base/status_macros.h"
#include "server/render/cpu_raycaster.h"
#include "server/render/gl_backend_loader.h"

namespace voxcast {
namespace {

absl::Status Number(const CliArgs& args, const std::string& name, double& out) {
  if (!args.options.count(name)) return absl::OkStatus();
  double v;
  if (!absl::SimpleAtod(args.Get(name), &v) || !std::isfinite(v)) {
    return absl::InvalidArgumentError(absl::StrCat("--", name, " '", args.Get(name), "' is not a number"));
  }
  out = v;
  return absl::OkStatus();
}

}  // namespace

const std::set<std::string>& RenderValuedOptions() {
  static const auto* s = new std::set<std::string>{"mode", "out", "size", "azimuth", "elevation", "zoom", "fov",
                                                   "tf", "backend", "frame", "crop", "window", "level", "step",
                                                   "ert", "threads"};
  return *s;
}

const std::set<std::string>& RenderFlagOptions() {
  static const auto* s = new std::set<std::string>{"perspective", "no-shading", "no-skip", "depth",
                                                   "no-keyimage"};
  return *s;
}

absl::StatusOr<RenderRequest> RenderRequestFromArgs(const CliArgs& args, const Study& study) {
  return RenderRequestFromArgs(args, study.dims().t, study.modality);
}

absl::StatusOr<RenderRequest> RenderRequestFromArgs(const CliArgs& args, int64_t frames, const std::string& modality) {
  RenderRequest r;
  VOXCAST_ASSIGN_OR_RETURN(r.mode, ParseRenderMode(args.Get("mode", "dvr")));
  if (args.options.count("size")) {
    std::vector<std::string> wh = absl::StrSplit(args.Get("size"), 'x');
    if (wh.size() != 2 || !absl::SimpleAtoi(wh[0], &r.width) || !absl::SimpleAtoi(wh[1], &r.height)) {
      return absl::InvalidArgumentError(absl::StrCat("--size '", args.Get("size"), "': use WxH, e.g. 512x512"));
    }
  }
  VOXCAST_RETURN_IF_ERROR(Number(args, "azimuth", r.camera.azimuth_deg));
  VOXCAST_RETURN_IF_ERROR(Number(args, "elevation", r.camera.elevation_deg));
  VOXCAST_RETURN_IF_ERROR(Number(args, "zoom", r.camera.zoom));
  VOXCAST_RETURN_IF_ERROR(Number(args, "fov", r.camera.fov_deg));
  VOXCAST_RETURN_IF_ERROR(Number(args, "step", r.step));
  VOXCAST_RETURN_IF_ERROR(Number(args, "ert", r.early_termination));
  // Checked here as well as where the view is made, so the CLI and the service refuse a
  // request before any work (a huge image would be allocated before MakeView runs).
  if (r.width < 1 || r.height < 1 || r.width > kMaxImageEdge || r.height > kMaxImageEdge) {
    return absl::InvalidArgumentError(absl::StrCat("--size ", r.width, "x", r.height, ": each side 1..", kMaxImageEdge));
  }
  if (!(r.camera.zoom > 0)) return absl::InvalidArgumentError(absl::StrCat("--zoom ", r.camera.zoom, " must be positive"));
  if (!(r.camera.zoom >= kMinZoom && r.camera.zoom <= kMaxZoom)) {
    return absl::InvalidArgumentError(absl::StrCat("--zoom ", r.camera.zoom, " outside ", kMinZoom, "..", kMaxZoom));
  }
  for (auto [flag, v] : {std::pair<const char*, double>{"azimuth", r.camera.azimuth_deg}, {"elevation", r.camera.elevation_deg}}) {
    if (!(std::abs(v) <= kMaxCameraAngleDeg)) {
      return absl::InvalidArgumentError(absl::StrCat("--", flag, " ", v, " outside -", kMaxCameraAngleDeg, "..",
                                                     kMaxCameraAngleDeg, " degrees"));
    }
  }
  if (!(r.step >= kMinRenderStep && r.step <= kMaxRenderStep)) {
    return absl::InvalidArgumentError(
        absl::StrCat("--step ", r.step, " outside ", kMinRenderStep, "..", kMaxRenderStep, " (smallest spacings)"));
  }
  if (!(r.early_termination > 0) || r.early_termination > 1) {
    return absl::InvalidArgumentError(absl::StrCat("--ert ", r.early_termination, " outside (0, 1]"));
  }
  if (!(r.camera.fov_deg > 0) || r.camera.fov_deg >= 180) {
    return absl::InvalidArgumentError(absl::StrCat("--fov ", r.camera.fov_deg, " outside (0, 180)"));
  }
  r.camera.perspective = args.Has("perspective");
  r.shading = !args.Has("no-shading");
  r.skip_bricks = !args.Has("no-skip");
  r.want_depth = args.Has("depth");
  if (args.options.count("frame")) {
    if (!absl::SimpleAtoi(args.Get("frame"), &r.frame)) {
      return absl::InvalidArgumentError(absl::StrCat("--frame '", args.Get("frame"), "' is not an integer"));
    }
    if (r.frame < 0 || r.frame >= frames) {
      return absl::OutOfRangeError(absl::StrCat("--frame ", r.frame, " outside 0..", frames - 1));
    }
  }
  if (args.options.count("crop")) {
    std::vector<std::string> c = absl::StrSplit(args.Get("crop"), ',');
    CropBox box;
    if (c.size() != 6) return absl::InvalidArgumentError("--crop takes x0,y0,z0,x1,y1,z1 (voxel indices, inclusive)");
    for (int i = 0; i < 6; ++i) {
      int64_t v;
      if (!absl::SimpleAtoi(c[i], &v)) return absl::InvalidArgumentError(absl::StrCat("--crop entry '", c[i], "'"));
      (i < 3 ? box.lo[i] : box.hi[i - 3]) = v;
    }
    for (int a = 0; a < 3; ++a) {
      if (box.lo[a] > box.hi[a]) {
        return absl::InvalidArgumentError(absl::StrCat("--crop: corner ", box.lo[a], " above ", box.hi[a], " on axis ", a));
      }
    }
    r.crop = box;
  }
  double window = 0, level = 0;
  VOXCAST_RETURN_IF_ERROR(Number(args, "window", window));
  VOXCAST_RETURN_IF_ERROR(Number(args, "level", level));
  if (args.options.count("window") != args.options.count("level")) {
    return absl::InvalidArgumentError("--window and --level go together");
  }
  if (args.options.count("window")) {
    if (!(window > 0)) return absl::InvalidArgumentError("--window must be positive");
    r.window = window;
    r.level = level;
  }
  const std::string tf = args.Get("tf", modality == "CT" ? "ct-bone" : "mr-default");
  VOXCAST_ASSIGN_OR_RETURN(r.tf, TransferFunction::Load(tf));
  return r;
}

absl::StatusOr<std::unique_ptr<RenderBackend>> MakeRenderBackend(const std::string& name, std::string* why) {
  if (name == "cpu") return std::unique_ptr<RenderBackend>(new CpuRayCaster());
  if (name == "egl" || name == "osmesa") return LoadGlBackend(name);
  if (!name.empty() && name != "auto") {
    return absl::InvalidArgumentError(absl::StrCat("--backend '", name, "': use cpu, egl or osmesa"));
  }
  for (const char* gl : {"egl", "osmesa"}) {
    auto b = LoadGlBackend(gl);
    if (b.ok()) return b;
    if (why) absl::StrAppend(why, why->empty() ? "" : "; ", gl, ": ", b.status().message());
  }
  return std::unique_ptr<RenderBackend>(new CpuRayCaster());
}

}  // namespace voxcast
