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
#include <functional>
#include <iterator>
#include <map>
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
#include "dcmtk/config/osconfig.h"
#include "dcmtk/dcmdata/dcdeftag.h"
#include "dcmtk/dcmdata/dcfilefo.h"
#include "server/render/image_io.h"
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

  // The server stops and its store closes; both start again over the same root.
  void Restart() {
    TearDown();
    SetUp();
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

  grpc::Status GetStudy(const std::string& id, v1::StudyInfo* out, bool want_thumbnail = false) {
    grpc::ClientContext ctx;
    SetDeadline(ctx);
    v1::GetStudyRequest req;
    req.set_study_id(id);
    req.set_want_thumbnail(want_thumbnail);
    return study_stub_->GetStudy(&ctx, req, out);
  }

  grpc::Status List(const v1::ListStudiesRequest& req, v1::ListStudiesResponse* out) {
    grpc::ClientContext ctx;
    SetDeadline(ctx);
    return study_stub_->ListStudies(&ctx, req, out);
  }

  // Every page of `req` at `page_size`: the ids in order.
  std::vector<std::string> ListAllPages(v1::ListStudiesRequest req, int page_size) {
    std::vector<std::string> ids;
    req.set_page_size(page_size);
    for (int pages = 0; pages < 100; ++pages) {
      v1::ListStudiesResponse resp;
      const grpc::Status st = List(req, &resp);
      EXPECT_TRUE(st.ok()) << st.error_message();
      if (!st.ok()) break;
      EXPECT_LE(resp.studies_size(), page_size);
      for (const auto& x : resp.studies()) ids.push_back(x.study_id());
      if (resp.next_page_token().empty()) break;
      req.set_page_token(resp.next_page_token());
    }
    return ids;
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

// ---- Identity, filters, re-ingest, thumbnails ------------------------------------------------

// An attribute of a DICOM file as DCMTK reads it (the expectation, independent of the
// loader), outer spaces trimmed.
std::string DicomText(const std::string& file, const DcmTagKey& tag) {
  DcmFileFormat ff;
  EXPECT_TRUE(ff.loadFile(file.c_str()).good()) << file;
  OFString v;
  ff.getDataset()->findAndGetOFStringArray(tag, v);
  const std::string s = v.c_str();
  const size_t a = s.find_first_not_of(' '), b = s.find_last_not_of(' ');
  return a == std::string::npos ? "" : s.substr(a, b - a + 1);
}

// The identity of a real series comes back from Ingest, Get and List as its files say, and
// after the server and its store restart; ingesting it again answers with the same study.
TEST_F(ServiceTest, RealSeriesIdentityRoundTripsThroughARestart) {
  VOXCAST_REQUIRE_SHARED_DATA(data);
  const std::string path = data + "/mr_epi4d_ge_brain/dicom";
  if (!fs::is_directory(path)) GTEST_SKIP() << path << " is absent from the shared data";
  std::string first_file;
  for (const auto& e : fs::directory_iterator(path)) {
    if (first_file.empty() || e.path().string() < first_file) first_file = e.path().string();
  }
  const std::map<std::string, std::string> want = {
      {"patient_id", DicomText(first_file, DCM_PatientID)},
      {"patient_name", DicomText(first_file, DCM_PatientName)},
      {"study_uid", DicomText(first_file, DCM_StudyInstanceUID)},
      {"series_uid", DicomText(first_file, DCM_SeriesInstanceUID)},
      {"study_date", DicomText(first_file, DCM_StudyDate)},
      {"study_time", DicomText(first_file, DCM_StudyTime)},
      {"study_description", DicomText(first_file, DCM_StudyDescription)},
      {"series_description", DicomText(first_file, DCM_SeriesDescription)},
      {"body_part_examined", DicomText(first_file, DCM_BodyPartExamined)},
      {"accession_number", DicomText(first_file, DCM_AccessionNumber)},
      {"modality", DicomText(first_file, DCM_Modality)}};
  ASSERT_FALSE(want.at("series_uid").empty());
  ASSERT_FALSE(want.at("patient_name").empty());
  ASSERT_EQ(want.at("study_date").size(), 8u);
  auto identity = [](const v1::StudyInfo& i) {
    return std::map<std::string, std::string>{
        {"patient_id", i.patient_id()},     {"patient_name", i.patient_name()},
        {"study_uid", i.study_uid()},       {"series_uid", i.series_uid()},
        {"study_date", i.study_date()},     {"study_time", i.study_time()},
        {"study_description", i.study_description()}, {"series_description", i.series_description()},
        {"body_part_examined", i.body_part_examined()}, {"accession_number", i.accession_number()},
        {"modality", i.modality()}};
  };
  v1::StudyInfo ingested;
  grpc::Status st = Ingest(path, &ingested);
  ASSERT_TRUE(st.ok()) << st.error_message();
  EXPECT_EQ(identity(ingested), want);
  EXPECT_FALSE(ingested.existing());
  v1::StudyInfo got;
  ASSERT_TRUE(GetStudy(ingested.study_id(), &got).ok());
  EXPECT_EQ(identity(got), want);

  Restart();
  v1::StudyInfo after;
  ASSERT_TRUE(GetStudy(ingested.study_id(), &after).ok());
  EXPECT_EQ(identity(after), want);
  v1::ListStudiesRequest by_series;
  by_series.set_patient_id(want.at("patient_id"));
  by_series.set_study_uid(want.at("study_uid"));
  by_series.set_modality(want.at("modality"));
  by_series.set_study_date_from(want.at("study_date"));
  by_series.set_study_date_to(want.at("study_date"));
  v1::ListStudiesResponse listed;
  ASSERT_TRUE(List(by_series, &listed).ok());
  ASSERT_EQ(listed.studies_size(), 1);
  EXPECT_EQ(identity(listed.studies(0)), want);
  EXPECT_TRUE(google::protobuf::util::MessageDifferencer::Equals(listed.studies(0), after));

  v1::StudyInfo again;
  ASSERT_TRUE(Ingest(path, &again, "again").ok());
  EXPECT_TRUE(again.existing());
  EXPECT_EQ(again.study_id(), ingested.study_id());
  EXPECT_EQ(store_->List()->size(), 1u);
}

// The files of a series stored already, ingested from a path or uploaded, are answered with
// that study, flagged, and leave nothing behind; the same series UID over other pixels is a
// study of its own.
TEST_F(ServiceTest, ReingestOfAStoredSeriesIsFlaggedAndStoresNothing) {
  auto write_series = [&](const std::string& dir, int salt) {
    fs::create_directories(dir);
    std::vector<std::pair<std::string, std::string>> files;
    for (int k = 0; k < 4; ++k) {
      testing::SyntheticSlice sl;
      sl.rows = 10;
      sl.cols = 14;
      sl.modality = "MR";
      sl.patient_name = "Re^Ingest";
      sl.study_date = "20240115";
      sl.position = {0, 0, 3.0 * k};
      sl.instance_number = k + 1;
      for (int i = 0; i < sl.rows * sl.cols; ++i) sl.pixels.push_back((i * 13 + k * 7 + salt) % 900);
      const std::string p = absl::StrCat(dir, "/IM", k + 1, ".dcm");
      EXPECT_TRUE(testing::WriteDicomSlice(sl, p).ok());
      files.push_back({absl::StrCat("s/IM", k + 1, ".dcm"), testing::ReadBytes(p)});
    }
    return files;
  };
  const auto files = write_series(tmp_.path() + "/series", 0);
  const std::string studies = store_->root() + "/studies";
  auto entries = [&] {
    size_t n = 0;
    for (auto it = fs::recursive_directory_iterator(studies); it != fs::recursive_directory_iterator(); ++it) ++n;
    return n;
  };
  v1::StudyInfo first, by_path, by_upload;
  ASSERT_TRUE(Ingest(tmp_.path() + "/series", &first).ok());
  EXPECT_FALSE(first.existing());
  EXPECT_EQ(first.patient_name(), "Re^Ingest");
  const size_t stored = entries();
  EXPECT_TRUE(fs::exists(studies + "/" + first.study_id() + "/derived/thumbnail.png"));

  grpc::Status st = Ingest(tmp_.path() + "/series", &by_path, "by path");
  ASSERT_TRUE(st.ok()) << st.error_message();
  EXPECT_TRUE(by_path.existing());
  EXPECT_EQ(by_path.study_id(), first.study_id());
  EXPECT_EQ(by_path.name(), first.name());
  st = UploadChunks(AsChunks(files, 500, "by upload"), &by_upload);
  ASSERT_TRUE(st.ok()) << st.error_message();
  EXPECT_TRUE(by_upload.existing());
  EXPECT_EQ(by_upload.study_id(), first.study_id());
  // The answer is the stored study's record, flagged.
  by_upload.clear_existing();
  EXPECT_TRUE(google::protobuf::util::MessageDifferencer::Equals(by_upload, first)) << by_upload.DebugString();
  EXPECT_EQ(store_->List()->size(), 1u);
  EXPECT_EQ(entries(), stored) << "no file was added under studies/";
  EXPECT_TRUE(!fs::exists(store_->root() + "/uploads") || fs::is_empty(store_->root() + "/uploads"));

  // Same SeriesInstanceUID, other pixels (a reconstruction run again): another study.
  const auto other = write_series(tmp_.path() + "/rerun", 1);
  v1::StudyInfo rerun;
  ASSERT_TRUE(UploadChunks(AsChunks(other, 500), &rerun).ok());
  EXPECT_FALSE(rerun.existing());
  EXPECT_NE(rerun.study_id(), first.study_id());
  EXPECT_EQ(rerun.series_uid(), first.series_uid());
  EXPECT_EQ(store_->List()->size(), 2u);
}

// ListStudies' filters over gRPC: each checked, combined, and with pages of a filtered list.
TEST_F(ServiceTest, ListStudiesFiltersAndPagesTogether) {
  std::vector<std::string> p1_ct;
  for (int i = 0; i < 9; ++i) {
    Study s = Phantom({4, 4, 2, 1}, 70 + i);
    s.patient_id = i % 3 == 2 ? "P2" : "P1";
    s.modality = i % 2 ? "MR" : "CT";
    s.study_uid = i < 5 ? "1.2.5" : "1.2.9";
    s.study_date = absl::StrCat("202401", 10 + i);  // 20240110 .. 20240118
    auto added = store_->Add(s, absl::StrCat("s", i));
    ASSERT_TRUE(added.ok()) << added.status();
    if (s.patient_id == "P1" && s.modality == "CT") p1_ct.push_back(added->id);
  }
  ASSERT_EQ(p1_ct.size(), 3u);  // i = 0, 4, 6
  v1::ListStudiesRequest f;
  f.set_patient_id("P1");
  f.set_modality("CT");
  for (int page : {1, 2, 3, 10}) EXPECT_EQ(ListAllPages(f, page), p1_ct) << "pages of " << page;
  // An inclusive date range and a study UID on top: i = 4 (20240114) and 6 (20240116).
  f.set_study_date_from("20240114");
  f.set_study_date_to("20240116");
  EXPECT_EQ(ListAllPages(f, 1), (std::vector<std::string>{p1_ct[1], p1_ct[2]}));
  f.set_study_uid("1.2.9");
  EXPECT_EQ(ListAllPages(f, 1), (std::vector<std::string>{p1_ct[2]}));
  f.set_study_uid("1.2.7");
  EXPECT_TRUE(ListAllPages(f, 5).empty());

  struct Bad {
    std::string field;
    std::function<void(v1::ListStudiesRequest&)> set;
  };
  const std::vector<Bad> bad = {
      {"study_date_from", [](auto& r) { r.set_study_date_from("2024-01-14"); }},
      {"study_date_to", [](auto& r) { r.set_study_date_to("20240230"); }},
      {"study_date_from", [](auto& r) {
         r.set_study_date_from("20240120");
         r.set_study_date_to("20240110");
       }},
      {"modality", [](auto& r) { r.set_modality("CT' OR 1=1 --"); }},
      {"modality", [](auto& r) { r.set_modality("ct"); }},
      {"study_uid", [](auto& r) { r.set_study_uid("1.2.x"); }},
      {"study_uid", [](auto& r) { r.set_study_uid(std::string(65, '1')); }},
      {"patient_id", [](auto& r) { r.set_patient_id("P1\n"); }},
      {"patient_id", [](auto& r) { r.set_patient_id(std::string(2000, 'p')); }},
  };
  for (const Bad& b : bad) {
    v1::ListStudiesRequest r;
    b.set(r);
    v1::ListStudiesResponse resp;
    const grpc::Status st = List(r, &resp);
    EXPECT_EQ(st.error_code(), grpc::StatusCode::INVALID_ARGUMENT) << b.field << ": " << st.error_message();
    EXPECT_TRUE(absl::StrContains(st.error_message(), b.field)) << st.error_message();
    EXPECT_LT(st.error_message().size(), 300u) << "a long value is not echoed";
  }
}

// The thumbnail as an independent reading of the contract (thumbnail.h) computes it from the
// stored original: slice z/2 of frame 0, the VOI LUT, the box filter. What comes from ingest
// is what a study without one gets made on request.
std::vector<uint8_t> ExpectedThumbnail(const Study& s, int* width, int* height) {
  const int64_t X = s.dims().x, Y = s.dims().y, z = s.dims().z / 2;
  std::vector<double> hu(static_cast<size_t>(X * Y));
  for (int64_t y = 0; y < Y; ++y)
    for (int64_t x = 0; x < X; ++x) hu[y * X + x] = s.StoredValue(x, y, z, 0) * s.rescale_slope + s.rescale_intercept;
  double centre = 50, window = 400;  // CT: the abdomen preset
  if (s.modality != "CT") {
    std::vector<double> sorted = hu;
    std::sort(sorted.begin(), sorted.end());
    const auto rank = [&](double q) { return static_cast<size_t>(std::ceil(q * sorted.size() - 1e-9)) - 1; };
    const double p1 = sorted[rank(0.01)], p99 = sorted[rank(0.99)];
    centre = (p1 + p99) / 2 + 0.5;
    window = p99 - p1 + 1;
  }
  std::vector<int> level(hu.size());
  for (size_t i = 0; i < hu.size(); ++i) {
    const double v = hu[i];
    if (v <= centre - 0.5 - (window - 1) / 2) level[i] = 0;
    else if (v > centre - 0.5 + (window - 1) / 2) level[i] = 255;
    else level[i] = static_cast<int>(std::floor(((v - (centre - 0.5)) / (window - 1) + 0.5) * 255 + 0.5));
  }
  const double scale = std::max(X, Y) > 128 ? 128.0 / std::max(X, Y) : 1.0;
  *width = std::max(1, static_cast<int>(std::lround(X * scale)));
  *height = std::max(1, static_cast<int>(std::lround(Y * scale)));
  std::vector<uint8_t> out;
  for (int j = 0; j < *height; ++j) {
    for (int i = 0; i < *width; ++i) {
      double sum = 0;
      int n = 0;
      for (int64_t y = j * Y / *height; y < (j + 1) * Y / *height; ++y) {
        for (int64_t x = i * X / *width; x < (i + 1) * X / *width; ++x, ++n) sum += level[y * X + x];
      }
      out.push_back(static_cast<uint8_t>(std::floor(sum / n + 0.5)));
    }
  }
  return out;
}

void ExpectThumbnailOf(const Study& s, const std::string& png, const std::string& what) {
  int w = 0, h = 0;
  const std::vector<uint8_t> want = ExpectedThumbnail(s, &w, &h);
  absl::StatusOr<Rgba8Image> got = DecodePng(png);
  ASSERT_TRUE(got.ok()) << what << ": " << got.status();
  ASSERT_EQ(got->width, w) << what;
  ASSERT_EQ(got->height, h) << what;
  EXPECT_LE(std::max(w, h), 128) << what;
  int differ = 0;
  for (size_t i = 0; i < want.size(); ++i) {
    const uint8_t* p = &got->rgba[4 * i];
    ASSERT_TRUE(p[0] == p[1] && p[1] == p[2] && p[3] == 255) << what << ": grey, opaque";
    differ += p[0] != want[i];
  }
  EXPECT_EQ(differ, 0) << what << ": pixels that differ from the windowed, box-filtered middle slice";
  // Not a blank picture: the window shows the slice.
  EXPECT_GT(*std::max_element(want.begin(), want.end()) - *std::min_element(want.begin(), want.end()), 50) << what;
}

TEST_F(ServiceTest, ThumbnailIsTheWindowedMiddleSliceBoxFiltered) {
  std::vector<std::pair<std::string, std::string>> inputs;  // what, path
  // Synthetic, of sizes that do not divide: CT through a rescale, MR by percentiles.
  for (const std::string modality : {"CT", "MR"}) {
    Study s = Study::Create({300, 190, 5, 2}, VoxelType::kI16).value();
    s.modality = modality;
    s.rescale_slope = 2;
    s.rescale_intercept = -1024;
    std::mt19937 rng(5);
    for (int64_t t = 0; t < 2; ++t) {
      auto f = s.Frame<int16_t>(t);
      for (int64_t z = 0; z < 5; ++z)
        for (int64_t y = 0; y < 190; ++y)
          for (int64_t x = 0; x < 300; ++x) {
            f[s.Index(x, y, z)] = static_cast<int16_t>(400 + 2 * x + y + 37 * z + 100 * t + rng() % 60);
          }
    }
    const std::string path = absl::StrCat(tmp_.path(), "/", modality, ".nrrd");
    ASSERT_TRUE(WriteNrrd(s, path).ok());
    inputs.push_back({modality + " 300x190", path});
  }
  if (auto data = testing::SharedDataDir()) {
    for (const char* name : {"ct_chest_lidc0314", "mr_asl4d_philips_3dpcasl"}) {
      const std::string path = *data + "/" + name + "/dicom";
      if (fs::is_directory(path)) inputs.push_back({name, path});
    }
  }
  for (const auto& [what, path] : inputs) {
    v1::StudyInfo info;
    grpc::Status st = Ingest(path, &info);
    ASSERT_TRUE(st.ok()) << what << ": " << st.error_message();
    EXPECT_TRUE(info.thumbnail_png().empty()) << "only when asked";
    v1::StudyInfo with;
    st = GetStudy(info.study_id(), &with, /*want_thumbnail=*/true);
    ASSERT_TRUE(st.ok()) << what << ": " << st.error_message();
    EXPECT_EQ(with.thumbnail_png(),
              testing::ReadBytes(store_->root() + "/studies/" + info.study_id() + "/derived/thumbnail.png"))
        << what << ": the one made at ingest";
    auto original = store_->LoadOriginal(info.study_id());
    ASSERT_TRUE(original.ok()) << original.status();
    ExpectThumbnailOf(*original, with.thumbnail_png(), what);
  }
  if (inputs.size() < 4) GTEST_SKIP() << "checked the synthetic studies only: no shared data";
}

// A study stored without a thumbnail (before they were made at ingest) gets one on its first
// request, kept for the next.
TEST_F(ServiceTest, MissingThumbnailIsMadeOnFirstRequestAndKept) {
  Study s = Phantom({40, 30, 6, 1}, 12);
  const std::string id = store_->Add(s, "old").value().id;
  const std::string kept = store_->root() + "/studies/" + id + "/derived/thumbnail.png";
  ASSERT_FALSE(fs::exists(kept));
  v1::StudyInfo plain, with;
  ASSERT_TRUE(GetStudy(id, &plain).ok());
  EXPECT_TRUE(plain.thumbnail_png().empty());
  ASSERT_FALSE(fs::exists(kept)) << "not made unless asked";
  grpc::Status st = GetStudy(id, &with, true);
  ASSERT_TRUE(st.ok()) << st.error_message();
  ASSERT_TRUE(fs::exists(kept));
  EXPECT_EQ(testing::ReadBytes(kept), with.thumbnail_png());
  ExpectThumbnailOf(s, with.thumbnail_png(), "made on request");
  v1::StudyInfo again;
  ASSERT_TRUE(GetStudy(id, &again, true).ok());
  EXPECT_EQ(again.thumbnail_png(), with.thumbnail_png());
  EXPECT_EQ(GetStudy("0123456789abcdef", &again, true).error_code(), grpc::StatusCode::NOT_FOUND);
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
