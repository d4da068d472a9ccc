// `voxcast-server bench render`: each backend x sizes x modes x skipping on/off on one
// study, the median of N frames, each compared with the CPU reference (image PSNR, E_A,
// E_T of thesis eqs. 2.9-2.10) and with the CPU image at a quarter of the step
// (psnr_vs_oversampled_db: accuracy beside speed). One JSON line per case (docs/design.md
// keys plus extras).
#ifndef VOXCAST_SERVER_BENCH_RENDER_BENCH_H_
#define VOXCAST_SERVER_BENCH_RENDER_BENCH_H_

#include "common/base/cli_args.h"

namespace voxcast {

// Options: --input PATH (default: the chest CT), --backends cpu,egl,osmesa,
// --sizes 256,512,1024, --modes dvr,mip, --frames 5, --no-jitter (DVR rays start where they
// enter the volume), and the render flags.
int RunRenderBench(const CliArgs& args);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_BENCH_RENDER_BENCH_H_
