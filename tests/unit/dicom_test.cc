// DICOM series assembly on synthetic series whose answer is known exactly.
#include "common/volume/dicom.h"

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <random>

#include <gtest/gtest.h>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "common/volume/volume_io.h"
#include "tests/testing/dicom_writer.h"
#include "tests/testing/test_data.h"

namespace voxcast {
namespace {

using testing::MakeTempDir;
using testing::SyntheticSlice;
using testing::TransferSyntax;
using testing::WriteDicomSlice;

// Value of voxel (x, y) of slice k at time t in the phantoms below.
int32_t PhantomValue(int x, int y, int k, int t = 0) { return 1000 * t + 100 * k + 10 * y + x; }

SyntheticSlice PhantomSlice(int rows, int cols, int k, double z, int t = 0) {
  SyntheticSlice s;
  s.rows = rows;
  s.cols = cols;
  s.position = {-10.0, -20.0, z};
  s.row_spacing = 0.5;
  s.col_spacing = 0.75;
  s.pixels.resize(rows * cols);
  for (int y = 0; y < rows; ++y)
    for (int x = 0; x < cols; ++x) s.pixels[y * cols + x] = PhantomValue(x, y, k, t);
  return s;
}

// Writes `n` slices at z = z0 + k * gap, with file names in the reverse of spatial order.
std::string WriteStack(const std::string& dir, int rows, int cols, int n, double gap,
                       TransferSyntax syntax = TransferSyntax::kExplicitLE) {
  for (int k = 0; k < n; ++k) {
    SyntheticSlice s = PhantomSlice(rows, cols, k, 5.0 + gap * k);
    s.syntax = syntax;
    s.instance_number = k + 1;
    EXPECT_TRUE(WriteDicomSlice(s, absl::StrCat(dir, "/IM", 1000 - k, ".dcm")).ok());
  }
  return dir;
}

void ExpectPhantom(const Study& s, int t = 0) {
  for (int64_t z = 0; z < s.dims().z; ++z)
    for (int64_t y = 0; y < s.dims().y; ++y)
      for (int64_t x = 0; x < s.dims().x; ++x)
        ASSERT_EQ(s.StoredValue(x, y, z, t), PhantomValue(x, y, z, t)) << x << "," << y << "," << z << "," << t;
}

TEST(DicomSeries, SortsByPositionNotFileName) {
  const std::string dir = WriteStack(MakeTempDir("dicom"), 6, 5, 7, 2.5);
  auto s = ReadDicomFolder(dir);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(s->dims(), (Dims{5, 6, 7, 1}));
  EXPECT_EQ(s->type(), VoxelType::kU16);
  EXPECT_DOUBLE_EQ(s->spacing[0], 0.75);
  EXPECT_DOUBLE_EQ(s->spacing[1], 0.5);
  EXPECT_NEAR(s->spacing[2], 2.5, 1e-9);
  EXPECT_NEAR(s->origin[2], 5.0, 1e-9);
  EXPECT_TRUE(s->acquisition.regular);
  ExpectPhantom(*s);
}

// The identity attributes the catalog keeps, in the file's character set (here ISO 8859-1)
// read as UTF-8; the legacy date form normalized.
TEST(DicomSeries, IdentityIsReadAsUtf8) {
  const std::string dir = MakeTempDir("dicom_identity");
  for (int k = 0; k < 3; ++k) {
    SyntheticSlice s = PhantomSlice(4, 5, k, 2.0 * k);
    s.character_set = "ISO_IR 100";
    s.patient_id = "PAT-7";
    s.patient_name = "M\xfcller^J\xf6rg";
    s.study_date = "2019.03.07";
    s.study_time = "101530.25";
    s.study_description = "Thorax \xe0 contraste";
    s.series_description = "Axial 1.0";
    s.body_part = "CHEST";
    s.accession_number = "ACC123";
    s.modality = "CT";
    ASSERT_TRUE(WriteDicomSlice(s, absl::StrCat(dir, "/IM", k, ".dcm")).ok());
  }
  auto s = LoadStudy(dir);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(s->patient_id, "PAT-7");
  EXPECT_EQ(s->patient_name, "M\xc3\xbcller^J\xc3\xb6rg");
  EXPECT_EQ(s->study_date, "20190307");
  EXPECT_EQ(s->study_time, "101530.25");
  EXPECT_EQ(s->study_description, "Thorax \xc3\xa0 contraste");
  EXPECT_EQ(s->series_description, "Axial 1.0");
  EXPECT_EQ(s->body_part_examined, "CHEST");
  EXPECT_EQ(s->accession_number, "ACC123");
  EXPECT_EQ(s->study_uid, SyntheticSlice().study_uid);
  EXPECT_EQ(s->series_uid, SyntheticSlice().series_uid);
  EXPECT_EQ(s->modality, "CT");
}

TEST(DicomSeries, ObliqueDescendingStackSortsAlongNormal) {
  const std::string dir = MakeTempDir("dicom");
  // Rows along (cos a, sin a, 0), columns along z; the normal is (sin a, -cos a, 0).
  const double a = 0.3;
  const std::array<double, 6> iop = {std::cos(a), std::sin(a), 0, 0, 0, 1};
  const std::array<double, 3> n = {std::sin(a), -std::cos(a), 0};
  for (int k = 0; k < 4; ++k) {
    SyntheticSlice s = PhantomSlice(3, 3, k, 0);
    s.orientation = iop;
    s.position = {n[0] * 3.0 * k, n[1] * 3.0 * k, 0};
    ASSERT_TRUE(WriteDicomSlice(s, absl::StrCat(dir, "/", k % 2 ? "a" : "z", k, ".dcm")).ok());
  }
  auto s = ReadDicomFolder(dir);
  ASSERT_TRUE(s.ok()) << s.status();
  ExpectPhantom(*s);
  EXPECT_NEAR(s->spacing[2], 3.0, 1e-6);
  EXPECT_NEAR(s->direction[6], n[0], 1e-6);
  EXPECT_NEAR(s->direction[7], n[1], 1e-6);
}

TEST(DicomSeries, OneSliceTakesThicknessAsSpacing) {
  const std::string dir = MakeTempDir("dicom");
  SyntheticSlice s = PhantomSlice(4, 4, 0, 1.0);
  s.slice_thickness = 3.0;
  ASSERT_TRUE(WriteDicomSlice(s, dir + "/only.dcm").ok());
  auto st = LoadStudy(dir + "/only.dcm");
  ASSERT_TRUE(st.ok()) << st.status();
  EXPECT_EQ(st->dims(), (Dims{4, 4, 1, 1}));
  EXPECT_DOUBLE_EQ(st->spacing[2], 3.0);
  ExpectPhantom(*st);
}

TEST(DicomSeries, SizesNotMultiplesOfFour) {
  const std::string dir = WriteStack(MakeTempDir("dicom"), 7, 5, 3, 1.0);
  auto s = ReadDicomFolder(dir);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(s->dims(), (Dims{5, 7, 3, 1}));
  ExpectPhantom(*s);
}

TEST(DicomSeries, FullUnsigned16BitRange) {
  const std::string dir = MakeTempDir("dicom");
  for (int k = 0; k < 2; ++k) {
    SyntheticSlice s = PhantomSlice(2, 2, k, k);
    s.pixels = {0, 65535, 32768, 1};
    ASSERT_TRUE(WriteDicomSlice(s, absl::StrCat(dir, "/", k, ".dcm")).ok());
  }
  auto s = ReadDicomFolder(dir);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(s->type(), VoxelType::kU16);
  EXPECT_EQ(s->StoredRange(), (std::pair<double, double>{0, 65535}));
  EXPECT_EQ(s->StoredValue(1, 0, 1, 0), 65535);
}

TEST(DicomSeries, NegativeSignedValuesAndRescale) {
  const std::string dir = MakeTempDir("dicom");
  for (int k = 0; k < 2; ++k) {
    SyntheticSlice s = PhantomSlice(2, 2, k, k);
    s.is_signed = true;
    s.pixels = {-32768, 32767, -1024, 0};
    s.intercept = -1024;
    ASSERT_TRUE(WriteDicomSlice(s, absl::StrCat(dir, "/", k, ".dcm")).ok());
  }
  auto s = ReadDicomFolder(dir);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(s->type(), VoxelType::kI16);
  EXPECT_EQ(s->StoredValue(0, 0, 0, 0), -32768);
  EXPECT_EQ(s->StoredValue(1, 0, 0, 0), 32767);
  EXPECT_EQ(s->StoredValue(0, 1, 1, 0), -1024);
  EXPECT_DOUBLE_EQ(s->rescale_intercept, -1024);
}

TEST(DicomSeries, BitsAboveHighBitAreMasked) {
  const std::string dir = MakeTempDir("dicom");
  SyntheticSlice s = PhantomSlice(2, 2, 0, 0);
  s.bits_stored = 12;
  s.pixels = {0, 4095, 100, 2048};
  s.garbage_above_stored = 0xF000;  // overlay bits in the unused top nibble
  ASSERT_TRUE(WriteDicomSlice(s, dir + "/u12.dcm").ok());
  auto u = LoadStudy(dir + "/u12.dcm");
  ASSERT_TRUE(u.ok()) << u.status();
  EXPECT_EQ(u->bits_stored, 12);
  EXPECT_EQ(u->StoredValue(1, 0, 0, 0), 4095);
  EXPECT_EQ(u->StoredValue(0, 1, 0, 0), 100);

  SyntheticSlice n = s;
  n.is_signed = true;
  n.pixels = {-5, -2048, 2047, 0};  // 12-bit two's complement, sign-extended on read
  ASSERT_TRUE(WriteDicomSlice(n, dir + "/s12.dcm").ok());
  auto v = LoadStudy(dir + "/s12.dcm");
  ASSERT_TRUE(v.ok()) << v.status();
  EXPECT_EQ(v->StoredValue(0, 0, 0, 0), -5);
  EXPECT_EQ(v->StoredValue(1, 0, 0, 0), -2048);
  EXPECT_EQ(v->StoredValue(0, 1, 0, 0), 2047);
}

TEST(DicomSeries, EightBitPixels) {
  const std::string dir = MakeTempDir("dicom");
  SyntheticSlice s = PhantomSlice(2, 3, 0, 0);
  s.bits_allocated = 8;
  s.bits_stored = 8;
  s.pixels = {0, 255, 7, 128, 1, 254};
  ASSERT_TRUE(WriteDicomSlice(s, dir + "/u8.dcm").ok());
  auto u = LoadStudy(dir + "/u8.dcm");
  ASSERT_TRUE(u.ok()) << u.status();
  EXPECT_EQ(u->type(), VoxelType::kU8);
  EXPECT_EQ(u->StoredValue(1, 0, 0, 0), 255);
  EXPECT_EQ(u->StoredValue(2, 1, 0, 0), 254);
}

class DicomTransferSyntax : public ::testing::TestWithParam<TransferSyntax> {};

// The transfer syntax UID each file must carry in its meta header.
const char* SyntaxUid(TransferSyntax t) {
  switch (t) {
    case TransferSyntax::kExplicitLE: return "1.2.840.10008.1.2.1";
    case TransferSyntax::kImplicitLE: return "1.2.840.10008.1.2";
    case TransferSyntax::kExplicitBE: return "1.2.840.10008.1.2.2";
    case TransferSyntax::kDeflatedLE: return "1.2.840.10008.1.2.1.99";
    case TransferSyntax::kJpegLsLossless: return "1.2.840.10008.1.2.4.80";
    case TransferSyntax::kRle: return "1.2.840.10008.1.2.5";
    case TransferSyntax::kJpegLossless: return "1.2.840.10008.1.2.4.70";
    case TransferSyntax::kJpeg2000Lossless: return "1.2.840.10008.1.2.4.90";
  }
  return "";
}

TEST_P(DicomTransferSyntax, DecodesExactly) {
  const std::string dir = WriteStack(MakeTempDir("dicom"), 9, 11, 3, 1.5, GetParam());
  {
    std::ifstream f(dir + "/IM1000.dcm", std::ios::binary);
    const std::string bytes((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
    // The UID is NUL-padded to even length inside the meta header.
    const std::string uid = SyntaxUid(GetParam());
    EXPECT_TRUE(bytes.find(uid + (uid.size() % 2 ? std::string(1, '\0') : std::string())) != std::string::npos)
        << "file was not written in the syntax under test";
  }
  auto s = ReadDicomFolder(dir);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(s->dims(), (Dims{11, 9, 3, 1}));
  ExpectPhantom(*s);
}

INSTANTIATE_TEST_SUITE_P(AllDecodable, DicomTransferSyntax,
                         ::testing::Values(TransferSyntax::kExplicitLE, TransferSyntax::kImplicitLE,
                                           TransferSyntax::kExplicitBE, TransferSyntax::kDeflatedLE,
                                           TransferSyntax::kJpegLsLossless,
                                           TransferSyntax::kRle, TransferSyntax::kJpegLossless,
                                           TransferSyntax::kJpeg2000Lossless));

TEST(DicomSeries, CorruptJpeg2000IsDataLossNamingTheFile) {
  const std::string dir = WriteStack(MakeTempDir("dicom"), 16, 16, 2, 1.0, TransferSyntax::kJpeg2000Lossless);
  const std::string victim = dir + "/IM1000.dcm";
  // Overwrite the middle of the codestream (the file ends with the pixel data).
  std::fstream f(victim, std::ios::in | std::ios::out | std::ios::binary);
  f.seekp(-60, std::ios::end);
  f << std::string(40, '\xff');
  f.close();
  auto s = ReadDicomFolder(dir);
  ASSERT_FALSE(s.ok());
  EXPECT_TRUE(absl::IsDataLoss(s.status())) << s.status();
  EXPECT_TRUE(absl::StrContains(s.status().message(), "IM1000.dcm")) << s.status();
}

TEST(DicomSeries, FourDByTemporalPositionIdentifier) {
  const std::string dir = MakeTempDir("dicom");
  std::vector<int> order = {0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11};
  std::shuffle(order.begin(), order.end(), std::mt19937(7));
  for (int i : order) {
    const int k = i % 3, t = i / 3;
    SyntheticSlice s = PhantomSlice(3, 4, k, 2.0 * k, t);
    s.temporal_position = t + 1;
    s.instance_number = 50 - i;  // deliberately not in time order
    ASSERT_TRUE(WriteDicomSlice(s, absl::StrCat(dir, "/f", order[i], ".dcm")).ok());
  }
  auto s = ReadDicomFolder(dir);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(s->dims(), (Dims{4, 3, 3, 4}));
  for (int t = 0; t < 4; ++t) ExpectPhantom(*s, t);
}

TEST(DicomSeries, FourDByInstanceNumberAndRepetitionTime) {
  // GE-style: no temporal tag, one AcquisitionTime for the run; time = instance order.
  const std::string dir = MakeTempDir("dicom");
  for (int t = 0; t < 3; ++t) {
    for (int k = 0; k < 2; ++k) {
      SyntheticSlice s = PhantomSlice(2, 2, k, 4.0 * k, t);
      s.instance_number = t * 2 + k + 1;
      s.acquisition_time = "101500";
      s.repetition_time_ms = 2000;
      ASSERT_TRUE(WriteDicomSlice(s, absl::StrCat(dir, "/x", (t * 7 + k * 3) % 6, "_", t, k, ".dcm")).ok());
    }
  }
  auto s = ReadDicomFolder(dir);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(s->dims().t, 3);
  for (int t = 0; t < 3; ++t) ExpectPhantom(*s, t);
  EXPECT_EQ(s->frame_times_s, (std::vector<double>{0.0, 2.0, 4.0}));
}

TEST(DicomSeries, PhilipsControlLabelPairsOrderWithinTemporalPosition) {
  const std::string dir = MakeTempDir("dicom");
  for (int tpi = 1; tpi <= 2; ++tpi) {
    for (int label = 0; label < 2; ++label) {
      const int t = 2 * (tpi - 1) + label;
      for (int k = 0; k < 2; ++k) {
        SyntheticSlice s = PhantomSlice(2, 2, k, 6.0 * k, t);
        s.temporal_position = tpi;
        s.philips_label = label ? "LABEL" : "CONTROL";
        s.instance_number = 1;  // Philips classic exports repeat instance numbers
        ASSERT_TRUE(WriteDicomSlice(s, absl::StrCat(dir, "/", 9 - t, "_", k, ".dcm")).ok());
      }
    }
  }
  auto s = ReadDicomFolder(dir);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(s->dims().t, 4);
  for (int t = 0; t < 4; ++t) ExpectPhantom(*s, t);
}

TEST(DicomSeries, MissingSliceIsRefusedNamingTheFiles) {
  const std::string dir = WriteStack(MakeTempDir("dicom"), 3, 3, 6, 2.0);
  std::filesystem::remove(dir + "/IM997.dcm");  // k = 3
  auto s = ReadDicomFolder(dir);
  ASSERT_FALSE(s.ok());
  EXPECT_TRUE(absl::IsInvalidArgument(s.status()));
  EXPECT_TRUE(absl::StrContains(s.status().message(), "missing slice")) << s.status();
  EXPECT_TRUE(absl::StrContains(s.status().message(), "IM998.dcm")) << s.status();
}

TEST(DicomSeries, MissingTimePointIsRefused) {
  const std::string dir = MakeTempDir("dicom");
  for (int t = 0; t < 3; ++t)
    for (int k = 0; k < 3; ++k) {
      if (t == 1 && k == 2) continue;
      SyntheticSlice s = PhantomSlice(2, 2, k, 1.0 * k, t);
      s.temporal_position = t + 1;
      ASSERT_TRUE(WriteDicomSlice(s, absl::StrCat(dir, "/", t, "_", k, ".dcm")).ok());
    }
  auto s = ReadDicomFolder(dir);
  ASSERT_FALSE(s.ok());
  EXPECT_TRUE(absl::StrContains(s.status().message(), "inconsistent time series")) << s.status();
}

TEST(DicomSeries, MixedImageSizesAreRefused) {
  const std::string dir = WriteStack(MakeTempDir("dicom"), 4, 4, 3, 1.0);
  ASSERT_TRUE(WriteDicomSlice(PhantomSlice(4, 5, 3, 8.0), dir + "/odd.dcm").ok());
  auto s = ReadDicomFolder(dir);
  ASSERT_FALSE(s.ok());
  EXPECT_TRUE(absl::StrContains(s.status().message(), "mixed image sizes")) << s.status();
}

TEST(DicomSeries, TwoSeriesNeedAChoice) {
  const std::string dir = WriteStack(MakeTempDir("dicom"), 3, 3, 3, 1.0);
  SyntheticSlice other = PhantomSlice(3, 3, 0, 0.0);
  other.series_uid = "1.2.826.0.1.3680043.10.1072.99";
  ASSERT_TRUE(WriteDicomSlice(other, dir + "/scout.dcm").ok());
  auto s = ReadDicomFolder(dir);
  ASSERT_FALSE(s.ok());
  EXPECT_TRUE(absl::StrContains(s.status().message(), "2 series")) << s.status();
  DicomReadOptions o;
  o.series_uid = SyntheticSlice().series_uid;
  auto chosen = ReadDicomFolder(dir, o);
  ASSERT_TRUE(chosen.ok()) << chosen.status();
  EXPECT_EQ(chosen->dims().z, 3);
  ExpectPhantom(*chosen);
}

// Slices of a field that is linear in patient coordinates: linear resampling reproduces it.
double LinearField(const std::array<double, 3>& p) { return 1000.0 + 3.0 * p[1] + 20.0 * p[2]; }

TEST(DicomSeries, IrregularGapsRefusedKeptOrResampled) {
  const std::string dir = MakeTempDir("dicom");
  const std::vector<double> zs = {0.0, 2.0, 4.0, 5.0, 8.0, 11.0};  // gaps 2 2 1 3 3
  for (size_t k = 0; k < zs.size(); ++k) {
    SyntheticSlice s = PhantomSlice(3, 3, k, zs[k]);
    for (int y = 0; y < 3; ++y)
      for (int x = 0; x < 3; ++x) s.pixels[y * 3 + x] = static_cast<int32_t>(LinearField({0, 0, zs[k]}));
    ASSERT_TRUE(WriteDicomSlice(s, absl::StrCat(dir, "/", k, ".dcm")).ok());
  }
  DicomReadOptions refuse;
  refuse.irregular = IrregularGeometry::kRefuse;
  auto r = ReadDicomFolder(dir, refuse);
  ASSERT_FALSE(r.ok());
  EXPECT_TRUE(absl::StrContains(r.status().message(), "not on a regular grid")) << r.status();

  DicomReadOptions keep;
  keep.irregular = IrregularGeometry::kAcquired;
  auto k = ReadDicomFolder(dir, keep);
  ASSERT_TRUE(k.ok()) << k.status();
  EXPECT_EQ(k->dims().z, 6);
  EXPECT_FALSE(k->acquisition.regular);
  EXPECT_NEAR(k->acquisition.min_gap_mm, 1.0, 1e-6);
  EXPECT_NEAR(k->acquisition.max_gap_mm, 3.0, 1e-6);

  auto res = ReadDicomFolder(dir);  // default: resample
  ASSERT_TRUE(res.ok()) << res.status();
  EXPECT_TRUE(res->acquisition.resampled);
  // Step = max(min gap, median/2) = 1 mm over 11 mm: 12 slices, each the field at its z.
  EXPECT_EQ(res->dims().z, 12);
  EXPECT_NEAR(res->spacing[2], 1.0, 1e-9);
  for (int z = 0; z < 12; ++z) {
    EXPECT_NEAR(res->StoredValue(1, 1, z, 0), LinearField({0, 0, 1.0 * z}), 0.5) << z;
  }
}

TEST(DicomSeries, GantryTiltIsResampledOntoAnUnshearedGrid) {
  // Slices tilted by 20 degrees about x, stacked along z (as a tilted gantry does).
  const std::string dir = MakeTempDir("dicom");
  const double tilt = 20.0 * M_PI / 180.0;
  const std::array<double, 6> iop = {1, 0, 0, 0, std::cos(tilt), -std::sin(tilt)};
  const int rows = 24, cols = 8, n = 10;
  const double dz = 2.0, ps = 1.0;
  for (int k = 0; k < n; ++k) {
    SyntheticSlice s = PhantomSlice(rows, cols, k, 0);
    s.orientation = iop;
    s.row_spacing = s.col_spacing = ps;
    s.position = {0, 0, dz * k};
    s.gantry_tilt = 20.0;
    for (int y = 0; y < rows; ++y)
      for (int x = 0; x < cols; ++x) {
        const std::array<double, 3> p = {x * ps, y * ps * iop[4], dz * k + y * ps * iop[5]};
        s.pixels[y * cols + x] = static_cast<int32_t>(std::lround(LinearField(p)));
      }
    ASSERT_TRUE(WriteDicomSlice(s, absl::StrCat(dir, "/", k, ".dcm")).ok());
  }
  DicomReadOptions keep;
  keep.irregular = IrregularGeometry::kAcquired;
  auto acquired = ReadDicomFolder(dir, keep);
  ASSERT_TRUE(acquired.ok()) << acquired.status();
  EXPECT_NEAR(acquired->acquisition.gantry_tilt_deg, 20.0, 0.01);
  EXPECT_FALSE(acquired->acquisition.regular);

  auto s = ReadDicomFolder(dir);
  ASSERT_TRUE(s.ok()) << s.status();
  ASSERT_TRUE(s->acquisition.resampled);
  EXPECT_GT(s->dims().y, rows);  // grown to hold the sheared stack
  // Every voxel inside the acquired slab equals the field at its own patient position.
  int checked = 0;
  for (int64_t z = 0; z < s->dims().z; ++z)
    for (int64_t y = 0; y < s->dims().y; ++y)
      for (int64_t x = 0; x < s->dims().x - 1; ++x) {
        std::array<double, 3> p;
        for (int c = 0; c < 3; ++c) {
          p[c] = s->origin[c] + x * s->spacing[0] * s->direction[c] + y * s->spacing[1] * s->direction[3 + c] +
                 z * s->spacing[2] * s->direction[6 + c];
        }
        // Inside the slab: the in-plane coordinate of p in slice 0 and slice n-1 is within the image.
        const double v0 = (p[1] * iop[4] + (p[2]) * iop[5]) / ps;
        const double vlast = (p[1] * iop[4] + (p[2] - dz * (n - 1)) * iop[5]) / ps;
        if (std::min(v0, vlast) < 1 || std::max(v0, vlast) > rows - 2) continue;
        ASSERT_NEAR(s->StoredValue(x, y, z, 0), LinearField(p), 1.01) << x << "," << y << "," << z;
        ++checked;
      }
  EXPECT_GT(checked, 200);
}

TEST(DicomSeries, TruncatedFileIsDataLossNamingIt) {
  const std::string dir = WriteStack(MakeTempDir("dicom"), 16, 16, 3, 1.0);
  const std::string victim = dir + "/IM999.dcm";
  std::filesystem::resize_file(victim, std::filesystem::file_size(victim) - 200);
  auto s = ReadDicomFolder(dir);
  ASSERT_FALSE(s.ok());
  EXPECT_TRUE(absl::IsDataLoss(s.status())) << s.status();
  EXPECT_TRUE(absl::StrContains(s.status().message(), "IM999.dcm")) << s.status();
}

TEST(DicomSeries, RandomBytesWithDicomNameIsAnError) {
  const std::string dir = WriteStack(MakeTempDir("dicom"), 4, 4, 3, 1.0);
  std::mt19937 rng(42);
  std::string junk(3000, '\0');
  for (char& c : junk) c = static_cast<char>(rng());
  std::ofstream(dir + "/junk.dcm", std::ios::binary) << junk;
  auto s = ReadDicomFolder(dir);
  ASSERT_FALSE(s.ok());
  EXPECT_TRUE(absl::StrContains(s.status().message(), "junk.dcm")) << s.status();
  auto one = LoadStudy(dir + "/junk.dcm");
  ASSERT_FALSE(one.ok());
  EXPECT_TRUE(absl::StrContains(one.status().message(), "junk.dcm")) << one.status();
}

TEST(DicomSeries, UnrelatedFilesInTheFolderAreSkipped) {
  const std::string dir = WriteStack(MakeTempDir("dicom"), 4, 4, 3, 1.0);
  std::ofstream(dir + "/README.txt") << "scanned on a Tuesday\n";
  std::ofstream(dir + "/DICOMDIR") << "not really";
  auto s = ReadDicomFolder(dir);
  ASSERT_TRUE(s.ok()) << s.status();
  ExpectPhantom(*s);
}

TEST(DicomSeries, LocalizerInTheSeriesIsLeftOut) {
  const std::string dir = WriteStack(MakeTempDir("dicom"), 4, 4, 3, 1.0);
  SyntheticSlice scout = PhantomSlice(8, 8, 0, 0.0);
  scout.orientation = {1, 0, 0, 0, 0, -1};  // coronal
  scout.image_type = "ORIGINAL\\PRIMARY\\LOCALIZER";
  ASSERT_TRUE(WriteDicomSlice(scout, dir + "/scout.dcm").ok());
  auto s = ReadDicomFolder(dir);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(s->dims(), (Dims{4, 4, 3, 1}));
  ExpectPhantom(*s);
}

TEST(DicomSeries, ObjectsWithoutPixelsAreSkipped) {
  const std::string dir = WriteStack(MakeTempDir("dicom"), 4, 4, 3, 1.0);
  ASSERT_TRUE(testing::WriteDicomWithoutPixels(dir + "/report.dcm").ok());
  auto s = ReadDicomFolder(dir);
  ASSERT_TRUE(s.ok()) << s.status();
  ExpectPhantom(*s);
}

TEST(DicomSeries, AnUnreadableImageIsNeverSilentlyLeftOut) {
  // A slice at the end of the stack with a corrupt PixelSpacing: dropping it would leave a
  // regular, plausible, wrong stack.
  const std::string dir = WriteStack(MakeTempDir("dicom"), 4, 4, 3, 1.0);
  SyntheticSlice bad = PhantomSlice(4, 4, 3, 8.0);
  bad.row_spacing = 0;
  ASSERT_TRUE(WriteDicomSlice(bad, dir + "/IM997.dcm").ok());
  auto s = ReadDicomFolder(dir);
  ASSERT_FALSE(s.ok());
  EXPECT_TRUE(absl::StrContains(s.status().message(), "IM997.dcm")) << s.status();
  EXPECT_TRUE(absl::StrContains(s.status().message(), "PixelSpacing")) << s.status();
}

TEST(DicomSeries, EmptyFolderIsAnError) {
  auto s = ReadDicomFolder(MakeTempDir("dicom"));
  ASSERT_FALSE(s.ok());
  EXPECT_TRUE(absl::StrContains(s.status().message(), "no DICOM images")) << s.status();
}

TEST(DicomSeries, EnhancedMultiFrameWithTimePoints) {
  const std::string dir = MakeTempDir("dicom");
  std::vector<SyntheticSlice> frames;
  for (int t = 0; t < 2; ++t)
    for (int k = 2; k >= 0; --k) {  // stored in descending z
      SyntheticSlice s = PhantomSlice(3, 2, k, 1.5 * k, t);
      s.temporal_position = t + 1;
      frames.push_back(s);
    }
  ASSERT_TRUE(testing::WriteEnhancedMultiFrame(frames, dir + "/enhanced.dcm").ok());
  auto s = LoadStudy(dir + "/enhanced.dcm");
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(s->dims(), (Dims{2, 3, 3, 2}));
  EXPECT_NEAR(s->spacing[2], 1.5, 1e-9);
  for (int t = 0; t < 2; ++t) ExpectPhantom(*s, t);
}

TEST(DicomSeries, MosaicIsSplitIntoTilesWithCorrectedPosition) {
  const std::string dir = MakeTempDir("dicom");
  std::vector<SyntheticSlice> tiles;
  for (int k = 0; k < 7; ++k) {  // 7 tiles on a 3x3 grid
    SyntheticSlice s = PhantomSlice(4, 5, k, 0);
    s.modality = "MR";
    s.position = {-30.0, 12.0, 40.0};
    s.row_spacing = 2.0;
    s.col_spacing = 2.0;
    tiles.push_back(s);
  }
  ASSERT_TRUE(testing::WriteMosaic(tiles, 3.0, dir + "/mosaic.dcm").ok());
  auto s = LoadStudy(dir + "/mosaic.dcm");
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(s->dims(), (Dims{5, 4, 7, 1}));
  ExpectPhantom(*s);
  EXPECT_NEAR(s->origin[0], -30.0, 1e-4);
  EXPECT_NEAR(s->origin[1], 12.0, 1e-4);
  EXPECT_NEAR(s->origin[2], 40.0, 1e-4);
  EXPECT_NEAR(s->spacing[2], 3.0, 1e-6);
}

TEST(DicomSeries, RescaleThatVariesPerSliceBecomesFloat) {
  const std::string dir = MakeTempDir("dicom");
  for (int k = 0; k < 3; ++k) {
    SyntheticSlice s = PhantomSlice(2, 2, k, k);
    s.slope = 0.5 * (k + 1);
    s.intercept = -10.0 * k;
    ASSERT_TRUE(WriteDicomSlice(s, absl::StrCat(dir, "/", k, ".dcm")).ok());
  }
  auto s = ReadDicomFolder(dir);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(s->type(), VoxelType::kF32);
  EXPECT_DOUBLE_EQ(s->rescale_slope, 1.0);
  for (int k = 0; k < 3; ++k) {
    EXPECT_FLOAT_EQ(s->StoredValue(1, 1, k, 0), PhantomValue(1, 1, k) * 0.5 * (k + 1) - 10.0 * k);
  }
}

TEST(DicomSeries, ColourImagesAreRefused) {
  const std::string dir = MakeTempDir("dicom");
  SyntheticSlice s = PhantomSlice(2, 2, 0, 0);
  s.samples_per_pixel = 3;
  s.bits_allocated = s.bits_stored = 8;
  s.pixels.assign(12, 7);
  ASSERT_TRUE(WriteDicomSlice(s, dir + "/rgb.dcm").ok());
  auto st = LoadStudy(dir + "/rgb.dcm");
  ASSERT_FALSE(st.ok());
  EXPECT_TRUE(absl::IsUnimplemented(st.status())) << st.status();
  EXPECT_TRUE(absl::StrContains(st.status().message(), "rgb.dcm"));
}

TEST(DicomSeries, SlicesWithoutPositionsStackByInstanceNumber) {
  const std::string dir = MakeTempDir("dicom");
  for (int k = 0; k < 3; ++k) {
    SyntheticSlice s = PhantomSlice(2, 2, k, 0);
    s.write_position = false;
    s.instance_number = k + 1;
    s.slice_thickness = 2.0;
    ASSERT_TRUE(WriteDicomSlice(s, absl::StrCat(dir, "/", 5 - k, ".dcm")).ok());
  }
  auto s = ReadDicomFolder(dir);
  ASSERT_TRUE(s.ok()) << s.status();
  ExpectPhantom(*s);
  EXPECT_NEAR(s->spacing[2], 2.0, 1e-9);
}

}  // namespace
}  // namespace voxcast
