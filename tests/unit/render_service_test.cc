// RenderService over a real StudyStore, on an in-process server on 127.0.0.1.
#include "common/codec/container/byte_source.h"
#include "server/service/render_service.h"

#include <chrono>
#include <filesystem>
#include <functional>
#include <map>
#include <thread>

#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "client/lib/client.h"
#include "common/codec/esw/decoder.h"
#include "common/codec/esw/encoder.h"
#include "common/codec/keyblock/encoder.h"
#include "common/metrics/metrics.h"
#include "common/mpr/slice.h"
#include "common/mpr/window.h"
#include "common/volume/bricks.h"
#include "server/api/render_flags.h"
#include "server/api/requests.h"
#include "server/render/cpu_raycaster.h"
#include "server/render/image_io.h"
#include "tests/testing/phantoms.h"
#include "tests/testing/test_data.h"

namespace voxcast {
namespace {

// A blob moving along x over a background the default CT transfer function hides.
Study Phantom() {
  Study s = Study::Create({70, 45, 37, 4}, VoxelType::kU16).value();
  s.modality = "CT";
  s.rescale_intercept = -1000;
  for (int64_t t = 0; t < 4; ++t) {
    auto f = s.Frame<uint16_t>(t);
    for (int64_t z = 0; z < 37; ++z)
      for (int64_t y = 0; y < 45; ++y)
        for (int64_t x = 0; x < 70; ++x) {
          const double d2 = (x - 20 - 6 * t) * (x - 20 - 6 * t) + (y - 22) * (y - 22) + (z - 18) * (z - 18);
          f[s.Index(x, y, z)] = static_cast<uint16_t>(d2 < 100 ? 2400 : 1000 + (x + 2 * y + 3 * z) % 40);
        }
  }
  return s;
}

class RenderServiceTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = testing::MakeTempDir("render_service");
    store_ = StudyStore::Open(dir_).value();
    study_ = Phantom();
    id_ = store_->Add(study_, "phantom").value().id;
    std::string bytes;
    ASSERT_TRUE(esw::EncodeEsw(study_, esw::EswOptions{}, bytes).ok());
    esw_bytes_ = bytes;
    StoredEncoding e;
    e.codec = StoredCodec::kEsw;
    ASSERT_TRUE(store_->AddEncoding(id_, e, bytes).ok());
    keyblock::KeyBlockOptions k;
    k.block = {8, 8, 8};
    k.dthres = 0.05;
    ASSERT_TRUE(keyblock::EncodeKeyBlock(study_, k, bytes).ok());
    e.codec = StoredCodec::kKeyBlock;
    ASSERT_TRUE(store_->AddEncoding(id_, e, bytes).ok());
    StartService(FullQualitySource::kOriginal);
  }
  void TearDown() override {
    StopService();
    std::filesystem::remove_all(dir_);
  }

  // The service on the CPU ray caster, with `policy` for frames that name no codec.
  void StartService(FullQualitySource policy) {
    StopService();
    RenderServiceOptions o;
    o.backend = "cpu";
    o.cache_bytes = 64 << 20;
    o.full_quality_source = policy;
    service_ = std::make_unique<RenderServiceImpl>(*store_, o);
    grpc::ServerBuilder b;
    int port = 0;
    b.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port);
    b.RegisterService(service_.get());
    b.SetMaxSendMessageSize(kMaxMessageBytes);
    server_ = b.BuildAndStart();
    ASSERT_GT(port, 0);
    client_ = std::make_unique<VoxcastClient>("127.0.0.1:" + std::to_string(port));
  }
  void StopService() {
    client_.reset();
    if (server_) server_->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(1));
    server_.reset();
    service_.reset();
  }

  v1::RenderParams Params(v1::Codec codec, int64_t frame = 0) const {
    v1::RenderParams p;
    p.set_study_id(id_);
    p.set_codec(codec);
    p.set_frame(frame);
    p.set_width(96);
    p.set_height(80);
    p.set_azimuth_deg(30);
    p.set_elevation_deg(20);
    p.set_tf("ct-bone");
    p.set_format(v1::IMAGE_PNG);
    return p;
  }

  // What Params(CODEC_ESW, t) must show: frame `t` of the ESW file `esw`, decoded and
  // rendered here on the CPU with the same view and transfer function, as a PNG frame over
  // the default black background shows it (opaque: the premultiplied colour).
  std::vector<uint8_t> ReferencePixels(const std::string& esw, int64_t t) const {
    auto reader = esw::EswReader::Open(container::MemorySource(esw, "reference.esw")).value();
    const Study frame = reader->DecodeFrame(t).value();
    StudyBrickSource source(frame, study_.StoredRange());
    RenderRequest req;
    req.width = 96;
    req.height = 80;
    req.camera.azimuth_deg = 30;
    req.camera.elevation_deg = 20;
    req.tf = TransferFunction::Preset("ct-bone").value();
    CpuRayCaster cpu;
    std::vector<uint8_t> rgba = cpu.Render(frame, source, req).value().ToRgba8();
    for (size_t i = 3; i < rgba.size(); i += 4) rgba[i] = 255;
    return rgba;
  }

  // One frame for each control (and the preview before it, where one comes).
  std::vector<v1::RenderedFrame> Session(const std::vector<v1::RenderControl>& controls) const {
    grpc::ClientContext ctx;
    ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
    auto stream = client_->renderer().Session(&ctx);
    std::vector<v1::RenderedFrame> got;
    for (const v1::RenderControl& c : controls) {
      EXPECT_TRUE(stream->Write(c));
      v1::RenderedFrame f;
      do {
        if (!stream->Read(&f)) {
          ADD_FAILURE() << "the session broke";
          return got;
        }
        EXPECT_EQ(f.error(), "");
        got.push_back(f);
      } while (f.more_follows());
    }
    stream->WritesDone();
    EXPECT_TRUE(stream->Finish().ok());
    return got;
  }

  v1::RenderControl Control(uint64_t id, v1::RenderParams p, bool moving, bool accept_preview = false) const {
    v1::RenderControl c;
    c.set_control_id(id);
    *c.mutable_params() = std::move(p);
    c.set_moving(moving);
    c.set_accept_preview(accept_preview);
    return c;
  }

  std::vector<uint8_t> Pixels(const v1::RenderedFrame& f) const {
    const std::string path = dir_ + "/frame.png";
    testing::WriteBytes(path, f.image());
    return ReadPng(path).value().rgba;
  }

  std::string dir_, id_, esw_bytes_;
  std::unique_ptr<StudyStore> store_;
  Study study_;
  std::unique_ptr<RenderServiceImpl> service_;
  std::unique_ptr<grpc::Server> server_;
  std::unique_ptr<VoxcastClient> client_;
};

TEST_F(RenderServiceTest, FrameOfAnEswEncodingIsTheRenderOfItsDecodedFrame) {
  auto f = client_->Render(Params(v1::CODEC_ESW, 2));
  ASSERT_TRUE(f.ok()) << f.status();
  EXPECT_EQ(f->backend(), "cpu");
  EXPECT_EQ(f->renderer(), "voxcast CPU ray caster");
  EXPECT_EQ(f->width(), 96);
  EXPECT_EQ(f->frame(), 2);
  EXPECT_GT(f->bricks_skipped(), 0) << "the transparent background's bricks are not decoded";
  // Reference: the same request rendered directly from the decoded frame.
  EXPECT_EQ(Pixels(*f), ReferencePixels(esw_bytes_, 2));
  // After another frame, coming back finds frame 2's bricks decoded: none is decoded again
  // (they come from the cache, or from the worker that rendered frame 2 and still holds
  // them, so hits may be 0).
  ASSERT_TRUE(client_->Render(Params(v1::CODEC_ESW, 3)).ok());
  auto again = client_->Render(Params(v1::CODEC_ESW, 2));
  ASSERT_TRUE(again.ok());
  EXPECT_EQ(again->cache_misses(), 0u);
  EXPECT_EQ(again->image(), f->image());
}

// A view given to full double precision renders the same through the server as on this
// machine: the request travels as a typed struct (server/api/requests.h) from the flags to
// the proto and back, never through a string of 6 significant digits. EXR keeps the
// renderer's values (half floats), so a changed camera shows where 8-bit PNG might not.
TEST_F(RenderServiceTest, FullPrecisionViewRendersTheSameLocallyAndThroughTheServer) {
  CliArgs args;
  args.options = {{"azimuth", "30.123456789"}, {"elevation", "20.987654321"}, {"zoom", "1.23456789"},
                  {"size", "96x80"},           {"tf", "ct-bone"}};
  auto call = RenderCallFromFlags(args);
  ASSERT_TRUE(call.ok()) << call.status();
  call->study_id = id_;
  call->codec = EncodingChoice::kOriginal;
  call->format = FrameFormat::kExr;
  auto frame = client_->Render(ToProto(*call));
  ASSERT_TRUE(frame.ok()) << frame.status();

  const StoredStudy info = store_->Get(id_).value();
  auto local = [&](const CliArgs& a) {
    RenderRequest req = RenderRequestFromArgs(a, study_).value();
    StudyBrickSource source(study_, {info.min, info.max});
    CpuRayCaster cpu;
    return EncodeExr(cpu.Render(study_, source, req).value()).value();
  };
  EXPECT_EQ(frame->image(), local(args)) << "the server's EXR differs from the local render of the same view";
  // The same view rounded to 6 significant digits (what absl::StrCat of a double keeps) is a
  // different image: the comparison above can tell.
  CliArgs rounded = args;
  rounded.options["azimuth"] = "30.1235";
  rounded.options["elevation"] = "20.9877";
  rounded.options["zoom"] = "1.23457";
  EXPECT_NE(frame->image(), local(rounded));
}

// A view the service must refuse is refused before the store is asked: the answer names the
// field, whether or not the study exists.
TEST_F(RenderServiceTest, ABadViewIsRefusedBeforeTheStudyIsOpened) {
  v1::RenderParams p = Params(v1::CODEC_ESW);
  p.set_step(1e-9);
  for (const std::string study : {id_, std::string("no-such-study")}) {
    p.set_study_id(study);
    auto f = client_->Render(p);
    ASSERT_FALSE(f.ok()) << study;
    EXPECT_EQ(f.status().code(), absl::StatusCode::kInvalidArgument) << f.status();
    EXPECT_TRUE(absl::StrContains(f.status().message(), "step")) << f.status();
  }
  p.set_step(0.5);
  p.set_width(8192);
  p.set_height(8192);
  auto big = client_->Render(p);
  EXPECT_EQ(big.status().code(), absl::StatusCode::kResourceExhausted) << big.status();
  // A good view of a missing study is what it always was: not found.
  EXPECT_EQ(client_->Render(Params(v1::CODEC_ESW)).status().code(), absl::StatusCode::kOk);
  v1::RenderParams missing = Params(v1::CODEC_ESW);
  missing.set_study_id("no-such-study");
  EXPECT_EQ(client_->Render(missing).status().code(), absl::StatusCode::kNotFound);
}

TEST_F(RenderServiceTest, AReEncodeIsRenderedFromItsOwnBrickRanges) {
  ASSERT_TRUE(client_->Render(Params(v1::CODEC_ESW, 0)).ok());  // computes and keeps frame ranges
  // The same study encoded again from other voxels (the blob moved to the far side): the
  // kept ranges of the first file would call the new blob's bricks transparent.
  Study moved = study_;
  for (int64_t t = 0; t < 4; ++t) {
    auto f = moved.Frame<uint16_t>(t);
    for (int64_t z = 0; z < 37; ++z)
      for (int64_t y = 0; y < 45; ++y)
        for (int64_t x = 0; x < 70; ++x) {
          const double d2 = (x - 55) * (x - 55) + (y - 30) * (y - 30) + (z - 25) * (z - 25);
          f[moved.Index(x, y, z)] = static_cast<uint16_t>(d2 < 100 ? 2400 : 1000 + (x + 2 * y + 3 * z) % 40);
        }
  }
  std::string bytes;
  ASSERT_TRUE(esw::EncodeEsw(moved, esw::EswOptions{}, bytes).ok());
  std::this_thread::sleep_for(std::chrono::milliseconds(5));  // a later creation time
  StoredEncoding e;
  e.codec = StoredCodec::kEsw;
  ASSERT_TRUE(store_->AddEncoding(id_, e, bytes).ok());
  auto f = client_->Render(Params(v1::CODEC_ESW, 0));
  ASSERT_TRUE(f.ok()) << f.status();
  EXPECT_EQ(Pixels(*f), ReferencePixels(bytes, 0));
  // One table per codec stays.
  int tables = 0;
  for (const auto& x : std::filesystem::directory_iterator(store_->Get(id_)->dir + "/derived"))
    tables += absl::EndsWith(x.path().string(), ".ranges");
  EXPECT_EQ(tables, 1);
}

TEST_F(RenderServiceTest, KeyBlockStudiesRenderByKeyImagesAndFallBackUnderPerspective) {
  auto f = client_->Render(Params(v1::CODEC_KEYBLOCK, 1));
  ASSERT_TRUE(f.ok()) << f.status();
  EXPECT_EQ(f->method(), "keyimage");
  v1::RenderParams p = Params(v1::CODEC_KEYBLOCK, 1);
  p.set_perspective(true);
  auto g = client_->Render(p);
  ASSERT_TRUE(g.ok()) << g.status();
  EXPECT_EQ(g->method(), "regular");
  EXPECT_NE(g->note().find("perspective"), std::string::npos);
}

TEST_F(RenderServiceTest, FormatsAndErrors) {
  v1::RenderParams p = Params(v1::CODEC_ORIGINAL);
  p.set_format(v1::IMAGE_JPEG);
  auto j = client_->Render(p);
  ASSERT_TRUE(j.ok()) << j.status();
  EXPECT_EQ(j->image().substr(0, 2), std::string("\xFF\xD8", 2));
  p.set_format(v1::IMAGE_EXR);
  auto e = client_->Render(p);
  ASSERT_TRUE(e.ok()) << e.status();
  EXPECT_EQ(e->image().substr(0, 4), std::string("\x76\x2F\x31\x01", 4));

  v1::RenderParams bad = Params(v1::CODEC_ESW);
  bad.set_study_id("0000000000000000");
  EXPECT_EQ(client_->Render(bad).status().code(), absl::StatusCode::kNotFound);
  bad = Params(v1::CODEC_ESW, 4);
  auto out_of_range = client_->Render(bad);
  ASSERT_FALSE(out_of_range.ok());
  EXPECT_NE(std::string(out_of_range.status().message()).find("frame"), std::string::npos);
  bad = Params(v1::CODEC_ESW);
  bad.set_tf("{\"space\": \"hu\", \"points\": [[0, 1]]}");
  EXPECT_EQ(client_->Render(bad).status().code(), absl::StatusCode::kInvalidArgument);
  bad.set_tf("/etc/passwd");  // never a server path
  EXPECT_FALSE(client_->Render(bad).ok());
  bad = Params(v1::CODEC_ESW);
  bad.set_width(100000);
  EXPECT_EQ(client_->Render(bad).status().code(), absl::StatusCode::kInvalidArgument);
  // A study without the asked-for encoding.
  Study small = Study::Create({8, 8, 8, 1}, VoxelType::kU8).value();
  const std::string other = store_->Add(small, "small").value().id;
  bad = Params(v1::CODEC_KEYBLOCK);
  bad.set_study_id(other);
  EXPECT_EQ(client_->Render(bad).status().code(), absl::StatusCode::kFailedPrecondition);
}

// WebP in one-shot Render and in sessions (coarse frames lossy WebP too), and one background
// for every format of a call: the corner, outside the volume, shows exactly it.
TEST_F(RenderServiceTest, WebpFramesAndOneBackgroundForEveryFormat) {
  v1::RenderParams p = Params(v1::CODEC_ORIGINAL);
  p.set_background("#204080");
  const std::array<int, 4> bg = {0x20, 0x40, 0x80, 255};
  auto corner = [](const Rgba8Image& img) {
    return std::array<int, 4>{img.rgba[0], img.rgba[1], img.rgba[2], img.rgba[3]};
  };
  for (v1::ImageFormat format : {v1::IMAGE_PNG, v1::IMAGE_WEBP, v1::IMAGE_JPEG}) {
    p.set_format(format);
    for (bool lossless : {false, true}) {
      if (lossless && format != v1::IMAGE_WEBP) continue;
      p.set_lossless(lossless);
      auto f = client_->Render(p);
      ASSERT_TRUE(f.ok()) << f.status();
      EXPECT_EQ(f->format(), format);
      auto img = format == v1::IMAGE_PNG ? DecodePng(f->image()) : format == v1::IMAGE_WEBP ? DecodeWebp(f->image())
                                                                                          : DecodeJpeg(f->image());
      ASSERT_TRUE(img.ok()) << img.status();
      EXPECT_EQ(img->width, 96);
      EXPECT_EQ(img->height, 80);
      const bool exact = format == v1::IMAGE_PNG || lossless;
      for (int k = 0; k < 4; ++k) EXPECT_NEAR(corner(*img)[k], bg[k], exact ? 0 : 3) << format << " channel " << k;
    }
  }
  // Transparent: PNG and WebP keep straight alpha.
  p.set_background("transparent");
  p.set_format(v1::IMAGE_PNG);
  p.set_lossless(false);
  auto png = client_->Render(p);
  ASSERT_TRUE(png.ok()) << png.status();
  EXPECT_EQ(corner(*DecodePng(png->image())), (std::array<int, 4>{0, 0, 0, 0}));
  // Refused, naming the field.
  for (auto [edit, field] : std::vector<std::pair<std::function<void(v1::RenderParams&)>, std::string>>{
           {[](v1::RenderParams& q) { q.set_background("#zz0000"); }, "background"},
           {[](v1::RenderParams& q) { q.set_format(static_cast<v1::ImageFormat>(9)); }, "format"},
           {[](v1::RenderParams& q) { q.set_lossless(true); }, "lossless"},
           {[](v1::RenderParams& q) { q.set_jpeg_quality(101); }, "jpeg_quality"}}) {
    v1::RenderParams q = Params(v1::CODEC_ORIGINAL);
    edit(q);
    auto f = client_->Render(q);
    ASSERT_FALSE(f.ok()) << field;
    EXPECT_EQ(f.status().code(), absl::StatusCode::kInvalidArgument) << f.status();
    EXPECT_TRUE(absl::StartsWith(f.status().message(), "render: " + field)) << f.status();
  }
  // A WebP session: coarse frames while moving are lossy WebP as well.
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
  auto stream = client_->renderer().Session(&ctx);
  v1::RenderControl c;
  c.set_control_id(1);
  *c.mutable_params() = Params(v1::CODEC_ORIGINAL);
  c.mutable_params()->set_format(v1::IMAGE_WEBP);
  c.mutable_params()->set_lossless(true);
  c.set_moving(true);
  ASSERT_TRUE(stream->Write(c));
  v1::RenderedFrame coarse, full;
  ASSERT_TRUE(stream->Read(&coarse));
  EXPECT_TRUE(coarse.coarse());
  EXPECT_EQ(coarse.format(), v1::IMAGE_WEBP);
  EXPECT_EQ(DecodeWebp(coarse.image())->width, 48);
  c.set_control_id(2);
  c.set_moving(false);
  ASSERT_TRUE(stream->Write(c));
  ASSERT_TRUE(stream->Read(&full));
  EXPECT_FALSE(full.coarse());
  EXPECT_EQ(full.format(), v1::IMAGE_WEBP);
  EXPECT_EQ(corner(*DecodeWebp(full.image())), (std::array<int, 4>{0, 0, 0, 255}));  // default black, lossless
  stream->WritesDone();
  EXPECT_FALSE(stream->Read(&full));
  EXPECT_TRUE(stream->Finish().ok());
}

TEST_F(RenderServiceTest, SessionKeepsOnlyTheLatestControlAndSendsCoarseFramesWhileMoving) {
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
  auto stream = client_->renderer().Session(&ctx);
  // A slow first frame, then a burst of controls while it renders: the ones in between are
  // dropped and the last one is answered.
  v1::RenderControl c;
  c.set_control_id(1);
  *c.mutable_params() = Params(v1::CODEC_ORIGINAL);
  c.mutable_params()->set_width(2048);
  c.mutable_params()->set_height(2048);
  ASSERT_TRUE(stream->Write(c));
  std::this_thread::sleep_for(std::chrono::milliseconds(50));  // usually: rendering control 1 now
  for (uint64_t i = 2; i <= 12; ++i) {
    c.set_control_id(i);
    *c.mutable_params() = Params(v1::CODEC_ORIGINAL);
    c.mutable_params()->set_azimuth_deg(30 + 5.0 * i);
    c.set_moving(i < 12);
    ASSERT_TRUE(stream->Write(c));
  }
  stream->WritesDone();
  std::vector<v1::RenderedFrame> frames;
  v1::RenderedFrame f;
  while (stream->Read(&f)) frames.push_back(f);
  const grpc::Status finished = stream->Finish();
  ASSERT_TRUE(finished.ok()) << finished.error_message();
  // However the controls and the renders interleave, the burst collapses and its last
  // control is answered.
  ASSERT_GE(frames.size(), 1u);
  EXPECT_LT(frames.size(), 12u) << "stale controls must be dropped";
  EXPECT_EQ(frames.back().control_id(), 12u) << "the latest control wins";
  EXPECT_GT(frames.back().dropped_controls(), 0u);
  for (size_t i = 1; i < frames.size(); ++i) {
    EXPECT_GT(frames[i].control_id(), frames[i - 1].control_id());
    EXPECT_EQ(frames[i].frame_id(), frames[i - 1].frame_id() + 1);
  }
  // The last control ends the motion: full size and the requested format.
  EXPECT_FALSE(frames.back().coarse());
  EXPECT_EQ(frames.back().width(), 96);
  EXPECT_EQ(frames.back().format(), v1::IMAGE_PNG);
}

TEST_F(RenderServiceTest, MovingViewGetsHalfSizeJpegThenTheFullFrameAtRest) {
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
  auto stream = client_->renderer().Session(&ctx);
  v1::RenderControl c;
  c.set_control_id(1);
  *c.mutable_params() = Params(v1::CODEC_ESW);
  c.set_moving(true);
  ASSERT_TRUE(stream->Write(c));
  v1::RenderedFrame coarse, full;
  ASSERT_TRUE(stream->Read(&coarse));
  EXPECT_TRUE(coarse.coarse());
  EXPECT_EQ(coarse.width(), 48);
  EXPECT_EQ(coarse.height(), 40);
  EXPECT_EQ(coarse.format(), v1::IMAGE_JPEG);
  c.set_control_id(2);
  c.set_moving(false);
  ASSERT_TRUE(stream->Write(c));
  ASSERT_TRUE(stream->Read(&full));
  EXPECT_FALSE(full.coarse());
  EXPECT_EQ(full.width(), 96);
  EXPECT_EQ(full.format(), v1::IMAGE_PNG);
  stream->WritesDone();
  EXPECT_FALSE(stream->Read(&full));
  EXPECT_TRUE(stream->Finish().ok());
}

// A cold study's first frame at rest comes first as a preview from ESW's cube means (half
// the size, JPEG, more_follows), then in full; once a frame has been drawn, no more
// previews; KeyBlock previews from its KeyBlocks' means; the original has no coarse level;
// a viewer that does not say it takes previews gets none.
TEST_F(RenderServiceTest, ColdStudyGetsAPreviewFromTheCubeMeansThenTheFullFrame) {
  auto session = [&](v1::Codec codec, bool accept, int controls) {
    std::vector<v1::RenderControl> c;
    for (int i = 0; i < controls; ++i) c.push_back(Control(static_cast<uint64_t>(i + 1), Params(codec, i), false, accept));
    return Session(c);
  };
  std::vector<v1::RenderedFrame> f = session(v1::CODEC_ESW, true, 2);
  ASSERT_EQ(f.size(), 3u);
  EXPECT_EQ(f[0].error(), "");
  EXPECT_TRUE(f[0].more_follows());
  EXPECT_TRUE(f[0].coarse());
  EXPECT_EQ(f[0].method(), "preview");
  EXPECT_EQ(f[0].format(), v1::IMAGE_JPEG);
  EXPECT_EQ(f[0].width(), 48);
  EXPECT_EQ(f[0].height(), 40);
  EXPECT_EQ(f[0].control_id(), 1u);
  EXPECT_FALSE(f[1].more_follows());
  EXPECT_FALSE(f[1].coarse());
  EXPECT_EQ(f[1].control_id(), 1u);
  EXPECT_EQ(f[1].width(), 96);
  EXPECT_EQ(f[1].format(), v1::IMAGE_PNG);
  EXPECT_GT(f[1].frame_id(), f[0].frame_id());
  // The full frame is the one a session without previews gets.
  EXPECT_EQ(f[1].image(), client_->Render(Params(v1::CODEC_ESW)).value().image());
  EXPECT_FALSE(f[2].more_follows());  // frame 1 of a study already drawn from
  EXPECT_EQ(f[2].control_id(), 2u);
  EXPECT_GT(f[1].timings().total_ms(), 0);
  EXPECT_GE(f[1].timings().total_ms(), f[1].timings().cast_ms());
  EXPECT_EQ(session(v1::CODEC_ORIGINAL, true, 1).size(), 1u);
  // KeyBlock: one value per 8x8x8 block, the mean of the KeyBlock it refers to.
  std::vector<v1::RenderedFrame> k = session(v1::CODEC_KEYBLOCK, true, 1);
  ASSERT_EQ(k.size(), 2u);
  EXPECT_TRUE(k[0].more_follows());
  EXPECT_EQ(k[0].method(), "preview");
  EXPECT_TRUE(absl::StrContains(k[0].note(), "KeyBlock means")) << k[0].note();
  EXPECT_EQ(k[0].width(), 48);
  EXPECT_FALSE(k[1].more_follows());
  EXPECT_EQ(k[1].image(), client_->Render(Params(v1::CODEC_KEYBLOCK)).value().image());
  service_->engine().Forget(id_);  // cold again
  EXPECT_EQ(session(v1::CODEC_ESW, false, 1).size(), 1u);
  EXPECT_EQ(session(v1::CODEC_ESW, true, 1).size(), 1u);  // the one just drawn warmed it
}

// Level of detail: a moving view whose coarse frame has no more pixels across than the
// coarse level has voxels is drawn from the coarse level (ESW's cube means: 18 across this
// 70x45x37 phantom); a larger one, and the frame at rest, from the bricks.
TEST_F(RenderServiceTest, MovingViewOfAStudyLargerThanItsFrameIsDrawnFromTheCoarseLevel) {
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
  auto stream = client_->renderer().Session(&ctx);
  auto send = [&](uint64_t id, int width, int height, bool moving) {
    v1::RenderControl c;
    c.set_control_id(id);
    *c.mutable_params() = Params(v1::CODEC_ESW);
    c.mutable_params()->set_width(width);
    c.mutable_params()->set_height(height);
    c.set_moving(moving);
    EXPECT_TRUE(stream->Write(c));
    v1::RenderedFrame f;
    EXPECT_TRUE(stream->Read(&f));
    EXPECT_EQ(f.error(), "");
    return f;
  };
  const v1::RenderedFrame small = send(1, 32, 24, true);
  EXPECT_EQ(small.method(), "coarse level");
  EXPECT_TRUE(small.coarse());
  EXPECT_EQ(small.width(), 16);
  EXPECT_EQ(small.height(), 12);
  EXPECT_EQ(send(2, 40, 36, true).method(), "");  // 20 pixels across: more than 18 voxels
  EXPECT_EQ(send(3, 32, 24, false).method(), "");  // at rest: the bricks
  stream->WritesDone();
  EXPECT_TRUE(stream->Finish().ok());
}

TEST_F(RenderServiceTest, PlaybackPrefetchesTheNextFramesBricks) {
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
  auto stream = client_->renderer().Session(&ctx);
  std::vector<v1::RenderedFrame> frames;
  for (int64_t t = 0; t < 4; ++t) {
    v1::RenderControl c;
    c.set_control_id(t + 1);
    *c.mutable_params() = Params(v1::CODEC_ESW, t);
    ASSERT_TRUE(stream->Write(c));
    v1::RenderedFrame f;
    ASSERT_TRUE(stream->Read(&f));
    frames.push_back(f);
    // Give the prefetch of frame t + 1 time to finish (it runs while the frame travels).
    std::this_thread::sleep_for(std::chrono::milliseconds(300));
  }
  stream->WritesDone();
  ASSERT_TRUE(stream->Finish().ok());
  EXPECT_GT(frames[0].cache_misses(), 0u);
  for (int t = 1; t < 4; ++t) {
    EXPECT_EQ(frames[t].frame(), t);
    EXPECT_EQ(frames[t].cache_misses(), 0u) << "frame " << t << " was prefetched";
  }
  EXPECT_GT(service_->cache_stats().prefetched, 0u);
}

TEST_F(RenderServiceTest, BadControlIsAnsweredWithItsErrorAndTheSessionGoesOn) {
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(30));
  auto stream = client_->renderer().Session(&ctx);
  v1::RenderControl c;
  c.set_control_id(1);
  *c.mutable_params() = Params(v1::CODEC_ESW);
  c.mutable_params()->set_tf("no-such-preset");
  ASSERT_TRUE(stream->Write(c));
  v1::RenderedFrame f;
  ASSERT_TRUE(stream->Read(&f));
  EXPECT_EQ(f.control_id(), 1u);
  EXPECT_NE(f.error_code(), 0);
  EXPECT_NE(f.error().find("no-such-preset"), std::string::npos) << f.error();
  EXPECT_TRUE(f.image().empty());
  c.set_control_id(2);
  *c.mutable_params() = Params(v1::CODEC_ESW);
  ASSERT_TRUE(stream->Write(c));
  ASSERT_TRUE(stream->Read(&f));
  EXPECT_EQ(f.control_id(), 2u);
  EXPECT_EQ(f.error_code(), 0);
  EXPECT_FALSE(f.image().empty());
  stream->WritesDone();
  EXPECT_TRUE(stream->Finish().ok());
}

// Automatic transfer functions through the service (thesis ch. 4): designed for a study's
// frame, used by name in RenderParams, re-cut and edited per control inside a session.
TEST_F(RenderServiceTest, AutomaticTransferFunctionIsDesignedRenderedAndEditedInASession) {
  const std::string nested = store_->Add(testing::NestedSpheresPhantom(3), "nested").value().id;
  v1::DesignTfRequest q;
  q.set_study_id(nested);
  q.set_clusters(3);
  q.set_want_histogram(true);
  v1::DesignedTf tf;
  {
    grpc::ClientContext ctx;
    const grpc::Status st = client_->renderer().DesignTransferFunction(&ctx, q, &tf);
    ASSERT_TRUE(st.ok()) << st.error_message();
  }
  EXPECT_FALSE(tf.tf_id().empty());
  EXPECT_EQ(tf.clusters(), 3);
  EXPECT_GT(tf.boundary_voxels(), 1000);
  EXPECT_EQ(tf.histogram_png().substr(1, 3), "PNG");
  EXPECT_NE(tf.tf_json().find("\"clusters\""), std::string::npos);

  v1::RenderParams p;
  p.set_study_id(nested);
  p.set_width(64);
  p.set_height(64);
  p.set_format(v1::IMAGE_PNG);
  p.set_background("transparent");  // PNG alpha: the coverage
  p.mutable_cluster_tf()->set_tf_id(tf.tf_id());
  auto alpha = [&](const v1::RenderedFrame& f) {
    double a = 0;
    const std::vector<uint8_t> px = Pixels(f);
    for (size_t i = 3; i < px.size(); i += 4) a += px[i];
    return a;
  };
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
  auto stream = client_->renderer().Session(&ctx);
  v1::RenderControl c;
  std::vector<v1::RenderedFrame> frames;
  auto send = [&](uint64_t id, const v1::RenderParams& params) {
    c.set_control_id(id);
    *c.mutable_params() = params;
    ASSERT_TRUE(stream->Write(c));
    v1::RenderedFrame f;
    ASSERT_TRUE(stream->Read(&f));
    ASSERT_EQ(f.control_id(), id);
    frames.push_back(f);
  };
  send(1, p);
  ASSERT_EQ(frames[0].error_code(), 0) << frames[0].error();
  const double shown = alpha(frames[0]);
  EXPECT_GT(shown, 0);
  // Every cluster made transparent in the next control: nothing shows, no brick sampled.
  v1::RenderParams clear = p;
  for (int id = 1; id <= 3; ++id) {
    v1::ClusterEdit* e = clear.mutable_cluster_tf()->add_edits();
    e->set_id(id);
    e->set_set_opacity(true);
    e->set_opacity(0);
  }
  send(2, clear);
  ASSERT_EQ(frames[1].error_code(), 0) << frames[1].error();
  EXPECT_EQ(alpha(frames[1]), 0);
  EXPECT_EQ(frames[1].bricks_skipped(), frames[1].bricks_total());
  // Back to the design: the same image as the first frame. A re-cut to one cluster shows
  // every boundary in one colour, still something.
  send(3, p);
  EXPECT_EQ(frames[2].image(), frames[0].image());
  v1::RenderParams one = p;
  one.mutable_cluster_tf()->set_clusters(1);
  send(4, one);
  ASSERT_EQ(frames[3].error_code(), 0) << frames[3].error();
  EXPECT_GT(alpha(frames[3]), 0);
  EXPECT_NE(frames[3].image(), frames[0].image());
  // A new LH bandwidth re-clusters: one wide mode for everything, a different image; back
  // to the design's bandwidth, the first image again.
  v1::RenderParams wide = p;
  wide.mutable_cluster_tf()->set_bandwidth_lh_percent(90);
  send(41, wide);
  ASSERT_EQ(frames[4].error_code(), 0) << frames[4].error();
  EXPECT_NE(frames[4].image(), frames[0].image());
  send(42, p);
  EXPECT_EQ(frames[5].image(), frames[0].image());
  frames.erase(frames.begin() + 4, frames.begin() + 6);
  // Bad edits and names are answered with their error; the session goes on.
  v1::RenderParams bad = p;
  bad.mutable_cluster_tf()->add_edits()->set_id(9);
  send(5, bad);
  EXPECT_EQ(frames[4].error_code(), static_cast<int>(grpc::StatusCode::INVALID_ARGUMENT));
  EXPECT_NE(frames[4].error().find("no cluster 9"), std::string::npos) << frames[4].error();
  v1::RenderParams unknown = p;
  unknown.mutable_cluster_tf()->set_tf_id("feedfacefeedface");
  send(6, unknown);
  EXPECT_EQ(frames[5].error_code(), static_cast<int>(grpc::StatusCode::NOT_FOUND));
  v1::RenderParams other = p;
  other.set_study_id(id_);
  send(7, other);
  EXPECT_EQ(frames[6].error_code(), static_cast<int>(grpc::StatusCode::INVALID_ARGUMENT));
  send(8, p);
  EXPECT_EQ(frames[7].image(), frames[0].image());
  stream->WritesDone();
  EXPECT_TRUE(stream->Finish().ok());

  // Design errors: an unknown study, a frame outside it.
  q.set_frame(5);
  grpc::ClientContext c2;
  EXPECT_EQ(client_->renderer().DesignTransferFunction(&c2, q, &tf).error_code(), grpc::StatusCode::OUT_OF_RANGE);
  q.set_frame(0);
  q.set_study_id("0000000000000000");
  grpc::ClientContext c3;
  EXPECT_EQ(client_->renderer().DesignTransferFunction(&c3, q, &tf).error_code(), grpc::StatusCode::NOT_FOUND);
}

// A CT-like fork (HU = stored - 1000) for vessel modelling through the service.
Study VesselPhantom() {
  Study s = Study::Create({48, 40, 40, 1}, VoxelType::kU16).value();
  s.modality = "CT";
  s.rescale_intercept = -1000;
  auto f = s.Frame<uint16_t>(0);
  auto dist = [](double px, double py, double pz, double ax, double ay, double bx, double by) {
    const double abx = bx - ax, aby = by - ay, apx = px - ax, apy = py - ay;
    const double t = std::clamp((abx * apx + aby * apy) / (abx * abx + aby * aby), 0.0, 1.0);
    return std::sqrt((apx - t * abx) * (apx - t * abx) + (apy - t * aby) * (apy - t * aby) + (pz - 20) * (pz - 20));
  };
  for (int z = 0; z < 40; ++z)
    for (int y = 0; y < 40; ++y)
      for (int x = 0; x < 48; ++x) {
        const double d = std::min({dist(x, y, z, 3, 20, 22, 20) - 4, dist(x, y, z, 22, 20, 44, 6) - 2.5,
                                   dist(x, y, z, 22, 20, 44, 34) - 3});
        f[s.Index(x, y, z)] = static_cast<uint16_t>(d <= 0 ? 1400 : 1000);
      }
  return s;
}

TEST_F(RenderServiceTest, VesselTreeIsModelledAndFilledInASimulationSession) {
  const std::string fork = store_->Add(VesselPhantom(), "fork").value().id;
  v1::ModelVesselsRequest q;
  q.set_study_id(fork);
  q.set_seed_lo(300);
  q.set_seed_hi(500);
  q.set_allowed_lo(200);
  q.set_allowed_hi(500);
  v1::VesselTree tree;
  {
    grpc::ClientContext ctx;
    const grpc::Status st = client_->renderer().ModelVessels(&ctx, q, &tree);
    ASSERT_TRUE(st.ok()) << st.error_message();
  }
  EXPECT_EQ(tree.branches(), 3);
  EXPECT_GT(tree.segments(), 40);
  EXPECT_GT(tree.volume_ml(), 0);
  EXPECT_NE(tree.tree_json().find("\"branches\""), std::string::npos);

  v1::RenderParams p;
  p.set_study_id(fork);
  p.set_width(96);
  p.set_height(80);
  p.set_window(500);
  p.set_level(200);
  p.set_format(v1::IMAGE_PNG);
  v1::FlowParams* f = p.mutable_flow();
  f->set_tree_id(tree.tree_id());
  f->set_q0_ml_per_s(0.01);
  f->set_v0_ml(tree.volume_ml() * 0.8);
  f->set_steps(4);
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
  auto stream = client_->renderer().Session(&ctx);
  std::vector<v1::RenderedFrame> frames;
  auto send = [&](uint64_t id, const v1::RenderParams& params) {
    v1::RenderControl c;
    c.set_control_id(id);
    *c.mutable_params() = params;
    ASSERT_TRUE(stream->Write(c));
    v1::RenderedFrame fr;
    ASSERT_TRUE(stream->Read(&fr));
    ASSERT_EQ(fr.control_id(), id);
    frames.push_back(fr);
  };
  // Start the injection, advance time: the MIP is rendered once, the trails grow.
  for (int k = 0; k < 4; ++k) {
    p.mutable_flow()->set_step(k);
    send(k + 1, p);
    ASSERT_EQ(frames[k].error_code(), 0) << frames[k].error();
    EXPECT_EQ(frames[k].method(), "flow");
  }
  EXPECT_EQ(frames[0].note(), "MIP rendered; trails drawn");
  EXPECT_EQ(frames[3].note(), "MIP reused; trails drawn");
  auto differing = [&](const v1::RenderedFrame& a, const v1::RenderedFrame& b) {
    const std::vector<uint8_t> x = Pixels(a), y = Pixels(b);
    int64_t n = 0;
    for (size_t i = 0; i < x.size(); ++i) n += x[i] != y[i];
    return n;
  };
  EXPECT_GT(differing(frames[0], frames[3]), 50) << "the fluid advanced";
  // Change the view: the MIP is rendered again.
  p.set_azimuth_deg(40);
  send(10, p);
  ASSERT_EQ(frames[4].error_code(), 0) << frames[4].error();
  EXPECT_EQ(frames[4].note(), "MIP rendered; trails drawn");
  EXPECT_GT(differing(frames[3], frames[4]), 50);
  // Bad controls are answered with their error; the session goes on.
  v1::RenderParams bad = p;
  bad.mutable_flow()->set_step(4);
  send(11, bad);
  EXPECT_EQ(frames[5].error_code(), static_cast<int>(grpc::StatusCode::OUT_OF_RANGE));
  bad = p;
  bad.set_mode(v1::RENDER_DVR);
  send(12, bad);
  EXPECT_EQ(frames[6].error_code(), static_cast<int>(grpc::StatusCode::INVALID_ARGUMENT));
  bad = p;
  bad.mutable_flow()->set_tree_id("feedfacefeedface");
  send(13, bad);
  EXPECT_EQ(frames[7].error_code(), static_cast<int>(grpc::StatusCode::NOT_FOUND));
  bad = p;
  bad.set_study_id(id_);
  send(14, bad);
  EXPECT_EQ(frames[8].error_code(), static_cast<int>(grpc::StatusCode::INVALID_ARGUMENT));
  send(15, p);
  EXPECT_EQ(frames[9].image(), frames[4].image()) << "the same state, the same frame";
  stream->WritesDone();
  EXPECT_TRUE(stream->Finish().ok());

  // Modelling errors: no seeds, a frame outside the study.
  q.set_seed_lo(5000);
  q.set_seed_hi(6000);
  grpc::ClientContext c2;
  EXPECT_EQ(client_->renderer().ModelVessels(&c2, q, &tree).error_code(), grpc::StatusCode::NOT_FOUND);
  q.set_frame(3);
  grpc::ClientContext c3;
  EXPECT_EQ(client_->renderer().ModelVessels(&c3, q, &tree).error_code(), grpc::StatusCode::OUT_OF_RANGE);
}


// ---- Slices (issue 20) -------------------------------------------------------------------------

v1::RenderParams SliceParams(const std::string& id, v1::Codec codec, const std::string& plane, int64_t index) {
  v1::RenderParams p;
  p.set_study_id(id);
  p.set_codec(codec);
  p.mutable_slice()->set_plane(plane);
  p.mutable_slice()->set_index(index);
  p.set_window(400);
  p.set_level(40);
  p.set_format(v1::IMAGE_PNG);
  return p;
}

// The grey of each stored voxel of axial slice k of `s`'s frame t through DICOM's linear VOI.
std::vector<uint8_t> WindowedAxial(const Study& s, int64_t t, int64_t k, const mpr::Window& w) {
  std::vector<uint8_t> out;
  for (int64_t y = 0; y < s.dims().y; ++y)
    for (int64_t x = 0; x < s.dims().x; ++x)
      out.push_back(mpr::VoiLinear8(s.StoredValue(x, y, k, t) * s.rescale_slope + s.rescale_intercept, w));
  return out;
}

std::vector<uint8_t> GreyOf(const v1::RenderedFrame& f) {
  const Rgba8Image img = DecodePng(f.image()).value();
  std::vector<uint8_t> g;
  for (size_t i = 0; i < img.rgba.size(); i += 4) g.push_back(img.rgba[i]);
  return g;
}

TEST_F(RenderServiceTest, AxialSliceAtNativeSpacingIsTheStoredVoxelsWindowedPixelForPixel) {
  const mpr::Window w{400, 40};
  // The original: its stored voxels. The ESW encoding: its decoded voxels, from the bricks
  // the slice crosses only.
  const Study esw = esw::EswReader::Open(container::MemorySource(esw_bytes_, "x.esw")).value()->DecodeFrame(2).value();
  for (v1::Codec codec : {v1::CODEC_ORIGINAL, v1::CODEC_ESW}) {
    v1::RenderParams p = SliceParams(id_, codec, "axial", 18);
    p.set_frame(2);
    auto f = client_->Render(p);
    ASSERT_TRUE(f.ok()) << f.status();
    EXPECT_EQ(f->width(), 70);
    EXPECT_EQ(f->height(), 45);
    EXPECT_EQ(f->method(), "slice");
    EXPECT_EQ(f->edges().left(), "R");
    EXPECT_EQ(f->edges().right(), "L");
    EXPECT_EQ(f->edges().top(), "A");
    EXPECT_EQ(f->edges().bottom(), "P");
    EXPECT_DOUBLE_EQ(f->window(), 400);
    EXPECT_DOUBLE_EQ(f->level(), 40);
    EXPECT_DOUBLE_EQ(f->slice().column_mm(), 1);
    const std::vector<uint8_t> want =
        codec == v1::CODEC_ORIGINAL ? WindowedAxial(study_, 2, 18, w) : WindowedAxial(esw, 0, 18, w);
    EXPECT_EQ(GreyOf(*f), want) << v1::Codec_Name(codec);
    if (codec == v1::CODEC_ESW) {
      // 70 x 45 x 37 is 3 x 2 x 2 bricks; z = 18 lies in the lower layer.
      EXPECT_EQ(f->bricks_total(), 12);
      EXPECT_EQ(f->bricks_skipped(), 6);
    }
  }
}

TEST_F(RenderServiceTest, SlicePresetsAndDefaultsByModality) {
  v1::RenderParams p = SliceParams(id_, v1::CODEC_ORIGINAL, "coronal", 22);
  p.clear_window();
  p.clear_level();
  auto f = client_->Render(p);  // CT: the abdomen preset
  ASSERT_TRUE(f.ok()) << f.status();
  EXPECT_DOUBLE_EQ(f->window(), 400);
  EXPECT_DOUBLE_EQ(f->level(), 50);
  EXPECT_EQ(f->height(), 37);
  EXPECT_EQ(f->edges().top(), "S");
  p.set_window_preset("lung");
  f = client_->Render(p);
  ASSERT_TRUE(f.ok()) << f.status();
  EXPECT_DOUBLE_EQ(f->window(), 1500);
  EXPECT_DOUBLE_EQ(f->level(), -600);
  p.set_window_preset("lungs");
  f = client_->Render(p);
  ASSERT_FALSE(f.ok());
  EXPECT_NE(f.status().message().find("mediastinum"), std::string::npos) << f.status();
  // A slab of DVR is refused; an index outside the volume names it.
  p.set_window_preset("");
  p.set_mode(v1::RENDER_DVR);
  EXPECT_EQ(client_->Render(p).status().code(), absl::StatusCode::kInvalidArgument);
  p.set_mode(v1::RENDER_MIP);
  p.mutable_slice()->set_index(45);
  f = client_->Render(p);
  ASSERT_FALSE(f.ok());
  EXPECT_NE(f.status().message().find("index 45"), std::string::npos) << f.status();
}

TEST_F(RenderServiceTest, ProjectionsWithoutAWindowAreWindowedByTheirPercentiles) {
  v1::RenderParams p = Params(v1::CODEC_ORIGINAL);
  p.set_mode(v1::RENDER_MIP);
  p.set_tf("");
  auto f = client_->Render(p);
  ASSERT_TRUE(f.ok()) << f.status();
  // The MIP's own values: background 1000..1039 stored (0..39 HU) and the blob (1400 HU).
  EXPECT_GT(f->window(), 1);
  EXPECT_LT(f->window(), 1500);
  EXPECT_GT(f->level(), 0);
  const Rgba8Image img = DecodePng(f->image()).value();
  int white = 0;
  for (size_t i = 0; i < img.rgba.size(); i += 4) white += img.rgba[i] == 255;
  EXPECT_GT(white, 0) << "the blob reaches the top of the window";
  // A named window is used as given.
  p.set_window_preset("bone");
  f = client_->Render(p);
  ASSERT_TRUE(f.ok()) << f.status();
  EXPECT_DOUBLE_EQ(f->window(), 2000);
}

TEST_F(RenderServiceTest, MeasureGivesHuDistanceAndAreaOnASlice) {
  v1::MeasureRequest q;
  q.set_study_id(id_);
  q.set_codec(v1::CODEC_ORIGINAL);
  *q.mutable_on() = SliceParams(id_, v1::CODEC_ORIGINAL, "axial", 18);
  // The blob's centre (20, 22, 18) and 3, 4 voxels away (spacing 1 mm).
  for (double v : {20.0, 22.0, 23.0, 26.0}) q.add_pixels(v);
  grpc::ClientContext ctx;
  v1::MeasureResult r;
  grpc::Status s = client_->renderer().Measure(&ctx, q, &r);
  ASSERT_TRUE(s.ok()) << s.error_message();
  ASSERT_EQ(r.values_size(), 2);
  EXPECT_DOUBLE_EQ(r.stored_values(0), 2400);
  EXPECT_DOUBLE_EQ(r.values(0), 1400);
  EXPECT_EQ(r.unit(), "HU");
  EXPECT_DOUBLE_EQ(r.distance_mm(), 5);
  // A 4 x 3 mm rectangle.
  q.clear_pixels();
  for (double v : {10.0, 10.0, 14.0, 10.0, 14.0, 13.0, 10.0, 13.0}) q.add_pixels(v);
  q.set_polygon(true);
  grpc::ClientContext ctx2;
  s = client_->renderer().Measure(&ctx2, q, &r);
  ASSERT_TRUE(s.ok()) << s.error_message();
  EXPECT_DOUBLE_EQ(r.area_mm2(), 12);
  EXPECT_DOUBLE_EQ(r.distance_mm(), 14);  // the perimeter
  // Outside the volume: refused, naming the point.
  q.clear_pixels();
  for (double v : {10.0, 10.0, 500.0, 10.0}) q.add_pixels(v);
  q.set_polygon(false);
  grpc::ClientContext ctx3;
  s = client_->renderer().Measure(&ctx3, q, &r);
  EXPECT_EQ(s.error_code(), grpc::StatusCode::INVALID_ARGUMENT);
  EXPECT_NE(s.error_message().find("point 1"), std::string::npos) << s.error_message();
}

TEST_F(RenderServiceTest, OneSessionDrivesThreeLinkedPlanesAndA3dViewAroundACrosshair) {
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::seconds(60));
  auto stream = client_->renderer().Session(&ctx);
  const mpr::Vec3 cross = mpr::IndexToPatient(study_, {20, 22, 18});
  auto control = [&](uint64_t id, double azimuth, const mpr::Vec3& at) {
    v1::RenderControl c;
    c.set_control_id(id);
    for (double x : at) c.add_crosshair(x);
    for (const char* plane : {"axial", "coronal", "sagittal"}) {
      v1::SessionView* v = c.add_views();
      v->set_view_id(plane);
      *v->mutable_params() = SliceParams(id_, v1::CODEC_ORIGINAL, plane, 0);
      v->set_follow_crosshair(true);
    }
    v1::SessionView* v = c.add_views();
    v->set_view_id("3d");
    *v->mutable_params() = Params(v1::CODEC_ORIGINAL);
    v->mutable_params()->set_azimuth_deg(azimuth);
    return c;
  };
  auto read = [&](size_t n) {
    std::map<std::string, v1::RenderedFrame> got;
    v1::RenderedFrame f;
    for (size_t i = 0; i < n && stream->Read(&f); ++i) {
      EXPECT_EQ(f.error(), "") << f.view_id();
      got[f.view_id()] = f;
    }
    return got;
  };
  ASSERT_TRUE(stream->Write(control(1, 30, cross)));
  std::map<std::string, v1::RenderedFrame> got = read(4);
  ASSERT_EQ(got.size(), 4u);
  // Each plane cuts through the crosshair, which falls on its voxel in every slice.
  ASSERT_EQ(got["axial"].crosshair_px_size(), 2);
  EXPECT_DOUBLE_EQ(got["axial"].crosshair_px(0), 20);
  EXPECT_DOUBLE_EQ(got["axial"].crosshair_px(1), 22);
  ASSERT_EQ(got["coronal"].crosshair_px_size(), 2);
  EXPECT_DOUBLE_EQ(got["coronal"].crosshair_px(0), 20);
  EXPECT_DOUBLE_EQ(got["coronal"].crosshair_px(1), 36 - 18);  // superior up
  ASSERT_EQ(got["sagittal"].crosshair_px_size(), 2);
  EXPECT_DOUBLE_EQ(got["sagittal"].crosshair_px(0), 22);
  // The blob's centre is at the crosshair: white in every plane there.
  const std::vector<uint8_t> ax = GreyOf(got["axial"]);
  EXPECT_EQ(ax[22 * 70 + 20], 255);
  EXPECT_EQ(got["3d"].method(), "");
  // Only the 3-D view turns: only it is drawn again.
  ASSERT_TRUE(stream->Write(control(2, 60, cross)));
  got = read(1);
  ASSERT_EQ(got.size(), 1u);
  EXPECT_EQ(got.begin()->first, "3d");
  // The crosshair moves: the planes follow; the 3-D view did not change.
  ASSERT_TRUE(stream->Write(control(3, 60, mpr::IndexToPatient(study_, {5, 6, 7}))));
  got = read(3);
  ASSERT_EQ(got.size(), 3u);
  EXPECT_EQ(got.count("3d"), 0u);
  EXPECT_DOUBLE_EQ(got["axial"].crosshair_px(0), 5);
  EXPECT_DOUBLE_EQ(got["axial"].crosshair_px(1), 6);
  // The axial plane now cuts at k = 7: its pixels are that slice's voxels.
  EXPECT_EQ(GreyOf(got["axial"]), WindowedAxial(study_, 0, 7, mpr::Window{400, 40}));
  stream->WritesDone();
  v1::RenderedFrame rest;
  EXPECT_FALSE(stream->Read(&rest));
  EXPECT_TRUE(stream->Finish().ok());
}

// ---- Honest lossy handling (issue 20 item 5) --------------------------------------------------
//
// Every frame names its source (the original, or the codec with its parameters, measured
// maximum error and PSNR) and whether it is lossy; frames from a lossy source carry the
// burned-in LOSSY label unless switched off, originals never unless asked; serve's
// --full-quality-source decides what a frame at rest that names no codec reads (the original
// by default; moving frames, coarse-level frames and previews the encoding, which say they are
// lossy); a missing font serves the frame without its burn-in and says so.

// The fixture's study with its ESW encoding measured as an encode job measures it (the
// newest encoding, so what a frame naming no codec reads when it does not read the original).
class FrameSourceTest : public RenderServiceTest {
 protected:
  void SetUp() override {
    RenderServiceTest::SetUp();
    auto reader = esw::EswReader::Open(container::MemorySource(esw_bytes_, "phantom.esw")).value();
    const StudyError err = CompareStudies(study_, reader->DecodeAll().value()).value();
    StoredEncoding e;
    e.codec = StoredCodec::kEsw;
    e.params = {{"codebook_bits", "12"}};
    e.max_abs_err = err.total.max_abs_err;
    e.psnr_range_db = err.total.psnr_range_db;
    ASSERT_GT(e.max_abs_err, 0) << "the default ESW coding is lossy";
    esw_ = store_->AddEncoding(id_, e, esw_bytes_).value();
  }

  // Straight from the front (the anterior view), large enough for the label to show.
  v1::RenderParams Params(v1::Codec codec) const {
    v1::RenderParams p = RenderServiceTest::Params(codec);
    p.set_width(160);
    p.set_height(128);
    p.set_azimuth_deg(0);
    p.set_elevation_deg(0);
    return p;
  }

  v1::RenderedFrame Render(const v1::RenderParams& p) const {
    absl::StatusOr<v1::RenderedFrame> f = client_->Render(p);
    EXPECT_TRUE(f.ok()) << f.status();
    return f.ok() ? *std::move(f) : v1::RenderedFrame{};
  }

  void ExpectEsw(const v1::RenderedFrame& f, const std::string& what) const {
    const v1::SourceInfo& s = f.source();
    EXPECT_EQ(s.codec(), v1::CODEC_ESW) << what;
    EXPECT_TRUE(s.lossy()) << what;
    EXPECT_EQ(s.max_abs_err(), esw_.max_abs_err) << what;
    EXPECT_EQ(s.psnr_range_db(), esw_.psnr_range_db) << what;
    EXPECT_EQ(s.params().at("codebook_bits"), "12") << what;
  }
  static void ExpectOriginal(const v1::RenderedFrame& f, const std::string& what) {
    EXPECT_EQ(f.source().codec(), v1::CODEC_ORIGINAL) << what;
    EXPECT_FALSE(f.source().lossy()) << what;
    EXPECT_EQ(f.source().max_abs_err(), 0) << what;
    EXPECT_EQ(f.source().label(), "ORIGINAL") << what;
  }

  StoredEncoding esw_;
};

// Pixels of RGBA frames `a` and `b` (FrameSourceTest::Params' 160 wide) that differ: how
// many, and how far right and down they reach.
struct PixelDiff {
  int count = 0, x1 = -1, y1 = -1;
  bool amber = false;  // a differing pixel of `b` is the LOSSY label's amber
};
PixelDiff Diff(const std::vector<uint8_t>& a, const std::vector<uint8_t>& b) {
  PixelDiff d;
  for (size_t i = 0; i + 3 < a.size() && i + 3 < b.size(); i += 4) {
    if (a[i] == b[i] && a[i + 1] == b[i + 1] && a[i + 2] == b[i + 2]) continue;
    ++d.count;
    d.x1 = std::max(d.x1, static_cast<int>(i / 4 % 160));
    d.y1 = std::max(d.y1, static_cast<int>(i / 4 / 160));
    d.amber |= b[i] > 240 && b[i + 1] > 150 && b[i + 1] < 210 && b[i + 2] < 20;
  }
  return d;
}

TEST_F(FrameSourceTest, EveryFrameNamesItsSourceEdgesAndPixelSize) {
  const v1::RenderedFrame esw = Render(Params(v1::CODEC_ESW));
  ExpectEsw(esw, "esw");
  // The measured error in HU (slope 1) and the codec, as the label burns them in.
  EXPECT_EQ(esw.source().label(), absl::StrCat("LOSSY ESW max err ", esw_.max_abs_err, " HU"));
  // The anterior view: the patient's right on the image left, head up.
  EXPECT_EQ(esw.edges().left(), "R");
  EXPECT_EQ(esw.edges().right(), "L");
  EXPECT_EQ(esw.edges().top(), "S");
  EXPECT_EQ(esw.edges().bottom(), "I");
  EXPECT_GT(esw.mm_per_pixel(), 0);
  const v1::RenderedFrame original = Render(Params(v1::CODEC_ORIGINAL));
  ExpectOriginal(original, "original");
  EXPECT_EQ(original.mm_per_pixel(), esw.mm_per_pixel()) << "the same view of the same grid";
}

TEST_F(FrameSourceTest, AtRestAFrameNamingNoCodecIsTheOriginal) {
  const v1::RenderedFrame f = Render(Params(v1::CODEC_UNSPECIFIED));
  ExpectOriginal(f, "unspecified at rest");
  EXPECT_EQ(Pixels(f), Pixels(Render(Params(v1::CODEC_ORIGINAL))));
  // A codec named is the codec read, whatever the policy.
  ExpectEsw(Render(Params(v1::CODEC_ESW)), "esw named");
}

TEST_F(FrameSourceTest, MovingAndCoarseLevelFramesReadTheEncodingAndSaySo) {
  v1::RenderParams small = Params(v1::CODEC_UNSPECIFIED);
  small.set_width(32);  // a 16x12 coarse frame: fewer pixels across than the cube means' 18
  small.set_height(24);
  const std::vector<v1::RenderedFrame> f = Session({Control(1, Params(v1::CODEC_UNSPECIFIED), true),
                                                    Control(2, small, true), Control(3, Params(v1::CODEC_UNSPECIFIED), false)});
  ASSERT_EQ(f.size(), 3u);
  EXPECT_TRUE(f[0].coarse());
  ExpectEsw(f[0], "moving");
  EXPECT_EQ(f[1].method(), "coarse level");
  EXPECT_TRUE(f[1].source().lossy());
  EXPECT_EQ(f[1].source().label(), "LOSSY PREVIEW ESW coarse level");
  EXPECT_TRUE(absl::StrContains(f[1].source().params().at("coarse_level"), "cube means"))
      << f[1].source().params().at("coarse_level");
  EXPECT_FALSE(f[2].coarse());
  ExpectOriginal(f[2], "at rest after the motion");
}

TEST_F(FrameSourceTest, TheBestEncodingPolicyReadsTheEncodingAtRestToo) {
  StartService(FullQualitySource::kBestEncoding);
  ExpectEsw(Render(Params(v1::CODEC_UNSPECIFIED)), "best-encoding at rest");
  ExpectOriginal(Render(Params(v1::CODEC_ORIGINAL)), "original named");
  EXPECT_EQ(service_->engine().options().full_quality_source, FullQualitySource::kBestEncoding);
}

TEST_F(FrameSourceTest, APreviewIsLossyAndTheFullFrameAfterItTheOriginal) {
  v1::RenderParams turned = Params(v1::CODEC_UNSPECIFIED);
  turned.set_azimuth_deg(40);
  const std::vector<v1::RenderedFrame> f = Session(
      {Control(1, Params(v1::CODEC_UNSPECIFIED), false, true), Control(2, turned, false, true)});
  ASSERT_EQ(f.size(), 3u) << "a preview, its full frame, and no preview once the original is drawn";
  EXPECT_TRUE(f[0].more_follows());
  EXPECT_EQ(f[0].method(), "preview");
  EXPECT_EQ(f[0].source().codec(), v1::CODEC_ESW);
  EXPECT_TRUE(f[0].source().lossy());
  EXPECT_EQ(f[0].source().label(), "LOSSY PREVIEW ESW coarse level");
  ExpectOriginal(f[1], "the full frame");
  ExpectOriginal(f[2], "the next control");
}

TEST_F(FrameSourceTest, LossyFramesCarryTheLabelUnlessSwitchedOff) {
  v1::RenderParams off = Params(v1::CODEC_ESW);
  off.mutable_burn_in()->set_no_lossy_label(true);
  const std::vector<uint8_t> labelled = Pixels(Render(Params(v1::CODEC_ESW))), plain = Pixels(Render(off));
  const PixelDiff d = Diff(plain, labelled);
  EXPECT_GT(d.count, 100) << "the label's letters";
  EXPECT_TRUE(d.amber);
  EXPECT_LT(d.y1, 128 / 4) << "one line at the top: the rest of the frame is as rendered";
  // An original frame has none, unless its source label is asked for.
  const std::vector<uint8_t> original = Pixels(Render(Params(v1::CODEC_ORIGINAL)));
  v1::RenderParams off_original = Params(v1::CODEC_ORIGINAL);
  off_original.mutable_burn_in()->set_no_lossy_label(true);
  EXPECT_EQ(original, Pixels(Render(off_original)));
  v1::RenderParams asked = Params(v1::CODEC_ORIGINAL);
  asked.mutable_burn_in()->set_source_label(true);
  const PixelDiff o = Diff(original, Pixels(Render(asked)));
  EXPECT_GT(o.count, 50);
  EXPECT_FALSE(o.amber) << "ORIGINAL is white";
  EXPECT_LT(o.y1, 128 / 4);
  // Orientation letters and the scale bar on request.
  v1::RenderParams all = off_original;
  all.mutable_burn_in()->set_orientation(true);
  all.mutable_burn_in()->set_scale_bar(true);
  const PixelDiff a = Diff(original, Pixels(Render(all)));
  EXPECT_GT(a.y1, 128 * 3 / 4) << "the bottom letter and the bar";
}

TEST_F(FrameSourceTest, SlicesFollowThePolicyAndCarryTheLabelOfALossySource) {
  // At rest naming no codec: the original's stored voxels, no label.
  v1::RenderParams p = SliceParams(id_, v1::CODEC_UNSPECIFIED, "axial", 18);
  const v1::RenderedFrame rest = Render(p);
  ExpectOriginal(rest, "slice at rest");
  EXPECT_EQ(GreyOf(rest), WindowedAxial(study_, 0, 18, mpr::Window{400, 40}));
  // Naming ESW: its decoded voxels, lossy, with the amber label unless switched off.
  p.set_codec(v1::CODEC_ESW);
  const v1::RenderedFrame labelled = Render(p);
  ExpectEsw(labelled, "ESW slice");
  EXPECT_TRUE(absl::StartsWith(labelled.source().label(), "LOSSY ESW")) << labelled.source().label();
  p.mutable_burn_in()->set_no_lossy_label(true);
  const v1::RenderedFrame plain = Render(p);
  const Study esw = esw::EswReader::Open(container::MemorySource(esw_bytes_, "x.esw")).value()->DecodeFrame(0).value();
  EXPECT_EQ(GreyOf(plain), WindowedAxial(esw, 0, 18, mpr::Window{400, 40}));
  const Rgba8Image a = DecodePng(labelled.image()).value(), b = DecodePng(plain.image()).value();
  int amber = 0, changed = 0;
  for (size_t i = 0; i < a.rgba.size(); i += 4) {
    changed += a.rgba[i] != b.rgba[i] || a.rgba[i + 2] != b.rgba[i + 2];
    amber += a.rgba[i] > 150 && a.rgba[i] > a.rgba[i + 2] + 80;
  }
  EXPECT_GT(amber, 0);
  EXPECT_LT(changed, static_cast<int>(a.rgba.size() / 4 / 2)) << "the label covers a corner, not the slice";
}

TEST_F(FrameSourceTest, AMissingFontServesTheFrameWithoutItsBurnInAndSaysSo) {
  v1::RenderParams off = Params(v1::CODEC_ESW);
  off.mutable_burn_in()->set_no_lossy_label(true);
  const std::string plain = Render(off).image();
  testing::ScopedEnv font("VOXCAST_FONT", "/no/such/font.ttf");
  const v1::RenderedFrame f = Render(Params(v1::CODEC_ESW));
  EXPECT_EQ(f.image(), plain);
  EXPECT_TRUE(absl::StrContains(f.note(), "without its burn-in")) << f.note();
  EXPECT_TRUE(absl::StrContains(f.note(), "/no/such/font.ttf")) << f.note();
  ExpectEsw(f, "the facts travel as fields still");
}

}  // namespace
}  // namespace voxcast
