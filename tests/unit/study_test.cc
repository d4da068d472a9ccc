#include "common/volume/study.h"

#include <cmath>
#include <cstdint>
#include <limits>

#include <gtest/gtest.h>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"

namespace voxcast {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();

TEST(StudyCreate, AllocatesZeroedFramesWithDefaults) {
  auto s = Study::Create({5, 7, 3, 2}, VoxelType::kI16);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(s->dims(), (Dims{5, 7, 3, 2}));
  EXPECT_EQ(s->type(), VoxelType::kI16);
  EXPECT_EQ(s->FrameBytes(), 5u * 7 * 3 * 2);
  EXPECT_EQ(s->TotalBytes(), 5u * 7 * 3 * 2 * 2);
  EXPECT_EQ(s->bits_stored, 16);
  EXPECT_EQ(s->frame_times_s.size(), 2u);
  for (int64_t t = 0; t < 2; ++t) {
    ASSERT_EQ(s->FrameBytesView(t).size(), s->FrameBytes());
    for (std::byte b : s->FrameBytesView(t)) ASSERT_EQ(b, std::byte{0});
  }
  EXPECT_EQ(s->Index(4, 6, 2), 4 + 5 * (6 + 7 * 2));
}

TEST(StudyCreate, BitsStoredFollowsVoxelSize) {
  EXPECT_EQ(Study::Create({1, 1, 1, 1}, VoxelType::kU8)->bits_stored, 8);
  EXPECT_EQ(Study::Create({1, 1, 1, 1}, VoxelType::kU16)->bits_stored, 16);
  EXPECT_EQ(Study::Create({1, 1, 1, 1}, VoxelType::kF32)->bits_stored, 32);
}

TEST(StudyCreate, NonPositiveDimsAreInvalidArgument) {
  for (Dims d : {Dims{0, 1, 1, 1}, Dims{1, 0, 1, 1}, Dims{1, 1, 0, 1}, Dims{1, 1, 1, 0},
                 Dims{-1, 1, 1, 1}, Dims{4, 4, -4, 1}, Dims{}}) {
    auto s = Study::Create(d, VoxelType::kU8);
    EXPECT_TRUE(absl::IsInvalidArgument(s.status()))
        << d.x << "x" << d.y << "x" << d.z << "x" << d.t << ": " << s.status();
  }
}

TEST(StudyCreate, TooLargeIsResourceExhaustedWithoutAllocating) {
  // 2^60 bytes: allocating would throw std::bad_alloc (or be killed), so reaching the
  // assertions at all shows the size was refused before any allocation.
  const int64_t big = int64_t{1} << 20;
  auto s = Study::Create({big, big, big, 1}, VoxelType::kU8);
  EXPECT_TRUE(absl::IsResourceExhausted(s.status())) << s.status();
  // Products that overflow int64 must not wrap into something small.
  const int64_t huge = std::numeric_limits<int64_t>::max();
  auto s2 = Study::Create({huge, huge, 2, 2}, VoxelType::kF32);
  EXPECT_TRUE(absl::IsResourceExhausted(s2.status())) << s2.status();
  auto s3 = Study::Create({int64_t{1} << 32, int64_t{1} << 32, 1, 1}, VoxelType::kU16);
  EXPECT_TRUE(absl::IsResourceExhausted(s3.status())) << s3.status();
}

TEST(StudyVoxelType, NamesRoundTrip) {
  for (VoxelType t : {VoxelType::kU8, VoxelType::kI16, VoxelType::kU16, VoxelType::kF32}) {
    auto parsed = ParseVoxelType(VoxelTypeName(t));
    ASSERT_TRUE(parsed.ok());
    EXPECT_EQ(*parsed, t);
  }
  EXPECT_EQ(VoxelSize(VoxelType::kU8), 1u);
  EXPECT_EQ(VoxelSize(VoxelType::kI16), 2u);
  EXPECT_EQ(VoxelSize(VoxelType::kU16), 2u);
  EXPECT_EQ(VoxelSize(VoxelType::kF32), 4u);
  EXPECT_TRUE(absl::IsInvalidArgument(ParseVoxelType("i32").status()));
}

TEST(StudyRange, U8) {
  auto s = *Study::Create({3, 1, 1, 1}, VoxelType::kU8);
  auto f = s.Frame<uint8_t>(0);
  f[0] = 3;
  f[1] = 200;
  f[2] = 17;
  EXPECT_EQ(s.StoredRange(), (std::pair<double, double>{3, 200}));
  EXPECT_EQ(s.StoredValue(1, 0, 0, 0), 200.0);
}

TEST(StudyRange, I16NegativeValues) {
  auto s = *Study::Create({2, 2, 1, 1}, VoxelType::kI16);
  auto f = s.Frame<int16_t>(0);
  f[0] = -5;
  f[1] = -3;
  f[2] = -300;
  f[3] = -7;
  // All negative: the maximum must be -3, not 0.
  EXPECT_EQ(s.StoredRange(), (std::pair<double, double>{-300, -3}));
  f[1] = 32767;
  f[2] = -32768;
  EXPECT_EQ(s.StoredRange(), (std::pair<double, double>{-32768, 32767}));
  EXPECT_EQ(s.StoredValue(0, 1, 0, 0), -32768.0);
}

TEST(StudyRange, U16FullRange) {
  auto s = *Study::Create({256, 256, 1, 1}, VoxelType::kU16);
  auto f = s.Frame<uint16_t>(0);
  for (size_t i = 0; i < f.size(); ++i) f[i] = static_cast<uint16_t>(i);
  EXPECT_EQ(s.StoredRange(), (std::pair<double, double>{0, 65535}));
  EXPECT_EQ(s.StoredValue(255, 255, 0, 0), 65535.0);
}

TEST(StudyRange, U16AllHigh) {
  auto s = *Study::Create({2, 1, 1, 1}, VoxelType::kU16);
  s.Frame<uint16_t>(0)[0] = 65535;
  s.Frame<uint16_t>(0)[1] = 65534;
  EXPECT_EQ(s.StoredRange(), (std::pair<double, double>{65534, 65535}));
}

TEST(StudyRange, F32SkipsNaN) {
  auto s = *Study::Create({5, 1, 1, 1}, VoxelType::kF32);
  auto f = s.Frame<float>(0);
  f[0] = std::numeric_limits<float>::quiet_NaN();
  f[1] = -2.5f;
  f[2] = 7.25f;
  f[3] = std::numeric_limits<float>::quiet_NaN();
  f[4] = 1.0f;
  EXPECT_EQ(s.StoredRange(), (std::pair<double, double>{-2.5, 7.25}));
}

TEST(StudyRange, F32AllNaNIsZeroZero) {
  auto s = *Study::Create({3, 1, 1, 1}, VoxelType::kF32);
  for (float& v : s.Frame<float>(0)) v = std::numeric_limits<float>::quiet_NaN();
  EXPECT_EQ(s.StoredRange(), (std::pair<double, double>{0, 0}));
}

TEST(StudyRange, PerFrameAndOverAllFrames) {
  auto s = *Study::Create({2, 1, 1, 3}, VoxelType::kI16);
  const int16_t v[3][2] = {{10, 20}, {-40, 5}, {7, 99}};
  for (int t = 0; t < 3; ++t)
    for (int i = 0; i < 2; ++i) s.Frame<int16_t>(t)[i] = v[t][i];
  EXPECT_EQ(s.StoredRange(0), (std::pair<double, double>{10, 20}));
  EXPECT_EQ(s.StoredRange(1), (std::pair<double, double>{-40, 5}));
  EXPECT_EQ(s.StoredRange(2), (std::pair<double, double>{7, 99}));
  EXPECT_EQ(s.StoredRange(), (std::pair<double, double>{-40, 99}));
  EXPECT_EQ(s.StoredValue(0, 0, 0, 1), -40.0);
}

TEST(StudyFrameAsDouble, ConvertsInIndexOrder) {
  auto s = *Study::Create({2, 2, 1, 2}, VoxelType::kI16);
  auto f = s.Frame<int16_t>(1);
  f[0] = -1;
  f[1] = 2;
  f[2] = -32768;
  f[3] = 32767;
  EXPECT_EQ(FrameAsDouble(s, 1), (std::vector<double>{-1, 2, -32768, 32767}));
  EXPECT_EQ(FrameAsDouble(s, 0), (std::vector<double>{0, 0, 0, 0}));
}

TEST(StudyGridAxes, AxisAlignedSetsSpacingAndDirection) {
  auto s = *Study::Create({1, 1, 1, 1}, VoxelType::kU8);
  ASSERT_TRUE(SetGridAxes(s, {{{0.5, 0, 0}, {0, -0.75, 0}, {0, 0, 2.5}}}, "test").ok());
  EXPECT_EQ(s.spacing, (std::array<double, 3>{0.5, 0.75, 2.5}));
  EXPECT_EQ(s.direction, (std::array<double, 9>{1, 0, 0, 0, -1, 0, 0, 0, 1}));
}

TEST(StudyGridAxes, NonOrthogonalIsAccepted) {
  auto s = *Study::Create({1, 1, 1, 1}, VoxelType::kU8);
  // A sheared grid (gantry tilt): +y leans towards +x.
  ASSERT_TRUE(SetGridAxes(s, {{{2, 0, 0}, {1, 1, 0}, {0, 0, 3}}}, "test").ok());
  EXPECT_DOUBLE_EQ(s.spacing[0], 2);
  EXPECT_DOUBLE_EQ(s.spacing[1], std::sqrt(2.0));
  EXPECT_DOUBLE_EQ(s.spacing[2], 3);
  EXPECT_DOUBLE_EQ(s.direction[3], 1 / std::sqrt(2.0));
  EXPECT_DOUBLE_EQ(s.direction[4], 1 / std::sqrt(2.0));
  EXPECT_DOUBLE_EQ(s.direction[5], 0);
  EXPECT_DOUBLE_EQ(s.direction[8], 1);
}

TEST(StudyGridAxes, ZeroThirdAxisBecomesUnitNormal) {
  auto s = *Study::Create({1, 1, 1, 1}, VoxelType::kU8);
  ASSERT_TRUE(SetGridAxes(s, {{{2, 0, 0}, {0, 3, 0}, {0, 0, 0}}}, "test").ok());
  EXPECT_EQ(s.spacing, (std::array<double, 3>{2, 3, 1}));
  EXPECT_EQ(s.direction, (std::array<double, 9>{1, 0, 0, 0, 1, 0, 0, 0, 1}));
  // x cross y: swapping the first two flips the normal.
  ASSERT_TRUE(SetGridAxes(s, {{{0, 3, 0}, {2, 0, 0}, {0, 0, 0}}}, "test").ok());
  EXPECT_EQ(s.spacing, (std::array<double, 3>{3, 2, 1}));
  EXPECT_DOUBLE_EQ(s.direction[6], 0);
  EXPECT_DOUBLE_EQ(s.direction[7], 0);
  EXPECT_DOUBLE_EQ(s.direction[8], -1);
  // An oblique pair: the normal is the normalised cross product.
  ASSERT_TRUE(SetGridAxes(s, {{{1, 1, 0}, {0, 0, 1}, {0, 0, 0}}}, "test").ok());
  EXPECT_DOUBLE_EQ(s.spacing[2], 1);
  EXPECT_NEAR(s.direction[6], 1 / std::sqrt(2.0), 1e-15);
  EXPECT_NEAR(s.direction[7], -1 / std::sqrt(2.0), 1e-15);
  EXPECT_NEAR(s.direction[8], 0, 1e-15);
}

TEST(StudyGridAxes, ZeroFirstOrSecondAxisIsInvalid) {
  auto s = *Study::Create({1, 1, 1, 1}, VoxelType::kU8);
  absl::Status st = SetGridAxes(s, {{{0, 0, 0}, {0, 1, 0}, {0, 0, 1}}}, "zero-x");
  EXPECT_TRUE(absl::IsInvalidArgument(st)) << st;
  EXPECT_TRUE(absl::StrContains(st.message(), "zero-x")) << st;
  st = SetGridAxes(s, {{{1, 0, 0}, {0, 0, 0}, {0, 0, 1}}}, "zero-y");
  EXPECT_TRUE(absl::IsInvalidArgument(st)) << st;
  st = SetGridAxes(s, {{{0, 0, 0}, {0, 0, 0}, {0, 0, 0}}}, "all-zero");
  EXPECT_TRUE(absl::IsInvalidArgument(st)) << st;
}

TEST(StudyGridAxes, ParallelAxesAreInvalid) {
  auto s = *Study::Create({1, 1, 1, 1}, VoxelType::kU8);
  absl::Status st = SetGridAxes(s, {{{1, 0, 0}, {2, 0, 0}, {0, 0, 1}}}, "parallel-xy");
  EXPECT_TRUE(absl::IsInvalidArgument(st)) << st;
  EXPECT_TRUE(absl::StrContains(st.message(), "parallel-xy")) << st;
  st = SetGridAxes(s, {{{1, 0, 0}, {0, 1, 0}, {0, -3, 0}}}, "parallel-yz");
  EXPECT_TRUE(absl::IsInvalidArgument(st)) << st;
  // With no third axis the normal of two parallel axes does not exist.
  st = SetGridAxes(s, {{{1, 1, 0}, {-2, -2, 0}, {0, 0, 0}}}, "parallel-no-z");
  EXPECT_TRUE(absl::IsInvalidArgument(st)) << st;
  // Coplanar but pairwise distinct.
  st = SetGridAxes(s, {{{1, 0, 0}, {0, 1, 0}, {1, 1, 0}}}, "coplanar");
  EXPECT_TRUE(absl::IsInvalidArgument(st)) << st;
}

TEST(StudyGridAxes, NonFiniteIsInvalid) {
  auto s = *Study::Create({1, 1, 1, 1}, VoxelType::kU8);
  absl::Status st = SetGridAxes(s, {{{kNaN, 0, 0}, {0, 1, 0}, {0, 0, 1}}}, "nan-axis");
  EXPECT_TRUE(absl::IsInvalidArgument(st)) << st;
  EXPECT_TRUE(absl::StrContains(st.message(), "nan-axis")) << st;
  st = SetGridAxes(s, {{{1, 0, 0}, {0, 1, 0}, {0, 0, kNaN}}}, "nan-z");
  EXPECT_TRUE(absl::IsInvalidArgument(st)) << st;
  const double inf = std::numeric_limits<double>::infinity();
  st = SetGridAxes(s, {{{1, 0, 0}, {0, inf, 0}, {0, 0, 1}}}, "inf");
  EXPECT_TRUE(absl::IsInvalidArgument(st)) << st;
}

// Identity text comes from files: whatever the bytes, it leaves as bounded, valid UTF-8
// without control characters, and text that is all of that already is kept as it is.
TEST(StudyIdentity, CleanIdentityTextMakesValidBoundedUtf8) {
  EXPECT_EQ(CleanIdentityText("Doe^Jane"), "Doe^Jane");
  EXPECT_EQ(CleanIdentityText("  CHEST \0\0"), "CHEST");
  EXPECT_EQ(CleanIdentityText("M\xc3\xbcller^J\xc3\xb6rg"), "M\xc3\xbcller^J\xc3\xb6rg") << "UTF-8 stays";
  EXPECT_EQ(CleanIdentityText("M\xfcller"), "M\xc3\xbcller") << "an ISO 8859-1 byte becomes its character";
  EXPECT_EQ(CleanIdentityText("a\nb\tc\x7f" "d"), "a b c d");
  EXPECT_EQ(CleanIdentityText(std::string("x\0y", 3)), "x y");
  // A surrogate is not UTF-8: its bytes read as 8859-1, the C1 control as a space (then trimmed).
  EXPECT_EQ(CleanIdentityText("\xed\xa0\x80"), "\xc3\xad\xc2\xa0");
  const std::string long_text(2000, 'a');
  EXPECT_EQ(CleanIdentityText(long_text).size(), kMaxIdentityBytes);
  // Cut at a character boundary: 1023 ASCII bytes, then a two-byte character that does not fit.
  const std::string cut = CleanIdentityText(std::string(kMaxIdentityBytes - 1, 'a') + "\xc3\xbc");
  EXPECT_EQ(cut, std::string(kMaxIdentityBytes - 1, 'a'));
}

TEST(StudyIdentity, DatesAreDicomDaOrNothing) {
  EXPECT_TRUE(IsDicomDate("20000101"));
  EXPECT_TRUE(IsDicomDate("20240229"));
  EXPECT_FALSE(IsDicomDate("20230229"));
  EXPECT_FALSE(IsDicomDate("19000229")) << "not a leap year";
  EXPECT_TRUE(IsDicomDate("20000229"));
  for (const char* bad : {"", "2024011", "202401011", "20241301", "20240100", "20240431", "2024-01-01", "00000101",
                          "2024010a"}) {
    EXPECT_FALSE(IsDicomDate(bad)) << bad;
  }
  EXPECT_EQ(NormalizeDicomDate("20210804"), "20210804");
  EXPECT_EQ(NormalizeDicomDate("2021.08.04"), "20210804") << "the ACR-NEMA form";
  EXPECT_EQ(NormalizeDicomDate("2021-08-04"), "");
  EXPECT_EQ(NormalizeDicomDate("20211304"), "");
}

TEST(StudyIdentity, FieldsAreNamedCopiedAndCleanedAlike) {
  Study a;
  const auto fields = IdentityFields(a);
  ASSERT_EQ(fields.size(), kIdentityFieldNames.size());
  for (size_t i = 0; i < fields.size(); ++i) *fields[i] = absl::StrCat(" ", kIdentityFieldNames[i], "\n");
  a.study_date = "2001.02.03";
  Study b;
  CopyIdentity(a, b);
  EXPECT_EQ(b.accession_number, " accession_number\n");
  CleanIdentity(b);
  EXPECT_EQ(b.patient_name, "patient_name");
  EXPECT_EQ(b.body_part_examined, "body_part_examined");
  EXPECT_EQ(b.study_date, "20010203");
}

}  // namespace
}  // namespace voxcast
