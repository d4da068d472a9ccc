// `voxcast-server bench frame-codec`: how long each frame codec and setting takes to encode
// a rendered frame (the float-to-8-bit conversion included, as a frame pays it), its bytes,
// and its PSNR against the 8-bit frame it was made from (decoded again with the same
// library). Two frames: a 512^2 DVR of the chest CT rendered by the CPU ray caster (skipped,
// saying so, when the data is absent) and a seeded synthetic one. The settings the frame
// path used before (libpng's defaults, the accurate DCT) are measured in the same run.
// One JSON line per case, kind "frame_codec"; docs/service.md ("Frame codecs") reads them.
#ifndef VOXCAST_SERVER_BENCH_FRAME_CODEC_BENCH_H_
#define VOXCAST_SERVER_BENCH_FRAME_CODEC_BENCH_H_

#include "common/base/cli_args.h"

namespace voxcast {

// Options: --input PATH (default: the chest CT's DICOM), --size N (512), --runs N (15;
// the median is reported), --frames chest,synthetic.
int RunFrameCodecBench(const CliArgs& args);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_BENCH_FRAME_CODEC_BENCH_H_
