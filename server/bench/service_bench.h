// `voxcast-server bench service`: the service as its clients meet it. For each codec
// (--codecs original,esw,keyblock) it starts a real server (this binary's `serve`, a child
// process on 127.0.0.1 over a fresh store), ingests and encodes the input, and restarts the
// server so that what follows starts cold. Then:
//   - the cold first frame: one still control on the fresh process; first_frame_ms is the
//     first frame of any quality (a preview from the codec's coarse level when it sends
//     one), first_full_frame_ms the full frame, with the server's stage timings;
//   - rotations (--modes moving,still x --sessions 1,4,8, --seconds 10 each): every session
//     turns the view 3 degrees per control and sends the next control as soon as its frame
//     is back; fps, p50_ms / p99_ms (control to frame), bytes_per_frame, the mean of every
//     stage (stage_means), fairness, the server's peak RSS, what the cache counts;
//   - a line with view "formats_and_fetch": per image format (--formats) the bytes and
//     encode time of full frames at rest, and for compressed codecs fetch_decode_ms (a random
//     frame fetched as units and decoded by the client library, median of --fetches) against
//     render_ms (the server rendering that frame in full).
// Every line carries study_bytes (the encoding rendered from), input_bytes, ingest and
// encode MB/s. --synthetic mirror,motion then runs the same on 1 GiB studies made from the
// input (a 16-bit 3-D series): "mirror", mirrored into 2 x 2 x 4 copies (1024 x 1024 x 512
// from the chest CT), and "motion", 16 frames of it moved by a known smooth motion (a
// closed loop of up to 6 voxels in x and 4 in y), with --synthetic-codecs (esw).
#ifndef VOXCAST_SERVER_BENCH_SERVICE_BENCH_H_
#define VOXCAST_SERVER_BENCH_SERVICE_BENCH_H_

#include "common/base/cli_args.h"

namespace voxcast {

// Options: --input PATH (default: the chest CT), --codecs (or one --codec), --sessions,
// --modes, --seconds, --size WxH (512x512), --formats, --fetches, --synthetic,
// --synthetic-codecs, --cache-mb MB (1024),
// --backend cpu|egl|osmesa (the server's default when absent), --still (= --modes still).
int RunServiceBench(const CliArgs& args);

// The flags it takes beyond the render flags.
const std::set<std::string>& ServiceBenchValuedOptions();

}  // namespace voxcast

#endif  // VOXCAST_SERVER_BENCH_SERVICE_BENCH_H_
