// Fuzz target for the brick range table an encoding keeps in its study's derived/ directory
// (server/cache/brick_cache.h): whatever parses must be a table of the expected dims whose
// every range has min <= max; anything else is refused (and then recomputed by the server).
#include <cstdint>
#include <cstdlib>
#include <string>

#include "server/cache/brick_cache.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1) return 0;
  // The first byte picks the study shape the table must fit.
  static const voxcast::Dims kShapes[] = {{1, 1, 1, 1}, {33, 5, 2, 3}, {64, 64, 64, 1}, {70, 45, 37, 2}};
  const voxcast::Dims d = kShapes[data[0] % 4];
  const std::string bytes(reinterpret_cast<const char*>(data) + 1, size - 1);
  auto t = voxcast::BrickRangeTable::Parse(bytes, "derived/esw.ranges", d);
  if (!t.ok()) {
    if (t.status().message().empty()) std::abort();
    return 0;
  }
  const voxcast::BrickLayout layout(d);
  if (!(t->dims == d) || t->frames.size() != static_cast<size_t>(d.t)) std::abort();
  for (const auto& f : t->frames) {
    if (f.size() != static_cast<size_t>(layout.count())) std::abort();
    for (const auto& r : f)
      if (!(r.min <= r.max)) std::abort();
  }
  // What parses serializes back to the same bytes.
  if (t->Serialize() != bytes) std::abort();
  return 0;
}
