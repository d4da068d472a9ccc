// BlockService (server/service/block_service.h) and local decode on the client
// (client/lib/fetch.h), through an in-process gRPC server on 127.0.0.1 over a study store
// kept in memory: fetched frames and regions equal the server-side reader's decode bit for
// bit, a region costs fewer bytes than the file, the errors have the proto's codes, streamed
// messages keep their budget (large units in pieces), damaged units and deadlines are
// reported, never hang.
#include "common/codec/container/byte_source.h"
#include "common/codec/container/unit.h"
#include "server/service/block_service.h"

#include <grpcpp/grpcpp.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <iostream>
#include <map>
#include <memory>
#include <random>
#include <string>
#include <thread>

#include <gtest/gtest.h>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "client/lib/fetch.h"
#include "common/codec/container/crc32c.h"
#include "common/codec/esw/decoder.h"
#include "common/codec/esw/encoder.h"
#include "common/codec/esw/unit_plan.h"
#include "common/codec/keyblock/decoder.h"
#include "common/codec/keyblock/encoder.h"
#include "common/volume/volume_io.h"
#include "tests/testing/phantoms.h"
#include "tests/testing/test_data.h"

namespace voxcast {
namespace {

using std::chrono::milliseconds;
using std::chrono::seconds;

// A StudyStore with its records in memory and its encoded files in a temporary directory
// (written through a rename, as the real store does, so a replaced file is a new inode).
class MemoryStore final : public StudyStore {
 public:
  explicit MemoryStore(std::string root) : StudyStore(root), objects_(OpenFileObjectStore(root).value()) {}
  ObjectStore& objects() const override { return *objects_; }

  using StudyStore::Add;
  absl::StatusOr<OwnerUsage> Usage(const std::string&) const override { return OwnerUsage{}; }
  absl::StatusOr<StoredStudy> Add(const Study& study, const std::string& name, const AddOptions&) override {
    std::lock_guard<std::mutex> lock(mu_);
    StoredStudy s;
    s.id = absl::StrCat("s", ++next_);
    s.name = name;
    s.dims = study.dims();
    s.type = study.type();
    s.dir = root_ + "/studies/" + s.id;
    std::filesystem::create_directories(s.dir);
    StoredEncoding original;
    original.codec = StoredCodec::kOriginal;
    original.key = "studies/" + s.id + "/original.nrrd";  // never read by BlockService
    s.encodings.push_back(original);
    studies_[s.id] = s;
    return s;
  }
  absl::StatusOr<StoredStudy> Get(const std::string& id) const override {
    std::lock_guard<std::mutex> lock(mu_);
    auto it = studies_.find(id);
    if (it == studies_.end()) return absl::NotFoundError(absl::StrCat("no study ", id));
    return it->second;
  }
  using StudyStore::List;
  // Every study: BlockService lists none, so no filter is needed here.
  absl::StatusOr<std::vector<StoredStudy>> List(const StudyFilter&) const override {
    std::lock_guard<std::mutex> lock(mu_);
    std::vector<StoredStudy> v;
    for (const auto& [id, s] : studies_) v.push_back(s);
    return v;
  }
  absl::Status Delete(const std::string& id) override {
    std::lock_guard<std::mutex> lock(mu_);
    return studies_.erase(id) ? absl::OkStatus() : absl::NotFoundError(id);
  }
  absl::StatusOr<StoredEncoding> AddEncoding(const std::string& id, StoredEncoding e,
                                             const std::string& file_bytes) override {
    std::lock_guard<std::mutex> lock(mu_);
    auto it = studies_.find(id);
    if (it == studies_.end()) return absl::NotFoundError(absl::StrCat("no study ", id));
    StoredStudy& s = it->second;
    e.key = "studies/" + s.id + (e.codec == StoredCodec::kEsw ? "/esw.esw" : "/keyblock.kbk");
    e.path = objects_->LocalPath(e.key);
    e.bytes = file_bytes.size();
    e.created_unix_ms = ++clock_;
    if (auto st = container::WriteFileAtomically(e.path, file_bytes); !st.ok()) return st;
    std::erase_if(s.encodings, [&](const StoredEncoding& x) { return x.codec == e.codec; });
    s.encodings.push_back(e);
    return e;
  }
  absl::StatusOr<Study> LoadOriginal(const std::string&) const override {
    return absl::UnimplementedError("not kept by the test store");
  }

 private:
  std::unique_ptr<ObjectStore> objects_;
  mutable std::mutex mu_;
  std::map<std::string, StoredStudy> studies_;
  int next_ = 0;
  int64_t clock_ = 0;
};

template <typename T>
Study Phantom(Dims d, VoxelType type, int bits, double lo, double hi, uint32_t seed, std::array<int, 3> step,
              double noise = 8) {
  Study s = testing::BlobPhantom<T>(d, type, bits, lo, hi, seed, step, noise);
  s.spacing = {0.7, 0.7, 2.0};
  s.origin = {12, -3, 40};
  s.modality = "CT";
  return s;
}

StoredEncoding Encoding(StoredCodec c) {
  StoredEncoding e;
  e.codec = c;
  return e;
}

bool SameFrame(const Study& a, const Study& b) {
  return a.dims() == b.dims() && a.type() == b.type() && a.origin == b.origin && a.spacing == b.spacing &&
         std::memcmp(a.FrameBytesView(0).data(), b.FrameBytesView(0).data(), a.FrameBytes()) == 0;
}

class BlockServiceTest : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    store_ = new MemoryStore(testing::MakeTempDir("block_service"));
    // ESW: motion, gop 4 (predicted frames 1-3, 5), sizes off the brick and cube grids.
    const Study s = Phantom<uint16_t>({70, 45, 37, 6}, VoxelType::kU16, 12, 0, 4095, 7, {1, 0, 1});
    esw::EswOptions eo;
    eo.gop = 4;
    eo.codebook_bits = 8;
    std::string esw_bytes, kbk_bytes;
    ASSERT_TRUE(esw::EncodeEsw(s, eo, esw_bytes).ok());
    keyblock::KeyBlockOptions ko;
    ko.block = {8, 8, 6};
    ko.gof = 4;
    ko.dthres = 0.05;
    ASSERT_TRUE(keyblock::EncodeKeyBlock(s, ko, kbk_bytes).ok());
    both_ = store_->Add(s, "both").value().id;
    ASSERT_TRUE(store_->AddEncoding(both_, Encoding(StoredCodec::kEsw), esw_bytes).ok());
    ASSERT_TRUE(store_->AddEncoding(both_, Encoding(StoredCodec::kKeyBlock), kbk_bytes).ok());  // the newest
    original_only_ = store_->Add(s, "original only").value().id;
    esw_only_ = store_->Add(s, "esw only").value().id;
    ASSERT_TRUE(store_->AddEncoding(esw_only_, Encoding(StoredCodec::kEsw), esw_bytes).ok());

    service_ = new BlockServiceImpl(*store_);
    small_service_ = new BlockServiceImpl(*store_, {.open_files = 2, .message_bytes = 4096});
    server_ = Start(service_, &channel_);
    small_server_ = Start(small_service_, &small_channel_);
  }
  static void TearDownTestSuite() {
    for (grpc::Server* s : {server_, small_server_}) {
      if (s) s->Shutdown(std::chrono::system_clock::now() + seconds(5));
    }
    delete server_;
    delete small_server_;
    delete service_;
    delete small_service_;
    delete store_;
  }

  static grpc::Server* Start(BlockServiceImpl* service, std::shared_ptr<grpc::Channel>* channel) {
    grpc::ServerBuilder b;
    int port = 0;
    b.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port);
    b.RegisterService(service);
    grpc::Server* server = b.BuildAndStart().release();
    EXPECT_NE(port, 0);
    grpc::ChannelArguments args;
    args.SetMaxReceiveMessageSize(256 << 20);
    *channel = grpc::CreateCustomChannel(absl::StrCat("127.0.0.1:", port), grpc::InsecureChannelCredentials(), args);
    return server;
  }

  std::unique_ptr<v1::BlockService::Stub> Stub(bool small = false) {
    return v1::BlockService::NewStub(small ? small_channel_ : channel_);
  }
  static std::string PathOf(const std::string& id, StoredCodec c) {
    const StoredStudy s = store_->Get(id).value();
    for (const StoredEncoding& e : s.encodings)
      if (e.codec == c) return e.path;
    return "";
  }

  static MemoryStore* store_;
  static BlockServiceImpl *service_, *small_service_;
  static grpc::Server *server_, *small_server_;
  static std::shared_ptr<grpc::Channel> channel_, small_channel_;
  static std::string both_, original_only_, esw_only_;
};

MemoryStore* BlockServiceTest::store_ = nullptr;
BlockServiceImpl* BlockServiceTest::service_ = nullptr;
BlockServiceImpl* BlockServiceTest::small_service_ = nullptr;
grpc::Server* BlockServiceTest::server_ = nullptr;
grpc::Server* BlockServiceTest::small_server_ = nullptr;
std::shared_ptr<grpc::Channel> BlockServiceTest::channel_;
std::shared_ptr<grpc::Channel> BlockServiceTest::small_channel_;
std::string BlockServiceTest::both_;
std::string BlockServiceTest::original_only_;
std::string BlockServiceTest::esw_only_;

TEST_F(BlockServiceTest, EveryFetchedEswFrameEqualsTheServersDecode) {
  auto stub = Stub();
  auto server = esw::EswReader::OpenFile(PathOf(both_, StoredCodec::kEsw)).value();
  for (int64_t t = 0; t < server->dims().t; ++t) {
    FetchStats stats;
    auto got = FetchFrame(*stub, both_, v1::CODEC_ESW, t, std::nullopt, seconds(30), &stats);
    ASSERT_TRUE(got.ok()) << t << ": " << got.status();
    EXPECT_TRUE(SameFrame(*got, server->DecodeFrame(t).value())) << t;
    EXPECT_EQ(got->dims().t, 1);
    EXPECT_EQ(stats.codec, v1::CODEC_ESW);
    EXPECT_EQ(stats.file_bytes, server->file_bytes());
    EXPECT_GT(stats.units, 4u);
    EXPECT_GT(stats.wall_s, 0);
  }
}

TEST_F(BlockServiceTest, EveryFetchedKeyBlockFrameEqualsTheServersDecode) {
  auto stub = Stub();
  auto server = keyblock::KeyBlockReader::OpenFile(PathOf(both_, StoredCodec::kKeyBlock)).value();
  for (int64_t t = 0; t < server->index().dims.t; ++t) {
    FetchStats stats;
    auto got = FetchFrame(*stub, both_, v1::CODEC_KEYBLOCK, t, std::nullopt, seconds(30), &stats);
    ASSERT_TRUE(got.ok()) << t << ": " << got.status();
    EXPECT_TRUE(SameFrame(*got, server->DecodeFrame(t).value())) << t;
    EXPECT_EQ(stats.codec, v1::CODEC_KEYBLOCK);
  }
}

TEST_F(BlockServiceTest, ARegionCostsFewerBytesThanTheFileAndEqualsTheServersDecode) {
  auto stub = Stub();
  auto esw_server = esw::EswReader::OpenFile(PathOf(both_, StoredCodec::kEsw)).value();
  auto kbk_server = keyblock::KeyBlockReader::OpenFile(PathOf(both_, StoredCodec::kKeyBlock)).value();
  const Box box{{40, 5, 3}, {60, 30, 12}};
  for (int64_t t : {0, 3, 5}) {
    FetchStats es, ks;
    auto e = FetchFrame(*stub, both_, v1::CODEC_ESW, t, box, seconds(30), &es);
    ASSERT_TRUE(e.ok()) << e.status();
    EXPECT_TRUE(SameFrame(*e, esw_server->DecodeRegion(t, box).value())) << t;
    EXPECT_LT(es.bytes_received, es.file_bytes) << t;
    auto k = FetchFrame(*stub, both_, v1::CODEC_KEYBLOCK, t, box, seconds(30), &ks);
    ASSERT_TRUE(k.ok()) << k.status();
    EXPECT_TRUE(SameFrame(*k, kbk_server->DecodeRegion(t, box).value())) << t;
    EXPECT_LT(ks.bytes_received, ks.file_bytes) << t;
    std::cout << "frame " << t << " region 20x25x9: esw " << es.bytes_received << " of " << es.file_bytes
              << " bytes in " << es.units << " units; keyblock " << ks.bytes_received << " of " << ks.file_bytes << " bytes in "
              << ks.units << " units\n";
  }
  // A whole predicted frame also costs less than the file (its chain is 4 of 6 frames).
  FetchStats whole;
  ASSERT_TRUE(FetchFrame(*stub, both_, v1::CODEC_ESW, 3, std::nullopt, seconds(30), &whole).ok());
  EXPECT_LT(whole.bytes_received, whole.file_bytes);
  std::cout << "esw frame 3 whole: " << whole.bytes_received << " of " << whole.file_bytes << " bytes\n";
}

TEST_F(BlockServiceTest, UnspecifiedCodecFetchesTheNewestCompressedEncoding) {
  auto stub = Stub();
  FetchStats stats;
  auto got = FetchFrame(*stub, both_, v1::CODEC_UNSPECIFIED, 2, std::nullopt, seconds(30), &stats);
  ASSERT_TRUE(got.ok()) << got.status();
  EXPECT_EQ(stats.codec, v1::CODEC_KEYBLOCK);
  auto server = keyblock::KeyBlockReader::OpenFile(PathOf(both_, StoredCodec::kKeyBlock)).value();
  EXPECT_TRUE(SameFrame(*got, server->DecodeFrame(2).value()));
  ASSERT_TRUE(FetchFrame(*stub, esw_only_, v1::CODEC_UNSPECIFIED, 2, std::nullopt, seconds(30), &stats).ok());
  EXPECT_EQ(stats.codec, v1::CODEC_ESW);
}

TEST_F(BlockServiceTest, ErrorsCarryTheProtosCodes) {
  auto stub = Stub();
  auto code = [&](const std::string& id, v1::Codec c, int64_t t, std::optional<Box> box = std::nullopt) {
    return FetchFrame(*stub, id, c, t, box, seconds(30)).status().code();
  };
  EXPECT_EQ(code("no-such-study", v1::CODEC_ESW, 0), absl::StatusCode::kNotFound);
  EXPECT_EQ(code(both_, v1::CODEC_ESW, 6), absl::StatusCode::kOutOfRange);
  EXPECT_EQ(code(both_, v1::CODEC_KEYBLOCK, -1), absl::StatusCode::kOutOfRange);
  EXPECT_EQ(code(both_, v1::CODEC_ESW, 0, Box{{0, 0, 0}, {71, 5, 5}}), absl::StatusCode::kOutOfRange);
  EXPECT_EQ(code(both_, v1::CODEC_ESW, 0, Box{{-2, 0, 0}, {5, 5, 5}}), absl::StatusCode::kOutOfRange);
  EXPECT_EQ(code(both_, v1::CODEC_ESW, 0, Box{{5, 0, 0}, {5, 5, 5}}), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(code(both_, v1::CODEC_ORIGINAL, 0), absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ(code(original_only_, v1::CODEC_UNSPECIFIED, 0), absl::StatusCode::kFailedPrecondition);
  EXPECT_EQ(code(esw_only_, v1::CODEC_KEYBLOCK, 0), absl::StatusCode::kFailedPrecondition);
  const absl::Status original = FetchFrame(*stub, both_, v1::CODEC_ORIGINAL, 0, std::nullopt, seconds(30)).status();
  EXPECT_TRUE(absl::StrContains(original.message(), "the original has no units")) << original;

  // The raw calls: a box with the wrong number of bounds, a frame past the end.
  v1::GetBricksRequest req;
  req.set_study_id(both_);
  req.set_codec(v1::CODEC_ESW);
  req.add_region_lo(0);
  req.add_region_lo(0);
  req.add_region_hi(5);
  req.add_region_hi(5);
  {
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + seconds(30));
    v1::Units units;
    EXPECT_EQ(stub->GetCodebooks(&ctx, req, &units).error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  }
  {
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + seconds(30));
    auto reader = stub->GetBricks(&ctx, req);
    v1::Units units;
    while (reader->Read(&units)) {
    }
    EXPECT_EQ(reader->Finish().error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  }
  req.clear_region_lo();
  req.clear_region_hi();
  req.set_frame(99);
  {
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + seconds(30));
    auto reader = stub->GetBricks(&ctx, req);
    v1::Units units;
    while (reader->Read(&units)) {
    }
    EXPECT_EQ(reader->Finish().error_code(), grpc::StatusCode::OUT_OF_RANGE);
  }
  {
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + seconds(30));
    v1::GetLayoutRequest lreq;
    lreq.set_study_id(both_);
    lreq.set_codec(static_cast<v1::Codec>(17));
    v1::Layout layout;
    EXPECT_EQ(stub->GetLayout(&ctx, lreq, &layout).error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  }
}

TEST_F(BlockServiceTest, LayoutIsWhatTheReaderOpens) {
  auto stub = Stub();
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + seconds(30));
  v1::GetLayoutRequest req;
  req.set_study_id(both_);
  req.set_codec(v1::CODEC_ESW);
  v1::Layout layout;
  ASSERT_TRUE(stub->GetLayout(&ctx, req, &layout).ok());
  const std::string file = testing::ReadBytes(PathOf(both_, StoredCodec::kEsw));
  EXPECT_EQ(layout.codec(), v1::CODEC_ESW);
  EXPECT_EQ(layout.file_bytes(), file.size());
  ASSERT_EQ(layout.units_size(), 4);
  EXPECT_EQ(layout.units(0).what(), "header");
  EXPECT_EQ(layout.units(3).what(), "footer");
  for (const v1::Unit& u : layout.units()) {
    EXPECT_EQ(u.data(), file.substr(u.offset(), u.data().size())) << u.what();  // byte for byte
    if (u.what() != "header" && u.what() != "footer") {
      EXPECT_EQ(u.crc32c(), container::Crc32c(u.data().data(), u.data().size())) << u.what();
    }
  }
}

// Every answer names the encoding its units are of (issue 20 item 5): the codec and its
// parameters, lossy or not, the catalog's measured maximum error and PSNR; the client's
// FetchStats carries what the layout said.
TEST_F(BlockServiceTest, EveryAnswerNamesItsSource) {
  const std::string id = store_->Add(Study::Create({70, 45, 37, 6}, VoxelType::kU16).value(), "measured").value().id;
  StoredEncoding e = Encoding(StoredCodec::kEsw);
  e.params = {{"gop", "4"}, {"codebook_bits", "8"}};
  e.max_abs_err = 37;
  e.psnr_range_db = 51.5;
  ASSERT_TRUE(store_->AddEncoding(id, e, testing::ReadBytes(PathOf(both_, StoredCodec::kEsw))).ok());
  auto expect_source = [](const v1::SourceInfo& s, const std::string& what) {
    EXPECT_EQ(s.codec(), v1::CODEC_ESW) << what;
    EXPECT_TRUE(s.lossy()) << what;
    EXPECT_EQ(s.max_abs_err(), 37) << what;
    EXPECT_EQ(s.psnr_range_db(), 51.5) << what;
    EXPECT_EQ(s.params_size(), 2) << what;
    EXPECT_EQ(s.params().at("gop"), "4") << what;
    EXPECT_EQ(s.label(), "LOSSY ESW max err 37") << what;
  };
  auto stub = Stub(/*small=*/true);  // several GetBricks messages
  {
    grpc::ClientContext ctx;
    v1::GetLayoutRequest req;
    req.set_study_id(id);
    v1::Layout layout;
    ASSERT_TRUE(stub->GetLayout(&ctx, req, &layout).ok());
    expect_source(layout.source(), "layout");
  }
  v1::GetBricksRequest req;
  req.set_study_id(id);
  req.set_codec(v1::CODEC_ESW);
  req.set_frame(1);
  {
    grpc::ClientContext ctx;
    v1::Units units;
    ASSERT_TRUE(stub->GetCodebooks(&ctx, req, &units).ok());
    expect_source(units.source(), "codebooks");
  }
  grpc::ClientContext ctx;
  auto reader = stub->GetBricks(&ctx, req);
  v1::Units units;
  int messages = 0;
  while (reader->Read(&units)) expect_source(units.source(), absl::StrCat("bricks message ", ++messages));
  ASSERT_TRUE(reader->Finish().ok());
  EXPECT_GT(messages, 1);
  FetchStats stats;
  ASSERT_TRUE(FetchFrame(*stub, id, v1::CODEC_UNSPECIFIED, 1, std::nullopt, seconds(30), &stats).ok());
  expect_source(stats.source, "the client's stats");
}

TEST_F(BlockServiceTest, MessagesKeepTheirBudgetAndLargeUnitsComeInPieces) {
  // The small server's budget is 4 KiB: KeyBlock chunks (8x8x6 u16 records, 772 bytes
  // each) are larger and come in pieces; the decode is still the server's.
  auto small = Stub(/*small=*/true);
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + seconds(30));
  v1::GetBricksRequest req;
  req.set_study_id(both_);
  req.set_codec(v1::CODEC_KEYBLOCK);
  req.set_frame(1);
  auto reader = small->GetBricks(&ctx, req);
  v1::Units units;
  int pieces = 0, messages = 0;
  while (reader->Read(&units)) {
    ++messages;
    size_t bytes = 0;
    for (const v1::Unit& u : units.units()) {
      bytes += u.data().size();
      if (u.unit_bytes() != 0) ++pieces;
    }
    EXPECT_LE(bytes, 4096u);
  }
  ASSERT_TRUE(reader->Finish().ok());
  EXPECT_GT(pieces, 1);
  EXPECT_GT(messages, 1);
  auto server = keyblock::KeyBlockReader::OpenFile(PathOf(both_, StoredCodec::kKeyBlock)).value();
  for (int64_t t : {1, 5}) {
    FetchStats stats;
    auto got = FetchFrame(*small, both_, v1::CODEC_KEYBLOCK, t, std::nullopt, seconds(30), &stats);
    ASSERT_TRUE(got.ok()) << got.status();
    EXPECT_TRUE(SameFrame(*got, server->DecodeFrame(t).value()));
    EXPECT_GT(stats.messages, 1u);
    auto e = FetchFrame(*small, both_, v1::CODEC_ESW, t, std::nullopt, seconds(30));
    ASSERT_TRUE(e.ok()) << e.status();
  }
  // The default budget: 1 MiB of unit bytes a message at most.
  auto stub = Stub();
  grpc::ClientContext ctx2;
  ctx2.set_deadline(std::chrono::system_clock::now() + seconds(30));
  req.set_codec(v1::CODEC_ESW);
  req.set_frame(3);
  auto r2 = stub->GetBricks(&ctx2, req);
  while (r2->Read(&units)) {
    size_t bytes = 0;
    for (const v1::Unit& u : units.units()) bytes += u.data().size();
    EXPECT_LE(bytes, size_t{1} << 20);
  }
  EXPECT_TRUE(r2->Finish().ok());
}

TEST_F(BlockServiceTest, ADamagedStoredUnitIsDataLossOnTheClient) {
  // A copy of the ESW file with one byte of frame 2's brick 5 flipped, stored as a study.
  const std::string path = PathOf(both_, StoredCodec::kEsw);
  std::string file = testing::ReadBytes(path);
  auto reader = esw::EswReader::OpenFile(path).value();
  const container::UnitRef brick = reader->index().frames[2].bricks[5];
  file[brick.offset + brick.stored_bytes / 2] ^= 0x04;
  const std::string id = store_->Add(Study::Create({1, 1, 1, 1}, VoxelType::kU16).value(), "damaged").value().id;
  ASSERT_TRUE(store_->AddEncoding(id, Encoding(StoredCodec::kEsw), file).ok());
  auto stub = Stub();
  const absl::Status s = FetchFrame(*stub, id, v1::CODEC_ESW, 2, std::nullopt, seconds(30)).status();
  EXPECT_EQ(s.code(), absl::StatusCode::kDataLoss) << s;
  EXPECT_TRUE(absl::StrContains(s.message(), "frame 2 brick 5")) << s;
  EXPECT_TRUE(absl::StrContains(s.message(), "CRC32C mismatch")) << s;
  // Frames whose decode does not read that brick are unaffected (frame 1 comes before it).
  EXPECT_TRUE(FetchFrame(*stub, id, v1::CODEC_ESW, 1, std::nullopt, seconds(30)).ok());
}

TEST_F(BlockServiceTest, AReplacedEncodingIsServedFresh) {
  const Study s = Phantom<uint16_t>({40, 20, 10, 3}, VoxelType::kU16, 12, 0, 4095, 3, {1, 0, 0});
  const std::string id = store_->Add(s, "re-encoded").value().id;
  auto stub = Stub();
  for (int gop : {1, 3}) {
    esw::EswOptions o;
    o.gop = gop;
    o.codebook_bits = 8;
    std::string bytes;
    ASSERT_TRUE(esw::EncodeEsw(s, o, bytes).ok());
    ASSERT_TRUE(store_->AddEncoding(id, Encoding(StoredCodec::kEsw), bytes).ok());
    auto server = esw::EswReader::Open(container::MemorySource(bytes)).value();
    for (int64_t t = 0; t < 3; ++t) {
      auto got = FetchFrame(*stub, id, v1::CODEC_ESW, t, std::nullopt, seconds(30));
      ASSERT_TRUE(got.ok()) << "gop " << gop << " frame " << t << ": " << got.status();
      EXPECT_TRUE(SameFrame(*got, server->DecodeFrame(t).value())) << "gop " << gop << " frame " << t;
    }
  }
}

TEST_F(BlockServiceTest, ATinyDeadlineFailsWithDeadlineExceededWithoutHanging) {
  auto stub = Stub(/*small=*/true);  // 4 KiB messages: hundreds of them for one frame
  const auto start = std::chrono::steady_clock::now();
  v1::GetBricksRequest req;
  req.set_study_id(both_);
  req.set_codec(v1::CODEC_KEYBLOCK);
  req.set_frame(3);
  {
    // Expired before the call starts.
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::microseconds(1));
    auto reader = stub->GetBricks(&ctx, req);
    v1::Units units;
    while (reader->Read(&units)) {
    }
    EXPECT_EQ(reader->Finish().error_code(), grpc::StatusCode::DEADLINE_EXCEEDED);
  }
  {
    // Expires mid-stream: the client takes one message and stalls past the deadline while
    // the server still has most of the frame to send.
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + milliseconds(500));
    auto reader = stub->GetBricks(&ctx, req);
    v1::Units units;
    ASSERT_TRUE(reader->Read(&units));
    std::this_thread::sleep_for(milliseconds(1000));
    int after = 0;
    while (reader->Read(&units)) ++after;
    EXPECT_EQ(reader->Finish().error_code(), grpc::StatusCode::DEADLINE_EXCEEDED)
        << after << " messages after the stall";
  }
  const absl::Status s = FetchFrame(*stub, both_, v1::CODEC_ESW, 5, std::nullopt, milliseconds(0)).status();
  EXPECT_EQ(s.code(), absl::StatusCode::kDeadlineExceeded) << s;
  EXPECT_LT(std::chrono::steady_clock::now() - start, seconds(20));
  // The server is still serving.
  EXPECT_TRUE(FetchFrame(*stub, both_, v1::CODEC_ESW, 5, std::nullopt, seconds(30)).ok());
}

TEST_F(BlockServiceTest, ConcurrentFetchesShareTheOpenFiles) {
  // The small server caches 2 files; 4 threads over 3 encodings keep evicting and reopening.
  auto esw_server = esw::EswReader::OpenFile(PathOf(both_, StoredCodec::kEsw)).value();
  auto kbk_server = keyblock::KeyBlockReader::OpenFile(PathOf(both_, StoredCodec::kKeyBlock)).value();
  std::vector<Study> esw_frames, kbk_frames;
  for (int64_t t = 0; t < 6; ++t) {
    esw_frames.push_back(esw_server->DecodeFrame(t).value());
    kbk_frames.push_back(kbk_server->DecodeFrame(t).value());
  }
  std::atomic<int> wrong{0}, failed{0};
  std::vector<std::thread> threads;
  for (int i = 0; i < 4; ++i) {
    threads.emplace_back([&, i] {
      auto stub = Stub(/*small=*/i % 2 == 0);
      for (int k = 0; k < 6; ++k) {
        const int64_t t = (i + k) % 6;
        const bool kbk = (i + k) % 3 == 0;
        const std::string& id = (i + k) % 3 == 1 ? esw_only_ : both_;
        auto got = FetchFrame(*stub, id, kbk ? v1::CODEC_KEYBLOCK : v1::CODEC_ESW, t, std::nullopt, seconds(60));
        if (!got.ok()) {
          ++failed;
        } else if (!SameFrame(*got, kbk ? kbk_frames[t] : esw_frames[t])) {
          ++wrong;
        }
      }
    });
  }
  for (std::thread& th : threads) th.join();
  EXPECT_EQ(failed.load(), 0);
  EXPECT_EQ(wrong.load(), 0);
}

TEST_F(BlockServiceTest, SharedFmriScanFetchedFrameEqualsTheServersDecode) {
  VOXCAST_REQUIRE_SHARED_DATA(data);
  const std::string dir = data + "/mr_fmri4d_ge_epi/dicom";
  if (!std::filesystem::exists(dir)) GTEST_SKIP() << "the GE fMRI series is not at " << dir;
  auto study = LoadStudy(dir);
  ASSERT_TRUE(study.ok()) << study.status();
  ASSERT_GT(study->dims().t, 5);
  std::string bytes;
  ASSERT_TRUE(esw::EncodeEsw(*study, esw::EswOptions{}, bytes).ok());
  const std::string id = store_->Add(*study, "fmri").value().id;
  ASSERT_TRUE(store_->AddEncoding(id, Encoding(StoredCodec::kEsw), bytes).ok());
  auto stub = Stub();
  FetchStats stats;
  auto got = FetchFrame(*stub, id, v1::CODEC_ESW, 5, std::nullopt, seconds(60), &stats);
  ASSERT_TRUE(got.ok()) << got.status();
  auto server = esw::EswReader::OpenFile(PathOf(id, StoredCodec::kEsw)).value();
  EXPECT_TRUE(SameFrame(*got, server->DecodeFrame(5).value()));
  EXPECT_EQ(got->modality, "MR");
  EXPECT_LT(stats.bytes_received, stats.file_bytes);
  std::cout << "fMRI frame 5: " << stats.bytes_received << " of " << stats.file_bytes << " bytes, " << stats.units
            << " units, " << stats.wall_s * 1000 << " ms\n";
}

}  // namespace
}  // namespace voxcast
