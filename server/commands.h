// voxcast-server's commands: each one's options, positional arguments and usage (the
// parser is common/base/cli.h).
#ifndef VOXCAST_SERVER_COMMANDS_H_
#define VOXCAST_SERVER_COMMANDS_H_

#include "common/base/cli.h"

namespace voxcast {

const CommandLine& ServerCommandLine();

}  // namespace voxcast

#endif  // VOXCAST_SERVER_COMMANDS_H_
