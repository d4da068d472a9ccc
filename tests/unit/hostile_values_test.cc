// Numerical stability under hostile values, one test per finding of a stress run of about
// 2,000 commands on edge-case volumes: every case now gets a clear error naming the field (or
// a correct answer), never a blank image, a file nothing can read, a silent default, a hang
// or std::bad_alloc. Small seeded volumes throughout.
#include <cmath>
#include <limits>
#include <random>
#include <string>
#include <tuple>
#include <vector>

#include <gtest/gtest.h>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "common/base/cli_args.h"
#include "common/codec/container/metadata.h"
#include "common/codec/esw/encoder.h"
#include "common/codec/keyblock/encoder.h"
#include "common/metrics/metrics.h"
#include "common/tf/auto_tf.h"
#include "common/volume/bricks.h"
#include "common/volume/metaimage.h"
#include "common/volume/nrrd.h"
#include "common/volume/volume_io.h"
#include "server/codec/esw_cli.h"
#include "server/render/cpu_raycaster.h"
#include "server/api/render_flags.h"
#include "server/render/render_cli.h"
#include "server/api/requests.h"
#include "tests/testing/dicom_writer.h"
#include "tests/testing/phantoms.h"
#include "tests/testing/test_data.h"

namespace voxcast {
namespace {

// A RenderParams as the service takes it: converted (RenderCallFromProto) and validated
// (ValidateRenderCall) by the code every front end uses.
absl::StatusOr<RenderRequest> RenderRequestFromParams(const v1::RenderParams& p, int64_t frames,
                                                      const std::string& modality) {
  absl::StatusOr<RenderCall> c = RenderCallFromProto(p);
  if (!c.ok()) return c.status();
  if (absl::Status s = ValidateRenderCall(*c, StudyFacts{frames, modality}, TfSources::kPresetOrJson); !s.ok()) return s;
  return c->view;
}

using testing::MakeTempDir;
using testing::WriteBytes;

constexpr float kInf = std::numeric_limits<float>::infinity();

// A seeded 16x12x8 float volume, values 0..100.
Study FloatPhantom(uint32_t seed) {
  Study s = Study::Create({16, 12, 8, 1}, VoxelType::kF32).value();
  std::mt19937 rng(seed);
  for (float& v : s.Frame<float>(0)) v = static_cast<float>(rng() % 1000) / 10.0f;
  s.spacing = {0.8, 0.8, 1.5};
  return s;
}

Study IntPhantom(uint32_t seed, Dims d = {32, 32, 16, 1}) {
  Study s = Study::Create(d, VoxelType::kI16).value();
  std::mt19937 rng(seed);
  for (int64_t z = 0; z < d.z; ++z)
    for (int64_t y = 0; y < d.y; ++y)
      for (int64_t x = 0; x < d.x; ++x) {
        const double r = std::hypot(x - d.x / 2.0, y - d.y / 2.0, z - d.z / 2.0);
        s.Frame<int16_t>(0)[s.Index(x, y, z)] = static_cast<int16_t>((r < d.z / 3.0 ? 900 : -500) + rng() % 40);
      }
  s.modality = "CT";
  s.rescale_intercept = -1024;
  return s;
}

std::string Header(const std::string& type, const std::string& sizes, const std::string& extra = "") {
  return absl::StrCat("NRRD0004\ntype: ", type, "\ndimension: 3\nsizes: ", sizes, "\nendian: little\nencoding: raw\n",
                      extra, "\n");
}

template <typename T>
std::string Bytes(const std::vector<T>& v) {
  return std::string(reinterpret_cast<const char*>(v.data()), v.size() * sizeof(T));
}

// One infinite voxel made every range, lookup table and histogram infinite (blank DVR, MIP
// and tf auto): a float volume must be finite, and the message says where it is not.
TEST(HostileValues, InfiniteOrNanVoxelsAreRefusedAtIngestNamingThePosition) {
  const std::string dir = MakeTempDir("hostile_inf");
  std::vector<float> v(4 * 3 * 2, 1.5f);
  v[4 * 3 + 4 * 1 + 2] = kInf;  // (2, 1, 1)
  WriteBytes(dir + "/inf.nrrd", Header("float", "4 3 2") + Bytes(v));
  auto s = LoadStudy(dir + "/inf.nrrd");
  ASSERT_FALSE(s.ok());
  EXPECT_EQ(s.status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_TRUE(absl::StrContains(s.status().message(), "+inf, at frame 0 voxel (2,1,1)")) << s.status();
  EXPECT_TRUE(absl::StrContains(s.status().message(), "inf.nrrd")) << s.status();
  v[0] = std::nanf("");
  WriteBytes(dir + "/nan.nrrd", Header("float", "4 3 2") + Bytes(v));
  s = LoadStudy(dir + "/nan.nrrd");
  ASSERT_FALSE(s.ok());
  EXPECT_TRUE(absl::StrContains(s.status().message(), "2 voxels are not finite (the first, NaN")) << s.status();
  // A float64 above FLT_MAX becomes infinite in float32: refused the same way.
  std::vector<double> d(4 * 3 * 2, 2.0);
  d[5] = 1e300;
  WriteBytes(dir + "/big.nrrd", Header("double", "4 3 2") + Bytes(d));
  s = LoadStudy(dir + "/big.nrrd");
  ASSERT_FALSE(s.ok());
  EXPECT_TRUE(absl::StrContains(s.status().message(), "+inf")) << s.status();
  // Finite float volumes load, with their range.
  d[5] = 3e38;
  WriteBytes(dir + "/ok.nrrd", Header("double", "4 3 2") + Bytes(d));
  ASSERT_TRUE(LoadStudy(dir + "/ok.nrrd").ok());
  EXPECT_TRUE(ValidateStudy(FloatPhantom(1), "phantom").ok());
}

// A NaN or infinite rescale was accepted and written into files nothing could read.
TEST(HostileValues, NonFiniteRescaleIsRefusedAtIngestAndNamedInFiles) {
  const std::string dir = MakeTempDir("hostile_rescale");
  const std::string voxels(4 * 3 * 2 * 2, '\1');
  for (const std::string& bad : {"nan", "inf", "-inf", "0"}) {
    WriteBytes(dir + "/r.nrrd", Header("short", "4 3 2", absl::StrCat("voxcast_rescale_slope:=", bad, "\n")) + voxels);
    auto s = LoadStudy(dir + "/r.nrrd");
    ASSERT_FALSE(s.ok()) << bad;
    EXPECT_TRUE(absl::StrContains(s.status().message(), "rescale slope")) << s.status();
  }
  WriteBytes(dir + "/i.nrrd", Header("short", "4 3 2", "voxcast_rescale_intercept:=nan\n") + voxels);
  EXPECT_TRUE(absl::StrContains(LoadStudy(dir + "/i.nrrd").status().message(), "rescale intercept"));
  // The codecs refuse to write such a study, and a file's metadata is checked on reading,
  // naming the file and the field (not "ESW" for a KeyBlock file).
  Study s = IntPhantom(2);
  s.rescale_slope = std::nan("");
  std::string out;
  EXPECT_EQ(esw::EncodeEsw(s, esw::EswOptions{}, out).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(keyblock::EncodeKeyBlock(s, keyblock::KeyBlockOptions{}, out).status().code(),
            absl::StatusCode::kInvalidArgument);
  Study meta = Study::Create({1, 1, 1, 1}, VoxelType::kI16).value();
  s.rescale_slope = 1;
  std::string json = container::MetadataJson(s);
  const size_t at = json.find("\"rescale_slope\":1");
  ASSERT_NE(at, std::string::npos) << json;
  json.replace(at, 17, "\"rescale_slope\":null");
  absl::Status a = container::ApplyMetadataJson(json, meta, "study.kbk");
  EXPECT_EQ(a.code(), absl::StatusCode::kDataLoss);
  EXPECT_TRUE(absl::StrContains(a.message(), "study.kbk: metadata")) << a;
  EXPECT_FALSE(absl::StrContains(a.message(), "ESW")) << a;
  json = container::MetadataJson(s);
  json.replace(json.find("\"rescale_slope\":1"), 17, "\"rescale_slope\":0");
  a = container::ApplyMetadataJson(json, meta, "study.esw");
  EXPECT_TRUE(absl::StrContains(a.message(), "study.esw: metadata: rescale slope")) << a;
}

// A DICOM header declaring more pixels than its pixel data holds is refused when the file is
// scanned, naming both sizes, before any volume is allocated; one within a size bound
// passes it only if its data is there.
TEST(HostileValues, DicomPixelDataShorterThanDeclaredIsRefusedAtTheScan) {
  const std::string dir = MakeTempDir("hostile_dicom");
  testing::SyntheticSlice sl;
  sl.rows = 512;
  sl.cols = 512;
  sl.bits_stored = 12;
  sl.pixels.assign(16, 100);  // 32 bytes for a 512x512 16-bit slice
  ASSERT_TRUE(testing::WriteDicomSlice(sl, dir + "/lie.dcm").ok());
  auto s = LoadStudy(dir + "/lie.dcm");
  ASSERT_FALSE(s.ok());
  EXPECT_EQ(s.status().code(), absl::StatusCode::kDataLoss) << s.status();
  EXPECT_TRUE(absl::StrContains(s.status().message(), "pixel data holds 32 bytes")) << s.status();
  EXPECT_TRUE(absl::StrContains(s.status().message(), "524288")) << s.status();
  // The size bound applies to DICOM as to every reader.
  sl.pixels.assign(512 * 512, 100);
  ASSERT_TRUE(testing::WriteDicomSlice(sl, dir + "/ok.dcm").ok());
  LoadOptions o;
  o.policy.max_study_bytes = 1 << 18;
  s = LoadStudy(dir + "/ok.dcm", o);
  EXPECT_EQ(s.status().code(), absl::StatusCode::kResourceExhausted) << s.status();
  EXPECT_TRUE(LoadStudy(dir + "/ok.dcm").ok());
}

// compare reported max_abs_err 0 against an all-NaN reconstruction, and ignored rescale.
TEST(HostileValues, CompareCountsNonFiniteVoxelsAndComparesRealValues) {
  const Study a = IntPhantom(3);
  Study nan = Study::Create(a.dims(), VoxelType::kF32).value();
  for (float& v : nan.Frame<float>(0)) v = std::nanf("");
  nan.rescale_intercept = a.rescale_intercept;
  auto e = CompareStudies(a, nan);
  ASSERT_TRUE(e.ok());
  EXPECT_EQ(e->total.nonfinite, a.dims().VoxelsPerFrame());
  EXPECT_TRUE(std::isinf(e->total.max_abs_err));
  EXPECT_TRUE(std::isinf(e->total.mse));
  EXPECT_LT(e->total.psnr_range_db, 0);
  // The same real values in other units (HU stored as value + 1024 with intercept -1024,
  // against HU stored as is): no error. Against the same units but one HU off: error 1.
  Study hu = Study::Create(a.dims(), VoxelType::kI16).value();
  for (int64_t i = 0; i < a.dims().VoxelsPerFrame(); ++i) {
    hu.Frame<int16_t>(0)[i] = static_cast<int16_t>(a.Frame<int16_t>(0)[i] - 1024);
  }
  e = CompareStudies(a, hu);
  ASSERT_TRUE(e.ok());
  EXPECT_EQ(e->total.max_abs_err, 0);
  EXPECT_EQ(e->total.nonfinite, 0);
  hu.Frame<int16_t>(0)[7] += 1;
  EXPECT_EQ(CompareStudies(a, hu)->total.max_abs_err, 1);
  // A slope: stored units of the original, whatever the reconstruction's.
  Study half = Study::Create(a.dims(), VoxelType::kF32).value();
  half.rescale_slope = 0.5;
  half.rescale_intercept = -1024;
  for (int64_t i = 0; i < a.dims().VoxelsPerFrame(); ++i) half.Frame<float>(0)[i] = 2.0f * a.Frame<int16_t>(0)[i];
  EXPECT_NEAR(CompareStudies(a, half)->total.max_abs_err, 0, 1e-9);
}

// Render refused small isotropic spacing through an absolute determinant threshold.
TEST(HostileValues, MicrometreVoxelsRenderLikeMillimetreOnes) {
  Study mm = IntPhantom(4), um = IntPhantom(4);
  um.spacing = {1e-5, 1e-5, 1e-5};
  mm.spacing = {1, 1, 1};
  RenderRequest r;
  r.width = r.height = 48;
  r.mode = RenderMode::kMip;
  CpuRayCaster cpu;
  StudyBrickSource bm(mm), bu(um);
  auto a = cpu.Render(mm, bm, r);
  auto b = cpu.Render(um, bu, r);
  ASSERT_TRUE(a.ok()) << a.status();
  ASSERT_TRUE(b.ok()) << b.status();
  double worst = 0;
  for (size_t i = 0; i < a->rgba.size(); ++i) worst = std::max(worst, std::abs(double(a->rgba[i]) - b->rgba[i]));
  EXPECT_LT(worst, 1e-3) << "the same grid at another scale is the same picture";
  // Parallel axes stay refused, at any scale.
  um.direction = {1, 0, 0, 1, 1e-12, 0, 0, 0, 1};
  EXPECT_FALSE(cpu.Render(um, bu, r).ok());
}

// A tiny --step hung (1e-6: over 60 s) or overflowed the sample count into a black image
// with exit 0 (1e-17); --zoom 0 and --elevation 1e308 were taken.
TEST(HostileValues, TinyStepsAndAbsurdCamerasAreRefused) {
  const Study s = IntPhantom(5);
  for (const auto& [flag, value, mention] :
       std::vector<std::tuple<std::string, std::string, std::string>>{{"step", "1e-9", "--step"},
                                                                      {"step", "1e-17", "--step"},
                                                                      {"step", "0", "--step"},
                                                                      {"zoom", "0", "--zoom"},
                                                                      {"zoom", "1e300", "--zoom"},
                                                                      {"elevation", "1e308", "--elevation"},
                                                                      {"azimuth", "-1e9", "--azimuth"}}) {
    CliArgs args;
    args.options[flag] = value;
    auto r = RenderRequestFromArgs(args, s);
    ASSERT_FALSE(r.ok()) << flag << " " << value;
    EXPECT_TRUE(absl::StrContains(r.status().message(), mention)) << r.status();
  }
  // The same through the service's params (what gRPC and later front ends send).
  v1::RenderParams p;
  p.set_step(1e-12);
  EXPECT_FALSE(RenderRequestFromParams(p, 1, "CT").ok());
  p.set_step(0);
  p.set_elevation_deg(1e308);
  EXPECT_FALSE(RenderRequestFromParams(p, 1, "CT").ok());
  // The smallest step allowed still fits a small frame; a large frame at it does not, and
  // the message says why instead of running for hours.
  RenderRequest r;
  r.width = r.height = 64;
  r.step = kMinRenderStep;
  CpuRayCaster cpu;
  StudyBrickSource b(s);
  EXPECT_TRUE(cpu.Render(s, b, r).ok());
  r.width = r.height = 16384;
  auto big = cpu.Render(s, b, r);
  ASSERT_FALSE(big.ok());
  EXPECT_TRUE(absl::StrContains(big.status().message(), "samples")) << big.status();
}

// A small --bandwidth-xyz took 3.6 GB on a 32x32x16 volume, then std::bad_alloc.
TEST(HostileValues, TinySpatialBandwidthIsRefusedNamingOneThatFits) {
  const Study s = IntPhantom(6);
  AutoTfOptions o;
  o.three_step = true;
  o.bandwidth_xyz_mm = 1e-3;
  o.clusters = 2;
  auto tf = AutoTf::Design(s, 0, o);
  ASSERT_FALSE(tf.ok());
  EXPECT_EQ(tf.status().code(), absl::StatusCode::kInvalidArgument) << tf.status();
  EXPECT_TRUE(absl::StrContains(tf.status().message(), "use at least")) << tf.status();
  std::vector<std::array<float, 3>> pts = {{0, 0, 0}, {100, 100, 100}};
  EXPECT_FALSE(MeanShiftPositions(pts, 0.01, 0.001, 1).ok());
  auto fine = MeanShiftPositions(pts, 10, 0.001, 1);
  ASSERT_TRUE(fine.ok());
  EXPECT_EQ((*fine)[0] == (*fine)[1], false) << "two far points, two clusters";
}

// Zero spacing silently became 1 and negative spacing lost its flip.
TEST(HostileValues, ZeroSpacingIsRefusedAndNegativeSpacingFlipsItsAxis) {
  const std::string dir = MakeTempDir("hostile_spacing");
  const std::string voxels(4 * 3 * 2, '\7');
  WriteBytes(dir + "/zero.nrrd", Header("uchar", "4 3 2", "spacings: 0.5 0 2\n") + voxels);
  auto s = LoadStudy(dir + "/zero.nrrd");
  ASSERT_FALSE(s.ok());
  EXPECT_TRUE(absl::StrContains(s.status().message(), "spacing '0' of axis 1")) << s.status();
  WriteBytes(dir + "/neg.nrrd", Header("uchar", "4 3 2", "spacings: 0.5 -3 2\n") + voxels);
  s = LoadStudy(dir + "/neg.nrrd");
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_DOUBLE_EQ(s->spacing[1], 3);
  EXPECT_DOUBLE_EQ(s->direction[4], -1) << "the y axis points the other way";
  EXPECT_DOUBLE_EQ(s->direction[0], 1);
  WriteBytes(dir + "/zero.mhd", "NDims = 3\nDimSize = 4 3 2\nElementType = MET_UCHAR\nElementSpacing = 1 1 0\n"
                                "ElementDataFile = LOCAL\n" + voxels);
  s = LoadStudy(dir + "/zero.mhd");
  ASSERT_FALSE(s.ok());
  EXPECT_TRUE(absl::StrContains(s.status().message(), "ElementSpacing")) << s.status();
  WriteBytes(dir + "/neg.mhd", "NDims = 3\nDimSize = 4 3 2\nElementType = MET_UCHAR\nElementSpacing = -2 1 1\n"
                               "ElementDataFile = LOCAL\n" + voxels);
  s = LoadStudy(dir + "/neg.mhd");
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_DOUBLE_EQ(s->spacing[0], 2);
  EXPECT_DOUBLE_EQ(s->direction[0], -1);
}

// --codebook-bits 7, --max-error inf and --theta1 inf were accepted against their ranges.
TEST(HostileValues, EncoderFlagsOutsideTheirDocumentedRangesAreRefused) {
  for (const auto& [flag, value] : std::vector<std::pair<std::string, std::string>>{
           {"codebook-bits", "7"}, {"codebook-bits", "17"}, {"max-error", "inf"}, {"max-error", "nan"},
           {"theta1", "inf"}, {"theta2", "-1"}, {"theta2", "1e999"}}) {
    CliArgs a;
    a.options[flag] = value;
    auto o = ParseEswOptions(a);
    ASSERT_FALSE(o.ok()) << flag << " " << value;
    EXPECT_TRUE(absl::StrContains(o.status().message(), "--" + flag)) << o.status();
  }
  CliArgs a;
  a.options["codebook-bits"] = "8";
  a.options["max-error"] = "0";
  EXPECT_TRUE(ParseEswOptions(a).ok());
  // --max-error E, auto (the default bound, 1/16 of the range) or none (the thesis's scheme).
  for (const auto& [value, fixed, of_range] : std::vector<std::tuple<std::string, double, double>>{
           {"12.5", 12.5, esw::kDefaultMaxErrorOfRange}, {"auto", -1, esw::kDefaultMaxErrorOfRange}, {"none", -1, 0}}) {
    CliArgs m;
    m.options["max-error"] = value;
    auto o = ParseEswOptions(m);
    ASSERT_TRUE(o.ok()) << value << ": " << o.status();
    EXPECT_EQ(o->max_error, fixed) << value;
    EXPECT_EQ(o->max_error_of_range, of_range) << value;
  }
  CliArgs bad;
  bad.options["max-error"] = "loose";
  auto o_bad = ParseEswOptions(bad);
  ASSERT_FALSE(o_bad.ok());
  EXPECT_TRUE(absl::StrContains(o_bad.status().message(), "--max-error")) << o_bad.status();
  EXPECT_TRUE(absl::StrContains(o_bad.status().message(), "auto, none")) << o_bad.status();
  EXPECT_EQ(ParseEswOptions(CliArgs{})->max_error_of_range, esw::kDefaultMaxErrorOfRange);
  // The library refuses what the flags cannot express either.
  esw::EswOptions o;
  o.theta1 = std::numeric_limits<double>::infinity();
  std::string out;
  EXPECT_EQ(esw::EncodeEsw(IntPhantom(7), o, out).status().code(), absl::StatusCode::kInvalidArgument);
}

// A transfer function of random bytes got an empty message; a non-JSON one was echoed.
TEST(HostileValues, TransferFunctionsThatAreNotOneAreNamedNotEchoed) {
  v1::RenderParams p;
  std::mt19937 rng(8);
  std::string junk(300, '\0');
  for (char& c : junk) c = static_cast<char>(rng());
  junk[0] = 'x';
  p.set_tf(junk);
  auto r = RenderRequestFromParams(p, 1, "CT");
  ASSERT_FALSE(r.ok());
  EXPECT_TRUE(absl::StrContains(r.status().message(), "neither a preset name nor a JSON transfer function (300 bytes)"))
      << r.status();
  p.set_tf("patient secret diagnosis text");
  r = RenderRequestFromParams(p, 1, "CT");
  ASSERT_FALSE(r.ok());
  EXPECT_FALSE(absl::StrContains(r.status().message(), "secret")) << r.status();
  p.set_tf("no-such-preset");
  r = RenderRequestFromParams(p, 1, "CT");
  ASSERT_FALSE(r.ok());
  EXPECT_TRUE(absl::StrContains(r.status().message(), "no-such-preset")) << "a name is quoted: " << r.status();
  p.set_tf("{\"points\": 7}");
  EXPECT_FALSE(RenderRequestFromParams(p, 1, "CT").ok());
  p.set_tf("ct-bone");
  EXPECT_TRUE(RenderRequestFromParams(p, 1, "CT").ok());
}

}  // namespace
}  // namespace voxcast
