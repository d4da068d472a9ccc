#include "common/metrics/metrics.h"

#include <algorithm>
#include <bit>
#include <cmath>
#include <limits>

#include "absl/strings/str_cat.h"

namespace voxcast {
namespace {

// How a reconstruction's stored values map onto the original's: b' = b * scale + shift
// (identity when both studies rescale alike).
struct Mapping {
  bool identity = true;
  double scale = 1, shift = 0;
};

struct Sums {
  double sum_sq = 0, max_abs = 0;
  int64_t nonfinite = 0;
};

// Calls f(a, b) with frame t of both studies as spans of their own voxel types.
template <typename F>
void WithFrames(const Study& a, const Study& b, int64_t t, F&& f) {
  auto with_b = [&](auto av) {
    switch (b.type()) {
      case VoxelType::kU8: f(av, b.Frame<uint8_t>(t)); break;
      case VoxelType::kI16: f(av, b.Frame<int16_t>(t)); break;
      case VoxelType::kU16: f(av, b.Frame<uint16_t>(t)); break;
      case VoxelType::kF32: f(av, b.Frame<float>(t)); break;
    }
  };
  switch (a.type()) {
    case VoxelType::kU8: with_b(a.Frame<uint8_t>(t)); break;
    case VoxelType::kI16: with_b(a.Frame<int16_t>(t)); break;
    case VoxelType::kU16: with_b(a.Frame<uint16_t>(t)); break;
    case VoxelType::kF32: with_b(a.Frame<float>(t)); break;
  }
}

// --- Percentiles of |error| ------------------------------------------------------------
//
// Nearest-rank selection over the bit patterns of |error| as a float, which order like the
// values themselves for non-negative floats: a first pass counts the high 16 bits, a second
// counts the low 16 bits of only the values in the high bucket that holds the wanted rank.
// Two passes and 2 x 65536 counters, whatever the number of voxels or the range of errors.

constexpr uint32_t kInfinityKey = 0x7F800000u;  // +infinity as a float: non-finite errors

uint32_t RankKey(double abs_err) {
  if (!std::isfinite(abs_err)) return kInfinityKey;
  return std::bit_cast<uint32_t>(static_cast<float>(abs_err));
}

struct HighCounts {
  std::vector<uint64_t> count = std::vector<uint64_t>(65536, 0);
  uint64_t n = 0;
  void Add(uint32_t key) {
    ++count[key >> 16];
    ++n;
  }
  void Merge(const HighCounts& o) {
    for (size_t i = 0; i < count.size(); ++i) count[i] += o.count[i];
    n += o.n;
  }
};

// A reconstructed voxel in the original's stored units.
template <typename B>
double Mapped(B b, const Mapping& m) {
  return m.identity ? static_cast<double>(b) : static_cast<double>(b) * m.scale + m.shift;
}

// Original minus reconstruction of one voxel, in the original's stored units.
template <typename A, typename B>
double Difference(A a, B b, const Mapping& m) {
  return static_cast<double>(a) - Mapped(b, m);
}

// The sums, and the high counts of the percentiles' first pass.
template <typename A, typename B>
void Accumulate(std::span<const A> a, std::span<const B> b, const Mapping& m, Sums& out, HighCounts& h) {
  // Blocks of partial sums keep the double accumulation accurate on 10^8 voxels.
  constexpr size_t kBlock = 4096;
  for (size_t i0 = 0; i0 < a.size(); i0 += kBlock) {
    const size_t i1 = std::min(a.size(), i0 + kBlock);
    double s = 0;
    for (size_t i = i0; i < i1; ++i) {
      const double d = Difference(a[i], b[i], m);
      h.Add(RankKey(std::abs(d)));
      if (!std::isfinite(d)) {  // a NaN would vanish from std::max and poison the sum
        ++out.nonfinite;
        continue;
      }
      s += d * d;
      out.max_abs = std::max(out.max_abs, std::abs(d));
    }
    out.sum_sq += s;
  }
}

Sums FrameSums(const Study& a, const Study& b, int64_t t, const Mapping& m, HighCounts& h) {
  Sums out;
  WithFrames(a, b, t, [&](auto av, auto bv) { Accumulate(av, bv, m, out, h); });
  return out;
}

// One wanted rank: its high bucket, its rank inside that bucket, and the bucket's low counts.
struct RankQuery {
  uint32_t high = 0;
  uint64_t within = 0;  // 1-based rank among the values of the high bucket
  std::vector<uint64_t> low;
  bool empty = true;  // no values at all
  void Add(uint32_t key) {
    if ((key >> 16) == high) ++low[key & 0xFFFF];
  }
  double Value() const {
    if (empty) return 0;
    uint64_t seen = 0;
    for (uint32_t l = 0; l < low.size(); ++l) {
      seen += low[l];
      if (seen >= within) return static_cast<double>(std::bit_cast<float>(high << 16 | l));
    }
    return std::numeric_limits<double>::infinity();  // unreachable: the bucket holds `within`
  }
};

// Nearest rank ceil(p n), clamped to 1..n.
RankQuery PlanRank(const HighCounts& h, double p) {
  RankQuery q;
  if (h.n == 0) return q;
  q.empty = false;
  const uint64_t rank = std::clamp<uint64_t>(static_cast<uint64_t>(std::ceil(p * static_cast<double>(h.n))), 1, h.n);
  uint64_t before = 0;
  for (uint32_t b = 0; b < h.count.size(); ++b) {
    if (before + h.count[b] >= rank) {
      q.high = b;
      q.within = rank - before;
      break;
    }
    before += h.count[b];
  }
  q.low.assign(65536, 0);
  return q;
}

constexpr double kP99 = 0.99, kP999 = 0.999;

void CountLow(const Study& a, const Study& b, int64_t t, const Mapping& m, std::span<RankQuery> queries) {
  WithFrames(a, b, t, [&](auto av, auto bv) {
    for (size_t i = 0; i < av.size(); ++i) {
      const uint32_t key = RankKey(std::abs(Difference(av[i], bv[i], m)));
      for (RankQuery& q : queries) q.Add(key);
    }
  });
}

// The p99 and p99.9 of frames [t0, t1), whose high counts are `h`.
std::array<double, 2> Percentiles(const Study& a, const Study& b, int64_t t0, int64_t t1, const Mapping& m,
                                  const HighCounts& h) {
  std::array<RankQuery, 2> q = {PlanRank(h, kP99), PlanRank(h, kP999)};
  if (h.n > 0) {
    for (int64_t t = t0; t < t1; ++t) CountLow(a, b, t, m, q);
  }
  return {q[0].Value(), q[1].Value()};
}

// Real value = stored * slope + intercept for each; b's real value in a's stored units.
Mapping MappingOf(const Study& a, const Study& b) {
  Mapping m;
  if (a.rescale_slope == b.rescale_slope && a.rescale_intercept == b.rescale_intercept) return m;
  if (!(a.rescale_slope != 0) || !std::isfinite(a.rescale_slope) || !std::isfinite(b.rescale_slope)) return m;
  m.identity = false;
  m.scale = b.rescale_slope / a.rescale_slope;
  m.shift = (b.rescale_intercept - a.rescale_intercept) / a.rescale_slope;
  return m;
}

VolumeError Finish(const Sums& sums, int64_t n, double range, int bits, std::array<double, 2> percentiles) {
  VolumeError e;
  e.abs_err_p99 = percentiles[0];
  e.abs_err_p999 = percentiles[1];
  e.voxels = n;
  e.nonfinite = sums.nonfinite;
  e.mse = n > 0 ? sums.sum_sq / static_cast<double>(n) : 0;
  e.max_abs_err = sums.max_abs;
  if (sums.nonfinite > 0) e.mse = e.max_abs_err = std::numeric_limits<double>::infinity();
  e.psnr_range_db = Psnr(e.mse, range > 0 ? range : 1.0);
  e.psnr_bits_db = Psnr(e.mse, std::ldexp(1.0, bits) - 1.0);
  return e;
}

absl::Status CheckSameShape(const Study& a, const Study& b) {
  if (!(a.dims() == b.dims())) {
    const Dims& x = a.dims();
    const Dims& y = b.dims();
    return absl::InvalidArgumentError(absl::StrCat("cannot compare a ", x.x, "x", x.y, "x", x.z, "x", x.t,
                                                   " study with a ", y.x, "x", y.y, "x", y.z, "x", y.t, " one"));
  }
  return absl::OkStatus();
}

}  // namespace

double Psnr(double mse, double peak) {
  if (mse <= 0) return std::numeric_limits<double>::infinity();
  return 10.0 * std::log10(peak * peak / mse);
}

double AbsPercentile(std::span<const double> values, double p) {
  HighCounts h;
  for (double v : values) h.Add(RankKey(std::abs(v)));
  RankQuery q = PlanRank(h, p);
  for (double v : values) q.Add(RankKey(std::abs(v)));
  return q.Value();
}

absl::StatusOr<VolumeError> CompareFrames(const Study& original, const Study& reconstruction, int64_t t) {
  if (auto s = CheckSameShape(original, reconstruction); !s.ok()) return s;
  if (t < 0 || t >= original.dims().t) {
    return absl::OutOfRangeError(absl::StrCat("frame ", t, " outside 0..", original.dims().t - 1));
  }
  const Mapping m = MappingOf(original, reconstruction);
  HighCounts h;
  const Sums sums = FrameSums(original, reconstruction, t, m, h);
  const auto [lo, hi] = original.StoredRange();
  return Finish(sums, original.dims().VoxelsPerFrame(), hi - lo, original.bits_stored,
                Percentiles(original, reconstruction, t, t + 1, m, h));
}

absl::StatusOr<StudyError> CompareStudies(const Study& original, const Study& reconstruction) {
  if (auto s = CheckSameShape(original, reconstruction); !s.ok()) return s;
  const auto [lo, hi] = original.StoredRange();
  StudyError out;
  const Mapping m = MappingOf(original, reconstruction);
  Sums total;
  HighCounts total_high;
  const int64_t frames = original.dims().t;
  for (int64_t t = 0; t < frames; ++t) {
    HighCounts h;
    const Sums sums = FrameSums(original, reconstruction, t, m, h);
    out.frames.push_back(Finish(sums, original.dims().VoxelsPerFrame(), hi - lo, original.bits_stored,
                                Percentiles(original, reconstruction, t, t + 1, m, h)));
    total.sum_sq += sums.sum_sq;
    total.max_abs = std::max(total.max_abs, sums.max_abs);
    total.nonfinite += sums.nonfinite;
    total_high.Merge(h);
  }
  // One frame: its percentiles are the study's (no second pass).
  const std::array<double, 2> p = frames == 1 ? std::array<double, 2>{out.frames[0].abs_err_p99, out.frames[0].abs_err_p999}
                                              : Percentiles(original, reconstruction, 0, frames, m, total_high);
  out.total = Finish(total, original.dims().VoxelsPerFrame() * frames, hi - lo, original.bits_stored, p);
  return out;
}

namespace {

// Voxel i of frame t, as a double.
double ValueAt(const Study& s, int64_t t, int64_t i) {
  switch (s.type()) {
    case VoxelType::kU8: return s.Frame<uint8_t>(t)[i];
    case VoxelType::kI16: return s.Frame<int16_t>(t)[i];
    case VoxelType::kU16: return s.Frame<uint16_t>(t)[i];
    case VoxelType::kF32: return s.Frame<float>(t)[i];
  }
  return 0;
}

}  // namespace

absl::StatusOr<BlockErrorSummary> CompareBlocks(const Study& original, const Study& reconstruction, int edge,
                                                double bound, int worst) {
  if (auto s = CheckSameShape(original, reconstruction); !s.ok()) return s;
  if (edge < 1) return absl::InvalidArgumentError(absl::StrCat("block edge ", edge, " must be at least 1"));
  const Dims& d = original.dims();
  const int64_t nx = (d.x + edge - 1) / edge, ny = (d.y + edge - 1) / edge, nz = (d.z + edge - 1) / edge;
  const Mapping m = MappingOf(original, reconstruction);
  BlockErrorSummary out;
  out.edge = edge;
  out.bound = bound;
  // The worst blocks so far: a min-heap on the error, at most `worst` long.
  struct Candidate {
    double err;
    int64_t t, block, voxel;
  };
  auto lighter = [](const Candidate& x, const Candidate& y) { return x.err > y.err; };
  std::vector<Candidate> heap;
  const size_t nb = static_cast<size_t>(nx * ny * nz);
  constexpr double kLowest = -std::numeric_limits<double>::infinity();
  std::vector<double> block_max(nb), brightest_a(nb), brightest_b(nb);
  std::vector<int64_t> block_voxel(nb);
  for (int64_t t = 0; t < d.t; ++t) {
    std::fill(block_max.begin(), block_max.end(), -1.0);
    std::fill(brightest_a.begin(), brightest_a.end(), kLowest);
    std::fill(brightest_b.begin(), brightest_b.end(), kLowest);
    WithFrames(original, reconstruction, t, [&](auto av, auto bv) {
      int64_t i = 0;
      for (int64_t z = 0; z < d.z; ++z)
        for (int64_t y = 0; y < d.y; ++y) {
          const int64_t row = ((z / edge) * ny + y / edge) * nx;
          for (int64_t x = 0; x < d.x; ++x, ++i) {
            const double a = static_cast<double>(av[i]);
            const double b = Mapped(bv[i], m);
            double e = std::abs(a - b);
            if (!std::isfinite(e)) e = std::numeric_limits<double>::infinity();
            const int64_t bi = row + x / edge;
            if (e > block_max[bi]) {
              block_max[bi] = e;
              block_voxel[bi] = i;
            }
            brightest_a[bi] = std::max(brightest_a[bi], a);
            if (!std::isnan(b)) brightest_b[bi] = std::max(brightest_b[bi], b);
          }
        }
    });
    for (int64_t bz = 0; bz < nz; ++bz)
      for (int64_t by = 0; by < ny; ++by)
        for (int64_t bx = 0; bx < nx; ++bx) {
          double around = kLowest;
          for (int64_t z = std::max<int64_t>(0, bz - 1); z <= std::min(nz - 1, bz + 1); ++z)
            for (int64_t y = std::max<int64_t>(0, by - 1); y <= std::min(ny - 1, by + 1); ++y)
              for (int64_t x = std::max<int64_t>(0, bx - 1); x <= std::min(nx - 1, bx + 1); ++x) {
                around = std::max(around, brightest_a[(z * ny + y) * nx + x]);
              }
          const double above = brightest_b[(bz * ny + by) * nx + bx] - around;
          out.bright_over_bound += above > bound;
          out.bright_over_half_bound += above > bound / 2;
        }
    for (int64_t bi = 0; bi < static_cast<int64_t>(nb); ++bi) {
      ++out.blocks;
      out.over_bound += block_max[bi] > bound;
      if (worst <= 0) continue;
      if (static_cast<int>(heap.size()) < worst) {
        heap.push_back({block_max[bi], t, bi, block_voxel[bi]});
        std::push_heap(heap.begin(), heap.end(), lighter);
      } else if (block_max[bi] > heap.front().err) {
        std::pop_heap(heap.begin(), heap.end(), lighter);
        heap.back() = {block_max[bi], t, bi, block_voxel[bi]};
        std::push_heap(heap.begin(), heap.end(), lighter);
      }
    }
  }
  std::sort_heap(heap.begin(), heap.end(), lighter);  // the largest error first
  for (const Candidate& c : heap) {
    BlockError b;
    b.t = c.t;
    b.block = {c.block % nx, (c.block / nx) % ny, c.block / (nx * ny)};
    b.max_abs_err = c.err;
    b.worst_voxel = {c.voxel % d.x, (c.voxel / d.x) % d.y, c.voxel / (d.x * d.y)};
    std::array<int64_t, 3> lo{}, n = {d.x, d.y, d.z};
    for (int a = 0; a < 3; ++a) {
      lo[a] = b.block[a] * edge;
      b.size[a] = std::min<int64_t>(edge, n[a] - lo[a]);
    }
    for (int64_t z = lo[2]; z < lo[2] + b.size[2]; ++z)
      for (int64_t y = lo[1]; y < lo[1] + b.size[1]; ++y)
        for (int64_t x = lo[0]; x < lo[0] + b.size[0]; ++x) {
          const int64_t i = (z * d.y + y) * d.x + x;
          b.original.push_back(ValueAt(original, c.t, i));
          b.reconstruction.push_back(Mapped(ValueAt(reconstruction, c.t, i), m));
        }
    out.worst.push_back(std::move(b));
  }
  return out;
}

absl::StatusOr<ImageError> CompareImages(const ImageView& ref, const ImageView& test, double threshold,
                                         int color_levels) {
  if (ref.width != test.width || ref.height != test.height || ref.channels != test.channels) {
    return absl::InvalidArgumentError(absl::StrCat("cannot compare a ", ref.width, "x", ref.height, "x",
                                                   ref.channels, " image with a ", test.width, "x",
                                                   test.height, "x", test.channels, " one"));
  }
  if (ref.channels < 1 || ref.channels > 4 || color_levels < 2) {
    return absl::InvalidArgumentError(absl::StrCat("unsupported image: ", ref.channels, " channels"));
  }
  const size_t n = static_cast<size_t>(ref.width) * ref.height;
  if (ref.pixels.size() < n * ref.channels || test.pixels.size() < n * test.channels) {
    return absl::InvalidArgumentError("image buffer smaller than its size says");
  }
  const int colour = ref.channels >= 3 ? 3 : 1;  // channels compared (alpha skipped)
  double sum_d = 0, sum_h = 0, sum_sq = 0, max_abs = 0;
  for (size_t i = 0; i < n; ++i) {
    double d = 0;
    for (int c = 0; c < colour; ++c) {
      const double diff = std::abs(static_cast<double>(ref.pixels[i * ref.channels + c]) -
                                   static_cast<double>(test.pixels[i * test.channels + c]));
      d += diff;
      sum_sq += diff * diff;
      max_abs = std::max(max_abs, diff);
    }
    // Eq. 2.9: the mean over r, g, b; a grey pixel has r = g = b.
    d /= colour;
    sum_d += d;
    sum_h += std::max(0.0, d - threshold);  // eq. 2.10
  }
  ImageError e;
  e.e_a = sum_d / (color_levels - 1);
  e.e_t = sum_h / (color_levels - 1);
  e.max_abs_err = max_abs;
  e.psnr_db = Psnr(n > 0 ? sum_sq / static_cast<double>(n * colour) : 0, color_levels - 1);
  return e;
}

}  // namespace voxcast
