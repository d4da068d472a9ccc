#include "common/codec/esw/format.h"

#include <algorithm>
#include <cstring>

#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "common/codec/container/metadata.h"

namespace voxcast::esw {

BrickCubes CubesOfBrick(const Dims& dims, int64_t bx, int64_t by, int64_t bz) {
  const CubeGrid g(dims);
  BrickCubes b;
  b.cx0 = bx * kBrickCubes;
  b.cy0 = by * kBrickCubes;
  b.cz0 = bz * kBrickCubes;
  b.nx = static_cast<int>(std::clamp<int64_t>(g.nx - b.cx0, 0, kBrickCubes));
  b.ny = static_cast<int>(std::clamp<int64_t>(g.ny - b.cy0, 0, kBrickCubes));
  b.nz = static_cast<int>(std::clamp<int64_t>(g.nz - b.cz0, 0, kBrickCubes));
  return b;
}

size_t KindBytes(int count) { return (static_cast<size_t>(count) * 2 + 7) / 8; }
size_t VectorBytes(int count) { return (static_cast<size_t>(count) * 12 + 7) / 8; }

int RecordBits(const FrameCoding& f, CubeKind kind) {
  int bits = f.mean_bits;
  if (kind == CubeKind::kVq || kind == CubeKind::kCorrected) bits += f.index_bits * (1 + f.stages);
  if (kind == CubeKind::kRaw) bits = f.mean_bits * kCubeVoxels;
  if (f.byte_aligned) bits = (bits + 7) / 8 * 8;
  return bits;
}

namespace {

using Writer = LeWriter;
using Reader = LeReader;

bool IsWidth(int bits) { return bits == 8 || bits == 12 || bits == 16; }

}  // namespace

// ---- Codebooks ----------------------------------------------------------------------

std::string SerializeCodebooks(const FrameCoding& f, const FrameCodebooks& cb) {
  int32_t lo = 0, hi = 0;
  auto scan = [&](const std::vector<int32_t>& v) {
    for (int32_t x : v) lo = std::min(lo, x), hi = std::max(hi, x);
  };
  scan(cb.level2);
  for (int s = 0; s < f.stages; ++s) scan(cb.level1[s]);
  const uint8_t width = (lo >= INT16_MIN && hi <= INT16_MAX) ? 2 : 4;
  Writer w;
  w.Put<uint8_t>(width);
  auto put = [&](const std::vector<int32_t>& v) {
    for (int32_t x : v) width == 2 ? w.Put<int16_t>(static_cast<int16_t>(x)) : w.Put<int32_t>(x);
  };
  put(cb.level2);
  for (int s = 0; s < f.stages; ++s) put(cb.level1[s]);
  return std::move(w.str());
}

absl::StatusOr<FrameCodebooks> ParseCodebooks(const FrameCoding& f, absl::string_view raw, absl::string_view what) {
  if (raw.empty()) return absl::DataLossError(absl::StrCat(what, ": empty codebook unit"));
  const uint8_t width = static_cast<uint8_t>(raw[0]);
  if (width != 2 && width != 4) {
    return absl::DataLossError(absl::StrCat(what, ": codeword width ", width, " is neither 2 nor 4 bytes"));
  }
  uint64_t components = static_cast<uint64_t>(f.level2_size) * kLevel2Size;
  for (int s = 0; s < f.stages; ++s) components += static_cast<uint64_t>(f.level1_size[s]) * kCubeVoxels;
  if (raw.size() != 1 + components * width) {
    return absl::DataLossError(absl::StrCat(what, ": codebook unit holds ", raw.size(), " bytes, its sizes need ",
                                            1 + components * width));
  }
  FrameCodebooks cb;
  cb.frac_bits = f.frac_bits;
  const char* p = raw.data() + 1;
  auto get = [&](std::vector<int32_t>& v, size_t n) {
    v.resize(n);
    for (size_t i = 0; i < n; ++i, p += width) {
      if (width == 2) {
        int16_t x;
        std::memcpy(&x, p, 2);
        v[i] = x;
      } else {
        std::memcpy(&v[i], p, 4);
      }
    }
  };
  get(cb.level2, static_cast<size_t>(f.level2_size) * kLevel2Size);
  for (int s = 0; s < f.stages; ++s) get(cb.level1[s], static_cast<size_t>(f.level1_size[s]) * kCubeVoxels);
  // Bound the codewords so that decoding cannot overflow 32-bit arithmetic: a valid encoder
  // clamps |codeword| below 2^(18 + frac_bits).
  const int64_t bound = int64_t{1} << (18 + f.frac_bits);
  auto check = [&](const std::vector<int32_t>& v) {
    for (int32_t x : v)
      if (x >= bound || x <= -bound) return false;
    return true;
  };
  bool ok = check(cb.level2);
  for (int s = 0; s < f.stages; ++s) ok = ok && check(cb.level1[s]);
  if (!ok) return absl::DataLossError(absl::StrCat(what, ": a codeword is out of range"));
  return cb;
}

// ---- Index --------------------------------------------------------------------------

std::string SerializeIndex(const EswIndex& x) {
  Writer w;
  w.Put<uint32_t>(x.flags);
  container::PutVoxelGrid(w, x.dims, x.type, x.bits_stored);
  w.Put<uint16_t>(0);
  w.Put<int32_t>(x.clamp_lo);
  w.Put<int32_t>(x.clamp_hi);
  w.PutRef(x.metadata);
  w.Put<uint32_t>(static_cast<uint32_t>(x.frames.size()));
  w.Put<uint32_t>(x.frames.empty() ? 0 : static_cast<uint32_t>(x.frames[0].bricks.size()));
  for (const FrameCoding& f : x.frames) {
    w.Put<uint8_t>(static_cast<uint8_t>(f.kind));
    w.Put<int32_t>(f.reference);
    w.Put<uint8_t>(f.mean_bits);
    w.Put<int32_t>(f.mean_offset);
    w.Put<uint8_t>(f.index_bits);
    w.Put<uint8_t>(f.stages);
    w.Put<uint8_t>(f.byte_aligned);
    w.Put<uint8_t>(f.frac_bits);
    w.Put<uint8_t>(f.window);
    w.Put<uint32_t>(f.level2_size);
    for (uint32_t s : f.level1_size) w.Put<uint32_t>(s);
    w.Put<float>(f.theta);
    w.Put<uint8_t>(f.search);
    w.Put<uint8_t>(f.measure);
    w.Put<uint16_t>(f.correction_step);
    w.PutRef(f.codebooks);
    for (const UnitRef& r : f.bricks) w.PutRef(r);
  }
  return std::move(w.str());
}

std::optional<double> MaxErrorBound(const EswIndex& index) {
  if (index.frames.empty()) return std::nullopt;
  double bound = 0;
  for (const FrameCoding& f : index.frames) {
    if (f.correction_step == 0) return std::nullopt;
    bound = std::max(bound, (f.correction_step - 1) / 2.0);
  }
  return bound;
}

absl::StatusOr<EswIndex> ParseIndex(absl::string_view bytes, uint64_t file_size) {
  Reader r(bytes, "ESW index");
  EswIndex x;
  uint16_t reserved;
  uint32_t frames, bricks;
  if (!r.Get(x.flags)) return r.Truncated();
  VOXCAST_RETURN_IF_ERROR(container::GetVoxelGrid(r, "ESW index", x.dims, x.type, x.bits_stored));
  if (!(r.Get(reserved) && r.Get(x.clamp_lo) && r.Get(x.clamp_hi) && r.GetRef(x.metadata) && r.Get(frames) && r.Get(bricks))) {
    return r.Truncated();
  }
  if ((x.flags & ~kFlagZstd) != 0) return absl::DataLossError(absl::StrCat("ESW index: unknown flags ", x.flags));
  if (x.clamp_lo > x.clamp_hi) return absl::DataLossError("ESW index: value range is empty");
  {
    const int64_t type_lo = x.type == VoxelType::kI16 ? -32768 : 0;
    const int64_t type_hi = x.type == VoxelType::kU8 ? 255 : x.type == VoxelType::kI16 ? 32767 : 65535;
    if (x.clamp_lo < type_lo || x.clamp_hi > type_hi) {
      return absl::DataLossError(absl::StrCat("ESW index: value range ", x.clamp_lo, "..", x.clamp_hi, " exceeds the ",
                                              VoxelTypeName(x.type), " type"));
    }
  }
  const BrickGrid grid(x.dims);
  if (frames != static_cast<uint64_t>(x.dims.t) || bricks != static_cast<uint64_t>(grid.count())) {
    return absl::DataLossError(absl::StrCat("ESW index: ", frames, " frames of ", bricks, " bricks, the dimensions need ",
                                            static_cast<uint64_t>(x.dims.t), " of ", grid.count()));
  }
  const uint64_t data_end = file_size - std::min<uint64_t>(file_size, kFooterBytes);
  const bool zstd = (x.flags & kFlagZstd) != 0;
  auto check_ref = [&](const UnitRef& u, uint64_t max_raw, const std::string& what) -> absl::Status {
    if (u.offset < kHeaderBytes || u.offset > data_end || u.stored_bytes > data_end - u.offset) {
      return absl::DataLossError(absl::StrCat("ESW index: ", what, " lies outside the file"));
    }
    if (u.raw_bytes > max_raw) {
      return absl::DataLossError(absl::StrCat("ESW index: ", what, " claims ", u.raw_bytes, " bytes, more than ", max_raw));
    }
    if (!zstd && u.raw_bytes != u.stored_bytes) {
      return absl::DataLossError(absl::StrCat("ESW index: ", what, " sizes disagree in a file without zstd"));
    }
    return absl::OkStatus();
  };
  if (auto s = check_ref(x.metadata, 1 << 24, "metadata unit"); !s.ok()) return s;
  x.frames.resize(frames);
  uint32_t chain = 0;
  for (uint32_t t = 0; t < frames; ++t) {
    FrameCoding& f = x.frames[t];
    uint8_t kind;
    if (!(r.Get(kind) && r.Get(f.reference) && r.Get(f.mean_bits) && r.Get(f.mean_offset) && r.Get(f.index_bits) &&
          r.Get(f.stages) && r.Get(f.byte_aligned) && r.Get(f.frac_bits) && r.Get(f.window) && r.Get(f.level2_size) &&
          r.Get(f.level1_size[0]) && r.Get(f.level1_size[1]) && r.Get(f.level1_size[2]) && r.Get(f.theta) &&
          r.Get(f.search) && r.Get(f.measure) && r.Get(f.correction_step) && r.GetRef(f.codebooks))) {
      return r.Truncated();
    }
    const std::string fw = absl::StrCat("frame ", t);
    if (kind > 1) return absl::DataLossError(absl::StrCat("ESW index: ", fw, " has unknown kind ", kind));
    f.kind = static_cast<FrameKind>(kind);
    if (f.kind == FrameKind::kKey ? f.reference != -1 : (t == 0 || f.reference != static_cast<int32_t>(t) - 1)) {
      return absl::DataLossError(absl::StrCat("ESW index: ", fw, " refers to frame ", f.reference));
    }
    chain = f.kind == FrameKind::kKey ? 0 : chain + 1;
    if (chain > kMaxChain) {
      return absl::DataLossError(absl::StrCat("ESW index: ", fw, " is more than ", kMaxChain,
                                              " predicted frames after its key frame"));
    }
    if (f.mean_offset < -32768 || f.mean_offset > 65535) {
      return absl::DataLossError(absl::StrCat("ESW index: ", fw, " mean offset ", f.mean_offset, " out of range"));
    }
    if (!IsWidth(f.mean_bits) || !IsWidth(f.index_bits) || f.stages < 1 || f.stages > kMaxStages ||
        f.byte_aligned > 1 || f.frac_bits > 8 || f.window > kMaxWindow) {
      return absl::DataLossError(absl::StrCat("ESW index: ", fw, " has invalid coding parameters"));
    }
    // Every voxel value and every mean must fit the field: mean_offset + 2^mean_bits covers
    // the clamp range.
    if (static_cast<int64_t>(x.clamp_lo) < f.mean_offset ||
        static_cast<int64_t>(x.clamp_hi) > f.mean_offset + (int64_t{1} << f.mean_bits) - 1) {
      return absl::DataLossError(absl::StrCat("ESW index: ", fw, " mean field cannot hold the value range"));
    }
    const uint64_t max_entries = uint64_t{1} << f.index_bits;
    if (f.level2_size > max_entries) return absl::DataLossError(absl::StrCat("ESW index: ", fw, " level-2 codebook too large"));
    uint64_t components = static_cast<uint64_t>(f.level2_size) * kLevel2Size;
    for (int s = 0; s < kMaxStages; ++s) {
      if (f.level1_size[s] > max_entries || (s >= f.stages && f.level1_size[s] != 0)) {
        return absl::DataLossError(absl::StrCat("ESW index: ", fw, " level-1 codebook ", s, " has a bad size"));
      }
      components += static_cast<uint64_t>(f.level1_size[s]) * kCubeVoxels;
    }
    if (auto s = check_ref(f.codebooks, 1 + 4 * components, fw + " codebooks"); !s.ok()) return s;
    f.bricks.resize(bricks);
    const uint64_t max_brick = KindBytes(kMaxBrickCubes) + VectorBytes(kMaxBrickCubes) +
                               static_cast<uint64_t>(kMaxBrickCubes) * (16 * kCubeVoxels / 8 + kCubeVoxels) + 16;
    for (uint32_t b = 0; b < bricks; ++b) {
      if (!r.GetRef(f.bricks[b])) return r.Truncated();
      if (auto s = check_ref(f.bricks[b], max_brick, absl::StrCat(fw, " brick ", b)); !s.ok()) return s;
    }
  }
  if (r.remaining() != 0) return absl::DataLossError("ESW index: trailing bytes");
  return x;
}

}  // namespace voxcast::esw
