// Typed requests (server/api/requests.h): every proto field survives proto -> struct ->
// proto at full precision, zeros become the documented defaults, and the one validation
// refuses what every front end must refuse.
#include "server/api/requests.h"

#include <set>

#include <gtest/gtest.h>
#include <google/protobuf/util/message_differencer.h>

#include "absl/strings/match.h"
#include "common/base/cli_args.h"
#include "server/api/render_flags.h"

namespace voxcast {
namespace {

using google::protobuf::Message;
using google::protobuf::util::MessageDifferencer;

// Every field of `m` (and of its sub-messages) holds a non-default value, so a round trip
// that drops or rounds any field shows. A field added to the proto without a value here (and
// so, likely, without a conversion) fails this check.
// `skip`: fields (by path) another test covers, where they exclude fields set here.
void ExpectEveryFieldSet(const Message& m, const std::string& path, const std::set<std::string>& skip = {}) {
  const auto* d = m.GetDescriptor();
  const auto* r = m.GetReflection();
  for (int i = 0; i < d->field_count(); ++i) {
    const auto* f = d->field(i);
    const std::string name = path + "." + f->name();
    if (skip.count(name)) continue;
    if (f->is_repeated()) {
      EXPECT_GT(r->FieldSize(m, f), 0) << name << " is empty";
      if (f->cpp_type() == google::protobuf::FieldDescriptor::CPPTYPE_MESSAGE) {
        for (int k = 0; k < r->FieldSize(m, f); ++k) ExpectEveryFieldSet(r->GetRepeatedMessage(m, f, k), name);
      }
    } else {
      EXPECT_TRUE(r->HasField(m, f)) << name << " is not set";
      if (f->cpp_type() == google::protobuf::FieldDescriptor::CPPTYPE_MESSAGE && r->HasField(m, f)) {
        ExpectEveryFieldSet(r->GetMessage(m, f), name);
      }
    }
  }
}

void ExpectSame(const Message& a, const Message& b) {
  std::string diff;
  MessageDifferencer d;
  d.ReportDifferencesToString(&diff);
  EXPECT_TRUE(d.Compare(a, b)) << diff;
}

v1::RenderParams FullRenderParams(bool flow) {
  v1::RenderParams p;
  p.set_study_id("0123456789abcdef");
  p.set_codec(v1::CODEC_KEYBLOCK);
  p.set_mode(flow ? v1::RENDER_MIP : v1::RENDER_DVR);
  p.set_frame(3);
  p.set_width(321);
  p.set_height(123);
  p.set_azimuth_deg(30.123456789012345);
  p.set_elevation_deg(-20.987654321098765);
  p.set_zoom(1.0000000000000002);
  p.set_perspective(true);
  p.set_fov_deg(33.333333333333336);
  p.set_tf("{\"points\": [[-1000, 0, 0, 0, 0], [3000, 1, 1, 1, 0.5]]}");
  p.set_window(400.00000000000006);
  p.set_level(-0.1);
  for (int64_t v : {1, 2, 3}) p.add_crop_lo(v);
  for (int64_t v : {40, 50, 60}) p.add_crop_hi(v);
  p.set_step(0.30000000000000004);
  p.set_no_shading(true);
  p.set_no_jitter(true);
  p.set_format(v1::IMAGE_WEBP);
  p.set_jpeg_quality(77);
  p.set_lossless(true);
  p.set_background("#1A2B3C");
  v1::BurnInParams* burn = p.mutable_burn_in();
  burn->set_no_lossy_label(true);
  burn->set_orientation(true);
  burn->set_scale_bar(true);
  burn->set_source_label(true);
  p.set_no_keyimage(true);
  p.set_backend("cpu");
  p.set_view("left");
  p.set_fit("tight");
  v1::ClusterTfParams* c = p.mutable_cluster_tf();
  c->set_tf_id("feedfacefeedface");
  c->set_clusters(5);
  c->set_bandwidth_lh_percent(7.123456789);
  c->set_three_step(true);
  c->set_bandwidth_xyz_mm(21.5);
  v1::ClusterEdit* e = c->add_edits();
  e->set_id(2);
  e->set_set_opacity(true);
  e->set_opacity(0.25f);
  for (float k : {0.1f, 0.2f, 0.3f}) e->add_colour(k);
  v1::FlowParams* f = p.mutable_flow();
  f->set_tree_id("cafebabecafebabe");
  f->set_q0_ml_per_s(4.000000000000001);
  f->set_v0_ml(80.5);
  f->set_steps(40);
  f->set_step(39);
  f->set_wash_steps(6.5);
  f->set_opacity(0.5f);
  p.set_window_preset("lung");
  return p;
}

TEST(Requests, RenderParamsRoundTripEveryField) {
  const v1::RenderParams p = FullRenderParams(false);
  // A slice excludes DVR, flow and cluster transfer functions: RenderParamsSliceRoundTrips.
  ExpectEveryFieldSet(p, "RenderParams", {"RenderParams.slice"});
  auto c = RenderCallFromProto(p);
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_EQ(c->view.camera.azimuth_deg, 30.123456789012345);  // not 6 significant digits
  EXPECT_EQ(c->view.step, 0.30000000000000004);
  ASSERT_TRUE(c->cluster_tf && c->flow);
  EXPECT_EQ(c->flow->q0_ml_per_s, 4.000000000000001);
  ExpectSame(ToProto(*c), p);
  // A flow render is over a MIP; the struct says so and converts back the same.
  const v1::RenderParams q = FullRenderParams(true);
  auto cq = RenderCallFromProto(q);
  ASSERT_TRUE(cq.ok()) << cq.status();
  ExpectSame(ToProto(*cq), q);
}

TEST(Requests, RenderParamsSliceRoundTrips) {
  // An oblique plane: every field but the named plane's.
  v1::RenderParams p;
  p.set_study_id("s");
  p.set_codec(v1::CODEC_ESW);
  p.set_mode(v1::RENDER_MINIP);
  p.set_frame(2);
  p.set_width(300);
  p.set_height(200);
  p.set_window_preset("bone");
  v1::SliceParams* q = p.mutable_slice();
  for (double v : {1.0000000000000002, -2.5, 3.25}) q->add_centre(v);
  for (double v : {0.1, 0.2, 0.9}) q->add_normal(v);
  for (double v : {0.0, -1.0, 0.30000000000000004}) q->add_up(v);
  q->set_pixel_mm(0.7000000000000001);
  q->set_slab_mm(5.5);
  ExpectEveryFieldSet(p.slice(), "SliceParams", {"SliceParams.plane", "SliceParams.index"});
  auto c = RenderCallFromProto(p);
  ASSERT_TRUE(c.ok()) << c.status();
  ASSERT_TRUE(c->slice.has_value());
  EXPECT_EQ(c->slice->mode, mpr::SlabMode::kMinIp);
  EXPECT_EQ(c->slice->width, 300);
  v1::RenderParams back = ToProto(*c);
  ExpectSame(back.slice(), p.slice());
  EXPECT_EQ(RenderCallFromProto(back)->slice, c->slice);
  // A named plane.
  p.clear_slice();
  p.set_mode(v1::RENDER_MODE_UNSPECIFIED);
  p.mutable_slice()->set_plane("coronal");
  p.mutable_slice()->set_index(17);
  c = RenderCallFromProto(p);
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_EQ(c->view.mode, RenderMode::kAverage);
  ExpectSame(ToProto(*c).slice(), p.slice());
  // Refused: a named plane with a normal, an oblique one without up, DVR, a short vector.
  p.mutable_slice()->add_normal(1);
  EXPECT_FALSE(RenderCallFromProto(p).ok());
  p.clear_slice();
  for (double v : {0.0, 0.0, 1.0}) p.mutable_slice()->add_normal(v);
  EXPECT_NE(RenderCallFromProto(p).status().message().find("up"), std::string::npos);
  for (double v : {0.0, 1.0}) p.mutable_slice()->add_up(v);
  EXPECT_NE(RenderCallFromProto(p).status().message().find("x, y, z"), std::string::npos);
  p.mutable_slice()->add_up(0);
  p.set_mode(v1::RENDER_DVR);
  EXPECT_NE(RenderCallFromProto(p).status().message().find("DVR"), std::string::npos);
}

TEST(Requests, RenderParamsZerosAreTheDefaults) {
  v1::RenderParams p;
  p.set_study_id("s");
  auto c = RenderCallFromProto(p);
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_EQ(c->view.width, 512);
  EXPECT_EQ(c->view.height, 512);
  EXPECT_EQ(c->view.camera.zoom, 1);
  EXPECT_EQ(c->view.camera.fov_deg, 30);
  EXPECT_EQ(c->view.step, 0.5);
  EXPECT_EQ(c->jpeg_quality, 85);
  EXPECT_FALSE(c->view.window.has_value());
  EXPECT_EQ(c->format, FrameFormat::kAuto);
  EXPECT_FALSE(c->lossless);
  EXPECT_EQ(c->background, FrameBackground{});  // black
  EXPECT_EQ(c->codec, EncodingChoice::kNewest);
  EXPECT_FALSE(c->cluster_tf || c->flow);
  // Converted back, the defaults are explicit and convert to the same struct again.
  auto again = RenderCallFromProto(ToProto(*c));
  ASSERT_TRUE(again.ok());
  ExpectSame(ToProto(*again), ToProto(*c));
  // An unspecified mode with flow trails means MIP.
  p.mutable_flow()->set_tree_id("t");
  EXPECT_EQ(RenderCallFromProto(p)->view.mode, RenderMode::kMip);
}

TEST(Requests, RenderFlagsAndProtoGiveTheSameCall) {
  // Both command lines parse with RenderCallFromFlags; what the client sends is ToProto of
  // it, and the server's RenderCallFromProto gives the same view back, bit for bit.
  CliArgs args;
  args.options = {{"azimuth", "30.123456789"}, {"elevation", "-12.5e-1"}, {"zoom", "1.75"}, {"size", "300x200"},
                  {"step", "0.25"},           {"window", "400"},          {"level", "40.000000001"},
                  {"mode", "mip"},            {"frame", "2"},             {"crop", "1,2,3,10,20,30"},
                  {"view", "inferior"},       {"fit", "box"}};
  args.switches = {"perspective", "no-shading", "no-jitter"};
  auto c = RenderCallFromFlags(args);
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_EQ(c->view.camera.azimuth_deg, 30.123456789);
  auto back = RenderCallFromProto(ToProto(*c));
  ASSERT_TRUE(back.ok());
  ExpectSame(ToProto(*back), ToProto(*c));
  EXPECT_EQ(back->view.camera.azimuth_deg, 30.123456789);
  EXPECT_EQ(*back->view.level, 40.000000001);
  EXPECT_EQ(back->view.camera.view, NamedView::kInferior);
  EXPECT_EQ(back->view.camera.fit, CameraFit::kBox);
  EXPECT_FALSE(back->view.jitter);
  // The defaults of a bare command line are the service's defaults: azimuth and elevation 0.
  auto bare = RenderCallFromFlags(CliArgs());
  ASSERT_TRUE(bare.ok());
  auto service_default = RenderCallFromProto(v1::RenderParams());
  ASSERT_TRUE(service_default.ok());
  bare->format = service_default->format;
  ExpectSame(ToProto(*bare), ToProto(*service_default));
}

TEST(Requests, ValidateRefusesWhatEveryFrontEndMust) {
  const StudyFacts study{4, "CT"};
  auto refused = [&](v1::RenderParams p, const std::string& mention) {
    auto c = RenderCallFromProto(p);
    absl::Status s = c.ok() ? ValidateRenderCall(*c, study, TfSources::kPresetOrJson) : c.status();
    EXPECT_FALSE(s.ok()) << mention;
    EXPECT_TRUE(absl::StrContains(s.message(), mention)) << s;
  };
  v1::RenderParams p;
  p.set_study_id("s");
  v1::RenderParams q = p;
  q.set_frame(4);
  refused(q, "frame 4 outside 0..3");
  q = p, q.set_view("frontal");
  refused(q, "view 'frontal': use anterior, posterior, left, right, superior or inferior");
  q = p, q.set_fit("sphere");
  refused(q, "fit 'sphere': use visible, tight or box");
  q = p, q.set_width(-1);
  refused(q, "size");
  q = p, q.set_width(kMaxImageEdge + 1);
  refused(q, "size");
  q = p, q.set_zoom(-2);
  refused(q, "zoom");
  q = p, q.set_step(1e-9);
  refused(q, "step");
  q = p, q.set_azimuth_deg(1e300);
  refused(q, "azimuth");
  q = p, q.set_window(-5), q.set_level(1);
  refused(q, "window must be positive");
  q = p, q.set_jpeg_quality(101);
  refused(q, "jpeg_quality");
  q = p, q.add_crop_lo(1);
  refused(q, "crop needs 3 lo and 3 hi");
  q = p, q.set_tf("../../etc/passwd");
  refused(q, "neither a preset name nor a JSON transfer function");
  q = p, q.mutable_flow()->set_tree_id("t"), q.mutable_flow()->set_step(40);
  refused(q, "flow.step 40 outside 0..31");
  q = p, q.mutable_flow()->set_tree_id("t"), q.set_mode(v1::RENDER_DVR);
  refused(q, "trails are drawn over a MIP");
  q = p, q.mutable_cluster_tf()->set_tf_id("x"), q.set_mode(v1::RENDER_MIP);
  refused(q, "cluster transfer functions are for DVR");
  q = p, q.mutable_cluster_tf()->set_tf_id("x"), q.mutable_cluster_tf()->add_edits()->add_colour(1);
  refused(q, "colour needs r, g, b");
  q = p, q.set_mode(static_cast<v1::RenderMode>(99));
  refused(q, "unknown render mode 99");
  q = p, q.set_format(static_cast<v1::ImageFormat>(7));
  refused(q, "format 7: unknown image format");
  q = p, q.set_jpeg_quality(-3);
  refused(q, "jpeg_quality -3 outside 1..100");
  q = p, q.set_background("blue");
  refused(q, "background 'blue'");
  q = p, q.set_format(v1::IMAGE_PNG), q.set_lossless(true);
  refused(q, "lossless: only the WebP format");
  // A valid request resolves the modality's default transfer function.
  auto ok = RenderCallFromProto(p);
  ASSERT_TRUE(ok.ok());
  ASSERT_TRUE(ValidateRenderCall(*ok, study, TfSources::kPresetOrJson).ok());
  EXPECT_EQ(ok->view.tf.ToJson(), TransferFunction::Preset("ct-bone")->ToJson());
}

// The frame's encoding on both command lines: --format (or the type of an image --out names),
// --quality, --lossless, --background-colour; errors name the flag.
TEST(Requests, FrameEncodingFlags) {
  CliArgs args;
  args.options = {{"format", "webp"}, {"quality", "70"}, {"background-colour", "#102030"}};
  args.switches = {"lossless"};
  auto c = RenderCallFromFlags(args);
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_EQ(c->format, FrameFormat::kWebp);
  EXPECT_EQ(c->jpeg_quality, 70);
  EXPECT_TRUE(c->lossless);
  EXPECT_EQ(c->background, (FrameBackground{.transparent = false, .r = 0x10, .g = 0x20, .b = 0x30}));
  EXPECT_TRUE(ValidateRenderView(*c).ok());
  auto back = RenderCallFromProto(ToProto(*c));
  ASSERT_TRUE(back.ok());
  EXPECT_EQ(back->format, FrameFormat::kWebp);
  EXPECT_EQ(back->background, c->background);
  EXPECT_TRUE(back->lossless);
  // --out's type names the format; --format must agree with it; --out that is no image
  // (tree.json) names none.
  for (auto [out, format] : {std::pair<const char*, FrameFormat>{"a.jpg", FrameFormat::kJpeg}, {"a.JPEG", FrameFormat::kJpeg},
                             {"a.png", FrameFormat::kPng}, {"a.webp", FrameFormat::kWebp}, {"a.exr", FrameFormat::kExr},
                             {"tree.json", FrameFormat::kAuto}}) {
    CliArgs o;
    o.options = {{"out", out}};
    EXPECT_EQ(RenderCallFromFlags(o)->format, format) << out;
  }
  auto refused = [](std::map<std::string, std::string> options, std::set<std::string> switches, const std::string& mention) {
    CliArgs a;
    a.options = std::move(options);
    a.switches = std::move(switches);
    auto call = RenderCallFromFlags(a);
    const absl::Status s = call.ok() ? AsFlagError(ValidateRenderView(*call)) : call.status();
    EXPECT_TRUE(absl::IsInvalidArgument(s)) << mention << ": " << s;
    EXPECT_TRUE(absl::StartsWith(s.message(), mention)) << s;
  };
  refused({{"format", "png"}, {"out", "a.jpg"}}, {}, "--format png does not match --out a.jpg");
  refused({{"format", "gif"}}, {}, "--format 'gif'");
  refused({{"quality", "high"}}, {}, "--quality 'high' is not an integer");
  refused({{"quality", "0"}}, {}, "--quality 0 outside 1..100");
  refused({{"quality", "101"}, {"format", "webp"}}, {}, "--quality 101 outside 1..100");
  refused({{"background-colour", "#12"}}, {}, "--background-colour '#12'");
  refused({{"format", "png"}}, {"lossless"}, "--lossless: only the WebP format");
  EXPECT_TRUE(ParseFrameFormat("exr").ok());
  EXPECT_TRUE(absl::IsInvalidArgument(ParseFrameFormat("").status()));
}

TEST(Requests, DesignTfRoundTripAndDefaults) {
  v1::DesignTfRequest r;
  r.set_study_id("s");
  r.set_codec(v1::CODEC_ESW);
  r.set_frame(2);
  r.set_clusters(11);
  r.set_bandwidth_lh_percent(7.3000000000000007);
  r.set_three_step(true);
  r.set_bandwidth_xyz_mm(12.25);
  r.set_want_histogram(true);
  ExpectEveryFieldSet(r, "DesignTfRequest");
  auto c = DesignTfCallFromProto(r);
  ASSERT_TRUE(c.ok()) << c.status();
  ExpectSame(ToProto(*c), r);
  EXPECT_EQ(c->Options().bandwidth_lh, 7.3000000000000007 / 100);
  auto d = DesignTfCallFromProto(v1::DesignTfRequest());
  ASSERT_TRUE(d.ok());
  EXPECT_EQ(d->clusters, 8);
  EXPECT_EQ(d->bandwidth_lh_percent, 8);
  EXPECT_EQ(d->bandwidth_xyz_mm, 20);
  r.set_clusters(-1);
  EXPECT_FALSE(ValidateDesignTfCall(*DesignTfCallFromProto(r), {3, "CT"}).ok());
  r.set_clusters(3);
  r.set_frame(3);
  EXPECT_EQ(ValidateDesignTfCall(*DesignTfCallFromProto(r), {3, "CT"}).code(), absl::StatusCode::kOutOfRange);
}

TEST(Requests, ModelVesselsRoundTripAndDefaults) {
  v1::ModelVesselsRequest r;
  r.set_study_id("s");
  r.set_codec(v1::CODEC_ORIGINAL);
  r.set_frame(1);
  r.set_seed_lo(200.5);
  r.set_seed_hi(600.25);
  r.set_allowed_lo(150.125);
  r.set_allowed_hi(700.0625);
  r.set_max_difference(90.000000000000014);
  r.set_min_voxels(250);
  for (int64_t v : {0, 1, 2, 30, 40, 50}) r.add_crop(v);
  for (double v : {10.5, 11.25, 12.125}) r.add_root(v);
  r.set_closing(3);
  ExpectEveryFieldSet(r, "ModelVesselsRequest");
  auto c = ModelVesselsCallFromProto(r);
  ASSERT_TRUE(c.ok()) << c.status();
  ExpectSame(ToProto(*c), r);
  // No closing (-1) and the defaults of zeros.
  v1::ModelVesselsRequest z;
  z.set_allowed_lo(100);
  z.set_allowed_hi(300);
  z.set_closing(-1);
  auto cz = ModelVesselsCallFromProto(z);
  ASSERT_TRUE(cz.ok());
  EXPECT_EQ(cz->options.closing_radius, 0);
  EXPECT_EQ(cz->options.grow.max_difference, 200);
  EXPECT_EQ(cz->options.grow.min_voxels, 100);
  EXPECT_EQ(ToProto(*cz).closing(), -1);
  z.set_closing(9);
  EXPECT_FALSE(ModelVesselsCallFromProto(z).ok());
}

TEST(Requests, EncodeRoundTripAndParsedOptions) {
  v1::SubmitEncodeRequest r;
  r.set_study_id("s");
  r.set_codec(v1::CODEC_ESW);
  (*r.mutable_params())["codebook-bits"] = "10";
  (*r.mutable_params())["theta1"] = "0.0123456789";
  (*r.mutable_params())["no-motion"] = "";
  ExpectEveryFieldSet(r, "SubmitEncodeRequest");
  auto c = EncodeCallFromProto(r);
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_EQ(c->esw.codebook_bits, 10);
  EXPECT_EQ(c->esw.theta1, 0.0123456789);
  EXPECT_FALSE(c->esw.motion);
  ExpectSame(ToProto(*c), r);
  (*r.mutable_params())["codebok-bits"] = "10";
  auto bad = EncodeCallFromProto(r);
  ASSERT_FALSE(bad.ok());
  EXPECT_TRUE(absl::StrContains(bad.status().message(), "unknown parameter 'codebok-bits'")) << bad.status();
  v1::SubmitEncodeRequest k;
  k.set_study_id("s");
  k.set_codec(v1::CODEC_KEYBLOCK);
  (*k.mutable_params())["dthres"] = "0.0999999999";
  auto ck = EncodeCallFromProto(k);
  ASSERT_TRUE(ck.ok()) << ck.status();
  EXPECT_EQ(ck->keyblock.dthres, 0.0999999999);
  ExpectSame(ToProto(*ck), k);
  k.set_codec(v1::CODEC_ORIGINAL);
  EXPECT_FALSE(EncodeCallFromProto(k).ok());
}

TEST(Requests, FetchRoundTripAndRegionChecks) {
  v1::GetBricksRequest r;
  r.set_study_id("s");
  r.set_codec(v1::CODEC_ESW);
  r.set_frame(2);
  for (int64_t v : {1, 2, 3}) r.add_region_lo(v);
  for (int64_t v : {10, 20, 30}) r.add_region_hi(v);
  ExpectEveryFieldSet(r, "GetBricksRequest");
  auto c = FetchCallFromProto(r);
  ASSERT_TRUE(c.ok()) << c.status();
  ExpectSame(ToProto(*c), r);
  const Dims d{64, 64, 64, 3};
  EXPECT_TRUE(ValidateFetchCall(*c, d).ok());
  r.set_region_hi(0, 1);
  EXPECT_EQ(ValidateFetchCall(*FetchCallFromProto(r), d).code(), absl::StatusCode::kInvalidArgument);
  r.set_region_hi(0, 65);
  EXPECT_EQ(ValidateFetchCall(*FetchCallFromProto(r), d).code(), absl::StatusCode::kOutOfRange);
  r.add_region_lo(4);
  EXPECT_FALSE(FetchCallFromProto(r).ok());
}

}  // namespace
}  // namespace voxcast
