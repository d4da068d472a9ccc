#include "common/volume/metaimage.h"

#include <zlib.h>

#include <algorithm>
#include <array>
#include <cstdint>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <random>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "tests/testing/test_data.h"

namespace voxcast {
namespace {

using testing::SampleBytes;
using testing::WriteBytes;
using testing::FrameValues;

namespace fs = std::filesystem;

// zlib format, as ITK writes CompressedData.
std::string Compress(const std::string& in) {
  uLongf size = compressBound(in.size());
  std::string out(size, '\0');
  EXPECT_EQ(compress2(reinterpret_cast<Bytef*>(out.data()), &size,
                      reinterpret_cast<const Bytef*>(in.data()), in.size(), 6),
            Z_OK);
  out.resize(size);
  return out;
}

TEST(MetaImageRead, MhdWithRawShortNegativeAndGeometry) {
  const std::string dir = testing::MakeTempDir("mha_short");
  const std::vector<int16_t> v = {-32768, -1024, -1, 0, 1, 32767, -5, 7, 100, -200, 300, -400};
  WriteBytes(dir + "/vol.raw", SampleBytes(v));
  WriteBytes(dir + "/vol.mhd",
             "ObjectType = Image\nNDims = 3\nBinaryData = True\nBinaryDataByteOrderMSB = False\n"
             "CompressedData = False\nTransformMatrix = 0 1 0 -1 0 0 0 0 1\n"
             "Offset = -10 20.5 30\nCenterOfRotation = 0 0 0\nAnatomicalOrientation = RAI\n"
             "ElementSpacing = 0.5 0.75 2.5\nDimSize = 3 2 2\nElementType = MET_SHORT\n"
             "ElementDataFile = vol.raw\n");
  auto s = ReadMetaImage(dir + "/vol.mhd");
  ASSERT_TRUE(s.ok()) << s.status();
  ASSERT_EQ(s->dims(), (Dims{3, 2, 2, 1}));
  ASSERT_EQ(s->type(), VoxelType::kI16);
  EXPECT_EQ(FrameValues<int16_t>(*s), v);
  EXPECT_EQ(s->StoredValue(2, 1, 1, 0), -400);
  EXPECT_EQ(s->spacing, (std::array<double, 3>{0.5, 0.75, 2.5}));
  EXPECT_EQ(s->origin, (std::array<double, 3>{-10, 20.5, 30}));
  // Row i of TransformMatrix is the direction of axis i.
  EXPECT_EQ(s->direction, (std::array<double, 9>{0, 1, 0, -1, 0, 0, 0, 0, 1}));
  EXPECT_EQ(s->source_format, "metaimage");
}

TEST(MetaImageRead, MhaLocalUshortFullRange) {
  const std::string path = testing::MakeTempDir("mha_ushort") + "/vol.mha";
  const std::vector<uint16_t> v = {0, 65535, 1, 40000, 256, 65534};
  WriteBytes(path, "ObjectType = Image\nNDims = 3\nDimSize = 2 3 1\nElementType = MET_USHORT\n"
                   "ElementSpacing = 1 1 1\nElementDataFile = LOCAL\n" + SampleBytes(v));
  auto s = ReadMetaImage(path);
  ASSERT_TRUE(s.ok()) << s.status();
  ASSERT_EQ(s->type(), VoxelType::kU16);
  EXPECT_EQ(FrameValues<uint16_t>(*s), v);
  EXPECT_EQ(s->StoredRange(), (std::pair<double, double>{0, 65535}));
}

TEST(MetaImageRead, FloatBigEndian) {
  const std::string path = testing::MakeTempDir("mha_msb") + "/f.mha";
  const std::vector<float> v = {-1.5f, 3.25e10f, 0.1f, -0.0f};
  WriteBytes(path, "NDims = 3\nDimSize = 2 2 1\nElementType = MET_FLOAT\n"
                   "BinaryDataByteOrderMSB = True\nElementDataFile = LOCAL\n" + SampleBytes(v, true));
  auto s = ReadMetaImage(path);
  ASSERT_TRUE(s.ok()) << s.status();
  ASSERT_EQ(s->type(), VoxelType::kF32);
  auto f = s->Frame<float>(0);
  ASSERT_EQ(f.size(), v.size());
  EXPECT_EQ(std::memcmp(f.data(), v.data(), v.size() * sizeof(float)), 0);
}

TEST(MetaImageRead, ShortBigEndianViaElementByteOrderMSB) {
  const std::string path = testing::MakeTempDir("mha_msb2") + "/s.mha";
  const std::vector<int16_t> v = {-2, 258, -32768, 32767};
  WriteBytes(path, "NDims = 3\nDimSize = 4 1 1\nElementType = MET_SHORT\n"
                   "ElementByteOrderMSB = True\nElementDataFile = LOCAL\n" + SampleBytes(v, true));
  auto s = ReadMetaImage(path);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(FrameValues<int16_t>(*s), v);
}

TEST(MetaImageRead, CompressedLocalAndDetached) {
  const std::string dir = testing::MakeTempDir("mha_zlib");
  std::vector<int16_t> v(5 * 7 * 3);
  std::mt19937 rng(3);
  for (auto& x : v) x = static_cast<int16_t>(static_cast<int32_t>(rng() % 4001) - 2000);
  const std::string z = Compress(SampleBytes(v));
  WriteBytes(dir + "/c.mha", absl::StrCat("NDims = 3\nDimSize = 5 7 3\nElementType = MET_SHORT\n"
                                          "CompressedData = True\nCompressedDataSize = ", z.size(),
                                          "\nElementDataFile = LOCAL\n", z));
  auto a = ReadMetaImage(dir + "/c.mha");
  ASSERT_TRUE(a.ok()) << a.status();
  EXPECT_EQ(FrameValues<int16_t>(*a), v);

  WriteBytes(dir + "/c.zraw", z);
  WriteBytes(dir + "/c.mhd", "NDims = 3\nDimSize = 5 7 3\nElementType = MET_SHORT\n"
                             "CompressedData = True\nElementDataFile = c.zraw\n");
  auto b = ReadMetaImage(dir + "/c.mhd");
  ASSERT_TRUE(b.ok()) << b.status();
  EXPECT_EQ(FrameValues<int16_t>(*b), v);
}

TEST(MetaImageRead, FourDimensional) {
  const std::string path = testing::MakeTempDir("mha_4d") + "/v.mha";
  std::vector<uint8_t> v(2 * 2 * 1 * 3);
  for (size_t i = 0; i < v.size(); ++i) v[i] = static_cast<uint8_t>(10 * i);
  WriteBytes(path, "NDims = 4\nDimSize = 2 2 1 3\nElementType = MET_UCHAR\n"
                   "ElementSpacing = 0.5 0.5 3 1.5\nOffset = 1 2 3 0\n"
                   "TransformMatrix = 1 0 0 0 0 1 0 0 0 0 1 0 0 0 0 1\n"
                   "ElementDataFile = LOCAL\n" + SampleBytes(v));
  auto s = ReadMetaImage(path);
  ASSERT_TRUE(s.ok()) << s.status();
  ASSERT_EQ(s->dims(), (Dims{2, 2, 1, 3}));
  EXPECT_EQ(s->StoredValue(1, 1, 0, 2), 110);
  EXPECT_EQ(s->StoredValue(0, 0, 0, 1), 40);
  EXPECT_EQ(s->spacing, (std::array<double, 3>{0.5, 0.5, 3}));
  EXPECT_EQ(s->origin, (std::array<double, 3>{1, 2, 3}));
}

TEST(MetaImageRead, TwoDimensional) {
  const std::string path = testing::MakeTempDir("mha_2d") + "/v.mha";
  WriteBytes(path, "NDims = 2\nDimSize = 3 2\nElementType = MET_UCHAR\nElementSpacing = 0.25 0.5\n"
                   "ElementDataFile = LOCAL\n" + std::string("\x01\x02\x03\x04\x05\x06", 6));
  auto s = ReadMetaImage(path);
  ASSERT_TRUE(s.ok()) << s.status();
  ASSERT_EQ(s->dims(), (Dims{3, 2, 1, 1}));
  EXPECT_EQ(s->spacing, (std::array<double, 3>{0.25, 0.5, 1}));
  EXPECT_EQ(s->StoredValue(2, 1, 0, 0), 6);
}

TEST(MetaImageRead, IntNarrowsToI16) {
  const std::string path = testing::MakeTempDir("mha_int") + "/v.mha";
  const std::vector<int32_t> v = {-3000, 3000, 0, 1};
  WriteBytes(path, "NDims = 3\nDimSize = 2 2 1\nElementType = MET_INT\nElementDataFile = LOCAL\n" +
                       SampleBytes(v));
  auto s = ReadMetaImage(path);
  ASSERT_TRUE(s.ok()) << s.status();
  ASSERT_EQ(s->type(), VoxelType::kI16);
  auto f = FrameValues<int16_t>(*s);
  EXPECT_EQ(std::vector<int32_t>(f.begin(), f.end()), v);
}

TEST(MetaImageRead, HeaderSizeMinusOneReadsTheLastBytes) {
  const std::string dir = testing::MakeTempDir("mha_hs");
  const std::vector<uint16_t> v = {9, 8, 7};
  WriteBytes(dir + "/d.raw", "leading junk" + SampleBytes(v));
  WriteBytes(dir + "/d.mhd", "NDims = 3\nDimSize = 3 1 1\nElementType = MET_USHORT\nHeaderSize = -1\n"
                             "ElementDataFile = d.raw\n");
  auto s = ReadMetaImage(dir + "/d.mhd");
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(FrameValues<uint16_t>(*s), v);
}

// --- Bad input -------------------------------------------------------------------------

TEST(MetaImageBadInput, TruncatedRawIsDataLoss) {
  const std::string dir = testing::MakeTempDir("mha_trunc");
  WriteBytes(dir + "/t.raw", std::string(23, '\0'));  // 24 needed
  WriteBytes(dir + "/t.mhd", "NDims = 3\nDimSize = 3 2 2\nElementType = MET_SHORT\nElementDataFile = t.raw\n");
  auto s = ReadMetaImage(dir + "/t.mhd");
  EXPECT_TRUE(absl::IsDataLoss(s.status())) << s.status();
  EXPECT_MENTIONS(s.status(), dir + "/t.raw");
}

TEST(MetaImageBadInput, TruncatedMhaIsDataLoss) {
  const std::string path = testing::MakeTempDir("mha_trunc2") + "/t.mha";
  WriteBytes(path, "NDims = 3\nDimSize = 4 4 4\nElementType = MET_FLOAT\nElementDataFile = LOCAL\n" +
                       std::string(4 * 64 - 1, '\0'));
  auto s = ReadMetaImage(path);
  EXPECT_TRUE(absl::IsDataLoss(s.status())) << s.status();
  EXPECT_MENTIONS(s.status(), path);
}

TEST(MetaImageBadInput, TruncatedOrCorruptCompressedIsDataLoss) {
  const std::string dir = testing::MakeTempDir("mha_truncz");
  std::vector<uint16_t> v(1000);
  for (size_t i = 0; i < v.size(); ++i) v[i] = static_cast<uint16_t>(i * 37);
  const std::string z = Compress(SampleBytes(v));
  const std::string hdr = "NDims = 3\nDimSize = 10 10 10\nElementType = MET_USHORT\n"
                          "CompressedData = True\nElementDataFile = LOCAL\n";
  WriteBytes(dir + "/short.mha", hdr + z.substr(0, z.size() / 2));
  auto a = ReadMetaImage(dir + "/short.mha");
  EXPECT_TRUE(absl::IsDataLoss(a.status())) << a.status();
  EXPECT_MENTIONS(a.status(), dir + "/short.mha");

  std::string bad = z;
  bad[bad.size() - 2] ^= 0x11;  // the Adler-32 check
  WriteBytes(dir + "/adler.mha", hdr + bad);
  auto b = ReadMetaImage(dir + "/adler.mha");
  EXPECT_TRUE(absl::IsDataLoss(b.status())) << b.status();
  EXPECT_MENTIONS(b.status(), dir + "/adler.mha");

  WriteBytes(dir + "/notz.mha", hdr + std::string(100, 'x'));
  auto c = ReadMetaImage(dir + "/notz.mha");
  EXPECT_TRUE(absl::IsDataLoss(c.status())) << c.status();
  EXPECT_MENTIONS(c.status(), dir + "/notz.mha");
}

TEST(MetaImageBadInput, MissingFieldsAreInvalidArgument) {
  const std::string dir = testing::MakeTempDir("mha_missing");
  struct Case { const char* name; const char* header; };
  for (const Case& c : {
           Case{"NDims", "DimSize = 2 2 1\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n"},
           Case{"DimSize", "NDims = 3\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n"},
           Case{"ElementType", "NDims = 3\nDimSize = 2 2 1\nElementDataFile = LOCAL\n"},
           Case{"ElementDataFile", "NDims = 3\nDimSize = 2 2 1\nElementType = MET_UCHAR\n"},
       }) {
    const std::string path = absl::StrCat(dir, "/no_", c.name, ".mha");
    WriteBytes(path, std::string(c.header) + "abcd");
    auto s = ReadMetaImage(path);
    EXPECT_TRUE(absl::IsInvalidArgument(s.status())) << c.name << ": " << s.status();
    EXPECT_MENTIONS(s.status(), path);
  }
}

TEST(MetaImageBadInput, MalformedFieldsNameThePath) {
  const std::string dir = testing::MakeTempDir("mha_malformed");
  const std::vector<std::string> headers = {
      "NDims = 3\nDimSize = 2 2\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n",
      "NDims = 3\nDimSize = 2 x 1\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n",
      "NDims = 3\nDimSize = 2 0 1\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n",
      "NDims = 7\nDimSize = 2 2 1\nElementType = MET_UCHAR\nElementDataFile = LOCAL\n",
      "NDims = 3\nDimSize = 2 2 1\nElementType = MET_COMPLEX\nElementDataFile = LOCAL\n",
      "NDims = 3\nDimSize = 2 2 1\nElementType = MET_UCHAR\nElementSpacing = 1 abc 1\n"
      "ElementDataFile = LOCAL\n",
      "NDims = 3\nDimSize = 2 2 1\nElementType = MET_UCHAR\nOffset = 1 2 nan\n"
      "ElementDataFile = LOCAL\n",
      "NDims = 3\nDimSize = 2 2 1\nElementType = MET_UCHAR\nTransformMatrix = 1 0 0 1 0 0 0 0 1\n"
      "ElementDataFile = LOCAL\n",
      "NDims = 3\nDimSize = 2 2 1\nElementType = MET_UCHAR\nHeaderSize = -7\n"
      "ElementDataFile = LOCAL\n",
  };
  for (size_t i = 0; i < headers.size(); ++i) {
    const std::string path = absl::StrCat(dir, "/m", i, ".mha");
    WriteBytes(path, headers[i] + "abcd");
    auto s = ReadMetaImage(path);
    EXPECT_FALSE(s.ok()) << headers[i];
    EXPECT_MENTIONS(s.status(), path);
  }
}

TEST(MetaImageBadInput, MissingDataFileIsNotFound) {
  const std::string dir = testing::MakeTempDir("mha_nodata");
  WriteBytes(dir + "/d.mhd", "NDims = 3\nDimSize = 2 2 1\nElementType = MET_UCHAR\nElementDataFile = gone.raw\n");
  auto s = ReadMetaImage(dir + "/d.mhd");
  EXPECT_TRUE(absl::IsNotFound(s.status())) << s.status();
  EXPECT_MENTIONS(s.status(), dir + "/gone.raw");
  auto m = ReadMetaImage(dir + "/absent.mhd");
  EXPECT_TRUE(absl::IsNotFound(m.status())) << m.status();
  EXPECT_MENTIONS(m.status(), dir + "/absent.mhd");
}

TEST(MetaImageBadInput, EmptyOrDirectoryDataFileIsAnError) {
  const std::string dir = testing::MakeTempDir("mha_dirdata");
  fs::create_directory(dir + "/sub");
  for (const char* compressed : {"False", "True"}) {
    const std::string path = absl::StrCat(dir, "/", compressed, ".mhd");
    WriteBytes(path, absl::StrCat("NDims = 3\nDimSize = 2 2 2\nElementType = MET_UCHAR\nCompressedData = ",
                                  compressed, "\nElementDataFile = sub\n"));
    auto s = ReadMetaImage(path);
    EXPECT_FALSE(s.ok()) << compressed;
    EXPECT_MENTIONS(s.status(), dir + "/sub");
  }
  WriteBytes(dir + "/empty.mhd", "NDims = 3\nDimSize = 2 2 2\nElementType = MET_UCHAR\nElementDataFile =\n");
  auto e = ReadMetaImage(dir + "/empty.mhd");
  EXPECT_TRUE(absl::IsInvalidArgument(e.status())) << e.status();
  EXPECT_MENTIONS(e.status(), dir + "/empty.mhd");
}

TEST(MetaImageBadInput, AbsurdSizesFailWithoutAllocating) {
  const std::string dir = testing::MakeTempDir("mha_absurd");
  const std::vector<std::string> files = {
      "NDims = 3\nDimSize = 100000 100000 100000\nElementType = MET_UCHAR\nElementDataFile = LOCAL\nabcd",
      "NDims = 3\nDimSize = 100000 100000 100000\nElementType = MET_UCHAR\nCompressedData = True\n"
      "ElementDataFile = LOCAL\n" + Compress("abcd"),
      "NDims = 4\nDimSize = 2147483648 2147483648 2147483648 2147483648\nElementType = MET_FLOAT\n"
      "CompressedData = True\nElementDataFile = LOCAL\n" + Compress(std::string(64, '\0')),
      "NDims = 4\nDimSize = 2147483648 2147483648 2147483648 2147483648\nElementType = MET_FLOAT\n"
      "ElementDataFile = LOCAL\n" + std::string(64, '\0'),
  };
  for (size_t i = 0; i < files.size(); ++i) {
    const std::string path = absl::StrCat(dir, "/a", i, ".mha");
    WriteBytes(path, files[i]);
    auto s = ReadMetaImage(path);
    EXPECT_FALSE(s.ok()) << i;
    EXPECT_MENTIONS(s.status(), path);
  }
}

TEST(MetaImageBadInput, RandomBytesAreAnErrorNotACrash) {
  const std::string dir = testing::MakeTempDir("mha_random");
  std::mt19937 rng(777);
  for (int i = 0; i < 200; ++i) {
    std::string bytes(rng() % 2048, '\0');
    for (char& c : bytes) c = static_cast<char>(rng());
    const std::string path = absl::StrCat(dir, "/r", i, ".mha");
    WriteBytes(path, bytes);
    auto s = ReadMetaImage(path);
    EXPECT_FALSE(s.ok()) << path;
    EXPECT_MENTIONS(s.status(), path);
  }
}

TEST(MetaImageBadInput, MutatedHeadersDoNotCrash) {
  const std::string dir = testing::MakeTempDir("mha_mutate");
  std::vector<int16_t> v(4 * 3 * 2);
  for (size_t i = 0; i < v.size(); ++i) v[i] = static_cast<int16_t>(i * 1000 - 9000);
  for (bool compressed : {false, true}) {
    const std::string header = absl::StrCat(
        "NDims = 3\nDimSize = 4 3 2\nElementType = MET_SHORT\nElementSpacing = 0.5 0.5 1\n"
        "Offset = 1 2 3\nTransformMatrix = 1 0 0 0 1 0 0 0 1\nCompressedData = ",
        compressed ? "True" : "False", "\nElementDataFile = LOCAL\n");
    const std::string data = compressed ? Compress(SampleBytes(v)) : SampleBytes(v);
    std::mt19937 rng(compressed ? 5 : 6);
    const std::string alphabet = "0123456789-+.e =\nabcxLOCAL_";
    for (int i = 0; i < 300; ++i) {
      std::string h = header;
      for (int k = 0, n = 1 + rng() % 4; k < n; ++k) h[rng() % h.size()] = alphabet[rng() % alphabet.size()];
      const std::string path = absl::StrCat(dir, "/m", compressed, "_", i, ".mha");
      WriteBytes(path, h + data);
      auto s = ReadMetaImage(path);
      if (!s.ok()) {
        EXPECT_MENTIONS(s.status(), dir);
      } else {
        EXPECT_GT(s->dims().VoxelsPerFrame() * s->dims().t, 0);
      }
    }
  }
}

}  // namespace
}  // namespace voxcast
