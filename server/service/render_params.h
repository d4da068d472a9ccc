// RenderParams (proto/voxcast/v1/render.proto) to a RenderRequest: the one place the
// service validates what a client asks to see.
#ifndef VOXCAST_SERVER_SERVICE_RENDER_PARAMS_H_
#define VOXCAST_SERVER_SERVICE_RENDER_PARAMS_H_

#include <cstdint>
#include <string>

#include "absl/status/statusor.h"
#include "server/render/render_types.h"
#include "voxcast/v1/render.pb.h"

namespace voxcast {

// The request for a study of `frames` time steps and `modality` (the default transfer
// function), at half size when `coarse`. InvalidArgument / OutOfRange naming the field.
absl::StatusOr<RenderRequest> RenderRequestFromParams(const v1::RenderParams& params, int64_t frames,
                                                      const std::string& modality, bool coarse);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_SERVICE_RENDER_PARAMS_H_
