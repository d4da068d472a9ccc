// Fuzz target for the ESW decoder (common/codec/esw/decoder.h): the input is a whole ESW
// file in memory. The reader may refuse it (at Open or at any decode) with a non-OK status
// that says why; it must never crash, hang or read out of bounds, and whatever it decodes
// must stay inside the index's clamp range. Region, brick and cube requests on a cold cache
// must agree with the whole-frame decode of the same file.
//
// Each input is tried twice: as it is, and with every checksum repaired (the index CRC in the
// footer, and each unit's CRC32C in the index, the index re-serialized), since a random
// mutation almost never gets past a CRC to the parsers behind it.
#include <algorithm>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "common/codec/container/byte_source.h"
#include "common/codec/container/container.h"
#include "common/codec/container/crc32c.h"
#include "common/codec/container/unit.h"
#include "common/codec/esw/decoder.h"
#include "common/codec/esw/format.h"

namespace {

using voxcast::Box;
using voxcast::esw::EswReader;
using voxcast::esw::Region;

// Work caps: a frame of more than 2^22 voxels or more than 16 frames is opened but not decoded.
constexpr int64_t kMaxFrameVoxels = int64_t{1} << 22;
constexpr int64_t kMaxFrames = 16;

[[noreturn]] void Fail(const char* what) {
  std::fprintf(stderr, "esw_fuzzer: %s\n", what);
  std::abort();
}

// Every refusal is a non-OK status that says why.
void CheckRefusal(const absl::Status& s) {
  if (s.ok()) Fail("refusal with an OK status");
  if (s.message().empty()) Fail("refusal without a message");
}

// Stored voxels of frame 0 of `s` as int32 (x fastest).
std::vector<int32_t> Voxels(const voxcast::Study& s) {
  const auto bytes = s.FrameBytesView(0);
  std::vector<int32_t> v;
  switch (s.type()) {
    case voxcast::VoxelType::kU8:
      for (std::byte b : bytes) v.push_back(static_cast<uint8_t>(b));
      break;
    case voxcast::VoxelType::kI16:
    case voxcast::VoxelType::kU16: {
      v.resize(bytes.size() / 2);
      for (size_t i = 0; i < v.size(); ++i) {
        if (s.type() == voxcast::VoxelType::kI16) {
          int16_t x;
          std::memcpy(&x, bytes.data() + 2 * i, 2);
          v[i] = x;
        } else {
          uint16_t x;
          std::memcpy(&x, bytes.data() + 2 * i, 2);
          v[i] = x;
        }
      }
      break;
    }
    case voxcast::VoxelType::kF32:
      Fail("decoded a float study");
  }
  return v;
}

void CheckRange(const std::vector<int32_t>& v, int32_t lo, int32_t hi) {
  for (int32_t x : v) {
    if (x < lo || x > hi) Fail("decoded voxel outside [clamp_lo, clamp_hi]");
  }
}

// `file` with its index CRC and every unit CRC that lies inside the file recomputed, or ""
// when the footer or the index is beyond repair (or nothing needed repairing).
std::string RepairChecksums(const std::string& file) {
  namespace esw = voxcast::esw;
  namespace container = voxcast::container;
  if (file.size() < container::kHeaderBytes + container::kFooterBytes) return "";
  const char* footer = file.data() + file.size() - container::kFooterBytes;
  uint64_t index_offset;
  uint32_t index_bytes;
  std::memcpy(&index_offset, footer, 8);
  std::memcpy(&index_bytes, footer + 8, 4);
  if (index_offset < container::kHeaderBytes || index_offset > file.size() - container::kFooterBytes ||
      index_bytes != file.size() - container::kFooterBytes - index_offset) {
    return "";
  }
  auto index = esw::ParseIndex(absl::string_view(file).substr(index_offset, index_bytes),
                               index_offset + container::kFooterBytes);
  if (!index.ok()) {
    // Only the footer's CRC can be fixed; the parser has seen the index either way.
    std::string out = file;
    const uint32_t crc = container::Crc32c(file.data() + index_offset, index_bytes);
    std::memcpy(out.data() + out.size() - container::kFooterBytes + 12, &crc, 4);
    return out == file ? "" : out;
  }
  auto fix = [&](container::UnitRef& u) {
    if (u.offset <= index_offset && u.stored_bytes <= index_offset - u.offset) {
      u.crc32c = container::Crc32c(file.data() + u.offset, u.stored_bytes);
    }
  };
  fix(index->metadata);
  for (esw::FrameCoding& f : index->frames) {
    fix(f.codebooks);
    for (container::UnitRef& b : f.bricks) fix(b);
  }
  const std::string ix = esw::SerializeIndex(*index);
  std::string out = file.substr(0, index_offset) + ix +
                    container::SerializeFooter(esw::kEswFormat, index_offset, static_cast<uint32_t>(ix.size()),
                                               container::Crc32c(ix.data(), ix.size()));
  return out == file ? "" : out;
}

void Exercise(const std::string& file) {
  auto opened = EswReader::Open(voxcast::container::MemorySource(file, "fuzz.esw"));
  if (!opened.ok()) {
    CheckRefusal(opened.status());
    return;
  }
  EswReader& r = **opened;
  const voxcast::esw::EswIndex& ix = r.index();
  const voxcast::Dims d = ix.dims;
  if (d.x < 1 || d.y < 1 || d.z < 1 || d.t < 1) Fail("opened a study with an empty dimension");
  if (static_cast<int64_t>(ix.frames.size()) != d.t)
    Fail("index frame count disagrees with dims.t");
  if (d.t > kMaxFrames || d.x > kMaxFrameVoxels || d.y > kMaxFrameVoxels || d.z > kMaxFrameVoxels ||
      d.x * d.y > kMaxFrameVoxels || d.x * d.y * d.z > kMaxFrameVoxels) {
    return;
  }
  const int32_t lo = ix.clamp_lo, hi = ix.clamp_hi;
  const int64_t last = d.t - 1;

  // Cold-cache requests on the last frame first (a predicted frame then decodes only the
  // reference region its vectors reach), then every frame.
  const Box region{{d.x / 3, d.y / 3, d.z / 3},
                   {std::max(d.x / 3 + 1, 2 * d.x / 3), std::max(d.y / 3 + 1, 2 * d.y / 3),
                    std::max(d.z / 3 + 1, 2 * d.z / 3)}};
  auto region_study = r.DecodeRegion(last, region);
  if (!region_study.ok()) {
    CheckRefusal(region_study.status());
  } else if (!(region_study->dims() ==
               voxcast::Dims{region.size(0), region.size(1), region.size(2), 1})) {
    Fail("region decode has the wrong dimensions");
  }
  r.DropCaches();

  const voxcast::esw::BrickGrid bg(d);
  const int64_t bx = bg.nx - 1, by = bg.ny / 2, bz = bg.nz - 1;
  auto brick = r.DecodeBrick(last, bx, by, bz);
  if (!brick.ok()) CheckRefusal(brick.status());
  r.DropCaches();

  const voxcast::esw::CubeGrid cg(d);
  const int64_t cx = cg.nx / 2, cy = cg.ny - 1, cz = cg.nz / 2;
  int32_t cube[voxcast::esw::kCubeVoxels];
  const absl::Status cube_status = r.DecodeCubeValues(last, cx, cy, cz, cube);
  if (!cube_status.ok()) {
    CheckRefusal(cube_status);
  } else {
    CheckRange(std::vector<int32_t>(cube, cube + voxcast::esw::kCubeVoxels), lo,
               hi);  // padding too
  }
  r.DropCaches();

  // The coarse level (cube means): refused as the bricks are, or the cube grid's size with
  // every mean inside the clamp range.
  if (auto means = r.DecodeCubeMeans(last); means.ok()) {
    if (means->box.size(0) != cg.nx || means->box.size(1) != cg.ny || means->box.size(2) != cg.nz) {
      Fail("cube means have the wrong grid");
    }
    CheckRange(means->voxels, lo, hi);
  } else {
    CheckRefusal(means.status());
  }

  // Out-of-range requests are refused, never served.
  if (r.DecodeCubeMeans(d.t).ok() || r.DecodeRegion(d.t, region).ok() || r.DecodeBrick(last, bg.nx, 0, 0).ok() ||
      r.DecodeCubeValues(last, 0, 0, cg.nz, cube).ok()) {
    Fail("served a request outside the study");
  }

  std::vector<int32_t> last_frame;
  for (int64_t t = 0; t < d.t; ++t) {
    auto frame = r.DecodeFrame(t);
    if (!frame.ok()) {
      CheckRefusal(frame.status());
      continue;
    }
    if (!(frame->dims() == voxcast::Dims{d.x, d.y, d.z, 1}) || frame->type() != ix.type) {
      Fail("frame decode has the wrong dimensions or type");
    }
    std::vector<int32_t> v = Voxels(*frame);
    CheckRange(v, lo, hi);
    if (t == last) last_frame = std::move(v);
  }
  if (last_frame.empty()) return;

  // Whatever the partial requests decoded must be what the whole frame holds.
  auto at = [&](int64_t x, int64_t y, int64_t z) {
    return last_frame[static_cast<size_t>((z * d.y + y) * d.x + x)];
  };
  if (region_study.ok()) {
    const std::vector<int32_t> v = Voxels(*region_study);
    size_t i = 0;
    for (int64_t z = region.lo[2]; z < region.hi[2]; ++z)
      for (int64_t y = region.lo[1]; y < region.hi[1]; ++y)
        for (int64_t x = region.lo[0]; x < region.hi[0]; ++x)
          if (v[i++] != at(x, y, z))
            Fail("cold-cache region decode disagrees with the frame decode");
  }
  if (brick.ok()) {
    const Region& b = *brick;
    if (b.box.lo[0] != bx * voxcast::esw::kBrickEdge || b.box.hi[0] > d.x || b.box.hi[1] > d.y ||
        b.box.hi[2] > d.z || static_cast<int64_t>(b.voxels.size()) != b.box.voxels()) {
      Fail("brick decode has the wrong box");
    }
    for (int64_t z = b.box.lo[2]; z < b.box.hi[2]; ++z)
      for (int64_t y = b.box.lo[1]; y < b.box.hi[1]; ++y)
        for (int64_t x = b.box.lo[0]; x < b.box.hi[0]; ++x)
          if (b.at(x, y, z) != at(x, y, z))
            Fail("cold-cache brick decode disagrees with the frame decode");
  }
  if (cube_status.ok()) {
    const int e = voxcast::esw::kCubeEdge;
    for (int k = 0; k < e; ++k)
      for (int j = 0; j < e; ++j)
        for (int q = 0; q < e; ++q) {
          const int64_t x = cx * e + q, y = cy * e + j, z = cz * e + k;
          if (x < d.x && y < d.y && z < d.z && cube[(k * e + j) * e + q] != at(x, y, z)) {
            Fail("cold-cache cube decode disagrees with the frame decode");
          }
        }
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string file(reinterpret_cast<const char*>(data), size);
  Exercise(file);
  const std::string repaired = RepairChecksums(file);
  if (!repaired.empty()) Exercise(repaired);
  return 0;
}
