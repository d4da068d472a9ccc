// The render flags of both command lines (`voxcast-server render` and `voxcast --server A
// render`) into the typed RenderCall (server/api/requests.h): the same names, the same
// defaults, the same checks (ValidateRenderCall) as the gRPC service applies.
#ifndef VOXCAST_SERVER_API_RENDER_FLAGS_H_
#define VOXCAST_SERVER_API_RENDER_FLAGS_H_

#include <cstdint>
#include <map>
#include <string>

#include "absl/status/statusor.h"
#include "common/base/cli_args.h"
#include "common/volume/study.h"
#include "server/api/requests.h"

namespace voxcast {

// --mode --size --view --azimuth --elevation --zoom --fit --perspective --fov --tf --backend
// --frame --crop --window --level --step --ert --no-shading --no-jitter --no-skip --depth --no-keyimage,
// what is burned in (--no-lossy-label --burn-orientation --burn-scale --burn-source),
// and the frame's encoding: --format jpeg|png|webp|exr (or the type of an image --out names;
// both must agree), --quality Q, --lossless, --background-colour #RRGGBB|transparent. Syntax
// only (a number that is not one, WxH, six crop entries, a view or fit by name, a colour);
// the bounds are ValidateRenderCall's.
absl::StatusOr<RenderCall> RenderCallFromFlags(const CliArgs& args);

// How `render --out FILE` encodes its image: the --quality, --lossless and --background-colour of
// RenderCallFromFlags, checked as ValidateRenderView checks them. Errors name the flag.
absl::StatusOr<ImageEncoding> ImageEncodingFromFlags(const CliArgs& args);

// A request's check with the offending field named as its flag ("--step 1e-09 outside ...").
absl::Status AsFlagError(const absl::Status& s);
// The same for any check whose message starts with a field's name: `flags` maps the field
// names to their flags (without the dashes).
absl::Status FieldAsFlag(const absl::Status& s, const std::map<std::string, std::string>& flags);

// RenderCallFromFlags, then ValidateRenderCall (a --tf may name a file): the view a local
// render takes. Errors name the flag (--step ...).
absl::StatusOr<RenderRequest> RenderRequestFromArgs(const CliArgs& args, const Study& study);
absl::StatusOr<RenderRequest> RenderRequestFromArgs(const CliArgs& args, int64_t frames, const std::string& modality);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_API_RENDER_FLAGS_H_
