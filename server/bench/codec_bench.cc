#include "server/bench/codec_bench.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <filesystem>
#include <iostream>
#include <random>
#include <tuple>

#include <nlohmann/json.hpp>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "common/base/cli.h"
#include "common/base/status_macros.h"
#include "common/codec/container/byte_source.h"
#include "common/codec/container/metadata.h"
#include "common/codec/esw/decoder.h"
#include "common/codec/esw/encoder.h"
#include "common/metrics/metrics.h"
#include "common/volume/box.h"
#include "common/volume/volume_io.h"
#include "server/bench/codec_peers.h"
#include "server/codec/esw_cli.h"

namespace voxcast {
namespace {

using Clock = std::chrono::steady_clock;
using nlohmann::json;
double Since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

double Median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

// What every line reports about its error. The 4^3 cubes are counted against one threshold
// per dataset, the ESW encoder's default bound (1/16 of the range), for every codec alike:
// the cubes a MIP would show as specks (docs/results/esw.md, "Speckle").
struct ErrorReport {
  double cube_bound = 0;
  int worst_cubes = 0;  // --worst-cubes N: list the N worst cubes with their voxels
};

struct Dataset {
  std::string name;
  Study study;
  // Synthetic series: the true motion vector of every cube of frame t (index t; [0] unused).
  std::vector<std::array<int, 3>> true_vectors;
  bool has_motion_truth = false;
  ErrorReport report;
};

void Emit(const json& j) { std::cout << j.dump() << std::endl; }

json Finite(double v) { return std::isfinite(v) ? json(v) : json(nullptr); }

json ErrorKeys(const Study& original, const Study& decoded, const ErrorReport& r) {
  auto e = CompareStudies(original, decoded);
  if (!e.ok()) return {{"error", std::string(e.status().message())}};
  json j = {{"psnr_range_db", Finite(e->total.psnr_range_db)},
            {"psnr_bits_db", Finite(e->total.psnr_bits_db)},
            {"lossless", e->total.mse == 0},
            {"max_abs_err", Finite(e->total.max_abs_err)},
            {"abs_err_p99", Finite(e->total.abs_err_p99)},
            {"abs_err_p999", Finite(e->total.abs_err_p999)}};
  auto b = CompareBlocks(original, decoded, esw::kCubeEdge, r.cube_bound, r.worst_cubes);
  if (!b.ok()) return {{"error", std::string(b.status().message())}};
  j["cube_bound"] = r.cube_bound;
  j["cubes_over_bound"] = b->over_bound;
  j["cubes_over_bound_fraction"] = static_cast<double>(b->over_bound) / static_cast<double>(std::max<int64_t>(1, b->blocks));
  // Cubes brighter than the original in and around them: the specks themselves.
  j["bright_cubes_over_bound"] = b->bright_over_bound;
  j["bright_cubes_over_half_bound"] = b->bright_over_half_bound;
  if (r.worst_cubes > 0) {
    json worst = json::array();
    for (const BlockError& c : b->worst) {
      worst.push_back({{"frame", c.t},
                       {"cube", c.block},
                       {"max_abs_err", Finite(c.max_abs_err)},
                       {"voxel", c.worst_voxel},
                       {"size", c.size},
                       {"original", c.original},
                       {"decoded", c.reconstruction}});
    }
    j["worst_cubes"] = std::move(worst);
  }
  return j;
}

json Base(const Dataset& d, const std::string& codec) {
  return {{"kind", "codec"}, {"dataset", d.name}, {"codec", codec}, {"bytes_in", d.study.TotalBytes()}};
}

// One ESW configuration: encode, decode everything, then random access on a fresh reader.
absl::StatusOr<json> RunEsw(const Dataset& d, const std::string& codec, const esw::EswOptions& o,
                            const json& extra = json::object()) {
  std::string bytes;
  VOXCAST_ASSIGN_OR_RETURN(esw::EswEncodeStats st, esw::EncodeEsw(d.study, o, bytes));
  VOXCAST_ASSIGN_OR_RETURN(auto reader, esw::EswReader::Open(container::MemorySource(bytes, d.name + ".esw")));
  // Decoded into a buffer allocated (and touched) before the clock starts, as the peers do.
  // With the file's metadata, as the reader's own studies have it: its rescale is what the
  // error compares in (a bare study's identity rescale put the chest CT's HU 1000 off).
  VOXCAST_ASSIGN_OR_RETURN(Study decoded, Study::Create(d.study.dims(), d.study.type()));
  container::CopyStudyMetadata(reader->metadata(), {0, 0, 0}, 0, d.study.dims().t, decoded);
  auto t0 = Clock::now();
  for (int64_t t = 0; t < d.study.dims().t; ++t) {
    VOXCAST_RETURN_IF_ERROR(reader->DecodeInto(t, WholeFrame(d.study.dims()), decoded, t));
  }
  const double decode_s = Since(t0);
  json j = Base(d, codec);
  j["params"] = json::parse(EswOptionsJson(o));
  j.update(extra);
  j["bytes_out"] = bytes.size();
  j["cr"] = static_cast<double>(d.study.TotalBytes()) / bytes.size();
  j["bytes_no_entropy"] = st.raw_bytes;
  j["cr_no_entropy"] = static_cast<double>(d.study.TotalBytes()) / st.raw_bytes;
  j.update(ErrorKeys(d.study, decoded, d.report));
  j["max_error_bound"] = st.max_error >= 0 ? json(st.max_error) : json(nullptr);
  j["encode_s"] = st.encode_s;
  j["encode_mb_s"] = d.study.TotalBytes() / 1e6 / st.encode_s;
  j["decode_s"] = decode_s;
  j["decode_mb_s"] = d.study.TotalBytes() / 1e6 / decode_s;
  int64_t t1 = 0, t2 = 0, raw = 0, corrected = 0, recoded = 0, predicted = 0, cubes_pred = 0;
  double points = 0, search_s = 0, train_s = 0;
  uint64_t codebook_bytes = 0;
  for (const auto& f : st.frames) {
    t1 += f.type1, t2 += f.type2, raw += f.raw, corrected += f.corrected, recoded += f.recoded;
    search_s += f.search_s;
    train_s += f.train_s;
    codebook_bytes += f.codebook_bytes;
    if (f.kind == esw::FrameKind::kPredicted) {
      ++predicted;
      points += f.search_points * (f.type1 + f.type2 + f.raw);
      cubes_pred += f.type1 + f.type2 + f.raw;
    }
  }
  j["type1_fraction"] = static_cast<double>(t1) / (t1 + t2 + raw);
  j["raw_fraction"] = static_cast<double>(raw) / (t1 + t2 + raw);
  j["corrected_fraction"] = static_cast<double>(corrected) / (t1 + t2 + raw);
  j["recoded"] = recoded;  // re-codings the bound made (a cube may take several)
  j["codebook_bytes"] = codebook_bytes;
  j["predicted_frames"] = predicted;
  j["search_points_per_block"] = cubes_pred ? points / cubes_pred : 0;
  j["search_s"] = search_s;
  j["train_s"] = train_s;
  // Known motion: the fraction of textured interior cubes whose vector is the true one.
  if (d.has_motion_truth && o.keep_vectors && predicted) {
    const esw::CubeGrid g(d.study.dims());
    int64_t tested = 0, found = 0;
    for (size_t t = 1; t < st.frames.size(); ++t) {
      const auto& v = st.frames[t].vectors;
      if (v.empty()) continue;
      int64_t i = 0;
      for (int64_t cz = 0; cz < g.nz; ++cz)
        for (int64_t cy = 0; cy < g.ny; ++cy)
          for (int64_t cx = 0; cx < g.nx; ++cx, ++i) {
            if (cx < 2 || cy < 2 || cz < 2 || cx >= g.nx - 2 || cy >= g.ny - 2 || cz >= g.nz - 2) continue;
            if (esw::Variance(esw::ExtractCube(d.study, static_cast<int64_t>(t), cx, cy, cz)) < 100) continue;
            ++tested;
            const auto& want = d.true_vectors[t];
            found += v[i][0] == want[0] && v[i][1] == want[1] && v[i][2] == want[2];
          }
    }
    j["true_vector_fraction"] = tested ? static_cast<double>(found) / tested : 0;
  }
  // Random access on a fresh reader: 32 bricks of the last frame, then cubes in them.
  VOXCAST_ASSIGN_OR_RETURN(auto fresh, esw::EswReader::Open(container::MemorySource(bytes, d.name + ".esw")));
  const esw::BrickGrid bg(d.study.dims());
  const int64_t t_last = d.study.dims().t - 1;
  std::mt19937 rng(7);
  std::vector<double> brick_us, brick_key_us, cube_us;
  std::vector<std::array<int64_t, 3>> picked;
  for (int k = 0; k < 32; ++k) {
    const std::array<int64_t, 3> b = {static_cast<int64_t>(rng() % bg.nx), static_cast<int64_t>(rng() % bg.ny),
                                      static_cast<int64_t>(rng() % bg.nz)};
    picked.push_back(b);
    auto s0 = Clock::now();
    VOXCAST_RETURN_IF_ERROR(fresh->DecodeBrick(0, b[0], b[1], b[2]).status());
    brick_key_us.push_back(Since(s0) * 1e6);
  }
  fresh->DropCaches();
  for (const auto& b : picked) {
    auto s0 = Clock::now();
    VOXCAST_RETURN_IF_ERROR(fresh->DecodeBrick(t_last, b[0], b[1], b[2]).status());
    brick_us.push_back(Since(s0) * 1e6);
  }
  int32_t cube[esw::kCubeVoxels];
  const esw::CubeGrid cg(d.study.dims());
  for (int rep = 0; rep < 5; ++rep) {
    auto s0 = Clock::now();
    int n = 0;
    for (const auto& b : picked) {  // cubes of bricks now cached
      for (int c = 0; c < 16; ++c, ++n) {
        const int64_t cx = std::min(cg.nx - 1, b[0] * 8 + c % 8), cy = std::min(cg.ny - 1, b[1] * 8 + c / 8);
        VOXCAST_RETURN_IF_ERROR(fresh->DecodeCubeValues(0, cx, cy, std::min(cg.nz - 1, b[2] * 8), cube));
      }
    }
    cube_us.push_back(Since(s0) * 1e6 / n);
  }
  j["block_decode_us"] = Median(brick_key_us);
  j["block_decode_us_last_frame"] = Median(brick_us);
  j["cube_decode_us"] = Median(cube_us);
  return j;
}

json PeerRow(const Dataset& d, const bench::PeerResult& r) {
  json j = Base(d, r.codec);
  j["params"] = r.params;
  j["bytes_out"] = r.bytes_out;
  j["cr"] = static_cast<double>(d.study.TotalBytes()) / r.bytes_out;
  j.update(ErrorKeys(d.study, r.decoded, d.report));
  j["encode_s"] = r.encode_s;
  j["encode_mb_s"] = d.study.TotalBytes() / 1e6 / r.encode_s;
  j["decode_s"] = r.decode_s;
  j["decode_mb_s"] = d.study.TotalBytes() / 1e6 / r.decode_s;
  j["block_decode_us"] = r.block_decode_us;
  j["cube_decode_us"] = r.cube_decode_us;
  return j;
}

void Report(const absl::StatusOr<json>& j, const Dataset& d, const std::string& codec) {
  if (j.ok()) {
    Emit(*j);
  } else {
    Emit({{"kind", "codec"}, {"dataset", d.name}, {"codec", codec}, {"error", std::string(j.status().message())}});
  }
}

void Peers(const Dataset& d, double esw_cr, const std::vector<int>& bounds) {
  auto peer = [&](absl::StatusOr<bench::PeerResult> r, const std::string& codec) {
    if (r.ok()) {
      Emit(PeerRow(d, *r));
    } else {
      Report(r.status(), d, codec);
    }
  };
  const double bits = 8.0 * VoxelSize(d.study.type());
  std::vector<double> ratios = {16, 24, 32};
  if (esw_cr > 1) ratios.push_back(esw_cr);
  for (double cr : ratios) peer(bench::RunOpenJpeg(d.study, cr), "openjpeg");
  peer(bench::RunOpenJpeg(d.study, 0), "openjpeg");
  std::vector<double> rates = {bits / 32, bits / 24, bits / 16, bits / 8};
  if (esw_cr > 1) rates.push_back(bits / esw_cr);
  for (double rate : rates) peer(bench::RunZfpFixedRate(d.study, rate), "zfp");
  peer(bench::RunCharls(d.study, 0), "charls");
  for (int b : bounds) peer(bench::RunCharls(d.study, b), "charls");
  peer(bench::RunZstd(d.study, 3), "zstd");
  peer(bench::RunZstd(d.study, 19), "zstd");
}

// A 4-D series from a box of a 3-D study whose content sits at `position[t]` in frame t
// (frame t shows the study shifted by position[t]), so the cube at p in frame t matches
// p - (position[t] - position[t - 1]) in frame t - 1: that displacement is the true vector.
absl::StatusOr<Study> MovingSeries(const Study& s, std::array<int64_t, 3> lo, std::array<int64_t, 3> size,
                                   const std::vector<std::array<int, 3>>& position) {
  const int frames = static_cast<int>(position.size());
  VOXCAST_ASSIGN_OR_RETURN(Study out, Study::Create({size[0], size[1], size[2], frames}, s.type()));
  out.bits_stored = s.bits_stored;
  out.spacing = s.spacing;
  out.modality = s.modality;
  out.source_format = "synthetic";
  const Dims& d = s.dims();
  for (int t = 0; t < frames; ++t) {
    out.frame_times_s.push_back(t);
    for (int64_t z = 0; z < size[2]; ++z)
      for (int64_t y = 0; y < size[1]; ++y)
        for (int64_t x = 0; x < size[0]; ++x) {
          const int64_t sx = std::clamp<int64_t>(lo[0] + x - position[t][0], 0, d.x - 1);
          const int64_t sy = std::clamp<int64_t>(lo[1] + y - position[t][1], 0, d.y - 1);
          const int64_t sz = std::clamp<int64_t>(lo[2] + z - position[t][2], 0, d.z - 1);
          const size_t vs = VoxelSize(s.type());
          std::memcpy(out.FrameBytesMutable(t).data() + out.Index(x, y, z) * vs,
                      s.FrameBytesView(0).data() + s.Index(sx, sy, sz) * vs, vs);
        }
  }
  return out;
}

absl::StatusOr<Study> FirstFrames(Study s, int64_t n) {
  if (s.dims().t <= n) return s;
  Dims d = s.dims();
  d.t = n;
  VOXCAST_ASSIGN_OR_RETURN(Study out, Study::Create(d, s.type()));
  for (int64_t t = 0; t < n; ++t) {
    const auto src = s.FrameBytesView(t);
    std::copy(src.begin(), src.end(), out.FrameBytesMutable(t).begin());
  }
  out.bits_stored = s.bits_stored;
  out.spacing = s.spacing;
  out.modality = s.modality;
  return out;
}

// The faithful scheme at several settings, the named modes, and the peers at equal ratio.
void Faithful(const Dataset& d, const esw::EswOptions& base, bool peers) {
  const auto [lo, hi] = d.study.StoredRange();
  const double range = hi - lo;
  double cr_ref = 0;
  for (double theta : {100.0, 300.0, 1000.0}) {
    esw::EswOptions o = base;
    o.theta1 = theta;
    auto j = RunEsw(d, "esw", o);
    if (j.ok() && theta == 300.0) cr_ref = (*j)["cr"];
    Report(j, d, "esw");
  }
  esw::EswOptions refined = base;  // experiment 5's best quality: three LBG iterations
  refined.theta1 = 300;
  refined.refine = 3;
  Report(RunEsw(d, "esw", refined), d, "esw");
  esw::EswOptions none = base;
  none.zstd = false;
  none.theta1 = 300;
  Report(RunEsw(d, "esw", none), d, "esw");
  // Residual stages (level-1 codebooks coding what the stored mean and level 2 leave) with
  // compact means.
  for (auto [stages, theta, refine] : {std::tuple{2, 300.0, 3}, std::tuple{2, 300.0, 1}, std::tuple{3, 1000.0, 1}}) {
    esw::EswOptions o = base;
    o.theta1 = theta;
    o.refine = refine;
    o.stages = stages;
    o.compact = true;
    Report(RunEsw(d, "esw+stages", o), d, "esw+stages");
  }
  std::vector<int> bounds;
  for (double frac : {0.005, 0.01}) {
    const int bound = std::max(1, static_cast<int>(std::floor(frac * range)));
    bounds.push_back(bound);
    esw::EswOptions o = base;
    o.theta1 = 300;
    o.max_error = bound;
    o.stages = 2;
    o.compact = true;
    Report(RunEsw(d, "esw+maxerr", o, {{"bound_fraction_of_range", frac}}), d, "esw+maxerr");
  }
  // The shipped default: the faithful scheme at θ1 100 with every voxel within 1/16 of the
  // range (the speckle bound), and the fractions either side of it it was chosen among.
  for (double frac : {1.0 / 32, esw::kDefaultMaxErrorOfRange, 1.0 / 8}) {
    esw::EswOptions o = base;
    o.max_error = -1;
    o.max_error_of_range = frac;
    Report(RunEsw(d, "esw+bound", o), d, "esw+bound");
  }
  if (peers) Peers(d, cr_ref, bounds);
}

void Sweeps(const Dataset& d, const esw::EswOptions& base) {
  for (double theta : {0.0, 50.0, 100.0, 200.0, 500.0, 2000.0, 5000.0}) {  // experiment 4
    esw::EswOptions o = base;
    o.theta1 = theta;
    Report(RunEsw(d, "esw", o, {{"experiment", "theta1"}}), d, "esw");
  }
  for (int refine : {0, 1, 2, 3}) {  // experiment 5
    esw::EswOptions o = base;
    o.theta1 = 300;
    o.refine = refine;
    Report(RunEsw(d, "esw", o, {{"experiment", "refine"}}), d, "esw");
  }
}

// Table 3.2 (no threshold, first frame key) and Table 3.3 (VOR; every search).
void Motion(const Dataset& d, const esw::EswOptions& base, bool with_fs) {
  esw::EswOptions o = base;
  o.keep_vectors = d.has_motion_truth;
  o.gop = static_cast<int>(d.study.dims().t);
  o.theta1 = o.theta2 = 0;  // Table 3.2: every cube Type 2
  esw::EswOptions intra = o;
  intra.motion = false;
  Report(RunEsw(d, "esw", intra, {{"experiment", "table3.2"}, {"scheme", "ESW"}}), d, "esw");
  auto row = [&](esw::SearchAlgorithm a, esw::DistortionMeasure m, const std::string& scheme, const char* exp) {
    esw::EswOptions x = o;
    x.search = a;
    x.measure = m;
    Report(RunEsw(d, "esw", x, {{"experiment", exp}, {"scheme", scheme}}), d, "esw");
  };
  using SA = esw::SearchAlgorithm;
  using DM = esw::DistortionMeasure;
  row(SA::kCcs, DM::kVor, "ESW-CCS", "table3.2");
  if (with_fs) {
    row(SA::kFull, DM::kMse, "ESW-FS(MSE)", "table3.2");
    row(SA::kFull, DM::kVor, "ESW-FS(VOR)", "table3.2");
  }
  for (SA a : {SA::kNtss, SA::kHexbs, SA::kOctahedron, SA::kCcs}) {
    row(a, DM::kVor, absl::StrCat("ESW-", esw::SearchAlgorithmName(a)), "table3.3");
  }
  // The shipped defaults (θ1 100, θ2 300, CCS, key frame interval 8) with the peers per frame.
  esw::EswOptions def = base;
  def.keep_vectors = d.has_motion_truth;
  auto j = RunEsw(d, "esw", def, {{"experiment", "defaults"}});
  Report(j, d, "esw");
  esw::EswOptions bounded = def;  // what `encode` does: the same with the speckle bound
  bounded.max_error = -1;
  bounded.max_error_of_range = esw::kDefaultMaxErrorOfRange;
  Report(RunEsw(d, "esw+bound", bounded, {{"experiment", "defaults"}}), d, "esw+bound");
  // Beyond the thesis: one codebook set per key-frame interval; and with residual stages.
  esw::EswOptions sh = def;
  sh.share_codebooks = true;
  Report(RunEsw(d, "esw+shared", sh, {{"experiment", "defaults"}}), d, "esw+shared");
  sh.stages = 2;
  sh.compact = true;
  Report(RunEsw(d, "esw+shared+stages", sh, {{"experiment", "defaults"}}), d, "esw+shared+stages");
  if (j.ok()) {
    auto jp = bench::RunOpenJpeg(d.study, (*j)["cr"].get<double>());
    if (jp.ok()) {
      Emit(PeerRow(d, *jp));
    } else {
      Report(jp.status(), d, "openjpeg");
    }
    auto z = bench::RunZfpFixedRate(d.study, 8.0 * VoxelSize(d.study.type()) / (*j)["cr"].get<double>());
    if (z.ok()) Emit(PeerRow(d, *z));
  }
}

// The speckle of issue 20 (docs/results/esw.md, "Speckle"): the thesis's scheme at the
// shipped settings (motion-compensated on 4-D data) against the same with the error bound
// at 1/32, 1/16 (the default) and 1/8 of the range, and JPEG 2000 at the default's ratio.
// With --worst-cubes N every line lists where its worst cubes are.
void Speckle(const Dataset& d, const esw::EswOptions& base) {
  Report(RunEsw(d, "esw", base, {{"experiment", "speckle"}}), d, "esw");
  double cr = 0;
  for (double frac : {1.0 / 32, esw::kDefaultMaxErrorOfRange, 1.0 / 8}) {
    esw::EswOptions o = base;
    o.max_error = -1;
    o.max_error_of_range = frac;
    auto j = RunEsw(d, "esw+bound", o, {{"experiment", "speckle"}});
    if (j.ok() && frac == esw::kDefaultMaxErrorOfRange) cr = (*j)["cr"].get<double>();
    Report(j, d, "esw+bound");
  }
  if (cr > 1) {
    auto jp = bench::RunOpenJpeg(d.study, cr);
    if (jp.ok()) {
      json j = PeerRow(d, *jp);
      j["experiment"] = "speckle";
      Emit(j);
    } else {
      Report(jp.status(), d, "openjpeg");
    }
  }
}

}  // namespace

const std::set<std::string>& CodecBenchValuedOptions() {
  static const auto* s = new std::set<std::string>{"suite", "max-frames", "worst-cubes"};
  return *s;
}

int RunCodecBench(const CliArgs& args) {
  auto parsed = ParseEswOptions(args);
  if (!parsed.ok()) {
    return ReportUsageError("voxcast-server", "bench codec", parsed.status());
  }
  // The `esw` rows are the thesis's scheme, unbounded, unless --max-error says otherwise; the
  // `esw+bound` rows add the default bound.
  esw::EswOptions base = *parsed;
  if (!args.Has("max-error")) {
    base.max_error = -1;
    base.max_error_of_range = 0;
  }
  const std::string suite = args.Get("suite", "all");
  int max_frames = 8;
  if (args.Has("max-frames") && !absl::SimpleAtoi(args.Get("max-frames"), &max_frames)) max_frames = 8;
  int worst_cubes = 0;
  if (args.Has("worst-cubes") && (!absl::SimpleAtoi(args.Get("worst-cubes"), &worst_cubes) || worst_cubes < 0 ||
                                  worst_cubes > 10000)) {
    return ReportUsageError("voxcast-server", "bench codec",
                            absl::InvalidArgumentError(absl::StrCat("--worst-cubes must be an integer in 0..10000, not '",
                                                                    args.Get("worst-cubes"), "'")));
  }
  const bool all = suite == "all";
  // Every dataset's cubes are counted against the encoder's default bound for it.
  auto with_report = [worst_cubes](Dataset d) {
    d.report.cube_bound = esw::MaxErrorBound(d.study, esw::EswOptions{});
    d.report.worst_cubes = worst_cubes;
    return d;
  };
  auto load = [&](const std::string& path, const std::string& name) -> absl::StatusOr<Dataset> {
    VOXCAST_ASSIGN_OR_RETURN(Study s, LoadStudy(path));
    VOXCAST_ASSIGN_OR_RETURN(s, FirstFrames(std::move(s), max_frames));
    return with_report(Dataset{name, std::move(s), {}, false});
  };
  if (args.Has("input")) {
    auto d = load(args.Get("input"), args.Get("input"));
    if (!d.ok()) {
      std::cerr << "voxcast-server: " << d.status().message() << "\n";
      return 1;
    }
    if (suite == "speckle") {
      Speckle(*d, base);
      return 0;
    }
    if (d->study.dims().t > 1) {
      Motion(*d, base, suite == "all" || suite == "motion");
    }
    if (all || suite == "faithful" || suite == "peers") Faithful(*d, base, all || suite == "peers");
    if (all || suite == "sweeps") Sweeps(*d, base);
    return 0;
  }
  const std::string data = "../shared/data";
  if (!std::filesystem::exists(data)) {
    std::cerr << "voxcast-server: bench codec needs --input or ../shared/data\n";
    return 1;
  }
  auto chest = load(data + "/ct_chest_lidc0314/dicom", "ct_chest_lidc0314");
  if (!chest.ok()) {
    std::cerr << "voxcast-server: " << chest.status().message() << "\n";
    return 1;
  }
  if (suite == "speckle") {  // the chest CT and the 4-D MR series, motion-compensated
    Speckle(*chest, base);
    for (const char* name : {"mr_asl4d_philips_3dpcasl", "mr_fmri4d_ge_epi"}) {
      auto d = load(data + "/" + name + "/dicom", name);
      if (d.ok()) Speckle(*d, base);
    }
    return 0;
  }
  if (all || suite == "faithful" || suite == "peers") Faithful(*chest, base, all || suite == "peers");
  if (all || suite == "sweeps") Sweeps(*chest, base);
  if (all || suite == "motion") {
    // 192 x 192 x 96 of the chest (7 MB a frame) with known motion: a constant diagonal
    // drift of (2, -1, 1) voxels per frame (4 frames), and a breathing-like motion along y
    // and z, 1.5 and 3 voxels in amplitude over a period of 6 frames (7 frames).
    std::vector<std::array<int, 3>> drift, breathing;
    for (int t = 0; t < 4; ++t) drift.push_back({2 * t, -t, t});
    for (int t = 0; t < 7; ++t) {
      const double ph = 2 * M_PI * t / 6.0;
      breathing.push_back({0, static_cast<int>(std::lrint(1.5 * std::sin(ph))), static_cast<int>(std::lrint(3 * std::sin(ph)))});
    }
    for (const auto& [name, position] : {std::pair{"ct_chest_drift_2_-1_1", drift}, std::pair{"ct_chest_breathing", breathing}}) {
      auto moving = MovingSeries(chest->study, {160, 140, 16}, {192, 192, 96}, position);
      if (!moving.ok()) continue;
      Dataset d = with_report(Dataset{name, std::move(*moving), {}, true});
      d.true_vectors.push_back({0, 0, 0});
      for (size_t t = 1; t < position.size(); ++t) {
        d.true_vectors.push_back({position[t - 1][0] - position[t][0], position[t - 1][1] - position[t][1],
                                  position[t - 1][2] - position[t][2]});
      }
      Motion(d, base, true);
    }
    for (const char* name : {"mr_asl4d_philips_3dpcasl", "mr_fmri4d_ge_epi"}) {
      auto d = load(data + "/" + name + "/dicom", name);
      if (d.ok()) Motion(*d, base, true);
    }
  }
  return 0;
}

}  // namespace voxcast
