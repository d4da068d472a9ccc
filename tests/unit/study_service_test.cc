// StudyService and JobService over gRPC: an in-process server on 127.0.0.1 (a port the
// kernel picks) over a store in a fresh temporary directory, driven through the generated
// stubs. Every call carries a deadline, so no test can hang.
#include <google/protobuf/util/message_differencer.h>
#include <grpcpp/grpcpp.h>
#include <stdlib.h>

#include <algorithm>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "common/base/cli_args.h"
#include "common/codec/container/byte_source.h"
#include "common/codec/esw/decoder.h"
#include "common/codec/esw/encoder.h"
#include "common/codec/keyblock/decoder.h"
#include "common/codec/keyblock/encoder.h"
#include "common/metrics/metrics.h"
#include "common/volume/nrrd.h"
#include "server/cache/brick_ranges.h"
#include "server/codec/esw_cli.h"
#include "server/codec/keyblock_cli.h"
#include "server/service/grpc_status.h"
#include "server/service/job_service.h"
#include "server/service/study_service.h"
#include "server/store/study_store.h"
#include "tests/testing/dicom_writer.h"
#include "tests/testing/test_data.h"
#include "voxcast/v1/job.grpc.pb.h"
#include "voxcast/v1/study.grpc.pb.h"

namespace voxcast {
namespace {

namespace fs = std::filesystem;
using std::chrono::milliseconds;
using std::chrono::seconds;


// A seeded 4-D phantom: a bright ball moving one voxel per frame over a gradient, with noise.
Study Phantom(Dims d, uint32_t seed) {
  Study s = Study::Create(d, VoxelType::kU16).value();
  std::mt19937 rng(seed);
  for (int64_t t = 0; t < d.t; ++t) {
    auto f = s.Frame<uint16_t>(t);
    for (int64_t z = 0; z < d.z; ++z)
      for (int64_t y = 0; y < d.y; ++y)
        for (int64_t x = 0; x < d.x; ++x) {
          const double dx = x - d.x / 2.0 - t, dy = y - d.y / 2.0, dz = z - d.z / 2.0;
          const bool in = dx * dx + dy * dy + dz * dz < 0.08 * d.x * d.x;
          f[s.Index(x, y, z)] = static_cast<uint16_t>((in ? 2500 : 200) + 8 * x + 5 * z + (rng() % 40));
        }
  }
  s.bits_stored = 12;
  s.spacing = {0.9, 0.9, 2.5};
  s.modality = "MR";
  return s;
}



bool IsFinal(v1::JobState s) {
  return s == v1::JOB_SUCCEEDED || s == v1::JOB_FAILED || s == v1::JOB_CANCELLED;
}

class ServiceTest : public ::testing::Test {
 protected:
  void SetUp() override {
    ASSERT_FALSE(tmp_.path().empty());
    auto store = StudyStore::Open(tmp_.path() + "/store");
    ASSERT_TRUE(store.ok()) << store.status();
    store_ = *std::move(store);
    studies_ = std::make_unique<StudyServiceImpl>(*store_);
    // Server paths are read from the test's own folder and the shared scans only.
    std::vector<std::string> roots = {CanonicalRoot(tmp_.path()).value()};
    if (auto data = testing::SharedDataDir()) roots.push_back(CanonicalRoot(*data).value());
    studies_->set_ingest_roots(roots);
    jobs_ = std::make_unique<JobServiceImpl>(*store_, 1);
    grpc::ServerBuilder builder;
    builder.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port_);
    builder.RegisterService(studies_.get());
    builder.RegisterService(jobs_.get());
    builder.SetMaxReceiveMessageSize(16 << 20);
    server_ = builder.BuildAndStart();
    ASSERT_TRUE(server_);
    ASSERT_GT(port_, 0);
    grpc::ChannelArguments args;
    args.SetInt(GRPC_ARG_ENABLE_HTTP_PROXY, 0);  // straight to 127.0.0.1, whatever the environment says
    auto channel = grpc::CreateCustomChannel(absl::StrCat("127.0.0.1:", port_), grpc::InsecureChannelCredentials(), args);
    study_stub_ = v1::StudyService::NewStub(channel);
    job_stub_ = v1::JobService::NewStub(channel);
  }

  void TearDown() override {
    if (jobs_) jobs_->Shutdown();
    if (server_) server_->Shutdown(std::chrono::system_clock::now() + seconds(5));
    server_.reset();
    jobs_.reset();
    studies_.reset();
    store_.reset();
  }

  static void SetDeadline(grpc::ClientContext& ctx, milliseconds d = seconds(60)) {
    ctx.set_deadline(std::chrono::system_clock::now() + d);
  }

  grpc::Status Ingest(const std::string& path, v1::StudyInfo* out, const std::string& name = "") {
    grpc::ClientContext ctx;
    SetDeadline(ctx);
    v1::IngestRequest req;
    req.set_path(path);
    req.set_name(name);
    return study_stub_->Ingest(&ctx, req, out);
  }

  grpc::Status GetStudy(const std::string& id, v1::StudyInfo* out) {
    grpc::ClientContext ctx;
    SetDeadline(ctx);
    v1::GetStudyRequest req;
    req.set_study_id(id);
    return study_stub_->GetStudy(&ctx, req, out);
  }

  // Streams `chunks` as they are and returns the call's status.
  grpc::Status UploadChunks(const std::vector<v1::UploadChunk>& chunks, v1::StudyInfo* out) {
    grpc::ClientContext ctx;
    SetDeadline(ctx);
    auto writer = study_stub_->Upload(&ctx, out);
    for (const v1::UploadChunk& c : chunks) {
      if (!writer->Write(c)) break;  // the server answered early
    }
    writer->WritesDone();
    return writer->Finish();
  }

  // Files (relative path, bytes) as an upload: header, then chunks of `chunk` bytes.
  static std::vector<v1::UploadChunk> AsChunks(const std::vector<std::pair<std::string, std::string>>& files,
                                               size_t chunk, const std::string& name = "") {
    std::vector<v1::UploadChunk> out;
    for (const auto& [rel, bytes] : files) {
      v1::UploadChunk h;
      h.mutable_file()->set_relative_path(rel);
      h.mutable_file()->set_size(bytes.size());
      if (out.empty()) h.set_name(name);
      out.push_back(h);
      for (size_t at = 0; at < bytes.size(); at += chunk) {
        v1::UploadChunk d;
        d.set_data(bytes.substr(at, chunk));
        out.push_back(d);
      }
    }
    return out;
  }

  grpc::Status Submit(const std::string& study_id, v1::Codec codec, const std::map<std::string, std::string>& params,
                      v1::Job* out) {
    grpc::ClientContext ctx;
    SetDeadline(ctx);
    v1::SubmitEncodeRequest req;
    req.set_study_id(study_id);
    req.set_codec(codec);
    for (const auto& [k, v] : params) (*req.mutable_params())[k] = v;
    return job_stub_->SubmitEncode(&ctx, req, out);
  }

  grpc::Status GetJob(const std::string& id, v1::Job* out) {
    grpc::ClientContext ctx;
    SetDeadline(ctx);
    v1::GetJobRequest req;
    req.set_job_id(id);
    return job_stub_->GetJob(&ctx, req, out);
  }

  grpc::Status CancelJob(const std::string& id, v1::Job* out) {
    grpc::ClientContext ctx;
    SetDeadline(ctx, seconds(30));
    v1::CancelJobRequest req;
    req.set_job_id(id);
    return job_stub_->CancelJob(&ctx, req, out);
  }

  struct Watched {
    std::vector<v1::Job> jobs;
    grpc::Status status;
    double seconds = 0;
  };
  Watched Watch(const std::string& id, milliseconds deadline) {
    Watched w;
    const auto t0 = std::chrono::steady_clock::now();
    grpc::ClientContext ctx;
    SetDeadline(ctx, deadline);
    v1::WatchJobRequest req;
    req.set_job_id(id);
    auto reader = job_stub_->WatchJob(&ctx, req);
    v1::Job j;
    while (reader->Read(&j)) w.jobs.push_back(j);
    w.status = reader->Finish();
    w.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    return w;
  }

  // Polls until the job is in `state` (or any final state), at most `limit`.
  v1::Job WaitForState(const std::string& id, v1::JobState state, milliseconds limit) {
    const auto until = std::chrono::steady_clock::now() + limit;
    v1::Job j;
    while (std::chrono::steady_clock::now() < until) {
      EXPECT_TRUE(GetJob(id, &j).ok());
      if (j.state() == state || IsFinal(j.state())) break;
      std::this_thread::sleep_for(milliseconds(10));
    }
    return j;
  }

  testing::ScopedTempDir tmp_;
  std::unique_ptr<StudyStore> store_;
  std::unique_ptr<StudyServiceImpl> studies_;
  std::unique_ptr<JobServiceImpl> jobs_;
  std::unique_ptr<grpc::Server> server_;
  int port_ = 0;
  std::unique_ptr<v1::StudyService::Stub> study_stub_;
  std::unique_ptr<v1::JobService::Stub> job_stub_;
};

TEST_F(ServiceTest, IngestSyntheticNrrd) {
  const Study s = Phantom({20, 18, 7, 2}, 1);
  const std::string path = tmp_.path() + "/in.nrrd";
  ASSERT_TRUE(WriteNrrd(s, path).ok());
  v1::StudyInfo info;
  grpc::Status st = Ingest(path, &info);
  ASSERT_TRUE(st.ok()) << st.error_message();
  EXPECT_EQ(info.study_id().size(), 16u);
  EXPECT_EQ(info.name(), path);
  EXPECT_EQ(std::vector<int64_t>(info.dims().begin(), info.dims().end()), (std::vector<int64_t>{20, 18, 7, 2}));
  ASSERT_EQ(info.spacing_size(), 3);
  EXPECT_NEAR(info.spacing(2), 2.5, 1e-12);
  EXPECT_EQ(info.dtype(), "uint16");
  EXPECT_EQ(info.bits_stored(), 12);
  EXPECT_EQ(info.modality(), "MR");
  EXPECT_EQ(info.min(), s.StoredRange().first);
  EXPECT_EQ(info.max(), s.StoredRange().second);
  EXPECT_EQ(info.original_bytes(), s.TotalBytes());
  ASSERT_EQ(info.encodings_size(), 1);
  EXPECT_EQ(info.encodings(0).codec(), v1::CODEC_ORIGINAL);
  EXPECT_GT(info.encodings(0).bytes(), s.TotalBytes());

  v1::StudyInfo got;
  ASSERT_TRUE(GetStudy(info.study_id(), &got).ok());
  EXPECT_TRUE(google::protobuf::util::MessageDifferencer::Equals(got, info)) << got.DebugString();
  auto loaded = store_->LoadOriginal(info.study_id());
  ASSERT_TRUE(loaded.ok()) << loaded.status();
  testing::ExpectSameVoxels(s, *loaded);

  // A display name replaces the path.
  v1::StudyInfo named;
  ASSERT_TRUE(Ingest(path, &named, "knee, left").ok());
  EXPECT_EQ(named.name(), "knee, left");
  EXPECT_NE(named.study_id(), info.study_id());
}

TEST_F(ServiceTest, IngestSharedDicomSeries) {
  VOXCAST_REQUIRE_SHARED_DATA(data);
  const std::string path = data + "/mr_fmri4d_ge_epi/dicom";
  if (!fs::is_directory(path)) GTEST_SKIP() << path << " is absent from the shared data";
  v1::StudyInfo info;
  grpc::Status st = Ingest(path, &info);
  ASSERT_TRUE(st.ok()) << st.error_message();
  EXPECT_EQ(std::vector<int64_t>(info.dims().begin(), info.dims().end()), (std::vector<int64_t>{64, 64, 8, 16}));
  EXPECT_EQ(info.modality(), "MR");
  EXPECT_EQ(info.original_bytes(), 64u * 64 * 8 * 16 * 2);
  auto loaded = store_->LoadOriginal(info.study_id());
  ASSERT_TRUE(loaded.ok()) << loaded.status();
  EXPECT_EQ(loaded->dims(), (Dims{64, 64, 8, 16}));
}

TEST_F(ServiceTest, UploadGivesTheVoxelsIngestGives) {
  const Study s = Phantom({24, 20, 6, 3}, 2);
  // One attached NRRD file, in chunks smaller than the file.
  const std::string nrrd = tmp_.path() + "/one.nrrd";
  ASSERT_TRUE(WriteNrrd(s, nrrd).ok());
  v1::StudyInfo ingested, uploaded;
  ASSERT_TRUE(Ingest(nrrd, &ingested).ok());
  grpc::Status st = UploadChunks(AsChunks({{"one.nrrd", testing::ReadBytes(nrrd)}}, 1000, "uploaded nrrd"), &uploaded);
  ASSERT_TRUE(st.ok()) << st.error_message();
  EXPECT_EQ(uploaded.name(), "uploaded nrrd");
  EXPECT_EQ(uploaded.min(), ingested.min());
  EXPECT_EQ(uploaded.max(), ingested.max());
  auto a = store_->LoadOriginal(ingested.study_id());
  auto b = store_->LoadOriginal(uploaded.study_id());
  ASSERT_TRUE(a.ok() && b.ok());
  testing::ExpectSameVoxels(*a, *b);
  testing::ExpectSameVoxels(s, *b);

  // A detached header and its data file: the header is what gets loaded.
  const std::string nhdr = tmp_.path() + "/two.nhdr";
  ASSERT_TRUE(WriteNrrd(s, nhdr, {.detached = true}).ok());
  v1::StudyInfo detached;
  st = UploadChunks(AsChunks({{"d/two.raw", testing::ReadBytes(tmp_.path() + "/two.raw")}, {"d/two.nhdr", testing::ReadBytes(nhdr)}},
                             4096),
                    &detached);
  ASSERT_TRUE(st.ok()) << st.error_message();
  auto c = store_->LoadOriginal(detached.study_id());
  ASSERT_TRUE(c.ok());
  testing::ExpectSameVoxels(s, *c);

  // A DICOM series folder, ingested and uploaded.
  const std::string series = tmp_.path() + "/series";
  fs::create_directories(series);
  std::vector<std::pair<std::string, std::string>> files;
  for (int k = 0; k < 5; ++k) {
    testing::SyntheticSlice sl;
    sl.rows = 12;
    sl.cols = 16;
    sl.bits_stored = 12;
    sl.modality = "CT";
    sl.position = {0, 0, 2.0 * k};
    sl.instance_number = k + 1;
    for (int i = 0; i < sl.rows * sl.cols; ++i) sl.pixels.push_back((i * 37 + k * 101) % 4000);
    const std::string p = absl::StrCat(series, "/IM", k + 1, ".dcm");
    ASSERT_TRUE(testing::WriteDicomSlice(sl, p).ok());
    files.push_back({absl::StrCat("./series/IM", k + 1, ".dcm"), testing::ReadBytes(p)});
  }
  v1::StudyInfo dicom_ingested, dicom_uploaded;
  st = Ingest(series, &dicom_ingested);
  ASSERT_TRUE(st.ok()) << st.error_message();
  st = UploadChunks(AsChunks(files, 333), &dicom_uploaded);
  ASSERT_TRUE(st.ok()) << st.error_message();
  EXPECT_EQ(std::vector<int64_t>(dicom_uploaded.dims().begin(), dicom_uploaded.dims().end()),
            (std::vector<int64_t>{16, 12, 5, 1}));
  EXPECT_EQ(dicom_uploaded.modality(), "CT");
  auto d1 = store_->LoadOriginal(dicom_ingested.study_id());
  auto d2 = store_->LoadOriginal(dicom_uploaded.study_id());
  ASSERT_TRUE(d1.ok() && d2.ok());
  testing::ExpectSameVoxels(*d1, *d2);

  // Every upload's scratch folder is gone.
  EXPECT_TRUE(!fs::exists(store_->root() + "/uploads") || fs::is_empty(store_->root() + "/uploads"));
}

TEST_F(ServiceTest, BadIngestPathsAreNamed) {
  v1::StudyInfo info;
  const std::string missing = tmp_.path() + "/no/such/scan.nrrd";
  grpc::Status st = Ingest(missing, &info);
  EXPECT_EQ(st.error_code(), grpc::StatusCode::NOT_FOUND);
  EXPECT_TRUE(absl::StrContains(st.error_message(), missing)) << st.error_message();

  const std::string junk = tmp_.path() + "/junk.nrrd";
  testing::WriteBytes(junk, "NRRD0004\nthis is not a header\n\n");
  st = Ingest(junk, &info);
  EXPECT_EQ(st.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_TRUE(absl::StrContains(st.error_message(), junk)) << st.error_message();

  st = Ingest("", &info);
  EXPECT_EQ(st.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_TRUE(store_->List()->empty());
}

TEST_F(ServiceTest, PacsIngestReachesOnlyAllowedHosts) {
  auto pacs = [&](const std::string& url) {
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + seconds(20));
    v1::IngestRequest req;
    req.set_pacs_url(url);
    req.set_study_uid("1.2.3");
    v1::StudyInfo info;
    return study_stub_->Ingest(&ctx, req, &info);
  };
  // By default no PACS may be reached: a client cannot point the server at a host.
  grpc::Status st = pacs("http://user:secret@127.0.0.1:1/dicom-web");
  EXPECT_EQ(st.error_code(), grpc::StatusCode::PERMISSION_DENIED) << st.error_message();
  EXPECT_TRUE(absl::StrContains(st.error_message(), "--pacs-allow")) << st.error_message();
  EXPECT_FALSE(absl::StrContains(st.error_message(), "secret")) << st.error_message();
  studies_->set_pacs_allowlist({"10.*", "127.0.0.1:2"});
  EXPECT_EQ(pacs("http://127.0.0.1:1/dicom-web").error_code(), grpc::StatusCode::PERMISSION_DENIED) << "wrong port";
  EXPECT_EQ(pacs("dicom://ORTHANC@localhost:2").error_code(), grpc::StatusCode::PERMISSION_DENIED) << "other host";
  // Allowed: the server tries, and nothing listens there.
  studies_->set_pacs_allowlist({"127.0.0.*:1", "LOCALHOST"});
  EXPECT_EQ(pacs("http://127.0.0.1:1/dicom-web").error_code(), grpc::StatusCode::UNAVAILABLE);
  EXPECT_EQ(pacs("dicom://ORTHANC@localhost:1").error_code(), grpc::StatusCode::UNAVAILABLE);
  EXPECT_TRUE(store_->List()->empty());
}

TEST_F(ServiceTest, BadUploadsAreRefusedAndLeaveNothing) {
  const Study s = Phantom({8, 8, 4, 1}, 3);
  const std::string nrrd = tmp_.path() + "/s.nrrd";
  ASSERT_TRUE(WriteNrrd(s, nrrd).ok());
  const std::string bytes = testing::ReadBytes(nrrd);
  v1::StudyInfo info;
  struct Case {
    std::string what;
    std::vector<v1::UploadChunk> chunks;
    grpc::StatusCode code;
    std::string mentions;
  };
  std::vector<Case> cases;
  cases.push_back({"dot-dot", AsChunks({{"a/../../etc/passwd", bytes}}, 4096), grpc::StatusCode::INVALID_ARGUMENT, ".."});
  cases.push_back({"absolute", AsChunks({{"/tmp/x.nrrd", bytes}}, 4096), grpc::StatusCode::INVALID_ARGUMENT, "/tmp/x.nrrd"});
  {
    auto c = AsChunks({{"short.nrrd", bytes}}, 4096);
    c[0].mutable_file()->set_size(bytes.size() + 10);  // promises more than it sends
    cases.push_back({"short", c, grpc::StatusCode::INVALID_ARGUMENT, "short.nrrd"});
  }
  {
    auto c = AsChunks({{"long.nrrd", bytes}}, 4096);
    c[0].mutable_file()->set_size(bytes.size() - 10);  // sends more than it promised
    cases.push_back({"long", c, grpc::StatusCode::INVALID_ARGUMENT, "long.nrrd"});
  }
  {
    v1::UploadChunk d;
    d.set_data("orphan bytes");
    cases.push_back({"data first", {d}, grpc::StatusCode::INVALID_ARGUMENT, "data"});
  }
  {
    v1::UploadChunk h;
    h.mutable_file()->set_relative_path("huge.bin");
    h.mutable_file()->set_size((uint64_t{4} << 30) + 1);
    cases.push_back({"over 4 GiB", {h}, grpc::StatusCode::RESOURCE_EXHAUSTED, "GiB"});
  }
  cases.push_back({"twice", AsChunks({{"a.nrrd", bytes}, {"./a.nrrd", bytes}}, 4096), grpc::StatusCode::INVALID_ARGUMENT,
                   "a.nrrd"});
  cases.push_back({"not a volume", AsChunks({{"notes.txt", "hello"}}, 4096), grpc::StatusCode::INVALID_ARGUMENT,
                   "notes.txt"});
  cases.push_back({"empty", {}, grpc::StatusCode::INVALID_ARGUMENT, "no files"});
  for (const Case& c : cases) {
    grpc::Status st = UploadChunks(c.chunks, &info);
    EXPECT_EQ(st.error_code(), c.code) << c.what << ": " << st.error_message();
    EXPECT_TRUE(absl::StrContains(st.error_message(), c.mentions)) << c.what << ": " << st.error_message();
    EXPECT_FALSE(absl::StrContains(st.error_message(), store_->root() + "/uploads")) << st.error_message();
  }
  EXPECT_FALSE(fs::exists("/tmp/x.nrrd") && testing::ReadBytes("/tmp/x.nrrd") == bytes);
  EXPECT_TRUE(store_->List()->empty());
  EXPECT_TRUE(!fs::exists(store_->root() + "/uploads") || fs::is_empty(store_->root() + "/uploads"));
}

TEST_F(ServiceTest, DeleteThenGetIsNotFound) {
  const std::string path = tmp_.path() + "/d.nrrd";
  ASSERT_TRUE(WriteNrrd(Phantom({6, 6, 3, 1}, 4), path).ok());
  v1::StudyInfo info;
  ASSERT_TRUE(Ingest(path, &info).ok());
  {
    grpc::ClientContext ctx;
    SetDeadline(ctx);
    v1::DeleteStudyRequest req;
    req.set_study_id(info.study_id());
    v1::DeleteStudyResponse resp;
    ASSERT_TRUE(study_stub_->DeleteStudy(&ctx, req, &resp).ok());
  }
  v1::StudyInfo got;
  grpc::Status st = GetStudy(info.study_id(), &got);
  EXPECT_EQ(st.error_code(), grpc::StatusCode::NOT_FOUND);
  EXPECT_TRUE(absl::StrContains(st.error_message(), info.study_id())) << st.error_message();
  {
    grpc::ClientContext ctx;
    SetDeadline(ctx);
    v1::DeleteStudyRequest req;
    req.set_study_id(info.study_id());
    v1::DeleteStudyResponse resp;
    EXPECT_EQ(study_stub_->DeleteStudy(&ctx, req, &resp).error_code(), grpc::StatusCode::NOT_FOUND);
  }
  EXPECT_FALSE(fs::exists(store_->root() + "/studies/" + info.study_id()));
}

TEST_F(ServiceTest, ListStudiesPages) {
  std::vector<std::string> ids;
  for (int i = 0; i < 7; ++i) {
    auto s = store_->Add(Phantom({4, 4, 2, 1}, 50 + i), absl::StrCat("s", i));
    ASSERT_TRUE(s.ok());
    ids.push_back(s->id);
  }
  auto list = [&](int size, const std::string& token, v1::ListStudiesResponse* out) {
    grpc::ClientContext ctx;
    SetDeadline(ctx);
    v1::ListStudiesRequest req;
    req.set_page_size(size);
    req.set_page_token(token);
    return study_stub_->ListStudies(&ctx, req, out);
  };
  v1::ListStudiesResponse all;
  ASSERT_TRUE(list(0, "", &all).ok());
  ASSERT_EQ(all.studies_size(), 7);
  EXPECT_TRUE(all.next_page_token().empty());
  for (int i = 0; i < 7; ++i) EXPECT_EQ(all.studies(i).study_id(), ids[i]);

  // Pages of 3: 3, then (after the last one shown is deleted) the rest, without repeats.
  std::vector<std::string> seen;
  v1::ListStudiesResponse p1;
  ASSERT_TRUE(list(3, "", &p1).ok());
  ASSERT_EQ(p1.studies_size(), 3);
  ASSERT_FALSE(p1.next_page_token().empty());
  for (const auto& s : p1.studies()) seen.push_back(s.study_id());
  ASSERT_TRUE(store_->Delete(ids[2]).ok());
  std::string token = p1.next_page_token();
  while (!token.empty()) {
    v1::ListStudiesResponse p;
    ASSERT_TRUE(list(3, token, &p).ok());
    ASSERT_GT(p.studies_size(), 0);
    for (const auto& s : p.studies()) seen.push_back(s.study_id());
    token = p.next_page_token();
    ASSERT_LE(seen.size(), 7u);
  }
  EXPECT_EQ(seen, ids);

  v1::ListStudiesResponse bad;
  EXPECT_EQ(list(2, "garbage", &bad).error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_EQ(list(-1, "", &bad).error_code(), grpc::StatusCode::INVALID_ARGUMENT);
}

// Submits an encode, watches it to the end, and checks the stored file against encoding
// the same study directly with the same options.
class EncodeJobTest : public ServiceTest {
 protected:
  void RunAndCheck(v1::Codec codec, const std::map<std::string, std::string>& params) {
    auto stored = store_->Add(Phantom({40, 36, 20, 3}, 7), "phantom 4-D");
    ASSERT_TRUE(stored.ok()) << stored.status();
    const std::string id = stored->id;
    v1::Job job;
    grpc::Status st = Submit(id, codec, params, &job);
    ASSERT_TRUE(st.ok()) << st.error_message();
    EXPECT_EQ(job.job_id().size(), 16u);
    EXPECT_EQ(job.study_id(), id);
    EXPECT_EQ(job.codec(), codec);
    EXPECT_EQ(job.params_size(), static_cast<int>(params.size()));
    EXPECT_TRUE(job.state() == v1::JOB_QUEUED || job.state() == v1::JOB_RUNNING) << job.state();
    EXPECT_GT(job.submitted_unix_ms(), 0);

    Watched w = Watch(job.job_id(), seconds(120));
    ASSERT_TRUE(w.status.ok()) << w.status.error_message();
    ASSERT_FALSE(w.jobs.empty());
    double last = -1;
    for (const v1::Job& j : w.jobs) {
      EXPECT_GE(j.percent(), last);
      EXPECT_LE(j.percent(), 100);
      EXPECT_LE(j.bytes_in(), stored->original_bytes);
      last = j.percent();
    }
    for (size_t i = 0; i + 1 < w.jobs.size(); ++i) EXPECT_FALSE(IsFinal(w.jobs[i].state()));
    const v1::Job& end = w.jobs.back();
    ASSERT_EQ(end.state(), v1::JOB_SUCCEEDED) << end.error();
    EXPECT_EQ(end.percent(), 100);
    EXPECT_EQ(end.bytes_in(), stored->original_bytes);
    EXPECT_EQ(end.bytes_out(), end.result().bytes());
    EXPECT_GT(end.finished_unix_ms(), 0);
    EXPECT_TRUE(end.error().empty());
    EXPECT_EQ(end.result().codec(), codec);
    EXPECT_GT(end.result().bytes(), 0u);

    v1::StudyInfo info;
    ASSERT_TRUE(GetStudy(id, &info).ok());
    ASSERT_EQ(info.encodings_size(), 2);
    EXPECT_EQ(info.encodings(0).codec(), v1::CODEC_ORIGINAL);
    const v1::Encoding& e = info.encodings(1);
    EXPECT_EQ(e.codec(), codec);
    EXPECT_TRUE(google::protobuf::util::MessageDifferencer::Equals(e, end.result()))
        << e.DebugString() << " vs " << end.result().DebugString();
    const std::map<std::string, std::string> got_params(e.params().begin(), e.params().end());
    EXPECT_EQ(got_params, params);

    // The same encode, done here with the CLI's parser, gives the same file.
    auto again = store_->Get(id);
    ASSERT_TRUE(again.ok());
    const StoredEncoding* se = again->Find(codec == v1::CODEC_ESW ? StoredCodec::kEsw : StoredCodec::kKeyBlock);
    ASSERT_NE(se, nullptr);
    const std::string file = testing::ReadBytes(se->path);
    EXPECT_EQ(file.size(), e.bytes());
    EXPECT_DOUBLE_EQ(e.compression_ratio(), static_cast<double>(info.original_bytes()) / e.bytes());
    auto original = store_->LoadOriginal(id);
    ASSERT_TRUE(original.ok());
    CliArgs args;
    for (const auto& [k, v] : params) args.options[k] = v;
    std::string direct;
    absl::StatusOr<Study> from_file, from_direct;
    if (codec == v1::CODEC_ESW) {
      auto o = ParseEswOptions(args);
      ASSERT_TRUE(o.ok());
      ASSERT_TRUE(o->motion);  // 4-D: motion compensation, as `encode --codec esw` does
      ASSERT_TRUE(esw::EncodeEsw(*original, *o, direct).ok());
      auto r1 = esw::EswReader::OpenFile(se->path);
      auto r2 = esw::EswReader::Open(container::MemorySource(direct));
      ASSERT_TRUE(r1.ok() && r2.ok());
      EXPECT_EQ((*r1)->index().frames[1].kind, esw::FrameKind::kPredicted);
      from_file = (*r1)->DecodeAll();
      from_direct = (*r2)->DecodeAll();
    } else {
      auto o = ParseKeyBlockOptions(args);
      ASSERT_TRUE(o.ok());
      ASSERT_TRUE(keyblock::EncodeKeyBlock(*original, *o, direct).ok());
      auto r1 = keyblock::KeyBlockReader::OpenFile(se->path);
      auto r2 = keyblock::KeyBlockReader::Open(container::MemorySource(direct));
      ASSERT_TRUE(r1.ok() && r2.ok());
      from_file = (*r1)->DecodeAll();
      from_direct = (*r2)->DecodeAll();
    }
    EXPECT_TRUE(file == direct) << "stored " << file.size() << " bytes, direct " << direct.size();
    ASSERT_TRUE(from_file.ok() && from_direct.ok());
    testing::ExpectSameVoxels(*from_direct, *from_file);
    auto err = CompareStudies(*original, *from_file);
    ASSERT_TRUE(err.ok());
    EXPECT_GT(err->total.max_abs_err, 0);  // lossy at these settings: the numbers mean something
    EXPECT_DOUBLE_EQ(e.psnr_range_db(), err->total.psnr_range_db);
    EXPECT_DOUBLE_EQ(e.max_abs_err(), err->total.max_abs_err);
    EXPECT_DOUBLE_EQ(end.psnr_range_db(), err->total.psnr_range_db);

    // The job kept the new file's brick range table beside it: the ranges of its decoded
    // voxels, so a first render needs no full decode.
    const std::string table_path = store_->objects().LocalPath(BrickRangesKey(again->id, *se));
    const std::string table = testing::ReadBytes(table_path);
    auto parsed = BrickRangeTable::Parse(table, table_path, from_file->dims());
    ASSERT_TRUE(parsed.ok()) << parsed.status();
    StudyBrickSource cut(*from_file);
    for (int64_t t = 0; t < from_file->dims().t; ++t) {
      const auto want = cut.Ranges(t).value();
      ASSERT_EQ(parsed->frames[t].size(), want.size());
      for (size_t b = 0; b < want.size(); ++b) {
        EXPECT_EQ(parsed->frames[t][b].min, want[b].min);
        EXPECT_EQ(parsed->frames[t][b].max, want[b].max);
      }
    }
  }
};

TEST_F(EncodeJobTest, EswJobStoresWhatTheCliWouldWrite) {
  RunAndCheck(v1::CODEC_ESW, {{"codebook-bits", "8"}, {"theta2", "200"}});
}

TEST_F(EncodeJobTest, KeyBlockJobStoresWhatTheCliWouldWrite) {
  RunAndCheck(v1::CODEC_KEYBLOCK, {{"dthres", "0.1"}, {"block", "8x8x4"}});
}

TEST_F(ServiceTest, BadEncodeRequestsAreRefusedBeforeQueueing) {
  auto stored = store_->Add(Phantom({8, 8, 4, 2}, 8), "small");
  ASSERT_TRUE(stored.ok());
  const std::string id = stored->id;
  struct Case {
    v1::Codec codec;
    std::map<std::string, std::string> params;
    std::string mentions;
  };
  const std::vector<Case> cases = {
      {v1::CODEC_KEYBLOCK, {{"dthres", "abc"}}, "dthres"},
      {v1::CODEC_KEYBLOCK, {{"nonsense", "1"}}, "nonsense"},
      {v1::CODEC_ESW, {{"nonsense", "1"}}, "nonsense"},
      {v1::CODEC_ESW, {{"codebook-bits", "40"}}, "codebook-bits"},
      {v1::CODEC_ESW, {{"compact", "yes"}}, "compact"},
      {v1::CODEC_ESW, {{"dthres", "0.1"}}, "dthres"},  // a KeyBlock flag
      {v1::CODEC_KEYBLOCK, {{"block", "16x16"}}, "block"},
      {v1::CODEC_ORIGINAL, {}, "CODEC_ORIGINAL"},
      {v1::CODEC_UNSPECIFIED, {}, "CODEC_UNSPECIFIED"},
  };
  for (const Case& c : cases) {
    v1::Job job;
    grpc::Status st = Submit(id, c.codec, c.params, &job);
    EXPECT_EQ(st.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << c.mentions << ": " << st.error_message();
    EXPECT_TRUE(absl::StrContains(st.error_message(), c.mentions)) << st.error_message();
  }
  v1::Job job;
  grpc::Status st = Submit("0123456789abcdef", v1::CODEC_ESW, {}, &job);
  EXPECT_EQ(st.error_code(), grpc::StatusCode::NOT_FOUND);
  EXPECT_EQ(jobs_->JobCount(), 0u);
  // A switch with "" is fine.
  st = Submit(id, v1::CODEC_ESW, {{"no-motion", ""}, {"gop", "2"}}, &job);
  EXPECT_TRUE(st.ok()) << st.error_message();
  EXPECT_EQ(jobs_->JobCount(), 1u);

  // Unknown jobs.
  v1::Job j;
  EXPECT_EQ(GetJob("nope", &j).error_code(), grpc::StatusCode::NOT_FOUND);
  EXPECT_EQ(CancelJob("nope", &j).error_code(), grpc::StatusCode::NOT_FOUND);
  EXPECT_EQ(Watch("nope", seconds(10)).status.error_code(), grpc::StatusCode::NOT_FOUND);
}

TEST_F(ServiceTest, CancelAndDeadlines) {
  // Big enough that the ESW encode takes a while (seconds; its first progress report comes
  // after the first frame).
  auto big = store_->Add(Phantom({192, 192, 64, 4}, 9), "big");
  ASSERT_TRUE(big.ok()) << big.status();
  const std::string id = big->id;
  v1::Job running, queued, queued2;
  ASSERT_TRUE(Submit(id, v1::CODEC_ESW, {}, &running).ok());
  // One worker: these wait behind the first.
  ASSERT_TRUE(Submit(id, v1::CODEC_KEYBLOCK, {}, &queued).ok());
  ASSERT_TRUE(Submit(id, v1::CODEC_KEYBLOCK, {{"dthres", "0.5"}}, &queued2).ok());
  v1::Job now = WaitForState(running.job_id(), v1::JOB_RUNNING, seconds(30));
  ASSERT_EQ(now.state(), v1::JOB_RUNNING) << now.error();

  // A watch with a short deadline on a job that cannot end meanwhile: DEADLINE_EXCEEDED,
  // promptly, after the job's current state.
  Watched w = Watch(queued.job_id(), milliseconds(300));
  EXPECT_EQ(w.status.error_code(), grpc::StatusCode::DEADLINE_EXCEEDED) << w.status.error_message();
  EXPECT_LT(w.seconds, 5.0);
  ASSERT_FALSE(w.jobs.empty());
  EXPECT_EQ(w.jobs[0].state(), v1::JOB_QUEUED);

  // Queued jobs end at once.
  for (const v1::Job* q : {&queued, &queued2}) {
    v1::Job c;
    ASSERT_TRUE(CancelJob(q->job_id(), &c).ok());
    EXPECT_EQ(c.state(), v1::JOB_CANCELLED);
    EXPECT_GT(c.finished_unix_ms(), 0);
    Watched wq = Watch(q->job_id(), seconds(10));
    ASSERT_TRUE(wq.status.ok()) << wq.status.error_message();
    ASSERT_EQ(wq.jobs.size(), 1u);
    EXPECT_EQ(wq.jobs[0].state(), v1::JOB_CANCELLED);
  }

  // The running job stops at the encoder's next progress report and stores nothing.
  ASSERT_TRUE(GetJob(running.job_id(), &now).ok());
  ASSERT_EQ(now.state(), v1::JOB_RUNNING) << "the job ended before it could be cancelled: " << now.error();
  v1::Job c;
  ASSERT_TRUE(CancelJob(running.job_id(), &c).ok());
  Watched end = Watch(running.job_id(), seconds(60));
  ASSERT_TRUE(end.status.ok()) << end.status.error_message();
  ASSERT_FALSE(end.jobs.empty());
  EXPECT_EQ(end.jobs.back().state(), v1::JOB_CANCELLED) << end.jobs.back().error();
  EXPECT_LT(end.jobs.back().percent(), 100);
  EXPECT_FALSE(end.jobs.back().has_result());
  EXPECT_GT(end.jobs.back().finished_unix_ms(), 0);
  v1::StudyInfo info;
  ASSERT_TRUE(GetStudy(id, &info).ok());
  EXPECT_EQ(info.encodings_size(), 1);
  EXPECT_FALSE(fs::exists(big->dir + "/esw.esw"));
  EXPECT_FALSE(fs::exists(big->dir + "/keyblock.kbk"));
  // Cancelling an ended job returns it as it is.
  ASSERT_TRUE(CancelJob(running.job_id(), &c).ok());
  EXPECT_EQ(c.state(), v1::JOB_CANCELLED);
  // The worker is free again: a small job runs to the end.
  auto small = store_->Add(Phantom({16, 16, 8, 2}, 10), "small");
  ASSERT_TRUE(small.ok());
  v1::Job j;
  ASSERT_TRUE(Submit(small->id, v1::CODEC_KEYBLOCK, {}, &j).ok());
  Watched ws = Watch(j.job_id(), seconds(60));
  ASSERT_TRUE(ws.status.ok()) << ws.status.error_message();
  EXPECT_EQ(ws.jobs.back().state(), v1::JOB_SUCCEEDED) << ws.jobs.back().error();
}

TEST(GrpcStatus, CodesAndMessagesCarryOver) {
  EXPECT_TRUE(ToGrpc(absl::OkStatus()).ok());
  const grpc::Status g = ToGrpc(absl::NotFoundError("study 'x' not found"));
  EXPECT_EQ(g.error_code(), grpc::StatusCode::NOT_FOUND);
  EXPECT_EQ(g.error_message(), "study 'x' not found");
  EXPECT_EQ(ToGrpc(absl::InvalidArgumentError("a")).error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_EQ(ToGrpc(absl::ResourceExhaustedError("a")).error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED);
  EXPECT_EQ(ToGrpc(absl::DataLossError("a")).error_code(), grpc::StatusCode::DATA_LOSS);
  EXPECT_EQ(ToGrpc(absl::UnauthenticatedError("a")).error_code(), grpc::StatusCode::UNAUTHENTICATED);
  for (int c = 1; c <= 16; ++c) {
    const absl::Status a(static_cast<absl::StatusCode>(c), "m");
    EXPECT_EQ(FromGrpcStatus(ToGrpc(a)), a) << c;
  }
}

}  // namespace
}  // namespace voxcast
