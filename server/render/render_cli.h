// `voxcast-server render` and `bench render`: command-line flags to a RenderRequest, and the
// backend choice (cpu | egl | osmesa; default: EGL, then OSMesa, then CPU).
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

// Largest image side a request may ask for.
inline constexpr int kMaxImageEdge = 16384;

// InvalidArgument naming the flag for anything malformed.
absl::StatusOr<RenderRequest> RenderRequestFromArgs(const CliArgs& args, const Study& study);
// The same from a frame count and modality (what the flags' checks and defaults need).
absl::StatusOr<RenderRequest> RenderRequestFromArgs(const CliArgs& args, int64_t frames, const std::string& modality);

// `name`: "cpu", "egl", "osmesa", or "" / "auto" for the first that works. `why` collects
// the reasons the ones before it were passed over.
absl::StatusOr<std::unique_ptr<RenderBackend>> MakeRenderBackend(const std::string& name, std::string* why);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_RENDER_RENDER_CLI_H_
