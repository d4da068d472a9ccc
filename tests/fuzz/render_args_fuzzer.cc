// Fuzz target for render request validation: the flags of `voxcast-server render`, which
// the service's RenderParams are turned into and checked by (one validator for the CLI and
// the RPCs). The input is the argument list, one argument per line. Whatever validates must
// describe a request a renderer can take: sizes, step, zoom, window, crop and frame inside
// their limits, a transfer function that evaluates.
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <string>
#include <vector>

#include "absl/strings/str_split.h"
#include "common/base/cli.h"
#include "server/api/render_flags.h"
#include "server/render/render_cli.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size > 4096) return 0;
  const std::string text(reinterpret_cast<const char*>(data), size);
  std::vector<std::string> argv = absl::StrSplit(text, '\n');
  // The render flags as the strict parser of both binaries takes them (common/base/cli.h).
  static const voxcast::CommandSpec* spec = [] {
    auto* c = new voxcast::CommandSpec("render", "");
    c->Text(voxcast::RenderValuedOptions()).Switches(voxcast::RenderFlagOptions());
    return c;
  }();
  auto args = spec->Parse(argv);
  if (!args.ok()) {
    if (args.status().message().empty()) std::abort();
    return 0;
  }
  constexpr int64_t kFrames = 4;
  auto r = voxcast::RenderRequestFromArgs(*args, kFrames, "CT");
  if (!r.ok()) {
    if (r.status().message().empty()) std::abort();  // every refusal says why
    return 0;
  }
  if (r->width <= 0 || r->height <= 0 || r->width > 16384 || r->height > 16384) std::abort();
  if (r->frame < 0 || r->frame >= kFrames) std::abort();
  if (!(r->step > 0) || !std::isfinite(r->step)) std::abort();
  if (!(r->camera.zoom > 0) || !std::isfinite(r->camera.zoom)) std::abort();
  if (!std::isfinite(r->camera.azimuth_deg) || !std::isfinite(r->camera.elevation_deg)) std::abort();
  if (r->window && !(*r->window > 0)) std::abort();
  if (r->crop) {
    for (int a = 0; a < 3; ++a)
      if (r->crop->lo[a] > r->crop->hi[a]) std::abort();
  }
  const voxcast::Rgba c = r->tf.Evaluate(0);
  if (!(c.a >= 0 && c.a <= 1)) std::abort();
  return 0;
}
