// Every real scan in ../shared/data/MANIFEST.tsv loads with the dims, spacing and value range
// its README states (verified there with pydicom / numpy, independently of voxcast).
#include <cmath>
#include <filesystem>
#include <fstream>
#include <map>
#include <sstream>

#include <gtest/gtest.h>

#include "absl/strings/numbers.h"
#include "absl/strings/str_split.h"
#include "common/volume/nrrd.h"
#include "common/volume/volume_io.h"
#include "tests/testing/test_data.h"

namespace voxcast {
namespace {

struct ManifestRow {
  std::string name, relative_path, format;
  Dims dims;
  std::string spacing_text;
};

std::vector<ManifestRow> ReadManifest(const std::string& data) {
  std::ifstream f(data + "/MANIFEST.tsv");
  std::vector<ManifestRow> rows;
  std::string line;
  std::getline(f, line);  // column names
  while (std::getline(f, line)) {
    std::vector<std::string> c = absl::StrSplit(line, '\t');
    if (c.size() < 7) continue;
    ManifestRow r;
    r.name = c[0];
    r.relative_path = c[1];
    r.format = c[2];
    std::vector<std::string> d = absl::StrSplit(c[4], ' ', absl::SkipEmpty());
    if (d.size() == 4) {
      (void)absl::SimpleAtoi(d[0], &r.dims.x);
      (void)absl::SimpleAtoi(d[1], &r.dims.y);
      (void)absl::SimpleAtoi(d[2], &r.dims.z);
      (void)absl::SimpleAtoi(d[3], &r.dims.t);
    }
    r.spacing_text = c[6];
    rows.push_back(r);
  }
  return rows;
}

// Stored value ranges from each dataset's README.
struct Expected {
  double min, max;
  VoxelType type;
  int bits_stored;
  std::string modality;
};
const std::map<std::string, Expected>& ExpectedRanges() {
  static const auto* m = new std::map<std::string, Expected>{
      {"ct_chest_lidc0314", {0, 2766, VoxelType::kU16, 12, "CT"}},
      {"ct_head_gantry_tilt_ge", {-1500, 2121, VoxelType::kI16, 16, "CT"}},
      {"cta_aorta_stent", {0, 2000, VoxelType::kI16, 16, ""}},
      {"cta_aorta_stent_raw", {0, 2000, VoxelType::kI16, 16, ""}},
      {"mr_fmri4d_ge_epi", {0, 7546, VoxelType::kI16, 16, "MR"}},
      {"mr_epi4d_ge_brain", {0, 7309, VoxelType::kI16, 16, "MR"}},
      {"mr_asl4d_philips_3dpcasl", {0, 1896, VoxelType::kU16, 12, "MR"}},
      {"mr_asl4d_siemens_pcasl3d_mosaic", {0, 4095, VoxelType::kU16, 12, "MR"}},
  };
  return *m;
}

TEST(SharedData, EveryManifestDatasetLoadsAsDocumented) {
  VOXCAST_REQUIRE_SHARED_DATA(data);
  const auto rows = ReadManifest(data);
  ASSERT_GE(rows.size(), 8u);
  LoadOptions acquired;
  acquired.dicom.irregular = IrregularGeometry::kAcquired;  // as `voxcast info` reports
  for (const ManifestRow& r : rows) {
    SCOPED_TRACE(r.name);
    auto s = LoadStudy(data + "/" + r.relative_path, acquired);
    ASSERT_TRUE(s.ok()) << s.status();
    EXPECT_EQ(s->dims(), r.dims);
    // Spacing column: "sx sy sz", or "sx sy lo-hi (irregular...)", or "unknown (placeholder 1 1 1)".
    std::vector<std::string> sp = absl::StrSplit(r.spacing_text, ' ', absl::SkipEmpty());
    double sx, sy, sz;
    if (sp.size() >= 3 && absl::SimpleAtod(sp[0], &sx) && absl::SimpleAtod(sp[1], &sy)) {
      EXPECT_NEAR(s->spacing[0], sx, 1e-4);
      EXPECT_NEAR(s->spacing[1], sy, 1e-4);
      if (absl::SimpleAtod(sp[2], &sz)) {
        EXPECT_NEAR(s->spacing[2], sz, 1e-3 * sz + 1e-4);
        EXPECT_TRUE(s->acquisition.slices == 0 || s->acquisition.regular);
      } else {
        std::vector<std::string> range = absl::StrSplit(sp[2], '-');
        ASSERT_EQ(range.size(), 2u);
        double lo, hi;
        ASSERT_TRUE(absl::SimpleAtod(range[0], &lo) && absl::SimpleAtod(range[1], &hi));
        EXPECT_FALSE(s->acquisition.regular);
        EXPECT_NEAR(s->acquisition.min_gap_mm, lo, 0.01);
        EXPECT_NEAR(s->acquisition.max_gap_mm, hi, 0.01);
      }
    } else {
      EXPECT_EQ(s->spacing, (std::array<double, 3>{1, 1, 1}));  // the documented placeholder
    }
    auto it = ExpectedRanges().find(r.name);
    ASSERT_NE(it, ExpectedRanges().end()) << "no expected range recorded for " << r.name;
    EXPECT_EQ(s->StoredRange(), (std::pair<double, double>{it->second.min, it->second.max}));
    EXPECT_EQ(s->type(), it->second.type);
    EXPECT_EQ(s->bits_stored, it->second.bits_stored);
    EXPECT_EQ(s->modality, it->second.modality);
    EXPECT_EQ(static_cast<int64_t>(s->frame_times_s.size()), s->dims().t);
  }
}

TEST(SharedData, ChestCtIsHounsfieldCalibratedAndSortedBySpace) {
  VOXCAST_REQUIRE_SHARED_DATA(data);
  auto s = LoadStudy(data + "/ct_chest_lidc0314/dicom");
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_DOUBLE_EQ(s->rescale_slope, 1.0);
  EXPECT_DOUBLE_EQ(s->rescale_intercept, -1000.0);
  // README: z runs -617.8 ... -490.8 mm; sorted ascending along the normal (+z).
  EXPECT_NEAR(s->origin[2], -617.8, 1e-3);
  EXPECT_NEAR(s->origin[2] + 127 * s->spacing[2] * s->direction[8], -490.8, 1e-3);
  // Air outside the body at the corners, denser tissue in the centre of the mid slice.
  EXPECT_LT(s->StoredValue(5, 5, 64, 0) - 1000, -900);
  EXPECT_EQ(s->patient_id, "LIDC-IDRI-0314");
}

TEST(SharedData, GantryTiltHeadIsDetectedAndResampled) {
  VOXCAST_REQUIRE_SHARED_DATA(data);
  const std::string path = data + "/ct_head_gantry_tilt_ge/dicom";
  LoadOptions refuse;
  refuse.dicom.irregular = IrregularGeometry::kRefuse;
  auto r = LoadStudy(path, refuse);
  ASSERT_FALSE(r.ok());
  EXPECT_TRUE(absl::IsInvalidArgument(r.status()));

  LoadOptions keep;
  keep.dicom.irregular = IrregularGeometry::kAcquired;
  auto k = LoadStudy(path, keep);
  ASSERT_TRUE(k.ok()) << k.status();
  EXPECT_NEAR(k->acquisition.gantry_tilt_deg, 18.5, 0.05);  // the header's GantryDetectorTilt

  auto s = LoadStudy(path);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_TRUE(s->acquisition.resampled);
  // Step: the smallest gap (1.08 mm) is below half the median (4.0 mm), so 2.0 mm.
  EXPECT_NEAR(s->spacing[2], 2.0, 0.01);
  EXPECT_EQ(s->dims().z, static_cast<int64_t>(std::floor((110.423 + 33.665) / s->spacing[2] + 1e-6)) + 1);
  EXPECT_GT(s->dims().y, 512);  // the 18.5 degree shear needs extra rows
  // Resampling interpolates, so values stay within the acquired range.
  const auto [lo, hi] = s->StoredRange();
  EXPECT_GE(lo, -1500);
  EXPECT_LE(hi, 2121);
}

TEST(SharedData, NumpyArchiveEqualsItsRawConversion) {
  VOXCAST_REQUIRE_SHARED_DATA(data);
  auto npz = LoadStudy(data + "/cta_aorta_stent/stent.npz");
  auto raw = LoadStudy(data + "/cta_aorta_stent/stent.nhdr");
  ASSERT_TRUE(npz.ok()) << npz.status();
  ASSERT_TRUE(raw.ok()) << raw.status();
  ASSERT_EQ(npz->dims(), raw->dims());
  auto a = npz->FrameBytesView(0);
  auto b = raw->FrameBytesView(0);
  ASSERT_EQ(a.size(), b.size());
  EXPECT_EQ(std::memcmp(a.data(), b.data(), a.size()), 0);
}

TEST(SharedData, MosaicTilesFollowTheSliceNormal) {
  VOXCAST_REQUIRE_SHARED_DATA(data);
  auto s = LoadStudy(data + "/mr_asl4d_siemens_pcasl3d_mosaic/dicom");
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(s->dims(), (Dims{96, 96, 40, 18}));
  // The first tile's corrected position lies inside the head, not at the mosaic corner
  // (-842, -870 mm) the file states.
  EXPECT_GT(s->origin[0], -200);
  EXPECT_GT(s->origin[1], -200);
  // Frames are one acquisition (TR 3.48 s, 4 segments) apart and increase.
  for (int64_t t = 1; t < s->dims().t; ++t) EXPECT_GT(s->frame_times_s[t], s->frame_times_s[t - 1]);
  // Unused mosaic tiles (41..49) are not volume slices: the last slice is not all zero.
  double top = 0;
  for (int64_t y = 0; y < 96; ++y)
    for (int64_t x = 0; x < 96; ++x) top = std::max(top, s->StoredValue(x, y, 39, 0));
  EXPECT_GT(top, 0);
}

TEST(SharedData, ChestCtNrrdRoundTripIsExact) {
  VOXCAST_REQUIRE_SHARED_DATA(data);
  auto s = LoadStudy(data + "/ct_chest_lidc0314/dicom");
  ASSERT_TRUE(s.ok()) << s.status();
  const std::string out = testing::MakeTempDir("chest") + "/chest.nrrd";
  ASSERT_TRUE(WriteNrrd(*s, out).ok());
  auto back = LoadStudy(out);
  ASSERT_TRUE(back.ok()) << back.status();
  EXPECT_EQ(back->dims(), s->dims());
  EXPECT_EQ(back->type(), s->type());
  EXPECT_EQ(back->bits_stored, 12);
  EXPECT_DOUBLE_EQ(back->rescale_intercept, -1000.0);
  EXPECT_EQ(back->modality, "CT");
  for (int k = 0; k < 3; ++k) {
    EXPECT_DOUBLE_EQ(back->origin[k], s->origin[k]);
    EXPECT_DOUBLE_EQ(back->spacing[k], s->spacing[k]);
  }
  EXPECT_EQ(std::memcmp(back->FrameBytesView(0).data(), s->FrameBytesView(0).data(), s->FrameBytes()), 0);
}

TEST(SharedData, FourDSeriesKeepTheirTimeOrder) {
  VOXCAST_REQUIRE_SHARED_DATA(data);
  // GE fMRI phantom: TemporalPositionIdentifier 1..16; times from the repetition time.
  auto fmri = LoadStudy(data + "/mr_fmri4d_ge_epi/dicom");
  ASSERT_TRUE(fmri.ok()) << fmri.status();
  for (int64_t t = 1; t < fmri->dims().t; ++t) EXPECT_GT(fmri->frame_times_s[t], fmri->frame_times_s[t - 1]);
  // Philips ASL: 8 dynamics x {control, label}; a pair shares its dynamic's time.
  auto asl = LoadStudy(data + "/mr_asl4d_philips_3dpcasl/dicom");
  ASSERT_TRUE(asl.ok()) << asl.status();
  ASSERT_EQ(asl->dims().t, 16);
  for (int64_t t = 0; t < 16; t += 2) {
    EXPECT_DOUBLE_EQ(asl->frame_times_s[t], asl->frame_times_s[t + 1]);
    if (t > 0) EXPECT_GT(asl->frame_times_s[t], asl->frame_times_s[t - 1]);
  }
  EXPECT_NEAR(asl->rescale_slope, 1.25787545787545, 1e-12);
}

}  // namespace
}  // namespace voxcast
