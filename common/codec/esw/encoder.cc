#include "common/codec/esw/encoder.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <limits>
#include <tuple>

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

// MaxErrorBound for a study whose stored values span lo..hi.
double BoundForRange(const EswOptions& o, double lo, double hi) {
  if (o.max_error >= 0) return o.max_error;
  if (!(o.max_error_of_range > 0)) return -1;
  return std::max(1.0, std::floor(o.max_error_of_range * (hi - lo)));
}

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
  if (!(o.max_error_of_range >= 0 && o.max_error_of_range <= 1)) {
    return absl::InvalidArgumentError("max_error_of_range must be in 0..1");
  }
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

// One frame's coding in progress: what §3.3-3.5 decided for it and the codebooks it codes
// with (its own, or in the shared mode those of its key-frame interval).
struct FrameState {
  int64_t t = 0;
  bool predicted = false;
  FrameCoding f;
  EswFrameStats fs;
  FrameWork w;
  bool use_gop_books = false;
  std::vector<Codebook> own_books;  // level 2, then one level 1 per stage
  FrameCodebooks own_cb;
  std::string cb_raw;  // the codebook unit before zstd; empty when the key frame's is used
  const std::vector<Codebook>* books = nullptr;
  const FrameCodebooks* cb = nullptr;
};

// One encode, frame by frame; each method is a stage of the thesis's scheme (Fig. 3.1).
class EswEncoder {
 public:
  EswEncoder(const Study& study, const EswOptions& o, std::string& out)
      : study_(study), o_(o), dims_(study.dims()), grid_(dims_), bgrid_(dims_), out_(out), units_(out, o.zstd, o.zstd_level) {}

  absl::Status Start();
  absl::Status EncodeFrame(int64_t t);
  EswEncodeStats Finish(Clock::time_point t_start);

 private:
  void ChooseMeanField();
  FrameState BeginFrame(int64_t t);
  absl::Status ClassifyCubes(FrameState& fr);
  void LookUpGopCodebooks(FrameState& fr);
  void AddGopResiduals(int64_t t, std::vector<float>& l2, std::vector<float>& residual, std::vector<float>& delta) const;
  absl::Status TrainOwnCodebooks(FrameState& fr);
  void StoreCodebooks(FrameState& fr);
  absl::Status CodeBricks(FrameState& fr);
  absl::Status CodeBrick(FrameState& fr, const DecodeContext& ctx, int64_t bx, int64_t by, int64_t bz, int64_t b);
  bool CorrectMaxError(FrameState& fr, const DecodeContext& ctx, const BrickCubes& bc, const ParsedBrick& parsed);
  void RecodeCube(FrameState& fr, int64_t cx, int64_t cy, int64_t cz, const Cube& want, const int32_t* got);
  void EndFrame(FrameState& fr, Clock::time_point t_frame);
  absl::Status ReportFrameDone(int64_t t);
  bool WithinFrame(int64_t t, double within) const;
  absl::Status CancelledIn(int64_t t) const {
    return absl::CancelledError(absl::StrCat("ESW encode cancelled in frame ", t + 1, " of ", dims_.t));
  }
  double Psnr(double mse) const;

  const Study& study_;
  const EswOptions& o_;
  const Dims dims_;
  const CubeGrid grid_;
  const BrickGrid bgrid_;
  std::string& out_;
  container::UnitWriter units_;
  EswIndex index_;
  double vmin_ = 0, vmax_ = 0;
  double max_error_ = -1;  // MaxErrorBound: -1 for none
  int mean_bits_ = 16;
  int32_t mean_offset_ = 0;
  // The reconstructed previous frame: as a Study for motion search and as int32 for the
  // decoder's prediction.
  Study recon_;
  Region recon_values_, previous_;
  // The shared-codebook mode's books of the current key-frame interval.
  bool shared_ = false;
  std::vector<Codebook> gop_books_;
  FrameCodebooks gop_cb_;
  FrameCoding gop_coding_;
  // Running error of the frames coded so far, for the progress callback.
  double sse_ = 0, max_err_ = 0;
  EswEncodeStats stats_;
};

// The index's fixed fields, the mean field's width, the header and the metadata unit.
absl::Status EswEncoder::Start() {
  index_.flags = o_.zstd ? kFlagZstd : 0;
  index_.dims = dims_;
  index_.type = study_.type();
  const int container_bits = static_cast<int>(8 * VoxelSize(study_.type()));
  index_.bits_stored = static_cast<uint8_t>(std::clamp(study_.bits_stored, 1, container_bits));
  std::tie(vmin_, vmax_) = study_.StoredRange();
  max_error_ = BoundForRange(o_, vmin_, vmax_);
  stats_.max_error = max_error_;
  index_.clamp_lo = static_cast<int32_t>(vmin_);
  index_.clamp_hi = static_cast<int32_t>(vmax_);
  ChooseMeanField();

  out_.clear();
  out_ += container::SerializeHeader(kEswFormat, index_.flags);
  VOXCAST_ASSIGN_OR_RETURN(index_.metadata, units_.Write(MetadataJson(study_)));
  Dims frame_dims = dims_;
  frame_dims.t = 1;
  VOXCAST_ASSIGN_OR_RETURN(recon_, Study::Create(frame_dims, study_.type()));
  recon_values_.box = WholeFrame(dims_);
  recon_values_.voxels.assign(static_cast<size_t>(dims_.VoxelsPerFrame()), 0);
  shared_ = o_.share_codebooks && o_.motion && dims_.t > 1;
  return absl::OkStatus();
}

// The mean field (§3.5, Fig. 3.8): 8, 12 or 16 bits by the data's bit depth, offset so a
// signed type's range starts at 0; compact: the width of the actual range.
void EswEncoder::ChooseMeanField() {
  if (o_.compact) {
    mean_offset_ = index_.clamp_lo;
    mean_bits_ = WidthFor(static_cast<int64_t>(index_.clamp_hi) - index_.clamp_lo);
    return;
  }
  const bool is_signed = study_.type() == VoxelType::kI16;
  mean_bits_ = WidthFor((int64_t{1} << index_.bits_stored) - 1);
  mean_offset_ = is_signed ? -(1 << (mean_bits_ - 1)) : 0;
  if (index_.clamp_lo < mean_offset_ || index_.clamp_hi > mean_offset_ + (int64_t{1} << mean_bits_) - 1) {
    // Values beyond bits_stored: fall back to the container's full width.
    mean_bits_ = 16;
    mean_offset_ = is_signed ? -32768 : 0;
  }
}

// Progress inside frame t, `within` of it done (0..1): the frames before t and their error.
// A study of one frame (every 3-D study) would otherwise report nothing until its end.
// Stages as shares of a frame: classification (and motion search) to 0.3, codebooks to
// 0.6, bricks to 1. False: the caller cancelled.
bool EswEncoder::WithinFrame(int64_t t, double within) const {
  if (!o_.progress) return true;
  EncodeProgress p;
  p.frames_done = t;
  p.fraction = (static_cast<double>(t) + std::clamp(within, 0.0, 0.999)) / static_cast<double>(dims_.t);
  p.bytes_in = static_cast<uint64_t>(p.fraction * static_cast<double>(study_.TotalBytes()));
  p.bytes_out = out_.size();
  const double mse = t > 0 ? sse_ / (static_cast<double>(t) * static_cast<double>(dims_.VoxelsPerFrame())) : 0;
  p.psnr_range_db = Psnr(mse);
  p.max_abs_err = max_err_;
  return o_.progress(p);
}

// Peak as in common/metrics (DESIGN.md): max - min of the study, 1 for a constant one.
double EswEncoder::Psnr(double mse) const {
  const double peak = vmax_ > vmin_ ? vmax_ - vmin_ : 1.0;
  return mse > 0 ? 10.0 * std::log10(peak * peak / mse) : std::numeric_limits<double>::infinity();
}

// Key or predicted (§3.4): a key frame every `gop` frames, the frames between predicted
// from the previous frame's reconstruction (closed loop, Fig. 3.1).
FrameState EswEncoder::BeginFrame(int64_t t) {
  FrameState fr;
  fr.t = t;
  fr.predicted = o_.motion && dims_.t > 1 && t % o_.gop != 0;
  FrameCoding& f = fr.f;
  f.kind = fr.predicted ? FrameKind::kPredicted : FrameKind::kKey;
  f.reference = fr.predicted ? static_cast<int32_t>(t - 1) : -1;
  f.mean_bits = static_cast<uint8_t>(mean_bits_);
  f.mean_offset = mean_offset_;
  f.stages = static_cast<uint8_t>(o_.stages);
  f.byte_aligned = o_.compact ? 0 : 1;
  f.window = static_cast<uint8_t>(o_.window);
  f.theta = static_cast<float>(fr.predicted ? o_.theta2 : o_.theta1);
  f.search = static_cast<uint8_t>(o_.search);
  f.measure = static_cast<uint8_t>(o_.measure);
  if (max_error_ >= 0) {
    // Rounding to a multiple of the step leaves at most step / 2 (integer data): floor(E) + 1
    // keeps a corrected voxel within (floor(E) + 1) / 2, about half the bound (exact for
    // E < 1), 2 floor(E) + 1 within E.
    const double e = std::floor(max_error_);
    const bool half = o_.corrections == EswOptions::Corrections::kHalfBound ||
                      (o_.corrections == EswOptions::Corrections::kAuto && o_.max_error < 0);
    f.correction_step = static_cast<uint16_t>(std::min(65535.0, half ? e + 1 : 2 * e + 1));
  }
  fr.fs.kind = f.kind;
  if (fr.predicted) {
    // The last reconstruction becomes this frame's reference; the buffer it leaves is
    // overwritten whole, brick by brick, in CodeBricks.
    std::swap(previous_, recon_values_);
    if (recon_values_.voxels.size() != previous_.voxels.size()) {
      recon_values_.box = previous_.box;
      recon_values_.voxels.assign(previous_.voxels.size(), 0);
    }
  }
  return fr;
}

// Step 1: classify every cube by its variance against θ (§3.3; for predicted frames the
// variance of the motion-compensated residual, §3.4) and collect the Type 2 cubes' training
// vectors (the mean pyramid's level 2 and level 1).
absl::Status EswEncoder::ClassifyCubes(FrameState& fr) {
  const int64_t t = fr.t;
  const bool predicted = fr.predicted;
  FrameWork& w = fr.w;
  w.cubes.resize(grid_.count());
  const double theta = predicted ? o_.theta2 : o_.theta1;
  double points = 0;
  const auto t_search = Clock::now();
  int64_t ci = 0;
  for (int64_t cz = 0; cz < grid_.nz; ++cz) {
    if (!WithinFrame(t, 0.3 * static_cast<double>(cz) / static_cast<double>(grid_.nz))) return CancelledIn(t);
    for (int64_t cy = 0; cy < grid_.ny; ++cy)
      for (int64_t cx = 0; cx < grid_.nx; ++cx, ++ci) {
        CubeCode& c = w.cubes[ci];
        const Cube cur = ExtractCube(study_, t, cx, cy, cz);
        double sum = 0;
        for (float v : cur) sum += v;
        c.mean = std::clamp(static_cast<int32_t>(std::lrint(sum / kCubeVoxels)), index_.clamp_lo, index_.clamp_hi);
        Cube residual = cur;
        double variance;
        if (predicted) {
          const MotionVector mv = MotionSearch(o_.search, recon_, 0, cur, cx * kCubeEdge, cy * kCubeEdge,
                                               cz * kCubeEdge, o_.window, o_.measure);
          points += mv.search_points;
          c.d = {static_cast<int8_t>(mv.d[0]), static_cast<int8_t>(mv.d[1]), static_cast<int8_t>(mv.d[2])};
          const Cube pred = ExtractBlock(recon_, 0, cx * kCubeEdge + mv.d[0], cy * kCubeEdge + mv.d[1],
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
  fr.fs.search_s = Since(t_search);
  if (!WithinFrame(t, 0.3)) return CancelledIn(t);
  if (o_.keep_vectors && predicted) {
    fr.fs.vectors.reserve(w.cubes.size());
    for (const CubeCode& c : w.cubes) fr.fs.vectors.push_back(c.d);
  }
  fr.fs.search_points = predicted ? points / static_cast<double>(grid_.count()) : 0;
  return absl::OkStatus();
}

// Step 2, shared mode, a predicted frame: the nearest codewords of the key frame's books.
void EswEncoder::LookUpGopCodebooks(FrameState& fr) {
  FrameWork& w = fr.w;
  const std::vector<Codebook>& books = gop_books_;
  const int64_t type2 = static_cast<int64_t>(w.index2.size());
  fr.f.frac_bits = gop_coding_.frac_bits;
  fr.f.level2_size = gop_coding_.level2_size;
  fr.f.level1_size = gop_coding_.level1_size;
  for (int64_t r = 0; r < type2; ++r) {
    w.index2[r] = static_cast<uint32_t>(NearestCodeword(books[0], &w.level2[r * kLevel2Size]));
    float* x = &w.level1[r * kCubeVoxels];
    if (o_.stages > 1) {
      const float* cw = books[0][static_cast<int>(w.index2[r])];
      for (int v = 0; v < kCubeVoxels; ++v) x[v] += w.mean_delta[r] + w.level2[r * kLevel2Size + OctantOf(v)] - cw[OctantOf(v)];
    }
    for (int s = 0; s < o_.stages; ++s) {
      const int j = NearestCodeword(books[1 + s], x);
      w.index1[s].push_back(static_cast<uint32_t>(j));
      for (int v = 0; v < kCubeVoxels; ++v) x[v] -= books[1 + s][j][v];
    }
  }
}

// Shared mode, a key frame: its books also train on the residuals of the predicted frames
// of its interval, predicted open loop (§3.4 motion search on the source frames).
void EswEncoder::AddGopResiduals(int64_t t, std::vector<float>& l2, std::vector<float>& residual,
                                 std::vector<float>& delta) const {
  for (int64_t tt = t + 1; tt < std::min<int64_t>(t + o_.gop, dims_.t); ++tt) {
    for (int64_t cz = 0; cz < grid_.nz; ++cz)
      for (int64_t cy = 0; cy < grid_.ny; ++cy)
        for (int64_t cx = 0; cx < grid_.nx; ++cx) {
          const Cube cur = ExtractCube(study_, tt, cx, cy, cz);
          const MotionVector mv = MotionSearch(o_.search, study_, tt - 1, cur, cx * kCubeEdge, cy * kCubeEdge,
                                               cz * kCubeEdge, o_.window, o_.measure);
          const Cube pred = ExtractBlock(study_, tt - 1, cx * kCubeEdge + mv.d[0], cy * kCubeEdge + mv.d[1],
                                         cz * kCubeEdge + mv.d[2]);
          Cube r;
          for (int v = 0; v < kCubeVoxels; ++v) r[v] = cur[v] - pred[v];
          if (Variance(r) < o_.theta2) continue;
          const MeanPyramid p = Decompose(r);
          l2.insert(l2.end(), p.level2.begin(), p.level2.end());
          residual.insert(residual.end(), p.level1.begin(), p.level1.end());
          delta.push_back(0);
        }
  }
}

// Step 2: the frame's own codebooks, PCA splitting + LBG (§3.3) on level 2, then on level 1
// (one book per residual stage), and the fixed point they are stored in.
absl::Status EswEncoder::TrainOwnCodebooks(FrameState& fr) {
  FrameWork& w = fr.w;
  FrameCoding& f = fr.f;
  const int64_t type2 = static_cast<int64_t>(w.index2.size());
  std::vector<float> l2 = std::move(w.level2), residual = std::move(w.level1), delta = w.mean_delta;
  if (shared_ && !fr.predicted) AddGopResiduals(fr.t, l2, residual, delta);
  const int64_t rows = static_cast<int64_t>(delta.size());
  const int64_t cap = std::max<int64_t>(1, static_cast<int64_t>(rows / o_.cubes_per_codeword));
  const int size = static_cast<int>(std::min<int64_t>(int64_t{1} << o_.codebook_bits, cap));
  if (rows == 0) {
    w.index2.clear();
    for (int s = 0; s < o_.stages; ++s) w.index1[s].clear();
    w.level2 = std::move(l2);
    return absl::OkStatus();
  }
  std::vector<Codebook>& own_books = fr.own_books;
  VOXCAST_ASSIGN_OR_RETURN(auto t2, TrainCodebook(l2, kLevel2Size, {.size = size, .lbg_iterations = o_.refine}));
  own_books.push_back(std::move(t2.codebook));
  if (o_.stages > 1) {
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
  for (int s = 0; s < o_.stages; ++s) {
    VOXCAST_ASSIGN_OR_RETURN(auto t1, TrainCodebook(residual, kCubeVoxels, {.size = size, .lbg_iterations = o_.refine}));
    if (s + 1 < o_.stages) {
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
  for (int s = 0; s < o_.stages; ++s) f.level1_size[s] = static_cast<uint32_t>(own_books[1 + s].size());
  w.level2 = std::move(l2);  // the max-error pass reads this frame's rows
  return absl::OkStatus();
}

// The index width, the books quantized to fixed point, and their unit (once per key-frame
// interval in the shared mode).
void EswEncoder::StoreCodebooks(FrameState& fr) {
  FrameCoding& f = fr.f;
  uint32_t largest = f.level2_size;
  for (uint32_t s : f.level1_size) largest = std::max(largest, s);
  f.index_bits = static_cast<uint8_t>(largest <= 256 ? 8 : largest <= 4096 ? 12 : 16);
  const int32_t bound = (1 << (18 + f.frac_bits)) - 1;
  if (!fr.use_gop_books) {
    fr.own_cb.frac_bits = f.frac_bits;
    if (!fr.own_books.empty()) {
      QuantizeCodebook(fr.own_books[0], f.frac_bits, bound, fr.own_cb.level2);
      for (int s = 0; s < o_.stages; ++s) QuantizeCodebook(fr.own_books[1 + s], f.frac_bits, bound, fr.own_cb.level1[s]);
    }
  }
  fr.books = fr.use_gop_books ? &gop_books_ : &fr.own_books;
  fr.cb = fr.use_gop_books ? &gop_cb_ : &fr.own_cb;
}

// Step 3: every brick coded, decoded back with the decoder's own arithmetic, and appended;
// its reconstruction is the next frame's reference.
absl::Status EswEncoder::CodeBricks(FrameState& fr) {
  DecodeContext ctx;
  ctx.coding = &fr.f;
  ctx.codebooks = fr.cb;
  ctx.reference = fr.predicted ? &previous_ : nullptr;
  ctx.dims = dims_;
  ctx.lo = index_.clamp_lo;
  ctx.hi = index_.clamp_hi;
  fr.f.bricks.resize(bgrid_.count());
  int64_t b = 0;
  for (int64_t bz = 0; bz < bgrid_.nz; ++bz)
    for (int64_t by = 0; by < bgrid_.ny; ++by)
      for (int64_t bx = 0; bx < bgrid_.nx; ++bx, ++b) {
        if (b % 16 == 0 && !WithinFrame(fr.t, 0.6 + 0.4 * static_cast<double>(b) / static_cast<double>(bgrid_.count()))) {
          return CancelledIn(fr.t);
        }
        VOXCAST_RETURN_IF_ERROR(CodeBrick(fr, ctx, bx, by, bz, b));
      }
  return absl::OkStatus();
}

// One brick's payload (§3.5, Fig. 3.8); under a maximum-error bound its cubes that miss it
// are re-coded, up to four rounds.
absl::Status EswEncoder::CodeBrick(FrameState& fr, const DecodeContext& ctx, int64_t bx, int64_t by, int64_t bz,
                                   int64_t b) {
  const FrameCoding& f = fr.f;
  EswFrameStats& fs = fr.fs;
  const BrickCubes bc = CubesOfBrick(dims_, bx, by, bz);
  const std::string what = absl::StrCat("frame ", fr.t, " brick ", b);
  std::string raw = SerializeBrick(f, bc, grid_, fr.w, study_, fr.t, *fr.cb);
  VOXCAST_ASSIGN_OR_RETURN(ParsedBrick parsed, ParseBrick(f, dims_, bx, by, bz, raw, what));
  if (max_error_ >= 0) {
    for (int round = 0; round < 4; ++round) {
      if (!CorrectMaxError(fr, ctx, bc, parsed)) break;
      raw = SerializeBrick(f, bc, grid_, fr.w, study_, fr.t, *fr.cb);
      VOXCAST_ASSIGN_OR_RETURN(parsed, ParseBrick(f, dims_, bx, by, bz, raw, what));
    }
  }
  fs.type1 += parsed.type1;
  fs.type2 += parsed.type2;
  fs.raw += parsed.raw;
  fs.corrected += parsed.corrected;
  fs.raw_bytes += raw.size();
  VOXCAST_ASSIGN_OR_RETURN(fr.f.bricks[b], units_.Write(raw));
  fs.bytes += fr.f.bricks[b].stored_bytes;
  DecodeBrickInto<int32_t>(ctx, parsed, WholeFrame(dims_), recon_values_.voxels.data(), recon_values_.box);
  return absl::OkStatus();
}

// Maximum-error bound (beyond the thesis): decodes each cube of the brick and re-codes the
// ones further than the bound from the source anywhere inside the volume. True if any was.
bool EswEncoder::CorrectMaxError(FrameState& fr, const DecodeContext& ctx, const BrickCubes& bc,
                                 const ParsedBrick& parsed) {
  bool changed = false;
  int32_t got[kCubeVoxels];
  for (int i = 0; i < bc.count(); ++i) {
    const int q = i % bc.nx, j = (i / bc.nx) % bc.ny, k = i / (bc.nx * bc.ny);
    const int64_t cx = bc.cx0 + q, cy = bc.cy0 + j, cz = bc.cz0 + k;
    const Cube want = ExtractCube(study_, fr.t, cx, cy, cz);
    DecodeCube(ctx, parsed, i, got);
    double worst = 0;
    for (int z = 0; z < kCubeEdge; ++z)
      for (int y = 0; y < kCubeEdge; ++y)
        for (int x = 0; x < kCubeEdge; ++x) {
          if (cx * kCubeEdge + x >= dims_.x || cy * kCubeEdge + y >= dims_.y || cz * kCubeEdge + z >= dims_.z)
            continue;  // padding is never shown
          const int v = (z * kCubeEdge + y) * kCubeEdge + x;
          worst = std::max(worst, std::abs(static_cast<double>(got[v]) - want[v]));
        }
    if (worst <= max_error_) continue;
    changed = true;
    ++fr.fs.recoded;
    RecodeCube(fr, cx, cy, cz, want, got);
  }
  return changed;
}

// One cube past the bound, one step up: Type 2 gains a residual correction (or goes raw
// when that would not fit int8), Type 1 becomes Type 2 with this frame's books, else raw.
void EswEncoder::RecodeCube(FrameState& fr, int64_t cx, int64_t cy, int64_t cz, const Cube& want, const int32_t* got) {
  CubeCode& c = fr.w.cubes[(cz * grid_.ny + cy) * grid_.nx + cx];
  if (c.kind == CubeKind::kVq) {
    // Residual correction: what is left, rounded to a multiple of the frame's step, so every
    // voxel lands within half a step: about E / 2, or E (integer data; BeginFrame).
    int peak = 0;
    for (int v = 0; v < kCubeVoxels; ++v) {
      const int z = v / 16, y = (v / 4) % 4, x = v % 4;
      const bool inside = cx * kCubeEdge + x < dims_.x && cy * kCubeEdge + y < dims_.y && cz * kCubeEdge + z < dims_.z;
      const double err = want[v] - got[v];
      const int q = inside ? static_cast<int>(std::lrint(err / fr.f.correction_step)) : 0;
      c.correction[v] = static_cast<int8_t>(std::clamp(q, -127, 127));
      peak = std::max(peak, std::abs(q));
    }
    c.kind = peak <= 127 ? CubeKind::kCorrected : CubeKind::kRaw;  // beyond int8: raw
    return;
  }
  if (c.kind != CubeKind::kMean || fr.f.level2_size == 0) {
    c.kind = CubeKind::kRaw;
    return;
  }
  // Type 1 -> Type 2 with the nearest codewords of this frame's books.
  const std::vector<Codebook>& books = *fr.books;
  Cube residual = want;
  if (fr.predicted) {
    const Cube pred = ExtractBlock(recon_, 0, cx * kCubeEdge + c.d[0], cy * kCubeEdge + c.d[1], cz * kCubeEdge + c.d[2]);
    for (int v = 0; v < kCubeVoxels; ++v) residual[v] -= pred[v];
  }
  MeanPyramid p = Decompose(residual);
  c.kind = CubeKind::kVq;
  c.slot = static_cast<int32_t>(fr.w.index2.size());
  fr.w.index2.push_back(static_cast<uint32_t>(NearestCodeword(books[0], p.level2.data())));
  for (int s = 0; s < o_.stages; ++s) {
    const int n = NearestCodeword(books[1 + s], p.level1.data());
    fr.w.index1[s].push_back(static_cast<uint32_t>(n));
    for (int v = 0; v < kCubeVoxels; ++v) p.level1[v] -= books[1 + s][n][v];
  }
}

// Step 4: the reconstruction becomes the next frame's reference (Fig. 3.1's loop).
void EswEncoder::EndFrame(FrameState& fr, Clock::time_point t_frame) {
  switch (study_.type()) {
    case VoxelType::kU8: std::copy(recon_values_.voxels.begin(), recon_values_.voxels.end(), recon_.Frame<uint8_t>(0).begin()); break;
    case VoxelType::kI16: std::copy(recon_values_.voxels.begin(), recon_values_.voxels.end(), recon_.Frame<int16_t>(0).begin()); break;
    case VoxelType::kU16: std::copy(recon_values_.voxels.begin(), recon_values_.voxels.end(), recon_.Frame<uint16_t>(0).begin()); break;
    case VoxelType::kF32: break;
  }
  fr.fs.total_s = Since(t_frame);
  // A frame the bound left without corrections is stored as the unbounded scheme stores it
  // (the step is only read with corrected cubes), so a bound that never bites costs nothing.
  if (fr.fs.corrected == 0) fr.f.correction_step = 0;
  index_.frames.push_back(std::move(fr.f));
  stats_.frames.push_back(fr.fs);
}

// The progress callback after frame t, with the error of the frames so far.
absl::Status EswEncoder::ReportFrameDone(int64_t t) {
  if (!o_.progress) return absl::OkStatus();
  switch (study_.type()) {
    case VoxelType::kU8: AccumulateError(study_.Frame<uint8_t>(t), recon_values_.voxels, sse_, max_err_); break;
    case VoxelType::kI16: AccumulateError(study_.Frame<int16_t>(t), recon_values_.voxels, sse_, max_err_); break;
    case VoxelType::kU16: AccumulateError(study_.Frame<uint16_t>(t), recon_values_.voxels, sse_, max_err_); break;
    case VoxelType::kF32: break;
  }
  EncodeProgress p;
  p.frames_done = t + 1;
  p.fraction = static_cast<double>(t + 1) / static_cast<double>(dims_.t);
  p.bytes_in = static_cast<uint64_t>(t + 1) * study_.FrameBytes();
  p.bytes_out = out_.size();
  p.psnr_range_db = Psnr(sse_ / (static_cast<double>(t + 1) * static_cast<double>(dims_.VoxelsPerFrame())));
  p.max_abs_err = max_err_;
  if (!o_.progress(p)) {
    return absl::CancelledError(absl::StrCat("ESW encode cancelled after frame ", t + 1, " of ", dims_.t));
  }
  return absl::OkStatus();
}

absl::Status EswEncoder::EncodeFrame(int64_t t) {
  const auto t_frame = Clock::now();
  FrameState fr = BeginFrame(t);
  VOXCAST_RETURN_IF_ERROR(ClassifyCubes(fr));

  // Step 2: codebooks. In the shared mode a key frame trains one set for its whole
  // key-frame interval, on its own vectors and on the residuals of the predicted frames
  // after it; the predicted frames then only look up their nearest codewords.
  const auto t_train = Clock::now();
  fr.use_gop_books = shared_ && fr.predicted && !gop_books_.empty();
  if (fr.use_gop_books) {
    LookUpGopCodebooks(fr);
  } else {
    VOXCAST_RETURN_IF_ERROR(TrainOwnCodebooks(fr));
  }
  StoreCodebooks(fr);
  fr.fs.train_s = Since(t_train);
  if (!WithinFrame(t, 0.6)) return CancelledIn(t);
  fr.fs.level2_size = fr.f.level2_size;
  fr.fs.level1_size = fr.f.level1_size[0];
  if (fr.use_gop_books) {
    fr.f.codebooks = gop_coding_.codebooks;  // the key frame's unit, stored once
  } else {
    fr.cb_raw = SerializeCodebooks(fr.f, fr.own_cb);
    VOXCAST_ASSIGN_OR_RETURN(fr.f.codebooks, units_.Write(fr.cb_raw));
    fr.fs.codebook_bytes = fr.f.codebooks.stored_bytes;
  }
  if (shared_ && !fr.predicted) {  // copies: this frame still codes with its own
    gop_books_ = fr.own_books;
    gop_cb_ = fr.own_cb;
    gop_coding_ = fr.f;
  }

  VOXCAST_RETURN_IF_ERROR(CodeBricks(fr));
  if (!fr.use_gop_books) fr.fs.bytes += fr.f.codebooks.stored_bytes;
  fr.fs.raw_bytes += fr.cb_raw.size();
  EndFrame(fr, t_frame);
  return ReportFrameDone(t);
}

// The index and the footer, whose magic comes last (docs/formats/esw.md).
EswEncodeStats EswEncoder::Finish(Clock::time_point t_start) {
  const std::string idx = SerializeIndex(index_);
  container::AppendIndexAndFooter(kEswFormat, idx, out_);
  stats_.bytes = out_.size();
  stats_.raw_bytes = kHeaderBytes + index_.metadata.raw_bytes + idx.size() + kFooterBytes;
  for (const auto& f : stats_.frames) stats_.raw_bytes += f.raw_bytes;
  stats_.encode_s = Since(t_start);
  return std::move(stats_);
}

}  // namespace

double MaxErrorBound(const Study& study, const EswOptions& o) {
  if (o.max_error >= 0 || !(o.max_error_of_range > 0)) return BoundForRange(o, 0, 0);
  const auto [lo, hi] = study.StoredRange();
  return BoundForRange(o, lo, hi);
}

absl::StatusOr<EswEncodeStats> EncodeEsw(const Study& study, const EswOptions& o, std::string& out) {
  VOXCAST_RETURN_IF_ERROR(CheckOptions(study, o));
  const auto t_start = Clock::now();
  EswEncoder encoder(study, o, out);
  VOXCAST_RETURN_IF_ERROR(encoder.Start());
  for (int64_t t = 0; t < study.dims().t; ++t) VOXCAST_RETURN_IF_ERROR(encoder.EncodeFrame(t));
  return encoder.Finish(t_start);
}

absl::StatusOr<EswEncodeStats> EncodeEswFile(const Study& study, const EswOptions& options, const std::string& path) {
  std::string bytes;
  VOXCAST_ASSIGN_OR_RETURN(EswEncodeStats stats, EncodeEsw(study, options, bytes));
  VOXCAST_RETURN_IF_ERROR(WriteFileAtomically(path, bytes));
  return stats;
}

}  // namespace voxcast::esw
