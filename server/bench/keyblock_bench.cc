#include "server/bench/keyblock_bench.h"

#include <chrono>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <iostream>
#include <vector>

#include <nlohmann/json.hpp>

#include "absl/strings/numbers.h"
#include "absl/strings/str_split.h"
#include "common/base/cli.h"
#include "common/base/status_macros.h"
#include "common/codec/container/byte_source.h"
#include "common/codec/keyblock/decoder.h"
#include "common/codec/keyblock/encoder.h"
#include "common/metrics/metrics.h"
#include "common/volume/bricks.h"
#include "common/volume/volume_io.h"
#include "server/render/cpu_raycaster.h"
#include "server/render/keyimage.h"
#include "server/render/render_cli.h"

namespace voxcast {
namespace {

using Clock = std::chrono::steady_clock;
double Since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

// A 4-D series from a 256x256x64 box of the chest CT (200 x 200 x 64 mm) with smooth, known
// motion and contrast change, as a cardiac-gated contrast study shows them: a displacement
// field u(p, t) = w(p) * sin(2 pi t / 8) * (0, 1.5, 3) voxels (y, z), weighted by a Gaussian
// w = exp(-|((p - c) / sigma)|^2 / 2) around the box centre c with sigma = (24, 24, 12)
// voxels (about 19 x 19 x 12 mm) and cut to zero where w < 0.01, so the tissue around the
// heart moves and the chest wall, spine and table stay still; frame t samples the CT at
// p - u(p, t) (trilinear). Contrast wash-in: +300 stored units, growing linearly to full
// strength by the last frame, inside an ellipsoid (radius 20 voxels in x and y, 10 in z)
// that moves with the tissue.
absl::StatusOr<Study> ChestSeries(const Study& s, int frames) {
  if (s.type() != VoxelType::kU16) return absl::InvalidArgumentError("the chest series expects u16 voxels");
  const std::array<int64_t, 3> lo = {128, 128, 24}, n = {256, 256, 64};
  if (s.dims().x < lo[0] + n[0] || s.dims().y < lo[1] + n[1] || s.dims().z < lo[2] + n[2]) {
    return absl::InvalidArgumentError("the chest series needs a CT of at least 384x384x88 voxels");
  }
  VOXCAST_ASSIGN_OR_RETURN(Study out, Study::Create({n[0], n[1], n[2], frames}, s.type()));
  out.bits_stored = s.bits_stored;
  out.spacing = s.spacing;
  out.modality = s.modality;
  out.rescale_slope = s.rescale_slope;
  out.rescale_intercept = s.rescale_intercept;
  out.source_format = "synthetic";
  const auto [vmin, vmax] = s.StoredRange();
  const auto src = s.Frame<uint16_t>(0);
  const Dims& d = s.dims();
  auto at = [&](int64_t x, int64_t y, int64_t z) {
    x = std::clamp<int64_t>(x, 0, d.x - 1);
    y = std::clamp<int64_t>(y, 0, d.y - 1);
    z = std::clamp<int64_t>(z, 0, d.z - 1);
    return static_cast<double>(src[(z * d.y + y) * d.x + x]);
  };
  const double c[3] = {n[0] / 2.0, n[1] / 2.0, n[2] / 2.0}, sigma[3] = {24, 24, 12};
  for (int t = 0; t < frames; ++t) {
    out.frame_times_s.push_back(t);
    const double amp = std::sin(2 * M_PI * t / 8.0);
    const double wash = 300.0 * t / std::max(1, frames - 1);
    auto f = out.Frame<uint16_t>(t);
    for (int64_t z = 0; z < n[2]; ++z)
      for (int64_t y = 0; y < n[1]; ++y)
        for (int64_t x = 0; x < n[0]; ++x) {
          const double q[3] = {(x - c[0]) / sigma[0], (y - c[1]) / sigma[1], (z - c[2]) / sigma[2]};
          double w = std::exp(-(q[0] * q[0] + q[1] * q[1] + q[2] * q[2]) / 2);
          if (w < 0.01) w = 0;
          // Reference position of the tissue now at (x, y, z).
          const double ry = y - w * amp * 1.5, rz = z - w * amp * 3.0;
          double v;
          if (w == 0) {
            v = at(lo[0] + x, lo[1] + y, lo[2] + z);
          } else {
            const double fy = std::floor(ry), fz = std::floor(rz);
            const double ay = ry - fy, az = rz - fz;
            const int64_t iy = static_cast<int64_t>(fy), iz = static_cast<int64_t>(fz);
            const int64_t X = lo[0] + x, Y = lo[1] + iy, Z = lo[2] + iz;
            v = (1 - az) * ((1 - ay) * at(X, Y, Z) + ay * at(X, Y + 1, Z)) +
                az * ((1 - ay) * at(X, Y, Z + 1) + ay * at(X, Y + 1, Z + 1));
          }
          const double e2 = (x - c[0]) * (x - c[0]) + (ry - c[1]) * (ry - c[1]) + (rz - c[2]) * (rz - c[2]) * 4;
          if (e2 < 400) v += wash;
          f[out.Index(x, y, z)] = static_cast<uint16_t>(std::lround(std::clamp(v, vmin, vmax + 300)));
        }
  }
  return out;
}

struct RenderOptions {
  int size = 384;
  double azimuth = 30, elevation = 20;
  std::string tf;  // empty: by modality
  bool enabled = true;
  KeyImageReuse reuse = KeyImageReuse::kKeyBlock;
  bool trace = false;  // per-frame times on stderr
  std::string backend = "cpu";  // cpu, egl or osmesa
};

// Table 2.5-2.6 for one encoded series: the frames played in order with the view fixed,
// rendered regularly from the raw frames and by KeyImages from the file, on the CPU backend
// (both with the same threads). E_A / E_T of eqs. 2.9-2.10 against the regular render, of
// the regular render of the decoded frames against it (what the clustering alone costs),
// and between successive regular renders (the inter-step error).
void RenderPlayback(const Study& s, keyblock::KeyBlockReader& reader, const RenderOptions& ro, nlohmann::json& j) {
  RenderRequest req;
  req.mode = RenderMode::kDvr;
  req.width = req.height = ro.size;
  req.camera.azimuth_deg = ro.azimuth;
  req.camera.elevation_deg = ro.elevation;
  // The three renders compare pixel by pixel, and the render of one decoded frame could
  // see only that frame's visible part: one fixed framing, the one Tables 2.5-2.6 were
  // measured with.
  req.camera.fit = CameraFit::kBox;
  const std::string tf_name = !ro.tf.empty() ? ro.tf : (s.modality == "CT" ? "ct-bone" : "mr-default");
  auto tf = TransferFunction::Load(tf_name);
  if (!tf.ok()) {
    j["render_error"] = std::string(tf.status().message());
    return;
  }
  req.tf = *tf;
  // One backend (one context) per role: the regular renders of the raw and of the decoded
  // frames and the KeyImages each keep their own resident data.
  std::unique_ptr<RenderBackend> backends[3];
  for (auto& b : backends) {
    auto made = MakeRenderBackend(ro.backend, nullptr);
    if (!made.ok()) {
      j["render_error"] = std::string(made.status().message());
      return;
    }
    b = std::move(*made);
  }
  RenderBackend &regular_backend = *backends[0], &keyimage_backend = *backends[1], &decoded_backend = *backends[2];
  StudyBrickSource raw(s);
  KeyImageRenderer keyimages(reader, keyimage_backend, {raw.StudyRange(), ro.reuse});
  double regular_s = 0, keyimage_s = 0;
  double e_a = 0, e_t = 0, d_a = 0, d_t = 0, i_a = 0, i_t = 0;
  int64_t rendered = 0, reused = 0;
  std::vector<uint8_t> previous;
  for (int64_t t = 0; t < s.dims().t; ++t) {
    req.frame = t;
    auto t0 = Clock::now();
    auto ref = regular_backend.Render(s, raw, req);
    regular_s += Since(t0);
    t0 = Clock::now();
    auto kim = keyimages.Render(req);
    keyimage_s += Since(t0);
    if (!ref.ok() || !kim.ok()) {
      j["render_error"] = std::string((!ref.ok() ? ref.status() : kim.status()).message());
      return;
    }
    rendered += kim->stats.keyimages_rendered;
    if (ro.trace) {
      std::cerr << "frame " << t << ": regular " << ref->stats.ms << " ms, keyimage " << kim->stats.ms << " ms (prepare "
                << kim->stats.prepare_ms << ", render " << kim->stats.keyimage_ms << " for "
                << kim->stats.keyimages_rendered << ", compose " << kim->stats.compose_ms << " for "
                << kim->stats.blocks_composed << ")\n";
    }
    reused += kim->stats.keyimages_reused;
    auto frame = reader.DecodeFrame(t);
    if (!frame.ok()) {
      j["render_error"] = std::string(frame.status().message());
      return;
    }
    StudyBrickSource decoded_source(*frame, raw.StudyRange());
    RenderRequest r0 = req;
    r0.frame = 0;
    auto dec = decoded_backend.Render(*frame, decoded_source, r0);
    if (!dec.ok()) {
      j["render_error"] = std::string(dec.status().message());
      return;
    }
    const std::vector<uint8_t> a = ref->ToRgba8(), b = kim->ToRgba8(), c = dec->ToRgba8();
    const ImageView va{ref->width, ref->height, 4, a}, vb{kim->width, kim->height, 4, b}, vc{dec->width, dec->height, 4, c};
    const ImageError e = CompareImages(va, vb).value(), ed = CompareImages(va, vc).value();
    e_a += e.e_a;
    e_t += e.e_t;
    d_a += ed.e_a;
    d_t += ed.e_t;
    if (!previous.empty()) {
      const ImageError ei = CompareImages({ref->width, ref->height, 4, previous}, va).value();
      i_a += ei.e_a;
      i_t += ei.e_t;
    }
    previous = a;
  }
  const double n = static_cast<double>(s.dims().t);
  j["render"] = {{"backend", regular_backend.name()}, {"size", ro.size}, {"azimuth", ro.azimuth}, {"elevation", ro.elevation},
                 {"tf", tf_name},
                 {"reuse", ro.reuse == KeyImageReuse::kKeyBlock ? "keyblock" : "neighbourhood"}};
  j["regular_ms"] = 1e3 * regular_s / n;
  j["keyimage_ms"] = 1e3 * keyimage_s / n;
  j["render_speedup"] = regular_s / keyimage_s;
  j["keyimages_rendered"] = rendered;
  j["keyimages_reused"] = reused;
  j["e_a"] = e_a / n;
  j["e_t"] = e_t / n;
  j["decoded_e_a"] = d_a / n;
  j["decoded_e_t"] = d_t / n;
  j["inter_step_e_a"] = n > 1 ? nlohmann::json(i_a / (n - 1)) : nlohmann::json(nullptr);
  j["inter_step_e_t"] = n > 1 ? nlohmann::json(i_t / (n - 1)) : nlohmann::json(nullptr);
}

void Run(const std::string& name, const Study& s, std::array<int, 3> block, const std::vector<double>& dthres,
         const RenderOptions& ro) {
  for (double d : dthres) {
    keyblock::KeyBlockOptions o;
    o.block = block;
    o.dthres = d;
    std::string bytes;
    auto st = keyblock::EncodeKeyBlock(s, o, bytes);
    if (!st.ok()) {
      std::cout << nlohmann::json{{"kind", "keyblock"}, {"dataset", name}, {"error", std::string(st.status().message())}}.dump()
                << std::endl;
      continue;
    }
    auto reader = keyblock::KeyBlockReader::Open(container::MemorySource(bytes, name + ".kbk")).value();
    const auto t0 = Clock::now();
    keyblock::KeyBlockPlayer player(*reader);
    Study decoded = Study::Create(s.dims(), s.type()).value();
    bool ok = true;
    for (int64_t t = 0; t < s.dims().t && ok; ++t) {
      auto f = player.Next();
      if (!f.ok()) {
        ok = false;
        break;
      }
      const auto src = f->FrameBytesView(0);
      std::copy(src.begin(), src.end(), decoded.FrameBytesMutable(t).begin());
    }
    const double decode_s = Since(t0);
    decoded.bits_stored = s.bits_stored;
    nlohmann::json j = {{"kind", "keyblock"},
                        {"dataset", name},
                        {"dthres", d},
                        {"block", block},
                        {"branching", o.branching},
                        {"bytes_in", s.TotalBytes()},
                        {"bytes_out", st->bytes},
                        {"space_savings", st->space_savings},
                        {"blocks", st->blocks},
                        {"keyblocks", st->keyblocks},
                        {"encode_s", st->encode_s},
                        {"encode_mb_s", s.TotalBytes() / 1e6 / st->encode_s},
                        {"decode_s", decode_s},
                        {"peak_resident_keyblocks", player.peak_resident()},
                        {"peak_resident_bytes", player.peak_resident_bytes()},
                        {"render_speedup", nullptr},
                        {"e_a", nullptr},
                        {"e_t", nullptr},
                        {"inter_step_e_a", nullptr},
                        {"inter_step_e_t", nullptr}};
    if (ro.enabled) RenderPlayback(s, *reader, ro, j);
    if (ok) {
      auto e = CompareStudies(s, decoded);
      if (e.ok()) {
        j["psnr_range_db"] = e->total.psnr_range_db;
        j["max_abs_err"] = e->total.max_abs_err;
        j["abs_err_p99"] = e->total.abs_err_p99;  // the tail under the maximum, as bench codec
        j["abs_err_p999"] = e->total.abs_err_p999;
      }
    } else {
      j["error"] = "playback failed";
    }
    std::cout << j.dump() << std::endl;
  }
}

// A malformed flag: a usage error (exit 2) with the hint to bench keyblock's usage.
int BadFlag(const char* message) {
  return ReportUsageError("voxcast-server", "bench keyblock", absl::InvalidArgumentError(message));
}

}  // namespace

int RunKeyBlockBench(const CliArgs& args) {
  std::vector<double> dthres = {0.10, 0.15, 0.20};
  if (args.Has("dthres")) {
    dthres.clear();
    for (absl::string_view p : absl::StrSplit(args.Get("dthres"), ',')) {
      double v;
      if (!absl::SimpleAtod(p, &v)) {
        return BadFlag("--dthres must be numbers separated by commas");
      }
      dthres.push_back(v);
    }
  }
  std::array<int, 3> block = {8, 8, 8};
  if (args.Has("block")) {
    std::vector<std::string> p = absl::StrSplit(args.Get("block"), 'x');
    if (p.size() != 3 || !absl::SimpleAtoi(p[0], &block[0]) || !absl::SimpleAtoi(p[1], &block[1]) ||
        !absl::SimpleAtoi(p[2], &block[2])) {
      return BadFlag("--block must be XxYxZ");
    }
  }
  RenderOptions ro;
  ro.enabled = !args.Has("no-render");
  if (args.Has("tf")) ro.tf = args.Get("tf");
  ro.trace = args.Has("trace");
  if (args.Has("backend")) ro.backend = args.Get("backend");
  if (args.Has("reuse")) {
    const std::string r = args.Get("reuse");
    if (r != "keyblock" && r != "neighbourhood") {
      return BadFlag("--reuse must be keyblock or neighbourhood");
    }
    ro.reuse = r == "keyblock" ? KeyImageReuse::kKeyBlock : KeyImageReuse::kNeighbourhood;
  }
  if (args.Has("size") && !absl::SimpleAtoi(args.Get("size"), &ro.size)) {
    return BadFlag("--size must be an integer");
  }
  if ((args.Has("azimuth") && !absl::SimpleAtod(args.Get("azimuth"), &ro.azimuth)) ||
      (args.Has("elevation") && !absl::SimpleAtod(args.Get("elevation"), &ro.elevation))) {
    return BadFlag("--azimuth and --elevation must be numbers");
  }
  if (args.Has("input")) {
    auto s = LoadStudy(args.Get("input"));
    if (!s.ok()) {
      std::cerr << "voxcast-server: " << s.status().message() << "\n";
      return 1;
    }
    Run(args.Get("input"), *s, block, dthres, ro);
    return 0;
  }
  const std::string data = "../shared/data";
  if (!std::filesystem::exists(data)) {
    std::cerr << "voxcast-server: bench keyblock needs --input or ../shared/data\n";
    return 1;
  }
  // --only NAME: the series whose name contains NAME.
  const std::string only = args.Has("only") ? args.Get("only") : "";
  auto wanted = [&](const std::string& name) { return name.find(only) != std::string::npos; };
  for (const char* name : {"mr_asl4d_philips_3dpcasl", "mr_fmri4d_ge_epi", "mr_epi4d_ge_brain"}) {
    if (!wanted(name)) continue;
    auto s = LoadStudy(data + "/" + name + "/dicom");
    if (s.ok()) Run(name, *s, args.Has("block") ? block : std::array<int, 3>{8, 8, 4}, dthres, ro);
  }
  if (!wanted("ct_chest_cardiac_contrast")) return 0;
  auto chest = LoadStudy(data + "/ct_chest_lidc0314/dicom");
  if (chest.ok()) {
    auto series = ChestSeries(*chest, 8);
    if (series.ok()) {
      Run("ct_chest_cardiac_contrast", *series, args.Has("block") ? block : std::array<int, 3>{16, 16, 16}, dthres, ro);
    }
  }
  return 0;
}

}  // namespace voxcast
