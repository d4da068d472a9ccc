// The image file a frame travels as (volume renderings and slices alike), and the grey
// windows of frames that show values: slices, MIP, MinIP and average projections.
#ifndef VOXCAST_SERVER_ENGINE_FRAME_ENCODING_H_
#define VOXCAST_SERVER_ENGINE_FRAME_ENCODING_H_

#include <optional>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "common/mpr/window.h"
#include "server/api/requests.h"
#include "server/render/render_types.h"

namespace voxcast {

// Coarse frames (moving views, previews) are lossy: WebP when the session asked for WebP,
// JPEG otherwise; at rest the call's format (kAuto: PNG). Every format of a call goes over
// the one background it names. Sets `format` to the one used.
absl::StatusOr<std::string> EncodeFrame(const RenderImage& image, const RenderCall& call, bool coarse,
                                        FrameFormat& format);

// An opaque grey image of `grey` (row-major, width x height), for the frame encoders.
RenderImage GreyRenderImage(int width, int height, const std::vector<uint8_t>& grey);

// The window a call names for a projection before it renders: window/level as given, else
// a named preset's (not "auto"). nullopt: the projection is windowed after it renders
// (AutoWindowProjection).
std::optional<mpr::Window> NamedWindow(const RenderCall& call);

// A MIP, MinIP or average image rendered over the stored `range` (grey 0..1 from range
// first to second, alpha 1 where a ray met the volume) re-windowed by DICOM's linear
// function to the 1st-99th percentiles of its own real values (rescaled by `study`): the
// default window of projections, which the full range would leave mostly dark. Returns the
// window applied; nullopt (image untouched) when no ray met the volume.
std::optional<mpr::Window> AutoWindowProjection(RenderImage& image, std::pair<double, double> range,
                                                const Study& study);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_ENGINE_FRAME_ENCODING_H_
