// Fuzz target for what a client sends to RenderService: a RenderParams message as bytes on
// the wire, parsed by protobuf, converted by RenderCallFromProto and validated by
// ValidateRenderCall (the code one-shot renders and every session control go through). A
// message that validates must describe a request a renderer can take, and convert back to
// the same message.
#include <cmath>
#include <cstdint>
#include <cstdlib>

#include "server/api/requests.h"
#include "server/render/render_cli.h"
#include "voxcast/v1/render.pb.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1 || size > 65536) return 0;
  voxcast::v1::RenderParams p;
  if (!p.ParseFromArray(data + 1, static_cast<int>(size - 1))) return 0;
  constexpr int64_t kFrames = 3;
  auto call = voxcast::RenderCallFromProto(p);
  if (!call.ok()) {
    if (call.status().message().empty()) std::abort();
    return 0;
  }
  // Converting back and again gives the same request (one conversion each way).
  auto again = voxcast::RenderCallFromProto(voxcast::ToProto(*call));
  if (!again.ok() || voxcast::ToProto(*again).SerializeAsString() != voxcast::ToProto(*call).SerializeAsString()) std::abort();
  const absl::Status s = voxcast::ValidateRenderCall(*call, {kFrames, (data[0] & 2) ? "CT" : "MR"},
                                                     voxcast::TfSources::kPresetOrJson);
  if (!s.ok()) {
    if (s.message().empty()) std::abort();
    return 0;
  }
  const voxcast::RenderRequest* r = &call->view;
  if (r->width <= 0 || r->height <= 0 || r->width > voxcast::kMaxImageEdge || r->height > voxcast::kMaxImageEdge) std::abort();
  if (r->frame < 0 || r->frame >= kFrames) std::abort();
  if (!(r->step > 0) || !(r->camera.zoom > 0) || !std::isfinite(r->camera.azimuth_deg)) std::abort();
  const voxcast::Rgba c = r->tf.Evaluate(0.5);
  if (!(c.a >= 0 && c.a <= 1)) std::abort();
  return 0;
}
