// Where tests find real scans and scratch space.
#ifndef VOXCAST_TESTS_TESTING_TEST_DATA_H_
#define VOXCAST_TESTS_TESTING_TEST_DATA_H_

#include <optional>
#include <string>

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

}  // namespace voxcast::testing

#endif  // VOXCAST_TESTS_TESTING_TEST_DATA_H_
