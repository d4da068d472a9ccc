// Command-line flags of the KeyBlock encoder (`voxcast-server encode --codec keyblock`),
// shared by `encode` and encode jobs.
#ifndef VOXCAST_SERVER_CODEC_KEYBLOCK_CLI_H_
#define VOXCAST_SERVER_CODEC_KEYBLOCK_CLI_H_

#include <set>
#include <string>

#include "absl/status/statusor.h"
#include "common/base/cli_args.h"
#include "common/codec/keyblock/encoder.h"

namespace voxcast {

const std::set<std::string>& KeyBlockValuedOptions();  // --block --dthres --branching --gof --max-keyblocks

// Options from the flags (unset ones keep keyblock::KeyBlockOptions' defaults);
// InvalidArgument naming the flag for anything malformed.
absl::StatusOr<keyblock::KeyBlockOptions> ParseKeyBlockOptions(const CliArgs& args);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_CODEC_KEYBLOCK_CLI_H_
