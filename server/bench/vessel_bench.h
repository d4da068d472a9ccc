// `voxcast-server bench vessels [--data DIR] --json`: vascular reconstruction (thesis §5.1)
// timed on the shared CTA, on the chest CT's right-lung vessels (whole study, and a
// 256x256x120 part of it: the thesis's volume size), and contrast-flow frames (§5.2-5.3) at
// 512x512 for a tree of about 400 segments (the thesis's 384), without and with a MIP
// background, on every backend that loads. One JSON line per measurement.
#ifndef VOXCAST_SERVER_BENCH_VESSEL_BENCH_H_
#define VOXCAST_SERVER_BENCH_VESSEL_BENCH_H_

#include "common/base/cli_args.h"

namespace voxcast {

int RunVesselBench(const CliArgs& args);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_BENCH_VESSEL_BENCH_H_
