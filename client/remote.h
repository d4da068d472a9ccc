// The thin client's remote commands (`voxcast --server ADDR <command> ...`).
#ifndef VOXCAST_CLIENT_REMOTE_H_
#define VOXCAST_CLIENT_REMOTE_H_

#include <string>
#include <vector>

#include "common/base/cli.h"

namespace voxcast {

// The remote commands' specs (each needs --server ADDR; --tls-ca and --token too).
std::vector<CommandSpec> RemoteCommands();

// Runs the parsed command (args.positional[0]) against the server args.Get("server").
// Returns the exit status, or -1 when it is not a remote command.
int RunRemote(const CliArgs& args);

}  // namespace voxcast

#endif  // VOXCAST_CLIENT_REMOTE_H_
