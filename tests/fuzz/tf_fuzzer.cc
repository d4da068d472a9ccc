// Fuzz target for the transfer-function JSON parser (`--tf FILE`, and later the service's
// transfer-function edits). Whatever parses must evaluate and bake without NaN or crash.
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <string>

#include "common/tf/transfer_function.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string text(reinterpret_cast<const char*>(data), size);
  auto tf = voxcast::TransferFunction::FromJson(text);
  if (!tf.ok()) {
    if (tf.status().message().empty()) std::abort();
    return 0;
  }
  for (double v : {-1e9, -1000.0, 0.0, 0.5, 1000.0, 1e9}) {
    const voxcast::Rgba c = tf->Evaluate(v);
    if (!(c.a >= 0 && c.a <= 1 && c.r >= 0 && c.r <= 1)) std::abort();
  }
  const voxcast::TransferLut lut(*tf, 0, 4095, 1, -1000, 256, 0.5);
  if (!(lut.MaxOpacity(0, 4095) >= 0 && lut.MaxOpacity(0, 4095) <= 1)) std::abort();
  if (!std::isfinite(lut.Lookup(100).a)) std::abort();
  auto again = voxcast::TransferFunction::FromJson(tf->ToJson());
  if (!again.ok()) std::abort();  // what we write we read
  return 0;
}
