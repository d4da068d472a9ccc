// Fuzz target for vessel trees (tree.json of `vessels`, server/vessel/vessel_cli.h): a
// malformed file is refused with InvalidArgument naming it, never by crashing; an accepted
// one has branch ids 0..n-1 in order, parents earlier, matching finite points and radii, and
// builds a flow scene or is refused cleanly by it.
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <string>

#include "server/vessel/vessel_cli.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size > 1 << 20) return 0;
  const std::string text(reinterpret_cast<const char*>(data), size);
  auto t = voxcast::ParseTreeJson(text, "fuzz.json");
  if (!t.ok()) {
    if (t.status().code() != absl::StatusCode::kInvalidArgument) std::abort();
    if (std::string(t.status().message()).find("fuzz.json") == std::string::npos) std::abort();
    return 0;
  }
  for (size_t k = 0; k < t->branches.size(); ++k) {
    const auto& b = t->branches[k];
    if (b.id != static_cast<int>(k) || b.parent >= static_cast<int>(k) || b.parent < -1) std::abort();
    if (b.points.size() != b.radii.size() || b.points.size() < 2) std::abort();
    for (double r : b.radii) {
      if (!(r >= 0) || !std::isfinite(r)) std::abort();
    }
  }
  // Small trees only: the scene allocates per segment and step.
  size_t samples = 0;
  for (const auto& b : t->branches) samples += b.points.size();
  if (samples > 20000) return 0;
  auto scene = voxcast::FlowScene::Create(*t, 1.0, 1.0, 3);
  if (scene.ok()) {
    for (int k = 0; k < scene->steps(); ++k) {
      for (const voxcast::TrailSegment& s : scene->Trails(k)) {
        if (!(s.age >= 0) || !std::isfinite(s.ra) || !std::isfinite(s.rb)) std::abort();
      }
    }
  } else if (scene.status().code() != absl::StatusCode::kInvalidArgument) {
    std::abort();
  }
  return 0;
}
