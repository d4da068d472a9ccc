#include "common/volume/nifti.h"

#include <nifti2_io.h>

#include <array>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "tests/testing/test_data.h"

namespace voxcast {
namespace {

using testing::WriteBytes;
using testing::ReadBytes;
using testing::FrameValues;

namespace fs = std::filesystem;

struct NimFree {
  void operator()(nifti_image* nim) const { nifti_image_free(nim); }
};
using NimPtr = std::unique_ptr<nifti_image, NimFree>;

// A NIfTI-1 image of nx*ny*nz*nt voxels (zeroed), unit pixdim, no qform/sform.
NimPtr MakeNim(int64_t nx, int64_t ny, int64_t nz, int64_t nt, int datatype) {
  const int64_t dims[8] = {nt > 1 ? 4 : 3, nx, ny, nz, nt, 1, 1, 1};
  NimPtr nim(nifti_make_new_nim(dims, datatype, /*data_fill=*/1));
  EXPECT_NE(nim, nullptr);
  nim->nifti_type = NIFTI_FTYPE_NIFTI1_1;
  nim->qform_code = 0;
  nim->sform_code = 0;
  nim->scl_slope = 0;
  nim->scl_inter = 0;
  nim->xyz_units = NIFTI_UNITS_MM;
  nim->time_units = NIFTI_UNITS_SEC;
  return nim;
}

void SetPixdim(nifti_image* nim, double dx, double dy, double dz, double dt = 0) {
  nim->pixdim[1] = nim->dx = dx;
  nim->pixdim[2] = nim->dy = dy;
  nim->pixdim[3] = nim->dz = dz;
  nim->pixdim[4] = nim->dt = dt;
}

// sform rows: RAS = M * (i, j, k, 1).
void SetSform(nifti_image* nim, const double m[3][4]) {
  nim->sform_code = NIFTI_XFORM_SCANNER_ANAT;
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) nim->sto_xyz.m[r][c] = r < 3 ? m[r][c] : (c == 3 ? 1 : 0);
  nim->sto_ijk = nifti_dmat44_inverse(nim->sto_xyz);
}

void Write(nifti_image* nim, const std::string& path) {
  ASSERT_EQ(nifti_set_filenames(nim, path.c_str(), /*check=*/0, /*set_byte_order=*/1), 0) << path;
  ASSERT_STREQ(nim->fname, path.c_str());
  ASSERT_STREQ(nim->iname, path.c_str());
  nifti_image_write(nim);
  ASSERT_TRUE(fs::exists(path)) << path;
}

TEST(NiftiRead, Int16NiiWithPixdimAndRescale) {
  const std::string path = testing::MakeTempDir("nii_i16") + "/v.nii";
  NimPtr nim = MakeNim(5, 7, 3, 1, NIFTI_TYPE_INT16);
  std::vector<int16_t> v(5 * 7 * 3);
  std::mt19937 rng(11);
  for (auto& x : v) x = static_cast<int16_t>(static_cast<int32_t>(rng() % 65536) - 32768);
  v[0] = -32768;
  v[1] = 32767;
  std::memcpy(nim->data, v.data(), v.size() * sizeof(int16_t));
  SetPixdim(nim.get(), 0.5, 0.75, 2.5);
  nim->scl_slope = 2.0;
  nim->scl_inter = -1024.0;
  Write(nim.get(), path);

  auto s = ReadNifti(path);
  ASSERT_TRUE(s.ok()) << s.status();
  ASSERT_EQ(s->dims(), (Dims{5, 7, 3, 1}));
  ASSERT_EQ(s->type(), VoxelType::kI16);
  EXPECT_EQ(FrameValues<int16_t>(*s), v);
  EXPECT_EQ(s->StoredValue(4, 6, 2, 0), v.back());
  EXPECT_EQ(s->spacing, (std::array<double, 3>{0.5, 0.75, 2.5}));
  EXPECT_EQ(s->direction, (std::array<double, 9>{1, 0, 0, 0, 1, 0, 0, 0, 1}));
  EXPECT_EQ(s->origin, (std::array<double, 3>{0, 0, 0}));
  EXPECT_EQ(s->rescale_slope, 2.0);
  EXPECT_EQ(s->rescale_intercept, -1024.0);
  EXPECT_EQ(s->source_format, "nifti");
}

TEST(NiftiRead, ZeroSlopeMeansNoRescale) {
  const std::string path = testing::MakeTempDir("nii_noscale") + "/v.nii";
  NimPtr nim = MakeNim(2, 1, 1, 1, NIFTI_TYPE_UINT8);
  static_cast<uint8_t*>(nim->data)[1] = 77;
  nim->scl_slope = 0;
  nim->scl_inter = 5;
  Write(nim.get(), path);
  auto s = ReadNifti(path);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(s->type(), VoxelType::kU8);
  EXPECT_EQ(s->StoredValue(1, 0, 0, 0), 77);
  EXPECT_EQ(s->rescale_slope, 1.0);
  EXPECT_EQ(s->rescale_intercept, 0.0);
}

TEST(NiftiRead, GzipUint16WithRasSformBecomesLps) {
  const std::string path = testing::MakeTempDir("nii_gz") + "/v.nii.gz";
  NimPtr nim = MakeNim(4, 3, 2, 1, NIFTI_TYPE_UINT16);
  std::vector<uint16_t> v(4 * 3 * 2);
  for (size_t i = 0; i < v.size(); ++i) v[i] = static_cast<uint16_t>(i * 2849);
  v[5] = 65535;
  std::memcpy(nim->data, v.data(), v.size() * sizeof(uint16_t));
  SetPixdim(nim.get(), 2, 3, 4);
  const double m[3][4] = {{2, 0, 0, 10}, {0, 3, 0, -20}, {0, 0, 4, 30}};
  SetSform(nim.get(), m);
  Write(nim.get(), path);
  // Really gzip on disk.
  const std::string bytes = ReadBytes(path);
  ASSERT_GE(bytes.size(), 2u);
  EXPECT_EQ(static_cast<uint8_t>(bytes[0]), 0x1f);
  EXPECT_EQ(static_cast<uint8_t>(bytes[1]), 0x8b);

  auto s = ReadNifti(path);
  ASSERT_TRUE(s.ok()) << s.status();
  ASSERT_EQ(s->dims(), (Dims{4, 3, 2, 1}));
  ASSERT_EQ(s->type(), VoxelType::kU16);
  EXPECT_EQ(FrameValues<uint16_t>(*s), v);
  EXPECT_EQ(s->spacing, (std::array<double, 3>{2, 3, 4}));
  EXPECT_EQ(s->direction, (std::array<double, 9>{-1, 0, 0, 0, -1, 0, 0, 0, 1}));
  EXPECT_EQ(s->origin, (std::array<double, 3>{-10, 20, 30}));
}

TEST(NiftiRead, ObliqueSformNegatesXAndY) {
  const std::string path = testing::MakeTempDir("nii_oblique") + "/v.nii";
  NimPtr nim = MakeNim(2, 2, 2, 1, NIFTI_TYPE_UINT8);
  SetPixdim(nim.get(), 2, 3, 1.5);
  // Rotation by atan2(0.8, 0.6) about z, spacings 2, 3, 1.5.
  const double m[3][4] = {{0.6 * 2, -0.8 * 3, 0, 5.5}, {0.8 * 2, 0.6 * 3, 0, -6.25}, {0, 0, 1.5, 7}};
  SetSform(nim.get(), m);
  Write(nim.get(), path);
  auto s = ReadNifti(path);
  ASSERT_TRUE(s.ok()) << s.status();
  // The NIfTI-1 header stores the sform in float32.
  constexpr double kTol = 1e-6;
  EXPECT_NEAR(s->spacing[0], 2, kTol);
  EXPECT_NEAR(s->spacing[1], 3, kTol);
  EXPECT_NEAR(s->spacing[2], 1.5, kTol);
  const std::array<double, 9> want = {-0.6, -0.8, 0, 0.8, -0.6, 0, 0, 0, 1};
  for (int i = 0; i < 9; ++i) EXPECT_NEAR(s->direction[i], want[i], kTol) << i;
  EXPECT_EQ(s->origin, (std::array<double, 3>{-5.5, 6.25, 7}));
}

TEST(NiftiRead, QformIsUsedWithoutSform) {
  const std::string path = testing::MakeTempDir("nii_qform") + "/v.nii";
  NimPtr nim = MakeNim(2, 2, 2, 1, NIFTI_TYPE_INT16);
  SetPixdim(nim.get(), 0.5, 0.5, 3);
  nim->qform_code = NIFTI_XFORM_SCANNER_ANAT;
  nim->quatern_b = nim->quatern_c = nim->quatern_d = 0;  // identity rotation
  nim->qfac = 1;
  nim->qoffset_x = 12;
  nim->qoffset_y = -8;
  nim->qoffset_z = 4;
  Write(nim.get(), path);
  auto s = ReadNifti(path);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(s->spacing, (std::array<double, 3>{0.5, 0.5, 3}));
  EXPECT_EQ(s->direction, (std::array<double, 9>{-1, 0, 0, 0, -1, 0, 0, 0, 1}));
  EXPECT_EQ(s->origin, (std::array<double, 3>{-12, 8, 4}));
}

TEST(NiftiRead, FourDimensionalFloatWithFrameTimes) {
  const std::string path = testing::MakeTempDir("nii_4d") + "/v.nii";
  NimPtr nim = MakeNim(3, 2, 2, 4, NIFTI_TYPE_FLOAT32);
  float* d = static_cast<float*>(nim->data);
  for (int t = 0; t < 4; ++t)
    for (int i = 0; i < 12; ++i) d[t * 12 + i] = t * 100.0f + i + 0.25f;
  SetPixdim(nim.get(), 1, 1, 1, 0.5);
  Write(nim.get(), path);
  auto s = ReadNifti(path);
  ASSERT_TRUE(s.ok()) << s.status();
  ASSERT_EQ(s->dims(), (Dims{3, 2, 2, 4}));
  ASSERT_EQ(s->type(), VoxelType::kF32);
  for (int t = 0; t < 4; ++t)
    for (int z = 0; z < 2; ++z)
      for (int y = 0; y < 2; ++y)
        for (int x = 0; x < 3; ++x)
          ASSERT_EQ(s->StoredValue(x, y, z, t), t * 100.0 + s->Index(x, y, z) + 0.25);
  EXPECT_EQ(s->StoredValue(2, 1, 1, 3), 311.25);
  EXPECT_EQ(s->frame_times_s, (std::vector<double>{0, 0.5, 1.0, 1.5}));
}

TEST(NiftiRead, FourDimensionalGzipMillisecondsAndInt8) {
  const std::string path = testing::MakeTempDir("nii_4dgz") + "/v.nii.gz";
  NimPtr nim = MakeNim(2, 2, 1, 3, NIFTI_TYPE_INT8);
  int8_t* d = static_cast<int8_t*>(nim->data);
  for (int i = 0; i < 12; ++i) d[i] = static_cast<int8_t>(i * 20 - 128);
  SetPixdim(nim.get(), 1, 1, 1, 250);
  nim->time_units = NIFTI_UNITS_MSEC;
  Write(nim.get(), path);
  auto s = ReadNifti(path);
  ASSERT_TRUE(s.ok()) << s.status();
  ASSERT_EQ(s->dims(), (Dims{2, 2, 1, 3}));
  ASSERT_EQ(s->type(), VoxelType::kI16);  // int8 widens exactly
  EXPECT_EQ(s->StoredValue(0, 0, 0, 0), -128);
  EXPECT_EQ(s->StoredValue(1, 1, 0, 2), 11 * 20 - 128);
  EXPECT_EQ(s->frame_times_s, (std::vector<double>{0, 0.25, 0.5}));
}

TEST(NiftiRead, Int32NarrowsAndFloat64BecomesF32) {
  const std::string dir = testing::MakeTempDir("nii_types");
  NimPtr a = MakeNim(3, 1, 1, 1, NIFTI_TYPE_INT32);
  const int32_t iv[3] = {-40000 / 2, 0, 20000};
  std::memcpy(a->data, iv, sizeof(iv));
  Write(a.get(), dir + "/i32.nii");
  auto sa = ReadNifti(dir + "/i32.nii");
  ASSERT_TRUE(sa.ok()) << sa.status();
  EXPECT_EQ(sa->type(), VoxelType::kI16);
  EXPECT_EQ(FrameValues<int16_t>(*sa), (std::vector<int16_t>{-20000, 0, 20000}));

  NimPtr b = MakeNim(2, 1, 1, 1, NIFTI_TYPE_FLOAT64);
  const double dv[2] = {-2.5, 1e10};
  std::memcpy(b->data, dv, sizeof(dv));
  Write(b.get(), dir + "/f64.nii");
  auto sb = ReadNifti(dir + "/f64.nii");
  ASSERT_TRUE(sb.ok()) << sb.status();
  EXPECT_EQ(sb->type(), VoxelType::kF32);
  EXPECT_EQ(FrameValues<float>(*sb), (std::vector<float>{-2.5f, 1e10f}));
}

// --- Bad input -------------------------------------------------------------------------

TEST(NiftiBadInput, TruncatedNiiIsDataLoss) {
  const std::string path = testing::MakeTempDir("nii_trunc") + "/t.nii";
  NimPtr nim = MakeNim(8, 8, 8, 1, NIFTI_TYPE_INT16);
  Write(nim.get(), path);
  fs::resize_file(path, fs::file_size(path) - 1);
  auto s = ReadNifti(path);
  EXPECT_TRUE(absl::IsDataLoss(s.status())) << s.status();
  EXPECT_MENTIONS(s.status(), path);
  // Header intact, no voxels at all.
  fs::resize_file(path, 352);
  auto s2 = ReadNifti(path);
  EXPECT_TRUE(absl::IsDataLoss(s2.status())) << s2.status();
  EXPECT_MENTIONS(s2.status(), path);
}

TEST(NiftiBadInput, TruncatedNiiGzIsAnError) {
  const std::string path = testing::MakeTempDir("nii_truncgz") + "/t.nii.gz";
  NimPtr nim = MakeNim(32, 32, 8, 1, NIFTI_TYPE_INT16);
  std::mt19937 rng(5);
  int16_t* d = static_cast<int16_t*>(nim->data);
  for (int i = 0; i < 32 * 32 * 8; ++i) d[i] = static_cast<int16_t>(rng());
  Write(nim.get(), path);
  fs::resize_file(path, fs::file_size(path) / 2);
  auto s = ReadNifti(path);
  EXPECT_TRUE(absl::IsDataLoss(s.status())) << s.status();
  EXPECT_MENTIONS(s.status(), path);
}

TEST(NiftiBadInput, MissingFileIsAnErrorNamingIt) {
  const std::string path = testing::MakeTempDir("nii_missing") + "/absent.nii";
  auto s = ReadNifti(path);
  EXPECT_FALSE(s.ok());
  EXPECT_MENTIONS(s.status(), path);
}

TEST(NiftiBadInput, RandomBytesAreAnErrorNotACrash) {
  const std::string dir = testing::MakeTempDir("nii_random");
  std::mt19937 rng(31337);
  for (int i = 0; i < 100; ++i) {
    std::string bytes(rng() % 4096, '\0');
    for (char& c : bytes) c = static_cast<char>(rng());
    const std::string path = absl::StrCat(dir, "/r", i, i % 2 ? ".nii.gz" : ".nii");
    WriteBytes(path, bytes);
    auto s = ReadNifti(path);
    EXPECT_FALSE(s.ok()) << path;
    EXPECT_MENTIONS(s.status(), path);
  }
}

TEST(NiftiBadInput, MutatedHeadersDoNotCrash) {
  const std::string dir = testing::MakeTempDir("nii_mutate");
  NimPtr nim = MakeNim(4, 3, 2, 1, NIFTI_TYPE_INT16);
  SetPixdim(nim.get(), 1, 1, 1);
  Write(nim.get(), dir + "/src.nii");
  const std::string good = ReadBytes(dir + "/src.nii");
  std::mt19937 rng(8);
  for (int i = 0; i < 300; ++i) {
    std::string bytes = good;
    for (int k = 0, n = 1 + rng() % 3; k < n; ++k) bytes[rng() % 348] = static_cast<char>(rng());
    const std::string path = absl::StrCat(dir, "/m", i, ".nii");
    WriteBytes(path, bytes);
    auto s = ReadNifti(path);
    if (!s.ok()) {
      EXPECT_MENTIONS(s.status(), path);
    } else {
      EXPECT_GT(s->dims().VoxelsPerFrame() * s->dims().t, 0);
    }
  }
}

}  // namespace
}  // namespace voxcast
