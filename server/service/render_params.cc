#include "server/service/render_params.h"

#include <algorithm>
#include <cctype>

#include "absl/strings/str_cat.h"
#include "common/base/cli_args.h"
#include "common/base/status_macros.h"
#include "common/tf/transfer_function.h"
#include "server/render/render_cli.h"

namespace voxcast {

// The render flags of `voxcast-server render`, so one-shot renders, sessions and the CLI
// validate a request with the same code (RenderRequestFromArgs); the transfer function is a
// preset name or an inline JSON document, never a server path.
absl::StatusOr<RenderRequest> RenderRequestFromParams(const v1::RenderParams& p, int64_t frames, const std::string& modality,
                                                      bool coarse) {
  CliArgs args;
  const char* mode = "dvr";
  switch (p.mode()) {
    case v1::RENDER_MIP: mode = "mip"; break;
    case v1::RENDER_MINIP: mode = "minip"; break;
    case v1::RENDER_AVERAGE: mode = "avg"; break;
    default: break;
  }
  args.options["mode"] = mode;
  int w = p.width() > 0 ? p.width() : 512, h = p.height() > 0 ? p.height() : 512;
  if (w > 8192 || h > 8192) return absl::InvalidArgumentError(absl::StrCat("size ", w, "x", h, " above 8192x8192"));
  if (coarse) w = std::max(1, w / 2), h = std::max(1, h / 2);
  args.options["size"] = absl::StrCat(w, "x", h);
  args.options["azimuth"] = absl::StrCat(p.azimuth_deg());
  args.options["elevation"] = absl::StrCat(p.elevation_deg());
  if (p.zoom() != 0) args.options["zoom"] = absl::StrCat(p.zoom());
  if (p.fov_deg() != 0) args.options["fov"] = absl::StrCat(p.fov_deg());
  if (p.perspective()) args.switches.insert("perspective");
  if (p.no_shading()) args.switches.insert("no-shading");
  args.options["frame"] = absl::StrCat(p.frame());
  if (p.window() != 0 || p.level() != 0) {
    args.options["window"] = absl::StrCat(p.window());
    args.options["level"] = absl::StrCat(p.level());
  }
  if (p.step() != 0) args.options["step"] = absl::StrCat(p.step());
  if (p.crop_lo_size() || p.crop_hi_size()) {
    if (p.crop_lo_size() != 3 || p.crop_hi_size() != 3) return absl::InvalidArgumentError("crop needs 3 lo and 3 hi values");
    args.options["crop"] = absl::StrCat(p.crop_lo(0), ",", p.crop_lo(1), ",", p.crop_lo(2), ",", p.crop_hi(0), ",",
                                        p.crop_hi(1), ",", p.crop_hi(2));
  }
  VOXCAST_ASSIGN_OR_RETURN(RenderRequest r, RenderRequestFromArgs(args, frames, modality));
  if (!p.tf().empty()) {
    if (p.tf().front() == '{') {
      VOXCAST_ASSIGN_OR_RETURN(r.tf, TransferFunction::FromJson(p.tf()));
    } else if (p.tf().size() <= 64 &&
               std::all_of(p.tf().begin(), p.tf().end(), [](char c) { return std::isalnum(static_cast<unsigned char>(c)) || c == '-' || c == '_'; })) {
      VOXCAST_ASSIGN_OR_RETURN(r.tf, TransferFunction::Preset(p.tf()));
    } else {
      // Neither a preset's name nor a JSON document: say so without quoting it.
      return absl::InvalidArgumentError(absl::StrCat("tf: neither a preset name nor a JSON transfer function (",
                                                     p.tf().size(), " bytes)"));
    }
  }
  return r;
}

}  // namespace voxcast
