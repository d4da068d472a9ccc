// `voxcast-server render` and `bench render`: the render flags' names, and the
// backend choice (cpu | egl | osmesa; default: a hardware GL device through EGL or OSMesa,
// else the CPU ray caster: a software rasterizer such as llvmpipe only when named).
#ifndef VOXCAST_SERVER_RENDER_RENDER_CLI_H_
#define VOXCAST_SERVER_RENDER_RENDER_CLI_H_

#include <memory>
#include <set>
#include <string>

#include "absl/status/statusor.h"
#include "common/base/cli_args.h"
#include "common/volume/study.h"
#include "server/render/render_backend.h"

namespace voxcast {

// Options `voxcast-server render` takes (with a value, and as flags).
const std::set<std::string>& RenderValuedOptions();
const std::set<std::string>& RenderFlagOptions();

// The flags themselves become a RenderCall in server/api/render_flags.h.

// `name`: "cpu", "egl", "osmesa", or "" / "auto" for the first that works. `why` collects
// the reasons the ones before it were passed over.
absl::StatusOr<std::unique_ptr<RenderBackend>> MakeRenderBackend(const std::string& name, std::string* why);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_RENDER_RENDER_CLI_H_
