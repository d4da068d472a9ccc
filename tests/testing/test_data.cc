#include "tests/testing/test_data.h"

#include "common/base/proc_status.h"

#include <signal.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <iterator>

#include <gtest/gtest.h>

namespace voxcast::testing {

int SpawnProcess(const std::vector<std::string>& argv, const std::string& stdout_path,
                 const std::string& stderr_path) {
  std::vector<char*> args;
  for (const std::string& a : argv) args.push_back(const_cast<char*>(a.c_str()));
  args.push_back(nullptr);
  const pid_t parent = getpid();
  const pid_t pid = fork();
  if (pid == 0) {
    prctl(PR_SET_PDEATHSIG, SIGKILL);
    if (getppid() != parent) _exit(127);  // the parent died before prctl
    if ((!stdout_path.empty() && !freopen(stdout_path.c_str(), "w", stdout)) ||
        (!stderr_path.empty() && !freopen(stderr_path.c_str(), "w", stderr))) {
      _exit(127);
    }
    execv(args[0], args.data());
    _exit(127);
  }
  return pid;
}

std::optional<std::string> SharedDataDir() {
  if (const char* env = std::getenv("VOXCAST_SHARED_DATA"); env && *env) {
    if (std::filesystem::is_directory(env)) return std::string(env);
    return std::nullopt;
  }
  const std::filesystem::path p = std::filesystem::path(VOXCAST_SOURCE_DIR) / ".." / "shared" / "data";
  if (std::filesystem::is_directory(p)) return std::filesystem::canonical(p).string();
  return std::nullopt;
}

std::string MakeTempDir(const std::string& tag) {
  const auto* info = ::testing::UnitTest::GetInstance()->current_test_info();
  std::string name = tag;
  if (info) name += std::string("_") + info->test_suite_name() + "_" + info->name();
  for (char& c : name) if (c == '/') c = '_';
  const std::filesystem::path dir = std::filesystem::temp_directory_path() /
                                    ("voxcast_test_" + std::to_string(getpid())) / name;
  std::filesystem::remove_all(dir);
  std::filesystem::create_directories(dir);
  return dir.string();
}

void WriteBytes(const std::string& path, const std::string& bytes) {
  std::ofstream o(path, std::ios::binary | std::ios::trunc);
  ASSERT_TRUE(o) << path;
  o.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  ASSERT_TRUE(o) << path;
}

ScopedTempDir::ScopedTempDir() {
  char tmpl[] = "/tmp/voxcast_test_XXXXXX";
  const char* p = mkdtemp(tmpl);
  EXPECT_NE(p, nullptr) << "mkdtemp";
  path_ = p ? p : "";
}

ScopedTempDir::~ScopedTempDir() {
  std::error_code ec;
  if (!path_.empty()) std::filesystem::remove_all(path_, ec);
}

ScopedEnv::ScopedEnv(std::string name, const std::string& value) : name_(std::move(name)) {
  if (const char* old = std::getenv(name_.c_str())) old_ = old;
  setenv(name_.c_str(), value.c_str(), 1);
}

ScopedEnv::~ScopedEnv() {
  if (old_) setenv(name_.c_str(), old_->c_str(), 1);
  else unsetenv(name_.c_str());
}

void ExpectSameVoxels(const Study& a, const Study& b) {
  ASSERT_EQ(a.dims(), b.dims());
  ASSERT_EQ(a.type(), b.type());
  for (int64_t t = 0; t < a.dims().t; ++t) {
    const auto fa = a.FrameBytesView(t), fb = b.FrameBytesView(t);
    EXPECT_TRUE(std::equal(fa.begin(), fa.end(), fb.begin(), fb.end())) << "frame " << t;
  }
}

std::string ReadBytes(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(f), {});
}

std::string ShellQuote(const std::string& s) {
  std::string out = "'";
  for (char ch : s) {
    if (ch == '\'') {
      out += "'\\''";
    } else {
      out += ch;
    }
  }
  return out + "'";
}

RunResult RunCommand(const std::string& command, int timeout_s) {
  const std::string dir = MakeTempDir("run");
  // Through `sh -c`, so a compound command (a subshell, a pipeline) is bounded as a whole.
  const std::string cmd = "timeout -k 5 " + std::to_string(timeout_s) + " sh -c " + ShellQuote(command) + " >" + dir +
                          "/out 2>" + dir + "/err";
  const int rc = std::system(cmd.c_str());
  RunResult r;
  r.exit_code = WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
  r.out = ReadBytes(dir + "/out");
  r.err = ReadBytes(dir + "/err");
  return r;
}

std::string BinaryPath(const std::string& name) {
  return (std::filesystem::path(VOXCAST_BINARY_DIR) / name).string();
}

}  // namespace voxcast::testing

namespace voxcast::testing {

int64_t ProcessStatusKb(int pid, const std::string& field) { return ProcStatusKb(pid, field); }

bool ResetPeakRss(int pid) {
  std::ofstream f("/proc/" + std::to_string(pid) + "/clear_refs");
  f << "5";
  f.close();
  return static_cast<bool>(f);
}

}  // namespace voxcast::testing
