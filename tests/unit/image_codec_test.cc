// Frame codecs (server/render/image_io.h): straight alpha, compositing over a background,
// JPEG, PNG and WebP decoded again by their own libraries, and bad images refused.
#include "server/render/image_io.h"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <random>

#include "absl/strings/match.h"
#include "common/metrics/metrics.h"

namespace voxcast {
namespace {

// One row of known premultiplied pixels.
RenderImage Pixels(const std::vector<std::array<float, 4>>& px) {
  RenderImage img;
  img.width = static_cast<int>(px.size());
  img.height = 1;
  for (const auto& p : px) img.rgba.insert(img.rgba.end(), p.begin(), p.end());
  return img;
}

std::array<int, 4> At(const Rgba8Image& img, int x, int y = 0) {
  const size_t i = (static_cast<size_t>(y) * img.width + x) * 4;
  return {img.rgba[i], img.rgba[i + 1], img.rgba[i + 2], img.rgba[i + 3]};
}

// A seeded, smooth, partly transparent frame (premultiplied), like a DVR rendering.
RenderImage Frame(int w, int h) {
  RenderImage img;
  img.width = w;
  img.height = h;
  img.rgba.resize(static_cast<size_t>(w) * h * 4);
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> noise(-0.01f, 0.01f);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      const float u = (x + 0.5f) / w * 2 - 1, v = (y + 0.5f) / h * 2 - 1;
      const float a = std::clamp((0.9f - std::sqrt(u * u + v * v)) / 0.1f, 0.0f, 1.0f);
      float* p = &img.rgba[(static_cast<size_t>(y) * w + x) * 4];
      const float c[3] = {0.5f + 0.4f * u, 0.5f + 0.4f * v, 0.3f};
      for (int k = 0; k < 3; ++k) p[k] = std::clamp(c[k] + noise(rng), 0.0f, 1.0f) * a;
      p[3] = a;
    }
  return img;
}

double PsnrRgb(const std::vector<uint8_t>& a, const std::vector<uint8_t>& b, int w, int h) {
  ImageView ra{w, h, 4, a}, rb{w, h, 4, b};
  return CompareImages(ra, rb).value().psnr_db;
}

// RGB over black as RGBA with alpha 255: what a lossy frame is compared with.
std::vector<uint8_t> OpaqueSource(const RenderImage& img, uint8_t r = 0, uint8_t g = 0, uint8_t b = 0) {
  const size_t n = static_cast<size_t>(img.width) * img.height;
  std::vector<uint8_t> rgb(n * 3), out(n * 4);
  ToRgb8Over(img, r, g, b, rgb.data());
  for (size_t i = 0; i < n; ++i) {
    for (int k = 0; k < 3; ++k) out[4 * i + k] = rgb[3 * i + k];
    out[4 * i + 3] = 255;
  }
  return out;
}

const FrameBackground kTransparent{.transparent = true};

TEST(FrameBackground, ParsesColoursAndTransparentAndNamesTheFieldOtherwise) {
  EXPECT_EQ(*ParseFrameBackground(""), FrameBackground{});
  EXPECT_EQ(*ParseFrameBackground("#000000"), FrameBackground{});
  EXPECT_EQ(*ParseFrameBackground("#1a2B3c"), (FrameBackground{.transparent = false, .r = 0x1a, .g = 0x2b, .b = 0x3c}));
  EXPECT_TRUE(ParseFrameBackground("transparent")->transparent);
  EXPECT_TRUE(ParseFrameBackground("Transparent")->transparent);
  for (const char* bad : {"#12345", "#1234567", "red", "#GG0000", "123456", "#+12345", "# 12345"}) {
    auto b = ParseFrameBackground(bad);
    ASSERT_FALSE(b.ok()) << bad;
    EXPECT_TRUE(absl::IsInvalidArgument(b.status()));
    EXPECT_TRUE(absl::StartsWith(b.status().message(), "background")) << b.status();
  }
  for (const char* s : {"#000000", "#1A2B3C", "transparent"}) EXPECT_EQ(FrameBackgroundName(*ParseFrameBackground(s)), s);
}

TEST(FrameConversion, StraightAlphaRoundsEachLevel) {
  const RenderImage img = Pixels({{0.25f, 0, 0, 0.5f},      // -> (128, 0, 0, 128)
                                  {0, 0, 0, 0},             // nothing: all 0
                                  {1, 0.5f, 0, 1},          // opaque: as it is
                                  {0.1f, 0.2f, 0.05f, 0.2f},  // C / A = (0.5, 1, 0.25), A = 51
                                  {0.001f, 0.001f, 0, 0.001f}});  // A < 1/510: nothing shows
  std::vector<uint8_t> out(img.rgba.size());
  ToStraightRgba8(img, out.data());
  EXPECT_EQ(out, (std::vector<uint8_t>{128, 0, 0, 128, 0, 0, 0, 0, 255, 128, 0, 255, 128, 255, 64, 51, 0, 0, 0, 0}));
}

TEST(FrameConversion, OverABackgroundIsExact) {
  // C + (1 - A) * bg over #204080: (0.25*255 + 0.5*32, 0.5*64, 0.5*128) = (79.75, 32, 64).
  const RenderImage img = Pixels({{0.25f, 0, 0, 0.5f}, {0, 0, 0, 0}, {1, 0.5f, 0, 1}});
  std::vector<uint8_t> out(9);
  ToRgb8Over(img, 0x20, 0x40, 0x80, out.data());
  EXPECT_EQ(out, (std::vector<uint8_t>{80, 32, 64, 0x20, 0x40, 0x80, 255, 128, 0}));
  // Over black it is the premultiplied colour, as ToRgba8 rounds it.
  ToRgb8Over(img, 0, 0, 0, out.data());
  const std::vector<uint8_t> pre = img.ToRgba8();
  for (int i = 0; i < 3; ++i)
    for (int k = 0; k < 3; ++k) EXPECT_EQ(out[3 * i + k], pre[4 * i + k]);
}

TEST(FrameConversion, NonFiniteValuesBecomeLevelsNotUndefinedCasts) {
  const float nan = std::numeric_limits<float>::quiet_NaN(), inf = std::numeric_limits<float>::infinity();
  const RenderImage img = Pixels({{nan, -inf, 2, nan}, {inf, 0.5f, -1, 1}});
  std::vector<uint8_t> rgb(6), rgba(8);
  ToRgb8Over(img, 10, 20, 30, rgb.data());
  ToStraightRgba8(img, rgba.data());
  EXPECT_EQ(rgb, (std::vector<uint8_t>{10, 20, 255, 255, 128, 0}));
  EXPECT_EQ(rgba, (std::vector<uint8_t>{0, 0, 0, 0, 255, 128, 0, 255}));
  EXPECT_EQ(img.ToRgba8(), (std::vector<uint8_t>{0, 0, 255, 0, 0, 128, 0, 255}));  // infinities as 0
}

TEST(Png, StraightAlphaRoundTripsOnKnownPixels) {
  const RenderImage img = Pixels({{0.25f, 0, 0, 0.5f}, {0, 0, 0, 0}, {1, 0.5f, 0, 1}});
  auto png = EncodePng(img, kTransparent);
  ASSERT_TRUE(png.ok()) << png.status();
  auto back = DecodePng(*png);
  ASSERT_TRUE(back.ok()) << back.status();
  ASSERT_EQ(back->width, 3);
  EXPECT_EQ(At(*back, 0), (std::array<int, 4>{128, 0, 0, 128}));
  EXPECT_EQ(At(*back, 1), (std::array<int, 4>{0, 0, 0, 0}));
  EXPECT_EQ(At(*back, 2), (std::array<int, 4>{255, 128, 0, 255}));
  // Every setting the benchmark measures is lossless.
  const RenderImage f = Frame(61, 37);
  std::vector<uint8_t> straight(f.rgba.size());
  ToStraightRgba8(f, straight.data());
  for (int filter : {0, 1, 2, 3, 4, kPngFilterAdaptive})
    for (bool rle : {false, true}) {
      auto bytes = EncodePng(f, PngSettings{.level = 1, .filter = filter, .rle = rle}, kTransparent);
      ASSERT_TRUE(bytes.ok()) << bytes.status();
      EXPECT_EQ(DecodePng(*bytes)->rgba, straight) << "filter " << filter << " rle " << rle;
    }
}

TEST(Png, WithABackgroundIsOpaqueAndCompositedExactly) {
  const RenderImage img = Pixels({{0.25f, 0, 0, 0.5f}, {0, 0, 0, 0}, {1, 0.5f, 0, 1}});
  auto png = EncodePng(img, *ParseFrameBackground("#204080"));
  ASSERT_TRUE(png.ok()) << png.status();
  auto back = DecodePng(*png);
  ASSERT_TRUE(back.ok());
  EXPECT_EQ(At(*back, 0), (std::array<int, 4>{80, 32, 64, 255}));
  EXPECT_EQ(At(*back, 1), (std::array<int, 4>{0x20, 0x40, 0x80, 255}));
  EXPECT_EQ(At(*back, 2), (std::array<int, 4>{255, 128, 0, 255}));
  // The default background is black: opaque, the premultiplied colour.
  back = DecodePng(*EncodePng(img));
  EXPECT_EQ(At(*back, 0), (std::array<int, 4>{64, 0, 0, 255}));
  EXPECT_EQ(At(*back, 1), (std::array<int, 4>{0, 0, 0, 255}));
}

TEST(Jpeg, CompositesOverTheBackgroundAndDecodesCloseToTheSource) {
  // A flat half-covered red over #204080: every pixel (80, 32, 64) within JPEG's rounding.
  RenderImage flat;
  flat.width = flat.height = 16;
  for (int i = 0; i < 256; ++i) flat.rgba.insert(flat.rgba.end(), {0.25f, 0, 0, 0.5f});
  auto jpg = EncodeJpeg(flat, 95, *ParseFrameBackground("#204080"));
  ASSERT_TRUE(jpg.ok()) << jpg.status();
  auto back = DecodeJpeg(*jpg);
  ASSERT_TRUE(back.ok()) << back.status();
  for (int y = 0; y < 16; ++y)
    for (int x = 0; x < 16; ++x) {
      const auto p = At(*back, x, y);
      EXPECT_NEAR(p[0], 80, 2);
      EXPECT_NEAR(p[1], 32, 2);
      EXPECT_NEAR(p[2], 64, 2);
      EXPECT_EQ(p[3], 255);
    }
  // A transparent background means black for JPEG, which has no alpha.
  back = DecodeJpeg(*EncodeJpeg(flat, 95, kTransparent));
  EXPECT_NEAR(At(*back, 5, 5)[0], 64, 2);
  EXPECT_NEAR(At(*back, 5, 5)[2], 0, 2);
  // A rendering-like frame: 4:2:0 below quality 90, 4:4:4 from 90, all within a stated PSNR.
  const RenderImage f = Frame(128, 96);
  const std::vector<uint8_t> src = OpaqueSource(f);
  EXPECT_TRUE(JpegSettingsFor(85).subsample);
  EXPECT_FALSE(JpegSettingsFor(90).subsample);
  for (int q : {50, 85, 95}) {
    auto bytes = EncodeJpeg(f, q);
    ASSERT_TRUE(bytes.ok()) << bytes.status();
    auto d = DecodeJpeg(*bytes);
    ASSERT_TRUE(d.ok()) << d.status();
    ASSERT_EQ(d->width, 128);
    ASSERT_EQ(d->height, 96);
    EXPECT_GT(PsnrRgb(src, d->rgba, 128, 96), q >= 85 ? 36.0 : 32.0) << "quality " << q;
  }
}

TEST(Webp, LossyDecodesWithinTheStatedErrorAndLosslessExactly) {
  const RenderImage f = Frame(128, 96);
  const std::vector<uint8_t> src = OpaqueSource(f);
  for (int q : {75, 90}) {
    auto bytes = EncodeWebp(f, WebpSettingsFor(q, false));
    ASSERT_TRUE(bytes.ok()) << bytes.status();
    EXPECT_EQ(bytes->substr(0, 4), "RIFF");
    EXPECT_EQ(bytes->substr(8, 4), "WEBP");
    auto d = DecodeWebp(*bytes);
    ASSERT_TRUE(d.ok()) << d.status();
    ASSERT_EQ(d->width, 128);
    ASSERT_EQ(d->height, 96);
    // Stated error: lossy WebP of a smooth frame at quality >= 75 is within 34 dB of it.
    EXPECT_GT(PsnrRgb(src, d->rgba, 128, 96), 34.0) << "quality " << q;
    for (size_t i = 3; i < d->rgba.size(); i += 4) ASSERT_EQ(d->rgba[i], 255) << "opaque over a background";
  }
  // Lossless: exactly the source, opaque over a colour and straight alpha over none.
  auto opaque = EncodeWebp(f, WebpSettingsFor(85, true), *ParseFrameBackground("#204080"));
  ASSERT_TRUE(opaque.ok()) << opaque.status();
  EXPECT_EQ(DecodeWebp(*opaque)->rgba, OpaqueSource(f, 0x20, 0x40, 0x80));
  std::vector<uint8_t> straight(f.rgba.size());
  ToStraightRgba8(f, straight.data());
  auto alpha = EncodeWebp(f, WebpSettingsFor(85, true), kTransparent);
  ASSERT_TRUE(alpha.ok()) << alpha.status();
  EXPECT_EQ(DecodeWebp(*alpha)->rgba, straight);
  // The known pixel in lossless WebP as in PNG.
  auto one = EncodeWebp(Pixels({{0.25f, 0, 0, 0.5f}}), WebpSettingsFor(85, true), kTransparent);
  ASSERT_TRUE(one.ok()) << one.status();
  EXPECT_EQ(At(*DecodeWebp(*one), 0), (std::array<int, 4>{128, 0, 0, 128}));
  // Lossy with alpha keeps the alpha plane exactly (it is coded losslessly beside VP8).
  auto lossy_alpha = EncodeWebp(f, WebpSettingsFor(85, false), kTransparent);
  ASSERT_TRUE(lossy_alpha.ok()) << lossy_alpha.status();
  auto la = DecodeWebp(*lossy_alpha);
  ASSERT_TRUE(la.ok());
  for (size_t i = 3; i < straight.size(); i += 4) ASSERT_EQ(la->rgba[i], straight[i]) << i;
}

TEST(FrameCodecs, BadImagesAreErrorsNotCrashes) {
  RenderImage empty;
  RenderImage wrong;
  wrong.width = 4;
  wrong.height = 4;
  wrong.rgba.assign(4 * 4 * 4 - 1, 0.5f);
  RenderImage negative;
  negative.width = -2;
  negative.height = 3;
  for (const RenderImage* img : {&empty, &wrong, &negative}) {
    EXPECT_TRUE(absl::IsInvalidArgument(EncodeJpeg(*img).status()));
    EXPECT_TRUE(absl::IsInvalidArgument(EncodePng(*img).status()));
    EXPECT_TRUE(absl::IsInvalidArgument(EncodePng(*img, kTransparent).status()));
    EXPECT_TRUE(absl::IsInvalidArgument(EncodeWebp(*img, WebpSettingsFor(85, false)).status()));
    EXPECT_TRUE(absl::IsInvalidArgument(EncodeWebp(*img, WebpSettingsFor(85, true)).status()));
    EXPECT_TRUE(absl::IsInvalidArgument(EncodeExr(*img).status()));
  }
  const std::vector<uint8_t> none;
  ToRgb8Over(empty, 0, 0, 0, nullptr);  // no pixels: nothing written
  ToStraightRgba8(wrong, nullptr);
  // Beyond a codec's largest side: refused, not handed to the library.
  RenderImage wide;
  wide.width = 20000;
  wide.height = 1;
  wide.rgba.assign(20000 * 4, 0.0f);
  EXPECT_TRUE(absl::IsInvalidArgument(EncodeWebp(wide, WebpSettingsFor(85, false)).status()));
  EXPECT_TRUE(EncodePng(wide).ok());
  // Decoders: bytes that are no image, or a cut one, are DataLoss.
  const RenderImage f = Frame(32, 32);
  const std::string jpg = *EncodeJpeg(f), png = *EncodePng(f), webp = *EncodeWebp(f, WebpSettingsFor(85, false));
  for (const std::string& bytes : {std::string(), std::string("not an image"), jpg.substr(0, 20), png.substr(0, 40),
                                   webp.substr(0, 30)}) {
    EXPECT_FALSE(DecodeJpeg(bytes).ok() && DecodePng(bytes).ok() && DecodeWebp(bytes).ok());
    EXPECT_TRUE(absl::IsDataLoss(DecodePng(bytes).status()) || DecodePng(bytes).ok());
  }
  EXPECT_TRUE(absl::IsDataLoss(DecodeJpeg("").status()));
  EXPECT_TRUE(absl::IsDataLoss(DecodeJpeg("nope").status()));
  EXPECT_TRUE(absl::IsDataLoss(DecodePng("nope").status()));
  EXPECT_TRUE(absl::IsDataLoss(DecodeWebp("nope").status()));
  EXPECT_TRUE(absl::IsDataLoss(DecodeWebp(webp.substr(0, 30)).status()));
  EXPECT_TRUE(absl::IsDataLoss(DecodePng(png.substr(0, 40)).status()));
}

TEST(FrameCodecs, WriteImagePicksByTypeWithTheEncoding) {
  const RenderImage img = Pixels({{0.25f, 0, 0, 0.5f}});
  const std::string dir = ::testing::TempDir();
  ImageEncoding e;
  e.background = kTransparent;
  ASSERT_TRUE(WriteImage(img, dir + "/codec_a.png", e).ok());
  EXPECT_EQ(At(*ReadPng(dir + "/codec_a.png"), 0), (std::array<int, 4>{128, 0, 0, 128}));
  e.lossless = true;
  ASSERT_TRUE(WriteImage(img, dir + "/codec_a.webp", e).ok());
  auto bad = WriteImage(img, dir + "/codec_a.gif", e);
  EXPECT_TRUE(absl::IsInvalidArgument(bad));
  EXPECT_TRUE(absl::StrContains(bad.message(), ".webp")) << bad;
}

}  // namespace
}  // namespace voxcast
