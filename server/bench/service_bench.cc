#include "server/bench/service_bench.h"

#include <signal.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <random>
#include <sstream>
#include <thread>

#include <grpcpp/grpcpp.h>
#include <nlohmann/json.hpp>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "client/lib/client.h"
#include "client/lib/fetch.h"
#include "common/base/status_macros.h"
#include "common/codec/container/metadata.h"
#include "common/base/proc_status.h"
#include "common/metrics/metrics.h"
#include "common/volume/nrrd.h"
#include "common/volume/volume_io.h"
#include "server/bench/service_load.h"
#include "server/render/image_io.h"

namespace voxcast {
namespace {

namespace fs = std::filesystem;

int Fail(const std::string& why) {
  std::cerr << "voxcast-server: bench service: " << why << "\n";
  return 1;
}

// The server under test: this binary's `serve`, killed with the bench if the bench dies.
class ServerChild {
 public:
  absl::Status Start(const std::vector<std::string>& serve_args, const std::string& dir) {
    std::string self = fs::read_symlink("/proc/self/exe").string();
    std::vector<std::string> argv = {self, "serve", "--listen", "127.0.0.1:0", "--store", dir + "/store"};
    argv.insert(argv.end(), serve_args.begin(), serve_args.end());
    const std::string out = dir + "/serve.out", err = dir + "/serve.err";
    const pid_t parent = getpid();
    pid_ = fork();
    if (pid_ == 0) {
      prctl(PR_SET_PDEATHSIG, SIGKILL);
      if (getppid() != parent) _exit(127);
      if (!freopen(out.c_str(), "w", stdout) || !freopen(err.c_str(), "w", stderr)) _exit(127);
      std::vector<char*> a;
      for (const std::string& s : argv) a.push_back(const_cast<char*>(s.c_str()));
      a.push_back(nullptr);
      execv(a[0], a.data());
      _exit(127);
    }
    if (pid_ < 0) return absl::InternalError("fork failed");
    for (int i = 0; i < 400 && port_ == 0; ++i) {
      std::this_thread::sleep_for(std::chrono::milliseconds(25));
      std::ifstream f(out);
      std::string line;
      if (!std::getline(f, line) || line.empty()) continue;
      const auto j = nlohmann::json::parse(line, nullptr, false);
      if (j.is_object() && j.contains("port")) port_ = j["port"].get<int>();
    }
    if (port_ == 0) {
      std::ifstream e(err);
      std::stringstream ss;
      ss << e.rdbuf();
      return absl::UnavailableError(absl::StrCat("the server did not start: ", ss.str()));
    }
    return absl::OkStatus();
  }
  ~ServerChild() {
    if (pid_ > 0) {
      kill(pid_, SIGTERM);
      for (int i = 0; i < 100; ++i) {
        if (waitpid(pid_, nullptr, WNOHANG) == pid_) return;
        std::this_thread::sleep_for(std::chrono::milliseconds(50));
      }
      kill(pid_, SIGKILL);
      waitpid(pid_, nullptr, 0);
    }
  }
  pid_t pid() const { return pid_; }
  std::string address() const { return absl::StrCat("127.0.0.1:", port_); }

 private:
  pid_t pid_ = -1;
  int port_ = 0;
};

}  // namespace

const std::set<std::string>& ServiceBenchValuedOptions() {
  static const auto* s = new std::set<std::string>{"sessions", "seconds",   "codecs",    "modes",
                                                   "formats",  "fetches",   "synthetic", "synthetic-codecs"};
  return *s;
}

namespace {

struct BenchSetup {
  std::string input, abs_input, dir;
  std::vector<int> counts;
  std::vector<std::string> codecs, modes, formats;
  double seconds = 10;
  int width = 512, height = 512, fetches = 5;
  std::vector<std::string> serve_args;
  std::vector<std::string> synthetic;       // "mirror", "motion": 1 GiB studies made from the input
  std::vector<std::string> synthetic_codecs;
};

// Index `i` of an axis of `k` copies of `n` voxels, every other copy mirrored (so the
// copies meet without a seam).
int64_t Mirrored(int64_t i, int64_t n) {
  const int64_t copy = i / n, j = i % n;
  return copy % 2 ? n - 1 - j : j;
}

// The known smooth motion of the "motion" series: frame t is the input moved by this many
// voxels (a closed loop over 16 frames, at most 6 voxels in x and 4 in y).
std::array<int64_t, 3> MotionOf(int64_t t) {
  const double phase = 2 * M_PI * static_cast<double>(t) / 16;
  return {std::lround(6 * std::sin(phase)), std::lround(4 * std::sin(phase + 1)), 0};
}

// A 1 GiB study made from `in` (16-bit, one frame): "mirror", the input mirrored into twice
// its width and height and four times its depth (1024 x 1024 x 512 from the chest CT);
// "motion", 16 frames of it moved by MotionOf (edges replicated). Written as raw NRRD.
template <typename T>
void FillSynthetic(const Study& in, const std::string& kind, Study& out) {
  const Dims d = in.dims(), o = out.dims();
  auto src = in.Frame<T>(0);
  for (int64_t t = 0; t < o.t; ++t) {
    auto dst = out.Frame<T>(t);
    const std::array<int64_t, 3> m = kind == "motion" ? MotionOf(t) : std::array<int64_t, 3>{0, 0, 0};
    for (int64_t z = 0; z < o.z; ++z)
      for (int64_t y = 0; y < o.y; ++y)
        for (int64_t x = 0; x < o.x; ++x) {
          int64_t sx, sy, sz;
          if (kind == "mirror") {
            sx = Mirrored(x, d.x), sy = Mirrored(y, d.y), sz = Mirrored(z, d.z);
          } else {
            sx = std::clamp<int64_t>(x - m[0], 0, d.x - 1), sy = std::clamp<int64_t>(y - m[1], 0, d.y - 1), sz = z;
          }
          dst[out.Index(x, y, z)] = src[in.Index(sx, sy, sz)];
        }
  }
}

absl::StatusOr<std::string> WriteSynthetic(const std::string& input, const std::string& kind, const std::string& dir) {
  VOXCAST_ASSIGN_OR_RETURN(Study in, LoadStudy(input));
  if (in.dims().t != 1 || VoxelSize(in.type()) != 2) {
    return absl::InvalidArgumentError(absl::StrCat("--synthetic needs a 16-bit 3-D input; ", input, " is not"));
  }
  const Dims d = in.dims();
  const Dims o = kind == "mirror" ? Dims{2 * d.x, 2 * d.y, 4 * d.z, 1} : Dims{d.x, d.y, d.z, 16};
  VOXCAST_ASSIGN_OR_RETURN(Study out, Study::CreateUninitialized(o, in.type()));
  container::CopyStudyMetadata(in, {0, 0, 0}, 0, 1, out);
  out.frame_times_s.clear();
  if (kind == "motion") {
    for (int64_t t = 0; t < o.t; ++t) out.frame_times_s.push_back(static_cast<double>(t));
  }
  out.series_uid = absl::StrCat(in.series_uid, ".", kind);
  out.series_description = absl::StrCat("synthetic: ", in.series_description, " ",
                                        kind == "mirror" ? "mirrored into 2x2x4 copies" : "over 16 frames, moving");
  if (in.type() == VoxelType::kI16) FillSynthetic<int16_t>(in, kind, out);
  else FillSynthetic<uint16_t>(in, kind, out);
  const std::string path = absl::StrCat(dir, "/", kind, ".nrrd");
  VOXCAST_RETURN_IF_ERROR(WriteNrrd(out, path));
  return path;
}

absl::StatusOr<std::vector<std::string>> ParseList(const std::string& text, const std::set<std::string>& allowed,
                                                   const char* flag) {
  std::vector<std::string> out;
  for (absl::string_view part : absl::StrSplit(text, ',', absl::SkipEmpty())) {
    if (!allowed.count(std::string(part))) {
      return absl::InvalidArgumentError(absl::StrCat("--", flag, ": '", part, "' is not one of ",
                                                     absl::StrJoin(allowed, ", ")));
    }
    out.emplace_back(part);
  }
  if (out.empty()) return absl::InvalidArgumentError(absl::StrCat("--", flag, " is empty"));
  return out;
}

v1::Codec WireCodec(const std::string& codec) {
  return codec == "esw" ? v1::CODEC_ESW : codec == "keyblock" ? v1::CODEC_KEYBLOCK : v1::CODEC_ORIGINAL;
}

v1::ImageFormat WireFormat(const std::string& f) {
  return f == "png" ? v1::IMAGE_PNG : f == "exr" ? v1::IMAGE_EXR : f == "webp" ? v1::IMAGE_WEBP : v1::IMAGE_JPEG;
}

nlohmann::json TimingsJson(const v1::FrameTimings& t) {
  return {{"open_ms", t.open_ms()},   {"wait_ms", t.wait_ms()},     {"plan_ms", t.plan_ms()},
          {"bricks_ms", t.bricks_ms()}, {"cast_ms", t.cast_ms()},   {"encode_ms", t.encode_ms()},
          {"total_ms", t.total_ms()}, {"previous_send_ms", t.previous_send_ms()}};
}

double Median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[v.size() / 2];
}

// What one codec's run measured before and beside the rotations.
struct CodecFacts {
  uint64_t study_bytes = 0, input_bytes = 0;
  double ingest_s = 0, encode_s = 0;
  double first_frame_ms = -1, first_full_frame_ms = -1;
  nlohmann::json first_timings, first_preview_timings;
  nlohmann::json formats = nlohmann::json::object();  // per image format: bytes, encode_ms
  nlohmann::json fetch = nullptr;                       // fetch_decode_ms against render_ms
  int64_t frames_t = 1;
};

struct Rgb {
  int width = 0, height = 0;
  std::vector<uint8_t> rgb;
};

// A frame's image as 8-bit RGB (JPEG, PNG or WebP, through their libraries; a PNG is
// opaque over the session's background, as it was sent).
absl::StatusOr<Rgb> DecodeFrameImage(const v1::RenderedFrame& f) {
  absl::StatusOr<Rgba8Image> rgba = f.format() == v1::IMAGE_JPEG   ? DecodeJpeg(f.image())
                                    : f.format() == v1::IMAGE_PNG  ? DecodePng(f.image())
                                    : f.format() == v1::IMAGE_WEBP ? DecodeWebp(f.image())
                                                                   : absl::InvalidArgumentError("an EXR frame");
  if (!rgba.ok()) return rgba.status();
  Rgb out;
  out.width = rgba->width;
  out.height = rgba->height;
  out.rgb.resize(static_cast<size_t>(out.width) * out.height * 3);
  for (size_t i = 0; i < static_cast<size_t>(out.width) * out.height; ++i) {
    for (int c = 0; c < 3; ++c) out.rgb[i * 3 + c] = rgba->rgba[i * 4 + c];
  }
  return out;
}

// PSNR (dB, peak 255, RGB) of `small` scaled bilinearly to `full`'s size against `full`.
double UpscaledPsnr(const Rgb& small, const Rgb& full) {
  double se = 0;
  const double sx = static_cast<double>(small.width) / full.width, sy = static_cast<double>(small.height) / full.height;
  for (int y = 0; y < full.height; ++y) {
    const double fy = std::clamp((y + 0.5) * sy - 0.5, 0.0, small.height - 1.0);
    const int y0 = static_cast<int>(fy), y1 = std::min(y0 + 1, small.height - 1);
    const double wy = fy - y0;
    for (int x = 0; x < full.width; ++x) {
      const double fx = std::clamp((x + 0.5) * sx - 0.5, 0.0, small.width - 1.0);
      const int x0 = static_cast<int>(fx), x1 = std::min(x0 + 1, small.width - 1);
      const double wx = fx - x0;
      for (int c = 0; c < 3; ++c) {
        auto at = [&](int xx, int yy) { return static_cast<double>(small.rgb[(static_cast<size_t>(yy) * small.width + xx) * 3 + c]); };
        const double v = (1 - wy) * ((1 - wx) * at(x0, y0) + wx * at(x1, y0)) + wy * ((1 - wx) * at(x0, y1) + wx * at(x1, y1));
        const double d = v - full.rgb[(static_cast<size_t>(y) * full.width + x) * 3 + c];
        se += d * d;
      }
    }
  }
  return Psnr(se / (3.0 * full.width * full.height), 255);
}

// The cold first frame: one still control on a fresh server process, its previews counted.
absl::Status ColdFirstFrame(VoxcastClient& client, v1::RenderParams params, CodecFacts& facts) {
  params.set_format(v1::IMAGE_FORMAT_UNSPECIFIED);  // what a viewer at rest gets: PNG
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::minutes(5));
  client.PrepareContext(ctx);
  const auto opened = std::chrono::steady_clock::now();
  auto stream = client.renderer().Session(&ctx);
  v1::RenderControl control;
  control.set_control_id(1);
  control.set_accept_preview(true);
  *control.mutable_params() = params;
  if (!stream->Write(control)) return absl::UnavailableError("the cold session broke on its first control");
  v1::RenderedFrame f, preview;
  while (stream->Read(&f)) {
    if (f.error_code() != 0) return absl::InternalError(absl::StrCat("cold first frame: ", f.error()));
    const double ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - opened).count();
    if (facts.first_frame_ms < 0) facts.first_frame_ms = ms;
    if (f.more_follows()) {
      preview = f;
      facts.first_preview_timings = TimingsJson(f.timings());
      facts.first_preview_timings["width"] = f.width();
      facts.first_preview_timings["height"] = f.height();
      facts.first_preview_timings["render_ms"] = f.render_ms();
      facts.first_preview_timings["bytes"] = f.image().size();
      facts.first_preview_timings["method"] = f.method();
      continue;
    }
    facts.first_full_frame_ms = ms;
    facts.first_timings = TimingsJson(f.timings());
    facts.first_timings["render_ms"] = f.render_ms();
    break;
  }
  if (!preview.image().empty() && !f.image().empty()) {
    // How far the preview is from the full frame it stood in for (both as sent: a JPEG
    // preview against the PNG full frame).
    absl::StatusOr<Rgb> small = DecodeFrameImage(preview);
    absl::StatusOr<Rgb> full = DecodeFrameImage(f);
    if (small.ok() && full.ok()) facts.first_preview_timings["psnr_vs_full_db"] = UpscaledPsnr(*small, *full);
  }
  stream->WritesDone();
  const grpc::Status st = stream->Finish();
  if (!st.ok()) return absl::UnavailableError(absl::StrCat("cold session: ", st.error_message()));
  if (facts.first_full_frame_ms < 0) return absl::InternalError("the cold session sent no full frame");
  return absl::OkStatus();
}

// Full frames at rest in each image format: bytes and encode time (one-shot renders, warm).
absl::Status FormatsAtRest(VoxcastClient& client, v1::RenderParams params, const std::vector<std::string>& formats,
                           CodecFacts& facts) {
  for (const std::string& name : formats) {
    std::vector<double> bytes, encode_ms, render_ms;
    for (int i = 0; i < 5; ++i) {
      params.set_format(WireFormat(name));
      params.set_azimuth_deg(15.0 * i);
      VOXCAST_ASSIGN_OR_RETURN(v1::RenderedFrame f, client.Render(params));
      bytes.push_back(static_cast<double>(f.image().size()));
      encode_ms.push_back(f.encode_ms());
      render_ms.push_back(f.render_ms());
    }
    facts.formats[name] = {{"bytes_per_frame", Median(bytes)},
                           {"encode_ms", Median(encode_ms)},
                           {"render_ms", Median(render_ms)}};
  }
  return absl::OkStatus();
}

// A random frame fetched as units and decoded locally (a fresh fetch each time, over the
// warm connection), against the server rendering that frame in full.
absl::Status FetchAgainstRender(VoxcastClient& client, v1::RenderParams params, int fetches, CodecFacts& facts) {
  std::mt19937_64 rng(19);
  std::vector<double> fetch_ms, render_ms, bytes;
  for (int i = 0; i < fetches; ++i) {
    const int64_t t = static_cast<int64_t>(rng() % static_cast<uint64_t>(facts.frames_t));
    FetchStats stats;
    const auto t0 = std::chrono::steady_clock::now();
    absl::StatusOr<Study> frame = FetchFrame(client.blocks(), params.study_id(), params.codec(), t, std::nullopt,
                                             std::chrono::seconds(120), &stats);
    if (!frame.ok()) return frame.status();
    fetch_ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
    bytes.push_back(static_cast<double>(stats.bytes_received));
    params.set_frame(t);
    params.set_format(v1::IMAGE_JPEG);
    VOXCAST_ASSIGN_OR_RETURN(v1::RenderedFrame f, client.Render(params));
    render_ms.push_back(f.timings().total_ms());
  }
  facts.fetch = {{"fetch_decode_ms", Median(fetch_ms)},
                 {"fetch_decode_max_ms", *std::max_element(fetch_ms.begin(), fetch_ms.end())},
                 {"fetch_bytes", Median(bytes)},
                 {"render_ms", Median(render_ms)},
                 {"fetches", fetches}};
  return absl::OkStatus();
}

uint64_t PathBytes(const std::string& path) {
  std::error_code ec;
  if (!fs::is_directory(path, ec)) return fs::file_size(path, ec);
  uint64_t total = 0;
  for (const auto& e : fs::recursive_directory_iterator(path, ec)) {
    if (e.is_regular_file(ec)) total += e.file_size(ec);
  }
  return total;
}

using Clock = std::chrono::steady_clock;
double SecondsSince(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

// One codec: a fresh store, ingest and encode, then a fresh server process for the cold
// first frame, the rotations, the formats and the fetches. Prints its lines.
// The `slice` line: axial slices at native spacing as a reading page pages through them, on
// a server started again (cold: the study not open, no brick decoded): the first slice
// (cold_ms), the same slice again (warm_ms, median of 9), and paging through 32 consecutive
// slices from the middle (page_ms median and p99: a new brick layer every 32 slices).
absl::Status SliceLine(const BenchSetup& b, const std::string& dir, const std::string& study_id,
                       const std::string& codec, v1::Codec wire, const CodecFacts& facts) {
  ServerChild server;
  VOXCAST_RETURN_IF_ERROR(server.Start(b.serve_args, dir));
  VoxcastClient client(server.address());
  VOXCAST_ASSIGN_OR_RETURN(v1::StudyInfo info, client.GetStudy(study_id));
  const int64_t mid = info.dims(2) / 2;
  v1::RenderParams p;
  p.set_study_id(study_id);
  p.set_codec(wire);
  p.mutable_slice()->set_plane("axial");
  p.mutable_slice()->set_index(mid);
  p.set_format(v1::IMAGE_PNG);
  auto timed = [&](v1::RenderedFrame* out) -> absl::StatusOr<double> {
    const auto t0 = Clock::now();
    VOXCAST_ASSIGN_OR_RETURN(*out, client.Render(p));
    return std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
  };
  v1::RenderedFrame f;
  VOXCAST_ASSIGN_OR_RETURN(const double cold_ms, timed(&f));
  const nlohmann::json cold_timings = {{"open_ms", f.timings().open_ms()},
                                       {"bricks_ms", f.timings().bricks_ms()},
                                       {"encode_ms", f.timings().encode_ms()},
                                       {"total_ms", f.timings().total_ms()}};
  std::vector<double> warm, page;
  for (int i = 0; i < 9; ++i) {
    VOXCAST_ASSIGN_OR_RETURN(double ms, timed(&f));
    warm.push_back(ms);
  }
  for (int64_t k = mid; k < std::min<int64_t>(info.dims(2), mid + 32); ++k) {
    p.mutable_slice()->set_index(k);
    VOXCAST_ASSIGN_OR_RETURN(double ms, timed(&f));
    page.push_back(ms);
  }
  auto pct = [](std::vector<double> v, double q) {
    std::sort(v.begin(), v.end());
    return v.empty() ? 0.0 : v[static_cast<size_t>(q * (v.size() - 1))];
  };
  nlohmann::json j = {{"kind", "service"},
                      {"view", "slice"},
                      {"dataset", b.input},
                      {"codec", codec},
                      {"study_bytes", facts.study_bytes},
                      {"plane", "axial"},
                      {"width", f.width()},
                      {"height", f.height()},
                      {"cold_ms", cold_ms},
                      {"cold_timings", cold_timings},
                      {"warm_ms", pct(warm, 0.5)},
                      {"page_ms", pct(page, 0.5)},
                      {"page_p99_ms", pct(page, 0.99)},
                      {"bytes_per_frame", f.image().size()},
                      {"bricks_total", f.bricks_total()},
                      {"bricks_skipped", f.bricks_skipped()},
                      {"lossy", f.source().lossy()},
                      {"server_rss_mb", ProcStatusKb(server.pid(), "VmHWM") / 1024.0}};
  std::cout << j.dump() << std::endl;
  return absl::OkStatus();
}

absl::Status BenchCodec(const BenchSetup& b, const std::string& codec) {
  const std::string dir = absl::StrCat(b.dir, "/", codec);
  std::error_code ec;
  fs::create_directories(dir, ec);
  CodecFacts facts;
  facts.input_bytes = PathBytes(b.abs_input);
  std::string study_id;
  const v1::Codec wire = WireCodec(codec);
  {
    ServerChild server;
    VOXCAST_RETURN_IF_ERROR(server.Start(b.serve_args, dir));
    VoxcastClient client(server.address());
    const auto t0 = Clock::now();
    absl::StatusOr<v1::StudyInfo> study = client.Ingest(b.abs_input);
    if (!study.ok()) return absl::Status(study.status().code(), absl::StrCat("ingest: ", study.status().message()));
    facts.ingest_s = SecondsSince(t0);
    study_id = study->study_id();
    facts.study_bytes = study->encodings(0).bytes();
    facts.frames_t = std::max<int64_t>(1, study->dims_size() >= 4 ? study->dims(3) : 1);
    if (wire != v1::CODEC_ORIGINAL) {
      std::map<std::string, std::string> params;
      if (codec == "keyblock") params = {{"block", "8x8x4"}, {"dthres", "0.15"}};
      const auto t1 = Clock::now();
      VOXCAST_ASSIGN_OR_RETURN(v1::Job job, client.SubmitEncode(study_id, wire, params));
      absl::StatusOr<v1::Job> done = client.WatchJob(job.job_id(), [](const v1::Job&) {}, std::chrono::hours(2));
      if (!done.ok() || done->state() != v1::JOB_SUCCEEDED) {
        return absl::InternalError(absl::StrCat("encode: ", done.ok() ? done->error() : std::string(done.status().message())));
      }
      facts.encode_s = SecondsSince(t1);
      facts.study_bytes = done->result().bytes();
    }
  }  // the server exits: what follows starts cold
  ServerChild server;
  VOXCAST_RETURN_IF_ERROR(server.Start(b.serve_args, dir));
  VoxcastClient client(server.address());
  // A server that has started: it answers server-info, whose render backend is made (as
  // each worker's is at start). Its caches are empty: the study has not been opened.
  VOXCAST_RETURN_IF_ERROR(client.GetServerInfo().status());
  v1::RenderParams params;
  params.set_study_id(study_id);
  params.set_codec(wire);
  params.set_width(b.width);
  params.set_height(b.height);
  params.set_elevation_deg(20);
  params.set_format(v1::IMAGE_JPEG);
  VOXCAST_RETURN_IF_ERROR(ColdFirstFrame(client, params, facts));
  const int64_t cold_rss_kb = ProcStatusKb(server.pid(), "VmHWM");

  auto line = [&](const std::string& mode, int sessions) {
    nlohmann::json j = {{"kind", "service"},
                        {"dataset", b.input},
                        {"codec", codec},
                        {"mode", mode},
                        {"width", b.width},
                        {"height", b.height},
                        {"study_bytes", facts.study_bytes},
                        {"input_bytes", facts.input_bytes},
                        {"frames_t", facts.frames_t},
                        {"ingest_s", facts.ingest_s},
                        {"ingest_mb_per_s", facts.ingest_s > 0 ? facts.input_bytes / 1048576.0 / facts.ingest_s : 0.0},
                        {"first_frame_ms", facts.first_frame_ms},
                        {"first_full_frame_ms", facts.first_full_frame_ms},
                        {"first_frame_timings", facts.first_timings},
                        {"cold_server_rss_mb", cold_rss_kb / 1024.0}};
    if (wire != v1::CODEC_ORIGINAL) {
      j["encode_s"] = facts.encode_s;
      j["encode_mb_per_s"] = facts.encode_s > 0 ? facts.input_bytes / 1048576.0 / facts.encode_s : 0.0;
    }
    if (!facts.first_preview_timings.is_null()) j["first_preview"] = facts.first_preview_timings;
    if (sessions > 0) j["sessions"] = sessions;
    return j;
  };

  double one_fps = 0;
  for (const std::string& mode : b.modes) {
    for (int n : b.counts) {
      SessionLoadOptions o;
      o.address = server.address();
      o.seconds = b.seconds;
      o.moving = mode == "moving";
      o.params = params;
      o.sessions = n;
      {
        std::ofstream clear(absl::StrCat("/proc/", server.pid(), "/clear_refs"));
        clear << "5";  // VmHWM := VmRSS, so the peak below is this run's
      }
      VOXCAST_ASSIGN_OR_RETURN(SessionLoadResult r, RunSessionLoad(o));
      const int64_t peak_kb = ProcStatusKb(server.pid(), "VmHWM");
      if (n == b.counts.front()) one_fps = r.fps();
      double slowest = 1e300, fastest = 0;
      for (size_t k = 0; k < r.session_frames.size(); ++k) {
        slowest = std::min(slowest, r.session_fps(k));
        fastest = std::max(fastest, r.session_fps(k));
      }
      nlohmann::json j = line(mode, n);
      j.update({{"view", "rotate"},
                {"seconds", r.seconds},
                {"fps", r.fps()},
                {"p50_ms", r.latency_percentile(0.5)},
                {"p99_ms", r.latency_percentile(0.99)},
                {"bytes_per_frame", r.frames > 0 ? static_cast<double>(r.image_bytes) / r.frames : 0.0},
                {"errors", r.errors},
                {"frames", r.frames},
                {"stage_means", TimingsJson(r.mean_timings)},
                {"render_ms", r.mean_render_ms},
                {"slowest_session_fps", slowest},
                {"fastest_session_fps", fastest},
                {"slowest_over_fastest", r.slowest_over_fastest()},
                {"aggregate_over_first", one_fps > 0 ? nlohmann::json(r.fps() / one_fps) : nlohmann::json(nullptr)},
                {"server_rss_mb", peak_kb / 1024.0}});
      if (auto info = client.GetServerInfo(); info.ok()) {
        j["cache_mb"] = (info->cache_bytes() + info->cache_external_bytes()) / 1048576.0;
        j["cache_budget_mb"] = info->cache_budget_bytes() / 1048576.0;
        j["render_workers"] = info->render_workers();
        j["backend"] = info->render_backend();
        j["renderer"] = info->renderer();
      }
      if (!r.first_errors.empty()) j["first_errors"] = r.first_errors;
      std::cout << j.dump() << std::endl;
    }
  }
  VOXCAST_RETURN_IF_ERROR(FormatsAtRest(client, params, b.formats, facts));
  if (wire != v1::CODEC_ORIGINAL && b.fetches > 0) VOXCAST_RETURN_IF_ERROR(FetchAgainstRender(client, params, b.fetches, facts));
  nlohmann::json j = line("rest", 0);
  j["view"] = "formats_and_fetch";
  j["formats"] = facts.formats;
  if (!facts.fetch.is_null()) j.update(facts.fetch);
  j["server_rss_mb"] = ProcStatusKb(server.pid(), "VmHWM") / 1024.0;
  std::cout << j.dump() << std::endl;
  return SliceLine(b, dir, study_id, codec, wire, facts);
}

}  // namespace

int RunServiceBench(const CliArgs& args) {
  BenchSetup b;
  b.input = args.Get("input", "../shared/data/ct_chest_lidc0314/dicom");
  std::error_code ec;
  b.abs_input = fs::canonical(b.input, ec).string();
  if (ec) return Fail(absl::StrCat(b.input, ": not found"));
  // --codec (one) is the older spelling of --codecs.
  auto codecs = ParseList(args.Get("codecs", args.Get("codec", "original,esw,keyblock")), {"original", "esw", "keyblock"},
                          "codecs");
  auto modes = ParseList(args.Get("modes", args.Has("still") ? "still" : "moving,still"), {"moving", "still"}, "modes");
  auto formats = ParseList(args.Get("formats", "jpeg,png,webp"), {"jpeg", "png", "webp", "exr"}, "formats");
  for (const auto* l : {&codecs, &modes, &formats}) {
    if (!l->ok()) return Fail(std::string(l->status().message()));
  }
  b.codecs = *codecs;
  if (args.Has("synthetic")) {
    auto synthetic = ParseList(args.Get("synthetic"), {"mirror", "motion"}, "synthetic");
    auto synthetic_codecs = ParseList(args.Get("synthetic-codecs", "esw"), {"original", "esw", "keyblock"}, "synthetic-codecs");
    if (!synthetic.ok()) return Fail(std::string(synthetic.status().message()));
    if (!synthetic_codecs.ok()) return Fail(std::string(synthetic_codecs.status().message()));
    b.synthetic = *synthetic;
    b.synthetic_codecs = *synthetic_codecs;
  }
  b.modes = *modes;
  b.formats = *formats;
  for (absl::string_view c : absl::StrSplit(args.Get("sessions", "1,4,8"), ',', absl::SkipEmpty())) {
    int n;
    if (!absl::SimpleAtoi(c, &n) || n < 1 || n > 64) return Fail("--sessions takes counts 1..64, e.g. 1,4,8");
    b.counts.push_back(n);
  }
  if (b.counts.empty()) return Fail("--sessions is empty");
  if (args.Has("seconds") && (!absl::SimpleAtod(args.Get("seconds"), &b.seconds) || !(b.seconds > 0 && b.seconds <= 600))) {
    return Fail("--seconds takes 0..600");
  }
  if (args.Has("fetches") && (!absl::SimpleAtoi(args.Get("fetches"), &b.fetches) || b.fetches < 0 || b.fetches > 1000)) {
    return Fail("--fetches takes 0..1000");
  }
  if (args.Has("size")) {
    std::vector<std::string> wh = absl::StrSplit(args.Get("size"), 'x');
    if (wh.size() != 2 || !absl::SimpleAtoi(wh[0], &b.width) || !absl::SimpleAtoi(wh[1], &b.height) || b.width < 16 ||
        b.height < 16) {
      return Fail("--size takes WxH");
    }
  }
  b.dir = (fs::temp_directory_path() / absl::StrCat("voxcast-bench-service-", getpid())).string();
  fs::create_directories(b.dir, ec);
  struct Cleanup {
    std::string dir;
    ~Cleanup() {
      std::error_code e;
      fs::remove_all(dir, e);
    }
  } cleanup{b.dir};
  // The server may read the input's folder (a DICOM series' parent, a file's directory).
  b.serve_args = {"--ingest-root", fs::path(b.abs_input).parent_path().string(), "--cache-mb", args.Get("cache-mb", "1024")};
  if (args.Has("backend")) b.serve_args.insert(b.serve_args.end(), {"--backend", args.Get("backend")});
  for (const std::string& codec : b.codecs) {
    if (absl::Status s = BenchCodec(b, codec); !s.ok()) return Fail(absl::StrCat(codec, ": ", s.message()));
  }
  // The 1 GiB studies: cost should follow what is seen, not the study's size.
  const std::string inputs = b.dir + "/input";
  for (const std::string& kind : b.synthetic) {
    fs::create_directories(inputs, ec);
    absl::StatusOr<std::string> path = WriteSynthetic(b.abs_input, kind, inputs);
    if (!path.ok()) return Fail(absl::StrCat("--synthetic ", kind, ": ", path.status().message()));
    BenchSetup big = b;
    big.input = absl::StrCat("synthetic:", kind, ":", b.input);
    big.abs_input = *path;
    big.serve_args = {"--ingest-root", inputs, "--cache-mb", args.Get("cache-mb", "1024")};
    if (args.Has("backend")) big.serve_args.insert(big.serve_args.end(), {"--backend", args.Get("backend")});
    for (const std::string& codec : b.synthetic_codecs) {
      if (absl::Status s = BenchCodec(big, codec); !s.ok()) return Fail(absl::StrCat(kind, " ", codec, ": ", s.message()));
    }
    fs::remove(*path, ec);
  }
  return 0;
}

}  // namespace voxcast
