#include "server/bench/codec_peers.h"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <iostream>
#include <limits>
#include <random>
#include <string>

#include "common/volume/study.h"
#include "common/volume/volume_io.h"

namespace voxcast::bench {
namespace {

// Smooth Gaussian blobs plus noise, seeded: 70x45x19 (odd sizes, so zfp has partial
// blocks and the brick is clipped), 2 frames with the blobs moved a little.
Study Phantom(VoxelType type, double base, double amplitude, double noise, double lo, double hi, int bits) {
  Study s = Study::Create({70, 45, 19, 2}, type).value();
  s.bits_stored = bits;
  std::mt19937 rng(1234);
  std::normal_distribution<double> gauss(0.0, noise);
  struct Blob {
    double x, y, z, r, a;
  };
  const Blob blobs[] = {{20, 15, 8, 9, 1.0}, {50, 30, 10, 12, -0.6}, {35, 22, 4, 6, 0.8}};
  for (int64_t t = 0; t < s.dims().t; ++t) {
    for (int64_t z = 0; z < s.dims().z; ++z)
      for (int64_t y = 0; y < s.dims().y; ++y)
        for (int64_t x = 0; x < s.dims().x; ++x) {
          double v = base;
          for (const Blob& b : blobs) {
            const double dx = x - b.x - 1.5 * t, dy = y - b.y, dz = z - b.z;
            v += amplitude * b.a * std::exp(-(dx * dx + dy * dy + dz * dz) / (2 * b.r * b.r));
          }
          v = std::clamp(std::round(v + gauss(rng)), lo, hi);
          const int64_t i = s.Index(x, y, z);
          switch (type) {
            case VoxelType::kU8: s.Frame<uint8_t>(t)[i] = static_cast<uint8_t>(v); break;
            case VoxelType::kI16: s.Frame<int16_t>(t)[i] = static_cast<int16_t>(v); break;
            case VoxelType::kU16: s.Frame<uint16_t>(t)[i] = static_cast<uint16_t>(v); break;
            case VoxelType::kF32: s.Frame<float>(t)[i] = static_cast<float>(v); break;
          }
        }
  }
  return s;
}

// 12-bit data in a uint16 container.
Study U16Phantom() { return Phantom(VoxelType::kU16, 1200, 2400, 25, 0, 4095, 12); }
// CT-like, with air at about -1000.
Study I16Phantom() { return Phantom(VoxelType::kI16, -900, 2500, 25, -1024, 3071, 12); }
Study U8Phantom() { return Phantom(VoxelType::kU8, 60, 150, 4, 0, 255, 8); }

struct Errors {
  double max_abs = 0, psnr = 0;
};

Errors Compare(const Study& a, const Study& b) {
  EXPECT_EQ(a.dims(), b.dims());
  EXPECT_EQ(a.type(), b.type());
  EXPECT_EQ(a.bits_stored, b.bits_stored);
  Errors e;
  double sse = 0;
  int64_t n = 0;
  for (int64_t t = 0; t < a.dims().t; ++t) {
    const auto fa = FrameAsDouble(a, t), fb = FrameAsDouble(b, t);
    for (size_t i = 0; i < fa.size(); ++i) {
      const double d = fa[i] - fb[i];
      e.max_abs = std::max(e.max_abs, std::abs(d));
      sse += d * d;
      ++n;
    }
  }
  const auto [lo, hi] = a.StoredRange();
  const double mse = sse / n;
  e.psnr = mse == 0 ? std::numeric_limits<double>::infinity() : 10 * std::log10((hi - lo) * (hi - lo) / mse);
  return e;
}

void ExpectTimings(const PeerResult& r) {
  EXPECT_GT(r.encode_s, 0) << r.codec;
  EXPECT_GT(r.decode_s, 0) << r.codec;
  EXPECT_GT(r.block_decode_us, 0) << r.codec;
  if (r.codec == "zfp") {
    EXPECT_GT(r.cube_decode_us, 0);
  } else {
    EXPECT_EQ(r.cube_decode_us, 0) << r.codec;
  }
}

class LosslessTest : public ::testing::TestWithParam<int> {
 protected:
  Study Input() const {
    switch (GetParam()) {
      case 0: return U16Phantom();
      case 1: return I16Phantom();
      default: return U8Phantom();
    }
  }
};

TEST_P(LosslessTest, OpenJpegReproducesExactly) {
  const Study s = Input();
  const auto r = RunOpenJpeg(s, 1.0);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->codec, "openjpeg");
  EXPECT_EQ(r->params["mode"], "lossless");
  EXPECT_EQ(Compare(s, r->decoded).max_abs, 0);
  EXPECT_EQ(r->params["brick_vs_full_max_abs_diff"], 0);
  EXPECT_LT(r->bytes_out, s.TotalBytes());
  ExpectTimings(*r);
}

TEST_P(LosslessTest, CharlsNearZeroReproducesExactly) {
  const Study s = Input();
  const auto r = RunCharls(s, 0);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(Compare(s, r->decoded).max_abs, 0);
  EXPECT_EQ(r->params["brick_vs_full_max_abs_diff"], 0);
  EXPECT_LT(r->bytes_out, s.TotalBytes());
  ExpectTimings(*r);
}

TEST_P(LosslessTest, ZstdReproducesExactly) {
  const Study s = Input();
  const auto r = RunZstd(s, 3);
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(Compare(s, r->decoded).max_abs, 0);
  EXPECT_EQ(r->params["brick_vs_full_max_abs_diff"], 0);
  EXPECT_LT(r->bytes_out, s.TotalBytes());
  ExpectTimings(*r);
}

INSTANTIATE_TEST_SUITE_P(Types, LosslessTest, ::testing::Values(0, 1, 2),
                         [](const auto& info) { return std::string(info.param == 0 ? "U16" : info.param == 1 ? "I16" : "U8"); });

TEST(CodecPeersTest, CharlsNearLosslessStaysWithinNear) {
  for (const Study& s : {U16Phantom(), I16Phantom()}) {
    const auto r = RunCharls(s, 3);
    ASSERT_TRUE(r.ok()) << r.status();
    EXPECT_LE(Compare(s, r->decoded).max_abs, 3);
    EXPECT_EQ(r->params["brick_vs_full_max_abs_diff"], 0);
    const auto lossless = RunCharls(s, 0);
    ASSERT_TRUE(lossless.ok());
    EXPECT_LT(r->bytes_out, lossless->bytes_out);
  }
}

TEST(CodecPeersTest, OpenJpegLossyHitsTheTargetRatio) {
  for (const Study& s : {U16Phantom(), I16Phantom()}) {
    const auto r = RunOpenJpeg(s, 16);
    ASSERT_TRUE(r.ok()) << r.status();
    // Both phantoms span 12 bits: [0, 4095] unsigned, [-1024, ~1600] signed.
    EXPECT_EQ(r->params["prec"], 12);
    EXPECT_EQ(r->params["sgnd"], s.type() == VoxelType::kI16);
    const double cr = static_cast<double>(s.TotalBytes()) / r->bytes_out;
    EXPECT_GT(cr, 16 * 0.75);
    EXPECT_LT(cr, 16 * 1.25);
    const Errors e = Compare(s, r->decoded);
    EXPECT_GT(e.psnr, 30);
    std::cout << VoxelTypeName(s.type()) << " openjpeg cr 16: got " << cr << ", PSNR " << e.psnr << " dB\n";
    // The area decode of the brick matches the whole-slice decode (to rounding).
    EXPECT_LE(r->params["brick_vs_full_max_abs_diff"].get<int64_t>(), 1);
    ExpectTimings(*r);
  }
}

TEST(CodecPeersTest, ZfpFixedRateCostsRateBitsPerValue) {
  for (const Study& s : {U16Phantom(), I16Phantom()}) {
    const auto r = RunZfpFixedRate(s, 8);
    ASSERT_TRUE(r.ok()) << r.status();
    // Fixed rate: every 4^3 block (partial ones padded) costs exactly 8 * 64 bits, plus
    // each frame's header and word padding, plus the 5 bytes of side data.
    const Dims& d = s.dims();
    const uint64_t blocks = ((d.x + 3) / 4) * ((d.y + 3) / 4) * ((d.z + 3) / 4);
    const uint64_t payload = d.t * blocks * 64 * 8 / 8;
    EXPECT_GE(r->bytes_out, payload);
    EXPECT_LE(r->bytes_out, payload + d.t * 32 + 5);
    const double voxel_bytes = d.t * d.VoxelsPerFrame() * 8 / 8.0;
    EXPECT_NEAR(r->bytes_out / voxel_bytes, 1.0, 0.2);  // 70x45x19 pads to 72x48x20
    const Errors e = Compare(s, r->decoded);
    const auto [lo, hi] = s.StoredRange();
    EXPECT_LT(e.max_abs, 0.05 * (hi - lo));
    EXPECT_GT(e.psnr, 40);
    std::cout << VoxelTypeName(s.type()) << " zfp rate 8: " << r->bytes_out << " B, max error " << e.max_abs
              << ", PSNR " << e.psnr << " dB\n";
    EXPECT_EQ(r->params["brick_vs_full_max_abs_diff"], 0);
    ExpectTimings(*r);
  }
}

TEST(CodecPeersTest, ZfpErrorShrinksWithRate) {
  const Study s = U16Phantom();
  const auto low = RunZfpFixedRate(s, 2), high = RunZfpFixedRate(s, 12);
  ASSERT_TRUE(low.ok() && high.ok());
  EXPECT_LT(low->bytes_out, high->bytes_out);
  EXPECT_LT(Compare(s, low->decoded).psnr, Compare(s, high->decoded).psnr);
}

TEST(CodecPeersTest, RejectsFloatAndBadParameters) {
  const Study f = Study::Create({8, 8, 8, 1}, VoxelType::kF32).value();
  EXPECT_EQ(RunOpenJpeg(f, 1).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(RunZfpFixedRate(f, 4).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(RunCharls(f, 0).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(RunZstd(f, 3).status().code(), absl::StatusCode::kInvalidArgument);
  const Study s = U8Phantom();
  EXPECT_EQ(RunZfpFixedRate(s, 0).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(RunCharls(s, -1).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(RunZstd(s, 1000).status().code(), absl::StatusCode::kInvalidArgument);
}

// Numbers on the chest CT for the codec benchmark's notes; not a timed test. Run with
//   VOXCAST_PEERS_STUDY=/path/to/dicom codec_peers_test --gtest_also_run_disabled_tests
//     --gtest_filter='*DISABLED_ChestCt*'
TEST(CodecPeersTest, DISABLED_ChestCtNumbers) {
  const char* env = std::getenv("VOXCAST_PEERS_STUDY");
  const std::string path = env ? env : VOXCAST_SOURCE_DIR "/../shared/data/ct_chest_lidc0314/dicom";
  auto s = LoadStudy(path);
  ASSERT_TRUE(s.ok()) << s.status();
  const Dims& d = s->dims();
  std::cout << "study " << d.x << "x" << d.y << "x" << d.z << "x" << d.t << " " << VoxelTypeName(s->type())
            << " bits_stored " << s->bits_stored << " raw " << s->TotalBytes() << " B\n";
  auto report = [&](const absl::StatusOr<PeerResult>& r) {
    ASSERT_TRUE(r.ok()) << r.status();
    const Errors e = Compare(*s, r->decoded);
    std::cout << r->codec << " " << r->params.dump() << " bytes " << r->bytes_out << " cr "
              << static_cast<double>(s->TotalBytes()) / r->bytes_out << " psnr " << e.psnr << " max_abs "
              << e.max_abs << " enc_s " << r->encode_s << " dec_s " << r->decode_s << " brick_us "
              << r->block_decode_us << " cube_us " << r->cube_decode_us << "\n";
  };
  report(RunZstd(*s, 3));
  report(RunCharls(*s, 0));
  report(RunCharls(*s, 3));
  report(RunOpenJpeg(*s, 1));
  for (double cr : {16.0, 24.0, 32.0}) report(RunOpenJpeg(*s, cr));
  for (double rate : {0.5, 0.75, 1.0, 2.0, 4.0}) report(RunZfpFixedRate(*s, rate));
}

}  // namespace
}  // namespace voxcast::bench
