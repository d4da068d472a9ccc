// `voxcast [--server ADDR] slice` and `measure`: a slice (MPR) of a stored study or of a
// local file, and values and lengths on it. With --server, the thin client fetches the
// compressed bricks the slab crosses and decodes them here (--on-server: the server renders
// the slice instead); without, it reads the file (any input format, or .esw / .kbk decoded
// region by region).
#ifndef VOXCAST_CLIENT_SLICE_H_
#define VOXCAST_CLIENT_SLICE_H_

#include <vector>

#include "common/base/cli.h"
#include "common/base/cli_args.h"

namespace voxcast {

std::vector<CommandSpec> SliceCommands();
// Runs `slice` or `measure`; -1 for another command.
int RunSliceCommand(const CliArgs& args);

}  // namespace voxcast

#endif  // VOXCAST_CLIENT_SLICE_H_
