// NumPy .npy and .npz reading against arrays whose bytes the test lays out itself.
#include "common/volume/numpy.h"

#include <zip.h>

#include <algorithm>
#include <cstring>

#include <gtest/gtest.h>

#include "absl/strings/str_cat.h"
#include "tests/testing/test_data.h"

namespace voxcast {
namespace {

using testing::SampleBytes;
using testing::FrameValues;
using testing::MakeTempDir;
using testing::WriteBytes;

// A version-1 .npy file: magic, header dict padded to 64 bytes, then `data`.
std::string Npy(const std::string& descr, const std::string& shape, const std::string& data, bool fortran = false) {
  std::string header = absl::StrCat("{'descr': '", descr, "', 'fortran_order': ", fortran ? "True" : "False",
                                    ", 'shape': ", shape, ", }");
  while ((10 + header.size() + 1) % 64) header += ' ';
  header += '\n';
  std::string out = "\x93NUMPY\x01";
  out += '\0';
  out += static_cast<char>(header.size() & 0xff);
  out += static_cast<char>(header.size() >> 8);
  return out + header + data;
}

// An .npz with the given entries, stored or deflated.
void WriteNpz(const std::string& path, const std::vector<std::pair<std::string, std::string>>& entries, bool deflate) {
  int err = 0;
  zip_t* z = zip_open(path.c_str(), ZIP_CREATE | ZIP_TRUNCATE, &err);
  ASSERT_NE(z, nullptr);
  std::vector<std::string> keep;  // libzip reads the buffers at zip_close
  keep.reserve(entries.size());
  for (const auto& [name, bytes] : entries) {
    keep.push_back(bytes);
    zip_source_t* src = zip_source_buffer(z, keep.back().data(), keep.back().size(), 0);
    const zip_int64_t idx = zip_file_add(z, name.c_str(), src, ZIP_FL_OVERWRITE);
    ASSERT_GE(idx, 0);
    zip_set_file_compression(z, idx, deflate ? ZIP_CM_DEFLATE : ZIP_CM_STORE, 0);
  }
  ASSERT_EQ(zip_close(z), 0);
}

TEST(NumpyRead, COrderInt16IsXFastest) {
  const std::string path = MakeTempDir("npy") + "/a.npy";
  std::vector<int16_t> v(2 * 3 * 4);
  for (size_t i = 0; i < v.size(); ++i) v[i] = static_cast<int16_t>(static_cast<int>(i) * 1000 - 12000);
  WriteBytes(path, Npy("<i2", "(2, 3, 4)", SampleBytes(v)));  // z=2, y=3, x=4
  auto s = ReadNumpy(path);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(s->dims(), (Dims{4, 3, 2, 1}));
  EXPECT_EQ(s->type(), VoxelType::kI16);
  EXPECT_EQ(FrameValues<int16_t>(*s), v);
  EXPECT_EQ(s->StoredValue(3, 2, 1, 0), v.back());
}

TEST(NumpyRead, FortranOrderAndFourD) {
  const std::string path = MakeTempDir("npy") + "/f.npy";
  std::vector<uint16_t> v(2 * 2 * 1 * 3);
  for (size_t i = 0; i < v.size(); ++i) v[i] = static_cast<uint16_t>(65535 - i);
  WriteBytes(path, Npy("<u2", "(2, 2, 1, 3)", SampleBytes(v), /*fortran=*/true));  // x, y, z, t
  auto s = ReadNumpy(path);
  ASSERT_TRUE(s.ok()) << s.status();
  EXPECT_EQ(s->dims(), (Dims{2, 2, 1, 3}));
  EXPECT_EQ(s->StoredValue(1, 1, 0, 2), 65535 - 11);
}

TEST(NumpyRead, BigEndianAndConvertedTypes) {
  const std::string dir = MakeTempDir("npy");
  WriteBytes(dir + "/be.npy", Npy(">i2", "(1, 2, 2)", SampleBytes(std::vector<int16_t>{-2, 300, -32768, 32767}, true)));
  auto be = ReadNumpy(dir + "/be.npy");
  ASSERT_TRUE(be.ok()) << be.status();
  EXPECT_EQ(FrameValues<int16_t>(*be), (std::vector<int16_t>{-2, 300, -32768, 32767}));

  WriteBytes(dir + "/i8.npy", Npy("<i8", "(2, 2)", SampleBytes(std::vector<int64_t>{0, 40000, 65535, 7})));
  auto i8 = ReadNumpy(dir + "/i8.npy");
  ASSERT_TRUE(i8.ok()) << i8.status();
  EXPECT_EQ(i8->dims(), (Dims{2, 2, 1, 1}));
  EXPECT_EQ(i8->type(), VoxelType::kU16);  // the narrowest type holding 0..65535 exactly
  EXPECT_EQ(i8->StoredValue(1, 0, 0, 0), 40000);

  WriteBytes(dir + "/f8.npy", Npy("<f8", "(1, 1, 2)", SampleBytes(std::vector<double>{0.5, -1e3})));
  auto f8 = ReadNumpy(dir + "/f8.npy");
  ASSERT_TRUE(f8.ok()) << f8.status();
  EXPECT_EQ(f8->type(), VoxelType::kF32);
  EXPECT_FLOAT_EQ(f8->StoredValue(1, 0, 0, 0), -1000.0f);

  WriteBytes(dir + "/big.npy", Npy("<i4", "(2,)", SampleBytes(std::vector<int32_t>{0, 1 << 30})));
  auto big = ReadNumpy(dir + "/big.npy");
  EXPECT_FALSE(big.ok());  // 1-D is not an image; and 2^30 is not exact in f32 either
  EXPECT_MENTIONS(big.status(), dir + "/big.npy");
}

TEST(NumpyRead, NpzStoredAndDeflatedPickArr0) {
  const std::string dir = MakeTempDir("npz");
  std::vector<uint8_t> v = {1, 2, 3, 4, 5, 6};
  const std::string arr = Npy("|u1", "(1, 2, 3)", SampleBytes(v));
  const std::string other = Npy("|u1", "(1, 1, 1)", std::string(1, '\x09'));
  for (bool deflate : {false, true}) {
    const std::string path = absl::StrCat(dir, "/a", deflate, ".npz");
    WriteNpz(path, {{"other.npy", other}, {"arr_0.npy", arr}}, deflate);
    auto s = ReadNumpy(path);
    ASSERT_TRUE(s.ok()) << s.status();
    EXPECT_EQ(s->dims(), (Dims{3, 2, 1, 1}));
    EXPECT_EQ(FrameValues<uint8_t>(*s), v);
  }
}

TEST(NumpyBadInput, TruncatedCorruptAndNotNumpy) {
  const std::string dir = MakeTempDir("npy_bad");
  std::vector<int16_t> v(24, 7);
  const std::string good = Npy("<i2", "(2, 3, 4)", SampleBytes(v));
  WriteBytes(dir + "/cut.npy", good.substr(0, good.size() - 3));
  auto cut = ReadNumpy(dir + "/cut.npy");
  EXPECT_TRUE(absl::IsDataLoss(cut.status())) << cut.status();
  EXPECT_MENTIONS(cut.status(), dir + "/cut.npy");

  WriteBytes(dir + "/shape.npy", Npy("<i2", "(2, -3, 4)", SampleBytes(v)));
  EXPECT_TRUE(absl::IsInvalidArgument(ReadNumpy(dir + "/shape.npy").status()));
  WriteBytes(dir + "/obj.npy", Npy("|O", "(2, 3, 4)", SampleBytes(v)));
  EXPECT_FALSE(ReadNumpy(dir + "/obj.npy").ok());
  WriteBytes(dir + "/text.npy", "just text, not an array");
  auto text = ReadNumpy(dir + "/text.npy");
  EXPECT_TRUE(absl::IsInvalidArgument(text.status())) << text.status();

  // A deflated entry whose compressed bytes are damaged fails its CRC or inflate.
  const std::string npz = dir + "/bad.npz";
  WriteNpz(npz, {{"arr_0.npy", Npy("<i2", "(8, 8, 8)", SampleBytes(std::vector<int16_t>(512, 3)))}}, true);
  std::string bytes = testing::ReadBytes(npz);
  bytes[bytes.size() / 3] ^= 0x55;
  WriteBytes(npz, bytes);
  auto z = ReadNumpy(npz);
  EXPECT_FALSE(z.ok());
  EXPECT_MENTIONS(z.status(), npz);
  WriteBytes(dir + "/empty.npz", "PK not a zip");
  EXPECT_TRUE(absl::IsDataLoss(ReadNumpy(dir + "/empty.npz").status()));
}

}  // namespace
}  // namespace voxcast
