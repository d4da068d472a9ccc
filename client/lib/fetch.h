// Local decode of fetched units (proto/voxcast/v1/block.proto): the client asks BlockService
// for the layout of an encoding (header, metadata, index, footer), then for the codebook
// and brick units that one frame or a box of it needs, checks each unit's CRC-32C, places it
// at its offset in a sparse copy of the file (common/codec/esw/sparse_source.h) and runs the
// same reader the server uses on it. The result equals the server's decode bit for bit; a
// unit that did not come is a DataLoss "not fetched", never wrong voxels.
#ifndef VOXCAST_CLIENT_LIB_FETCH_H_
#define VOXCAST_CLIENT_LIB_FETCH_H_

#include <chrono>
#include <cstdint>
#include <functional>
#include <optional>
#include <string>

#include "absl/status/statusor.h"
#include "common/volume/box.h"
#include "common/volume/study.h"
#include "voxcast/v1/block.grpc.pb.h"

namespace voxcast {

struct FetchStats {
  v1::Codec codec = v1::CODEC_UNSPECIFIED;  // the encoding fetched (the layout's)
  // What the server says of that encoding: its parameters, lossy or not, its measured maximum
  // error (stored units) and PSNR.
  v1::SourceInfo source;
  uint64_t file_bytes = 0;       // size of the whole encoded file on the server
  uint64_t bytes_received = 0;   // unit bytes received: layout, codebooks and bricks
  uint64_t units = 0;            // units received (a unit sent in pieces counts once)
  uint64_t messages = 0;         // Units messages of the GetBricks stream
  double wall_s = 0;             // the three calls and the decode
};

// Fetches frame `frame` of study `study_id` (or the box `region` of it, voxels [lo, hi) per
// axis) from `stub` and decodes it locally. `codec`: CODEC_ESW, CODEC_KEYBLOCK, or
// CODEC_UNSPECIFIED for the newest compressed encoding. `deadline` bounds all three calls
// together. The result is one frame (dims.t = 1) with the study's metadata, its origin
// moved to the box's first voxel. `stats` (may be null) is filled also on failure.
//
// The stub's channel must accept messages as large as the units of one frame's codebooks
// (GetCodebooks is one message; VoxcastClient's channels allow 256 MiB).
//
// Errors: the server's (NOT_FOUND unknown study, FAILED_PRECONDITION no such encoding or
// CODEC_ORIGINAL, OUT_OF_RANGE frame or box outside, INVALID_ARGUMENT malformed box,
// DEADLINE_EXCEEDED, UNAUTHENTICATED or PERMISSION_DENIED); DataLoss for a unit whose
// CRC-32C does not match or that the decode needed but was not sent.
//
// `prepare` (may be empty) is called on the context of each of the three calls before it
// starts, e.g. VoxcastClient::PrepareContext to add the bearer token.
absl::StatusOr<Study> FetchFrame(v1::BlockService::StubInterface& stub, const std::string& study_id, v1::Codec codec,
                                 int64_t frame, std::optional<Box> region, std::chrono::milliseconds deadline,
                                 FetchStats* stats = nullptr,
                                 const std::function<void(grpc::ClientContext&)>& prepare = nullptr);

}  // namespace voxcast

#endif  // VOXCAST_CLIENT_LIB_FETCH_H_
