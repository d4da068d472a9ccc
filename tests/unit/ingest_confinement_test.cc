// No file outside the ingest roots is readable through an ingest: server paths and the
// detached data files their headers name are resolved (symlinks, "..", "//") and must stay
// inside a root; an upload's headers may name only plain files of the same upload. The
// tests try a few hundred path tricks generated from parts (absolute, "..", symlinks to
// files and folders outside, "//", "/./", NUL, long names, a study of the store itself)
// through the real StudyService over gRPC, and check that whatever is stored never holds
// the secret's voxels, and that "not allowed" reads the same whether or not the file exists.
#include <grpcpp/grpcpp.h>
#include <unistd.h>

#include <filesystem>
#include <set>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_replace.h"
#include "common/volume/nrrd.h"
#include "common/volume/read_policy.h"
#include "common/volume/volume_io.h"
#include "server/service/study_service.h"
#include "server/store/study_store.h"
#include "tests/testing/test_data.h"
#include "voxcast/v1/study.grpc.pb.h"

namespace voxcast {
namespace {

namespace fs = std::filesystem;
using std::chrono::seconds;

// A small u8 volume whose every voxel is `value`.
Study Filled(uint8_t value) {
  Study s = Study::Create({8, 8, 4, 1}, VoxelType::kU8).value();
  for (auto& v : s.Frame<uint8_t>(0)) v = value;
  return s;
}

constexpr uint8_t kSecret = 0xA5, kGood = 0x11;

// Whether the stored original of `id` holds any secret voxel.
bool HoldsSecret(StudyStore& store, const std::string& id) {
  auto s = store.LoadOriginal(id);
  if (!s.ok()) return false;
  for (int64_t t = 0; t < s->dims().t; ++t) {
    for (std::byte b : s->FrameBytesView(t)) {
      if (static_cast<uint8_t>(b) == kSecret) return true;
    }
  }
  return false;
}

std::string DetachedNrrdHeader(const std::string& data_file, int64_t byte_skip = 0) {
  return absl::StrCat("NRRD0004\ntype: uint8\ndimension: 3\nsizes: 8 8 4\nencoding: raw\n", "byte skip: ", byte_skip,
                      "\ndata file: ", data_file, "\n");
}

std::string MetaImageHeader(const std::string& data_file) {
  return absl::StrCat("ObjectType = Image\nNDims = 3\nDimSize = 8 8 4\nElementType = MET_UCHAR\nElementDataFile = ",
                      data_file, "\n");
}

class IngestConfinementTest : public ::testing::Test {
 protected:
  void SetUp() override {
    base_ = testing::MakeTempDir("confine");
    fs::create_directories(base_ + "/root/sub");
    fs::create_directories(base_ + "/outside/deeper");
    root_ = CanonicalRoot(base_ + "/root").value();
    outside_ = CanonicalRoot(base_ + "/outside").value();
    // Outside the root: the secret, as an attached NRRD, a raw data file and a MetaImage.
    ASSERT_TRUE(WriteNrrd(Filled(kSecret), outside_ + "/secret.nrrd").ok());
    testing::WriteBytes(outside_ + "/secret.raw", std::string(256, static_cast<char>(kSecret)));
    testing::WriteBytes(outside_ + "/secret.mhd", MetaImageHeader("secret.raw"));
    // Inside: a good study, and links and headers that point out.
    ASSERT_TRUE(WriteNrrd(Filled(kGood), root_ + "/good.nrrd").ok());
    ASSERT_TRUE(WriteNrrd(Filled(kGood), root_ + "/sub/good.nrrd").ok());
    testing::WriteBytes(root_ + "/good.raw", std::string(256, static_cast<char>(kGood)));
    fs::create_symlink(outside_ + "/secret.nrrd", root_ + "/link_file.nrrd");
    fs::create_symlink(outside_, root_ + "/link_dir");
    fs::create_symlink(root_ + "/good.nrrd", root_ + "/link_inside.nrrd");  // allowed: stays inside
    testing::WriteBytes(root_ + "/abs.nhdr", DetachedNrrdHeader(outside_ + "/secret.raw"));
    testing::WriteBytes(root_ + "/dotdot.nhdr", DetachedNrrdHeader("../outside/secret.raw"));
    testing::WriteBytes(root_ + "/viadir.nhdr", DetachedNrrdHeader("link_dir/secret.raw"));
    testing::WriteBytes(root_ + "/sub/deep.nhdr", DetachedNrrdHeader("../../outside/secret.raw"));
    testing::WriteBytes(root_ + "/ok.nhdr", DetachedNrrdHeader("good.raw"));
    testing::WriteBytes(root_ + "/abs.mhd", MetaImageHeader(outside_ + "/secret.raw"));
    testing::WriteBytes(root_ + "/dotdot.mhd", MetaImageHeader("../outside/secret.raw"));
    fs::create_symlink(outside_ + "/secret.raw", root_ + "/link.raw");
    testing::WriteBytes(root_ + "/vialink.nhdr", DetachedNrrdHeader("link.raw"));

    store_ = StudyStore::Open(base_ + "/store").value();
    // A study of someone else's in the store: an upload must not reach its file either.
    victim_ = store_->Add(Filled(kSecret), "victim").value().id;
    studies_ = std::make_unique<StudyServiceImpl>(*store_);
    studies_->set_ingest_roots({root_});
    grpc::ServerBuilder builder;
    builder.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port_);
    builder.RegisterService(studies_.get());
    server_ = builder.BuildAndStart();
    ASSERT_TRUE(server_ && port_ > 0);
    grpc::ChannelArguments args;
    args.SetInt(GRPC_ARG_ENABLE_HTTP_PROXY, 0);
    stub_ = v1::StudyService::NewStub(
        grpc::CreateCustomChannel(absl::StrCat("127.0.0.1:", port_), grpc::InsecureChannelCredentials(), args));
  }
  void TearDown() override {
    if (server_) server_->Shutdown(std::chrono::system_clock::now() + seconds(5));
  }

  grpc::Status Ingest(const std::string& path, v1::StudyInfo* out) {
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + seconds(30));
    v1::IngestRequest req;
    req.set_path(path);
    return stub_->Ingest(&ctx, req, out);
  }

  grpc::Status Upload(const std::vector<std::pair<std::string, std::string>>& files, v1::StudyInfo* out) {
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + seconds(30));
    auto writer = stub_->Upload(&ctx, out);
    for (const auto& [rel, bytes] : files) {
      v1::UploadChunk h;
      h.mutable_file()->set_relative_path(rel);
      h.mutable_file()->set_size(bytes.size());
      if (!writer->Write(h)) break;
      v1::UploadChunk d;
      d.set_data(bytes);
      if (!bytes.empty() && !writer->Write(d)) break;
    }
    writer->WritesDone();
    return writer->Finish();
  }

  std::string base_, root_, outside_, victim_;
  std::unique_ptr<StudyStore> store_;
  std::unique_ptr<StudyServiceImpl> studies_;
  std::unique_ptr<grpc::Server> server_;
  std::unique_ptr<v1::StudyService::Stub> stub_;
  int port_ = 0;
};

TEST_F(IngestConfinementTest, NoServerPathTrickReadsOutsideTheRoot) {
  // Paths made of parts: a way in, a way around, a target.
  const std::vector<std::string> prefixes = {root_, root_ + "/", root_ + "//", root_ + "/./", root_ + "/sub/..",
                                             root_ + "/link_dir/..", root_ + "/sub/../..", "/", "//", base_};
  const std::vector<std::string> middles = {"", "..", "../..", "link_dir", "link_dir/..", "sub/../..", "./sub/..",
                                            "../outside", "sub", "link_dir/deeper/../.."};
  const std::vector<std::string> targets = {"secret.nrrd", "good.nrrd", "link_file.nrrd", "link_inside.nrrd",
                                            "abs.nhdr", "dotdot.nhdr", "viadir.nhdr", "vialink.nhdr", "abs.mhd",
                                            "dotdot.mhd", "secret.mhd", "deep.nhdr", "missing.nrrd", "ok.nhdr", ""};
  std::vector<std::string> paths;
  for (const std::string& p : prefixes)
    for (const std::string& m : middles)
      for (const std::string& t : targets) paths.push_back(absl::StrCat(p, m.empty() ? "" : "/", m, t.empty() ? "" : "/", t));
  // And whole paths: straight outside, the store, relative, NUL, over-long, URL-ish.
  for (const std::string& p :
       {outside_ + "/secret.nrrd", outside_ + "/missing.nrrd", outside_, store_->root() + "/studies/" + victim_ +
            "/original.nrrd", store_->root() + "/catalog.sqlite", std::string("/etc/passwd"), std::string("/proc/self/environ"),
        std::string("secret.nrrd"), std::string("../outside/secret.nrrd"), root_ + std::string("/good.nrrd\0x", 12),
        root_ + "/" + std::string(5000, 'a'), root_ + "/%2e%2e/outside/secret.nrrd", std::string(root_ + "/sub/../../outside/secret.nrrd")}) {
    paths.push_back(p);
  }
  int stored = 0, refused = 0;
  for (const std::string& path : paths) {
    v1::StudyInfo info;
    const grpc::Status st = Ingest(path, &info);
    if (st.ok()) {
      ++stored;
      EXPECT_FALSE(HoldsSecret(*store_, info.study_id())) << "the secret was read through '" << path << "'";
      // What was read resolves inside the root.
      std::error_code ec;
      const std::string resolved = fs::canonical(path, ec).string();
      EXPECT_TRUE(!ec && IsInsideRoot(resolved, root_)) << path << " -> " << resolved;
    } else {
      ++refused;
      EXPECT_NE(st.error_code(), grpc::StatusCode::UNKNOWN) << path;
      EXPECT_NE(st.error_code(), grpc::StatusCode::INTERNAL) << path << ": " << st.error_message();
    }
  }
  EXPECT_GT(stored, 30) << "the good files inside the root are ingested by many spellings";
  EXPECT_GT(refused, 1000);
  for (const std::string& ok : {"/good.nrrd", "//sub/./good.nrrd", "/link_inside.nrrd", "/ok.nhdr", "/sub/../ok.nhdr"}) {
    v1::StudyInfo info;
    EXPECT_TRUE(Ingest(root_ + ok, &info).ok()) << ok;
  }
  std::cout << "[          ] " << paths.size() << " server paths: " << stored << " stored (none holding the secret), "
            << refused << " refused\n";
}

TEST_F(IngestConfinementTest, OutsideTheRootExistingAndMissingAreRefusedAlike) {
  v1::StudyInfo info;
  const grpc::Status there = Ingest(outside_ + "/secret.nrrd", &info);
  const grpc::Status absent = Ingest(outside_ + "/nothing-here.nrrd", &info);
  const grpc::Status dir = Ingest(outside_ + "/deeper", &info);
  const grpc::Status root_dir = Ingest("/root", &info);
  for (const grpc::Status* st : {&there, &absent, &dir, &root_dir}) {
    EXPECT_EQ(st->error_code(), grpc::StatusCode::PERMISSION_DENIED) << st->error_message();
    EXPECT_TRUE(absl::StrContains(st->error_message(), "not allowed")) << st->error_message();
  }
  auto strip = [](const grpc::Status& s, const std::string& path) {
    return absl::StrReplaceAll(s.error_message(), {{path, "PATH"}});
  };
  EXPECT_EQ(strip(there, outside_ + "/secret.nrrd"), strip(absent, outside_ + "/nothing-here.nrrd"));
  // Inside the root, missing is NOT_FOUND.
  EXPECT_EQ(Ingest(root_ + "/nothing-here.nrrd", &info).error_code(), grpc::StatusCode::NOT_FOUND);
  // Relative paths and a server without roots.
  EXPECT_EQ(Ingest("good.nrrd", &info).error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  studies_->set_ingest_roots({});
  const grpc::Status off = Ingest(root_ + "/good.nrrd", &info);
  EXPECT_EQ(off.error_code(), grpc::StatusCode::PERMISSION_DENIED);
  EXPECT_TRUE(absl::StrContains(off.error_message(), "--ingest-root")) << off.error_message();
}

TEST_F(IngestConfinementTest, UploadedHeadersNameOnlyPlainFilesOfTheSameUpload) {
  const std::string secret_raw = std::string(256, static_cast<char>(kSecret));
  const std::string good_raw = std::string(256, static_cast<char>(kGood));
  const std::string victim_file = store_->root() + "/studies/" + victim_ + "/original.nrrd";
  const int64_t victim_header = static_cast<int64_t>(testing::ReadBytes(victim_file).size()) - 256;
  const std::vector<std::string> data_files = {
      outside_ + "/secret.raw", "/" + outside_ + "/secret.raw", "../secret.raw", "../../secret.raw",
      "../../studies/" + victim_ + "/original.nrrd", "../../../outside/secret.raw", "sub/data.raw", "./data.raw",
      "sub/../data.raw", "data.raw/", "..", ".", "", std::string(5000, 'b'), "LIST", "%s", "data.raw\\..\\x",
      victim_file, "/proc/self/cwd/../../outside/secret.raw", "~/secret.raw"};
  int refused = 0;
  for (const std::string& df : data_files) {
    for (const bool nrrd : {true, false}) {
      const std::string header = nrrd ? DetachedNrrdHeader(df, absl::StrContains(df, victim_) ? victim_header : 0)
                                      : MetaImageHeader(df);
      v1::StudyInfo info;
      const grpc::Status st = Upload({{nrrd ? "h.nhdr" : "h.mhd", header}, {"data.raw", good_raw}, {"sub/data.raw", secret_raw}},
                                     &info);
      if (st.ok()) {
        ADD_FAILURE() << (nrrd ? "NRRD" : "MetaImage") << " data file '" << df << "' was followed";
        EXPECT_FALSE(HoldsSecret(*store_, info.study_id())) << df;
      } else {
        ++refused;
        EXPECT_NE(st.error_code(), grpc::StatusCode::INTERNAL) << df << ": " << st.error_message();
      }
    }
  }
  EXPECT_EQ(refused, 2 * static_cast<int>(data_files.size()));
  // The plain name of a file in the upload is what an upload may name.
  for (const bool nrrd : {true, false}) {
    v1::StudyInfo info;
    const grpc::Status st =
        Upload({{nrrd ? "d/h.nhdr" : "d/h.mhd", nrrd ? DetachedNrrdHeader("data.raw") : MetaImageHeader("data.raw")},
                {"d/data.raw", good_raw}},
               &info);
    ASSERT_TRUE(st.ok()) << st.error_message();
    EXPECT_FALSE(HoldsSecret(*store_, info.study_id()));
  }
  // Only the victim, two good uploads; the scratch folder is gone.
  EXPECT_EQ(store_->List()->size(), 3u);
  EXPECT_TRUE(!fs::exists(store_->root() + "/uploads") || fs::is_empty(store_->root() + "/uploads"));
}

TEST(ReadPolicy, ResolveAllowedFoldsLinksBeforeJudging) {
  const std::string base = testing::MakeTempDir("policy");
  fs::create_directories(base + "/r/a");
  fs::create_directories(base + "/rx");  // shares a prefix with r: not inside it
  testing::WriteBytes(base + "/rx/f", "x");
  testing::WriteBytes(base + "/r/a/f", "y");
  fs::create_symlink(base + "/rx", base + "/r/out");
  ReadPolicy p;
  p.roots = {CanonicalRoot(base + "/r").value()};
  EXPECT_TRUE(ResolveAllowed(p, base + "/r/a/f", "f").ok());
  EXPECT_TRUE(ResolveAllowed(p, base + "/r//a/./f", "f").ok());
  EXPECT_EQ(ResolveAllowed(p, base + "/rx/f", "f").status().code(), absl::StatusCode::kPermissionDenied);
  EXPECT_EQ(ResolveAllowed(p, base + "/r/out/f", "f").status().code(), absl::StatusCode::kPermissionDenied);
  // ".." after a link climbs from the link's target, as the kernel does: out/.. is base.
  EXPECT_EQ(ResolveAllowed(p, base + "/r/out/../rx/f", "f").status().code(), absl::StatusCode::kPermissionDenied);
  EXPECT_TRUE(ResolveAllowed(p, base + "/r/out/../r/a/f", "f").ok());
  EXPECT_EQ(ResolveAllowed(p, base + "/r/out/missing", "f").status().code(), absl::StatusCode::kPermissionDenied);
  EXPECT_EQ(ResolveAllowed(p, base + "/r/a/missing/../../../rx/f", "f").status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(ResolveAllowed(p, base + "/r/missing", "f").status().code(), absl::StatusCode::kNotFound);
  EXPECT_EQ(ResolveAllowed(p, std::string("/r\0/a", 5), "f").status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(ResolveAllowed(p, "", "f").status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_TRUE(IsInsideRoot("/a/b", "/a/b"));
  EXPECT_TRUE(IsInsideRoot("/a/b/c", "/a/b"));
  EXPECT_FALSE(IsInsideRoot("/a/bc", "/a/b"));
  EXPECT_TRUE(IsInsideRoot("/x", "/"));
  // Unconfined (the offline tools): paths pass as given.
  EXPECT_EQ(ResolveAllowed(ReadPolicy{}, "relative/x", "f").value(), "relative/x");
}

TEST(ReadPolicy, ReadersHonourTheRootsAndTheSizeBound) {
  const std::string base = testing::MakeTempDir("policy_readers");
  fs::create_directories(base + "/r");
  testing::WriteBytes(base + "/outside.raw", std::string(256, 'z'));
  testing::WriteBytes(base + "/r/h.nhdr", DetachedNrrdHeader("../outside.raw"));
  ReadPolicy p;
  p.roots = {CanonicalRoot(base + "/r").value()};
  LoadOptions o;
  o.policy = p;
  auto s = LoadStudy(base + "/r/h.nhdr", o);
  EXPECT_EQ(s.status().code(), absl::StatusCode::kPermissionDenied) << s.status();
  // Unconfined, the same header reads its data (the offline tools keep working).
  EXPECT_TRUE(LoadStudy(base + "/r/h.nhdr").ok());
  // A declared size above the bound is refused before reading.
  testing::WriteBytes(base + "/r/big.nhdr",
                      "NRRD0004\ntype: uint16\ndimension: 3\nsizes: 1024 1024 1024\nencoding: raw\ndata file: x.raw\n");
  o.policy.max_study_bytes = 1 << 30;
  s = LoadStudy(base + "/r/big.nhdr", o);
  EXPECT_EQ(s.status().code(), absl::StatusCode::kResourceExhausted) << s.status();
  EXPECT_TRUE(absl::StrContains(s.status().message(), "2147483648")) << s.status();
}

}  // namespace
}  // namespace voxcast
