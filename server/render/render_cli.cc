#include "server/render/render_cli.h"

#include <cmath>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "common/base/status_macros.h"
#include "server/render/cpu_raycaster.h"
#include "server/render/gl_backend_loader.h"

namespace voxcast {

const std::set<std::string>& RenderValuedOptions() {
  static const auto* s = new std::set<std::string>{"mode", "out", "size", "view", "azimuth", "elevation", "zoom",
                                                   "fit", "fov", "tf", "backend", "frame", "crop", "window",
                                                   "level", "window-preset", "step", "ert", "threads"};
  return *s;
}

const std::set<std::string>& RenderFlagOptions() {
  static const auto* s = new std::set<std::string>{"perspective",      "no-shading",       "no-skip",
                                                   "depth",            "no-keyimage",      "no-jitter",
                                                   "no-lossy-label",   "burn-orientation", "burn-scale",
                                                   "burn-source"};
  return *s;
}

absl::StatusOr<std::unique_ptr<RenderBackend>> MakeRenderBackend(const std::string& name, std::string* why) {
  if (name == "cpu") return std::unique_ptr<RenderBackend>(new CpuRayCaster());
  if (name == "egl" || name == "osmesa") return LoadGlBackend(name);
  if (!name.empty() && name != "auto") {
    return absl::InvalidArgumentError(absl::StrCat("--backend '", name, "': use cpu, egl or osmesa"));
  }
  // By speed, not by order: a GL device is preferred, but a software rasterizer (what EGL and
  // OSMesa give without a GPU) is slower here than the CPU ray caster, which skips what the
  // scene does not need brick by brick (median 225 vs 98 ms, llvmpipe vs CPU, 512^2 DVR of
  // the chest CT on 2 cores: `bench render --backends cpu,egl --sizes 512 --modes dvr`), so
  // it is used only when named.
  for (const char* gl : {"egl", "osmesa"}) {
    auto b = LoadGlBackend(gl);
    if (b.ok() && !IsSoftwareRasterizer((*b)->renderer())) return b;
    if (why) {
      absl::StrAppend(why, why->empty() ? "" : "; ", gl, ": ",
                      b.ok() ? absl::StrCat((*b)->renderer(), " is a software rasterizer, slower than the CPU ray caster")
                             : std::string(b.status().message()));
    }
  }
  return std::unique_ptr<RenderBackend>(new CpuRayCaster());
}

}  // namespace voxcast
