#include "server/api/render_flags.h"

#include <cmath>
#include <optional>
#include <utility>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "common/mpr/window.h"
#include "common/base/status_macros.h"
#include "server/render/render_cli.h"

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

std::optional<FrameFormat> FormatOfPath(const std::string& path) {
  for (auto [ext, format] : {std::pair<const char*, FrameFormat>{".png", FrameFormat::kPng},
                             {".jpg", FrameFormat::kJpeg},
                             {".jpeg", FrameFormat::kJpeg},
                             {".webp", FrameFormat::kWebp},
                             {".exr", FrameFormat::kExr}}) {
    if (absl::EndsWithIgnoreCase(path, ext)) return format;
  }
  return std::nullopt;
}

// --format (or the image type --out names), --quality, --lossless, --background-colour (not
// --background: `flow` names its MIP's input so).
absl::Status FrameEncodingFromFlags(const CliArgs& args, RenderCall& c) {
  std::optional<FrameFormat> format;
  if (args.options.count("format")) {
    absl::StatusOr<FrameFormat> f = ParseFrameFormat(args.Get("format"));
    if (!f.ok()) return AsFlagError(f.status());
    format = *f;
  }
  // --out names the format by its type (commands whose --out is no image, tree.json say,
  // leave it to --format).
  const std::optional<FrameFormat> of_out = FormatOfPath(args.Get("out"));
  if (format && of_out && *format != *of_out) {
    return absl::InvalidArgumentError(
        absl::StrCat("--format ", args.Get("format"), " does not match --out ", args.Get("out")));
  }
  if (format || of_out) c.format = format ? *format : *of_out;
  if (args.options.count("quality") && !absl::SimpleAtoi(args.Get("quality"), &c.jpeg_quality)) {
    return absl::InvalidArgumentError(absl::StrCat("--quality '", args.Get("quality"), "' is not an integer"));
  }
  c.lossless = args.Has("lossless");
  if (args.options.count("background-colour")) {
    absl::StatusOr<FrameBackground> bg = ParseFrameBackground(args.Get("background-colour"));
    if (!bg.ok()) return AsFlagError(bg.status());
    c.background = *bg;
  }
  return absl::OkStatus();
}

}  // namespace

// ValidateRenderCall names a request's fields ("step 1e-09 outside ..."); on the command
// line they are flags.
absl::Status FieldAsFlag(const absl::Status& s, const std::map<std::string, std::string>& flags) {
  if (s.ok()) return s;
  const std::string message(s.message());
  const size_t end = message.find_first_of(" :");
  auto it = flags.find(message.substr(0, end));
  if (it == flags.end()) return s;
  return absl::Status(s.code(), absl::StrCat("--", it->second, end == std::string::npos ? "" : message.substr(end)));
}

absl::Status AsFlagError(const absl::Status& s) {
  static const auto* flags = [] {
    auto* m = new std::map<std::string, std::string>;
    for (const std::string& f : RenderValuedOptions()) (*m)[f] = f;
    (*m)["jpeg_quality"] = "quality";
    for (const char* f : {"format", "lossless"}) (*m)[f] = f;
    (*m)["background"] = "background-colour";
    return m;
  }();
  return FieldAsFlag(s, *flags);
}

absl::StatusOr<RenderCall> RenderCallFromFlags(const CliArgs& args) {
  RenderCall c;
  RenderRequest& r = c.view;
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
  r.camera.perspective = args.Has("perspective");
  if (args.options.count("view")) {
    const absl::StatusOr<NamedView> view = ParseNamedView(args.Get("view"));
    if (!view.ok()) return AsFlagError(view.status());
    r.camera.view = *view;
  }
  if (args.options.count("fit")) {
    const absl::StatusOr<CameraFit> fit = ParseCameraFit(args.Get("fit"));
    if (!fit.ok()) return AsFlagError(fit.status());
    r.camera.fit = *fit;
  }
  r.shading = !args.Has("no-shading");
  r.jitter = !args.Has("no-jitter");
  r.skip_bricks = !args.Has("no-skip");
  r.want_depth = args.Has("depth");
  c.keyimages = !args.Has("no-keyimage");
  c.burn_in.lossy_label = !args.Has("no-lossy-label");
  c.burn_in.orientation = args.Has("burn-orientation");
  c.burn_in.scale_bar = args.Has("burn-scale");
  c.burn_in.source_label = args.Has("burn-source");
  c.backend = args.Get("backend");
  c.tf = args.Get("tf");
  c.window_preset = args.Get("window-preset");
  if (args.options.count("frame") && !absl::SimpleAtoi(args.Get("frame"), &r.frame)) {
    return absl::InvalidArgumentError(absl::StrCat("--frame '", args.Get("frame"), "' is not an integer"));
  }
  if (args.options.count("crop")) {
    std::vector<std::string> v = absl::StrSplit(args.Get("crop"), ',');
    if (v.size() != 6) return absl::InvalidArgumentError("--crop takes x0,y0,z0,x1,y1,z1 (voxel indices, inclusive)");
    CropBox box;
    for (int i = 0; i < 6; ++i) {
      if (!absl::SimpleAtoi(v[i], &(i < 3 ? box.lo[i] : box.hi[i - 3]))) {
        return absl::InvalidArgumentError(absl::StrCat("--crop entry '", v[i], "'"));
      }
    }
    r.crop = box;
  }
  VOXCAST_RETURN_IF_ERROR(FrameEncodingFromFlags(args, c));
  if (args.options.count("window") != args.options.count("level")) {
    return absl::InvalidArgumentError("--window and --level go together");
  }
  if (args.options.count("window")) {
    double window = 0, level = 0;
    VOXCAST_RETURN_IF_ERROR(Number(args, "window", window));
    VOXCAST_RETURN_IF_ERROR(Number(args, "level", level));
    r.window = window;
    r.level = level;
  }
  return c;
}

absl::StatusOr<ImageEncoding> ImageEncodingFromFlags(const CliArgs& args) {
  VOXCAST_ASSIGN_OR_RETURN(RenderCall c, RenderCallFromFlags(args));
  VOXCAST_RETURN_IF_ERROR(AsFlagError(ValidateRenderView(c)));
  return ImageEncoding{.quality = c.jpeg_quality, .lossless = c.lossless, .background = c.background};
}

absl::StatusOr<RenderRequest> RenderRequestFromArgs(const CliArgs& args, const Study& study) {
  return RenderRequestFromArgs(args, study.dims().t, study.modality);
}

absl::StatusOr<RenderRequest> RenderRequestFromArgs(const CliArgs& args, int64_t frames, const std::string& modality) {
  VOXCAST_ASSIGN_OR_RETURN(RenderCall c, RenderCallFromFlags(args));
  VOXCAST_RETURN_IF_ERROR(AsFlagError(ValidateRenderCall(c, StudyFacts{frames, modality}, TfSources::kPresetJsonOrFile)));
  // A named window preset is a window/level here ("auto" is the engine's post-pass).
  if (!c.window_preset.empty() && c.window_preset != "auto" && !c.view.window) {
    VOXCAST_ASSIGN_OR_RETURN(const mpr::WindowPreset p, mpr::FindWindowPreset(c.window_preset, modality));
    c.view.window = p.width;
    c.view.level = p.centre;
  }
  return c.view;
}

}  // namespace voxcast
