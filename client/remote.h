// The thin client's remote commands (`voxcast --server ADDR <command> ...`).
#ifndef VOXCAST_CLIENT_REMOTE_H_
#define VOXCAST_CLIENT_REMOTE_H_

#include <string>
#include <vector>

namespace voxcast {

// Runs `raw` (the command and its arguments, without --server) against `server`. Returns
// the exit status, or -1 when raw[0] is not a remote command.
int RunRemote(const std::string& server, const std::vector<std::string>& raw);

}  // namespace voxcast

#endif  // VOXCAST_CLIENT_REMOTE_H_
