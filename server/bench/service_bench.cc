#include "server/bench/service_bench.h"

#include <signal.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <sstream>
#include <thread>

#include <nlohmann/json.hpp>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "client/lib/client.h"
#include "common/base/proc_status.h"
#include "server/bench/service_load.h"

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
  static const auto* s = new std::set<std::string>{"sessions", "seconds"};
  return *s;
}

int RunServiceBench(const CliArgs& args) {
  const std::string input = args.Get("input", "../shared/data/ct_chest_lidc0314/dicom");
  std::error_code ec;
  const std::string abs_input = fs::canonical(input, ec).string();
  if (ec) return Fail(absl::StrCat(input, ": not found"));
  const std::string codec = args.Get("codec", "esw");
  if (codec != "esw" && codec != "keyblock" && codec != "original") return Fail("--codec is esw, keyblock or original");
  std::vector<int> counts;
  for (absl::string_view c : absl::StrSplit(args.Get("sessions", "1,4,8,16"), ',', absl::SkipEmpty())) {
    int n;
    if (!absl::SimpleAtoi(c, &n) || n < 1 || n > 64) return Fail("--sessions takes counts 1..64, e.g. 1,4,8,16");
    counts.push_back(n);
  }
  double seconds = 10;
  if (args.Has("seconds") && (!absl::SimpleAtod(args.Get("seconds"), &seconds) || !(seconds > 0 && seconds <= 600))) {
    return Fail("--seconds takes 0..600");
  }
  int w = 512, h = 512;
  if (args.Has("size")) {
    std::vector<std::string> wh = absl::StrSplit(args.Get("size"), 'x');
    if (wh.size() != 2 || !absl::SimpleAtoi(wh[0], &w) || !absl::SimpleAtoi(wh[1], &h) || w < 16 || h < 16) {
      return Fail("--size takes WxH");
    }
  }
  const std::string dir = (fs::temp_directory_path() / absl::StrCat("voxcast-bench-service-", getpid())).string();
  fs::create_directories(dir, ec);
  struct Cleanup {
    std::string dir;
    ~Cleanup() {
      std::error_code e;
      fs::remove_all(dir, e);
    }
  } cleanup{dir};
  // The server may read the input's folder (a DICOM series' parent, a file's directory).
  std::vector<std::string> serve = {"--ingest-root", fs::path(abs_input).parent_path().string(), "--cache-mb",
                                    args.Get("cache-mb", "1024")};
  if (args.Has("backend")) serve.insert(serve.end(), {"--backend", args.Get("backend")});
  ServerChild server;
  if (absl::Status s = server.Start(serve, dir); !s.ok()) return Fail(std::string(s.message()));
  VoxcastClient client(server.address());
  absl::StatusOr<v1::StudyInfo> study = client.Ingest(abs_input);
  if (!study.ok()) return Fail(absl::StrCat("ingest: ", study.status().message()));
  uint64_t study_bytes = study->encodings(0).bytes();
  v1::Codec wire = v1::CODEC_ORIGINAL;
  if (codec != "original") {
    wire = codec == "esw" ? v1::CODEC_ESW : v1::CODEC_KEYBLOCK;
    std::map<std::string, std::string> params;
    if (codec == "keyblock") params = {{"block", "8x8x4"}, {"dthres", "0.15"}};
    auto job = client.SubmitEncode(study->study_id(), wire, params);
    if (!job.ok()) return Fail(absl::StrCat("encode: ", job.status().message()));
    auto done = client.WatchJob(job->job_id(), [](const v1::Job&) {});
    if (!done.ok() || done->state() != v1::JOB_SUCCEEDED) {
      return Fail(absl::StrCat("encode: ", done.ok() ? done->error() : std::string(done.status().message())));
    }
    study_bytes = done->result().bytes();
  }
  SessionLoadOptions o;
  o.address = server.address();
  o.seconds = seconds;
  o.moving = !args.Has("still");
  o.params.set_study_id(study->study_id());
  o.params.set_codec(wire);
  o.params.set_width(w);
  o.params.set_height(h);
  o.params.set_elevation_deg(20);
  o.params.set_format(v1::IMAGE_JPEG);
  double one_fps = 0;
  for (size_t i = 0; i < counts.size(); ++i) {
    o.sessions = counts[i];
    const int64_t before_kb = ProcStatusKb(server.pid(), "VmRSS");
    {
      std::ofstream clear(absl::StrCat("/proc/", server.pid(), "/clear_refs"));
      clear << "5";  // VmHWM := VmRSS, so the peak below is this run's
    }
    absl::StatusOr<SessionLoadResult> r = RunSessionLoad(o);
    if (!r.ok()) return Fail(std::string(r.status().message()));
    const int64_t peak_kb = ProcStatusKb(server.pid(), "VmHWM");
    auto info = client.GetServerInfo();
    if (counts[i] == 1) one_fps = r->fps();
    double slowest = 1e300, fastest = 0;
    for (size_t k = 0; k < r->session_frames.size(); ++k) {
      slowest = std::min(slowest, r->session_fps(k));
      fastest = std::max(fastest, r->session_fps(k));
    }
    nlohmann::json j = {{"kind", "service"},
                        {"dataset", input},
                        {"codec", codec},
                        {"view", "rotate"},
                        {"sessions", counts[i]},
                        {"seconds", r->seconds},
                        {"width", w},
                        {"height", h},
                        {"moving", o.moving},
                        {"fps", r->fps()},
                        {"p50_ms", r->latency_percentile(0.5)},
                        {"p99_ms", r->latency_percentile(0.99)},
                        {"bytes_per_frame", r->frames > 0 ? static_cast<double>(r->image_bytes) / r->frames : 0.0},
                        {"errors", r->errors},
                        {"frames", r->frames},
                        {"slowest_session_fps", slowest},
                        {"fastest_session_fps", fastest},
                        {"slowest_over_fastest", r->slowest_over_fastest()},
                        {"aggregate_over_one", one_fps > 0 ? nlohmann::json(r->fps() / one_fps) : nlohmann::json(nullptr)},
                        {"server_rss_mb", peak_kb / 1024.0},
                        {"server_rss_before_mb", before_kb / 1024.0},
                        {"study_bytes", study_bytes}};
    if (info.ok()) {
      j["cache_mb"] = (info->cache_bytes() + info->cache_external_bytes()) / 1048576.0;
      j["cache_budget_mb"] = info->cache_budget_bytes() / 1048576.0;
      j["render_workers"] = info->render_workers();
    }
    if (i == 0 && r->first_frame_ms >= 0) j["first_frame_ms"] = r->first_frame_ms;
    if (!r->first_errors.empty()) j["first_errors"] = r->first_errors;
    std::cout << j.dump() << std::endl;
  }
  return 0;
}

}  // namespace voxcast
