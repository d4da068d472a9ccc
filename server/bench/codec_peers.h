// The peer codecs the codec benchmark measures ESW against: JPEG 2000 (OpenJPEG) and
// JPEG-LS (CharLS) slice by slice, zfp fixed-rate in 3-D per frame, zstd per frame. Each
// run encodes and decodes a whole study on one thread and reports what a stored file would
// cost and how long a renderer would wait for one brick. Used only by the benchmark.
//
// Only integer voxel types (u8, i16, u16) are supported; f32 is InvalidArgument. The bit
// depth each codec sees is taken from the study's actual value range, so 12-bit CT in a
// uint16 container is coded as 12-bit data.
#ifndef VOXCAST_SERVER_BENCH_CODEC_PEERS_H_
#define VOXCAST_SERVER_BENCH_CODEC_PEERS_H_

#include <cstdint>
#include <string>

#include "absl/status/statusor.h"
#include "common/volume/study.h"
#include "nlohmann/json.hpp"

namespace voxcast::bench {

// Edge of the brick that block_decode_us times (the renderer's brick size).
inline constexpr int64_t kPeerBrickEdge = 32;

struct PeerResult {
  std::string codec;      // "openjpeg", "zfp", "charls", "zstd"
  nlohmann::json params;  // what was asked for and what the codec was set to
  // Every byte a real file would need: all codestreams, the per-slice / per-frame length
  // tables a reader needs to seek to one unit, and the value offset / shift side data. The
  // study's dims and type are not counted (every format, ESW's included, carries them).
  uint64_t bytes_out = 0;
  double encode_s = 0, decode_s = 0;  // whole study, wall clock, one thread
  // Time to obtain one 32^3 brick (clipped to the volume) of voxels at an interior
  // position of the middle frame by the cheapest random access the codec allows: zfp the
  // 4^3 blocks covering it, OpenJPEG the brick's area (opj_set_decode_area) of each of its
  // slices, CharLS its whole slices, zstd its whole frame. Median of several repeats.
  double block_decode_us = 0;
  double cube_decode_us = 0;  // zfp only: one 4^3 block; 0 for the others
  Study decoded;              // same dims, type and metadata as the input
};

// JPEG 2000, each z-slice of each frame one J2K codestream. target_cr <= 1: lossless
// (reversible 5/3). Otherwise irreversible 9/7 at target_cr : 1 relative to the container
// size (2 bytes per voxel for 16-bit types), one quality layer, up to 6 resolution levels.
absl::StatusOr<PeerResult> RunOpenJpeg(const Study& s, double target_cr);

// zfp fixed-rate (rate bits per voxel), 3-D, one stream per frame, int32 values.
absl::StatusOr<PeerResult> RunZfpFixedRate(const Study& s, double rate);

// JPEG-LS, each z-slice one codestream; near_lossless 0 is lossless, otherwise every
// voxel is within +-near_lossless of the input.
absl::StatusOr<PeerResult> RunCharls(const Study& s, int near_lossless);

// zstd at `level`, one frame per study frame, lossless.
absl::StatusOr<PeerResult> RunZstd(const Study& s, int level);

}  // namespace voxcast::bench

#endif  // VOXCAST_SERVER_BENCH_CODEC_PEERS_H_
