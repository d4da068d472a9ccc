#include "common/volume/nrrd.h"

#include <zlib.h>

#include <array>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <limits>
#include <random>
#include <string>
#include <tuple>
#include <vector>

#include <gtest/gtest.h>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "common/volume/study.h"
#include "common/volume/volume_io.h"
#include "tests/testing/test_data.h"

namespace voxcast {
namespace {

using testing::SampleBytes;
using testing::WriteBytes;
using testing::ReadBytes;

namespace fs = std::filesystem;

// --- Helpers ---------------------------------------------------------------------------

std::string Gzip(const std::string& in) {
  z_stream zs{};
  EXPECT_EQ(deflateInit2(&zs, 6, Z_DEFLATED, 15 + 16, 8, Z_DEFAULT_STRATEGY), Z_OK);
  std::string out(deflateBound(&zs, in.size()) + 64, '\0');
  zs.next_in = reinterpret_cast<Bytef*>(const_cast<char*>(in.data()));
  zs.avail_in = static_cast<uInt>(in.size());
  zs.next_out = reinterpret_cast<Bytef*>(out.data());
  zs.avail_out = static_cast<uInt>(out.size());
  EXPECT_EQ(deflate(&zs, Z_FINISH), Z_STREAM_END);
  out.resize(zs.total_out);
  deflateEnd(&zs);
  return out;
}

// "NRRD0004\n<fields>\n<data>" with fields given one per line.
std::string Attached(const std::string& fields, const std::string& data) {
  return absl::StrCat("NRRD0004\n", fields, "\n", data);
}

// A rotation about an oblique axis, so every direction component is non-trivial.
std::array<double, 9> ObliqueDirection() {
  const double ax[3] = {1 / std::sqrt(14.0), 2 / std::sqrt(14.0), 3 / std::sqrt(14.0)};
  const double a = 0.7, c = std::cos(a), s = std::sin(a), C = 1 - c;
  const double R[3][3] = {
      {c + ax[0] * ax[0] * C, ax[0] * ax[1] * C - ax[2] * s, ax[0] * ax[2] * C + ax[1] * s},
      {ax[1] * ax[0] * C + ax[2] * s, c + ax[1] * ax[1] * C, ax[1] * ax[2] * C - ax[0] * s},
      {ax[2] * ax[0] * C - ax[1] * s, ax[2] * ax[1] * C + ax[0] * s, c + ax[2] * ax[2] * C}};
  std::array<double, 9> d{};
  for (int i = 0; i < 3; ++i)  // column i of R is axis i
    for (int k = 0; k < 3; ++k) d[3 * i + k] = R[k][i];
  return d;
}

// A study of `dims` filled with seeded values over the type's whole range, extremes included.
Study MakeStudy(Dims dims, VoxelType type, uint32_t seed = 42) {
  Study s = *Study::Create(dims, type);
  std::mt19937 rng(seed);
  for (int64_t t = 0; t < dims.t; ++t) {
    switch (type) {
      case VoxelType::kU8: {
        auto f = s.Frame<uint8_t>(t);
        for (auto& v : f) v = static_cast<uint8_t>(rng());
        f[0] = 0;
        if (f.size() > 1) f[1] = 255;
        break;
      }
      case VoxelType::kI16: {
        auto f = s.Frame<int16_t>(t);
        for (auto& v : f) v = static_cast<int16_t>(static_cast<int32_t>(rng() % 65536) - 32768);
        f[0] = -32768;
        if (f.size() > 1) f[1] = 32767;
        if (f.size() > 2) f[2] = -1;
        break;
      }
      case VoxelType::kU16: {
        auto f = s.Frame<uint16_t>(t);
        for (auto& v : f) v = static_cast<uint16_t>(rng());
        f[0] = 65535;
        if (f.size() > 1) f[1] = 0;
        break;
      }
      case VoxelType::kF32: {
        auto f = s.Frame<float>(t);
        std::uniform_real_distribution<float> dist(-3000.0f, 3000.0f);
        for (auto& v : f) v = dist(rng);
        f[0] = -0.0f;
        if (f.size() > 1) f[1] = std::numeric_limits<float>::max();
        if (f.size() > 2) f[2] = std::numeric_limits<float>::denorm_min();
        if (f.size() > 3) f[3] = 1.0f / 3.0f;
        break;
      }
    }
  }
  s.spacing = {0.48828125, 0.7, 2.5};
  s.direction = ObliqueDirection();
  s.origin = {-123.456789012345, 78.9, 1e-3};
  s.rescale_slope = type == VoxelType::kF32 ? 1.0 : 0.3;
  s.rescale_intercept = type == VoxelType::kI16 ? -1024.25 : 7.0;
  s.bits_stored = type == VoxelType::kU8 ? 7 : type == VoxelType::kF32 ? 32 : 12;
  s.modality = "CT";
  s.patient_id = "PAT-0042";
  s.study_uid = "1.2.826.0.1.3680043.8.498.1";
  s.series_uid = "1.2.826.0.1.3680043.8.498.2";
  for (int64_t t = 0; t < dims.t; ++t) s.frame_times_s[t] = t / 3.0 + 0.1 * t * t;
  return s;
}

void ExpectBitExact(const Study& a, const Study& b) {
  ASSERT_EQ(a.dims(), b.dims());
  ASSERT_EQ(a.type(), b.type());
  for (int64_t t = 0; t < a.dims().t; ++t) {
    auto fa = a.FrameBytesView(t), fb = b.FrameBytesView(t);
    ASSERT_EQ(fa.size(), fb.size());
    EXPECT_EQ(std::memcmp(fa.data(), fb.data(), fa.size()), 0) << "frame " << t << " differs";
  }
}

void ExpectSameGeometry(const Study& a, const Study& b, double tol = 1e-12) {
  for (int i = 0; i < 3; ++i) {
    EXPECT_NEAR(a.spacing[i], b.spacing[i], tol) << "spacing " << i;
    EXPECT_NEAR(a.origin[i], b.origin[i], tol) << "origin " << i;
  }
  for (int i = 0; i < 9; ++i) EXPECT_NEAR(a.direction[i], b.direction[i], tol) << "direction " << i;
}

// --- Round trips -----------------------------------------------------------------------

using RoundTripParam = std::tuple<Dims, VoxelType, bool /*gzip*/, bool /*detached*/>;

class NrrdRoundTrip : public ::testing::TestWithParam<RoundTripParam> {};

TEST_P(NrrdRoundTrip, BitExact) {
  const auto [dims, type, gzip, detached] = GetParam();
  const std::string dir = testing::MakeTempDir("nrrd_rt");
  const std::string path = dir + (detached ? "/vol.nhdr" : "/vol.nrrd");
  const Study in = MakeStudy(dims, type);
  ASSERT_TRUE(WriteNrrd(in, path, {.gzip = gzip, .detached = detached}).ok());
  if (detached) {
    const std::string data = dir + (gzip ? "/vol.raw.gz" : "/vol.raw");
    ASSERT_TRUE(fs::exists(data)) << data;
    if (!gzip) {
      EXPECT_EQ(fs::file_size(data), in.TotalBytes());
    }
    EXPECT_TRUE(absl::StrContains(ReadBytes(path), gzip ? "data file: vol.raw.gz" : "data file: vol.raw"));
  }
  EXPECT_FALSE(fs::exists(path + ".tmp"));
  auto out = ReadNrrd(path);
  ASSERT_TRUE(out.ok()) << out.status();
  ExpectBitExact(in, *out);
  ExpectSameGeometry(in, *out);
  EXPECT_EQ(out->rescale_slope, in.rescale_slope);
  EXPECT_EQ(out->rescale_intercept, in.rescale_intercept);
  EXPECT_EQ(out->bits_stored, in.bits_stored);
  EXPECT_EQ(out->modality, "CT");
  EXPECT_EQ(out->patient_id, in.patient_id);
  EXPECT_EQ(out->study_uid, in.study_uid);
  EXPECT_EQ(out->series_uid, in.series_uid);
  EXPECT_EQ(out->source_format, "nrrd");
  EXPECT_EQ(out->frame_times_s, in.frame_times_s);
}

std::string DimsName(const Dims& d) { return absl::StrCat(d.x, "x", d.y, "x", d.z, "x", d.t); }

std::string RoundTripName(const ::testing::TestParamInfo<RoundTripParam>& info) {
  const Dims& d = std::get<0>(info.param);
  return absl::StrCat(DimsName(d), "_", std::string(VoxelTypeName(std::get<1>(info.param))),
                      std::get<2>(info.param) ? "_gzip" : "_raw",
                      std::get<3>(info.param) ? "_detached" : "_attached");
}

INSTANTIATE_TEST_SUITE_P(
    Nrrd, NrrdRoundTrip,
    ::testing::Combine(::testing::Values(Dims{1, 1, 1, 1}, Dims{5, 7, 3, 1}, Dims{6, 4, 1, 1},
                                         Dims{5, 7, 3, 4}, Dims{1, 1, 1, 3}, Dims{3, 2, 1, 2}),
                       ::testing::Values(VoxelType::kU8, VoxelType::kI16, VoxelType::kU16,
                                         VoxelType::kF32),
                       ::testing::Bool(), ::testing::Bool()),
    RoundTripName);

// Every identity field is kept in voxcast_NAME key/values, a newline in one included.
TEST(NrrdWrite, IdentityRoundTrips) {
  const std::string dir = testing::MakeTempDir("nrrd_identity");
  Study in = MakeStudy({3, 2, 2, 1}, VoxelType::kI16);
  const auto fields = IdentityFields(in);
  for (size_t i = 0; i < fields.size(); ++i) *fields[i] = absl::StrCat(kIdentityFieldNames[i], " \xc3\xa9");
  in.study_date = "20240131";
  in.series_description = "two\nlines";
  ASSERT_TRUE(WriteNrrd(in, dir + "/v.nrrd").ok());
  auto out = LoadStudy(dir + "/v.nrrd");
  ASSERT_TRUE(out.ok()) << out.status();
  const auto read = IdentityFields(*out);
  for (size_t i = 0; i < fields.size(); ++i) {
    if (fields[i] == &in.series_description) continue;
    EXPECT_EQ(*read[i], *fields[i]) << kIdentityFieldNames[i];
  }
  EXPECT_EQ(out->series_description, "two lines");
}

TEST(NrrdWrite, FourDHeaderHasTimeAxis) {
  const std::string dir = testing::MakeTempDir("nrrd_4d");
  const Study in = MakeStudy({2, 2, 2, 3}, VoxelType::kI16);
  ASSERT_TRUE(WriteNrrd(in, dir + "/v.nrrd").ok());
  const std::string text = ReadBytes(dir + "/v.nrrd");
  EXPECT_TRUE(absl::StrContains(text, "dimension: 4\n"));
  EXPECT_TRUE(absl::StrContains(text, "sizes: 2 2 2 3\n"));
  EXPECT_TRUE(absl::StrContains(text, "kinds: domain domain domain time\n"));
}

TEST(NrrdWrite, FrameTimesKeepFullPrecision) {
  const std::string dir = testing::MakeTempDir("nrrd_times");
  Study in = MakeStudy({2, 1, 1, 3}, VoxelType::kU8);
  in.frame_times_s = {0.0, 0.1 + 1e-12, 3600.000000123};
  ASSERT_TRUE(WriteNrrd(in, dir + "/t.nrrd").ok());
  auto out = ReadNrrd(dir + "/t.nrrd");
  ASSERT_TRUE(out.ok()) << out.status();
  EXPECT_EQ(out->frame_times_s, in.frame_times_s);
}

TEST(NrrdWrite, ShearedGeometryRoundTrips) {
  const std::string dir = testing::MakeTempDir("nrrd_shear");
  Study in = MakeStudy({3, 3, 3, 1}, VoxelType::kI16);
  ASSERT_TRUE(SetGridAxes(in, {{{0.5, 0, 0}, {0, 0.5, 0}, {0, 0.3, 1.2}}}, "test").ok());
  ASSERT_TRUE(WriteNrrd(in, dir + "/s.nrrd").ok());
  auto out = ReadNrrd(dir + "/s.nrrd");
  ASSERT_TRUE(out.ok()) << out.status();
  ExpectSameGeometry(in, *out);
}

TEST(NrrdWrite, DetachedNameWithSpaceRoundTrips) {
  const std::string dir = testing::MakeTempDir("nrrd_space");
  const Study in = MakeStudy({4, 3, 2, 1}, VoxelType::kU16);
  const std::string path = dir + "/my scan.nhdr";
  ASSERT_TRUE(WriteNrrd(in, path, {.detached = true}).ok());
  ASSERT_TRUE(fs::exists(dir + "/my scan.raw"));
  auto out = ReadNrrd(path);
  ASSERT_TRUE(out.ok()) << out.status();
  ExpectBitExact(in, *out);
}

TEST(NrrdWrite, EmptyStudyIsRejectedWithPath) {
  const std::string path = testing::MakeTempDir("nrrd_empty") + "/e.nrrd";
  absl::Status st = WriteNrrd(Study(), path);
  EXPECT_TRUE(absl::IsInvalidArgument(st)) << st;
  EXPECT_MENTIONS(st, path);
  EXPECT_FALSE(fs::exists(path));
}

// --- Hand-written headers --------------------------------------------------------------

TEST(NrrdRead, BigEndianInt16IsSwapped) {
  const std::string path = testing::MakeTempDir("nrrd_be") + "/be.nrrd";
  const std::vector<int16_t> v = {-32768, -1, 0, 1, 255, 256, 32767, 12345};
  WriteBytes(path, Attached("type: short\ndimension: 3\nsizes: 2 2 2\nendian: big\nencoding: raw\n",
                            SampleBytes(v, /*big_endian=*/true)));
  auto s = ReadNrrd(path);
  ASSERT_TRUE(s.ok()) << s.status();
  ASSERT_EQ(s->type(), VoxelType::kI16);
  ASSERT_EQ(s->dims(), (Dims{2, 2, 2, 1}));
  auto f = s->Frame<int16_t>(0);
  EXPECT_EQ(std::vector<int16_t>(f.begin(), f.end()), v);
}

TEST(NrrdRead, BigEndianFloatAndUint16GzipAreSwapped) {
  const std::string dir = testing::MakeTempDir("nrrd_be2");
  const std::vector<float> fv = {-1.5f, 3.25e10f, 0.1f, -0.0f, 7.0f, 1e-30f};
  WriteBytes(dir + "/f.nrrd", Attached("type: float\ndimension: 3\nsizes: 3 2 1\nendian: big\n"
                                       "encoding: raw\n",
                                       SampleBytes(fv, true)));
  auto f = ReadNrrd(dir + "/f.nrrd");
  ASSERT_TRUE(f.ok()) << f.status();
  ASSERT_EQ(f->type(), VoxelType::kF32);
  auto ff = f->Frame<float>(0);
  ASSERT_EQ(ff.size(), fv.size());
  EXPECT_EQ(std::memcmp(ff.data(), fv.data(), fv.size() * 4), 0);

  const std::vector<uint16_t> uv = {0, 1, 256, 65535, 40000, 513};
  WriteBytes(dir + "/u.nrrd", Attached("type: unsigned short\ndimension: 3\nsizes: 1 2 3\n"
                                       "endian: big\nencoding: gzip\n",
                                       Gzip(SampleBytes(uv, true))));
  auto u = ReadNrrd(dir + "/u.nrrd");
  ASSERT_TRUE(u.ok()) << u.status();
  ASSERT_EQ(u->type(), VoxelType::kU16);
  auto uf = u->Frame<uint16_t>(0);
  EXPECT_EQ(std::vector<uint16_t>(uf.begin(), uf.end()), uv);
}

TEST(NrrdRead, RasSpaceIsConvertedToLps) {
  const std::string path = testing::MakeTempDir("nrrd_ras") + "/ras.nrrd";
  WriteBytes(path, Attached("type: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: raw\n"
                            "space: right-anterior-superior\n"
                            "space directions: (0.6,0.8,0) (0,0,2) (-3,0,0)\n"
                            "space origin: (10,-20,30)\n",
                            std::string(8, '\x07')));
  auto s = ReadNrrd(path);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(s->origin, (std::array<double, 3>{-10, 20, 30}));
  EXPECT_NEAR(s->spacing[0], 1, 1e-15);
  EXPECT_NEAR(s->spacing[1], 2, 1e-15);
  EXPECT_NEAR(s->spacing[2], 3, 1e-15);
  const std::array<double, 9> want = {-0.6, -0.8, 0, 0, 0, 1, 1, 0, 0};
  for (int i = 0; i < 9; ++i) EXPECT_NEAR(s->direction[i], want[i], 1e-15) << i;
}

TEST(NrrdRead, LpsSpaceIsKept) {
  const std::string path = testing::MakeTempDir("nrrd_lps") + "/lps.nrrd";
  WriteBytes(path, Attached("type: uchar\ndimension: 3\nsizes: 1 1 1\nencoding: raw\n"
                            "space: left-posterior-superior\n"
                            "space directions: (0.5,0,0) (0,0.5,0) (0,0,1.25)\n"
                            "space origin: (10,-20,30)\n",
                            "\x01"));
  auto s = ReadNrrd(path);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(s->origin, (std::array<double, 3>{10, -20, 30}));
  EXPECT_EQ(s->spacing, (std::array<double, 3>{0.5, 0.5, 1.25}));
  EXPECT_EQ(s->direction, (std::array<double, 9>{1, 0, 0, 0, 1, 0, 0, 0, 1}));
}

TEST(NrrdRead, SpacingsOnly) {
  const std::string path = testing::MakeTempDir("nrrd_spacings") + "/sp.nrrd";
  WriteBytes(path, Attached("type: uint8\ndimension: 3\nsizes: 2 1 1\nencoding: raw\n"
                            "spacings: 0.5 0.75 2\n",
                            "\x03\x04"));
  auto s = ReadNrrd(path);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(s->spacing, (std::array<double, 3>{0.5, 0.75, 2}));
  EXPECT_EQ(s->direction, (std::array<double, 9>{1, 0, 0, 0, 1, 0, 0, 0, 1}));
  EXPECT_EQ(s->origin, (std::array<double, 3>{0, 0, 0}));
  EXPECT_EQ(s->StoredValue(1, 0, 0, 0), 4);
}

TEST(NrrdRead, ListAxisFirstIsTransposedToTimeLast) {
  const std::string path = testing::MakeTempDir("nrrd_list") + "/dwi.nrrd";
  // T = 3 values per voxel, interleaved: sample[v * 3 + t] = v * 10 + t * 1000.
  const int T = 3, X = 4, Y = 2, Z = 2;
  std::vector<int16_t> v(T * X * Y * Z);
  for (int vox = 0; vox < X * Y * Z; ++vox)
    for (int t = 0; t < T; ++t) v[vox * T + t] = static_cast<int16_t>(vox * 10 + t * 1000);
  WriteBytes(path, Attached("type: short\ndimension: 4\nsizes: 3 4 2 2\nendian: little\n"
                            "encoding: raw\nkinds: list domain domain domain\n"
                            "space: left-posterior-superior\n"
                            "space directions: none (1,0,0) (0,2,0) (0,0,3)\n",
                            SampleBytes(v)));
  auto s = ReadNrrd(path);
  ASSERT_TRUE(s.ok()) << s.status();
  ASSERT_EQ(s->dims(), (Dims{X, Y, Z, T}));
  EXPECT_EQ(s->spacing, (std::array<double, 3>{1, 2, 3}));
  // Known voxel: (3, 1, 1) is index 3 + 4 * (1 + 2 * 1) = 15; frame 2 -> 150 + 2000.
  EXPECT_EQ(s->StoredValue(3, 1, 1, 2), 2150);
  EXPECT_EQ(s->StoredValue(0, 0, 0, 1), 1000);
  for (int t = 0; t < T; ++t)
    for (int z = 0; z < Z; ++z)
      for (int y = 0; y < Y; ++y)
        for (int x = 0; x < X; ++x)
          ASSERT_EQ(s->StoredValue(x, y, z, t), s->Index(x, y, z) * 10 + t * 1000)
              << x << "," << y << "," << z << "," << t;
}

TEST(NrrdRead, TimeAxisLastFromHandWrittenHeader) {
  const std::string path = testing::MakeTempDir("nrrd_tlast") + "/t.nrrd";
  std::vector<uint8_t> v(2 * 1 * 1 * 3);
  for (size_t i = 0; i < v.size(); ++i) v[i] = static_cast<uint8_t>(i * 11);
  WriteBytes(path, Attached("type: uchar\ndimension: 4\nsizes: 2 1 1 3\nencoding: raw\n"
                            "kinds: domain domain domain time\n",
                            SampleBytes(v)));
  auto s = ReadNrrd(path);
  ASSERT_TRUE(s.ok()) << s.status();
  ASSERT_EQ(s->dims(), (Dims{2, 1, 1, 3}));
  EXPECT_EQ(s->StoredValue(1, 0, 0, 2), 55);
  EXPECT_EQ(s->StoredValue(0, 0, 0, 1), 22);
}

TEST(NrrdRead, Int32FittingI16BecomesI16) {
  const std::string path = testing::MakeTempDir("nrrd_i32") + "/i.nrrd";
  const std::vector<int32_t> v = {-1000, 0, 1000, -32768, 32767, 5};
  WriteBytes(path, Attached("type: int\ndimension: 3\nsizes: 3 2 1\nendian: little\nencoding: raw\n",
                            SampleBytes(v)));
  auto s = ReadNrrd(path);
  ASSERT_TRUE(s.ok()) << s.status();
  ASSERT_EQ(s->type(), VoxelType::kI16);
  auto f = s->Frame<int16_t>(0);
  EXPECT_EQ(std::vector<int32_t>(f.begin(), f.end()), v);
}

TEST(NrrdRead, Int32NarrowsToU8U16OrExactF32) {
  const std::string dir = testing::MakeTempDir("nrrd_i32b");
  const std::string hdr = "type: int32\ndimension: 3\nsizes: 3 1 1\nendian: little\nencoding: raw\n";
  WriteBytes(dir + "/u8.nrrd", Attached(hdr, SampleBytes(std::vector<int32_t>{0, 200, 255})));
  auto a = ReadNrrd(dir + "/u8.nrrd");
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ(a->type(), VoxelType::kU8);
  EXPECT_EQ(a->StoredValue(1, 0, 0, 0), 200);

  WriteBytes(dir + "/u16.nrrd", Attached(hdr, SampleBytes(std::vector<int32_t>{0, 40000, 65535})));
  auto b = ReadNrrd(dir + "/u16.nrrd");
  ASSERT_TRUE(b.ok()) << b.status();
  EXPECT_EQ(b->type(), VoxelType::kU16);
  EXPECT_EQ(b->StoredValue(2, 0, 0, 0), 65535);

  const int32_t two24 = 1 << 24;
  WriteBytes(dir + "/f32.nrrd", Attached(hdr, SampleBytes(std::vector<int32_t>{-two24, 100001, two24})));
  auto c = ReadNrrd(dir + "/f32.nrrd");
  ASSERT_TRUE(c.ok()) << c.status();
  EXPECT_EQ(c->type(), VoxelType::kF32);
  EXPECT_EQ(c->StoredValue(0, 0, 0, 0), -two24);
  EXPECT_EQ(c->StoredValue(1, 0, 0, 0), 100001);
  EXPECT_EQ(c->StoredValue(2, 0, 0, 0), two24);
}

TEST(NrrdRead, Int32Beyond2To24IsUnimplemented) {
  const std::string path = testing::MakeTempDir("nrrd_i32big") + "/big.nrrd";
  WriteBytes(path, Attached("type: int\ndimension: 3\nsizes: 2 1 1\nendian: little\nencoding: raw\n",
                            SampleBytes(std::vector<int32_t>{0, (1 << 24) + 1})));
  auto s = ReadNrrd(path);
  EXPECT_TRUE(absl::IsUnimplemented(s.status())) << s.status();
  EXPECT_MENTIONS(s.status(), path);
}

TEST(NrrdRead, ByteSkipRaw) {
  const std::string path = testing::MakeTempDir("nrrd_skip") + "/skip.nrrd";
  const std::vector<int16_t> v = {-7, 8, -9, 10};
  WriteBytes(path, Attached("type: short\ndimension: 3\nsizes: 2 2 1\nendian: little\nencoding: raw\n"
                            "byte skip: 7\n",
                            "JUNKJUN" + SampleBytes(v)));
  auto s = ReadNrrd(path);
  ASSERT_TRUE(s.ok()) << s.status();
  auto f = s->Frame<int16_t>(0);
  EXPECT_EQ(std::vector<int16_t>(f.begin(), f.end()), v);
}

TEST(NrrdRead, ByteSkipGzipSkipsDecompressedBytes) {
  const std::string path = testing::MakeTempDir("nrrd_skipgz") + "/skip.nrrd";
  const std::vector<int16_t> v = {-7, 8, -9, 10};
  WriteBytes(path, Attached("type: short\ndimension: 3\nsizes: 2 2 1\nendian: little\nencoding: gzip\n"
                            "byte skip: 5\n",
                            Gzip("ABCDE" + SampleBytes(v))));
  auto s = ReadNrrd(path);
  ASSERT_TRUE(s.ok()) << s.status();
  auto f = s->Frame<int16_t>(0);
  EXPECT_EQ(std::vector<int16_t>(f.begin(), f.end()), v);
}

TEST(NrrdRead, ByteSkipMinusOneReadsTheLastBytes) {
  const std::string dir = testing::MakeTempDir("nrrd_skipm1");
  const std::vector<uint16_t> v = {1, 2, 65535};
  WriteBytes(dir + "/d.raw", "some leading header bytes" + SampleBytes(v));
  WriteBytes(dir + "/d.nhdr", "NRRD0004\ntype: ushort\ndimension: 3\nsizes: 3 1 1\nendian: little\n"
                              "encoding: raw\nbyte skip: -1\ndata file: d.raw\n");
  auto s = ReadNrrd(dir + "/d.nhdr");
  ASSERT_TRUE(s.ok()) << s.status();
  auto f = s->Frame<uint16_t>(0);
  EXPECT_EQ(std::vector<uint16_t>(f.begin(), f.end()), v);
}

TEST(NrrdRead, TwoDimensionalImageHasOneSlice) {
  const std::string path = testing::MakeTempDir("nrrd_2d") + "/2d.nrrd";
  std::vector<uint8_t> v(12);
  for (size_t i = 0; i < v.size(); ++i) v[i] = static_cast<uint8_t>(i + 100);
  WriteBytes(path, Attached("type: uchar\ndimension: 2\nsizes: 4 3\nencoding: raw\nspacings: 0.5 0.25\n",
                            SampleBytes(v)));
  auto s = ReadNrrd(path);
  ASSERT_TRUE(s.ok()) << s.status();
  ASSERT_EQ(s->dims(), (Dims{4, 3, 1, 1}));
  EXPECT_EQ(s->spacing, (std::array<double, 3>{0.5, 0.25, 1}));
  EXPECT_EQ(s->StoredValue(3, 2, 0, 0), 111);
}

TEST(NrrdRead, TwoDimensionalWithSpaceDirectionsGetsNormal) {
  const std::string path = testing::MakeTempDir("nrrd_2dsd") + "/2d.nrrd";
  WriteBytes(path, Attached("type: uchar\ndimension: 2\nsizes: 2 1\nencoding: raw\n"
                            "space: left-posterior-superior\n"
                            "space directions: (0,0.5,0) (0.25,0,0)\n",
                            "\x01\x02"));
  auto s = ReadNrrd(path);
  ASSERT_TRUE(s.ok()) << s.status();
  ASSERT_EQ(s->dims(), (Dims{2, 1, 1, 1}));
  EXPECT_EQ(s->spacing, (std::array<double, 3>{0.5, 0.25, 1}));
  // (0,1,0) x (1,0,0) = (0,0,-1).
  EXPECT_EQ(s->direction[8], -1);
}

TEST(NrrdRead, CrlfHeaderAndComments) {
  const std::string path = testing::MakeTempDir("nrrd_crlf") + "/c.nrrd";
  WriteBytes(path, "NRRD0004\r\n# a comment\r\ntype: uchar\r\ndimension: 3\r\nsizes: 2 1 1\r\n"
                   "encoding: raw\r\n\r\n\x05\x06");
  auto s = ReadNrrd(path);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(s->StoredValue(0, 0, 0, 0), 5);
  EXPECT_EQ(s->StoredValue(1, 0, 0, 0), 6);
}

// --- Bad input -------------------------------------------------------------------------

TEST(NrrdBadInput, TruncatedRawAttachedIsDataLoss) {
  const std::string path = testing::MakeTempDir("nrrd_trunc") + "/t.nrrd";
  ASSERT_TRUE(WriteNrrd(MakeStudy({5, 7, 3, 1}, VoxelType::kI16), path).ok());
  fs::resize_file(path, fs::file_size(path) - 1);
  auto s = ReadNrrd(path);
  EXPECT_TRUE(absl::IsDataLoss(s.status())) << s.status();
  EXPECT_MENTIONS(s.status(), path);
}

TEST(NrrdBadInput, TruncatedRawDetachedIsDataLoss) {
  const std::string dir = testing::MakeTempDir("nrrd_truncd");
  ASSERT_TRUE(WriteNrrd(MakeStudy({5, 7, 3, 2}, VoxelType::kF32), dir + "/t.nhdr", {.detached = true}).ok());
  fs::resize_file(dir + "/t.raw", fs::file_size(dir + "/t.raw") / 2);
  auto s = ReadNrrd(dir + "/t.nhdr");
  EXPECT_TRUE(absl::IsDataLoss(s.status())) << s.status();
  EXPECT_MENTIONS(s.status(), dir + "/t.raw");
}

TEST(NrrdBadInput, HeaderWithoutBlankLineIsDataLoss) {
  const std::string path = testing::MakeTempDir("nrrd_noblank") + "/n.nrrd";
  WriteBytes(path, "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 1 1 1\nencoding: raw\n");
  auto s = ReadNrrd(path);
  EXPECT_TRUE(absl::IsDataLoss(s.status())) << s.status();
  EXPECT_MENTIONS(s.status(), path);
}

TEST(NrrdBadInput, TruncatedGzipIsDataLoss) {
  const std::string path = testing::MakeTempDir("nrrd_truncgz") + "/t.nrrd";
  ASSERT_TRUE(WriteNrrd(MakeStudy({16, 16, 4, 1}, VoxelType::kI16), path, {.gzip = true}).ok());
  fs::resize_file(path, fs::file_size(path) - 300);
  auto s = ReadNrrd(path);
  EXPECT_TRUE(absl::IsDataLoss(s.status())) << s.status();
  EXPECT_MENTIONS(s.status(), path);
}

TEST(NrrdBadInput, CorruptGzipChecksumIsDataLoss) {
  const std::string path = testing::MakeTempDir("nrrd_crc") + "/c.nrrd";
  ASSERT_TRUE(WriteNrrd(MakeStudy({8, 8, 2, 1}, VoxelType::kU16), path, {.gzip = true}).ok());
  std::string bytes = ReadBytes(path);
  bytes[bytes.size() - 8] ^= 0x5a;  // the CRC-32 of the gzip trailer
  WriteBytes(path, bytes);
  auto s = ReadNrrd(path);
  EXPECT_TRUE(absl::IsDataLoss(s.status())) << s.status();
  EXPECT_MENTIONS(s.status(), path);
}

TEST(NrrdBadInput, CorruptGzipBodyIsDataLoss) {
  const std::string dir = testing::MakeTempDir("nrrd_corruptgz");
  const std::string path = dir + "/c.nrrd";
  ASSERT_TRUE(WriteNrrd(MakeStudy({16, 16, 4, 1}, VoxelType::kI16), path, {.gzip = true}).ok());
  const std::string good = ReadBytes(path);
  const size_t data_start = good.find("\n\n") + 2;
  std::mt19937 rng(7);
  for (int trial = 0; trial < 20; ++trial) {
    std::string bytes = good;
    const size_t at = data_start + 20 + rng() % (bytes.size() - data_start - 40);
    for (int k = 0; k < 4; ++k) bytes[at + k] = static_cast<char>(rng());
    if (bytes == good) continue;
    WriteBytes(path, bytes);
    auto s = ReadNrrd(path);
    EXPECT_TRUE(absl::IsDataLoss(s.status())) << "trial " << trial << ": " << s.status();
    EXPECT_MENTIONS(s.status(), path);
  }
}

TEST(NrrdBadInput, MissingRequiredFieldsAreInvalidArgument) {
  const std::string dir = testing::MakeTempDir("nrrd_missing");
  const std::string data(8, '\0');
  struct Case { const char* name; const char* fields; };
  for (const Case& c : {Case{"sizes", "type: uchar\ndimension: 3\nencoding: raw\n"},
                        Case{"type", "dimension: 3\nsizes: 2 2 2\nencoding: raw\n"},
                        Case{"dimension", "type: uchar\nsizes: 2 2 2\nencoding: raw\n"},
                        Case{"encoding", "type: uchar\ndimension: 3\nsizes: 2 2 2\n"}}) {
    const std::string path = absl::StrCat(dir, "/no_", c.name, ".nrrd");
    WriteBytes(path, Attached(c.fields, data));
    auto s = ReadNrrd(path);
    EXPECT_TRUE(absl::IsInvalidArgument(s.status())) << c.name << ": " << s.status();
    EXPECT_MENTIONS(s.status(), path);
    EXPECT_MENTIONS(s.status(), c.name);
  }
}

TEST(NrrdBadInput, MalformedHeadersNameThePath) {
  const std::string dir = testing::MakeTempDir("nrrd_malformed");
  const std::string data(8, '\0');
  const std::vector<std::string> headers = {
      "type: uchar\ndimension: 3\nsizes: 2 2\nencoding: raw\n",          // sizes/dimension
      "type: uchar\ndimension: 3\nsizes: 2 0 2\nencoding: raw\n",        // zero size
      "type: uchar\ndimension: 3\nsizes: 2 x 2\nencoding: raw\n",        // not a number
      "type: uchar\ndimension: 9\nsizes: 2 2 2\nencoding: raw\n",        // dimension
      "type: complex\ndimension: 3\nsizes: 2 2 2\nencoding: raw\n",      // type
      "type: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: bzip2\n",      // encoding
      "type: short\ndimension: 3\nsizes: 2 2 1\nencoding: raw\n",        // no endian
      "type: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: raw\nspace directions: (1,0,0) (0,1,0)\n",
      "type: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: raw\nspace directions: (1,0,0) (2,0,0) (0,0,1)\n",
      "type: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: raw\nspace directions: (1,0,0) (0,nan,0) (0,0,1)\n",
      "type: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: raw\nthis line has no colon\n",
      "type: uchar\ndimension: 4\nsizes: 2 2 2 2\nencoding: raw\nkinds: domain list list domain\n",
  };
  for (size_t i = 0; i < headers.size(); ++i) {
    const std::string path = absl::StrCat(dir, "/m", i, ".nrrd");
    WriteBytes(path, Attached(headers[i], data));
    auto s = ReadNrrd(path);
    EXPECT_FALSE(s.ok()) << headers[i];
    EXPECT_MENTIONS(s.status(), path);
  }
}

TEST(NrrdBadInput, NotNrrdAndMissingFile) {
  const std::string dir = testing::MakeTempDir("nrrd_notnrrd");
  WriteBytes(dir + "/x.nrrd", "P5\n2 2\n255\n....");
  auto a = ReadNrrd(dir + "/x.nrrd");
  EXPECT_TRUE(absl::IsInvalidArgument(a.status())) << a.status();
  EXPECT_MENTIONS(a.status(), dir + "/x.nrrd");
  auto b = ReadNrrd(dir + "/absent.nrrd");
  EXPECT_TRUE(absl::IsNotFound(b.status())) << b.status();
  EXPECT_MENTIONS(b.status(), dir + "/absent.nrrd");
  WriteBytes(dir + "/v9.nrrd", "NRRD0009\ntype: uchar\n\n");
  auto c = ReadNrrd(dir + "/v9.nrrd");
  EXPECT_FALSE(c.ok());
  EXPECT_MENTIONS(c.status(), dir + "/v9.nrrd");
}

TEST(NrrdBadInput, RandomBytesAreAnErrorNotACrash) {
  const std::string dir = testing::MakeTempDir("nrrd_random");
  std::mt19937 rng(20240607);
  for (int i = 0; i < 200; ++i) {
    std::string bytes(rng() % 2048, '\0');
    for (char& c : bytes) c = static_cast<char>(rng());
    if (i % 2) bytes = "NRRD0004\n" + bytes;  // past the magic check
    const std::string path = absl::StrCat(dir, "/r", i, ".nrrd");
    WriteBytes(path, bytes);
    auto s = ReadNrrd(path);
    EXPECT_FALSE(s.ok()) << path;
    EXPECT_MENTIONS(s.status(), path);
  }
}

TEST(NrrdBadInput, MutatedHeadersDoNotCrash) {
  const std::string dir = testing::MakeTempDir("nrrd_mutate");
  for (bool gzip : {false, true}) {
    const std::string src = dir + (gzip ? "/src_gz.nrrd" : "/src.nrrd");
    ASSERT_TRUE(WriteNrrd(MakeStudy({5, 4, 3, 2}, VoxelType::kI16), src, {.gzip = gzip}).ok());
    const std::string good = ReadBytes(src);
    const size_t header = good.find("\n\n") + 1;
    std::mt19937 rng(gzip ? 99 : 98);
    const std::string alphabet = "0123456789-+.e() :=\n ,abcnxyz";
    for (int i = 0; i < 300; ++i) {
      std::string bytes = good;
      for (int k = 0, n = 1 + rng() % 4; k < n; ++k) {
        bytes[9 + rng() % (header - 9)] = alphabet[rng() % alphabet.size()];
      }
      const std::string path = absl::StrCat(dir, "/m", gzip, "_", i, ".nrrd");
      WriteBytes(path, bytes);
      auto s = ReadNrrd(path);
      if (!s.ok()) {
        EXPECT_MENTIONS(s.status(), path);
      } else {
        EXPECT_GT(s->dims().VoxelsPerFrame() * s->dims().t, 0);
      }
    }
  }
}

TEST(NrrdBadInput, AbsurdSizesFailWithoutAllocating) {
  const std::string dir = testing::MakeTempDir("nrrd_absurd");
  // 10^15 voxels from a file of a few bytes: an attempt to allocate would throw.
  const std::vector<std::string> cases = {
      Attached("type: uchar\ndimension: 3\nsizes: 100000 100000 100000\nencoding: raw\n", "abcd"),
      Attached("type: uchar\ndimension: 3\nsizes: 100000 100000 100000\nencoding: gzip\n",
               Gzip("abcd")),
      Attached("type: float\ndimension: 4\nsizes: 2147483648 2147483648 2147483648 2147483648\n"
               "endian: little\nencoding: gzip\n",
               Gzip(std::string(64, '\0'))),
      Attached("type: float\ndimension: 4\nsizes: 2147483648 2147483648 2147483648 2147483648\n"
               "endian: little\nencoding: raw\n",
               std::string(64, '\0')),
      Attached("type: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: gzip\nbyte skip: 100000000000000\n",
               Gzip(std::string(8, '\0'))),
      Attached("type: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: raw\nbyte skip: 9223372036854775000\n",
               std::string(8, '\0')),
  };
  for (size_t i = 0; i < cases.size(); ++i) {
    const std::string path = absl::StrCat(dir, "/a", i, ".nrrd");
    WriteBytes(path, cases[i]);
    auto s = ReadNrrd(path);
    EXPECT_FALSE(s.ok()) << i;
    EXPECT_MENTIONS(s.status(), path);
  }
}

TEST(NrrdBadInput, DataFileThatIsADirectoryIsAnError) {
  const std::string dir = testing::MakeTempDir("nrrd_dirdata");
  fs::create_directory(dir + "/sub");
  for (const char* enc : {"raw", "gzip"}) {
    const std::string path = absl::StrCat(dir, "/", enc, ".nhdr");
    WriteBytes(path, absl::StrCat("NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: ", enc,
                                  "\ndata file: sub\n"));
    auto s = ReadNrrd(path);
    EXPECT_FALSE(s.ok()) << enc;
    EXPECT_MENTIONS(s.status(), dir + "/sub");
  }
}

TEST(NrrdBadInput, MissingDetachedDataFileIsNotFound) {
  const std::string dir = testing::MakeTempDir("nrrd_nodata");
  ASSERT_TRUE(WriteNrrd(MakeStudy({2, 2, 2, 1}, VoxelType::kU8), dir + "/d.nhdr", {.detached = true}).ok());
  fs::remove(dir + "/d.raw");
  auto s = ReadNrrd(dir + "/d.nhdr");
  EXPECT_TRUE(absl::IsNotFound(s.status())) << s.status();
  EXPECT_MENTIONS(s.status(), dir + "/d.raw");
}

}  // namespace
}  // namespace voxcast
