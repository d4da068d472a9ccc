// The server under load and under faults, bounded and on loopback (issue 17 item 8):
//
//   - 16 render sessions turning the view for 30 s: no errors, every session served (the
//     slowest at least half the fastest), and the server's memory within its cache budget
//     plus 512 MiB;
//   - an encode killed (SIGKILL) while it encodes, at its catalog commit and after it (while
//     the replaced file is removed), and an upload ingest killed while it streams, while the
//     original is staged and at its commit: after a restart the catalog names exactly the
//     files there are, with their sizes, and serves what it served before the fault;
//   - a full disk (ENOSPC) at the catalog commit of a re-encode: the job fails, and the old
//     encoding is still served byte for byte.
//
// Faults are placed with strace (-e inject=...:signal=SIGKILL or :error=ENOSPC, -P naming the
// file whose system calls are hit). The sessions' figures are printed as JSON lines; the
// service benchmark (voxcast-server bench service) measures the same on real scans.
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <filesystem>
#include <random>
#include <set>
#include <thread>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "client/lib/client.h"
#include "common/volume/nrrd.h"
#include "server/bench/service_load.h"
#include "tests/testing/phantoms.h"
#include "tests/testing/server_process.h"
#include "tests/testing/test_data.h"

namespace voxcast {
namespace {

namespace fs = std::filesystem;
using std::chrono::milliseconds;
using std::chrono::seconds;
using testing::MakeTempDir;
using testing::ServerProcess;

// A 4-D CT-like phantom large enough that an ESW encode takes a second or more.
Study LoadPhantom(Dims d = {160, 144, 80, 4}) {
  Study s = testing::BlobPhantom<int16_t>(d, VoxelType::kI16, 12, -1000, 2000, 17, {2, 1, 0}, 12);
  s.modality = "CT";
  s.spacing = {0.8, 0.8, 1.25};
  return s;
}

// strace attached to a running process (all its threads), detached when this goes.
class Strace {
 public:
  Strace(pid_t pid, const std::vector<std::string>& args, const std::string& dir) {
    log_ = dir + "/strace.log";
    std::vector<std::string> argv = {"/usr/bin/strace", "-f", "-p", std::to_string(pid), "-o", log_};
    argv.insert(argv.end(), args.begin(), args.end());
    err_ = dir + "/strace.err";
    pid_ = testing::SpawnProcess(argv, "", err_);
    for (int i = 0; i < 200 && !attached_; ++i) {
      std::this_thread::sleep_for(milliseconds(25));
      attached_ = absl::StrContains(testing::ReadBytes(err_), "attached");
    }
  }
  ~Strace() {
    if (pid_ > 0) {
      kill(pid_, SIGTERM);
      waitpid(pid_, nullptr, 0);
    }
  }
  bool attached() const { return attached_; }
  std::string errors() const { return testing::ReadBytes(err_); }
  // Whether the fault landed: a system call answered with the injected error, or the
  // process killed at one.
  bool injected() const {
    const std::string log = testing::ReadBytes(log_);
    return absl::StrContains(log, "(INJECTED)") || absl::StrContains(log, "killed by SIGKILL");
  }

 private:
  pid_t pid_ = -1;
  std::string err_, log_;
  bool attached_ = false;
};

// Files of `dir` whose names end in `ext` (recursively).
int CountFiles(const std::string& dir, const std::string& ext) {
  int n = 0;
  std::error_code ec;
  for (auto it = fs::recursive_directory_iterator(dir, ec); !ec && it != fs::recursive_directory_iterator();
       it.increment(ec)) {
    n += it->is_regular_file(ec) && absl::EndsWith(it->path().filename().string(), ext);
  }
  return n;
}

bool StraceUsable() { return fs::exists("/usr/bin/strace"); }

v1::RenderParams View(const std::string& id, v1::Codec codec) {
  v1::RenderParams p;
  p.set_study_id(id);
  p.set_codec(codec);
  p.set_width(96);
  p.set_height(96);
  p.set_azimuth_deg(30);
  p.set_elevation_deg(20);
  p.set_format(v1::IMAGE_PNG);
  return p;
}

// The catalog, as the server lists it, against the files of its store: every encoding's
// file there with the row's size and available, no file of an encoding without a row, no
// temporaries or uploads left. Returns the studies listed.
std::vector<v1::StudyInfo> ExpectConsistent(VoxcastClient& c, const std::string& store) {
  auto list = c.ListStudies();
  EXPECT_TRUE(list.ok()) << list.status();
  if (!list.ok()) return {};
  std::set<std::string> dirs;
  for (const auto& e : fs::directory_iterator(store + "/studies")) dirs.insert(e.path().filename().string());
  std::set<std::string> listed;
  for (const v1::StudyInfo& s : *list) {
    listed.insert(s.study_id());
    std::map<std::string, uint64_t> files;  // encoding files in the study's directory
    for (const auto& e : fs::directory_iterator(store + "/studies/" + s.study_id())) {
      const std::string ext = e.path().extension().string();
      if (e.is_regular_file() && (ext == ".nrrd" || ext == ".esw" || ext == ".kbk")) {
        files[e.path().filename().string()] = e.file_size();
      }
      EXPECT_FALSE(absl::StartsWith(e.path().filename().string(), ".tmp")) << e.path();
    }
    uint64_t sizes = 0;
    for (const auto& [name, size] : files) sizes += size;
    uint64_t rows = 0;
    for (const v1::Encoding& e : s.encodings()) {
      EXPECT_TRUE(e.unavailable().empty()) << s.study_id() << ": " << e.unavailable();
      rows += e.bytes();
    }
    EXPECT_EQ(files.size(), static_cast<size_t>(s.encodings_size())) << s.study_id() << ": one file per row";
    EXPECT_EQ(sizes, rows) << s.study_id() << ": the rows' sizes are the files'";
  }
  EXPECT_EQ(dirs, listed) << "a study directory for every study, and no other";
  EXPECT_TRUE(!fs::exists(store + "/uploads") || fs::is_empty(store + "/uploads"));
  return *list;
}

std::string Rendered(VoxcastClient& c, const v1::RenderParams& p) {
  auto f = c.Render(p);
  EXPECT_TRUE(f.ok()) << f.status();
  return f.ok() ? f->image() : "";
}

// ---------------------------------------------------------------------------------------
// Load.

TEST(ServiceLoad, SixteenSessionsForThirtySecondsAreAllServedWithinTheMemoryBudget) {
  const std::string dir = MakeTempDir("load");
  ASSERT_TRUE(WriteNrrd(LoadPhantom({192, 176, 96, 1}), dir + "/phantom.nrrd").ok());
  constexpr int kCacheMb = 64;
  ServerProcess server({"--ingest-root", dir, "--backend", "cpu", "--cache-mb", std::to_string(kCacheMb)});
  ASSERT_GT(server.port(), 0);
  VoxcastClient c(server.address());
  auto study = c.Ingest(dir + "/phantom.nrrd");
  ASSERT_TRUE(study.ok()) << study.status();
  auto job = c.SubmitEncode(study->study_id(), v1::CODEC_ESW, {});
  ASSERT_TRUE(job.ok()) << job.status();
  auto done = c.WatchJob(job->job_id(), [](const v1::Job&) {});
  ASSERT_TRUE(done.ok() && done->state() == v1::JOB_SUCCEEDED) << (done.ok() ? done->error() : "");

  SessionLoadOptions o;
  o.address = server.address();
  o.params = View(study->study_id(), v1::CODEC_ESW);
  o.params.set_width(512);
  o.params.set_height(512);
  o.params.set_format(v1::IMAGE_JPEG);
  o.sessions = 1;
  o.seconds = 5;
  auto one = RunSessionLoad(o);
  ASSERT_TRUE(one.ok()) << one.status();
  EXPECT_EQ(one->errors, 0) << (one->first_errors.empty() ? "" : one->first_errors[0]);

  // The server's memory, sampled while the sixteen run.
  std::atomic<bool> running{true};
  std::atomic<int64_t> peak_kb{0};
  std::thread sampler([&] {
    while (running) {
      peak_kb = std::max<int64_t>(peak_kb, testing::ProcessStatusKb(server.pid(), "VmRSS"));
      std::this_thread::sleep_for(milliseconds(100));
    }
  });
  o.sessions = 16;
  o.seconds = 30;
  auto sixteen = RunSessionLoad(o);
  running = false;
  sampler.join();
  ASSERT_TRUE(sixteen.ok()) << sixteen.status();
  auto info = c.GetServerInfo();
  ASSERT_TRUE(info.ok()) << info.status();
  const double cache_mb = (info->cache_bytes() + info->cache_external_bytes()) / 1048576.0;
  nlohmann::json line = {{"kind", "load"},
                         {"sessions", 16},
                         {"seconds", sixteen->seconds},
                         {"fps", sixteen->fps()},
                         {"one_session_fps", one->fps()},
                         {"aggregate_over_one", one->fps() > 0 ? sixteen->fps() / one->fps() : 0},
                         {"slowest_over_fastest", sixteen->slowest_over_fastest()},
                         {"p50_ms", sixteen->latency_percentile(0.5)},
                         {"p99_ms", sixteen->latency_percentile(0.99)},
                         {"errors", sixteen->errors},
                         {"server_rss_mb", peak_kb / 1024.0},
                         {"cache_mb", cache_mb},
                         {"cache_budget_mb", kCacheMb},
                         {"render_workers", info->render_workers()}};
  std::cout << "[          ] " << line.dump() << std::endl;
  EXPECT_EQ(sixteen->errors, 0) << (sixteen->first_errors.empty() ? "" : sixteen->first_errors[0]);
  for (int64_t f : sixteen->session_frames) EXPECT_GT(f, 0) << "every session got frames";
  EXPECT_GE(sixteen->slowest_over_fastest(), 0.5) << "sessions are served fairly";
  EXPECT_LE(cache_mb, kCacheMb + 1e-9) << "the cache keeps to its budget, textures and originals counted";
  EXPECT_LT(peak_kb / 1024.0, kCacheMb + 512) << "the server stays within its cache budget plus 512 MiB";
}

// ---------------------------------------------------------------------------------------
// Faults.

class FaultTest : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!StraceUsable()) GTEST_SKIP() << "strace is not installed (deploy/install-deps.sh installs it)";
    dir_ = MakeTempDir("faults");
    store_ = dir_ + "/store";
    fs::create_directories(dir_ + "/in");
    ASSERT_TRUE(WriteNrrd(LoadPhantom(), dir_ + "/in/phantom.nrrd").ok());
  }

  // strace attached to the server with `args`, or null when it cannot attach here.
  std::unique_ptr<Strace> Attach(const ServerProcess& server, const std::vector<std::string>& args) {
    auto s = std::make_unique<Strace>(server.pid(), args, dir_);
    if (!s->attached()) {
      std::cout << "strace cannot attach here: " << s->errors() << std::endl;
      return nullptr;
    }
    return s;
  }
  // The catalog's next write kills the server (SIGKILL on entering it), or fails as a full
  // disk would.
  std::vector<std::string> AtTheCommit(const std::string& fault) const {
    return {"-P", store_ + "/catalog.sqlite-wal", "-e", "trace=pwrite64,write", "-e", "inject=pwrite64,write:" + fault};
  }

  std::unique_ptr<ServerProcess> Start() {
    auto s = std::make_unique<ServerProcess>(
        std::vector<std::string>{"--store", store_, "--ingest-root", dir_ + "/in", "--backend", "cpu", "--render-workers", "1"});
    EXPECT_GT(s->port(), 0) << testing::ReadBytes(s->dir() + "/stderr");
    return s;
  }

  // An ESW encode with `params`, started; its job id.
  std::string StartEncode(VoxcastClient& c, const std::string& id, const std::map<std::string, std::string>& params) {
    auto job = c.SubmitEncode(id, v1::CODEC_ESW, params);
    EXPECT_TRUE(job.ok()) << job.status();
    return job.ok() ? job->job_id() : "";
  }

  v1::Job Finish(VoxcastClient& c, const std::string& job_id) {
    auto j = c.WatchJob(job_id, [](const v1::Job&) {});
    EXPECT_TRUE(j.ok()) << j.status();
    return j.ok() ? *j : v1::Job();
  }

  std::string dir_, store_;
};

// Kill the server at three points of a re-encode; each time the restarted server lists what
// its files hold and renders what it rendered before (or, killed after the commit, the new
// encoding, with the replaced file swept).
TEST_F(FaultTest, EncodeKilledAtThreePointsLeavesACatalogThatMatchesItsFiles) {
  auto server = Start();
  auto c = std::make_unique<VoxcastClient>(server->address());
  auto study = c->Ingest(dir_ + "/in/phantom.nrrd");
  ASSERT_TRUE(study.ok()) << study.status();
  const std::string id = study->study_id();
  ASSERT_EQ(Finish(*c, StartEncode(*c, id, {{"codebook-bits", "8"}})).state(), v1::JOB_SUCCEEDED);
  const v1::RenderParams view = View(id, v1::CODEC_ESW);
  const std::string before = Rendered(*c, view);
  ASSERT_FALSE(before.empty());
  const uint64_t old_bytes = c->GetStudy(id)->encodings(1).bytes();
  std::string old_file;
  for (const auto& e : fs::directory_iterator(store_ + "/studies/" + id)) {
    if (e.path().extension() == ".esw") old_file = fs::canonical(e.path()).string();
  }
  ASSERT_FALSE(old_file.empty());

  struct Point {
    const char* name;
    std::vector<std::string> strace;  // empty: a plain SIGKILL while the job runs
    bool new_served;                  // after the restart, the new encoding is the one served
    int esw_files_at_kill;            // where the kill landed: the old file, or old and new
  };
  const std::vector<Point> points = {
      {"while encoding", {}, false, 1},
      {"at the catalog commit (the new file in place, its row not committed)", AtTheCommit("signal=SIGKILL"), false, 2},
      {"after the commit, removing the replaced file",
       {"-P", old_file, "-e", "trace=unlink,unlinkat", "-e", "inject=unlink,unlinkat:signal=SIGKILL"}, true, 2},
  };
  for (const Point& p : points) {
    SCOPED_TRACE(p.name);
    std::unique_ptr<Strace> strace;
    if (!p.strace.empty() && !(strace = Attach(*server, p.strace))) GTEST_SKIP() << "strace cannot attach here";
    const std::string job = StartEncode(*c, id, {{"codebook-bits", "12"}, {"theta1", "50"}});
    if (p.strace.empty()) {
      // Killed once the encoder is well under way (and before it ends).
      bool killed = false;
      (void)c->WatchJob(job, [&](const v1::Job& j) {
        if (!killed && j.percent() > 5 && j.percent() < 90) {
          server->Kill();
          killed = true;
        }
      });
      ASSERT_TRUE(killed) << "the encode ended before it could be killed in the middle";
    } else {
      ASSERT_TRUE(server->WaitForExit(120)) << "the injected SIGKILL should have ended the server";
      EXPECT_TRUE(strace->injected()) << testing::ReadBytes(dir_ + "/strace.log");
    }
    strace.reset();
    EXPECT_EQ(CountFiles(store_ + "/studies/" + id, ".esw"), p.esw_files_at_kill);
    server = Start();
    VoxcastClient again(server->address());
    ExpectConsistent(again, store_);
    auto s = again.GetStudy(id);
    ASSERT_TRUE(s.ok()) << s.status();
    ASSERT_EQ(s->encodings_size(), 2);
    if (!p.new_served) {
      EXPECT_EQ(s->encodings(1).bytes(), old_bytes);
      EXPECT_EQ(s->encodings(1).params().at("codebook-bits"), "8");
      EXPECT_TRUE(fs::exists(old_file));
      EXPECT_EQ(Rendered(again, view), before) << "the old encoding is served exactly";
    } else {
      EXPECT_EQ(s->encodings(1).params().at("codebook-bits"), "12");
      EXPECT_FALSE(fs::exists(old_file)) << "the replaced file was swept at the restart";
      EXPECT_FALSE(Rendered(again, view).empty());
    }
    c = std::make_unique<VoxcastClient>(server->address());
  }
}

// A full disk at the catalog commit of a re-encode: the job fails saying so, the catalog and
// its files still describe the old encoding, and it renders byte for byte as before; with
// room again, a new encode succeeds.
TEST_F(FaultTest, DiskFullAtTheCatalogCommitKeepsTheOldEncodingServedExactly) {
  auto server = Start();
  VoxcastClient c(server->address());
  auto study = c.Ingest(dir_ + "/in/phantom.nrrd");
  ASSERT_TRUE(study.ok()) << study.status();
  const std::string id = study->study_id();
  ASSERT_EQ(Finish(c, StartEncode(c, id, {{"codebook-bits", "8"}})).state(), v1::JOB_SUCCEEDED);
  const v1::RenderParams view = View(id, v1::CODEC_ESW);
  const std::string before = Rendered(c, view);
  const v1::StudyInfo info_before = *c.GetStudy(id);
  {
    std::unique_ptr<Strace> full = Attach(*server, AtTheCommit("error=ENOSPC"));
    if (!full) GTEST_SKIP() << "strace cannot attach here";
    const v1::Job j = Finish(c, StartEncode(c, id, {{"codebook-bits", "12"}}));
    EXPECT_EQ(j.state(), v1::JOB_FAILED);
    EXPECT_TRUE(absl::StrContains(j.error(), "full")) << j.error();
    EXPECT_TRUE(full->injected());
  }
  EXPECT_EQ(CountFiles(store_ + "/studies/" + id, ".esw"), 1) << "the failed encode's file is gone";
  const v1::StudyInfo info_after = *c.GetStudy(id);
  EXPECT_EQ(info_after.encodings(1).bytes(), info_before.encodings(1).bytes());
  EXPECT_EQ(info_after.encodings(1).psnr_range_db(), info_before.encodings(1).psnr_range_db());
  EXPECT_EQ(info_after.encodings(1).created_unix_ms(), info_before.encodings(1).created_unix_ms());
  EXPECT_EQ(Rendered(c, view), before) << "the old encoding, byte for byte";
  ExpectConsistent(c, store_);
  // And after a restart.
  server->Kill();
  server = Start();
  VoxcastClient again(server->address());
  ExpectConsistent(again, store_);
  EXPECT_EQ(Rendered(again, view), before);
  EXPECT_EQ(Finish(again, StartEncode(again, id, {{"codebook-bits", "12"}})).state(), v1::JOB_SUCCEEDED);
  ExpectConsistent(again, store_);
}

// Kill the server at three points of an upload ingest: while the bytes stream, while the
// original is staged, and at the catalog commit. Each time the restarted server shows the
// studies it had, intact, and nothing of the upload.
TEST_F(FaultTest, UploadKilledAtThreePointsLeavesNothingBehind) {
  auto server = Start();
  VoxcastClient c(server->address());
  auto kept = c.Ingest(dir_ + "/in/phantom.nrrd");
  ASSERT_TRUE(kept.ok()) << kept.status();
  const std::string before = Rendered(c, View(kept->study_id(), v1::CODEC_ORIGINAL));
  // A raw NRRD of about 60 MB: long enough to stream that a kill lands in the middle.
  ASSERT_TRUE(WriteNrrd(LoadPhantom({256, 256, 112, 4}), dir_ + "/big.nrrd").ok());
  struct Point {
    const char* name;
    std::vector<std::string> strace;
    int study_dirs_at_kill;  // where the kill landed: before the original was put, or after
  };
  const std::vector<Point> points = {
      {"while the bytes stream", {}, 1},
      {"staging the original (its first fsync)", {"-e", "trace=fsync,fdatasync", "-e", "inject=fsync,fdatasync:signal=SIGKILL"},
       1},
      {"at the catalog commit (the original in place, its row not committed)", AtTheCommit("signal=SIGKILL"), 2},
  };
  for (const Point& p : points) {
    SCOPED_TRACE(p.name);
    std::unique_ptr<Strace> strace;
    if (!p.strace.empty() && !(strace = Attach(*server, p.strace))) GTEST_SKIP() << "strace cannot attach here";
    std::atomic<bool> upload_done{false};
    std::thread uploader([&] {
      VoxcastClient u(server->address());
      auto r = u.Upload(dir_ + "/big.nrrd");
      EXPECT_FALSE(r.ok()) << "the server died before answering";
      upload_done = true;
    });
    if (p.strace.empty()) {
      // Killed once a few MB have arrived.
      bool seen = false;
      for (int i = 0; i < 1000 && !seen; ++i) {
        std::error_code ec;
        for (auto it = fs::recursive_directory_iterator(store_ + "/uploads", ec);
             !ec && it != fs::recursive_directory_iterator(); it.increment(ec)) {
          if (it->is_regular_file(ec) && it->file_size(ec) > (4u << 20)) seen = true;
        }
        std::this_thread::sleep_for(milliseconds(5));
      }
      EXPECT_TRUE(seen) << "the upload should have been under way";
      server->Kill();
    } else {
      EXPECT_TRUE(server->WaitForExit(120)) << "the injected SIGKILL should have ended the server";
      EXPECT_TRUE(strace->injected()) << testing::ReadBytes(dir_ + "/strace.log");
    }
    uploader.join();
    strace.reset();
    int dirs = 0;
    for (const auto& e : fs::directory_iterator(store_ + "/studies")) dirs += e.is_directory();
    EXPECT_EQ(dirs, p.study_dirs_at_kill);
    server = Start();
    VoxcastClient again(server->address());
    const std::vector<v1::StudyInfo> studies = ExpectConsistent(again, store_);
    ASSERT_EQ(studies.size(), 1u) << "only the study it had";
    EXPECT_EQ(studies[0].study_id(), kept->study_id());
    EXPECT_EQ(Rendered(again, View(kept->study_id(), v1::CODEC_ORIGINAL)), before);
  }
}

}  // namespace
}  // namespace voxcast
