// ESW file format and random-access decoder (docs/formats/esw.md) against known answers:
// exact round trips where the codebooks can represent the data, bounded error elsewhere,
// regions, bricks and cubes equal to the whole frame, motion-compensated 4-D series, and
// corruption that must come back as DataLoss naming the frame and brick.
#include <cmath>
#include <random>
#include <string>

#include <gtest/gtest.h>

#include "common/codec/container/crc32c.h"
#include "common/codec/esw/cube.h"
#include "common/codec/esw/decoder.h"
#include "common/codec/esw/encoder.h"
#include "common/metrics/metrics.h"
#include "common/volume/volume_io.h"
#include "tests/testing/phantoms.h"
#include "tests/testing/test_data.h"

namespace voxcast::esw {
namespace {

using container::Crc32c;

// Smooth blobs plus seeded noise, `frames` frames moving by `step` voxels per frame.
template <typename T>
Study Phantom(Dims d, VoxelType type, int bits, double lo, double hi, uint32_t seed,
              std::array<int, 3> step = {0, 0, 0}, double noise = 8) {
  return testing::BlobPhantom<T>(d, type, bits, lo, hi, seed, step, noise);
}

Study Chestlike(Dims d, uint32_t seed = 1, std::array<int, 3> step = {0, 0, 0}) {
  return Phantom<uint16_t>(d, VoxelType::kU16, 12, 0, 4095, seed, step);
}

std::unique_ptr<EswReader> Encode(const Study& s, const EswOptions& o, std::string* bytes_out = nullptr,
                                  EswEncodeStats* stats = nullptr) {
  std::string bytes;
  auto st = EncodeEsw(s, o, bytes);
  EXPECT_TRUE(st.ok()) << st.status();
  if (stats && st.ok()) *stats = *st;
  if (bytes_out) *bytes_out = bytes;
  auto r = EswReader::Open(MemorySource(bytes, "test.esw"));
  EXPECT_TRUE(r.ok()) << r.status();
  return r.ok() ? std::move(*r) : nullptr;
}

VolumeError FrameError(const Study& a, const Study& decoded_frame, int64_t t) {
  Study one = Study::Create({a.dims().x, a.dims().y, a.dims().z, 1}, a.type()).value();
  one.bits_stored = a.bits_stored;
  const auto src = a.FrameBytesView(t);
  std::copy(src.begin(), src.end(), one.FrameBytesMutable(0).begin());
  return CompareFrames(one, decoded_frame, 0).value();
}

TEST(Crc32c, KnownValues) {
  EXPECT_EQ(Crc32c("123456789", 9), 0xE3069283u);
  EXPECT_EQ(Crc32c("", 0), 0u);
  const std::string a(1000, 'x');
  EXPECT_EQ(Crc32c(a.data() + 500, 500, Crc32c(a.data(), 500)), Crc32c(a.data(), a.size()));
}

TEST(EswFormat, RoundTripOfANonBlockMultipleVolumeWithRandomAccess) {
  const Study s = Chestlike({45, 38, 23, 1});
  EswOptions o;
  o.codebook_bits = 8;
  o.theta1 = 50;
  std::string bytes;
  auto r = Encode(s, o, &bytes);
  ASSERT_TRUE(r);
  EXPECT_EQ(r->dims(), s.dims());
  auto frame = r->DecodeFrame(0);
  ASSERT_TRUE(frame.ok()) << frame.status();
  const VolumeError e = FrameError(s, *frame, 0);
  EXPECT_GT(e.psnr_range_db, 30);
  EXPECT_LT(e.max_abs_err, 400);
  // A region, a brick and a cube decode to the same voxels as the whole frame.
  const Box box{{7, 3, 5}, {40, 37, 22}};
  auto region = r->DecodeRegion(0, box);
  ASSERT_TRUE(region.ok()) << region.status();
  for (int64_t z = box.lo[2]; z < box.hi[2]; ++z)
    for (int64_t y = box.lo[1]; y < box.hi[1]; ++y)
      for (int64_t x = box.lo[0]; x < box.hi[0]; ++x)
        ASSERT_EQ(region->Frame<uint16_t>(0)[region->Index(x - 7, y - 3, z - 5)], frame->Frame<uint16_t>(0)[s.Index(x, y, z)]);
  auto brick = r->DecodeBrick(0, 1, 0, 0);
  ASSERT_TRUE(brick.ok()) << brick.status();
  EXPECT_EQ(brick->box, (Box{{32, 0, 0}, {45, 32, 23}}));
  EXPECT_EQ(brick->at(40, 20, 10), frame->Frame<uint16_t>(0)[s.Index(40, 20, 10)]);
  int32_t cube[kCubeVoxels];
  ASSERT_TRUE(r->DecodeCubeValues(0, 11, 9, 5, cube).ok());
  EXPECT_EQ(cube[(1 * 4 + 1) * 4 + 0], frame->Frame<uint16_t>(0)[s.Index(44, 37, 21)]);
  // Metadata survives; the region's origin moves to its first voxel.
  EXPECT_EQ(region->bits_stored, 12);
  EXPECT_DOUBLE_EQ(region->origin[0], s.origin[0] + 7 * s.spacing[0]);
  EXPECT_FALSE(r->DecodeRegion(0, Box{{0, 0, 0}, {46, 1, 1}}).ok());
  // A box far outside the frame is refused before anything is allocated for it.
  EXPECT_EQ(r->DecodeRegion(0, Box{{0, 0, 0}, {1 << 30, 1 << 30, 1 << 30}}).status().code(), absl::StatusCode::kOutOfRange);
  EXPECT_FALSE(r->DecodeFrame(1).ok());
}

TEST(EswFormat, VolumeTheCodebooksRepresentExactlyDecodesExactly) {
  // Four distinct integer cube patterns tiled, all Type 2 (θ1 = 0... the constant one too).
  Study s = Study::Create({32, 32, 16, 1}, VoxelType::kI16).value();
  s.bits_stored = 16;
  std::mt19937 rng(5);
  std::uniform_int_distribution<int> u(-1500, 1500);
  std::array<std::array<int, 64>, 4> pat;
  for (auto& p : pat) {
    int sum = 0;
    for (int& v : p) sum += v = u(rng);
    p[0] -= sum % 64;  // integer mean
  }
  for (int64_t z = 0; z < 16; ++z)
    for (int64_t y = 0; y < 32; ++y)
      for (int64_t x = 0; x < 32; ++x) {
        const int which = static_cast<int>((x / 4 + 3 * (y / 4) + 5 * (z / 4)) % 4);
        s.Frame<int16_t>(0)[s.Index(x, y, z)] = static_cast<int16_t>(pat[which][(z % 4 * 4 + y % 4) * 4 + x % 4]);
      }
  EswOptions o;
  o.theta1 = 0;
  o.refine = 2;
  o.cubes_per_codeword = 1;
  auto r = Encode(s, o);
  ASSERT_TRUE(r);
  auto f = r->DecodeFrame(0);
  ASSERT_TRUE(f.ok()) << f.status();
  EXPECT_EQ(FrameError(s, *f, 0).max_abs_err, 0);
}

TEST(EswFormat, LargerCodebooksLowerTheError) {
  // A noisy sphere, every cube Type 2: 4-, 32- and 256-entry codebooks, each a better fit.
  Study s = Study::Create({32, 32, 16, 1}, VoxelType::kI16).value();
  s.bits_stored = 16;
  std::mt19937 rng(8);
  std::normal_distribution<float> noise(0, 20);
  for (int64_t z = 0; z < 16; ++z)
    for (int64_t y = 0; y < 32; ++y)
      for (int64_t x = 0; x < 32; ++x) {
        const double r = std::hypot(x - 16.0, y - 16.0, (z - 8.0) * 2);
        s.Frame<int16_t>(0)[s.Index(x, y, z)] = static_cast<int16_t>((r < 10 ? 1000 : 0) + noise(rng));
      }
  double previous = 0;
  for (int bits : {2, 5, 8}) {
    EswOptions o;
    o.theta1 = 0;
    o.codebook_bits = bits;
    o.cubes_per_codeword = 1;
    auto r = Encode(s, o);
    ASSERT_TRUE(r);
    EXPECT_EQ(r->index().frames[0].level1_size[0], 1u << bits);
    const double psnr = FrameError(s, r->DecodeFrame(0).value(), 0).psnr_range_db;
    EXPECT_GT(psnr, previous) << bits;
    previous = psnr;
  }
}

TEST(EswFormat, ConstantAndAllTypeOneVolumes) {
  Study c = Study::Create({17, 9, 5, 1}, VoxelType::kI16).value();
  c.bits_stored = 16;
  for (auto& v : c.Frame<int16_t>(0)) v = -1024;
  EswEncodeStats st;
  auto r = Encode(c, EswOptions{}, nullptr, &st);
  ASSERT_TRUE(r);
  EXPECT_EQ(st.frames[0].type2, 0);
  EXPECT_EQ(FrameError(c, r->DecodeFrame(0).value(), 0).max_abs_err, 0);
  // θ1 above every cube's variance: each cube decodes to its rounded mean (the thesis's
  // scheme alone; the default error bound would re-code the cubes the mean misses).
  const Study s = Chestlike({20, 12, 8, 1});
  EswOptions o;
  o.theta1 = 1e12;
  o.max_error_of_range = 0;
  r = Encode(s, o, nullptr, &st);
  ASSERT_TRUE(r);
  EXPECT_EQ(st.frames[0].type2, 0);
  EXPECT_EQ(st.frames[0].type1, 5 * 3 * 2);
  auto f = r->DecodeFrame(0).value();
  double sum = 0;
  for (int z = 0; z < 4; ++z)
    for (int y = 0; y < 4; ++y)
      for (int x = 0; x < 4; ++x) sum += s.Frame<uint16_t>(0)[s.Index(4 + x, 4 + y, 4 + z)];
  EXPECT_EQ(f.Frame<uint16_t>(0)[s.Index(5, 6, 7)], static_cast<uint16_t>(std::lrint(sum / 64)));
}

TEST(EswFormat, OneSliceAndFullSixteenBitRange) {
  const Study one = Phantom<uint16_t>({40, 33, 1, 1}, VoxelType::kU16, 16, 0, 65535, 3, {0, 0, 0}, 3000);
  auto r = Encode(one, EswOptions{});
  ASSERT_TRUE(r);
  const VolumeError e = FrameError(one, r->DecodeFrame(0).value(), 0);
  EXPECT_GT(e.psnr_range_db, 20);
  EXPECT_LE(e.max_abs_err, 65535);
  // Negative CT values in int16.
  const Study ct = Phantom<int16_t>({33, 30, 14, 1}, VoxelType::kI16, 12, -1024, 2000, 4);
  r = Encode(ct, EswOptions{});
  ASSERT_TRUE(r);
  EXPECT_GT(FrameError(ct, r->DecodeFrame(0).value(), 0).psnr_range_db, 30);
}

TEST(EswFormat, EightBitDataUsesEightBitMeans) {
  const Study s = Phantom<uint8_t>({30, 26, 18, 1}, VoxelType::kU8, 8, 0, 255, 12, {0, 0, 0}, 1);
  std::string bytes;
  EswOptions o;
  o.theta1 = 10;  // θ is a variance in stored units: the thesis's 100 suits 12- and 16-bit data
  auto r = Encode(s, o, &bytes);
  ASSERT_TRUE(r);
  EXPECT_EQ(r->index().frames[0].mean_bits, 8);
  EXPECT_EQ(r->index().frames[0].mean_offset, 0);
  const VolumeError e = FrameError(s, r->DecodeFrame(0).value(), 0);
  EXPECT_GT(e.psnr_range_db, 30);
  EXPECT_LE(e.max_abs_err, 255);
}

TEST(EswFormat, ZstdStageIsLosslessOverTheCubeStream) {
  const Study s = Chestlike({40, 40, 20, 1});
  EswOptions o;
  o.zstd = false;
  std::string plain, packed;
  auto a = Encode(s, o, &plain);
  o.zstd = true;
  EswEncodeStats st;
  auto b = Encode(s, o, &packed, &st);
  ASSERT_TRUE(a && b);
  EXPECT_LT(packed.size(), plain.size());
  EXPECT_EQ(st.raw_bytes, plain.size());
  const Study fa = a->DecodeFrame(0).value(), fb = b->DecodeFrame(0).value();
  EXPECT_TRUE(std::equal(fa.Frame<uint16_t>(0).begin(), fa.Frame<uint16_t>(0).end(), fb.Frame<uint16_t>(0).begin()));
}

TEST(EswFormat, MaxErrorBoundHoldsEverywhereAndZeroIsLossless) {
  const Study s = Phantom<uint16_t>({64, 64, 24, 2}, VoxelType::kU16, 12, 0, 4095, 9, {1, 0, 0}, 2);
  for (double bound : {0.0, 20.0, 41.0}) {
    EswOptions o;
    o.max_error = bound;
    o.theta1 = 300;
    EswEncodeStats st;
    auto r = Encode(s, o, nullptr, &st);
    ASSERT_TRUE(r);
    for (int64_t t = 0; t < 2; ++t) {
      const VolumeError e = FrameError(s, r->DecodeFrame(t).value(), t);
      EXPECT_LE(e.max_abs_err, bound) << "bound " << bound << " frame " << t;
    }
    const auto& f0 = st.frames[0];
    // Cubes that miss the bound keep their VQ code plus a quantized residual correction;
    // almost none need their voxels verbatim.
    EXPECT_GT(f0.corrected, 0);
    // Bound 0 corrects with step 1, so cubes off by more than 127 go raw.
    if (bound > 0) {
      EXPECT_LT(f0.raw * 20, f0.type1 + f0.type2 + f0.raw) << f0.raw;
    }
  }
}

// Issue 20, the speckle: on thin bright vessels in air the thesis's scheme gives some cubes a
// codeword trained on other cubes, with a vessel where the cube has none or twice as bright
// as it is. The default bound (1/16 of the range) re-codes every such cube: no voxel is
// further than the bound from the original, so no cube is brighter than the original around
// it by more, in key frames and in frames predicted from the corrected reconstruction.
TEST(EswSpeckle, ThinVesselsInAirGiveNoBrightCubesUnderTheDefaultBound) {
  const Study s = testing::ThinVesselsPhantom({64, 64, 48, 3}, 20, 60, 20, {1, 0, 1});
  const auto [lo, hi] = s.StoredRange();
  const double bound = std::floor((hi - lo) / 16);
  EXPECT_EQ(MaxErrorBound(s, EswOptions{}), bound);
  // Cubes off by more than the bound, and cubes brighter than the original in and around
  // them (metrics.h, CompareBlocks) by more than the bound or half of it.
  auto blocks = [&](EswReader& r) { return CompareBlocks(s, r.DecodeAll().value(), kCubeEdge, bound, 0).value(); };

  EswOptions thesis;  // the thesis's scheme alone reproduces the speckle
  thesis.max_error_of_range = 0;
  EswEncodeStats st;
  auto r = Encode(s, thesis, nullptr, &st);
  ASSERT_TRUE(r);
  EXPECT_EQ(st.max_error, -1);
  const BlockErrorSummary before = blocks(*r);
  EXPECT_GT(before.bright_over_bound, 0) << "the phantom no longer shows the speckle";
  EXPECT_GT(before.over_bound, 0);

  r = Encode(s, EswOptions{}, nullptr, &st);  // the default
  ASSERT_TRUE(r);
  EXPECT_EQ(st.max_error, bound);
  EXPECT_EQ(st.frames[1].kind, FrameKind::kPredicted);
  const BlockErrorSummary after = blocks(*r);
  EXPECT_EQ(after.over_bound, 0);
  EXPECT_EQ(after.bright_over_bound, 0);
  for (int64_t t = 0; t < 3; ++t) EXPECT_LE(FrameError(s, r->DecodeFrame(t).value(), t).max_abs_err, bound) << t;
  // Corrected cubes land within half the bound, so the corrections add no moderately bright
  // cubes either; coarse corrections, anywhere within the bound, do.
  EXPECT_LE(after.bright_over_half_bound, before.bright_over_half_bound);
  EswOptions coarse;
  coarse.corrections = EswOptions::Corrections::kWholeBound;
  auto rc = Encode(s, coarse);
  ASSERT_TRUE(rc);
  const BlockErrorSummary with_coarse = blocks(*rc);
  EXPECT_EQ(with_coarse.over_bound, 0);
  EXPECT_GT(with_coarse.bright_over_half_bound, after.bright_over_half_bound);
  // The bound is paid in a few corrected cubes, not in raw ones.
  int64_t raw = 0, corrected = 0, cubes = 0;
  for (const auto& f : st.frames) raw += f.raw, corrected += f.corrected, cubes += f.type1 + f.type2 + f.raw;
  EXPECT_GT(corrected, 0);
  EXPECT_LT(raw * 100, cubes);
  std::cerr << "thin vessels, bound " << bound << ": without it " << before.over_bound << " cubes over it, "
            << before.bright_over_bound << " bright by more (" << before.bright_over_half_bound
            << " by half); with it " << corrected << " corrected, " << raw << " raw of " << cubes << " cubes, "
            << after.bright_over_half_bound << " bright by half the bound (" << with_coarse.bright_over_half_bound
            << " with coarse corrections)\n";
}

TEST(EswSpeckle, ABoundThatNeverBitesStoresTheUnboundedFile) {
  // Every cube within the bound already: the frames record no correction step, and the file
  // is the thesis scheme's byte for byte.
  const Study s = Chestlike({40, 36, 20, 1}, 4);
  EswOptions none;
  none.max_error_of_range = 0;
  EswOptions loose;
  loose.max_error = 4095;
  std::string a, b;
  EswEncodeStats st;
  ASSERT_TRUE(Encode(s, none, &a));
  auto r = Encode(s, loose, &b, &st);
  ASSERT_TRUE(r);
  EXPECT_EQ(st.frames[0].recoded, 0);
  EXPECT_EQ(r->index().frames[0].correction_step, 0);
  EXPECT_EQ(a, b);
}

TEST(EswFormat, ResidualStagesLowerTheError) {
  const Study s = Chestlike({48, 48, 24, 1}, 2);
  double psnr[3];
  for (int stages = 1; stages <= 3; ++stages) {
    EswOptions o;
    o.stages = stages;
    o.compact = stages > 1;
    o.codebook_bits = 8;
    o.theta1 = 0;
    auto r = Encode(s, o);
    ASSERT_TRUE(r);
    psnr[stages - 1] = FrameError(s, r->DecodeFrame(0).value(), 0).psnr_range_db;
  }
  EXPECT_GT(psnr[1], psnr[0] + 0.5);
  EXPECT_GT(psnr[2], psnr[1]);
}

TEST(EswFormat, MotionCompensatedSeriesDecodesAnyFrameAndRegion) {
  const Study s = Chestlike({40, 36, 20, 5}, 6, {1, -1, 0});
  EswOptions o;
  o.gop = 4;
  o.codebook_bits = 8;
  EswEncodeStats st;
  std::string bytes;
  auto r = Encode(s, o, &bytes, &st);
  ASSERT_TRUE(r);
  ASSERT_EQ(st.frames.size(), 5u);
  EXPECT_EQ(st.frames[0].kind, FrameKind::kKey);
  EXPECT_EQ(st.frames[1].kind, FrameKind::kPredicted);
  EXPECT_EQ(st.frames[4].kind, FrameKind::kKey);
  EXPECT_GT(st.frames[2].search_points, 1);
  std::vector<Study> frames;
  for (int64_t t = 0; t < 5; ++t) {
    frames.push_back(r->DecodeFrame(t).value());
    EXPECT_GT(FrameError(s, frames.back(), t).psnr_range_db, 28) << t;
  }
  // A region of predicted frame 3 from a fresh reader: same voxels, fewer bytes read.
  auto fresh = EswReader::Open(MemorySource(bytes)).value();
  const Box box{{2, 3, 1}, {14, 15, 9}};
  auto region = fresh->DecodeRegion(3, box);
  ASSERT_TRUE(region.ok()) << region.status();
  for (int64_t z = box.lo[2]; z < box.hi[2]; ++z)
    for (int64_t y = box.lo[1]; y < box.hi[1]; ++y)
      for (int64_t x = box.lo[0]; x < box.hi[0]; ++x)
        ASSERT_EQ(region->Frame<uint16_t>(0)[region->Index(x - 2, y - 3, z - 1)],
                  frames[3].Frame<uint16_t>(0)[s.Index(x, y, z)]);
  EXPECT_LT(fresh->stats().bytes_read, bytes.size());
  int32_t cube[kCubeVoxels];
  ASSERT_TRUE(fresh->DecodeCubeValues(2, 3, 2, 1, cube).ok());
  EXPECT_EQ(cube[0], frames[2].Frame<uint16_t>(0)[s.Index(12, 8, 4)]);
}

TEST(EswFormat, MotionCompensationBeatsIntraOnAMovingSeries) {
  const Study s = Chestlike({48, 48, 24, 3}, 8, {1, 1, 0});
  EswOptions mc, intra;
  mc.codebook_bits = intra.codebook_bits = 8;
  mc.theta2 = 0;
  intra.motion = false;
  EswEncodeStats a, b;
  auto rm = Encode(s, mc, nullptr, &a);
  auto ri = Encode(s, intra, nullptr, &b);
  ASSERT_TRUE(rm && ri);
  // Predicted frames carry the residual after compensation: the same codebook size codes it
  // better than the frame itself (Table 3.2's ESW vs ESW-FS(VOR)).
  const double pm = FrameError(s, rm->DecodeFrame(2).value(), 2).psnr_range_db;
  const double pi = FrameError(s, ri->DecodeFrame(2).value(), 2).psnr_range_db;
  EXPECT_GT(pm, pi);
}

TEST(EswFormat, SharedCodebooksAreStoredOncePerKeyFrameInterval) {
  const Study s = Chestlike({40, 36, 20, 6}, 13, {1, 0, 1});
  EswOptions own, shared;
  own.gop = shared.gop = 3;
  own.codebook_bits = shared.codebook_bits = 8;
  shared.share_codebooks = true;
  std::string a, b;
  EswEncodeStats sa, sb;
  auto ra = Encode(s, own, &a, &sa);
  auto rb = Encode(s, shared, &b, &sb);
  ASSERT_TRUE(ra && rb);
  // Frames 1, 2 use frame 0's unit, frames 4, 5 frame 3's; nothing else differs in kind.
  const auto& x = rb->index().frames;
  EXPECT_EQ(x[1].codebooks.offset, x[0].codebooks.offset);
  EXPECT_EQ(x[2].codebooks.offset, x[0].codebooks.offset);
  EXPECT_EQ(x[5].codebooks.offset, x[3].codebooks.offset);
  EXPECT_NE(x[3].codebooks.offset, x[0].codebooks.offset);
  EXPECT_EQ(sb.frames[1].codebook_bytes, 0u);
  EXPECT_LT(b.size(), a.size());
  // Every frame decodes, also alone from a fresh reader, within the expected error.
  for (int64_t t = 0; t < 6; ++t) {
    auto fresh = EswReader::Open(MemorySource(b)).value();
    auto f = fresh->DecodeFrame(t);
    ASSERT_TRUE(f.ok()) << f.status();
    EXPECT_GT(FrameError(s, *f, t).psnr_range_db, 28) << t;
    const Study g = rb->DecodeFrame(t).value();
    EXPECT_TRUE(std::equal(f->Frame<uint16_t>(0).begin(), f->Frame<uint16_t>(0).end(), g.Frame<uint16_t>(0).begin()));
  }
}

// ---- Real data -----------------------------------------------------------------------

// A box of a loaded study as its own 3-D study.
Study Crop(const Study& s, std::array<int64_t, 3> lo, std::array<int64_t, 3> n) {
  Study out = Study::Create({n[0], n[1], n[2], 1}, s.type()).value();
  out.bits_stored = s.bits_stored;
  const size_t vs = VoxelSize(s.type());
  for (int64_t z = 0; z < n[2]; ++z)
    for (int64_t y = 0; y < n[1]; ++y)
      std::memcpy(out.FrameBytesMutable(0).data() + out.Index(0, y, z) * vs,
                  s.FrameBytesView(0).data() + s.Index(lo[0], lo[1] + y, lo[2] + z) * vs, n[0] * vs);
  return out;
}

TEST(EswRealData, ChestCtCropRoundTripsWithinTheExpectedError) {
  VOXCAST_REQUIRE_SHARED_DATA(data);
  auto chest = LoadStudy(data + "/ct_chest_lidc0314/dicom");
  ASSERT_TRUE(chest.ok()) << chest.status();
  const Study s = Crop(*chest, {128, 128, 32}, {256, 256, 48});
  EswOptions o;  // the thesis's defaults: 12-bit codebooks, θ1 100, one LBG iteration
  o.max_error_of_range = 0;
  EswEncodeStats st;
  std::string bytes;
  auto r = Encode(s, o, &bytes, &st);
  ASSERT_TRUE(r);
  const VolumeError e = FrameError(s, r->DecodeFrame(0).value(), 0);
  const double cr = static_cast<double>(s.TotalBytes()) / bytes.size();
  // A 6 MB crop carries per-frame codebooks nearly as large as its indices: measured
  // 37.2 dB at CR 8.3 here (the whole 64 MB chest: 38.2 dB at CR 28.7).
  EXPECT_GT(e.psnr_range_db, 36.5);
  EXPECT_GT(cr, 7.5);
  EXPECT_LT(e.max_abs_err, 1500);
  // The shipped default adds the bound (1/16 of the crop's range): every voxel within it,
  // a higher PSNR, a few per cent of the ratio (measured CR 7.49).
  r = Encode(s, EswOptions{}, &bytes, &st);
  ASSERT_TRUE(r);
  const VolumeError b = FrameError(s, r->DecodeFrame(0).value(), 0);
  EXPECT_GT(st.max_error, 0);
  EXPECT_LE(b.max_abs_err, st.max_error);
  EXPECT_GT(b.psnr_range_db, e.psnr_range_db);
  EXPECT_GT(static_cast<double>(s.TotalBytes()) / bytes.size(), 0.85 * cr);
}

TEST(EswRealData, FourDMrSeriesWithMotionCompensation) {
  VOXCAST_REQUIRE_SHARED_DATA(data);
  auto s = LoadStudy(data + "/mr_asl4d_philips_3dpcasl/dicom");
  ASSERT_TRUE(s.ok()) << s.status();
  EswOptions o;
  o.gop = 4;
  EswEncodeStats st;
  auto r = Encode(*s, o, nullptr, &st);
  ASSERT_TRUE(r);
  auto all = r->DecodeAll();
  ASSERT_TRUE(all.ok()) << all.status();
  const StudyError e = CompareStudies(*s, *all).value();
  EXPECT_GT(e.total.psnr_range_db, 30);
  for (size_t t = 0; t < e.frames.size(); ++t) EXPECT_GT(e.frames[t].psnr_range_db, 28) << t;
  EXPECT_EQ(st.frames[1].kind, FrameKind::kPredicted);
  EXPECT_EQ(st.frames[4].kind, FrameKind::kKey);
}

// ---- Bad input ----------------------------------------------------------------------

TEST(EswCorruption, FlippedBrickByteIsDataLossNamingFrameAndBrick) {
  const Study s = Chestlike({40, 36, 40, 2}, 7, {1, 0, 0});
  EswOptions o;
  o.codebook_bits = 8;
  std::string bytes;
  auto r = Encode(s, o, &bytes);
  ASSERT_TRUE(r);
  const UnitRef u = r->index().frames[1].bricks[3];
  bytes[u.offset + u.stored_bytes / 2] ^= 0x20;
  auto bad = EswReader::Open(MemorySource(bytes)).value();
  auto f = bad->DecodeFrame(1);
  ASSERT_FALSE(f.ok());
  EXPECT_EQ(f.status().code(), absl::StatusCode::kDataLoss);
  EXPECT_NE(std::string(f.status().message()).find("frame 1 brick 3"), std::string::npos) << f.status();
  EXPECT_NE(std::string(f.status().message()).find("CRC32C"), std::string::npos);
  // Frame 0 and the parts of frame 1 away from the damaged brick still decode.
  EXPECT_TRUE(bad->DecodeFrame(0).ok());
  EXPECT_TRUE(bad->DecodeRegion(1, Box{{0, 0, 0}, {20, 20, 20}}).ok());
}

TEST(EswCorruption, TruncationAndHeaderDamageFailCleanly) {
  const Study s = Chestlike({24, 24, 12, 1});
  std::string bytes;
  ASSERT_TRUE(Encode(s, EswOptions{}, &bytes));
  for (size_t cut : {size_t{0}, size_t{10}, bytes.size() / 2, bytes.size() - 1}) {
    auto r = EswReader::Open(MemorySource(bytes.substr(0, cut)));
    ASSERT_FALSE(r.ok()) << cut;
    EXPECT_EQ(r.status().code(), absl::StatusCode::kDataLoss) << r.status();
  }
  std::string magic = bytes;
  magic[1] = 'X';
  EXPECT_EQ(EswReader::Open(MemorySource(magic)).status().code(), absl::StatusCode::kDataLoss);
  std::string version = bytes;
  version[8] = 9;
  EXPECT_EQ(EswReader::Open(MemorySource(version)).status().code(), absl::StatusCode::kUnimplemented);
  // Every single-byte flip either fails to open, fails to decode with DataLoss, or (in the
  // few bytes no check covers: informational fields) decodes.
  const Study good = EswReader::Open(MemorySource(bytes)).value()->DecodeFrame(0).value();
  int failures = 0;
  for (size_t i = 0; i < bytes.size(); i += 7) {
    std::string b = bytes;
    b[i] ^= 0x5A;
    auto r = EswReader::Open(MemorySource(b));
    if (!r.ok()) {
      EXPECT_NE(r.status().code(), absl::StatusCode::kOk);
      ++failures;
      continue;
    }
    auto f = (*r)->DecodeFrame(0);
    if (!f.ok()) {
      EXPECT_EQ(f.status().code(), absl::StatusCode::kDataLoss) << f.status();
      ++failures;
      continue;
    }
    // Decoded despite the flip: it must be the true voxels, never silently wrong ones.
    EXPECT_TRUE(std::equal(good.Frame<uint16_t>(0).begin(), good.Frame<uint16_t>(0).end(),
                           f->Frame<uint16_t>(0).begin()))
        << "byte " << i;
  }
  EXPECT_GT(failures, 0);
}

TEST(EswEncoder, RejectsFloatDataAndBadOptions) {
  Study f = Study::Create({8, 8, 8, 1}, VoxelType::kF32).value();
  std::string out;
  EXPECT_EQ(EncodeEsw(f, EswOptions{}, out).status().code(), absl::StatusCode::kInvalidArgument);
  const Study s = Chestlike({8, 8, 8, 1});
  EswOptions o;
  o.stages = 4;
  EXPECT_EQ(EncodeEsw(s, o, out).status().code(), absl::StatusCode::kInvalidArgument);
  o = {};
  o.gop = 0;
  EXPECT_EQ(EncodeEsw(s, o, out).status().code(), absl::StatusCode::kInvalidArgument);
}

// A 3-D study is one frame: its progress moves through the frame's stages (classification,
// codebooks, bricks) instead of jumping from 0 to the end, and a cancel inside the frame
// stops the encode.
TEST(EswEncoder, ProgressMovesInsideAFrameAndCancelStopsIt) {
  const Study s = Chestlike({96, 80, 48, 1}, 5);
  std::vector<double> seen;
  EswOptions o;
  o.progress = [&](const EncodeProgress& p) {
    seen.push_back(p.fraction);
    return true;
  };
  std::string out;
  ASSERT_TRUE(EncodeEsw(s, o, out).ok());
  ASSERT_GE(seen.size(), 10u);
  int inside = 0;
  for (size_t i = 0; i < seen.size(); ++i) {
    if (i > 0) EXPECT_GE(seen[i], seen[i - 1]) << "progress never goes back";
    inside += seen[i] > 0.05 && seen[i] < 0.95;
  }
  EXPECT_GE(inside, 5) << "intermediate steps inside the one frame";
  EXPECT_EQ(seen.back(), 1.0);
  int calls = 0;
  o.progress = [&](const EncodeProgress& p) { return ++calls < 4; };
  const absl::Status c = EncodeEsw(s, o, out).status();
  EXPECT_EQ(c.code(), absl::StatusCode::kCancelled) << c;
  EXPECT_EQ(calls, 4);
}

}  // namespace
}  // namespace voxcast::esw

namespace voxcast::esw {
namespace {

// The coarse level (EswReader::DecodeCubeMeans): every cube's stored mean, which the encoder
// takes as lrint(Σ/64) of the cube as ExtractCube cuts it (edges replicated), in key frames
// and predicted frames alike, and over Type 1, Type 2 and raw cubes (a max-error bound makes
// the encoder store some raw). Sizes are not multiples of four; values are signed.
TEST(EswCoarseLevel, CubeMeansAreTheEncodersMeansInKeyAndPredictedFrames) {
  Study s = testing::BlobPhantom<int16_t>({45, 38, 23, 3}, VoxelType::kI16, 12, -1024, 2000, 7, {2, 1, 0}, 40);
  for (int64_t t = 0; t < 3; ++t) s.Frame<int16_t>(t)[s.Index(10, 10, 10)] = 1999;  // a spike: a raw cube
  EswOptions o;
  o.gop = 3;
  o.max_error = 60;
  std::string bytes;
  ASSERT_TRUE(EncodeEsw(s, o, bytes).ok());
  auto reader = EswReader::Open(MemorySource(bytes, "coarse.esw")).value();
  ASSERT_EQ(reader->index().frames[1].kind, FrameKind::kPredicted);
  const CubeGrid g(s.dims());
  for (int64_t t = 0; t < 3; ++t) {
    absl::StatusOr<Region> means = reader->DecodeCubeMeans(t);
    ASSERT_TRUE(means.ok()) << means.status();
    ASSERT_EQ(means->box.size(0), g.nx);
    ASSERT_EQ(means->box.size(1), g.ny);
    ASSERT_EQ(means->box.size(2), g.nz);
    int64_t wrong = 0;
    for (int64_t cz = 0; cz < g.nz; ++cz)
      for (int64_t cy = 0; cy < g.ny; ++cy)
        for (int64_t cx = 0; cx < g.nx; ++cx) {
          const Cube c = ExtractCube(s, t, cx, cy, cz);
          double sum = 0;
          for (int v = 0; v < kCubeVoxels; ++v) sum += c[v];
          const int32_t want = static_cast<int32_t>(std::lrint(sum / kCubeVoxels));
          if (means->at(cx, cy, cz) != want) ++wrong;
        }
    EXPECT_EQ(wrong, 0) << "frame " << t;
  }
  EXPECT_EQ(reader->stats().cubes_decoded, 0u);  // no cube was reconstructed
  EXPECT_FALSE(reader->DecodeCubeMeans(3).ok());
  EXPECT_FALSE(reader->DecodeCubeMeans(-1).ok());
}

}  // namespace
}  // namespace voxcast::esw
