// Where tests find real scans and scratch space.
#ifndef VOXCAST_TESTS_TESTING_TEST_DATA_H_
#define VOXCAST_TESTS_TESTING_TEST_DATA_H_

#include <algorithm>
#include <cstring>
#include <optional>
#include <string>
#include <vector>

#include "absl/strings/match.h"
#include "common/volume/study.h"

namespace voxcast::testing {

// ../shared/data beside the project root (or $VOXCAST_SHARED_DATA), if it exists.
std::optional<std::string> SharedDataDir();

// Skips the current test, with a message saying where the data were looked for, when the
// shared data folder is absent. Use as: VOXCAST_REQUIRE_SHARED_DATA(dir);
#define VOXCAST_REQUIRE_SHARED_DATA(var)                                               \
  auto var##_opt = ::voxcast::testing::SharedDataDir();                                \
  if (!var##_opt) {                                                                    \
    GTEST_SKIP() << "shared data not found at " VOXCAST_SOURCE_DIR "/../shared/data "  \
                    "(set VOXCAST_SHARED_DATA to point elsewhere)";                    \
  }                                                                                    \
  const std::string var = *var##_opt

// A fresh empty directory for this test, removed by the OS's tmp cleaning (not by us, so a
// failing test leaves its files for inspection).
std::string MakeTempDir(const std::string& tag);

// Path of a binary built by this project (build/voxcast, build/voxcast-server).
std::string BinaryPath(const std::string& name);

// Starts `argv` (argv[0] a path) as a child process with stdout and stderr in the files
// named ("" leaves a stream as it is); the kernel kills it if this process dies first.
// Returns its pid, -1 when fork fails.
int SpawnProcess(const std::vector<std::string>& argv, const std::string& stdout_path,
                 const std::string& stderr_path);

// A field of /proc/PID/status in KiB ("VmRSS", "VmHWM": resident now, and its peak); -1 when
// the process or the field is not there.
int64_t ProcessStatusKb(int pid, const std::string& field);
// Resets the process's peak resident size (VmHWM) to its current size (writes 5 to
// /proc/PID/clear_refs); false when the kernel refuses.
bool ResetPeakRss(int pid);

// `s` in single quotes for the shell (embedded single quotes escaped).
std::string ShellQuote(const std::string& s);

// What a shell command printed and how it ended.
struct RunResult {
  int exit_code = -1;  // -1 when it did not exit normally
  std::string out, err;
};
// Runs `command` through the shell, bounded by `timeout_s` (TERM, then KILL 5 s later), with
// stdout and stderr captured.
RunResult RunCommand(const std::string& command, int timeout_s = 120);

// Writes `bytes` to `path` (replacing it); a failure fails the current test.
void WriteBytes(const std::string& path, const std::string& bytes);
// The whole file, or "" when it cannot be read.
std::string ReadBytes(const std::string& path);

// A fresh mkdtemp directory under /tmp, removed with everything in it when the object goes.
class ScopedTempDir {
 public:
  ScopedTempDir();
  ~ScopedTempDir();
  ScopedTempDir(const ScopedTempDir&) = delete;
  ScopedTempDir& operator=(const ScopedTempDir&) = delete;
  const std::string& path() const { return path_; }  // "" if it could not be made

 private:
  std::string path_;
};

// An environment variable set to `value` while the object lives, then as it was.
class ScopedEnv {
 public:
  ScopedEnv(std::string name, const std::string& value);
  ~ScopedEnv();
  ScopedEnv(const ScopedEnv&) = delete;
  ScopedEnv& operator=(const ScopedEnv&) = delete;

 private:
  std::string name_;
  std::optional<std::string> old_;
};

// Same dims, type and voxels, frame by frame (GoogleTest failures naming the frame).
void ExpectSameVoxels(const Study& a, const Study& b);

// Samples as raw bytes, little-endian (the host's order) or big-endian.
template <typename T>
std::string SampleBytes(const std::vector<T>& v, bool big_endian = false) {
  std::string out(v.size() * sizeof(T), '\0');
  std::memcpy(out.data(), v.data(), out.size());
  if (big_endian) {
    for (size_t i = 0; i < out.size(); i += sizeof(T)) std::reverse(out.begin() + i, out.begin() + i + sizeof(T));
  }
  return out;
}

// The stored values of frame `t`, copied out for comparison with EXPECT_EQ.
template <typename T>
std::vector<T> FrameValues(const Study& s, int64_t t = 0) {
  auto f = s.Frame<T>(t);
  return std::vector<T>(f.begin(), f.end());
}

// The status message names `needle` (usually the path the reader was given).
#define EXPECT_MENTIONS(status, needle)                                  \
  EXPECT_TRUE(absl::StrContains((status).message(), (needle)))           \
      << "message '" << (status).message() << "' does not name '" << (needle) << "'"

}  // namespace voxcast::testing

#endif  // VOXCAST_TESTS_TESTING_TEST_DATA_H_
