// `voxcast-server bench service`: the service as its clients meet it. Starts a real server
// (this binary's `serve`, a child process on 127.0.0.1 over a fresh store), ingests and
// encodes the input, then runs render sessions that turn the view 3 degrees per control and
// send the next control as soon as a frame comes back, for --seconds each, with 1, 4, 8 and
// 16 sessions at once (--sessions). One JSON line per run: kind "service", sessions, codec,
// fps (all sessions), p50_ms / p99_ms (control to frame), bytes_per_frame, errors,
// server_rss_mb (the server's peak during the run), cache_mb (decoded bricks plus what is
// counted beside them) and cache_budget_mb, the slowest and fastest session's fps and their
// ratio, and the aggregate over the one-session run's fps. The first run's first_frame_ms is
// the first frame of a fresh server (a cold cache).
#ifndef VOXCAST_SERVER_BENCH_SERVICE_BENCH_H_
#define VOXCAST_SERVER_BENCH_SERVICE_BENCH_H_

#include "common/base/cli_args.h"

namespace voxcast {

// Options: --input PATH (default: the chest CT), --codec esw|keyblock|original (esw),
// --sessions 1,4,8,16, --seconds 10, --size WxH (512x512), --cache-mb MB (1024),
// --backend cpu|egl|osmesa (the server's default when absent), --still (controls that do not
// say the view is moving: full frames instead of coarse ones).
int RunServiceBench(const CliArgs& args);

// The flags it takes beyond the render flags.
const std::set<std::string>& ServiceBenchValuedOptions();

}  // namespace voxcast

#endif  // VOXCAST_SERVER_BENCH_SERVICE_BENCH_H_
