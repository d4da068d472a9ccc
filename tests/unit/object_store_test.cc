// The storage interface (server/store/object_store.h): the same contract for files and for
// an S3-compatible store (the S3 test double, tests/testing/fake_s3.py, which checks every
// request's Signature Version 4), then the S3 store's own failure modes, and the study store
// with its objects in S3.
#include "server/store/object_store.h"

#include <algorithm>
#include <filesystem>
#include <memory>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "common/codec/esw/decoder.h"
#include "common/codec/esw/encoder.h"
#include "server/store/study_store.h"
#include "tests/testing/fake_s3.h"
#include "tests/testing/phantoms.h"
#include "tests/testing/test_data.h"

namespace voxcast {
namespace {

namespace fs = std::filesystem;
using ::voxcast::testing::FakeS3;

std::string Pattern(size_t n, int seed) {
  std::string s(n, '\0');
  uint32_t x = 2463534242u + seed;
  for (char& c : s) {
    x ^= x << 13;
    x ^= x >> 17;
    x ^= x << 5;
    c = static_cast<char>(x & 0xFF);
  }
  return s;
}

std::vector<std::string> Keys(const std::vector<ObjectInfo>& v) {
  std::vector<std::string> out;
  for (const ObjectInfo& o : v) out.push_back(o.key);
  return out;
}

// The contract, over both implementations.
class ObjectStoreContract : public ::testing::TestWithParam<std::string> {
 protected:
  void SetUp() override {
    if (GetParam() == "file") {
      dir_ = std::make_unique<testing::ScopedTempDir>();
      auto s = OpenFileObjectStore(dir_->path() + "/root");
      ASSERT_TRUE(s.ok()) << s.status();
      store_ = *std::move(s);
    } else {
      // Two keys a page: every listing below crosses pages.
      s3_ = std::make_unique<FakeS3>("voxcast", std::vector<std::string>{"--page-size", "2"});
      ASSERT_TRUE(s3_->ok()) << "the S3 test double did not start";
      FakeS3::SetCredentials();
      auto s = OpenS3ObjectStore(s3_->Url("site-a/store"));
      ASSERT_TRUE(s.ok()) << s.status();
      store_ = *std::move(s);
    }
  }

  std::unique_ptr<testing::ScopedTempDir> dir_;
  std::unique_ptr<FakeS3> s3_;
  std::unique_ptr<ObjectStore> store_;
};

TEST_P(ObjectStoreContract, PutGetReplaceAndRangedReads) {
  const std::string a = Pattern(100000, 1), b = Pattern(777, 2);
  ASSERT_TRUE(store_->Put("studies/0a/esw.esw", a).ok());
  EXPECT_EQ(store_->Get("studies/0a/esw.esw").value(), a);
  auto src = store_->Open("studies/0a/esw.esw");
  ASSERT_TRUE(src.ok()) << src.status();
  EXPECT_EQ((*src)->size(), a.size());
  for (auto [off, n] : std::vector<std::pair<uint64_t, size_t>>{{0, 1}, {12345, 4096}, {a.size() - 7, 7}, {0, a.size()}}) {
    std::string got(n, '\0');
    ASSERT_TRUE((*src)->Read(off, n, got.data()).ok());
    EXPECT_EQ(got, a.substr(off, n)) << off << "+" << n;
  }
  std::string past(8, '\0');
  const absl::Status beyond = (*src)->Read(a.size() - 4, 8, past.data());
  EXPECT_EQ(beyond.code(), absl::StatusCode::kDataLoss) << beyond;
  EXPECT_TRUE((*src)->Read(a.size(), 0, past.data()).ok());  // an empty read at the end

  ASSERT_TRUE(store_->Put("studies/0a/esw.esw", b).ok());  // replaced whole
  EXPECT_EQ(store_->Get("studies/0a/esw.esw").value(), b);
  ASSERT_TRUE(store_->Put("studies/0a/empty", "").ok());
  EXPECT_EQ(store_->Get("studies/0a/empty").value(), "");
  EXPECT_EQ(store_->Open("studies/0a/empty").value()->size(), 0u);
}

TEST_P(ObjectStoreContract, ListsByPrefixInKeyOrderAcrossPages) {
  for (const char* k : {"studies/b/x", "studies/a/2", "studies/a/1", "studies/a/derived/r.ranges", "studies/ab/1",
                        "other/1"}) {
    ASSERT_TRUE(store_->Put(k, k).ok()) << k;
  }
  EXPECT_EQ(Keys(store_->List("studies/a/").value()),
            (std::vector<std::string>{"studies/a/1", "studies/a/2", "studies/a/derived/r.ranges"}));
  EXPECT_EQ(Keys(store_->List("studies/a").value()),
            (std::vector<std::string>{"studies/a/1", "studies/a/2", "studies/a/derived/r.ranges", "studies/ab/1"}));
  const auto all = store_->List("studies/").value();
  EXPECT_EQ(all.size(), 5u);
  for (const ObjectInfo& o : all) {
    EXPECT_EQ(o.size, o.key.size()) << o.key;
    EXPECT_GT(o.modified_unix_ms, 1700000000000) << o.key;  // a real time, in milliseconds
  }
  EXPECT_TRUE(store_->List("none/").value().empty());
  ASSERT_TRUE(store_->DeletePrefix("studies/a/").ok());
  EXPECT_EQ(Keys(store_->List("studies/").value()), (std::vector<std::string>{"studies/ab/1", "studies/b/x"}));
  EXPECT_FALSE(store_->DeletePrefix("studies/b").ok()) << "a prefix to delete must end in '/'";
}

TEST_P(ObjectStoreContract, MissingObjectsAndBadKeys) {
  EXPECT_EQ(store_->Get("studies/none/esw.esw").status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(store_->Open("studies/none/esw.esw").status().code(), absl::StatusCode::kNotFound);
  EXPECT_TRUE(store_->Delete("studies/none/esw.esw").ok()) << "removing what is not there is not an error";
  ASSERT_TRUE(store_->Put("studies/x/1", "1").ok());
  ASSERT_TRUE(store_->Delete("studies/x/1").ok());
  EXPECT_EQ(store_->Get("studies/x/1").status().code(), absl::StatusCode::kNotFound);
  for (const char* bad : {"", "/abs", "../up", "studies/../../etc/passwd", "a//b", "a/./b", "sp ace", "new\nline",
                          "q?uery", "pct%2F", "trailing/"}) {
    const absl::Status s = store_->Put(bad, "x");
    EXPECT_EQ(s.code(), absl::StatusCode::kInvalidArgument) << "'" << bad << "': " << s;
    EXPECT_EQ(store_->Get(bad).status().code(), absl::StatusCode::kInvalidArgument) << bad;
  }
}

TEST_P(ObjectStoreContract, PutFileMovesALocalFileIntoPlace) {
  testing::ScopedTempDir tmp;
  const std::string file = tmp.path() + "/staged.nrrd", bytes = Pattern(5000, 3);
  testing::WriteBytes(file, bytes);
  ASSERT_TRUE(store_->PutFile("studies/c/original.nrrd", file).ok());
  EXPECT_FALSE(fs::exists(file)) << "the staged file is consumed";
  EXPECT_EQ(store_->Get("studies/c/original.nrrd").value(), bytes);
  EXPECT_EQ(store_->PutFile("studies/c/again", tmp.path() + "/missing").code(), absl::StatusCode::kNotFound);
}

INSTANTIATE_TEST_SUITE_P(Stores, ObjectStoreContract, ::testing::Values("file", "s3"),
                         [](const auto& info) { return info.param; });

// ---- the S3 store's own behaviour

class S3Store : public ::testing::Test {
 protected:
  void SetUp() override { FakeS3::SetCredentials(); }
};

TEST_F(S3Store, ReadsFetchAlignedChunksOnceAndOnlyOfThatVersion) {
  FakeS3 s3;
  ASSERT_TRUE(s3.ok());
  auto store = OpenS3ObjectStore(s3.Url("")).value();
  const std::string a = Pattern(4 << 20, 4);
  ASSERT_TRUE(store->Put("studies/d/esw.esw", a).ok());
  auto src = store->Open("studies/d/esw.esw").value();
  EXPECT_EQ(src->name(), "s3://voxcast/studies/d/esw.esw");
  auto gets = [&] {
    std::vector<std::string> out;
    for (const std::string& line : s3.Log()) {
      if (absl::StartsWith(line, "GET /voxcast/studies/d/")) out.push_back(line);
    }
    return out;
  };
  // A small read fetches its 256 KiB chunk; reads inside it come from memory.
  std::string got(1000, '\0');
  ASSERT_TRUE(src->Read(500000, 1000, got.data()).ok());
  EXPECT_EQ(got, a.substr(500000, 1000));
  ASSERT_TRUE(src->Read(300000, 1000, got.data()).ok());
  EXPECT_EQ(got, a.substr(300000, 1000));
  EXPECT_EQ(gets(), (std::vector<std::string>{"GET /voxcast/studies/d/esw.esw bytes=262144-524287 206"}));
  // A read across a cached and two missing chunks: one GET for the missing run.
  std::string span(600000, '\0');
  ASSERT_TRUE(src->Read(400000, span.size(), span.data()).ok());
  EXPECT_EQ(span, a.substr(400000, span.size()));
  ASSERT_EQ(gets().size(), 2u);
  EXPECT_EQ(gets().back(), "GET /voxcast/studies/d/esw.esw bytes=524288-1048575 206");
  // A large read goes straight through, exactly its bytes.
  std::string big(3 << 20, '\0');
  ASSERT_TRUE(src->Read(1000, big.size(), big.data()).ok());
  EXPECT_EQ(big, a.substr(1000, big.size()));
  EXPECT_EQ(gets().back(), absl::StrCat("GET /voxcast/studies/d/esw.esw bytes=1000-", 1000 + big.size() - 1, " 206"));
  // The last chunk is short: the object's end, not a chunk's.
  ASSERT_TRUE(src->Read(a.size() - 10, 10, got.data()).ok());
  EXPECT_EQ(got.substr(0, 10), a.substr(a.size() - 10));
  EXPECT_EQ(gets().back(), absl::StrCat("GET /voxcast/studies/d/esw.esw bytes=", 15 * 262144, "-", a.size() - 1, " 206"));

  // A new version under the same key: the open source refuses to mix it in.
  ASSERT_TRUE(store->Put("studies/d/esw.esw", Pattern(4 << 20, 5)).ok());
  const absl::Status s = src->Read(2 << 20, 16, got.data());  // a chunk not yet cached
  EXPECT_EQ(s.code(), absl::StatusCode::kDataLoss) << s;
  EXPECT_TRUE(absl::StrContains(s.message(), "replaced")) << s;
}

TEST_F(S3Store, LargeObjectsGoUpInPartsAndAFailedUploadIsAborted) {
  FakeS3 s3;
  ASSERT_TRUE(s3.ok());
  auto store = OpenS3ObjectStore(s3.Url("mp") + "&part_mb=5");
  ASSERT_TRUE(store.ok()) << store.status();
  testing::ScopedTempDir tmp;
  // 11 MiB + 123 bytes from a file: parts of 5, 5 and 1 MiB + 123.
  const std::string big = Pattern((11 << 20) + 123, 7);
  testing::WriteBytes(tmp.path() + "/big", big);
  ASSERT_TRUE((*store)->PutFile("studies/m/original.nrrd", tmp.path() + "/big").ok());
  EXPECT_FALSE(std::filesystem::exists(tmp.path() + "/big")) << "the staged file goes once stored";
  EXPECT_EQ((*store)->Get("studies/m/original.nrrd").value(), big);
  int starts = 0, parts = 0, completes = 0;
  for (const std::string& line : s3.Log()) {
    starts += absl::StartsWith(line, "POST /voxcast/mp/studies/m/original.nrrd?uploads= ") && absl::EndsWith(line, " 200");
    parts += absl::StartsWith(line, "PUT /voxcast/mp/studies/m/original.nrrd?partNumber=") && absl::EndsWith(line, " 200");
    completes += absl::StartsWith(line, "POST /voxcast/mp/studies/m/original.nrrd?uploadId=") && absl::EndsWith(line, " 200");
  }
  EXPECT_EQ(starts, 1);
  EXPECT_EQ(parts, 3);
  EXPECT_EQ(completes, 1);
  // From memory too; a small object stays one PUT.
  const std::string mid = Pattern((5 << 20) + 1, 8);
  ASSERT_TRUE((*store)->Put("studies/m/esw.esw", mid).ok());
  EXPECT_EQ((*store)->Get("studies/m/esw.esw").value(), mid);
  ASSERT_TRUE((*store)->Put("studies/m/small", "abc").ok());
  int single = 0;
  for (const std::string& line : s3.Log()) single += absl::StartsWith(line, "PUT /voxcast/mp/studies/m/small ");
  EXPECT_EQ(single, 1);
  EXPECT_FALSE(OpenS3ObjectStore(s3.Url("mp") + "&part_mb=4").ok()) << "S3's parts are at least 5 MiB";

  // A store whose parts are too small for the endpoint: completion is refused, the upload
  // aborted, nothing written.
  FakeS3 strict("voxcast", {"--min-part", std::to_string(6 << 20)});
  ASSERT_TRUE(strict.ok());
  auto small_parts = OpenS3ObjectStore(strict.Url("mp") + "&part_mb=5");
  ASSERT_TRUE(small_parts.ok()) << small_parts.status();
  const absl::Status refused = (*small_parts)->Put("studies/m/refused", big);
  EXPECT_FALSE(refused.ok());
  EXPECT_TRUE(absl::StrContains(refused.message(), "EntityTooSmall")) << refused;
  EXPECT_EQ((*small_parts)->Get("studies/m/refused").status().code(), absl::StatusCode::kNotFound);
  int aborts = 0;
  for (const std::string& line : strict.Log()) {
    aborts += absl::StartsWith(line, "DELETE /voxcast/mp/studies/m/refused?uploadId=") && absl::EndsWith(line, " 204");
  }
  EXPECT_EQ(aborts, 1);
}

TEST_F(S3Store, TransientFailuresAreRetried) {
  FakeS3 s3("voxcast", {"--fail-every", "2"});  // every second request: 503 SlowDown
  ASSERT_TRUE(s3.ok());
  auto store = OpenS3ObjectStore(s3.Url("p"));
  ASSERT_TRUE(store.ok()) << store.status();
  for (int i = 0; i < 6; ++i) {
    const std::string key = absl::StrCat("studies/r/", i), bytes = Pattern(1000 + i, i);
    ASSERT_TRUE((*store)->Put(key, bytes).ok()) << i;
    EXPECT_EQ((*store)->Get(key).value(), bytes) << i;
  }
  EXPECT_EQ((*store)->List("studies/r/").value().size(), 6u);
  int refused = 0;
  for (const std::string& line : s3.Log()) refused += absl::EndsWith(line, " 503");
  EXPECT_GE(refused, 6) << "the double refused requests and the store still succeeded";
}

TEST_F(S3Store, CredentialsBucketAndEndpointFailuresAreClear) {
  FakeS3 s3;
  ASSERT_TRUE(s3.ok());
  FakeS3::SetCredentials(FakeS3::kAccessKey, "not-the-secret");
  absl::Status s = OpenS3ObjectStore(s3.Url("")).status();
  EXPECT_EQ(s.code(), absl::StatusCode::kPermissionDenied) << s;
  EXPECT_TRUE(absl::StrContains(s.message(), "SignatureDoesNotMatch")) << s;
  EXPECT_FALSE(absl::StrContains(s.message(), "not-the-secret")) << "never echo a secret";

  FakeS3::SetCredentials("UNKNOWNKEY", FakeS3::kSecretKey);
  s = OpenS3ObjectStore(s3.Url("")).status();
  EXPECT_EQ(s.code(), absl::StatusCode::kPermissionDenied) << s;
  EXPECT_TRUE(absl::StrContains(s.message(), "InvalidAccessKeyId")) << s;

  FakeS3::SetCredentials();
  s = OpenS3ObjectStore(absl::StrCat("s3://no-such-bucket?endpoint=", s3.endpoint())).status();
  EXPECT_EQ(s.code(), absl::StatusCode::kNotFound) << s;
  EXPECT_TRUE(absl::StrContains(s.message(), "NoSuchBucket")) << s;

  unsetenv("AWS_SECRET_ACCESS_KEY");
  s = OpenS3ObjectStore(s3.Url("")).status();
  EXPECT_EQ(s.code(), absl::StatusCode::kFailedPrecondition) << s;
  FakeS3::SetCredentials();

  for (const char* bad : {"s3://", "s3:///prefix", "s3://b?endpoint=ftp://x", "s3://b?colour=blue", "s3://b/sp ace",
                          "s3://b?region=us east"}) {
    EXPECT_EQ(OpenS3ObjectStore(bad).status().code(), absl::StatusCode::kInvalidArgument) << bad;
  }
}

TEST_F(S3Store, AnEndpointThatIsDownIsUnavailable) {
  int port = 0;
  {
    FakeS3 gone;  // a port that was just free
    ASSERT_TRUE(gone.ok());
    port = gone.port();
  }
  const absl::Status s = OpenS3ObjectStore(absl::StrCat("s3://voxcast?endpoint=http://127.0.0.1:", port)).status();
  EXPECT_EQ(s.code(), absl::StatusCode::kUnavailable) << s;
  EXPECT_TRUE(absl::StrContains(s.message(), absl::StrCat("127.0.0.1:", port))) << s;
}

// ---- the study store with its objects in S3

TEST_F(S3Store, StudyStoreKeepsEveryObjectInTheBucket) {
  FakeS3 s3;
  ASSERT_TRUE(s3.ok());
  testing::ScopedTempDir root;
  StoreOptions options;
  options.objects_url = s3.Url("hospital");
  const Study study = testing::BlobPhantom<int16_t>({33, 20, 9, 2}, VoxelType::kI16, 16, -1024, 3071, 11, {1, 0, 0});
  std::string id, esw_key;
  std::string esw_bytes;
  esw::EswOptions eo;
  ASSERT_TRUE(esw::EncodeEsw(study, eo, esw_bytes).ok());
  {
    auto store = StudyStore::Open(root.path(), options);
    ASSERT_TRUE(store.ok()) << store.status();
    EXPECT_EQ((*store)->objects().Describe(), "s3://voxcast/hospital");
    auto added = (*store)->Add(study, "phantom");
    ASSERT_TRUE(added.ok()) << added.status();
    id = added->id;
    EXPECT_EQ(added->encodings[0].key, "studies/" + id + "/original.nrrd");
    EXPECT_TRUE(added->encodings[0].path.empty()) << "no local file stands for a remote object";
    EXPECT_TRUE(added->dir.empty());
    testing::ExpectSameVoxels((*store)->LoadOriginal(id).value(), study);

    StoredEncoding e;
    e.codec = StoredCodec::kEsw;
    auto stored = (*store)->AddEncoding(id, e, esw_bytes);
    ASSERT_TRUE(stored.ok()) << stored.status();
    EXPECT_TRUE(absl::StartsWith(stored->key, "studies/" + id + "/esw-") && absl::EndsWith(stored->key, ".esw"))
        << stored->key;
    esw_key = stored->key;
    auto reader = esw::EswReader::Open((*store)->objects().Open(stored->key).value());
    ASSERT_TRUE(reader.ok()) << reader.status();
    auto frame = (*reader)->DecodeFrame(1);
    ASSERT_TRUE(frame.ok()) << frame.status();
    EXPECT_EQ(frame->dims().x, 33);
    // Nothing of the study is on the local disk but the catalog.
    EXPECT_FALSE(fs::exists(root.path() + "/studies/" + id));
    // An orphan a crash left (objects without a row), and a temporary.
    ASSERT_TRUE((*store)->objects().Put("studies/00000000deadbeef/original.nrrd", "orphan").ok());
    ASSERT_TRUE((*store)->objects().Put("studies/" + id + "/.tmp-esw.esw-1234", "partial").ok());
  }
  {
    // Reopened alone: the sweep removes the orphan and the temporary, keeps the study.
    auto store = StudyStore::Open(root.path(), options);
    ASSERT_TRUE(store.ok()) << store.status();
    EXPECT_EQ(Keys((*store)->objects().List("studies/").value()),
              (std::vector<std::string>{esw_key, "studies/" + id + "/original.nrrd"}));
    ASSERT_TRUE((*store)->Delete(id).ok());
    EXPECT_TRUE((*store)->objects().List("studies/").value().empty());
    EXPECT_EQ((*store)->Get(id).status().code(), absl::StatusCode::kNotFound);
  }
}

TEST_F(S3Store, ADamagedObjectIsDataLossNotWrongVoxels) {
  FakeS3 s3;
  ASSERT_TRUE(s3.ok());
  auto store = OpenS3ObjectStore(s3.Url("")).value();
  const Study study = testing::BlobPhantom<uint16_t>({24, 24, 8, 1}, VoxelType::kU16, 12, 0, 4095, 3, {0, 0, 0});
  std::string bytes;
  ASSERT_TRUE(esw::EncodeEsw(study, esw::EswOptions(), bytes).ok());
  for (size_t at : {bytes.size() / 3, bytes.size() / 2, bytes.size() - 10}) {
    std::string bad = bytes;
    bad[at] ^= 0x20;
    ASSERT_TRUE(store->Put("studies/e/esw.esw", bad).ok());
    auto reader = esw::EswReader::Open(store->Open("studies/e/esw.esw").value());
    absl::Status s = reader.ok() ? (*reader)->DecodeFrame(0).status() : reader.status();
    EXPECT_EQ(s.code(), absl::StatusCode::kDataLoss) << "byte " << at << ": " << s;
  }
}

}  // namespace
}  // namespace voxcast
