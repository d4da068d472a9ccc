#include "common/codec/esw/brick_codec.h"

#include <algorithm>
#include <cmath>

#if defined(__x86_64__)
#include <immintrin.h>
#endif

#include "absl/strings/str_cat.h"

namespace voxcast::esw {
namespace {

constexpr std::array<uint8_t, kCubeVoxels> kOctant = [] {
  std::array<uint8_t, kCubeVoxels> o{};
  for (int v = 0; v < kCubeVoxels; ++v) o[v] = static_cast<uint8_t>(OctantOf(v));
  return o;
}();

int8_t SignExtend4(uint32_t nibble) { return static_cast<int8_t>((nibble & 8) ? static_cast<int>(nibble) - 16 : nibble); }

}  // namespace

Box ReferenceBox(const Box& cubes, const Dims& dims, int window) {
  const std::array<int64_t, 3> n = {dims.x, dims.y, dims.z};
  Box r;
  for (int a = 0; a < 3; ++a) {
    r.lo[a] = std::clamp<int64_t>(cubes.lo[a] - window, 0, n[a] - 1);
    r.hi[a] = std::clamp<int64_t>(cubes.hi[a] + window, r.lo[a] + 1, n[a]);
  }
  return r;
}

absl::StatusOr<ParsedBrick> ParseBrick(const FrameCoding& f, const Dims& dims, int64_t bx, int64_t by, int64_t bz,
                                       std::string payload, absl::string_view what) {
  ParsedBrick b;
  b.cubes = CubesOfBrick(dims, bx, by, bz);
  const int n = b.cubes.count();
  if (n <= 0) return absl::DataLossError(absl::StrCat(what, ": brick lies outside the frame"));
  const size_t size = payload.size();
  b.payload = std::move(payload);
  b.payload.resize(size + kPayloadSlack, '\0');
  const bool predicted = f.kind == FrameKind::kPredicted;
  const size_t head = KindBytes(n) + (predicted ? VectorBytes(n) : 0);
  if (size < head) {
    return absl::DataLossError(absl::StrCat(what, ": payload of ", size, " bytes is shorter than its ", head,
                                            "-byte cube table"));
  }
  const uint8_t* p = b.data();
  b.kinds.resize(n);
  for (int i = 0; i < n; ++i) {
    const uint8_t k = (p[i / 4] >> (2 * (i % 4))) & 3;
    if (k == static_cast<uint8_t>(CubeKind::kCorrected) && f.correction_step == 0) {
      return absl::DataLossError(absl::StrCat(what, ": cube ", i, " is corrected in a frame without a correction step"));
    }
    b.kinds[i] = k;
  }
  if (predicted) {
    b.vectors.resize(n);
    const uint64_t base = KindBytes(n) * 8;
    for (int i = 0; i < n; ++i) {
      const uint32_t v = GetBits(p, base + 12ull * i, 12);
      const std::array<int8_t, 3> d = {SignExtend4(v & 15), SignExtend4((v >> 4) & 15), SignExtend4(v >> 8)};
      for (int a = 0; a < 3; ++a) {
        if (std::abs(d[a]) > f.window) {
          return absl::DataLossError(absl::StrCat(what, ": cube ", i, " has a motion vector outside the +-",
                                                  static_cast<int>(f.window), " window"));
        }
      }
      b.vectors[i] = d;
    }
  }
  b.record_bit.resize(n);
  uint64_t bit = head * 8;
  const uint64_t total_bits = static_cast<uint64_t>(size) * 8;
  for (int i = 0; i < n; ++i) {
    const CubeKind kind = static_cast<CubeKind>(b.kinds[i]);
    const int bits = RecordBits(f, kind);
    if (bit + bits > total_bits) {
      return absl::DataLossError(absl::StrCat(what, ": payload ends inside the record of cube ", i));
    }
    b.record_bit[i] = static_cast<uint32_t>(bit);
    if (kind == CubeKind::kVq || kind == CubeKind::kCorrected) {
      uint64_t q = bit + f.mean_bits;
      const uint32_t i2 = GetBits(p, q, f.index_bits);
      if (i2 >= f.level2_size) {
        return absl::DataLossError(absl::StrCat(what, ": cube ", i, " level-2 index ", i2, " outside its ",
                                                f.level2_size, "-entry codebook"));
      }
      for (int s = 0; s < f.stages; ++s) {
        q += f.index_bits;
        const uint32_t i1 = GetBits(p, q, f.index_bits);
        if (i1 >= f.level1_size[s]) {
          return absl::DataLossError(absl::StrCat(what, ": cube ", i, " level-1 index ", i1, " outside its ",
                                                  f.level1_size[s], "-entry codebook"));
        }
      }
      ++b.type2;
      b.corrected += kind == CubeKind::kCorrected;
    } else if (kind == CubeKind::kMean) {
      ++b.type1;
    } else {
      ++b.raw;
    }
    bit += bits;
  }
  uint64_t corrections = (bit + 7) / 8;
  if (b.corrected > 0) {
    b.correction_at.assign(n, 0);
    for (int i = 0; i < n; ++i) {
      if (b.kinds[i] != static_cast<uint8_t>(CubeKind::kCorrected)) continue;
      b.correction_at[i] = static_cast<uint32_t>(corrections);
      corrections += kCubeVoxels;
    }
  }
  if (corrections != size) {
    return absl::DataLossError(absl::StrCat(what, ": payload has ", size, " bytes, its records and corrections need ",
                                            corrections));
  }
  return b;
}

#if defined(__x86_64__) && defined(__GNUC__) && !defined(__clang__)
#define VOXCAST_ESW_CLONES __attribute__((target_clones("avx2", "default")))
#else
#define VOXCAST_ESW_CLONES
#endif

namespace {

// Cloned for AVX2 (chosen at load time): the per-voxel sums and clamps vectorise 8 wide.
VOXCAST_ESW_CLONES void DecodeCubeBase(const DecodeContext& ctx, const ParsedBrick& b, int i, CubeKind kind,
                                       int32_t* out) {
  const FrameCoding& f = *ctx.coding;
  const uint8_t* data = b.data();
  uint64_t pos = b.record_bit[i];
  const int32_t lo = ctx.lo, hi = ctx.hi;
  const int32_t mean = static_cast<int32_t>(GetBits(data, pos, f.mean_bits)) + f.mean_offset;
  pos += f.mean_bits;
  if (kind == CubeKind::kRaw) {  // 64 voxels verbatim, the first in the mean's place
    for (int v = 0; v < kCubeVoxels; ++v) {
      out[v] = std::clamp(static_cast<int32_t>(GetBits(data, b.record_bit[i] + uint64_t{f.mean_bits} * v, f.mean_bits)) +
                              f.mean_offset,
                          lo, hi);
    }
    return;
  }
  const int fb = f.frac_bits;
  const int32_t half = fb ? (1 << (fb - 1)) : 0;
  if (f.kind != FrameKind::kPredicted) {
    if (kind == CubeKind::kMean) {
      std::fill(out, out + kCubeVoxels, std::clamp(mean, lo, hi));
      return;
    }
    // §3.3, Fig. 3.3: mean + level-2 codeword (one value per octant) + level-1 codeword (one
    // per voxel); residual stages add further level-1 codewords. One pass for the common
    // single-stage case.
    const int32_t* l2 = &ctx.codebooks->level2[static_cast<size_t>(GetBits(data, pos, f.index_bits)) * kLevel2Size];
    pos += f.index_bits;
    const int32_t* l1 = &ctx.codebooks->level1[0][static_cast<size_t>(GetBits(data, pos, f.index_bits)) * kCubeVoxels];
    pos += f.index_bits;
    const int32_t base = mean * (1 << fb) + half;
    if (f.stages == 1) {
      for (int z = 0; z < kCubeEdge; ++z)
        for (int y = 0; y < kCubeEdge; ++y) {
          const int32_t* o2 = l2 + 2 * (y / 2) + 4 * (z / 2);
          const int v = (z * kCubeEdge + y) * kCubeEdge;
          const int32_t a = base + o2[0], b = base + o2[1];
          out[v + 0] = std::clamp((a + l1[v + 0]) >> fb, lo, hi);
          out[v + 1] = std::clamp((a + l1[v + 1]) >> fb, lo, hi);
          out[v + 2] = std::clamp((b + l1[v + 2]) >> fb, lo, hi);
          out[v + 3] = std::clamp((b + l1[v + 3]) >> fb, lo, hi);
        }
      return;
    }
    alignas(16) int32_t acc[kCubeVoxels];
    for (int v = 0; v < kCubeVoxels; ++v) acc[v] = base + l2[kOctant[v]] + l1[v];
    for (int s = 1; s < f.stages; ++s) {
      const int32_t* ls =
          &ctx.codebooks->level1[s][static_cast<size_t>(GetBits(data, pos, f.index_bits)) * kCubeVoxels];
      pos += f.index_bits;
      for (int v = 0; v < kCubeVoxels; ++v) acc[v] += ls[v];
    }
    for (int v = 0; v < kCubeVoxels; ++v) out[v] = std::clamp(acc[v] >> fb, lo, hi);
    return;
  }
  alignas(16) int32_t acc[kCubeVoxels];
  {
    // §3.4, Fig. 3.1: the prediction is the 4x4x4 block of the reconstructed previous frame
    // at the cube's origin plus its motion vector (edges replicated). The stored mean is the
    // cube's own; the residual's mean is that minus the prediction's.
    const int bx = i % b.cubes.nx, by = (i / b.cubes.nx) % b.cubes.ny, bz = i / (b.cubes.nx * b.cubes.ny);
    const std::array<int8_t, 3>& d = b.vectors[i];
    const int64_t ox = (b.cubes.cx0 + bx) * kCubeEdge + d[0];
    const int64_t oy = (b.cubes.cy0 + by) * kCubeEdge + d[1];
    const int64_t oz = (b.cubes.cz0 + bz) * kCubeEdge + d[2];
    const Region& ref = *ctx.reference;
    int64_t sum = 0;
    for (int k = 0; k < kCubeEdge; ++k) {
      const int64_t z = std::clamp<int64_t>(oz + k, 0, ctx.dims.z - 1);
      for (int j = 0; j < kCubeEdge; ++j) {
        const int64_t y = std::clamp<int64_t>(oy + j, 0, ctx.dims.y - 1);
        for (int q = 0; q < kCubeEdge; ++q) {
          const int64_t x = std::clamp<int64_t>(ox + q, 0, ctx.dims.x - 1);
          const int32_t p = ref.at(x, y, z);
          acc[(k * kCubeEdge + j) * kCubeEdge + q] = p;
          sum += p;
        }
      }
    }
    const int32_t base =
        static_cast<int32_t>((static_cast<int64_t>(mean) << fb) - ((sum * (int64_t{1} << fb)) >> 6)) + half;
    for (int v = 0; v < kCubeVoxels; ++v) acc[v] = acc[v] * (1 << fb) + base;
  }
  if (kind == CubeKind::kVq) {
    const int32_t* l2 = &ctx.codebooks->level2[static_cast<size_t>(GetBits(data, pos, f.index_bits)) * kLevel2Size];
    pos += f.index_bits;
    for (int v = 0; v < kCubeVoxels; ++v) acc[v] += l2[kOctant[v]];
    for (int s = 0; s < f.stages; ++s) {
      const int32_t* l1 =
          &ctx.codebooks->level1[s][static_cast<size_t>(GetBits(data, pos, f.index_bits)) * kCubeVoxels];
      pos += f.index_bits;
      for (int v = 0; v < kCubeVoxels; ++v) acc[v] += l1[v];
    }
  }
  for (int v = 0; v < kCubeVoxels; ++v) out[v] = std::clamp(acc[v] >> fb, lo, hi);
}

}  // namespace

int32_t CubeMean(const FrameCoding& f, const ParsedBrick& b, int i, int32_t lo, int32_t hi) {
  const uint8_t* data = b.data();
  if (static_cast<CubeKind>(b.kinds[i]) == CubeKind::kRaw) {
    int64_t sum = 0;
    for (int v = 0; v < kCubeVoxels; ++v) {
      sum += std::clamp(static_cast<int32_t>(GetBits(data, b.record_bit[i] + uint64_t{f.mean_bits} * v, f.mean_bits)) +
                            f.mean_offset,
                        lo, hi);
    }
    return static_cast<int32_t>(std::lrint(static_cast<double>(sum) / kCubeVoxels));  // as the encoder's mean
  }
  return std::clamp(static_cast<int32_t>(GetBits(data, b.record_bit[i], f.mean_bits)) + f.mean_offset, lo, hi);
}

void DecodeCube(const DecodeContext& ctx, const ParsedBrick& b, int i, int32_t* out) {
  const CubeKind kind = static_cast<CubeKind>(b.kinds[i]);
  if (kind != CubeKind::kCorrected) {
    DecodeCubeBase(ctx, b, i, kind, out);
    return;
  }
  DecodeCubeBase(ctx, b, i, CubeKind::kVq, out);
  const int8_t* q = reinterpret_cast<const int8_t*>(b.data() + b.correction_at[i]);
  const int32_t step = ctx.coding->correction_step;
  for (int v = 0; v < kCubeVoxels; ++v) out[v] = std::clamp(out[v] + q[v] * step, ctx.lo, ctx.hi);
}

namespace {

#if defined(__x86_64__)
bool HasSse41() {
  static const bool has = __builtin_cpu_supports("sse4.1");
  return has;
}

// Mean + level-2 + level-1 of one key-frame cube, 4 voxels per row at a time, clamped and
// packed to 16 bits (unsigned or signed) -- the arithmetic of DecodeCube, row by row.
__attribute__((target("sse4.1"))) void WriteRowsSse41(const int32_t* l1, const int32_t* l2, int32_t base, int fb,
                                                      int32_t lo, int32_t hi, void* out, int64_t sy, int64_t sz,
                                                      bool is_unsigned) {
  const __m128i vlo = _mm_set1_epi32(lo), vhi = _mm_set1_epi32(hi);
  const __m128i shift = _mm_cvtsi32_si128(fb);
  auto* o = static_cast<uint16_t*>(out);
  for (int z = 0; z < kCubeEdge; ++z)
    for (int y = 0; y < kCubeEdge; ++y) {
      const int32_t* o2 = l2 + 2 * (y / 2) + 4 * (z / 2);
      const __m128i add = _mm_setr_epi32(base + o2[0], base + o2[0], base + o2[1], base + o2[1]);
      const __m128i r = _mm_loadu_si128(reinterpret_cast<const __m128i*>(l1 + (z * kCubeEdge + y) * kCubeEdge));
      __m128i v = _mm_sra_epi32(_mm_add_epi32(r, add), shift);
      v = _mm_min_epi32(_mm_max_epi32(v, vlo), vhi);
      const __m128i packed = is_unsigned ? _mm_packus_epi32(v, v) : _mm_packs_epi32(v, v);
      _mm_storel_epi64(reinterpret_cast<__m128i*>(o + z * sz + y * sy), packed);
    }
}
#else
bool HasSse41() { return false; }
void WriteRowsSse41(const int32_t*, const int32_t*, int32_t, int, int32_t, int32_t, void*, int64_t, int64_t, bool) {}
#endif

// Key-frame cube written straight into the destination rows: Type 1 as a fill, single-stage
// Type 2 as mean + level-2 + level-1 per row (the common cases of a whole-frame decode).
// Returns false for the other kinds, which go through DecodeCube.
template <typename T>
VOXCAST_ESW_CLONES bool WriteKeyCube(const DecodeContext& ctx, const ParsedBrick& b, int i, T* o, int64_t sy,
                                     int64_t sz) {
  const FrameCoding& f = *ctx.coding;
  const CubeKind kind = static_cast<CubeKind>(b.kinds[i]);
  const uint8_t* data = b.data();
  uint64_t pos = b.record_bit[i];
  const int32_t mean = static_cast<int32_t>(GetBits(data, pos, f.mean_bits)) + f.mean_offset;
  if (kind == CubeKind::kMean) {
    const T v = static_cast<T>(std::clamp(mean, ctx.lo, ctx.hi));
    for (int r = 0; r < kCubeEdge * kCubeEdge; ++r) {
      T* row = o + (r / kCubeEdge) * sz + (r % kCubeEdge) * sy;
      row[0] = row[1] = row[2] = row[3] = v;
    }
    return true;
  }
  if (kind != CubeKind::kVq || f.stages != 1) return false;
  pos += f.mean_bits;
  const int32_t* l2 = &ctx.codebooks->level2[static_cast<size_t>(GetBits(data, pos, f.index_bits)) * kLevel2Size];
  pos += f.index_bits;
  const int32_t* l1 = &ctx.codebooks->level1[0][static_cast<size_t>(GetBits(data, pos, f.index_bits)) * kCubeVoxels];
  const int fb = f.frac_bits;
  const int32_t base = mean * (1 << fb) + (fb ? (1 << (fb - 1)) : 0);
  const int32_t lo = ctx.lo, hi = ctx.hi;
  if constexpr (std::is_same_v<T, uint16_t> || std::is_same_v<T, int16_t>) {
    if (HasSse41()) {
      WriteRowsSse41(l1, l2, base, fb, lo, hi, o, sy, sz, std::is_same_v<T, uint16_t>);
      return true;
    }
  }
  for (int z = 0; z < kCubeEdge; ++z)
    for (int y = 0; y < kCubeEdge; ++y) {
      const int32_t* o2 = l2 + 2 * (y / 2) + 4 * (z / 2);
      const int32_t* r1 = l1 + (z * kCubeEdge + y) * kCubeEdge;
      const int32_t a = base + o2[0], c = base + o2[1];
      T* row = o + z * sz + y * sy;
      row[0] = static_cast<T>(std::clamp((a + r1[0]) >> fb, lo, hi));
      row[1] = static_cast<T>(std::clamp((a + r1[1]) >> fb, lo, hi));
      row[2] = static_cast<T>(std::clamp((c + r1[2]) >> fb, lo, hi));
      row[3] = static_cast<T>(std::clamp((c + r1[3]) >> fb, lo, hi));
    }
  return true;
}

}  // namespace

template <typename T>
int DecodeBrickInto(const DecodeContext& ctx, const ParsedBrick& b, const Box& clip, T* dst, const Box& dst_box) {
  const Box want = Intersect(Intersect(clip, WholeFrame(ctx.dims)), dst_box);
  if (want.empty()) return 0;
  int decoded = 0;
  const bool key = ctx.coding->kind == FrameKind::kKey;
  const int64_t sy = dst_box.size(0), sz = dst_box.size(0) * dst_box.size(1);
  alignas(16) int32_t cube[kCubeVoxels];
  int i = 0;
  for (int k = 0; k < b.cubes.nz; ++k)
    for (int j = 0; j < b.cubes.ny; ++j)
      for (int q = 0; q < b.cubes.nx; ++q, ++i) {
        const Box cb{{(b.cubes.cx0 + q) * kCubeEdge, (b.cubes.cy0 + j) * kCubeEdge, (b.cubes.cz0 + k) * kCubeEdge},
                     {(b.cubes.cx0 + q + 1) * kCubeEdge, (b.cubes.cy0 + j + 1) * kCubeEdge,
                      (b.cubes.cz0 + k + 1) * kCubeEdge}};
        const Box w = Intersect(cb, want);
        if (w.empty()) continue;  // not requested: not decoded
        ++decoded;
        if (w == cb) {  // the whole cube: 16 rows of 4
          T* o = dst + (cb.lo[2] - dst_box.lo[2]) * sz + (cb.lo[1] - dst_box.lo[1]) * sy + (cb.lo[0] - dst_box.lo[0]);
          if (key && WriteKeyCube<T>(ctx, b, i, o, sy, sz)) continue;
          DecodeCube(ctx, b, i, cube);
          for (int r = 0; r < kCubeEdge * kCubeEdge; ++r) {
            T* row = o + (r / kCubeEdge) * sz + (r % kCubeEdge) * sy;
            const int32_t* src = cube + r * kCubeEdge;
            row[0] = static_cast<T>(src[0]);
            row[1] = static_cast<T>(src[1]);
            row[2] = static_cast<T>(src[2]);
            row[3] = static_cast<T>(src[3]);
          }
          continue;
        }
        DecodeCube(ctx, b, i, cube);
        for (int64_t z = w.lo[2]; z < w.hi[2]; ++z)
          for (int64_t y = w.lo[1]; y < w.hi[1]; ++y) {
            T* row = dst + (z - dst_box.lo[2]) * sz + (y - dst_box.lo[1]) * sy - dst_box.lo[0];
            const int32_t* src = cube + ((z - cb.lo[2]) * kCubeEdge + (y - cb.lo[1])) * kCubeEdge - cb.lo[0];
            for (int64_t x = w.lo[0]; x < w.hi[0]; ++x) row[x] = static_cast<T>(src[x]);
          }
      }
  return decoded;
}

template int DecodeBrickInto<uint8_t>(const DecodeContext&, const ParsedBrick&, const Box&, uint8_t*, const Box&);
template int DecodeBrickInto<int16_t>(const DecodeContext&, const ParsedBrick&, const Box&, int16_t*, const Box&);
template int DecodeBrickInto<uint16_t>(const DecodeContext&, const ParsedBrick&, const Box&, uint16_t*, const Box&);
template int DecodeBrickInto<int32_t>(const DecodeContext&, const ParsedBrick&, const Box&, int32_t*, const Box&);

}  // namespace voxcast::esw
