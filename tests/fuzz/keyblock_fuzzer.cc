// Fuzz target for the KeyBlock decoder (docs/formats/keyblock.md): whatever opens must decode
// every frame and a region or refuse with a non-OK status, never crash, and decoded voxels
// must equal the same voxels of the whole-frame decode.
#include <algorithm>
#include <cstdint>
#include <cstdlib>
#include <string>

#include "common/codec/container/byte_source.h"
#include "common/codec/keyblock/decoder.h"
#include "common/volume/box.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace voxcast;
  auto reader = keyblock::KeyBlockReader::Open(
      container::MemorySource(std::string(reinterpret_cast<const char*>(data), size), "fuzz.kbk"));
  if (!reader.ok()) {
    if (reader.status().message().empty()) std::abort();
    return 0;
  }
  const Dims& d = (*reader)->index().dims;
  if (d.VoxelsPerFrame() > (int64_t{1} << 22) || d.t > 16) return 0;  // bound the work
  for (int64_t t = 0; t < d.t; ++t) {
    auto f = (*reader)->DecodeFrame(t);
    if (!f.ok()) {
      if (f.status().message().empty()) std::abort();
      continue;
    }
    const voxcast::Box box{{d.x / 3, d.y / 3, d.z / 3}, {d.x, d.y, d.z}};
    auto r = (*reader)->DecodeRegion(t, box);
    if (!r.ok()) std::abort();  // the frame decoded, so its every block is readable
    const size_t vs = VoxelSize(f->type());
    for (int64_t z = box.lo[2]; z < box.hi[2]; ++z)
      for (int64_t y = box.lo[1]; y < box.hi[1]; ++y)
        for (int64_t x = box.lo[0]; x < box.hi[0]; ++x) {
          const auto* a = f->FrameBytesView(0).data() + f->Index(x, y, z) * vs;
          const auto* b = r->FrameBytesView(0).data() + r->Index(x - box.lo[0], y - box.lo[1], z - box.lo[2]) * vs;
          for (size_t i = 0; i < vs; ++i)
            if (a[i] != b[i]) std::abort();
        }
  }
  if ((*reader)->DecodeFrame(d.t).ok()) std::abort();  // out of range must be refused
  // Playback with the LVN scheme: frames it produces equal the random-access decode.
  keyblock::KeyBlockPlayer player(**reader);
  for (int64_t t = 0; t < d.t; ++t) {
    auto p = player.Next();
    if (!p.ok()) {
      if (p.status().message().empty()) std::abort();
      break;
    }
    auto f = (*reader)->DecodeFrame(t);
    if (!f.ok()) std::abort();
    const auto a = p->FrameBytesView(0), b = f->FrameBytesView(0);
    if (!std::equal(a.begin(), a.end(), b.begin())) std::abort();
  }
  return 0;
}
