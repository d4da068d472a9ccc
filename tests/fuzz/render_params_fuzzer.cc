// Fuzz target for what a client sends to RenderService: a RenderParams message as bytes on
// the wire, parsed by protobuf and validated by RenderRequestFromParams (the code one-shot
// renders and every session control go through). A message that validates must describe a
// request a renderer can take.
#include <cmath>
#include <cstdint>
#include <cstdlib>

#include "server/service/render_params.h"
#include "voxcast/v1/render.pb.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1 || size > 65536) return 0;
  voxcast::v1::RenderParams p;
  if (!p.ParseFromArray(data + 1, static_cast<int>(size - 1))) return 0;
  constexpr int64_t kFrames = 3;
  auto r = voxcast::RenderRequestFromParams(p, kFrames, (data[0] & 2) ? "CT" : "MR", data[0] & 1);
  if (!r.ok()) {
    if (r.status().message().empty()) std::abort();
    return 0;
  }
  if (r->width <= 0 || r->height <= 0 || r->width > 8192 || r->height > 8192) std::abort();
  if (r->frame < 0 || r->frame >= kFrames) std::abort();
  if (!(r->step > 0) || !(r->camera.zoom > 0) || !std::isfinite(r->camera.azimuth_deg)) std::abort();
  const voxcast::Rgba c = r->tf.Evaluate(0.5);
  if (!(c.a >= 0 && c.a <= 1)) std::abort();
  return 0;
}
