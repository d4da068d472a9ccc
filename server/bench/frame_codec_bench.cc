#include "server/bench/frame_codec_bench.h"

#include <png.h>
// jpeglib.h needs FILE and size_t declared first.
#include <cstdio>
#include <jpeglib.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <csetjmp>
#include <cstdlib>
#include <functional>
#include <iostream>
#include <random>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "common/base/status_macros.h"
#include "common/metrics/metrics.h"
#include "common/volume/bricks.h"
#include "common/volume/volume_io.h"
#include "server/api/render_flags.h"
#include "server/render/cpu_raycaster.h"
#include "server/render/image_io.h"

namespace voxcast {
namespace {

using Clock = std::chrono::steady_clock;

// ---- The frame path before issue 19 item 6, kept here to be measured beside the new one ----

// RenderImage::ToRgba8 as it was: std::lround and std::isfinite per value.
std::vector<uint8_t> LegacyRgba8(const RenderImage& image) {
  std::vector<uint8_t> out(image.rgba.size());
  for (size_t i = 0; i < image.rgba.size(); ++i) {
    const float v = image.rgba[i];
    out[i] = static_cast<uint8_t>(std::lround(std::clamp(std::isfinite(v) ? v : 0.0f, 0.0f, 1.0f) * 255.0f));
  }
  return out;
}

// EncodePng as it was: libpng's simplified writer (zlib level 6, adaptive filters) on
// premultiplied RGBA.
absl::StatusOr<std::string> LegacyPng(const RenderImage& image) {
  const std::vector<uint8_t> rgba = LegacyRgba8(image);
  png_image p{};
  p.version = PNG_IMAGE_VERSION;
  p.width = static_cast<png_uint_32>(image.width);
  p.height = static_cast<png_uint_32>(image.height);
  p.format = PNG_FORMAT_RGBA;
  png_alloc_size_t size = 0;
  if (!png_image_write_to_memory(&p, nullptr, &size, 0, rgba.data(), 0, nullptr)) {
    return absl::InternalError(absl::StrCat("PNG encoding failed: ", p.message));
  }
  std::string out(size, '\0');
  if (!png_image_write_to_memory(&p, out.data(), &size, 0, rgba.data(), 0, nullptr)) {
    return absl::InternalError(absl::StrCat("PNG encoding failed: ", p.message));
  }
  out.resize(size);
  return out;
}

// EncodeJpeg as it was: a second RGB copy, jpeg_set_defaults (the accurate DCT, 4:2:0).
absl::StatusOr<std::string> LegacyJpeg(const RenderImage& image, int quality) {
  const std::vector<uint8_t> rgba = LegacyRgba8(image);
  std::vector<uint8_t> rgb(static_cast<size_t>(image.width) * image.height * 3);
  for (size_t i = 0, n = rgb.size() / 3; i < n; ++i) {
    rgb[3 * i] = rgba[4 * i];
    rgb[3 * i + 1] = rgba[4 * i + 1];
    rgb[3 * i + 2] = rgba[4 * i + 2];
  }
  jpeg_compress_struct c{};
  jpeg_error_mgr err{};
  c.err = jpeg_std_error(&err);  // the bench's images are valid: libjpeg's exit on error is kept
  unsigned char* mem = nullptr;
  unsigned long mem_size = 0;
  jpeg_create_compress(&c);
  jpeg_mem_dest(&c, &mem, &mem_size);
  c.image_width = static_cast<JDIMENSION>(image.width);
  c.image_height = static_cast<JDIMENSION>(image.height);
  c.input_components = 3;
  c.in_color_space = JCS_RGB;
  jpeg_set_defaults(&c);
  jpeg_set_quality(&c, quality, TRUE);
  jpeg_start_compress(&c, TRUE);
  while (c.next_scanline < c.image_height) {
    JSAMPROW row = &rgb[static_cast<size_t>(c.next_scanline) * image.width * 3];
    jpeg_write_scanlines(&c, &row, 1);
  }
  jpeg_finish_compress(&c);
  std::string out(reinterpret_cast<char*>(mem), mem_size);
  jpeg_destroy_compress(&c);
  std::free(mem);
  return out;
}

// ---- Frames ---------------------------------------------------------------------------------

// A lit sphere with a soft rim, colour bands and seeded noise, premultiplied, transparent
// around it: what a DVR frame looks like to a codec, with a known seed.
RenderImage SyntheticFrame(int n) {
  RenderImage img;
  img.width = img.height = n;
  img.rgba.resize(static_cast<size_t>(n) * n * 4);
  std::mt19937 rng(19);
  std::uniform_real_distribution<float> noise(-0.04f, 0.04f);
  for (int y = 0; y < n; ++y) {
    for (int x = 0; x < n; ++x) {
      const float u = (x + 0.5f) / n * 2 - 1, v = (y + 0.5f) / n * 2 - 1;
      const float r = std::sqrt(u * u + v * v);
      float* p = &img.rgba[(static_cast<size_t>(y) * n + x) * 4];
      const float a = std::clamp((0.8f - r) / 0.06f, 0.0f, 1.0f) * (0.75f + 0.25f * std::cos(9 * u + 5 * v));
      if (a <= 0) continue;
      const float z = std::sqrt(std::max(0.0f, 0.64f - r * r)) / 0.8f;
      const float shade = std::clamp(0.25f + 0.75f * (0.5f * z - 0.4f * u - 0.5f * v), 0.0f, 1.0f);
      const float band = 0.5f + 0.5f * std::sin(40 * r);
      const float c[3] = {std::clamp(shade * (0.85f + 0.1f * band) + noise(rng), 0.0f, 1.0f),
                          std::clamp(shade * (0.45f + 0.3f * band) + noise(rng), 0.0f, 1.0f),
                          std::clamp(shade * 0.35f + noise(rng), 0.0f, 1.0f)};
      for (int k = 0; k < 3; ++k) p[k] = c[k] * a;
      p[3] = a;
    }
  }
  return img;
}

// ---- Measuring ------------------------------------------------------------------------------

struct Timed {
  double ms_median = 0, ms_min = 0;
  std::string bytes;
};

absl::StatusOr<Timed> Time(int runs, const std::function<absl::StatusOr<std::string>()>& encode) {
  VOXCAST_ASSIGN_OR_RETURN(std::string warm, encode());  // first touch of the library's tables
  std::vector<double> ms;
  Timed t;
  for (int i = 0; i < runs; ++i) {
    const auto t0 = Clock::now();
    VOXCAST_ASSIGN_OR_RETURN(t.bytes, encode());
    ms.push_back(std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
  }
  std::sort(ms.begin(), ms.end());
  t.ms_median = ms[ms.size() / 2];
  t.ms_min = ms.front();
  return t;
}

nlohmann::json Db(double psnr) { return std::isfinite(psnr) ? nlohmann::json(psnr) : nlohmann::json("inf"); }

struct Frame {
  std::string name, dataset;
  RenderImage image;
  std::vector<uint8_t> over_black;  // RGB over black as RGBA (A = 255): the lossy codecs' source
  std::vector<uint8_t> straight;    // straight RGBA: the transparent lossless source
  std::vector<uint8_t> legacy;      // premultiplied RGBA as the old path made it
};

Frame MakeFrame(std::string name, std::string dataset, RenderImage image) {
  Frame f{std::move(name), std::move(dataset), std::move(image), {}, {}, {}};
  const size_t n = static_cast<size_t>(f.image.width) * f.image.height;
  std::vector<uint8_t> rgb(n * 3);
  ToRgb8Over(f.image, 0, 0, 0, rgb.data());
  f.over_black.resize(n * 4);
  for (size_t i = 0; i < n; ++i) {
    for (int k = 0; k < 3; ++k) f.over_black[4 * i + k] = rgb[3 * i + k];
    f.over_black[4 * i + 3] = 255;
  }
  f.straight.resize(n * 4);
  ToStraightRgba8(f.image, f.straight.data());
  f.legacy = LegacyRgba8(f.image);
  return f;
}

// 8-bit RGBA of straight (or opaque) colour, shown over black: C * A / 255, rounded.
std::vector<uint8_t> OverBlack(const std::vector<uint8_t>& rgba) {
  std::vector<uint8_t> out(rgba.size());
  for (size_t i = 0; i < rgba.size(); i += 4) {
    for (int k = 0; k < 3; ++k) out[i + k] = static_cast<uint8_t>((rgba[i + k] * rgba[i + 3] + 127) / 255);
    out[i + 3] = 255;
  }
  return out;
}

class Bench {
 public:
  explicit Bench(int runs) : runs_(runs) {}

  // Encodes, decodes with `decode`, compares with `source` (colour PSNR; alpha exactness
  // where the source has alpha of its own), prints one line.
  absl::Status Case(const Frame& f, nlohmann::json fields, const std::vector<uint8_t>& source,
                    const std::function<absl::StatusOr<std::string>()>& encode,
                    const std::function<absl::StatusOr<Rgba8Image>(absl::string_view)>& decode) {
    VOXCAST_ASSIGN_OR_RETURN(Timed t, Time(runs_, encode));
    VOXCAST_ASSIGN_OR_RETURN(Rgba8Image back, decode(t.bytes));
    if (back.width != f.image.width || back.height != f.image.height) {
      return absl::InternalError(absl::StrCat(fields.dump(), ": decoded ", back.width, "x", back.height));
    }
    bool alpha_exact = true, exact = source == back.rgba;
    for (size_t i = 3; i < source.size(); i += 4) alpha_exact &= source[i] == back.rgba[i];
    // Colour as it shows over black (straight colour x alpha, rounded): where alpha is small
    // its colour hardly shows, and an unweighted PSNR of straight colour would count it full.
    const std::vector<uint8_t> a = OverBlack(source), b = OverBlack(back.rgba);
    ImageView ref{f.image.width, f.image.height, 4, a};
    ImageView test{back.width, back.height, 4, b};
    VOXCAST_ASSIGN_OR_RETURN(ImageError err, CompareImages(ref, test));
    nlohmann::json j = {{"kind", "frame_codec"},  {"frame", f.name},      {"dataset", f.dataset},
                        {"width", f.image.width}, {"height", f.image.height}, {"runs", runs_},
                        {"ms", t.ms_median},      {"ms_min", t.ms_min},   {"bytes", t.bytes.size()},
                        {"psnr_db", Db(err.psnr_db)}, {"max_abs_err", err.max_abs_err}, {"alpha_exact", alpha_exact},
                        {"exact", exact}};
    j.update(fields);
    std::cout << j.dump() << std::endl;
    return absl::OkStatus();
  }

  // The float-to-8-bit conversions alone.
  void Conversions(const Frame& f) {
    const size_t n = static_cast<size_t>(f.image.width) * f.image.height;
    std::vector<uint8_t> buf(n * 4);
    auto line = [&](const char* what, const std::function<void()>& run) {
      std::vector<double> ms;
      run();
      for (int i = 0; i < runs_; ++i) {
        const auto t0 = Clock::now();
        run();
        ms.push_back(std::chrono::duration<double, std::milli>(Clock::now() - t0).count());
      }
      std::sort(ms.begin(), ms.end());
      std::cout << nlohmann::json{{"kind", "frame_conversion"}, {"frame", f.name},         {"width", f.image.width},
                                  {"height", f.image.height},   {"conversion", what},      {"runs", runs_},
                                  {"ms", ms[ms.size() / 2]},    {"ms_min", ms.front()}}
                       .dump()
                << std::endl;
    };
    line("before: ToRgba8 (lround)", [&] { buf = LegacyRgba8(f.image); });
    line("ToRgba8", [&] { buf = f.image.ToRgba8(); });
    line("ToRgb8Over", [&] { ToRgb8Over(f.image, 0, 0, 0, buf.data()); });
    line("ToStraightRgba8", [&] { ToStraightRgba8(f.image, buf.data()); });
  }

 private:
  int runs_;
};

absl::Status BenchFrame(Bench& b, const Frame& f) {
  b.Conversions(f);
  const RenderImage& img = f.image;
  const FrameBackground black, transparent{.transparent = true};
  // Before: the engine's default quality (85) through the old path; PNG as it was.
  VOXCAST_RETURN_IF_ERROR(b.Case(f, {{"codec", "jpeg"}, {"setting", "before"}, {"quality", 85}, {"dct", "islow"},
                                     {"subsampling", "4:2:0"}, {"background", "#000000"}},
                                 f.over_black, [&] { return LegacyJpeg(img, 85); }, DecodeJpeg));
  VOXCAST_RETURN_IF_ERROR(b.Case(f, {{"codec", "png"}, {"setting", "before"}, {"level", 6}, {"filter", "adaptive"},
                                     {"background", "premultiplied RGBA"}},
                                 f.legacy, [&] { return LegacyPng(img); }, DecodePng));
  // JPEG: quality x DCT x chroma subsampling (optimised Huffman tables once, at 85).
  for (int q : {50, 75, 85, 90, 95}) {
    for (bool fast : {true, false}) {
      for (bool sub : {true, false}) {
        const JpegSettings s{.quality = q, .fast_dct = fast, .subsample = sub, .optimize = false};
        const JpegSettings chosen = JpegSettingsFor(q);
        VOXCAST_RETURN_IF_ERROR(b.Case(
            f, {{"codec", "jpeg"}, {"setting", chosen.fast_dct == fast && chosen.subsample == sub ? "after" : "candidate"},
                {"quality", q}, {"dct", fast ? "ifast" : "islow"}, {"subsampling", sub ? "4:2:0" : "4:4:4"},
                {"background", "#000000"}},
            f.over_black, [&] { return EncodeJpeg(img, s, black); }, DecodeJpeg));
      }
    }
  }
  VOXCAST_RETURN_IF_ERROR(b.Case(f, {{"codec", "jpeg"}, {"setting", "candidate"}, {"quality", 85}, {"dct", "ifast"},
                                     {"subsampling", "4:2:0"}, {"optimize", true}, {"background", "#000000"}},
                                 f.over_black,
                                 [&] { return EncodeJpeg(img, JpegSettings{85, true, true, true}, black); }, DecodeJpeg));
  // PNG, opaque over black: zlib level x filter (and zlib's RLE strategy at level 1).
  const char* filters[] = {"none", "sub", "up", "average", "paeth"};
  const PngSettings chosen_png;
  for (int level : {1, 2, 3, 6}) {
    for (int filter : {0, 1, 2, 4, kPngFilterAdaptive}) {
      const PngSettings s{.level = level, .filter = filter, .rle = false};
      const bool chosen = level == chosen_png.level && filter == chosen_png.filter && !chosen_png.rle;
      VOXCAST_RETURN_IF_ERROR(b.Case(
          f, {{"codec", "png"}, {"setting", chosen ? "after" : "candidate"}, {"level", level},
              {"filter", filter < 0 ? "adaptive" : filters[filter]}, {"strategy", "default"}, {"background", "#000000"}},
          f.over_black, [&] { return EncodePng(img, s, black); }, DecodePng));
    }
  }
  // zlib's RLE strategy (distance-1 matches only; the level then changes nothing but 0).
  for (int filter : {0, 1, 2, 4, kPngFilterAdaptive}) {
    const PngSettings s{.level = 1, .filter = filter, .rle = true};
    const bool chosen = 1 == chosen_png.level && filter == chosen_png.filter && chosen_png.rle;
    VOXCAST_RETURN_IF_ERROR(b.Case(f, {{"codec", "png"}, {"setting", chosen ? "after" : "candidate"}, {"level", 1},
                                       {"filter", filter < 0 ? "adaptive" : filters[filter]}, {"strategy", "rle"},
                                       {"background", "#000000"}},
                                   f.over_black, [&] { return EncodePng(img, s, black); }, DecodePng));
  }
  // PNG with straight alpha (background transparent): the filters at level 1, both strategies.
  for (bool rle : {false, true}) {
    for (int filter : {0, 1, 2, kPngFilterAdaptive}) {
      const PngSettings s{.level = 1, .filter = filter, .rle = rle};
      const bool chosen = 1 == chosen_png.level && filter == chosen_png.filter && rle == chosen_png.rle;
      VOXCAST_RETURN_IF_ERROR(b.Case(
          f, {{"codec", "png"}, {"setting", chosen ? "after" : "candidate"}, {"level", 1},
              {"filter", filter < 0 ? "adaptive" : filters[filter]}, {"strategy", rle ? "rle" : "default"},
              {"background", "transparent"}},
          f.straight, [&] { return EncodePng(img, s, transparent); }, DecodePng));
    }
  }
  // WebP: lossy quality x method; lossless at levels 0, 1, 3; both over black and transparent.
  const WebpSettings chosen_lossy = WebpSettingsFor(85, false), chosen_lossless = WebpSettingsFor(85, true);
  for (int q : {75, 85, 90}) {
    for (int method : {0, 2, 4}) {
      const WebpSettings s{.quality = q, .lossless = false, .effort = method};
      VOXCAST_RETURN_IF_ERROR(b.Case(
          f, {{"codec", "webp"}, {"setting", method == chosen_lossy.effort ? "after" : "candidate"}, {"quality", q},
              {"lossless", false}, {"method", method}, {"background", "#000000"}},
          f.over_black, [&] { return EncodeWebp(img, s, black); }, DecodeWebp));
    }
  }
  {
    const WebpSettings s = WebpSettingsFor(85, false);
    VOXCAST_RETURN_IF_ERROR(b.Case(f, {{"codec", "webp"}, {"setting", "after"}, {"quality", 85}, {"lossless", false},
                                       {"method", s.effort}, {"background", "transparent"}},
                                   f.straight, [&] { return EncodeWebp(img, s, transparent); }, DecodeWebp));
  }
  for (int level : {0, 1, 3}) {
    const WebpSettings s{.quality = 85, .lossless = true, .effort = level};
    for (const FrameBackground& bg : {black, transparent}) {
      VOXCAST_RETURN_IF_ERROR(b.Case(
          f, {{"codec", "webp"}, {"setting", level == chosen_lossless.effort ? "after" : "candidate"}, {"lossless", true},
              {"level", level}, {"background", FrameBackgroundName(bg)}},
          bg.transparent ? f.straight : f.over_black, [&] { return EncodeWebp(img, s, bg); }, DecodeWebp));
    }
  }
  return absl::OkStatus();
}

}  // namespace

int RunFrameCodecBench(const CliArgs& args) {
  auto fail = [](const absl::Status& s) {
    std::cerr << "voxcast-server: bench frame-codec: " << s.message() << "\n";
    return 1;
  };
  int size = 512, runs = 15;
  if (args.options.count("size") && (!absl::SimpleAtoi(args.Get("size"), &size) || size < 16 || size > 4096)) {
    return fail(absl::InvalidArgumentError("--size must be 16..4096"));
  }
  if (args.options.count("runs") && (!absl::SimpleAtoi(args.Get("runs"), &runs) || runs < 1 || runs > 1000)) {
    return fail(absl::InvalidArgumentError("--runs must be 1..1000"));
  }
  const std::vector<std::string> which = absl::StrSplit(args.Get("frames", "chest,synthetic"), ',', absl::SkipEmpty());
  Bench bench(runs);
  for (const std::string& name : which) {
    if (name == "synthetic") {
      const Frame f = MakeFrame("synthetic", "seeded sphere (seed 19)", SyntheticFrame(size));
      if (auto s = BenchFrame(bench, f); !s.ok()) return fail(s);
    } else if (name == "chest") {
      const std::string input = args.Get("input", "../shared/data/ct_chest_lidc0314/dicom");
      auto study = LoadStudy(input);
      if (!study.ok()) {
        // No data here: the synthetic frame still runs; the line says why the real one did not.
        std::cout << nlohmann::json{{"kind", "frame_codec"}, {"frame", "chest_ct_dvr"}, {"dataset", input},
                                    {"skipped", absl::StrCat("the chest CT could not be read: ", study.status().message())}}
                         .dump()
                  << std::endl;
        continue;
      }
      CliArgs view;
      view.options = {{"mode", "dvr"}, {"size", absl::StrCat(size, "x", size)}};
      auto req = RenderRequestFromArgs(view, *study);
      if (!req.ok()) return fail(req.status());
      CpuRayCaster cpu;
      StudyBrickSource bricks(*study);
      auto image = cpu.Render(*study, bricks, *req);
      if (!image.ok()) return fail(image.status());
      const Frame f = MakeFrame("chest_ct_dvr", input, *std::move(image));
      if (auto s = BenchFrame(bench, f); !s.ok()) return fail(s);
    } else {
      return fail(absl::InvalidArgumentError(absl::StrCat("--frames entry '", name, "': use chest or synthetic")));
    }
  }
  return 0;
}

}  // namespace voxcast
