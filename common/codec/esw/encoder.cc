#include "common/codec/esw/encoder.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>

#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "common/codec/container/container.h"
#include "common/codec/container/unit_io.h"
#include "common/codec/esw/brick_codec.h"
#include "common/codec/esw/codebook.h"

namespace voxcast::esw {
namespace {

using Clock = std::chrono::steady_clock;
double Since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

int WidthFor(int64_t span) {  // 8, 12 or 16 bits for values 0..span
  if (span < (1 << 8)) return 8;
  if (span < (1 << 12)) return 12;
  return 16;
}

// What the encoder decided for one cube.
struct CubeCode {
  CubeKind kind = CubeKind::kMean;
  std::array<int8_t, 3> d = {0, 0, 0};
  int32_t mean = 0;     // stored value (before mean_offset)
  int32_t slot = -1;    // row in the index tables (Type 2)
  std::array<int8_t, kCubeVoxels> correction{};  // kCorrected
};

struct FrameWork {
  std::vector<CubeCode> cubes;
  std::vector<float> level1, level2;  // training vectors, one row per Type 2 cube
  std::vector<float> mean_delta;      // per Type 2 cube: its mean minus the stored mean
  std::vector<uint32_t> index2;
  std::array<std::vector<uint32_t>, kMaxStages> index1;
};

void QuantizeCodebook(const Codebook& cb, int frac_bits, int32_t bound, std::vector<int32_t>& out) {
  out.resize(cb.codewords.size());
  const double scale = std::ldexp(1.0, frac_bits);
  for (size_t i = 0; i < cb.codewords.size(); ++i) {
    const double v = std::nearbyint(cb.codewords[i] * scale);
    out[i] = static_cast<int32_t>(std::clamp<double>(v, -bound, bound));
  }
}

std::string SerializeBrick(const FrameCoding& f, const BrickCubes& bc, const CubeGrid& grid, const FrameWork& w,
                           const Study& study, int64_t t, const FrameCodebooks& cb) {
  const int n = bc.count();
  BitWriter out;
  auto cube_index = [&](int i) {
    const int q = i % bc.nx, j = (i / bc.nx) % bc.ny, k = i / (bc.nx * bc.ny);
    return ((bc.cz0 + k) * grid.ny + (bc.cy0 + j)) * grid.nx + (bc.cx0 + q);
  };
  for (int i = 0; i < n; ++i) out.Put(static_cast<uint32_t>(w.cubes[cube_index(i)].kind), 2);
  out.AlignToByte();
  if (f.kind == FrameKind::kPredicted) {
    for (int i = 0; i < n; ++i) {
      const auto& d = w.cubes[cube_index(i)].d;
      out.Put(static_cast<uint32_t>(d[0] & 15) | static_cast<uint32_t>(d[1] & 15) << 4 |
                  static_cast<uint32_t>(d[2] & 15) << 8,
              12);
    }
    out.AlignToByte();
  }
  for (int i = 0; i < n; ++i) {
    const int64_t ci = cube_index(i);
    const CubeCode& c = w.cubes[ci];
    if (c.kind == CubeKind::kRaw) {
      const int q = i % bc.nx, j = (i / bc.nx) % bc.ny, k = i / (bc.nx * bc.ny);
      const Cube v = ExtractCube(study, t, bc.cx0 + q, bc.cy0 + j, bc.cz0 + k);
      for (float x : v) out.Put(static_cast<uint32_t>(static_cast<int32_t>(x) - f.mean_offset), f.mean_bits);
    } else {
      out.Put(static_cast<uint32_t>(c.mean - f.mean_offset), f.mean_bits);
      if (c.kind == CubeKind::kVq || c.kind == CubeKind::kCorrected) {
        out.Put(w.index2[c.slot], f.index_bits);
        for (int s = 0; s < f.stages; ++s) out.Put(w.index1[s][c.slot], f.index_bits);
      }
    }
    if (f.byte_aligned) out.AlignToByte();
  }
  out.AlignToByte();
  // Corrections as bytes: mostly 0 and +-1, which the zstd stage codes in a bit or two.
  for (int i = 0; i < n; ++i) {
    const CubeCode& c = w.cubes[cube_index(i)];
    if (c.kind != CubeKind::kCorrected) continue;
    out.bytes().append(reinterpret_cast<const char*>(c.correction.data()), kCubeVoxels);
  }
  return std::move(out.bytes());
}

absl::Status CheckOptions(const Study& s, const EswOptions& o) {
  if (s.type() == VoxelType::kF32) {
    return absl::InvalidArgumentError("ESW codes 8- to 16-bit integer voxels; this study holds float32");
  }
  if (o.codebook_bits < 1 || o.codebook_bits > 16) return absl::InvalidArgumentError("--codebook-bits must be 1..16");
  if (!(o.theta1 >= 0) || !(o.theta2 >= 0) || !std::isfinite(o.theta1) || !std::isfinite(o.theta2)) {
    return absl::InvalidArgumentError("--theta1/--theta2 must be finite and >= 0");
  }
  if (o.gop < 1 || o.gop > static_cast<int>(kMaxChain) + 1) {
    return absl::InvalidArgumentError(absl::StrCat("--gop must be 1..", kMaxChain + 1));
  }
  if (o.window < 0 || o.window > kMaxWindow) return absl::InvalidArgumentError("--window must be 0..7");
  if (o.refine < 0 || o.refine > 50) return absl::InvalidArgumentError("--refine must be 0..50");
  if (o.stages < 1 || o.stages > kMaxStages) return absl::InvalidArgumentError("--stages must be 1..3");
  if (!(o.cubes_per_codeword >= 1)) return absl::InvalidArgumentError("cubes_per_codeword must be >= 1");
  if (!std::isfinite(o.max_error)) return absl::InvalidArgumentError("--max-error must be a finite number");
  return ValidateGeometry(s, "ESW encode");
}

// Adds frame `t`'s reconstruction error (against the source) to the running sums the
// progress callback reports. Only called when there is a callback.
template <typename T>
void AccumulateError(std::span<const T> source, const std::vector<int32_t>& recon, double& sse, double& max_err) {
  for (size_t i = 0; i < source.size(); ++i) {
    const double e = static_cast<double>(source[i]) - recon[i];
    sse += e * e;
    max_err = std::max(max_err, std::abs(e));
  }
}

}  // namespace

absl::StatusOr<EswEncodeStats> EncodeEsw(const Study& study, const EswOptions& o, std::string& out) {
  VOXCAST_RETURN_IF_ERROR(CheckOptions(study, o));
  const auto t_start = Clock::now();
  const Dims& dims = study.dims();
  Dims frame_dims = dims;
  frame_dims.t = 1;
  const CubeGrid grid(dims);
  const BrickGrid bgrid(dims);
  EswEncodeStats stats;

  EswIndex index;
  index.flags = o.zstd ? kFlagZstd : 0;
  index.dims = dims;
  index.type = study.type();
  const int container_bits = static_cast<int>(8 * VoxelSize(study.type()));
  index.bits_stored = static_cast<uint8_t>(std::clamp(study.bits_stored, 1, container_bits));
  const auto [vmin, vmax] = study.StoredRange();
  index.clamp_lo = static_cast<int32_t>(vmin);
  index.clamp_hi = static_cast<int32_t>(vmax);

  // The mean field (§3.5, Fig. 3.8): 8, 12 or 16 bits by the data's bit depth, offset so a
  // signed type's range starts at 0; compact: the width of the actual range.
  int mean_bits;
  int32_t mean_offset;
  if (o.compact) {
    mean_offset = index.clamp_lo;
    mean_bits = WidthFor(static_cast<int64_t>(index.clamp_hi) - index.clamp_lo);
  } else {
    const bool is_signed = study.type() == VoxelType::kI16;
    mean_bits = WidthFor((int64_t{1} << index.bits_stored) - 1);
    mean_offset = is_signed ? -(1 << (mean_bits - 1)) : 0;
    if (index.clamp_lo < mean_offset || index.clamp_hi > mean_offset + (int64_t{1} << mean_bits) - 1) {
      // Values beyond bits_stored: fall back to the container's full width.
      mean_bits = 16;
      mean_offset = is_signed ? -32768 : 0;
    }
  }

  out.clear();
  out += container::SerializeHeader(kEswFormat, index.flags);
  container::UnitWriter units(out, o.zstd, o.zstd_level);
  VOXCAST_ASSIGN_OR_RETURN(index.metadata, units.Write(MetadataJson(study)));

  // The reconstructed previous frame: as a Study for motion search and as int32 for the
  // decoder's prediction.
  VOXCAST_ASSIGN_OR_RETURN(Study recon, Study::Create(frame_dims, study.type()));
  Region recon_values;
  recon_values.box = WholeFrame(dims);
  recon_values.voxels.assign(static_cast<size_t>(dims.VoxelsPerFrame()), 0);
  Region previous;
  // The shared-codebook mode's books of the current key-frame interval.
  const bool shared = o.share_codebooks && o.motion && dims.t > 1;
  std::vector<Codebook> gop_books;
  FrameCodebooks gop_cb;
  FrameCoding gop_coding;
  // Running error of the frames coded so far, for the progress callback.
  double sse = 0, max_err = 0;
  // Progress inside frame t, `within` of it done (0..1): the frames before t and their error.
  // A study of one frame (every 3-D study) would otherwise report nothing until its end.
  // Stages as shares of a frame: classification (and motion search) to 0.3, codebooks to
  // 0.6, bricks to 1. False: the caller cancelled.
  auto within_frame = [&](int64_t t, double within) {
    if (!o.progress) return true;
    EncodeProgress p;
    p.frames_done = t;
    p.fraction = (static_cast<double>(t) + std::clamp(within, 0.0, 0.999)) / static_cast<double>(dims.t);
    p.bytes_in = static_cast<uint64_t>(p.fraction * static_cast<double>(study.TotalBytes()));
    p.bytes_out = out.size();
    const double peak = vmax > vmin ? vmax - vmin : 1.0;
    const double mse = t > 0 ? sse / (static_cast<double>(t) * static_cast<double>(dims.VoxelsPerFrame())) : 0;
    p.psnr_range_db = mse > 0 ? 10.0 * std::log10(peak * peak / mse) : std::numeric_limits<double>::infinity();
    p.max_abs_err = max_err;
    return o.progress(p);
  };
  auto cancelled_in = [&](int64_t t) {
    return absl::CancelledError(absl::StrCat("ESW encode cancelled in frame ", t + 1, " of ", dims.t));
  };

  for (int64_t t = 0; t < dims.t; ++t) {
    const auto t_frame = Clock::now();
    EswFrameStats fs;
    FrameCoding f;
    const bool predicted = o.motion && dims.t > 1 && t % o.gop != 0;
    f.kind = predicted ? FrameKind::kPredicted : FrameKind::kKey;
    f.reference = predicted ? static_cast<int32_t>(t - 1) : -1;
    f.mean_bits = static_cast<uint8_t>(mean_bits);
    f.mean_offset = mean_offset;
    f.stages = static_cast<uint8_t>(o.stages);
    f.byte_aligned = o.compact ? 0 : 1;
    f.window = static_cast<uint8_t>(o.window);
    f.theta = static_cast<float>(predicted ? o.theta2 : o.theta1);
    f.search = static_cast<uint8_t>(o.search);
    f.measure = static_cast<uint8_t>(o.measure);
    if (o.max_error >= 0) {
      f.correction_step = static_cast<uint16_t>(std::min(65535.0, 2 * std::floor(o.max_error) + 1));
    }
    fs.kind = f.kind;
    if (predicted) {
      // The last reconstruction becomes this frame's reference; the buffer it leaves is
      // overwritten whole, brick by brick, below.
      std::swap(previous, recon_values);
      if (recon_values.voxels.size() != previous.voxels.size()) {
        recon_values.box = previous.box;
        recon_values.voxels.assign(previous.voxels.size(), 0);
      }
    }

    // 1. Classify every cube and collect the training vectors (§3.3; §3.4 for predicted).
    FrameWork w;
    w.cubes.resize(grid.count());
    const double theta = predicted ? o.theta2 : o.theta1;
    double points = 0;
    const auto t_search = Clock::now();
    int64_t ci = 0;
    for (int64_t cz = 0; cz < grid.nz; ++cz) {
      if (!within_frame(t, 0.3 * static_cast<double>(cz) / static_cast<double>(grid.nz))) return cancelled_in(t);
      for (int64_t cy = 0; cy < grid.ny; ++cy)
        for (int64_t cx = 0; cx < grid.nx; ++cx, ++ci) {
          CubeCode& c = w.cubes[ci];
          const Cube cur = ExtractCube(study, t, cx, cy, cz);
          double sum = 0;
          for (float v : cur) sum += v;
          c.mean = std::clamp(static_cast<int32_t>(std::lrint(sum / kCubeVoxels)), index.clamp_lo, index.clamp_hi);
          Cube residual = cur;
          double variance;
          if (predicted) {
            const MotionVector mv = MotionSearch(o.search, recon, 0, cur, cx * kCubeEdge, cy * kCubeEdge,
                                                 cz * kCubeEdge, o.window, o.measure);
            points += mv.search_points;
            c.d = {static_cast<int8_t>(mv.d[0]), static_cast<int8_t>(mv.d[1]), static_cast<int8_t>(mv.d[2])};
            const Cube pred = ExtractBlock(recon, 0, cx * kCubeEdge + mv.d[0], cy * kCubeEdge + mv.d[1],
                                           cz * kCubeEdge + mv.d[2]);
            for (int v = 0; v < kCubeVoxels; ++v) residual[v] = cur[v] - pred[v];
            variance = Variance(residual);  // = VOR of the chosen vector
          } else {
            variance = Variance(cur);
          }
          if (variance < theta) continue;  // Type 1: the mean alone
          c.kind = CubeKind::kVq;
          c.slot = static_cast<int32_t>(w.index2.size());
          w.index2.push_back(0);
          const MeanPyramid p = Decompose(residual);
          w.mean_delta.push_back(static_cast<float>(predicted ? 0.0 : p.mean - c.mean));
          w.level2.insert(w.level2.end(), p.level2.begin(), p.level2.end());
          w.level1.insert(w.level1.end(), p.level1.begin(), p.level1.end());
        }
    }
    fs.search_s = Since(t_search);
    if (!within_frame(t, 0.3)) return cancelled_in(t);
    if (o.keep_vectors && predicted) {
      fs.vectors.reserve(w.cubes.size());
      for (const CubeCode& c : w.cubes) fs.vectors.push_back(c.d);
    }
    fs.search_points = predicted ? points / static_cast<double>(grid.count()) : 0;
    const int64_t type2 = static_cast<int64_t>(w.index2.size());

    // 2. Codebooks: PCA splitting + LBG (§3.3), then residual stages. In the shared mode a
    //    key frame trains one set for its whole key-frame interval, on its own vectors and
    //    on the residuals of the predicted frames after it (predicted open loop, from the
    //    source frames); the predicted frames then only look up their nearest codewords.
    const auto t_train = Clock::now();
    const bool use_gop_books = shared && predicted && !gop_books.empty();
    std::vector<Codebook> own_books;  // level 2, then one level 1 per stage
    const std::vector<Codebook>& books = use_gop_books ? gop_books : own_books;
    FrameCodebooks own_cb;
    if (use_gop_books) {
      f.frac_bits = gop_coding.frac_bits;
      f.level2_size = gop_coding.level2_size;
      f.level1_size = gop_coding.level1_size;
      for (int64_t r = 0; r < type2; ++r) {
        w.index2[r] = static_cast<uint32_t>(NearestCodeword(books[0], &w.level2[r * kLevel2Size]));
        float* x = &w.level1[r * kCubeVoxels];
        if (o.stages > 1) {
          const float* cw = books[0][static_cast<int>(w.index2[r])];
          for (int v = 0; v < kCubeVoxels; ++v) x[v] += w.mean_delta[r] + w.level2[r * kLevel2Size + OctantOf(v)] - cw[OctantOf(v)];
        }
        for (int s = 0; s < o.stages; ++s) {
          const int j = NearestCodeword(books[1 + s], x);
          w.index1[s].push_back(static_cast<uint32_t>(j));
          for (int v = 0; v < kCubeVoxels; ++v) x[v] -= books[1 + s][j][v];
        }
      }
    } else {
      std::vector<float> l2 = std::move(w.level2), residual = std::move(w.level1), delta = w.mean_delta;
      if (shared && !predicted) {
        for (int64_t tt = t + 1; tt < std::min<int64_t>(t + o.gop, dims.t); ++tt) {
          int64_t k = 0;
          for (int64_t cz = 0; cz < grid.nz; ++cz)
            for (int64_t cy = 0; cy < grid.ny; ++cy)
              for (int64_t cx = 0; cx < grid.nx; ++cx, ++k) {
                const Cube cur = ExtractCube(study, tt, cx, cy, cz);
                const MotionVector mv = MotionSearch(o.search, study, tt - 1, cur, cx * kCubeEdge, cy * kCubeEdge,
                                                     cz * kCubeEdge, o.window, o.measure);
                const Cube pred = ExtractBlock(study, tt - 1, cx * kCubeEdge + mv.d[0], cy * kCubeEdge + mv.d[1],
                                               cz * kCubeEdge + mv.d[2]);
                Cube r;
                for (int v = 0; v < kCubeVoxels; ++v) r[v] = cur[v] - pred[v];
                if (Variance(r) < o.theta2) continue;
                const MeanPyramid p = Decompose(r);
                l2.insert(l2.end(), p.level2.begin(), p.level2.end());
                residual.insert(residual.end(), p.level1.begin(), p.level1.end());
                delta.push_back(0);
              }
        }
      }
      const int64_t rows = static_cast<int64_t>(delta.size());
      const int64_t cap = std::max<int64_t>(1, static_cast<int64_t>(rows / o.cubes_per_codeword));
      const int size = static_cast<int>(std::min<int64_t>(int64_t{1} << o.codebook_bits, cap));
      if (rows > 0) {
        VOXCAST_ASSIGN_OR_RETURN(auto t2, TrainCodebook(l2, kLevel2Size, {.size = size, .lbg_iterations = o.refine}));
        own_books.push_back(std::move(t2.codebook));
        if (o.stages > 1) {
          // Residual-stages mode: the level-1 codebooks code what the stored mean and the
          // level-2 codeword leave, not the ideal level-1 residual (the thesis's levels are
          // quantized independently, so level-2 and mean-rounding errors stay in the cube).
          const Codebook& q2 = own_books[0];
          for (int64_t r = 0; r < rows; ++r) {
            const float* cw = q2[static_cast<int>(t2.assignment[r])];
            for (int v = 0; v < kCubeVoxels; ++v) {
              const int oct = OctantOf(v);
              residual[r * kCubeVoxels + v] += delta[r] + l2[r * kLevel2Size + oct] - cw[oct];
            }
          }
        }
        t2.assignment.resize(type2);  // this frame's rows come first
        w.index2 = std::move(t2.assignment);
        for (int s = 0; s < o.stages; ++s) {
          VOXCAST_ASSIGN_OR_RETURN(auto t1,
                                   TrainCodebook(residual, kCubeVoxels, {.size = size, .lbg_iterations = o.refine}));
          if (s + 1 < o.stages) {
            for (int64_t r = 0; r < rows; ++r) {
              const float* cw = t1.codebook[static_cast<int>(t1.assignment[r])];
              for (int v = 0; v < kCubeVoxels; ++v) residual[r * kCubeVoxels + v] -= cw[v];
            }
          }
          t1.assignment.resize(type2);
          w.index1[s] = std::move(t1.assignment);
          own_books.push_back(std::move(t1.codebook));
        }
        // Fixed point: the finest scale at which every codeword still fits 16 bits.
        float peak = 0;
        for (const Codebook& b : own_books)
          for (float v : b.codewords) peak = std::max(peak, std::abs(v));
        int frac = 0;
        while (frac < 8 && std::ldexp(static_cast<double>(peak), frac + 1) <= 32767.0) ++frac;
        f.frac_bits = static_cast<uint8_t>(frac);
        f.level2_size = static_cast<uint32_t>(own_books[0].size());
        for (int s = 0; s < o.stages; ++s) f.level1_size[s] = static_cast<uint32_t>(own_books[1 + s].size());
      } else {
        w.index2.clear();
        for (int s = 0; s < o.stages; ++s) w.index1[s].clear();
      }
      w.level2 = std::move(l2);  // the max-error pass reads this frame's rows
    }
    uint32_t largest = f.level2_size;
    for (uint32_t s : f.level1_size) largest = std::max(largest, s);
    f.index_bits = static_cast<uint8_t>(largest <= 256 ? 8 : largest <= 4096 ? 12 : 16);
    const int32_t bound = (1 << (18 + f.frac_bits)) - 1;
    if (!use_gop_books) {
      own_cb.frac_bits = f.frac_bits;
      if (!own_books.empty()) {
        QuantizeCodebook(own_books[0], f.frac_bits, bound, own_cb.level2);
        for (int s = 0; s < o.stages; ++s) QuantizeCodebook(own_books[1 + s], f.frac_bits, bound, own_cb.level1[s]);
      }
    }
    const FrameCodebooks& cb = use_gop_books ? gop_cb : own_cb;
    fs.train_s = Since(t_train);
    if (!within_frame(t, 0.6)) return cancelled_in(t);
    fs.level2_size = f.level2_size;
    fs.level1_size = f.level1_size[0];
    std::string cb_raw;
    if (use_gop_books) {
      f.codebooks = gop_coding.codebooks;  // the key frame's unit, stored once
    } else {
      cb_raw = SerializeCodebooks(f, cb);
      VOXCAST_ASSIGN_OR_RETURN(f.codebooks, units.Write(cb_raw));
      fs.codebook_bytes = f.codebooks.stored_bytes;
    }
    if (shared && !predicted) {  // copies: this frame still codes with its own
      gop_books = own_books;
      gop_cb = own_cb;
      gop_coding = f;
    }

    // 3. Bricks: serialize, decode back (the decoder's own arithmetic), and under a
    //    maximum-error bound re-code the cubes that miss it.
    DecodeContext ctx;
    ctx.coding = &f;
    ctx.codebooks = &cb;
    ctx.reference = predicted ? &previous : nullptr;
    ctx.dims = dims;
    ctx.lo = index.clamp_lo;
    ctx.hi = index.clamp_hi;
    f.bricks.resize(bgrid.count());
    int64_t b = 0;
    for (int64_t bz = 0; bz < bgrid.nz; ++bz)
      for (int64_t by = 0; by < bgrid.ny; ++by)
        for (int64_t bx = 0; bx < bgrid.nx; ++bx, ++b) {
          if (b % 16 == 0 && !within_frame(t, 0.6 + 0.4 * static_cast<double>(b) / static_cast<double>(bgrid.count()))) {
            return cancelled_in(t);
          }
          const BrickCubes bc = CubesOfBrick(dims, bx, by, bz);
          const std::string what = absl::StrCat("frame ", t, " brick ", b);
          std::string raw = SerializeBrick(f, bc, grid, w, study, t, cb);
          VOXCAST_ASSIGN_OR_RETURN(ParsedBrick parsed, ParseBrick(f, dims, bx, by, bz, raw, what));
          if (o.max_error >= 0) {
            for (int round = 0; round < 4; ++round) {
              bool changed = false;
              int32_t got[kCubeVoxels];
              for (int i = 0; i < bc.count(); ++i) {
                const int q = i % bc.nx, j = (i / bc.nx) % bc.ny, k = i / (bc.nx * bc.ny);
                const int64_t cx = bc.cx0 + q, cy = bc.cy0 + j, cz = bc.cz0 + k;
                const Cube want = ExtractCube(study, t, cx, cy, cz);
                DecodeCube(ctx, parsed, i, got);
                double worst = 0;
                for (int z = 0; z < kCubeEdge; ++z)
                  for (int y = 0; y < kCubeEdge; ++y)
                    for (int x = 0; x < kCubeEdge; ++x) {
                      if (cx * kCubeEdge + x >= dims.x || cy * kCubeEdge + y >= dims.y || cz * kCubeEdge + z >= dims.z)
                        continue;  // padding is never shown
                      const int v = (z * kCubeEdge + y) * kCubeEdge + x;
                      worst = std::max(worst, std::abs(static_cast<double>(got[v]) - want[v]));
                    }
                if (worst <= o.max_error) continue;
                CubeCode& c = w.cubes[(cz * grid.ny + cy) * grid.nx + cx];
                changed = true;
                ++fs.recoded;
                if (c.kind == CubeKind::kVq) {
                  // Residual correction: what is left, quantized with step 2E + 1, so every
                  // voxel lands within E (integer data).
                  int peak = 0;
                  for (int v = 0; v < kCubeVoxels; ++v) {
                    const int z = v / 16, y = (v / 4) % 4, x = v % 4;
                    const bool inside =
                        cx * kCubeEdge + x < dims.x && cy * kCubeEdge + y < dims.y && cz * kCubeEdge + z < dims.z;
                    const double err = want[v] - got[v];
                    const int q = inside ? static_cast<int>(std::lrint(err / f.correction_step)) : 0;
                    c.correction[v] = static_cast<int8_t>(std::clamp(q, -127, 127));
                    peak = std::max(peak, std::abs(q));
                  }
                  if (peak <= 127) {  // beyond int8: raw
                    c.kind = CubeKind::kCorrected;
                    continue;
                  }
                  c.kind = CubeKind::kRaw;
                  continue;
                }
                if (c.kind == CubeKind::kMean && f.level2_size > 0) {
                  // Type 1 -> Type 2 with the nearest codewords of this frame's books.
                  Cube residual = want;
                  if (predicted) {
                    const Cube pred = ExtractBlock(recon, 0, cx * kCubeEdge + c.d[0], cy * kCubeEdge + c.d[1],
                                                   cz * kCubeEdge + c.d[2]);
                    for (int v = 0; v < kCubeVoxels; ++v) residual[v] -= pred[v];
                  }
                  MeanPyramid p = Decompose(residual);
                  c.kind = CubeKind::kVq;
                  c.slot = static_cast<int32_t>(w.index2.size());
                  w.index2.push_back(static_cast<uint32_t>(NearestCodeword(books[0], p.level2.data())));
                  for (int s = 0; s < o.stages; ++s) {
                    const int n = NearestCodeword(books[1 + s], p.level1.data());
                    w.index1[s].push_back(static_cast<uint32_t>(n));
                    for (int v = 0; v < kCubeVoxels; ++v) p.level1[v] -= books[1 + s][n][v];
                  }
                } else {
                  c.kind = CubeKind::kRaw;
                }
              }
              if (!changed) break;
              raw = SerializeBrick(f, bc, grid, w, study, t, cb);
              VOXCAST_ASSIGN_OR_RETURN(parsed, ParseBrick(f, dims, bx, by, bz, raw, what));
            }
          }
          fs.type1 += parsed.type1;
          fs.type2 += parsed.type2;
          fs.raw += parsed.raw;
          fs.corrected += parsed.corrected;
          fs.raw_bytes += raw.size();
          VOXCAST_ASSIGN_OR_RETURN(f.bricks[b], units.Write(raw));
          fs.bytes += f.bricks[b].stored_bytes;
          DecodeBrickInto<int32_t>(ctx, parsed, WholeFrame(dims), recon_values.voxels.data(), recon_values.box);
        }
    if (!use_gop_books) fs.bytes += f.codebooks.stored_bytes;
    fs.raw_bytes += cb_raw.size();

    // 4. The reconstruction becomes the next frame's reference.
    switch (study.type()) {
      case VoxelType::kU8: std::copy(recon_values.voxels.begin(), recon_values.voxels.end(), recon.Frame<uint8_t>(0).begin()); break;
      case VoxelType::kI16: std::copy(recon_values.voxels.begin(), recon_values.voxels.end(), recon.Frame<int16_t>(0).begin()); break;
      case VoxelType::kU16: std::copy(recon_values.voxels.begin(), recon_values.voxels.end(), recon.Frame<uint16_t>(0).begin()); break;
      case VoxelType::kF32: break;
    }
    fs.total_s = Since(t_frame);
    index.frames.push_back(std::move(f));
    stats.frames.push_back(fs);

    if (o.progress) {
      switch (study.type()) {
        case VoxelType::kU8: AccumulateError(study.Frame<uint8_t>(t), recon_values.voxels, sse, max_err); break;
        case VoxelType::kI16: AccumulateError(study.Frame<int16_t>(t), recon_values.voxels, sse, max_err); break;
        case VoxelType::kU16: AccumulateError(study.Frame<uint16_t>(t), recon_values.voxels, sse, max_err); break;
        case VoxelType::kF32: break;
      }
      EncodeProgress p;
      p.frames_done = t + 1;
      p.fraction = static_cast<double>(t + 1) / static_cast<double>(dims.t);
      p.bytes_in = static_cast<uint64_t>(t + 1) * study.FrameBytes();
      p.bytes_out = out.size();
      // Peak as in common/metrics (DESIGN.md): max - min of the study, 1 for a constant one.
      const double peak = vmax > vmin ? vmax - vmin : 1.0;
      const double mse = sse / (static_cast<double>(t + 1) * static_cast<double>(dims.VoxelsPerFrame()));
      p.psnr_range_db = mse > 0 ? 10.0 * std::log10(peak * peak / mse) : std::numeric_limits<double>::infinity();
      p.max_abs_err = max_err;
      if (!o.progress(p)) {
        return absl::CancelledError(absl::StrCat("ESW encode cancelled after frame ", t + 1, " of ", dims.t));
      }
    }
  }

  const std::string idx = SerializeIndex(index);
  container::AppendIndexAndFooter(kEswFormat, idx, out);
  stats.bytes = out.size();
  stats.raw_bytes = kHeaderBytes + index.metadata.raw_bytes + idx.size() + kFooterBytes;
  for (const auto& f : stats.frames) stats.raw_bytes += f.raw_bytes;
  stats.encode_s = Since(t_start);
  return stats;
}

absl::StatusOr<EswEncodeStats> EncodeEswFile(const Study& study, const EswOptions& options, const std::string& path) {
  std::string bytes;
  VOXCAST_ASSIGN_OR_RETURN(EswEncodeStats stats, EncodeEsw(study, options, bytes));
  VOXCAST_RETURN_IF_ERROR(WriteFileAtomically(path, bytes));
  return stats;
}

}  // namespace voxcast::esw
