// Access control, audit and TLS (server/service/auth.h, docs/service.md "Security"): the
// tokens file parser, the decision table, and every RPC of every service on an in-process
// server on 127.0.0.1 with and without tokens. Every call carries a deadline.
#include "server/service/auth.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <map>
#include <regex>
#include <set>
#include <sstream>
#include <string>
#include <vector>

#include <google/protobuf/descriptor.h>
#include <grpcpp/grpcpp.h>
#include <grpcpp/support/sync_stream.h>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "client/lib/client.h"
#include "common/codec/esw/encoder.h"
#include "common/volume/nrrd.h"
#include "server/service/block_service.h"
#include "server/service/job_service.h"
#include "server/service/render_service.h"
#include "server/service/server_info_service.h"
#include "server/service/study_service.h"
#include "server/store/study_store.h"
#include "tests/testing/test_data.h"
#include "voxcast/v1/block.grpc.pb.h"
#include "voxcast/v1/job.grpc.pb.h"
#include "voxcast/v1/render.grpc.pb.h"
#include "voxcast/v1/server.grpc.pb.h"
#include "voxcast/v1/study.grpc.pb.h"

namespace voxcast {
namespace {

using std::chrono::seconds;
using testing::MakeTempDir;

// Writes `text` to `path` with exactly `mode` (whatever the umask).
void WriteWithMode(const std::string& path, const std::string& text, mode_t mode) {
  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0600);
  ASSERT_GE(fd, 0) << path;
  ASSERT_EQ(::write(fd, text.data(), text.size()), static_cast<ssize_t>(text.size()));
  ASSERT_EQ(::fchmod(fd, mode), 0);
  ::close(fd);
}

std::string Slurp(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

// ---------------------------------------------------------------------------------------
// The tokens file.

constexpr char kTokenA[] = "reader-token-for-a-0123456789";
constexpr char kTokenB[] = "reader-token-for-b-0123456789";

TEST(TokensFile, GoodFileWithCommentsBlankLinesAndTabsLoads) {
  const std::string text = absl::StrCat("# voxcast tokens\n\n", kTokenA, " reader a*\n   # indented comment\n", kTokenB,
                                        "\twriter\t[0-9]*  \n", "admin-token-0123456789 admin *\n\n");
  auto a = Authorizer::FromText(text, "tokens.txt");
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ((*a)->entries(), 3u);
  EXPECT_TRUE((*a)->enforcing());
}

TEST(TokensFile, MalformedEntriesNameTheFileAndLine) {
  struct Case {
    std::string text;
    int line;
    std::string mention;
  };
  const std::vector<Case> cases = {
      {"tooshort reader *\n", 1, "at least 16"},
      {"# comment\n\nreader-token-0123456789 reader\n", 3, "found 2 fields"},
      {"reader-token-0123456789\n", 1, "found 1 field"},
      {"reader-token-0123456789 reader * extra\n", 1, "unknown field 'extra'"},
      {"reader-token-0123456789 writer * studies=0\n", 1, "studies= takes a positive count"},
      {"reader-token-0123456789 writer * studies=x\n", 1, "studies="},
      {"reader-token-0123456789 writer * bytes=12Q\n", 1, "bytes="},
      {"reader-token-0123456789 writer * other-token-0123456789\n", 1, "-character field"},
      {"reader-token-0123456789 metrics abc\n", 1, "metrics entry"},
      {"reader-token-0123456789 owner *\n", 1, "unknown role 'owner'"},
      {"reader-token-0123456789 Reader *\n", 1, "unknown role 'Reader'"},
      {"admin-token-0123456789 admin abc*\n", 1, "admin"},
      {"same-token-0123456789 reader a\nother-token-0123456789 reader b\nsame-token-0123456789 writer *\n", 3,
       "duplicate token (first on line 1)"},
  };
  for (const Case& c : cases) {
    SCOPED_TRACE(c.text);
    auto a = Authorizer::FromText(c.text, "/etc/voxcast/tokens");
    ASSERT_FALSE(a.ok());
    EXPECT_EQ(a.status().code(), absl::StatusCode::kInvalidArgument);
    EXPECT_MENTIONS(a.status(), absl::StrCat("/etc/voxcast/tokens:", c.line, ": "));
    EXPECT_MENTIONS(a.status(), c.mention);
    // A message never quotes a token.
    for (absl::string_view t : {"tooshort", "reader-token-0123456789", "same-token-0123456789"}) {
      EXPECT_FALSE(absl::StrContains(a.status().message(), t)) << a.status();
    }
  }
  auto empty = Authorizer::FromText("# nothing\n\n", "t");
  ASSERT_FALSE(empty.ok());
  EXPECT_MENTIONS(empty.status(), "no token entries");
}

TEST(TokensFile, QuotasAndTheMetricsRole) {
  auto a = Authorizer::FromText(absl::StrCat(kTokenA, " writer * studies=3 bytes=2G\n", kTokenB,
                                             " writer * bytes=512M studies=1\n", "metrics-token-0123456789 metrics *\n",
                                             "admin-token-0123456789 admin *\n"),
                                "tokens");
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_TRUE((*a)->MayScrapeMetrics("metrics-token-0123456789"));
  EXPECT_TRUE((*a)->MayScrapeMetrics("admin-token-0123456789"));
  EXPECT_FALSE((*a)->MayScrapeMetrics(kTokenA)) << "a writer does not scrape";
  EXPECT_FALSE((*a)->MayScrapeMetrics("metrics-token-012345678"));
  EXPECT_FALSE((*a)->MayScrapeMetrics(""));
  // A metrics token reads nothing over gRPC but server info and health.
  const Principal m{"#3:x", Role::kMetrics, "*"};
  EXPECT_TRUE(Permit(m, Action::kServerInfo, std::nullopt).ok());
  for (Action act : {Action::kListStudies, Action::kReadStudy, Action::kWriteStudy, Action::kCreateStudy}) {
    EXPECT_EQ(Permit(m, act, "0123456789abcdef").code(), absl::StatusCode::kPermissionDenied);
  }
}

TEST(TokensFile, FileReadableByOthersIsRefused) {
  const std::string dir = MakeTempDir("tokens");
  const std::string text = absl::StrCat(kTokenA, " reader *\n");
  for (mode_t mode : {0644, 0640, 0604, 0660}) {
    SCOPED_TRACE(mode);
    WriteWithMode(dir + "/tokens", text, mode);
    auto a = Authorizer::FromFile(dir + "/tokens");
    ASSERT_FALSE(a.ok());
    EXPECT_EQ(a.status().code(), absl::StatusCode::kFailedPrecondition);
    EXPECT_MENTIONS(a.status(), "chmod 600");
    EXPECT_MENTIONS(a.status(), dir + "/tokens");
  }
  WriteWithMode(dir + "/tokens", text, 0600);
  auto ok = Authorizer::FromFile(dir + "/tokens");
  ASSERT_TRUE(ok.ok()) << ok.status();
  EXPECT_EQ((*ok)->entries(), 1u);
  WriteWithMode(dir + "/tokens", text, 0400);
  EXPECT_TRUE(Authorizer::FromFile(dir + "/tokens").ok());
  auto missing = Authorizer::FromFile(dir + "/absent");
  EXPECT_EQ(missing.status().code(), absl::StatusCode::kNotFound);
  // Line numbers come through FromFile too.
  WriteWithMode(dir + "/bad", absl::StrCat("# c\n", kTokenA, " reader *\nshort reader *\n"), 0600);
  auto bad = Authorizer::FromFile(dir + "/bad");
  ASSERT_FALSE(bad.ok());
  EXPECT_MENTIONS(bad.status(), dir + "/bad:3: ");
}

// ---------------------------------------------------------------------------------------
// Decisions.

TEST(Permit, RolesGlobsAndActionsAsATable) {
  const Principal reader_a{"#1:r", Role::kReader, "a*"};
  const Principal reader_all{"#2:r", Role::kReader, "*"};
  const Principal writer_abc{"#3:w", Role::kWriter, "a?c"};
  const Principal writer_all{"#4:w", Role::kWriter, "*"};
  const Principal admin{"#5:a", Role::kAdmin, "*"};
  struct Row {
    const Principal* p;
    Action action;
    std::optional<std::string> study;
    bool allowed;
  };
  const std::vector<Row> rows = {
      {&reader_a, Action::kServerInfo, std::nullopt, true},
      {&reader_a, Action::kListStudies, std::nullopt, true},
      {&reader_a, Action::kReadStudy, "abc", true},
      {&reader_a, Action::kReadStudy, "a", true},
      {&reader_a, Action::kReadStudy, "bac", false},
      {&reader_a, Action::kReadStudy, "", false},
      {&reader_a, Action::kReadStudy, std::nullopt, true},  // role only; the study comes later
      {&reader_a, Action::kWriteStudy, "abc", false},
      {&reader_a, Action::kWriteStudy, std::nullopt, false},
      {&reader_a, Action::kCreateStudy, std::nullopt, false},
      {&reader_all, Action::kReadStudy, "anything", true},
      {&reader_all, Action::kWriteStudy, "anything", false},
      {&reader_all, Action::kCreateStudy, std::nullopt, false},
      {&writer_abc, Action::kReadStudy, "abc", true},
      {&writer_abc, Action::kReadStudy, "axc", true},
      {&writer_abc, Action::kReadStudy, "abcd", false},
      {&writer_abc, Action::kWriteStudy, "abc", true},
      {&writer_abc, Action::kWriteStudy, "xbc", false},
      {&writer_abc, Action::kWriteStudy, std::nullopt, true},
      {&writer_abc, Action::kCreateStudy, std::nullopt, false},  // the new id is unknown: needs '*'
      {&writer_all, Action::kCreateStudy, std::nullopt, true},
      {&writer_all, Action::kWriteStudy, "x", true},
      {&admin, Action::kCreateStudy, std::nullopt, true},
      {&admin, Action::kWriteStudy, "x", true},
      {&admin, Action::kReadStudy, "y", true},
      {&admin, Action::kListStudies, std::nullopt, true},
  };
  for (const Row& r : rows) {
    SCOPED_TRACE(absl::StrCat(r.p->name, " ", RoleName(r.p->role), " '", r.p->glob, "' ", ActionName(r.action), " ",
                              r.study.value_or("(none)")));
    const std::optional<absl::string_view> study =
        r.study ? std::optional<absl::string_view>(*r.study) : std::nullopt;
    const absl::Status s = Permit(*r.p, r.action, study);
    EXPECT_EQ(s.ok(), r.allowed) << s;
    if (!r.allowed) {
      EXPECT_EQ(s.code(), absl::StatusCode::kPermissionDenied);
    }
  }
  // A denial names the study and the role needed.
  const absl::Status s = Permit(reader_a, Action::kWriteStudy, "abc");
  EXPECT_MENTIONS(s, "abc");
  EXPECT_MENTIONS(s, "writer");
  const absl::Status t = Permit(reader_a, Action::kReadStudy, "zzz");
  EXPECT_MENTIONS(t, "zzz");
  EXPECT_MENTIONS(t, "reader");
}

TEST(Permit, GlobsAreFnmatch) {
  EXPECT_TRUE(GlobMatches("*", "0123456789abcdef"));
  EXPECT_TRUE(GlobMatches("0123*", "0123456789abcdef"));
  EXPECT_TRUE(GlobMatches("01?3456789abcdef", "0123456789abcdef"));
  EXPECT_TRUE(GlobMatches("[0-3]*", "2abc"));
  EXPECT_FALSE(GlobMatches("[0-3]*", "4abc"));
  EXPECT_FALSE(GlobMatches("0123", "0123456789abcdef"));
  EXPECT_FALSE(GlobMatches("*", std::string("a\0b", 3)));
}

TEST(AuditLog, LineIsOneJsonObjectWithUtcMilliseconds) {
  AuditLog::Record r;
  r.principal = "#2:0a1b2c3d";
  r.peer = "ipv4:127.0.0.1:5555";
  r.method = "voxcast.v1.RenderService/Session";
  r.study_id = "abc\xff";  // not UTF-8: replaced, never thrown on
  r.outcome = grpc::StatusCode::PERMISSION_DENIED;
  r.frames = 3;
  const std::string line = AuditLog::Line(r, 1700000000123);
  EXPECT_EQ(line.find('\n'), std::string::npos);
  auto j = nlohmann::json::parse(line);
  EXPECT_EQ(j["time"], "2023-11-14T22:13:20.123Z");
  EXPECT_EQ(j["principal"], "#2:0a1b2c3d");
  EXPECT_EQ(j["peer"], "ipv4:127.0.0.1:5555");
  EXPECT_EQ(j["method"], "voxcast.v1.RenderService/Session");
  EXPECT_EQ(j["outcome"], "PERMISSION_DENIED");
  EXPECT_EQ(j["frames"], 3);
  EXPECT_FALSE(j.contains("job_id"));
}

// ---------------------------------------------------------------------------------------
// Every RPC of every service over gRPC.

constexpr char kReaderA[] = "tok-reader-a-5c1e0f2b7d";
constexpr char kReaderB[] = "tok-reader-b-93a4be60c1";
constexpr char kWriterA[] = "tok-writer-a-2f7d19e3a8";
constexpr char kWriterAll[] = "tok-writer-all-b84c0e6d";
constexpr char kAdmin[] = "tok-admin-all-7e21f0c955";
constexpr char kQuotaOne[] = "tok-writer-one-study-51c0a2";
constexpr char kWrongToken[] = "tok-not-in-the-file-000";

Study SmallStudy(int seed) {
  Study s = Study::Create({16, 16, 8, 2}, VoxelType::kU16).value();
  s.modality = "CT";
  for (int64_t t = 0; t < 2; ++t) {
    auto f = s.Frame<uint16_t>(t);
    for (int64_t i = 0; i < static_cast<int64_t>(f.size()); ++i) {
      f[i] = static_cast<uint16_t>(1000 + (i * (7 + seed) + 13 * t) % 1500);
    }
  }
  return s;
}

// Adds `token` as bearer metadata (none for "") and a deadline.
void Prepare(grpc::ClientContext& ctx, const std::string& token, seconds deadline = seconds(30)) {
  ctx.set_deadline(std::chrono::system_clock::now() + deadline);
  if (!token.empty()) ctx.AddMetadata("authorization", absl::StrCat("Bearer ", token));
}

class SecuredServerTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = MakeTempDir("auth");
    store_ = StudyStore::Open(dir_ + "/store").value();
    for (int i = 0; i < 2; ++i) {
      const Study s = SmallStudy(i);
      const std::string id = store_->Add(s, i == 0 ? "a" : "b").value().id;
      (i == 0 ? a_ : b_) = id;
      std::string bytes;
      ASSERT_TRUE(esw::EncodeEsw(s, esw::EswOptions{}, bytes).ok());
      StoredEncoding e;
      e.codec = StoredCodec::kEsw;
      ASSERT_TRUE(store_->AddEncoding(id, e, bytes).ok());
    }
    ASSERT_TRUE(WriteNrrd(SmallStudy(5), dir_ + "/new.nrrd").ok());
    // Entry numbers: 1 reader A, 2 reader B, 3 writer A, 4 writer *, 5 admin, 6 a writer of
    // one study at most.
    WriteWithMode(dir_ + "/tokens",
                  absl::StrCat("# test tokens\n", kReaderA, " reader ", a_, "\n", kReaderB, " reader ", b_.substr(0, 15),
                               "?\n\n", kWriterA, " writer ", a_, "\n", kWriterAll, " writer *\n", kAdmin, " admin *\n",
                               kQuotaOne, " writer * studies=1\n"),
                  0600);
    auth_ = Authorizer::FromFile(dir_ + "/tokens").value();
    auth_->set_audit_log(AuditLog::OpenFile(dir_ + "/audit.log").value());
    info_ = std::make_unique<ServerInfoServiceImpl>(auth_.get());
    health_ = std::make_unique<HealthServiceImpl>(auth_.get());
    studies_ = std::make_unique<StudyServiceImpl>(*store_, auth_.get());
    studies_->set_ingest_roots({CanonicalRoot(dir_).value()});
    jobs_ = std::make_unique<JobServiceImpl>(*store_, 1, auth_.get());
    blocks_ = std::make_unique<BlockServiceImpl>(*store_, BlockServiceOptions{}, auth_.get());
    RenderServiceOptions ro;
    ro.backend = "cpu";
    ro.cache_bytes = 16 << 20;
    render_ = std::make_unique<RenderServiceImpl>(*store_, ro, auth_.get());
    grpc::ServerBuilder b;
    int port = 0;
    b.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port);
    for (grpc::Service* s : std::initializer_list<grpc::Service*>{info_.get(), health_.get(), studies_.get(),
                                                                   jobs_.get(), blocks_.get(), render_.get()}) {
      b.RegisterService(s);
    }
    b.SetMaxReceiveMessageSize(kMaxMessageBytes);
    b.SetMaxSendMessageSize(kMaxMessageBytes);
    server_ = b.BuildAndStart();
    ASSERT_TRUE(server_);
    ASSERT_GT(port, 0);
    address_ = absl::StrCat("127.0.0.1:", port);
    grpc::ChannelArguments args;
    args.SetInt(GRPC_ARG_ENABLE_HTTP_PROXY, 0);
    args.SetMaxReceiveMessageSize(kMaxMessageBytes);
    channel_ = grpc::CreateCustomChannel(address_, grpc::InsecureChannelCredentials(), args);
    info_stub_ = v1::ServerInfoService::NewStub(channel_);
    study_stub_ = v1::StudyService::NewStub(channel_);
    job_stub_ = v1::JobService::NewStub(channel_);
    block_stub_ = v1::BlockService::NewStub(channel_);
    render_stub_ = v1::RenderService::NewStub(channel_);

    // A job on study A, run to its end, for GetJob, WatchJob and CancelJob.
    grpc::ClientContext ctx;
    Prepare(ctx, kAdmin);
    v1::SubmitEncodeRequest req;
    req.set_study_id(a_);
    req.set_codec(v1::CODEC_ESW);
    v1::Job job;
    const grpc::Status s = job_stub_->SubmitEncode(&ctx, req, &job);
    ASSERT_TRUE(s.ok()) << s.error_message();
    job_ = job.job_id();
    ASSERT_TRUE(WatchJob(kAdmin).ok());
  }

  void TearDown() override {
    if (jobs_) jobs_->Shutdown();
    if (server_) server_->Shutdown(std::chrono::system_clock::now() + seconds(2));
  }

  // --- One function per RPC: the call on study A (or A's job) with `token`.
  grpc::Status GetServerInfo(const std::string& token) {
    grpc::ClientContext ctx;
    Prepare(ctx, token);
    v1::ServerInfo resp;
    return info_stub_->GetServerInfo(&ctx, v1::GetServerInfoRequest(), &resp);
  }
  grpc::Status HealthCheck(const std::string& token) {
    VoxcastClient c(address_, ClientOptions{"", token});
    auto serving = c.Serving(seconds(30));
    if (!serving.ok()) return grpc::Status(static_cast<grpc::StatusCode>(serving.status().code()), "health");
    return *serving ? grpc::Status::OK : grpc::Status(grpc::StatusCode::UNKNOWN, "not serving");
  }
  // grpc.health.v1.Health/Watch by hand (no generated health stubs): the first status, then
  // the watcher leaves.
  grpc::Status HealthWatch(const std::string& token) {
    VoxcastClient c(address_, ClientOptions{"", token});
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + seconds(30));
    c.PrepareContext(ctx);
    grpc::Slice empty("", 0);
    grpc::ByteBuffer request(&empty, 1);
    std::unique_ptr<grpc::ClientReader<grpc::ByteBuffer>> reader(grpc::internal::ClientReaderFactory<grpc::ByteBuffer>::Create(
        c.channel().get(), grpc::internal::RpcMethod("/grpc.health.v1.Health/Watch", grpc::internal::RpcMethod::SERVER_STREAMING),
        &ctx, request));
    grpc::ByteBuffer first;
    if (!reader->Read(&first)) return reader->Finish();
    std::vector<grpc::Slice> slices;
    (void)first.Dump(&slices);
    std::string bytes;
    for (const auto& sl : slices) bytes.append(reinterpret_cast<const char*>(sl.begin()), sl.size());
    ctx.TryCancel();
    (void)reader->Finish();
    return bytes == std::string("\x08\x01", 2) ? grpc::Status::OK : grpc::Status(grpc::StatusCode::UNKNOWN, "not serving");
  }
  grpc::Status Ingest(const std::string& token, v1::StudyInfo* out = nullptr) {
    grpc::ClientContext ctx;
    Prepare(ctx, token);
    v1::IngestRequest req;
    req.set_path(dir_ + "/new.nrrd");
    v1::StudyInfo resp;
    return study_stub_->Ingest(&ctx, req, out ? out : &resp);
  }
  grpc::Status Upload(const std::string& token) {
    grpc::ClientContext ctx;
    Prepare(ctx, token);
    v1::StudyInfo resp;
    auto writer = study_stub_->Upload(&ctx, &resp);
    const std::string bytes = Slurp(dir_ + "/new.nrrd");
    v1::UploadChunk header;
    header.mutable_file()->set_relative_path("new.nrrd");
    header.mutable_file()->set_size(bytes.size());
    v1::UploadChunk data;
    data.set_data(bytes);
    if (writer->Write(header)) writer->Write(data);
    writer->WritesDone();
    return writer->Finish();
  }
  grpc::Status ListStudies(const std::string& token, std::vector<std::string>* ids = nullptr, int page_size = 0) {
    std::string page;
    for (int pages = 0; pages < 10; ++pages) {
      grpc::ClientContext ctx;
      Prepare(ctx, token);
      v1::ListStudiesRequest req;
      req.set_page_size(page_size);
      req.set_page_token(page);
      v1::ListStudiesResponse resp;
      grpc::Status s = study_stub_->ListStudies(&ctx, req, &resp);
      if (!s.ok()) return s;
      for (const auto& st : resp.studies()) {
        if (ids) ids->push_back(st.study_id());
      }
      if (resp.next_page_token().empty()) return s;
      page = resp.next_page_token();
    }
    return grpc::Status(grpc::StatusCode::INTERNAL, "more than 10 pages");
  }
  grpc::Status GetStudy(const std::string& token, const std::string& id = "") {
    grpc::ClientContext ctx;
    Prepare(ctx, token);
    v1::GetStudyRequest req;
    req.set_study_id(id.empty() ? a_ : id);
    v1::StudyInfo resp;
    return study_stub_->GetStudy(&ctx, req, &resp);
  }
  grpc::Status DeleteStudy(const std::string& token, const std::string& id = "") {
    grpc::ClientContext ctx;
    Prepare(ctx, token);
    v1::DeleteStudyRequest req;
    req.set_study_id(id.empty() ? a_ : id);
    v1::DeleteStudyResponse resp;
    return study_stub_->DeleteStudy(&ctx, req, &resp);
  }
  grpc::Status SubmitEncode(const std::string& token, const std::string& id = "") {
    grpc::ClientContext ctx;
    Prepare(ctx, token);
    v1::SubmitEncodeRequest req;
    req.set_study_id(id.empty() ? a_ : id);
    req.set_codec(v1::CODEC_ESW);
    v1::Job resp;
    return job_stub_->SubmitEncode(&ctx, req, &resp);
  }
  grpc::Status GetJob(const std::string& token) {
    grpc::ClientContext ctx;
    Prepare(ctx, token);
    v1::GetJobRequest req;
    req.set_job_id(job_);
    v1::Job resp;
    return job_stub_->GetJob(&ctx, req, &resp);
  }
  grpc::Status WatchJob(const std::string& token) {
    grpc::ClientContext ctx;
    Prepare(ctx, token, seconds(60));
    v1::WatchJobRequest req;
    req.set_job_id(job_);
    auto reader = job_stub_->WatchJob(&ctx, req);
    v1::Job j;
    while (reader->Read(&j)) {
    }
    return reader->Finish();
  }
  grpc::Status CancelJob(const std::string& token) {
    grpc::ClientContext ctx;
    Prepare(ctx, token);
    v1::CancelJobRequest req;
    req.set_job_id(job_);
    v1::Job resp;
    return job_stub_->CancelJob(&ctx, req, &resp);
  }
  grpc::Status GetLayout(const std::string& token) {
    grpc::ClientContext ctx;
    Prepare(ctx, token);
    v1::GetLayoutRequest req;
    req.set_study_id(a_);
    v1::Layout resp;
    return block_stub_->GetLayout(&ctx, req, &resp);
  }
  v1::GetBricksRequest BricksRequest() const {
    v1::GetBricksRequest req;
    req.set_study_id(a_);
    req.set_codec(v1::CODEC_ESW);
    req.set_frame(1);
    return req;
  }
  grpc::Status GetCodebooks(const std::string& token) {
    grpc::ClientContext ctx;
    Prepare(ctx, token);
    v1::Units resp;
    return block_stub_->GetCodebooks(&ctx, BricksRequest(), &resp);
  }
  grpc::Status GetBricks(const std::string& token) {
    grpc::ClientContext ctx;
    Prepare(ctx, token);
    auto reader = block_stub_->GetBricks(&ctx, BricksRequest());
    v1::Units u;
    while (reader->Read(&u)) {
    }
    return reader->Finish();
  }
  v1::RenderParams Params(const std::string& id = "") const {
    v1::RenderParams p;
    p.set_study_id(id.empty() ? a_ : id);
    p.set_codec(v1::CODEC_ORIGINAL);
    p.set_width(24);
    p.set_height(16);
    return p;
  }
  grpc::Status Render(const std::string& token) {
    grpc::ClientContext ctx;
    Prepare(ctx, token);
    v1::RenderedFrame resp;
    return render_stub_->Render(&ctx, Params(), &resp);
  }
  grpc::Status DesignTransferFunction(const std::string& token) {
    grpc::ClientContext ctx;
    Prepare(ctx, token);
    v1::DesignTfRequest req;
    req.set_study_id(a_);
    req.set_clusters(2);
    v1::DesignedTf resp;
    return render_stub_->DesignTransferFunction(&ctx, req, &resp);
  }
  grpc::Status ModelVessels(const std::string& token) {
    grpc::ClientContext ctx;
    Prepare(ctx, token);
    v1::ModelVesselsRequest req;
    req.set_study_id(a_);
    req.set_seed_lo(0);  // every voxel of one row: a vessel of one voxel's width
    req.set_seed_hi(3000);
    req.set_allowed_lo(0);
    req.set_allowed_hi(3000);
    req.set_min_voxels(1);
    for (int64_t v : {0, 3, 2, 15, 3, 2}) req.add_crop(v);
    v1::VesselTree resp;
    return render_stub_->ModelVessels(&ctx, req, &resp);
  }
  grpc::Status Measure(const std::string& token) {
    grpc::ClientContext ctx;
    Prepare(ctx, token);
    v1::MeasureRequest req;
    req.set_study_id(a_);
    for (double v : {0.0, 0.0, 0.0}) req.add_patient_points(v);
    v1::MeasureResult resp;
    return render_stub_->Measure(&ctx, req, &resp);
  }
  // The stream's status when it failed; else the first frame's error as a status.
  grpc::Status Session(const std::string& token, const std::vector<std::string>& studies = {""},
                       std::vector<v1::RenderedFrame>* frames = nullptr) {
    grpc::ClientContext ctx;
    Prepare(ctx, token);
    auto stream = render_stub_->Session(&ctx);
    std::vector<v1::RenderedFrame> got;
    uint64_t id = 0;
    for (const std::string& study : studies) {
      v1::RenderControl c;
      c.set_control_id(++id);
      *c.mutable_params() = Params(study);
      if (!stream->Write(c)) break;
      v1::RenderedFrame f;
      if (!stream->Read(&f)) break;  // one control at a time: each is answered
      got.push_back(f);
    }
    stream->WritesDone();
    v1::RenderedFrame f;
    while (stream->Read(&f)) got.push_back(f);
    grpc::Status s = stream->Finish();
    if (frames) *frames = got;
    if (!s.ok()) return s;
    if (got.empty()) return grpc::Status(grpc::StatusCode::INTERNAL, "no frame");
    if (got[0].error_code() != 0) return grpc::Status(static_cast<grpc::StatusCode>(got[0].error_code()), got[0].error());
    return grpc::Status::OK;
  }

  struct Rpc {
    std::string method;  // "voxcast.v1.StudyService/GetStudy"
    std::function<grpc::Status(const std::string& token)> call;
    grpc::StatusCode reader_of_other_study;  // kReaderB
    grpc::StatusCode reader_of_study;        // kReaderA
  };
  // Every RPC the server offers, written out.
  std::vector<Rpc> AllRpcs() {
    using C = grpc::StatusCode;
    auto f = [this](grpc::Status (SecuredServerTest::*m)(const std::string&)) {
      return [this, m](const std::string& t) { return (this->*m)(t); };
    };
    return {
        {"voxcast.v1.ServerInfoService/GetServerInfo", f(&SecuredServerTest::GetServerInfo), C::OK, C::OK},
        {"grpc.health.v1.Health/Check", f(&SecuredServerTest::HealthCheck), C::OK, C::OK},
        {"grpc.health.v1.Health/Watch", f(&SecuredServerTest::HealthWatch), C::OK, C::OK},
        {"voxcast.v1.StudyService/Ingest", [this](const std::string& t) { return Ingest(t); }, C::PERMISSION_DENIED,
         C::PERMISSION_DENIED},
        {"voxcast.v1.StudyService/Upload", f(&SecuredServerTest::Upload), C::PERMISSION_DENIED, C::PERMISSION_DENIED},
        {"voxcast.v1.StudyService/ListStudies", [this](const std::string& t) { return ListStudies(t); }, C::OK, C::OK},
        {"voxcast.v1.StudyService/GetStudy", [this](const std::string& t) { return GetStudy(t); },
         C::PERMISSION_DENIED, C::OK},
        {"voxcast.v1.StudyService/DeleteStudy", [this](const std::string& t) { return DeleteStudy(t); },
         C::PERMISSION_DENIED, C::PERMISSION_DENIED},
        {"voxcast.v1.JobService/SubmitEncode", [this](const std::string& t) { return SubmitEncode(t); },
         C::PERMISSION_DENIED, C::PERMISSION_DENIED},
        {"voxcast.v1.JobService/GetJob", f(&SecuredServerTest::GetJob), C::PERMISSION_DENIED, C::OK},
        {"voxcast.v1.JobService/WatchJob", f(&SecuredServerTest::WatchJob), C::PERMISSION_DENIED, C::OK},
        {"voxcast.v1.JobService/CancelJob", f(&SecuredServerTest::CancelJob), C::PERMISSION_DENIED,
         C::PERMISSION_DENIED},
        {"voxcast.v1.BlockService/GetLayout", f(&SecuredServerTest::GetLayout), C::PERMISSION_DENIED, C::OK},
        {"voxcast.v1.BlockService/GetCodebooks", f(&SecuredServerTest::GetCodebooks), C::PERMISSION_DENIED, C::OK},
        {"voxcast.v1.BlockService/GetBricks", f(&SecuredServerTest::GetBricks), C::PERMISSION_DENIED, C::OK},
        {"voxcast.v1.RenderService/Render", f(&SecuredServerTest::Render), C::PERMISSION_DENIED, C::OK},
        {"voxcast.v1.RenderService/Session", [this](const std::string& t) { return Session(t); },
         C::PERMISSION_DENIED, C::OK},
        {"voxcast.v1.RenderService/DesignTransferFunction", f(&SecuredServerTest::DesignTransferFunction),
         C::PERMISSION_DENIED, C::OK},
        {"voxcast.v1.RenderService/ModelVessels", f(&SecuredServerTest::ModelVessels), C::PERMISSION_DENIED, C::OK},
        {"voxcast.v1.RenderService/Measure", f(&SecuredServerTest::Measure), C::PERMISSION_DENIED, C::OK},
    };
  }

  std::vector<nlohmann::json> AuditLines() const {
    std::vector<nlohmann::json> out;
    for (absl::string_view line : absl::StrSplit(Slurp(dir_ + "/audit.log"), '\n', absl::SkipEmpty())) {
      out.push_back(nlohmann::json::parse(line));
    }
    return out;
  }

  std::string dir_, a_, b_, job_, address_;
  std::unique_ptr<StudyStore> store_;
  std::unique_ptr<Authorizer> auth_;
  std::unique_ptr<ServerInfoServiceImpl> info_;
  std::unique_ptr<HealthServiceImpl> health_;
  std::unique_ptr<StudyServiceImpl> studies_;
  std::unique_ptr<JobServiceImpl> jobs_;
  std::unique_ptr<BlockServiceImpl> blocks_;
  std::unique_ptr<RenderServiceImpl> render_;
  std::unique_ptr<grpc::Server> server_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<v1::ServerInfoService::Stub> info_stub_;
  std::unique_ptr<v1::StudyService::Stub> study_stub_;
  std::unique_ptr<v1::JobService::Stub> job_stub_;
  std::unique_ptr<v1::BlockService::Stub> block_stub_;
  std::unique_ptr<v1::RenderService::Stub> render_stub_;
};

// The list above names every method of every service in the protos (and health), so a new
// RPC cannot join the server unchecked by these tests.
TEST_F(SecuredServerTest, TheListCoversEveryRpcOfEveryService) {
  std::set<std::string> listed;
  for (const Rpc& r : AllRpcs()) EXPECT_TRUE(listed.insert(r.method).second) << r.method << " twice";
  std::set<std::string> offered = {"grpc.health.v1.Health/Check", "grpc.health.v1.Health/Watch"};
  for (const char* name : {"voxcast.v1.ServerInfoService", "voxcast.v1.StudyService", "voxcast.v1.JobService",
                           "voxcast.v1.BlockService", "voxcast.v1.RenderService"}) {
    const google::protobuf::ServiceDescriptor* d =
        google::protobuf::DescriptorPool::generated_pool()->FindServiceByName(name);
    ASSERT_NE(d, nullptr) << name;
    for (int i = 0; i < d->method_count(); ++i) offered.insert(absl::StrCat(name, "/", d->method(i)->name()));
  }
  EXPECT_EQ(listed, offered);
}

TEST_F(SecuredServerTest, EveryRpcWithoutATokenIsUnauthenticatedEveryTime) {
  for (const Rpc& r : AllRpcs()) {
    for (int attempt = 0; attempt < 2; ++attempt) {
      const grpc::Status s = r.call("");
      EXPECT_EQ(s.error_code(), grpc::StatusCode::UNAUTHENTICATED) << r.method << ": " << s.error_message();
      if (r.method.find("Health") == std::string::npos) {
        EXPECT_TRUE(absl::StrContains(s.error_message(), "missing bearer token")) << r.method << ": " << s.error_message();
      }
    }
  }
  // Metadata that is not "Bearer TOKEN" is no token either.
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + seconds(30));
  ctx.AddMetadata("authorization", absl::StrCat("Basic ", kReaderA));
  v1::GetStudyRequest req;
  req.set_study_id(a_);
  v1::StudyInfo resp;
  EXPECT_EQ(study_stub_->GetStudy(&ctx, req, &resp).error_code(), grpc::StatusCode::UNAUTHENTICATED);
}

TEST_F(SecuredServerTest, EveryRpcWithAWrongTokenIsUnauthenticatedEveryTime) {
  for (const Rpc& r : AllRpcs()) {
    for (const std::string& token : {std::string(kWrongToken), std::string(kReaderA) + "x", std::string(kReaderA, 16)}) {
      const grpc::Status s = r.call(token);
      EXPECT_EQ(s.error_code(), grpc::StatusCode::UNAUTHENTICATED) << r.method << " with " << token;
      if (r.method.find("Health") == std::string::npos) {
        EXPECT_TRUE(absl::StrContains(s.error_message(), "unknown bearer token")) << r.method << ": " << s.error_message();
      }
    }
  }
}

TEST_F(SecuredServerTest, AReaderOfAnotherStudyIsDeniedEveryStudyCall) {
  for (const Rpc& r : AllRpcs()) {
    for (int attempt = 0; attempt < 2; ++attempt) {
      const grpc::Status s = r.call(kReaderB);
      EXPECT_EQ(s.error_code(), r.reader_of_other_study) << r.method << ": " << s.error_message();
    }
  }
}

TEST_F(SecuredServerTest, AReaderOfTheStudyMayReadButNotWrite) {
  for (const Rpc& r : AllRpcs()) {
    const grpc::Status s = r.call(kReaderA);
    EXPECT_EQ(s.error_code(), r.reader_of_study) << r.method << ": " << s.error_message();
    if (s.error_code() == grpc::StatusCode::PERMISSION_DENIED) {
      EXPECT_TRUE(absl::StrContains(s.error_message(), "writer")) << r.method << ": " << s.error_message();
    }
  }
  // Nothing was written: the study and its job are as they were.
  EXPECT_TRUE(GetStudy(kAdmin).ok());
  std::vector<std::string> ids;
  ASSERT_TRUE(ListStudies(kAdmin, &ids).ok());
  EXPECT_EQ(ids.size(), 2u);
}

TEST_F(SecuredServerTest, AStudyTheTokenCannotSeeIsDeniedWhetherOrNotItExists) {
  const grpc::Status there = GetStudy(kReaderB, a_);
  const grpc::Status absent = GetStudy(kReaderB, "ffffffffffffffff");
  EXPECT_EQ(there.error_code(), grpc::StatusCode::PERMISSION_DENIED);
  EXPECT_EQ(absent.error_code(), grpc::StatusCode::PERMISSION_DENIED);
  EXPECT_TRUE(absl::StrContains(there.error_message(), a_)) << there.error_message();
  EXPECT_TRUE(absl::StrContains(there.error_message(), "reader")) << there.error_message();
  // Render and blocks alike.
  grpc::ClientContext ctx;
  Prepare(ctx, kReaderB);
  v1::RenderedFrame frame;
  EXPECT_EQ(render_stub_->Render(&ctx, Params("ffffffffffffffff"), &frame).error_code(),
            grpc::StatusCode::PERMISSION_DENIED);
  grpc::ClientContext ctx2;
  Prepare(ctx2, kReaderB);
  v1::GetLayoutRequest req;
  req.set_study_id("ffffffffffffffff");
  v1::Layout layout;
  EXPECT_EQ(block_stub_->GetLayout(&ctx2, req, &layout).error_code(), grpc::StatusCode::PERMISSION_DENIED);
  // A token that covers every study learns that it is absent.
  EXPECT_EQ(GetStudy(kWriterAll, "ffffffffffffffff").error_code(), grpc::StatusCode::NOT_FOUND);
}

TEST_F(SecuredServerTest, ListStudiesReturnsOnlyTheStudiesTheTokenCovers) {
  for (int page_size : {0, 1}) {
    SCOPED_TRACE(page_size);
    std::vector<std::string> ids;
    ASSERT_TRUE(ListStudies(kReaderA, &ids, page_size).ok());
    EXPECT_EQ(ids, std::vector<std::string>{a_});
    ids.clear();
    ASSERT_TRUE(ListStudies(kReaderB, &ids, page_size).ok());
    EXPECT_EQ(ids, std::vector<std::string>{b_});
    ids.clear();
    ASSERT_TRUE(ListStudies(kWriterAll, &ids, page_size).ok());
    EXPECT_EQ(ids, (std::vector<std::string>{a_, b_}));
  }
}

TEST_F(SecuredServerTest, WritersWriteTheirStudiesAndCreateOnlyWithGlobStar) {
  EXPECT_EQ(Ingest(kWriterA).error_code(), grpc::StatusCode::PERMISSION_DENIED);
  EXPECT_EQ(Upload(kWriterA).error_code(), grpc::StatusCode::PERMISSION_DENIED);
  v1::StudyInfo created;
  ASSERT_TRUE(Ingest(kWriterAll, &created).ok());
  EXPECT_TRUE(Upload(kAdmin).ok());
  EXPECT_EQ(SubmitEncode(kWriterA, b_).error_code(), grpc::StatusCode::PERMISSION_DENIED);
  EXPECT_TRUE(SubmitEncode(kWriterA).ok());
  EXPECT_TRUE(CancelJob(kWriterA).ok());
  EXPECT_EQ(DeleteStudy(kWriterA, b_).error_code(), grpc::StatusCode::PERMISSION_DENIED);
  EXPECT_EQ(DeleteStudy(kWriterA, created.study_id()).error_code(), grpc::StatusCode::PERMISSION_DENIED);
  EXPECT_TRUE(DeleteStudy(kWriterA).ok());
  EXPECT_EQ(GetStudy(kAdmin).error_code(), grpc::StatusCode::NOT_FOUND);
  EXPECT_TRUE(DeleteStudy(kWriterAll, created.study_id()).ok());
  // The creation's audit line names the new study.
  bool seen = false;
  for (const auto& j : AuditLines()) {
    if (j["method"] == "voxcast.v1.StudyService/Ingest" && j["outcome"] == "OK") {
      EXPECT_EQ(j["study_id"], created.study_id());
      EXPECT_EQ(j["principal"], Authorizer::DisplayName(4, kWriterAll));
      seen = true;
    }
  }
  EXPECT_TRUE(seen);
}

TEST_F(SecuredServerTest, ASessionAnswersADeniedControlWithAnErrorFrameAndGoesOn) {
  std::vector<v1::RenderedFrame> frames;
  ASSERT_TRUE(Session(kReaderA, {a_, b_, "ffffffffffffffff", a_}, &frames).ok() || !frames.empty());
  ASSERT_EQ(frames.size(), 4u);
  EXPECT_EQ(frames[0].error_code(), 0);
  EXPECT_FALSE(frames[0].image().empty());
  for (int i : {1, 2}) {
    EXPECT_EQ(frames[i].error_code(), static_cast<int>(grpc::StatusCode::PERMISSION_DENIED)) << i;
    EXPECT_TRUE(frames[i].image().empty());
    EXPECT_TRUE(absl::StrContains(frames[i].error(), "reader")) << frames[i].error();
  }
  EXPECT_EQ(frames[3].error_code(), 0);
  EXPECT_FALSE(frames[3].image().empty());
  // The session's audit line, at its end: the studies it named, frames rendered, denials.
  bool seen = false;
  for (const auto& j : AuditLines()) {
    if (j["method"] != "voxcast.v1.RenderService/Session") continue;
    seen = true;
    EXPECT_EQ(j["principal"], Authorizer::DisplayName(1, kReaderA));
    EXPECT_EQ(j["study_id"], absl::StrCat(a_, ",", b_, ",ffffffffffffffff"));
    EXPECT_EQ(j["frames"], 2);
    EXPECT_EQ(j["denied"], 2);
    EXPECT_EQ(j["outcome"], "OK");
  }
  EXPECT_TRUE(seen);
}

TEST_F(SecuredServerTest, AuditLogNamesWhoReadWhichStudyAndNeverAToken) {
  ASSERT_TRUE(GetStudy(kReaderA).ok());
  EXPECT_EQ(GetStudy(kReaderB).error_code(), grpc::StatusCode::PERMISSION_DENIED);
  EXPECT_EQ(GetStudy("").error_code(), grpc::StatusCode::UNAUTHENTICATED);
  ASSERT_TRUE(Render(kReaderA).ok());
  ASSERT_TRUE(GetJob(kReaderA).ok());
  ASSERT_TRUE(ListStudies(kReaderA).ok());
  ASSERT_TRUE(GetServerInfo(kReaderA).ok());
  const std::string text = Slurp(dir_ + "/audit.log");
  for (const char* t : {kReaderA, kReaderB, kWriterA, kWriterAll, kAdmin}) {
    EXPECT_FALSE(absl::StrContains(text, t)) << "the audit log holds token " << t;
  }
  const std::regex iso(R"(\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{3}Z)");
  std::map<std::string, std::vector<nlohmann::json>> by_method;
  for (const auto& j : AuditLines()) {
    EXPECT_TRUE(std::regex_match(j["time"].get<std::string>(), iso)) << j.dump();
    EXPECT_TRUE(absl::StartsWith(j["peer"].get<std::string>(), "ipv4:127.0.0.1:")) << j.dump();
    by_method[j["method"]].push_back(j);
  }
  EXPECT_EQ(by_method.count("voxcast.v1.ServerInfoService/GetServerInfo"), 0u) << "touches no study";
  const auto& gets = by_method["voxcast.v1.StudyService/GetStudy"];
  ASSERT_EQ(gets.size(), 3u);
  EXPECT_EQ(gets[0]["principal"], Authorizer::DisplayName(1, kReaderA));
  EXPECT_TRUE(std::regex_match(gets[0]["principal"].get<std::string>(), std::regex("#1:[0-9a-f]{8}")));
  EXPECT_EQ(gets[0]["study_id"], a_);
  EXPECT_EQ(gets[0]["outcome"], "OK");
  EXPECT_EQ(gets[1]["principal"], Authorizer::DisplayName(2, kReaderB));
  EXPECT_EQ(gets[1]["study_id"], a_);
  EXPECT_EQ(gets[1]["outcome"], "PERMISSION_DENIED");
  EXPECT_EQ(gets[2]["principal"], "unauthenticated");
  EXPECT_EQ(gets[2]["outcome"], "UNAUTHENTICATED");
  ASSERT_EQ(by_method["voxcast.v1.RenderService/Render"].size(), 1u);
  EXPECT_EQ(by_method["voxcast.v1.RenderService/Render"][0]["study_id"], a_);
  const auto& jobs = by_method["voxcast.v1.JobService/GetJob"];
  ASSERT_EQ(jobs.size(), 1u);
  EXPECT_EQ(jobs[0]["study_id"], a_);
  EXPECT_EQ(jobs[0]["job_id"], job_);
  ASSERT_EQ(by_method["voxcast.v1.StudyService/ListStudies"].size(), 1u);
  EXPECT_EQ(by_method["voxcast.v1.StudyService/ListStudies"][0]["study_id"], "");
  // SetUp's job, submitted and watched by the admin.
  ASSERT_EQ(by_method["voxcast.v1.JobService/SubmitEncode"].size(), 1u);
  EXPECT_EQ(by_method["voxcast.v1.JobService/SubmitEncode"][0]["principal"], Authorizer::DisplayName(5, kAdmin));
}

TEST_F(SecuredServerTest, QuotasBoundWhatATokenCreates) {
  v1::StudyInfo first;
  ASSERT_TRUE(Ingest(kQuotaOne, &first).ok());
  const grpc::Status second = Ingest(kQuotaOne);
  EXPECT_EQ(second.error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED) << second.error_message();
  EXPECT_TRUE(absl::StrContains(second.error_message(), "at most 1")) << second.error_message();
  EXPECT_EQ(Upload(kQuotaOne).error_code(), grpc::StatusCode::RESOURCE_EXHAUSTED);
  // Another token's room is its own; the study belongs to the token that made it.
  EXPECT_TRUE(Ingest(kWriterAll).ok());
  EXPECT_TRUE(absl::StartsWith(store_->Get(first.study_id())->owner, "token:"));
  EXPECT_NE(store_->Get(first.study_id())->owner, store_->Get(a_)->owner);
  // Deleting frees the room.
  ASSERT_TRUE(DeleteStudy(kAdmin, first.study_id()).ok());
  EXPECT_TRUE(Ingest(kQuotaOne).ok());
}

TEST(Unsecured, WithoutAnAuthorizerEveryCallIsAllowedAndNothingIsAudited) {
  const std::string dir = MakeTempDir("auth_off");
  auto store = StudyStore::Open(dir + "/store").value();
  const std::string id = store->Add(SmallStudy(1), "a").value().id;
  StudyServiceImpl studies(*store);
  HealthServiceImpl health;
  grpc::ServerBuilder b;
  int port = 0;
  b.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port);
  b.RegisterService(&studies);
  b.RegisterService(&health);
  auto server = b.BuildAndStart();
  ASSERT_GT(port, 0);
  VoxcastClient c(absl::StrCat("127.0.0.1:", port));
  auto list = c.ListStudies(seconds(30));
  ASSERT_TRUE(list.ok()) << list.status();
  ASSERT_EQ(list->size(), 1u);
  EXPECT_EQ((*list)[0].study_id(), id);
  EXPECT_TRUE(c.Serving(seconds(30)).value_or(false));
  server->Shutdown(std::chrono::system_clock::now() + seconds(2));
}

// ---------------------------------------------------------------------------------------
// TLS.

// A throwaway CA and a certificate for 127.0.0.1 signed by it (2 days), made with the
// openssl command line.
struct Certificates {
  std::string ca, cert, key;
};
Certificates MakeCertificates(const std::string& dir, const std::string& tag) {
  const std::string p = absl::StrCat(dir, "/", tag);
  const std::string ec = " -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes";
  const std::string cmd = absl::StrCat(
      "set -e; cd '", dir, "'; openssl req -x509", ec, " -keyout ", tag, "-ca.key -out ", tag,
      "-ca.pem -days 2 -subj /CN=voxcast-test-ca-", tag, "; openssl req", ec, " -keyout ", tag, "-server.key -out ",
      tag, "-server.csr -subj /CN=127.0.0.1; printf 'subjectAltName=IP:127.0.0.1\\n' > ", tag,
      "-ext.cnf; openssl x509 -req -in ", tag, "-server.csr -CA ", tag, "-ca.pem -CAkey ", tag,
      "-ca.key -CAcreateserial -out ", tag, "-server.pem -days 2 -extfile ", tag, "-ext.cnf");
  const int rc = std::system(absl::StrCat("(", cmd, ") >'", p, "-openssl.log' 2>&1").c_str());
  EXPECT_EQ(rc, 0) << "openssl failed (is the openssl command installed?): " << Slurp(p + "-openssl.log");
  return {p + "-ca.pem", p + "-server.pem", p + "-server.key"};
}

class TlsTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = MakeTempDir("tls");
    certs_ = MakeCertificates(dir_, "good");
    other_ca_ = MakeCertificates(dir_, "other").ca;
    ASSERT_FALSE(HasFailure());
    WriteWithMode(dir_ + "/tokens", absl::StrCat(kReaderA, " reader *\n"), 0600);
    auth_ = Authorizer::FromFile(dir_ + "/tokens").value();
    store_ = StudyStore::Open(dir_ + "/store").value();
    info_ = std::make_unique<ServerInfoServiceImpl>(auth_.get());
    studies_ = std::make_unique<StudyServiceImpl>(*store_, auth_.get());
    grpc::SslServerCredentialsOptions o;
    o.pem_key_cert_pairs.push_back({Slurp(certs_.key), Slurp(certs_.cert)});
    tls_server_ = Start(grpc::SslServerCredentials(o), {info_.get(), studies_.get()}, &tls_port_);
    plain_info_ = std::make_unique<ServerInfoServiceImpl>(auth_.get());
    plain_server_ = Start(grpc::InsecureServerCredentials(), {plain_info_.get()}, &plain_port_);
    ASSERT_GT(tls_port_, 0);
    ASSERT_GT(plain_port_, 0);
  }
  void TearDown() override {
    for (auto* s : {tls_server_.get(), plain_server_.get()}) {
      if (s) s->Shutdown(std::chrono::system_clock::now() + seconds(2));
    }
  }
  std::unique_ptr<grpc::Server> Start(std::shared_ptr<grpc::ServerCredentials> creds,
                                      std::initializer_list<grpc::Service*> services, int* port) {
    grpc::ServerBuilder b;
    b.AddListeningPort("127.0.0.1:0", creds, port);
    for (grpc::Service* s : services) b.RegisterService(s);
    return b.BuildAndStart();
  }
  std::string Tls() const { return absl::StrCat("127.0.0.1:", tls_port_); }
  std::string Plain() const { return absl::StrCat("127.0.0.1:", plain_port_); }

  std::string dir_, other_ca_;
  Certificates certs_;
  std::unique_ptr<Authorizer> auth_;
  std::unique_ptr<StudyStore> store_;
  std::unique_ptr<ServerInfoServiceImpl> info_, plain_info_;
  std::unique_ptr<StudyServiceImpl> studies_;
  std::unique_ptr<grpc::Server> tls_server_, plain_server_;
  int tls_port_ = 0, plain_port_ = 0;
};

TEST_F(TlsTest, AClientTrustingTheCaIsAnswered) {
  VoxcastClient c(Tls(), ClientOptions{certs_.ca, kReaderA});
  ASSERT_TRUE(c.status().ok()) << c.status();
  auto info = c.GetServerInfo(seconds(10));
  ASSERT_TRUE(info.ok()) << info.status();
  EXPECT_FALSE(info->version().empty());
  EXPECT_TRUE(c.ListStudies(seconds(10)).ok());
  // TLS does not stand in for the token.
  VoxcastClient anonymous(Tls(), ClientOptions{certs_.ca, ""});
  EXPECT_EQ(anonymous.GetServerInfo(seconds(10)).status().code(), absl::StatusCode::kUnauthenticated);
}

TEST_F(TlsTest, PlaintextToTheTlsPortFailsEveryTime) {
  for (int attempt = 0; attempt < 3; ++attempt) {
    VoxcastClient c(Tls(), ClientOptions{"", kReaderA});
    auto info = c.GetServerInfo(seconds(5));
    EXPECT_EQ(info.status().code(), absl::StatusCode::kUnavailable) << attempt << ": " << info.status();
  }
}

TEST_F(TlsTest, TlsToAPlaintextPortFailsEveryTime) {
  for (int attempt = 0; attempt < 3; ++attempt) {
    VoxcastClient c(Plain(), ClientOptions{certs_.ca, kReaderA});
    auto info = c.GetServerInfo(seconds(5));
    EXPECT_EQ(info.status().code(), absl::StatusCode::kUnavailable) << attempt << ": " << info.status();
  }
}

TEST_F(TlsTest, AServerCertificateFromAnotherCaIsRefused) {
  for (int attempt = 0; attempt < 3; ++attempt) {
    VoxcastClient c(Tls(), ClientOptions{other_ca_, kReaderA});
    auto info = c.GetServerInfo(seconds(5));
    EXPECT_EQ(info.status().code(), absl::StatusCode::kUnavailable) << attempt << ": " << info.status();
  }
}

TEST_F(TlsTest, AnUnreadableCaFileIsTheClientsError) {
  VoxcastClient c(Tls(), ClientOptions{dir_ + "/absent.pem", kReaderA});
  EXPECT_EQ(c.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_MENTIONS(c.status(), "absent.pem");
  EXPECT_EQ(c.GetServerInfo(seconds(5)).status().code(), absl::StatusCode::kInvalidArgument);
}

}  // namespace
}  // namespace voxcast
