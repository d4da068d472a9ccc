// serve's settings: byte sizes, loopback addresses, and ingest roots that may not expose the
// store or the server's secrets.
#include "server/serve_config.h"

#include <filesystem>

#include <gtest/gtest.h>

#include "tests/testing/test_data.h"

namespace voxcast {
namespace {

namespace fs = std::filesystem;

TEST(ServeConfig, ByteSizesTakeBinaryUnits) {
  EXPECT_EQ(ParseByteSize("1048576", "x").value(), 1048576u);
  EXPECT_EQ(ParseByteSize("512M", "x").value(), uint64_t{512} << 20);
  EXPECT_EQ(ParseByteSize("4G", "x").value(), uint64_t{4} << 30);
  EXPECT_EQ(ParseByteSize("4GiB", "x").value(), uint64_t{4} << 30);
  EXPECT_EQ(ParseByteSize("2t", "x").value(), uint64_t{2} << 40);
  EXPECT_EQ(ParseByteSize("64KB", "x").value(), uint64_t{64} << 10);
  for (const char* bad : {"", "0", "-1", "1.5G", "G", "12X", "1P", "99999999999T", "4 G B"}) {
    auto v = ParseByteSize(bad, "--max-study-bytes");
    EXPECT_FALSE(v.ok()) << bad;
    if (!v.ok()) EXPECT_NE(v.status().message().find("--max-study-bytes"), std::string::npos);
  }
  EXPECT_GT(AvailableMemoryBytes(), uint64_t{64} << 20);
  EXPECT_EQ(DefaultMaxStudyBytes(), AvailableMemoryBytes() / 4);
}

TEST(ServeConfig, LoopbackAddresses) {
  for (const char* l : {"127.0.0.1:0", "127.0.0.1:50051", "127.1.2.3:9", "localhost:1", "[::1]:50051"}) {
    EXPECT_TRUE(IsLoopbackListen(l)) << l;
  }
  for (const char* l : {"0.0.0.0:50051", "[::]:1", "10.0.0.1:1", "example.org:1", "127.0.0.1.example.org:1", ":50051",
                        "[::ffff:127.0.0.1]:1", "1127.0.0.1:1"}) {
    EXPECT_FALSE(IsLoopbackListen(l)) << l;
  }
}

TEST(ServeConfig, IngestRootsMayNotExposeTheStoreOrSecrets) {
  const std::string base = testing::MakeTempDir("roots");
  fs::create_directories(base + "/data/scans");
  fs::create_directories(base + "/srv/store");
  fs::create_directories(base + "/etc");
  testing::WriteBytes(base + "/etc/tokens", "x");
  testing::WriteBytes(base + "/data/tls.key", "x");
  auto roots = IngestRoots({base + "/data/scans", base + "/data/scans/", base + "/etc/../data/scans"}, base + "/srv/store",
                           {base + "/etc/tokens"});
  ASSERT_TRUE(roots.ok()) << roots.status();
  EXPECT_EQ(*roots, std::vector<std::string>{fs::canonical(base + "/data/scans").string()});
  EXPECT_FALSE(IngestRoots({base + "/srv"}, base + "/srv/store", {}).ok()) << "holds the store";
  EXPECT_FALSE(IngestRoots({base + "/srv/store/studies"}, base + "/srv/store", {}).ok()) << "inside the store";
  EXPECT_FALSE(IngestRoots({base}, base + "/srv/store", {}).ok());
  EXPECT_FALSE(IngestRoots({"/"}, base + "/srv/store", {}).ok());
  EXPECT_FALSE(IngestRoots({base + "/etc"}, base + "/srv/store", {base + "/etc/tokens"}).ok()) << "holds the tokens";
  EXPECT_FALSE(IngestRoots({base + "/data"}, base + "/srv/store", {"", base + "/data/tls.key"}).ok()) << "holds the key";
  EXPECT_FALSE(IngestRoots({base + "/missing"}, base + "/srv/store", {}).ok());
  EXPECT_FALSE(IngestRoots({base + "/etc/tokens"}, base + "/srv/store", {}).ok()) << "a file";
  EXPECT_TRUE(IngestRoots({}, base + "/srv/store", {})->empty());
}

}  // namespace
}  // namespace voxcast
