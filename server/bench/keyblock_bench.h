// `voxcast-server bench keyblock`: the KeyBlock codec (thesis ch. 2) on 4-D series at several
// D_thres (Tables 2.2-2.4: KeyBlocks, space savings of eq. 2.8, clustering time), with the
// error of the decoded frames and the LVN playback's peak resident KeyBlocks. KeyImage
// rendering (render_speedup, e_a, e_t) is not built yet; those keys are null.
#ifndef VOXCAST_SERVER_BENCH_KEYBLOCK_BENCH_H_
#define VOXCAST_SERVER_BENCH_KEYBLOCK_BENCH_H_

#include "common/base/cli_args.h"

namespace voxcast {

// --input PATH (one 4-D study; default: the shared 4-D MR series and a chest CT series with
// known motion and contrast change), --dthres a,b,c, --block XxYxZ.
int RunKeyBlockBench(const CliArgs& args);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_BENCH_KEYBLOCK_BENCH_H_
