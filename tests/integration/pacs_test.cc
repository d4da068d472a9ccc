// Ingest from a real PACS: Orthanc (Debian's `orthanc` and `orthanc-dicomweb`) holding the
// shared EPI series, reached over DICOMweb and over DIMSE C-GET, must give the study that
// ingesting the files themselves gives.
//
// Everything runs in a network namespace of its own, so no port of the machine is touched
// and nothing outside can reach the servers: the test re-executes itself (this test only)
// under `unshare -n` with VOXCAST_PACS_NETNS=1, brings up `lo` there, and starts Orthanc
// (temporary configuration and storage) and `voxcast-server serve` on 127.0.0.1. Debian's
// Orthanc cannot be told to bind to 127.0.0.1 alone; in the namespace that is all there is.
// Every child gets SIGKILL when the process that started it dies, and every wait is bounded
// (the whole inner run by `timeout`, Orthanc's start by 30 s).
#include <arpa/inet.h>
#include <curl/curl.h>
#include <net/if.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <thread>
#include <vector>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "common/volume/volume_io.h"
#include "tests/testing/test_data.h"

namespace voxcast {
namespace {

namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;
using testing::BinaryPath;
using testing::MakeTempDir;
using testing::ReadBytes;
using testing::RunCommand;
using testing::RunResult;
using testing::ShellQuote;

constexpr char kOrthancBinary[] = "/usr/sbin/Orthanc";
constexpr char kDicomWebPlugin[] = "/usr/share/orthanc/plugins/libOrthancDicomWeb.so";
constexpr char kInsideVariable[] = "VOXCAST_PACS_NETNS";
constexpr char kSeries[] = "mr_epi4d_ge_brain/dicom";  // 45 files, 3 frames of 64x64x15
constexpr int kInnerTimeoutS = 300;

std::string Tail(const std::string& s, size_t n = 3000) { return s.size() <= n ? s : "..." + s.substr(s.size() - n); }

// A child process whose stdout and stderr go to files; killed (TERM, then KILL after 10 s)
// when this object goes, and by the kernel when this process dies first.
class Child {
 public:
  Child(const std::vector<std::string>& argv, const std::string& log_prefix)
      : out_(log_prefix + ".out"), err_(log_prefix + ".err") {
    pid_ = testing::SpawnProcess(argv, out_, err_);
  }
  ~Child() { Stop(); }

  bool Running() {
    if (pid_ <= 0) return false;
    int status = 0;
    if (waitpid(pid_, &status, WNOHANG) == pid_) {
      pid_ = -1;
      return false;
    }
    return true;
  }
  void Stop() {
    if (!Running()) return;
    kill(pid_, SIGTERM);
    for (int i = 0; i < 200; ++i) {
      if (waitpid(pid_, nullptr, WNOHANG) == pid_) {
        pid_ = -1;
        return;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
    kill(pid_, SIGKILL);
    waitpid(pid_, nullptr, 0);
    pid_ = -1;
  }
  std::string Out() const { return ReadBytes(out_); }
  std::string Err() const { return ReadBytes(err_); }

 private:
  std::string out_, err_;
  pid_t pid_ = -1;
};

// A port nothing listens on now: what the kernel picks for 127.0.0.1:0.
int FreePort() {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = 0;
  socklen_t len = sizeof(a);
  int port = 0;
  if (bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof(a)) == 0 &&
      getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len) == 0) {
    port = ntohs(a.sin_port);
  }
  close(fd);
  return port;
}

// What `ip link set lo up` does, without needing iproute2: the namespace starts with lo down.
bool BringUpLoopback() {
  const int fd = socket(AF_INET, SOCK_DGRAM, 0);
  if (fd < 0) return false;
  ifreq ifr{};
  std::strncpy(ifr.ifr_name, "lo", IFNAMSIZ - 1);
  bool ok = ioctl(fd, SIOCGIFFLAGS, &ifr) == 0;
  ifr.ifr_flags |= IFF_UP | IFF_RUNNING;
  ok = ok && ioctl(fd, SIOCSIFFLAGS, &ifr) == 0;
  close(fd);
  return ok;
}

struct HttpResult {
  long status = 0;  // 0: no answer
  std::string body;
};

size_t Append(char* d, size_t s, size_t n, void* u) {
  static_cast<std::string*>(u)->append(d, s * n);
  return s * n;
}

// One request to Orthanc's REST API; `post` is the body of a POST, or absent for a GET.
HttpResult Http(const std::string& url, const std::string* post = nullptr) {
  HttpResult r;
  CURL* h = curl_easy_init();
  curl_slist* headers = curl_slist_append(nullptr, "Content-Type: application/dicom");
  curl_easy_setopt(h, CURLOPT_URL, url.c_str());
  curl_easy_setopt(h, CURLOPT_NOSIGNAL, 1L);
  curl_easy_setopt(h, CURLOPT_TIMEOUT, 30L);
  curl_easy_setopt(h, CURLOPT_WRITEFUNCTION, Append);
  curl_easy_setopt(h, CURLOPT_WRITEDATA, &r.body);
  if (post != nullptr) {
    curl_easy_setopt(h, CURLOPT_HTTPHEADER, headers);
    curl_easy_setopt(h, CURLOPT_POSTFIELDS, post->data());
    curl_easy_setopt(h, CURLOPT_POSTFIELDSIZE_LARGE, static_cast<curl_off_t>(post->size()));
  }
  if (curl_easy_perform(h) == CURLE_OK) curl_easy_getinfo(h, CURLINFO_RESPONSE_CODE, &r.status);
  curl_slist_free_all(headers);
  curl_easy_cleanup(h);
  return r;
}

void ExpectSameStudy(const Study& a, const Study& b, const std::string& what) {
  SCOPED_TRACE(what);
  EXPECT_EQ(a.dims().x, b.dims().x);
  EXPECT_EQ(a.dims().y, b.dims().y);
  EXPECT_EQ(a.dims().z, b.dims().z);
  ASSERT_EQ(a.dims().t, b.dims().t);
  ASSERT_EQ(a.type(), b.type());
  EXPECT_EQ(a.spacing, b.spacing);
  EXPECT_EQ(a.origin, b.origin);
  EXPECT_EQ(a.direction, b.direction);
  EXPECT_EQ(a.bits_stored, b.bits_stored);
  EXPECT_EQ(a.rescale_slope, b.rescale_slope);
  EXPECT_EQ(a.rescale_intercept, b.rescale_intercept);
  EXPECT_EQ(a.modality, b.modality);
  EXPECT_EQ(a.frame_times_s, b.frame_times_s);
  ASSERT_EQ(a.FrameBytes(), b.FrameBytes());
  for (int64_t t = 0; t < a.dims().t; ++t) {
    const auto fa = a.FrameBytesView(t), fb = b.FrameBytesView(t);
    EXPECT_EQ(std::memcmp(fa.data(), fb.data(), fa.size()), 0) << "frame " << t << " differs";
  }
}

// The scenario, inside the namespace.
void IngestFromOrthancInsideNamespace(const std::string& series_dir) {
  const auto start = Clock::now();
  ASSERT_TRUE(BringUpLoopback()) << "cannot bring up lo: " << std::strerror(errno);
  ASSERT_EQ(curl_global_init(CURL_GLOBAL_DEFAULT), CURLE_OK);
  const std::string dir = MakeTempDir("orthanc");
  const int http_port = FreePort(), dicom_port = FreePort(), our_port = FreePort();
  ASSERT_TRUE(http_port > 0 && dicom_port > 0 && our_port > 0);

  // Orthanc's configuration (https://orthanc.uclouvain.be/book/users/configuration.html):
  // DICOMweb plugin on /dicom-web/, no authentication (loopback in a private namespace),
  // and our AE title as a known modality, which C-GET requires. Its port is never dialled
  // (C-GET answers on our association).
  const nlohmann::json config = {
      {"Name", "voxcast-test"},
      {"StorageDirectory", dir + "/db"},
      {"IndexDirectory", dir + "/db"},
      {"HttpPort", http_port},
      {"DicomPort", dicom_port},
      {"DicomAet", "ORTHANC"},
      {"DicomCheckCalledAet", true},
      {"RemoteAccessAllowed", true},
      {"AuthenticationEnabled", false},
      {"Plugins", {kDicomWebPlugin}},
      {"DicomWeb", {{"Enable", true}, {"Root", "/dicom-web/"}}},
      {"DicomModalities", {{"voxcast", {"VOXCAST", "127.0.0.1", our_port}}}},
  };
  std::ofstream(dir + "/orthanc.json") << config.dump(2);
  Child orthanc({kOrthancBinary, dir + "/orthanc.json"}, dir + "/orthanc");
  const std::string rest = absl::StrCat("http://127.0.0.1:", http_port);
  bool up = false;
  for (auto deadline = Clock::now() + std::chrono::seconds(30); Clock::now() < deadline && orthanc.Running();) {
    if (Http(rest + "/system").status == 200) {
      up = true;
      break;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(100));
  }
  ASSERT_TRUE(up) << "Orthanc did not answer on " << rest << " within 30 s; its log:\n" << Tail(orthanc.Err() + orthanc.Out());
  const double orthanc_start_s = std::chrono::duration<double>(Clock::now() - start).count();

  // The series into Orthanc through its REST API.
  std::vector<fs::path> files;
  for (const auto& e : fs::directory_iterator(series_dir)) {
    if (e.is_regular_file()) files.push_back(e.path());
  }
  std::sort(files.begin(), files.end());
  ASSERT_EQ(files.size(), 45u);
  for (const fs::path& f : files) {
    const std::string bytes = ReadBytes(f.string());
    const HttpResult r = Http(rest + "/instances", &bytes);
    ASSERT_EQ(r.status, 200) << "POST /instances " << f << ": " << r.body;
  }
  const HttpResult studies = Http(rest + "/studies");
  ASSERT_EQ(studies.status, 200);
  const nlohmann::json ids = nlohmann::json::parse(studies.body);
  ASSERT_EQ(ids.size(), 1u) << studies.body;
  const HttpResult study = Http(rest + "/studies/" + ids[0].get<std::string>());
  ASSERT_EQ(study.status, 200);
  const std::string study_uid = nlohmann::json::parse(study.body)["MainDicomTags"]["StudyInstanceUID"];
  ASSERT_FALSE(study_uid.empty());

  // voxcast-server in the same namespace.
  const std::string store = dir + "/store";
  Child server({BinaryPath("voxcast-server"), "serve", "--listen", "127.0.0.1:0", "--store", store, "--pacs-allow",
                "127.0.0.1", "--ingest-root", series_dir},
               dir + "/server");
  int port = 0;
  for (auto deadline = Clock::now() + std::chrono::seconds(20); Clock::now() < deadline && port == 0 && server.Running();) {
    const std::string text = server.Out();
    if (text.find('\n') != std::string::npos) {
      port = nlohmann::json::parse(text.substr(0, text.find('\n')))["port"].get<int>();
    } else {
      std::this_thread::sleep_for(std::chrono::milliseconds(50));
    }
  }
  ASSERT_GT(port, 0) << "voxcast-server did not start: " << Tail(server.Err());
  const std::string vc = ShellQuote(BinaryPath("voxcast")) + " --server 127.0.0.1:" + std::to_string(port) + " ";
  const std::string web = absl::StrCat("http://127.0.0.1:", http_port, "/dicom-web");
  const std::string dimse = absl::StrCat("dicom://ORTHANC@127.0.0.1:", dicom_port);

  struct Ingested {
    std::string how, id;
    nlohmann::json info;
    double seconds = 0;
  };
  // Each front end stores its own copy: the one before is deleted first, since a series
  // stored already would be answered with that study (`existing`) and stored once.
  std::vector<Ingested> ingested;
  std::vector<Study> originals;
  for (const auto& [how, args] : std::vector<std::pair<std::string, std::string>>{
           {"files", "ingest " + ShellQuote(series_dir)},
           {"DICOMweb", "ingest --pacs " + web + " --study " + study_uid},
           {"DIMSE C-GET", "ingest --pacs " + dimse + " --study " + study_uid}}) {
    if (!ingested.empty()) ASSERT_EQ(RunCommand(vc + "delete " + ingested.back().id).exit_code, 0);
    const auto t0 = Clock::now();
    const RunResult r = RunCommand(vc + args);
    ASSERT_EQ(r.exit_code, 0) << how << ": " << r.err << "\nserver: " << Tail(server.Err())
                              << "\nOrthanc: " << Tail(orthanc.Err());
    Ingested i{how, "", nlohmann::json::parse(r.out), std::chrono::duration<double>(Clock::now() - t0).count()};
    i.id = i.info["study_id"];
    EXPECT_EQ(i.info["existing"], false) << how;
    auto s = LoadStudy(store + "/studies/" + i.id + "/original.nrrd");
    ASSERT_TRUE(s.ok()) << i.how << ": " << s.status();
    originals.push_back(std::move(*s));
    ingested.push_back(i);
  }
  EXPECT_EQ(ingested[1].info["name"], study_uid);
  EXPECT_EQ(ingested[0].info["dims"], nlohmann::json({64, 64, 15, 3}));

  // The three stored originals: the same voxels and geometry.
  for (const Ingested& i : ingested) {
    for (const char* key : {"dims", "spacing", "dtype", "bits_stored", "modality", "min", "max", "original_bytes",
                            "patient_id", "study_uid", "series_uid", "study_date", "series_description"}) {
      EXPECT_EQ(i.info[key], ingested[0].info[key]) << i.how << ": " << key;
    }
  }
  ExpectSameStudy(originals[0], originals[1], "DICOMweb against files");
  ExpectSameStudy(originals[0], originals[2], "DIMSE against files");
  // The series stored (by C-GET), it is found whatever front end brings it again.
  for (const std::string& args : {"ingest --pacs " + web + " --study " + study_uid, "ingest " + ShellQuote(series_dir)}) {
    const RunResult r = RunCommand(vc + args);
    ASSERT_EQ(r.exit_code, 0) << args << ": " << r.err;
    const nlohmann::json again = nlohmann::json::parse(r.out);
    EXPECT_EQ(again["existing"], true) << args;
    EXPECT_EQ(again["study_id"], ingested[2].id) << args;
  }

  // Errors are one line naming the PACS and the cause; no scratch directory is left.
  std::string error_timings;
  auto RunTimed = [&](const std::string& label, const std::string& args) {
    const auto t0 = Clock::now();
    RunResult r = RunCommand(vc + args);
    absl::StrAppend(&error_timings, "; ", label, " ", std::chrono::duration<double>(Clock::now() - t0).count(), " s");
    return r;
  };
  RunResult r = RunTimed("unknown study (DICOMweb)", "ingest --pacs " + web + " --study 1.2.3.4");
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_TRUE(absl::StrContains(r.err, "not found")) << r.err;
  r = RunTimed("unknown study (DIMSE)", "ingest --pacs " + dimse + " --study 1.2.3.4");
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_TRUE(absl::StrContains(r.err, "not found")) << r.err;
  EXPECT_TRUE(absl::StrContains(r.err, dimse)) << r.err;
  r = RunTimed("unknown series", "ingest --pacs " + dimse + " --study " + study_uid + " --series 1.2.3.4");
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_TRUE(absl::StrContains(r.err, "has no series 1.2.3.4")) << r.err;
  r = RunTimed("nothing listening", "ingest --pacs " + absl::StrCat("http://127.0.0.1:", FreePort(), "/dicom-web") +
                                        " --study " + study_uid);
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_TRUE(absl::StrContains(r.err, "127.0.0.1")) << r.err;
  r = RunTimed("wrong AE title", "ingest --pacs dicom://WRONG@127.0.0.1:" + std::to_string(dicom_port) + " --study " +
                                     study_uid);
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_TRUE(absl::StrContains(r.err, "WRONG@127.0.0.1")) << r.err;
  EXPECT_TRUE(absl::StrContains(r.err, "Rejected")) << r.err;
  r = RunTimed("bad URL", "ingest --pacs ftp://x --study " + study_uid);
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_TRUE(absl::StrContains(r.err, "ftp://x")) << r.err;
  std::error_code ec;
  EXPECT_TRUE(!fs::exists(store + "/uploads", ec) || fs::is_empty(store + "/uploads", ec)) << "scratch left in uploads/";

  server.Stop();
  orthanc.Stop();
  std::cerr << "PACS ingest timings: Orthanc up in " << orthanc_start_s << " s";
  for (const Ingested& i : ingested) std::cerr << "; " << i.how << " " << i.seconds << " s";
  std::cerr << error_timings;
  std::cerr << "; inner run " << std::chrono::duration<double>(Clock::now() - start).count() << " s\n";
}

TEST(PacsIntegration, IngestFromOrthancEqualsIngestFromFiles) {
  VOXCAST_REQUIRE_SHARED_DATA(data);
  const std::string series_dir = data + "/" + kSeries;
  if (!fs::is_directory(series_dir)) GTEST_SKIP() << series_dir << " is absent";
  if (std::getenv(kInsideVariable) != nullptr) {
    IngestFromOrthancInsideNamespace(series_dir);
    return;
  }
  if (access(kOrthancBinary, X_OK) != 0) {
    GTEST_SKIP() << "Orthanc is not installed (" << kOrthancBinary << "; Debian packages orthanc, orthanc-dicomweb)";
  }
  if (access(kDicomWebPlugin, R_OK) != 0) {
    GTEST_SKIP() << "Orthanc's DICOMweb plugin is not installed (" << kDicomWebPlugin << "; package orthanc-dicomweb)";
  }
  if (geteuid() != 0) GTEST_SKIP() << "needs root, for a network namespace of its own (unshare -n)";
  if (std::system("unshare -n true >/dev/null 2>&1") != 0) {
    GTEST_SKIP() << "`unshare -n` is not permitted here (a container without CAP_SYS_ADMIN?)";
  }

  // This test again, alone, in a new network namespace.
  std::error_code ec;
  const std::string self = fs::read_symlink("/proc/self/exe", ec).string();
  ASSERT_FALSE(ec) << ec.message();
  const ::testing::TestInfo* info = ::testing::UnitTest::GetInstance()->current_test_info();
  const std::string log = MakeTempDir("pacs") + "/inner.log";
  const std::string cmd =
      absl::StrCat("timeout -k 5 ", kInnerTimeoutS, " unshare -n env ", kInsideVariable, "=1 ", ShellQuote(self),
                   " --gtest_color=no --gtest_filter=", info->test_suite_name(), ".", info->name(), " >", log, " 2>&1");
  const auto t0 = Clock::now();
  const int rc = std::system(cmd.c_str());
  const double seconds = std::chrono::duration<double>(Clock::now() - t0).count();
  const std::string out = ReadBytes(log);
  ASSERT_TRUE(WIFEXITED(rc) && WEXITSTATUS(rc) == 0)
      << "inside the namespace (exit " << (WIFEXITED(rc) ? WEXITSTATUS(rc) : -1) << ", 124: timed out after "
      << kInnerTimeoutS << " s):\n"
      << Tail(out, 12000);
  EXPECT_TRUE(absl::StrContains(out, "[  PASSED  ] 1 test")) << Tail(out, 12000);
  EXPECT_FALSE(absl::StrContains(out, "[  SKIPPED ]")) << Tail(out, 12000);
  const size_t timings = out.find("PACS ingest timings");
  if (timings != std::string::npos) std::cerr << out.substr(timings, out.find('\n', timings) - timings) << "\n";
  std::cerr << "namespace run: " << seconds << " s\n";
}

}  // namespace
}  // namespace voxcast
