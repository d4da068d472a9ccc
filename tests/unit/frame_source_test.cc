// Honest lossy handling (issue 20 item 5) through RenderService on a real StudyStore: every
// frame names its source (the original, or the codec with its parameters, measured maximum
// error and PSNR) and whether it is lossy; frames from a lossy source carry the burned-in
// LOSSY label unless switched off, originals never unless asked; serve's
// --full-quality-source decides what a frame at rest that names no codec reads (the
// original by default; moving frames, coarse-level frames and previews the encoding, which
// say they are lossy); a missing font serves the frame without its burn-in and says so.
#include <chrono>
#include <filesystem>
#include <memory>
#include <string>
#include <vector>

#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "client/lib/client.h"
#include "common/codec/container/byte_source.h"
#include "common/codec/esw/decoder.h"
#include "common/codec/esw/encoder.h"
#include "common/metrics/metrics.h"
#include "server/render/image_io.h"
#include "server/service/render_service.h"
#include "tests/testing/test_data.h"

namespace voxcast {
namespace {

// A CT blob (stored 2400, 1400 HU) over a background the bone transfer function hides.
Study CtPhantom() {
  Study s = Study::Create({70, 45, 37, 2}, VoxelType::kU16).value();
  s.modality = "CT";
  s.rescale_intercept = -1000;
  for (int64_t t = 0; t < 2; ++t) {
    auto f = s.Frame<uint16_t>(t);
    for (int64_t z = 0; z < 37; ++z)
      for (int64_t y = 0; y < 45; ++y)
        for (int64_t x = 0; x < 70; ++x) {
          const double d2 = (x - 30 - 4 * t) * (x - 30 - 4 * t) + (y - 22) * (y - 22) + (z - 18) * (z - 18);
          f[s.Index(x, y, z)] = static_cast<uint16_t>(d2 < 120 ? 2400 + (x * 7 + y * 3) % 200 : 1000 + (x + 2 * y + 3 * z) % 40);
        }
  }
  return s;
}

class FrameSourceTest : public ::testing::Test {
 protected:
  void SetUp() override {
    dir_ = testing::MakeTempDir("frame_source");
    store_ = StudyStore::Open(dir_).value();
    const Study study = CtPhantom();
    id_ = store_->Add(study, "ct phantom").value().id;
    // The ESW encoding with its error measured as an encode job measures it.
    std::string bytes;
    ASSERT_TRUE(esw::EncodeEsw(study, esw::EswOptions{}, bytes).ok());
    auto reader = esw::EswReader::Open(container::MemorySource(bytes, "phantom.esw")).value();
    const StudyError err = CompareStudies(study, reader->DecodeAll().value()).value();
    StoredEncoding e;
    e.codec = StoredCodec::kEsw;
    e.params = {{"codebook_bits", "12"}};
    e.max_abs_err = err.total.max_abs_err;
    e.psnr_range_db = err.total.psnr_range_db;
    ASSERT_GT(e.max_abs_err, 0) << "the default ESW coding is lossy";
    esw_ = store_->AddEncoding(id_, e, bytes).value();
    Start(FullQualitySource::kOriginal);
  }
  void TearDown() override {
    Stop();
    std::filesystem::remove_all(dir_);
  }

  void Start(FullQualitySource policy) {
    Stop();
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
  void Stop() {
    client_.reset();
    if (server_) server_->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(1));
    server_.reset();
    service_.reset();
  }

  v1::RenderParams Params(v1::Codec codec) const {
    v1::RenderParams p;
    p.set_study_id(id_);
    p.set_codec(codec);
    p.set_width(160);
    p.set_height(128);
    p.set_tf("ct-bone");
    p.set_format(v1::IMAGE_PNG);
    return p;
  }

  v1::RenderedFrame Render(const v1::RenderParams& p) const {
    absl::StatusOr<v1::RenderedFrame> f = client_->Render(p);
    EXPECT_TRUE(f.ok()) << f.status();
    return f.ok() ? *std::move(f) : v1::RenderedFrame{};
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

  Rgba8Image Pixels(const v1::RenderedFrame& f) const {
    const std::string path = dir_ + "/frame.png";
    testing::WriteBytes(path, f.image());
    return ReadPng(path).value();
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

  std::string dir_, id_;
  StoredEncoding esw_;
  std::unique_ptr<StudyStore> store_;
  std::unique_ptr<RenderServiceImpl> service_;
  std::unique_ptr<grpc::Server> server_;
  std::unique_ptr<VoxcastClient> client_;
};

// Pixels of `a` and `b` that differ: how many, and their bounding box.
struct PixelDiff {
  int count = 0, x1 = -1, y1 = -1;
  bool amber = false;  // a differing pixel of `b` is the LOSSY label's amber
};
PixelDiff Diff(const Rgba8Image& a, const Rgba8Image& b) {
  PixelDiff d;
  for (int y = 0; y < a.height; ++y)
    for (int x = 0; x < a.width; ++x) {
      const size_t i = (static_cast<size_t>(y) * a.width + x) * 4;
      if (a.rgba[i] == b.rgba[i] && a.rgba[i + 1] == b.rgba[i + 1] && a.rgba[i + 2] == b.rgba[i + 2]) continue;
      ++d.count;
      d.x1 = std::max(d.x1, x);
      d.y1 = std::max(d.y1, y);
      d.amber |= b.rgba[i] > 240 && b.rgba[i + 1] > 150 && b.rgba[i + 1] < 210 && b.rgba[i + 2] < 20;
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
  EXPECT_EQ(Pixels(f).rgba, Pixels(Render(Params(v1::CODEC_ORIGINAL))).rgba);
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
  Start(FullQualitySource::kBestEncoding);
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
  const Rgba8Image labelled = Pixels(Render(Params(v1::CODEC_ESW))), plain = Pixels(Render(off));
  const PixelDiff d = Diff(plain, labelled);
  EXPECT_GT(d.count, 100) << "the label's letters";
  EXPECT_TRUE(d.amber);
  EXPECT_LT(d.y1, 128 / 4) << "one line at the top: the rest of the frame is as rendered";
  // An original frame has none, unless its source label is asked for.
  const Rgba8Image original = Pixels(Render(Params(v1::CODEC_ORIGINAL)));
  v1::RenderParams off_original = Params(v1::CODEC_ORIGINAL);
  off_original.mutable_burn_in()->set_no_lossy_label(true);
  EXPECT_EQ(original.rgba, Pixels(Render(off_original)).rgba);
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
