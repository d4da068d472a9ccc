// `voxcast-server bench keyblock`: the KeyBlock codec (thesis ch. 2) on 4-D series at several
// D_thres (Tables 2.2-2.4: KeyBlocks, space savings of eq. 2.8, clustering time), with the
// error of the decoded frames and the LVN playback's peak resident KeyBlocks; and Tables
// 2.5-2.6: KeyImage rendering (§2.2.2) against regular rendering of the raw frames over a
// playback with the view fixed (render_speedup, e_a, e_t, inter_step_e_a, inter_step_e_t;
// decoded_e_a / decoded_e_t: the regular render of the decoded frames, i.e. the share of
// the error the clustering alone causes).
#ifndef VOXCAST_SERVER_BENCH_KEYBLOCK_BENCH_H_
#define VOXCAST_SERVER_BENCH_KEYBLOCK_BENCH_H_

#include "common/base/cli_args.h"

namespace voxcast {

// --input PATH (one 4-D study; default: the shared 4-D MR series and a chest CT series with
// known motion and contrast change), --dthres a,b,c, --block XxYxZ.
int RunKeyBlockBench(const CliArgs& args);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_BENCH_KEYBLOCK_BENCH_H_
