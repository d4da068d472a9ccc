// Command-line flags of the ESW encoder (docs/design.md: `voxcast-server encode --codec esw`),
// shared by `encode` and `bench codec`.
#ifndef VOXCAST_SERVER_CODEC_ESW_CLI_H_
#define VOXCAST_SERVER_CODEC_ESW_CLI_H_

#include <set>
#include <string>

#include "absl/status/statusor.h"
#include "common/base/cli_args.h"
#include "common/codec/esw/encoder.h"

namespace voxcast {

const std::set<std::string>& EswValuedOptions();  // --codebook-bits --theta1 ... --max-error
const std::set<std::string>& EswFlagOptions();    // --compact --no-motion

// Options from the flags; unset flags keep the defaults of esw::EswOptions (the thesis's
// best settings and the default error bound, --max-error auto). `frames` > 1 turns motion compensation on unless --no-motion or --gop 1.
absl::StatusOr<esw::EswOptions> ParseEswOptions(const CliArgs& args);

// The options as JSON (the `params` of bench lines and the encode summary).
std::string EswOptionsJson(const esw::EswOptions& o);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_CODEC_ESW_CLI_H_
