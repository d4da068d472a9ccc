// `voxcast-server bench codec`: ESW (faithful, motion-compensated, and the two named modes)
// and its peers (OpenJPEG, zfp, CharLS, zstd) on the same data in the same run, one JSON
// line per codec and setting (keys in docs/design.md), plus the thesis's experiments: Table 3.2
// (ESW, ESW-CCS, ESW-FS(MSE), ESW-FS(VOR)), Table 3.3 (search points and speed-up per
// search), experiment 4 (θ sweep) and experiment 5 (refinement iterations).
#ifndef VOXCAST_SERVER_BENCH_CODEC_BENCH_H_
#define VOXCAST_SERVER_BENCH_CODEC_BENCH_H_

#include <set>
#include <string>

#include "common/base/cli_args.h"

namespace voxcast {

// --input PATH (one dataset; default: the chest CT, a 4-D series made from it with known
// motion, and the shared 4-D MR series), --suite all|faithful|sweeps|motion|peers|speckle
// (speckle, not in all: the thesis's scheme against the error bound, on the chest CT and
// the 4-D MR series),
// --max-frames N (4-D inputs), --worst-cubes N (every line lists its N worst 4^3 cubes with
// their original and decoded voxels: the speckle diagnostic), ESW flags as for `encode`
// (applied to the `esw` rows, which are unbounded unless --max-error is given; the
// `esw+bound` rows carry the default bound). Every line has PSNR, max_abs_err, abs_err_p99,
// abs_err_p999 and cubes_over_bound (4^3 cubes off by more than the dataset's default
// bound, cube_bound) for ESW and the peers alike.
int RunCodecBench(const CliArgs& args);
const std::set<std::string>& CodecBenchValuedOptions();

}  // namespace voxcast

#endif  // VOXCAST_SERVER_BENCH_CODEC_BENCH_H_
