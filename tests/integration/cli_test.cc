// The real binaries: `voxcast info`'s JSON and error contract, `voxcast-server ingest`, and
// the gRPC server on 127.0.0.1 answering the client.
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <random>
#include <sstream>
#include <thread>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <zlib.h>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "common/base/version.h"
#include "common/volume/nrrd.h"
#include "server/render/image_io.h"
#include "server/render/render_backend.h"
#include "tests/testing/dicom_writer.h"
#include "tests/testing/fake_s3.h"
#include "tests/testing/phantoms.h"
#include "tests/testing/server_process.h"
#include "tests/testing/test_data.h"

namespace voxcast {
namespace {

using testing::BinaryPath;
using testing::MakeTempDir;
using testing::ReadBytes;
using testing::RunCommand;
using testing::RunResult;
using testing::ShellQuote;
using testing::SpawnProcess;

int Lines(const std::string& s) {
  int n = 0;
  for (char c : s) n += c == '\n';
  return n;
}

void ExpectOneLineError(const RunResult& r, const std::string& mention) {
  EXPECT_EQ(r.exit_code, 1) << r.err;
  EXPECT_EQ(Lines(r.err), 1) << r.err;
  EXPECT_TRUE(absl::StrContains(r.err, mention)) << r.err;
  EXPECT_TRUE(r.out.empty()) << r.out;
}

// A usage error: exit 2, the message naming `mention`, then the hint to the command's usage.
void ExpectUsageError(const RunResult& r, const std::string& mention, const std::string& command = "") {
  EXPECT_EQ(r.exit_code, 2) << r.err;
  EXPECT_EQ(Lines(r.err), 2) << r.err;
  const std::string first = r.err.substr(0, r.err.find('\n'));
  EXPECT_TRUE(absl::StrContains(first, mention)) << r.err;
  EXPECT_TRUE(absl::StrContains(r.err, "\nsee: voxcast")) << r.err;
  if (!command.empty()) EXPECT_TRUE(absl::StrContains(r.err, " " + command + " --help\n")) << r.err;
  EXPECT_TRUE(r.out.empty()) << r.out;
}

TEST(VoxcastInfo, ChestCtJsonMatchesTheContract) {
  VOXCAST_REQUIRE_SHARED_DATA(data);
  RunResult r = RunCommand(ShellQuote(BinaryPath("voxcast")) + " info " + ShellQuote(data + "/ct_chest_lidc0314/dicom"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  auto j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["dims"], nlohmann::json({512, 512, 128, 1}));
  EXPECT_NEAR(j["spacing"][0].get<double>(), 0.78125, 1e-9);
  EXPECT_NEAR(j["spacing"][2].get<double>(), 1.0, 1e-6);
  EXPECT_EQ(j["dtype"], "u16");
  EXPECT_EQ(j["bits_stored"], 12);
  EXPECT_EQ(j["min"], 0);
  EXPECT_EQ(j["max"], 2766);
  EXPECT_EQ(j["modality"], "CT");
  EXPECT_EQ(j["rescaled_min"], -1000);
}

TEST(VoxcastInfo, FourDSeriesReportsT) {
  VOXCAST_REQUIRE_SHARED_DATA(data);
  RunResult r = RunCommand(ShellQuote(BinaryPath("voxcast")) + " info " + ShellQuote(data + "/mr_fmri4d_ge_epi/dicom"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(nlohmann::json::parse(r.out)["dims"], nlohmann::json({64, 64, 8, 16}));
}

TEST(VoxcastInfo, MissingPathIsOneLineNamingIt) {
  ExpectOneLineError(RunCommand(ShellQuote(BinaryPath("voxcast")) + " info /nonexistent/scan.nii"), "/nonexistent/scan.nii");
}

TEST(VoxcastInfo, RandomBytesAreOneLineNamingTheFile) {
  const std::string path = MakeTempDir("cli") + "/noise.bin";
  std::mt19937 rng(3);
  std::string junk(5000, '\0');
  for (char& c : junk) c = static_cast<char>(rng());
  std::ofstream(path, std::ios::binary) << junk;
  ExpectOneLineError(RunCommand(ShellQuote(BinaryPath("voxcast")) + " info " + ShellQuote(path)), "noise.bin");
}

TEST(VoxcastInfo, TruncatedNrrdIsOneLineNamingTheFile) {
  const std::string path = MakeTempDir("cli") + "/cut.nrrd";
  std::ofstream(path, std::ios::binary) << "NRRD0004\ntype: short\ndimension: 3\nsizes: 64 64 64\n"
                                           "endian: little\nencoding: raw\n\n"
                                        << std::string(1000, 'x');
  ExpectOneLineError(RunCommand(ShellQuote(BinaryPath("voxcast")) + " info " + ShellQuote(path)), "cut.nrrd");
}

TEST(VoxcastInfo, SeriesWithAMissingSliceIsOneLine) {
  const std::string dir = MakeTempDir("cli");
  for (int k = 0; k < 5; ++k) {
    if (k == 2) continue;
    testing::SyntheticSlice s;
    s.pixels.assign(16, k);
    s.position = {0, 0, 1.0 * k};
    ASSERT_TRUE(testing::WriteDicomSlice(s, absl::StrCat(dir, "/", k, ".dcm")).ok());
  }
  ExpectOneLineError(RunCommand(ShellQuote(BinaryPath("voxcast")) + " info " + ShellQuote(dir)), "missing slice");
}

TEST(VoxcastInfo, UnknownOptionIsAUsageError) {
  RunResult r = RunCommand(ShellQuote(BinaryPath("voxcast")) + " info --bogus x");
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_TRUE(absl::StrContains(r.err, "--bogus"));
}

TEST(VoxcastServerIngest, WritesNrrdThatInfoReadsBack) {
  VOXCAST_REQUIRE_SHARED_DATA(data);
  const std::string out = MakeTempDir("cli") + "/epi.nrrd";
  RunResult r = RunCommand(ShellQuote(BinaryPath("voxcast-server")) + " ingest " + ShellQuote(data + "/mr_epi4d_ge_brain/dicom") +
                    " --out " + ShellQuote(out));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  auto ingest = nlohmann::json::parse(r.out);
  RunResult info = RunCommand(ShellQuote(BinaryPath("voxcast")) + " info " + ShellQuote(out));
  ASSERT_EQ(info.exit_code, 0) << info.err;
  auto j = nlohmann::json::parse(info.out);
  for (const char* key : {"dims", "spacing", "dtype", "min", "max", "modality", "bits_stored", "frame_times_s"}) {
    EXPECT_EQ(j[key], ingest[key]) << key;
  }
}

TEST(VoxcastServerEncode, EswRoundTripThroughEncodeInfoAndDecode) {
  VOXCAST_REQUIRE_SHARED_DATA(data);
  const std::string dir = MakeTempDir("esw");
  const std::string input = data + "/mr_epi4d_ge_brain/dicom";
  RunResult r = RunCommand(ShellQuote(BinaryPath("voxcast-server")) + " encode --codec esw " + ShellQuote(input) + " " +
                           ShellQuote(dir + "/epi.esw") + " --gop 2 --search ntss --codebook-bits 8");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  auto enc = nlohmann::json::parse(r.out);
  EXPECT_GT(enc["cr"].get<double>(), 1.5);
  EXPECT_EQ(enc["frames"].size(), 3u);
  EXPECT_EQ(enc["frames"][1]["kind"], "predicted");
  EXPECT_EQ(enc["frames"][2]["kind"], "key");
  RunResult info = RunCommand(ShellQuote(BinaryPath("voxcast")) + " info " + ShellQuote(dir + "/epi.esw"));
  ASSERT_EQ(info.exit_code, 0) << info.err;
  auto j = nlohmann::json::parse(info.out);
  RunResult src = RunCommand(ShellQuote(BinaryPath("voxcast")) + " info " + ShellQuote(input));
  auto k = nlohmann::json::parse(src.out);
  for (const char* key : {"dims", "spacing", "dtype", "min", "max", "modality", "bits_stored"}) {
    EXPECT_EQ(j[key], k[key]) << key;
  }
  EXPECT_EQ(j["format"], "esw");
  // One frame, and a region of it, decode to NRRD files that info reads back.
  RunResult dec = RunCommand(ShellQuote(BinaryPath("voxcast")) + " decode " + ShellQuote(dir + "/epi.esw") + " " +
                             ShellQuote(dir + "/f1.nrrd") + " --frame 1 --region 8,8,2,40,48,10");
  ASSERT_EQ(dec.exit_code, 0) << dec.err;
  auto d = nlohmann::json::parse(dec.out);
  EXPECT_EQ(d["dims"], nlohmann::json({32, 40, 8, 1}));
  EXPECT_LT(d["bytes_read"].get<int64_t>(), d["file_bytes"].get<int64_t>());
  RunResult back = RunCommand(ShellQuote(BinaryPath("voxcast")) + " info " + ShellQuote(dir + "/f1.nrrd"));
  ASSERT_EQ(back.exit_code, 0) << back.err;
  EXPECT_EQ(nlohmann::json::parse(back.out)["dims"], nlohmann::json({32, 40, 8, 1}));
  // Bad input: a truncated file and a region outside the frame are one-line errors.
  const std::string bytes = testing::ReadBytes(dir + "/epi.esw");
  testing::WriteBytes(dir + "/cut.esw", bytes.substr(0, bytes.size() / 2));
  ExpectOneLineError(RunCommand(ShellQuote(BinaryPath("voxcast")) + " decode " + ShellQuote(dir + "/cut.esw") + " " +
                                ShellQuote(dir + "/x.nrrd")),
                     "cut.esw");
  ExpectOneLineError(RunCommand(ShellQuote(BinaryPath("voxcast")) + " decode " + ShellQuote(dir + "/epi.esw") + " " +
                                ShellQuote(dir + "/x.nrrd") + " --region 0,0,0,65,64,15"),
                     "outside");
  ExpectUsageError(RunCommand(ShellQuote(BinaryPath("voxcast-server")) + " encode --codec esw " + ShellQuote(input) + " " +
                              ShellQuote(dir + "/y.esw") + " --search diamond"),
                   "diamond", "encode");
}

TEST(VoxcastServerEncode, KeyBlockRoundTripThroughEncodeInfoDecodeAndCompare) {
  VOXCAST_REQUIRE_SHARED_DATA(data);
  const std::string dir = MakeTempDir("kbk");
  const std::string input = data + "/mr_asl4d_philips_3dpcasl/dicom";
  RunResult r = RunCommand(ShellQuote(BinaryPath("voxcast-server")) + " encode --codec keyblock " + ShellQuote(input) + " " +
                           ShellQuote(dir + "/asl.kbk") + " --block 8x8x7 --dthres 0.15 --gof 8");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  auto enc = nlohmann::json::parse(r.out);
  EXPECT_GT(enc["space_savings"].get<double>(), 0.8);
  EXPECT_LT(enc["keyblocks"].get<int64_t>(), enc["blocks"].get<int64_t>());
  RunResult info = RunCommand(ShellQuote(BinaryPath("voxcast")) + " info " + ShellQuote(dir + "/asl.kbk"));
  ASSERT_EQ(info.exit_code, 0) << info.err;
  auto j = nlohmann::json::parse(info.out);
  EXPECT_EQ(j["format"], "keyblock");
  EXPECT_EQ(j["dims"], nlohmann::json({80, 80, 14, 16}));
  EXPECT_EQ(j["groups_of_frames"], 2);
  RunResult dec = RunCommand(ShellQuote(BinaryPath("voxcast")) + " decode " + ShellQuote(dir + "/asl.kbk") + " " +
                             ShellQuote(dir + "/f9.nrrd") + " --frame 9 --region 10,20,0,50,60,14");
  ASSERT_EQ(dec.exit_code, 0) << dec.err;
  EXPECT_EQ(nlohmann::json::parse(dec.out)["dims"], nlohmann::json({40, 40, 14, 1}));
  RunResult cmp = RunCommand(ShellQuote(BinaryPath("voxcast")) + " compare " + ShellQuote(input) + " " + ShellQuote(dir + "/asl.kbk"));
  ASSERT_EQ(cmp.exit_code, 0) << cmp.err;
  EXPECT_GT(nlohmann::json::parse(cmp.out)["psnr_range_db"].get<double>(), 40);
  ExpectUsageError(RunCommand(ShellQuote(BinaryPath("voxcast-server")) + " encode --codec keyblock " + ShellQuote(input) + " " +
                              ShellQuote(dir + "/x.kbk") + " --block 8x8"),
                   "--block", "encode");
  const std::string bytes = testing::ReadBytes(dir + "/asl.kbk");
  testing::WriteBytes(dir + "/cut.kbk", bytes.substr(0, bytes.size() - 7));
  ExpectOneLineError(RunCommand(ShellQuote(BinaryPath("voxcast")) + " decode " + ShellQuote(dir + "/cut.kbk") + " " +
                                ShellQuote(dir + "/y.nrrd")),
                     "cut.kbk");
}

TEST(VoxcastServerRender, WritesAnImageAndReportsBricks) {
  VOXCAST_REQUIRE_SHARED_DATA(data);
  const std::string out = MakeTempDir("cli") + "/stent.png";
  RunResult r = RunCommand(ShellQuote(BinaryPath("voxcast-server")) + " render " + ShellQuote(data + "/cta_aorta_stent/stent.nhdr") +
                           " --backend cpu --mode mip --size 96x128 --out " + ShellQuote(out));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  auto j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["backend"], "cpu");
  EXPECT_EQ(j["width"], 96);
  EXPECT_EQ(j["bricks_total"], 4 * 4 * 8);
  const std::string png = ReadBytes(out);
  ASSERT_GT(png.size(), 8u);
  EXPECT_EQ(png.substr(1, 3), "PNG");
}

// --format, --quality, --lossless and --background-colour: WebP and a background colour on the
// local command line; a --format that contradicts --out, or a bad colour, is a usage error.
TEST(VoxcastServerRender, WebpAndABackgroundColour) {
  VOXCAST_REQUIRE_SHARED_DATA(data);
  const std::string dir = MakeTempDir("cli_webp");
  const std::string bin = ShellQuote(BinaryPath("voxcast-server")) + " render " +
                          ShellQuote(data + "/cta_aorta_stent/stent.nhdr") + " --backend cpu --mode mip --size 64x64";
  RunResult r = RunCommand(bin + " --quality 70 --out " + ShellQuote(dir + "/a.webp"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  std::string webp = ReadBytes(dir + "/a.webp");
  ASSERT_GT(webp.size(), 12u);
  EXPECT_EQ(webp.substr(0, 4), "RIFF");
  EXPECT_EQ(webp.substr(8, 4), "WEBP");
  r = RunCommand(bin + " --format webp --lossless --background-colour transparent --out " + ShellQuote(dir + "/b.webp"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(ReadBytes(dir + "/b.webp").substr(12, 4), "VP8L") << "lossless";
  r = RunCommand(bin + " --background-colour '#FFFFFF' --out " + ShellQuote(dir + "/c.png"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  auto png = ReadPng(dir + "/c.png");
  ASSERT_TRUE(png.ok()) << png.status();
  EXPECT_EQ(png->rgba[0], 255) << "the corner shows the white background";
  EXPECT_EQ(png->rgba[3], 255);
  ExpectUsageError(RunCommand(bin + " --format png --out " + ShellQuote(dir + "/d.jpg")), "--format png does not match",
                   "render");
  ExpectUsageError(RunCommand(bin + " --background teal --out " + ShellQuote(dir + "/d.png")), "--background", "render");
  ExpectUsageError(RunCommand(bin + " --background-colour teal --out " + ShellQuote(dir + "/d.png")), "--background-colour",
                   "render");
  ExpectUsageError(RunCommand(bin + " --lossless --out " + ShellQuote(dir + "/d.png")), "--lossless", "render");
  ExpectUsageError(RunCommand(bin + " --quality 0 --out " + ShellQuote(dir + "/d.jpg")), "--quality", "render");
  EXPECT_FALSE(std::filesystem::exists(dir + "/d.png"));
}

TEST(VoxcastServerRender, BadFlagsAreOneLineErrors) {
  VOXCAST_REQUIRE_SHARED_DATA(data);
  const std::string bin = ShellQuote(BinaryPath("voxcast-server")) + " render ";
  const std::string out = " --out " + ShellQuote(MakeTempDir("cli") + "/x.png");
  ExpectOneLineError(RunCommand(bin + ShellQuote(data + "/cta_aorta_stent/stent.nhdr") + " --tf no-such-preset" + out),
                     "no-such-preset");
  ExpectOneLineError(RunCommand(bin + ShellQuote(data + "/mr_epi4d_ge_brain/dicom") + " --frame 3" + out), "--frame 3");
  ExpectOneLineError(RunCommand(bin + ShellQuote(data + "/cta_aorta_stent/stent.nhdr") + " --crop 0,0,0,500,5,5" + out),
                     "crop box");
  ExpectUsageError(RunCommand(bin + ShellQuote(data + "/cta_aorta_stent/stent.nhdr") + " --backend vulkan" + out), "vulkan",
                   "render");
  // The view is checked before the input is read: a missing input is not what is reported.
  ExpectUsageError(RunCommand(bin + "/no/such/input.nrrd --size 512" + out), "--size", "render");
  ExpectUsageError(RunCommand(bin + "/no/such/input.nrrd --step 1e-9" + out), "--step", "render");
  ExpectUsageError(RunCommand(bin + "/no/such/input.nrrd --crop 9,0,0,1,5,5" + out), "--crop", "render");
}

// A local render says what it read (docs/design.md): an original, or an .esw or .kbk file,
// which is lossy (an ESW coded under --max-error E says its bound; nothing measured) and gets
// the amber LOSSY label unless --no-lossy-label; the edges' patient directions and the pixel
// size come with every frame, and the --burn-* flags burn them in.
TEST(VoxcastServerRender, AnEncodedInputIsLossyAndLabelled) {
  const std::string dir = MakeTempDir("cli_lossy");
  Study s = testing::BlobPhantom<uint16_t>({40, 36, 24, 1}, VoxelType::kU16, 12, 0, 3000, 5);
  s.modality = "CT";
  s.rescale_intercept = -1000;
  ASSERT_TRUE(WriteNrrd(s, dir + "/p.nrrd").ok());
  const std::string server = ShellQuote(BinaryPath("voxcast-server"));
  for (const std::string& enc : {std::string(" --codec esw ") + ShellQuote(dir + "/p.nrrd") + " " + ShellQuote(dir + "/p.esw"),
                                 " --codec esw " + ShellQuote(dir + "/p.nrrd") + " " + ShellQuote(dir + "/bound.esw") +
                                     " --max-error 3",
                                 " --codec keyblock " + ShellQuote(dir + "/p.nrrd") + " " + ShellQuote(dir + "/p.kbk")}) {
    RunResult r = RunCommand(server + " encode" + enc);
    ASSERT_EQ(r.exit_code, 0) << r.err;
  }
  auto render = [&](const std::string& input, const std::string& flags, const std::string& out) {
    RunResult r = RunCommand(server + " render " + ShellQuote(dir + "/" + input) + " --backend cpu --mode mip --size 128x96" +
                             flags + " --out " + ShellQuote(dir + "/" + out));
    EXPECT_EQ(r.exit_code, 0) << r.err;
    return r.exit_code == 0 ? nlohmann::json::parse(r.out) : nlohmann::json::object();
  };
  nlohmann::json j = render("p.nrrd", "", "o.png");
  EXPECT_EQ(j["source"], "original");
  EXPECT_EQ(j["lossy"], false);
  EXPECT_EQ(j["source_label"], "ORIGINAL");
  EXPECT_EQ(j["edges"], nlohmann::json({{"left", "R"}, {"right", "L"}, {"top", "S"}, {"bottom", "I"}}));
  EXPECT_GT(j["mm_per_pixel"].get<double>(), 0);
  j = render("p.esw", "", "e.png");
  EXPECT_EQ(j["source"], "esw");
  EXPECT_EQ(j["lossy"], true);
  // The default coding bounds every voxel's error (1/16 of the range): the file says so.
  EXPECT_TRUE(absl::StartsWith(j["source_label"].get<std::string>(), "LOSSY ESW max err <= ")) << j;
  EXPECT_FALSE(j.contains("max_abs_err")) << "a file holds no measured error";
  EXPECT_GT(j.value("max_abs_err_bound", 0.0), 0) << j;
  j = render("bound.esw", "", "b.png");
  EXPECT_EQ(j["lossy"], true);
  EXPECT_EQ(j["max_abs_err_bound"], 3);
  EXPECT_EQ(j["source_label"], "LOSSY ESW max err <= 3 HU");
  j = render("p.kbk", "", "k.png");
  EXPECT_EQ(j["source"], "keyblock");
  EXPECT_EQ(j["lossy"], true);
  // The label is burned into the top of the frame; switched off, the frame is as rendered.
  render("p.esw", " --no-lossy-label", "e_plain.png");
  const Rgba8Image labelled = ReadPng(dir + "/e.png").value(), plain = ReadPng(dir + "/e_plain.png").value();
  int changed = 0, below = 0;
  for (size_t i = 0; i < plain.rgba.size(); ++i) {
    if (plain.rgba[i] == labelled.rgba[i]) continue;
    ++changed;
    below += i / 4 / 128 >= 96 / 4;
  }
  EXPECT_GT(changed, 50);
  EXPECT_EQ(below, 0) << "pixels below the label's line changed";
  render("p.nrrd", " --burn-orientation --burn-scale --burn-source", "o_all.png");
  EXPECT_NE(ReadPng(dir + "/o_all.png")->rgba, ReadPng(dir + "/o.png")->rgba);
  // Commands that write no frame of their own take no burn-in flags.
  ExpectUsageError(RunCommand(server + " bench render --json --burn-scale"), "--burn-scale", "bench render");
}

using testing::ServerProcess;

TEST(VoxcastServer, ServesServerInfoOnLoopbackAndStopsCleanly) {
  ServerProcess server;
  ASSERT_GT(server.port(), 0);
  RunResult r = RunCommand(ShellQuote(BinaryPath("voxcast")) + " --server 127.0.0.1:" + std::to_string(server.port()) +
                    " server-info");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  auto j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["version"], "0.1.0");
  EXPECT_NE(std::find(j["input_formats"].begin(), j["input_formats"].end(), "dicom"), j["input_formats"].end());
  // Which backend a render gets by default and what draws for it; never a software
  // rasterizer unless named (on this machine: the CPU ray caster over Mesa's llvmpipe).
  ASSERT_TRUE(j["render_backend"].is_string() && j["renderer"].is_string()) << r.out;
  EXPECT_FALSE(j["render_backend"].get<std::string>().empty()) << r.out;
  EXPECT_FALSE(IsSoftwareRasterizer(j["renderer"].get<std::string>())) << r.out;
  // What a frame at rest that names no codec is drawn from (serve --full-quality-source).
  EXPECT_EQ(j["full_quality_source"], "original") << r.out;
  EXPECT_EQ(server.Stop(), 0);
  ServerProcess best({"--full-quality-source", "best-encoding"});
  ASSERT_GT(best.port(), 0);
  r = RunCommand(ShellQuote(BinaryPath("voxcast")) + " --server 127.0.0.1:" + std::to_string(best.port()) + " server-info");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(nlohmann::json::parse(r.out)["full_quality_source"], "best-encoding") << r.out;
  EXPECT_EQ(best.Stop(), 0);
}

// The thin client against the real server: ingest, encode jobs, fetch with local decode,
// renders, playback, delete.
TEST(VoxcastClient, IngestEncodeFetchRenderPlayDelete) {
  const std::string logdir = MakeTempDir("serverlog");
  const std::string dir = MakeTempDir("client");
  ServerProcess server({"--metrics-listen", "127.0.0.1:0", "--log", logdir + "/access.log", "--ingest-root", dir});
  ASSERT_GT(server.port(), 0);
  // A 4-D phantom: a blob moving along x over a noisy background, 48x40x20, 4 frames.
  Study s = Study::Create({48, 40, 20, 4}, VoxelType::kU16).value();
  s.modality = "CT";
  std::mt19937 rng(7);
  for (int64_t t = 0; t < 4; ++t) {
    auto f = s.Frame<uint16_t>(t);
    for (int64_t z = 0; z < 20; ++z)
      for (int64_t y = 0; y < 40; ++y)
        for (int64_t x = 0; x < 48; ++x) {
          const double d2 = (x - 16 - 4 * t) * (x - 16 - 4 * t) + (y - 20) * (y - 20) + (z - 10) * (z - 10);
          f[s.Index(x, y, z)] = static_cast<uint16_t>((d2 < 64 ? 2200 : 900) + rng() % 20);
        }
  }
  ASSERT_TRUE(WriteNrrd(s, dir + "/phantom.nrrd").ok());
  const std::string vc = ShellQuote(BinaryPath("voxcast")) + " --server 127.0.0.1:" + std::to_string(server.port()) + " ";

  RunResult r = RunCommand(vc + "ingest " + ShellQuote(dir + "/phantom.nrrd"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  auto j = nlohmann::json::parse(r.out);
  const std::string id = j["study_id"];
  EXPECT_EQ(j["dims"], nlohmann::json({48, 40, 20, 4}));
  r = RunCommand(vc + "studies");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_TRUE(absl::StrContains(r.out, id));
  r = RunCommand(vc + "health");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(nlohmann::json::parse(r.out)["serving"], true);
  // The same files streamed from here: the same voxels under a new id.
  r = RunCommand(vc + "ingest --upload " + ShellQuote(dir + "/phantom.nrrd"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const std::string uploaded = nlohmann::json::parse(r.out)["study_id"];
  EXPECT_NE(uploaded, id);
  EXPECT_EQ(ReadBytes(server.dir() + "/studies/" + uploaded + "/original.nrrd"),
            ReadBytes(server.dir() + "/studies/" + id + "/original.nrrd"));

  r = RunCommand(vc + "encode " + id + " --codec esw --quiet");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(nlohmann::json::parse(r.out)["state"], "succeeded");
  r = RunCommand(vc + "encode " + id + " --codec keyblock --block 8x8x4 --dthres 0.05 --quiet");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_GT(nlohmann::json::parse(r.out)["compression_ratio"].get<double>(), 1.0);
  // Parameters are checked by the server with the encoder CLI's own parser.
  ExpectOneLineError(RunCommand(vc + "encode " + id + " --codec keyblock --dthres abc --quiet"), "dthres");
  // A re-encode replaces the earlier one (a file of its own name; the old file goes).
  r = RunCommand(vc + "encode " + id + " --codec keyblock --block 8x8x4 --dthres 0.05 --quiet");
  ASSERT_EQ(r.exit_code, 0) << r.err;

  // Fetched units decode here to exactly what the server's file decodes to.
  std::string store_file;  // the server's ESW file: esw-GENERATION.esw
  for (const auto& f : std::filesystem::directory_iterator(server.dir() + "/studies/" + id)) {
    if (f.path().extension() == ".esw") store_file = f.path().string();
  }
  ASSERT_FALSE(store_file.empty());
  for (const std::string region : {"", " --region 5,3,2,40,37,19"}) {
    r = RunCommand(vc + "fetch " + id + " --codec esw --frame 2" + region + " --out " + ShellQuote(dir + "/fetched.nrrd"));
    ASSERT_EQ(r.exit_code, 0) << r.err;
    j = nlohmann::json::parse(r.out);
    EXPECT_LE(j["bytes_received"].get<uint64_t>(), j["file_bytes"].get<uint64_t>());
    // The units name their source: the encode job measured its error.
    EXPECT_EQ(j["source"], "esw") << r.out;
    EXPECT_EQ(j["lossy"], true) << r.out;
    EXPECT_GT(j["max_abs_err"].get<double>(), 0) << r.out;
    RunResult d = RunCommand(ShellQuote(BinaryPath("voxcast")) + " decode " + ShellQuote(store_file) + " " +
                             ShellQuote(dir + "/local.nrrd") + " --frame 2" + region);
    ASSERT_EQ(d.exit_code, 0) << d.err;
    EXPECT_EQ(ReadBytes(dir + "/fetched.nrrd"), ReadBytes(dir + "/local.nrrd")) << "region '" << region << "'";
  }

  r = RunCommand(vc + "render " + id + " --codec keyblock --size 64x48 --frame 1 --out " + ShellQuote(dir + "/k.png"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["method"], "keyimage");
  EXPECT_EQ(j["width"], 64);
  EXPECT_GT(std::filesystem::file_size(dir + "/k.png"), 100u);
  r = RunCommand(vc + "render " + id + " --codec esw --mode mip --size 32x32 --out " + ShellQuote(dir + "/e.exr"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  // Every frame's JSON line names its source (docs/design.md); a lossy one its measured error.
  j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["source"], "esw") << r.out;
  EXPECT_EQ(j["lossy"], true) << r.out;
  EXPECT_GT(j["max_abs_err"].get<double>(), 0) << r.out;
  EXPECT_TRUE(absl::StartsWith(j["source_label"].get<std::string>(), "LOSSY ESW max err ")) << r.out;
  EXPECT_EQ(j["edges"]["right"], "L") << r.out;
  // Naming no codec, a frame at rest is drawn from the original (serve's default policy).
  r = RunCommand(vc + "render " + id + " --mode mip --size 32x32 --burn-orientation --out " + ShellQuote(dir + "/o.png"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["source"], "original") << r.out;
  EXPECT_EQ(j["lossy"], false) << r.out;
  EXPECT_FALSE(j.contains("max_abs_err")) << r.out;
  EXPECT_EQ(ReadBytes(dir + "/e.exr").substr(0, 4), std::string("\x76\x2f\x31\x01", 4)) << "EXR magic";
  // The client asks for the codec and its quality.
  r = RunCommand(vc + "render " + id + " --codec esw --mode mip --size 32x32 --quality 60 --out " + ShellQuote(dir + "/w.webp"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(ReadBytes(dir + "/w.webp").substr(8, 4), "WEBP");
  ExpectUsageError(RunCommand(vc + "render " + id + " --quality 101 --out " + ShellQuote(dir + "/x.jpg")), "--quality", "render");
  ExpectUsageError(RunCommand(vc + "render " + id + " --format tiff --out " + ShellQuote(dir + "/x.png")), "tiff", "render");
  r = RunCommand(vc + "play " + id + " --codec esw --size 32x32 --format webp --out-dir " + ShellQuote(dir + "/webp"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_TRUE(std::filesystem::exists(dir + "/webp/frame_0.webp"));
  {
    const std::vector<std::string> lines = absl::StrSplit(r.out, '\n', absl::SkipEmpty());
    ASSERT_EQ(lines.size(), 5u) << r.out;  // four frames, then the summary
    for (int i = 0; i < 4; ++i) {
      const auto frame = nlohmann::json::parse(lines[i]);
      EXPECT_EQ(frame["source"], "esw") << lines[i];
      EXPECT_EQ(frame["lossy"], true) << lines[i];
      EXPECT_GT(frame["max_abs_err"].get<double>(), 0) << lines[i];
    }
  }
  ExpectUsageError(RunCommand(vc + "render " + id + " --mode sideways --out " + ShellQuote(dir + "/x.png")), "mode", "render");
  ExpectOneLineError(RunCommand(vc + "render " + id + " --frame 9 --out " + ShellQuote(dir + "/x.png")), "frame");

  r = RunCommand(vc + "play " + id + " --codec keyblock --size 48x48 --quiet");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["frames"], 4);
  EXPECT_GT(j["fps"].get<double>(), 0);
  EXPECT_GT(j["bytes_per_frame"].get<double>(), 0);

  // What happened shows in /metrics and in the access log.
  ASSERT_GT(server.metrics_port(), 0);
  RunResult m = RunCommand("curl -s http://127.0.0.1:" + std::to_string(server.metrics_port()) + "/metrics");
  ASSERT_EQ(m.exit_code, 0) << "curl (deploy/install-deps.sh installs it): " << m.err;
  {
    EXPECT_TRUE(absl::StrContains(m.out, "voxcast_rpc_duration_seconds_count{code=\"OK\",method=\"/voxcast.v1.JobService/SubmitEncode\"} 3"))
        << m.out;
    EXPECT_TRUE(absl::StrContains(m.out, "voxcast_jobs{state=\"succeeded\"} 3")) << m.out;
    EXPECT_TRUE(absl::StrContains(m.out, "voxcast_brick_cache_decodes_total")) << m.out;
  }
  const std::string access = ReadBytes(logdir + "/access.log");
  EXPECT_TRUE(absl::StrContains(access, "\"method\":\"/voxcast.v1.RenderService/Session\"")) << access;
  EXPECT_TRUE(absl::StrContains(access, "\"event\":\"rpc\"")) << access;
  // What the server wrote is its own: files 0600, directories 0700; and one file per codec
  // (the replaced encodes are gone, with their range tables).
  int checked = 0, encodings = 0, tables = 0;
  for (const std::string top : {"/studies", "/catalog.sqlite"}) {
    if (!std::filesystem::is_directory(server.dir() + top)) {
      EXPECT_EQ(static_cast<int>(std::filesystem::status(server.dir() + top).permissions()) & 077, 0) << top;
      continue;
    }
    for (const auto& e : std::filesystem::recursive_directory_iterator(server.dir() + top)) {
      EXPECT_EQ(static_cast<int>(e.status().permissions()) & 077, 0) << e.path();
      ++checked;
      const std::string ext = e.path().extension().string();
      encodings += ext == ".esw" || ext == ".kbk";
      tables += ext == ".ranges";
    }
  }
  EXPECT_GT(checked, 4);
  EXPECT_EQ(encodings, 2);
  EXPECT_LE(tables, 2);

  r = RunCommand(vc + "delete " + id);
  ASSERT_EQ(r.exit_code, 0) << r.err;
  ExpectOneLineError(RunCommand(vc + "study " + id), id);
  EXPECT_FALSE(std::filesystem::exists(server.dir() + "/studies/" + id));
  EXPECT_EQ(server.Stop(), 0);
}

// `voxcast studies` as docs/design.md promises it: one JSON line per study with its identity,
// the filters, thumbnails into a folder; a re-ingest of a stored series says "existing".
TEST(VoxcastClient, StudiesShowIdentityFilterAndWriteThumbnails) {
  const std::string dir = MakeTempDir("studies_cli");
  auto write_series = [&](const std::string& name, const std::string& patient, const std::string& modality,
                          const std::string& date) {
    const std::string folder = dir + "/" + name;
    std::filesystem::create_directories(folder);
    for (int k = 0; k < 3; ++k) {
      testing::SyntheticSlice sl;
      sl.rows = 20;
      sl.cols = 24;
      sl.modality = modality;
      sl.patient_id = patient;
      sl.patient_name = patient + "^Test";
      sl.study_date = date;
      sl.series_description = name;
      sl.series_uid = "1.2.826.0.1.3680043.10.1072.7." + std::to_string(name.size());
      sl.position = {0, 0, 2.0 * k};
      for (int i = 0; i < sl.rows * sl.cols; ++i) sl.pixels.push_back((i * 31 + k * 17) % 1500);
      EXPECT_TRUE(testing::WriteDicomSlice(sl, folder + "/IM" + std::to_string(k) + ".dcm").ok());
    }
    return folder;
  };
  const std::string a = write_series("chest", "PA", "CT", "20230105");
  const std::string b = write_series("brains", "PB", "MR", "20230720");
  ServerProcess server({"--ingest-root", dir});
  ASSERT_GT(server.port(), 0);
  const std::string vc = ShellQuote(BinaryPath("voxcast")) + " --server 127.0.0.1:" + std::to_string(server.port()) + " ";

  RunResult r = RunCommand(vc + "ingest " + ShellQuote(a));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  auto first = nlohmann::json::parse(r.out);
  EXPECT_EQ(first["existing"], false);
  r = RunCommand(vc + "ingest --upload " + ShellQuote(a));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  auto again = nlohmann::json::parse(r.out);
  EXPECT_EQ(again["existing"], true);
  EXPECT_EQ(again["study_id"], first["study_id"]);
  r = RunCommand(vc + "ingest " + ShellQuote(b));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const std::string id_b = nlohmann::json::parse(r.out)["study_id"];

  r = RunCommand(vc + "studies");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  ASSERT_EQ(Lines(r.out), 2) << r.out;
  const auto line = nlohmann::json::parse(r.out.substr(0, r.out.find('\n')));
  EXPECT_EQ(line["study_id"], first["study_id"]);
  EXPECT_EQ(line["patient_id"], "PA");
  EXPECT_EQ(line["patient_name"], "PA^Test");
  EXPECT_EQ(line["study_uid"], testing::SyntheticSlice().study_uid);
  EXPECT_EQ(line["series_uid"], "1.2.826.0.1.3680043.10.1072.7.5");
  EXPECT_EQ(line["modality"], "CT");
  EXPECT_EQ(line["series_description"], "chest");
  EXPECT_EQ(line["study_date"], "20230105");

  r = RunCommand(vc + "studies --patient PB");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  ASSERT_EQ(Lines(r.out), 1) << r.out;
  EXPECT_EQ(nlohmann::json::parse(r.out)["study_id"], id_b);
  r = RunCommand(vc + "studies --modality CT --date-from 20230105 --date-to 20230105");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  ASSERT_EQ(Lines(r.out), 1) << r.out;
  EXPECT_EQ(nlohmann::json::parse(r.out)["study_id"], first["study_id"]);
  r = RunCommand(vc + "studies --study-uid " + testing::SyntheticSlice().study_uid + " --date-from 20230106");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(Lines(r.out), 1) << r.out;
  ExpectUsageError(RunCommand(vc + "studies --date-from 2023-01-05"), "study_date_from", "studies");
  ExpectUsageError(RunCommand(vc + "studies --modality 'CT;'"), "modality", "studies");

  r = RunCommand(vc + "studies --thumbnails " + ShellQuote(dir + "/thumbs"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  for (const absl::string_view l : absl::StrSplit(r.out, '\n', absl::SkipEmpty())) {
    const auto j = nlohmann::json::parse(l);
    const std::string png = dir + "/thumbs/" + j["study_id"].get<std::string>() + ".png";
    EXPECT_EQ(j["thumbnail"], png);
    auto image = DecodePng(ReadBytes(png));
    ASSERT_TRUE(image.ok()) << png << ": " << image.status();
    EXPECT_EQ(image->width, 24);
    EXPECT_EQ(image->height, 20);
  }
  EXPECT_EQ(server.Stop(), 0);
}

// Vessels and contrast flow from the binaries (thesis ch. 5): `voxcast-server vessels` and
// `flow` on a phantom fork, and the same through a server: `voxcast vessels` and a `flow`
// simulation session.
TEST(VoxcastVessels, ModelFillAndRenderLocallyAndThroughTheServer) {
  const std::string dir = MakeTempDir("vessels_cli");
  Study s = Study::Create({48, 40, 40, 1}, VoxelType::kU16).value();
  s.modality = "CT";
  s.rescale_intercept = -1000;
  auto f = s.Frame<uint16_t>(0);
  auto tube = [](double x, double y, double z, double ax, double ay, double bx, double by, double r) {
    const double abx = bx - ax, aby = by - ay, apx = x - ax, apy = y - ay;
    const double t = std::clamp((abx * apx + aby * apy) / (abx * abx + aby * aby), 0.0, 1.0);
    return (apx - t * abx) * (apx - t * abx) + (apy - t * aby) * (apy - t * aby) + (z - 20) * (z - 20) <= r * r;
  };
  for (int z = 0; z < 40; ++z)
    for (int y = 0; y < 40; ++y)
      for (int x = 0; x < 48; ++x) {
        const bool in = tube(x, y, z, 3, 20, 22, 20, 4) || tube(x, y, z, 22, 20, 44, 6, 2.5) ||
                        tube(x, y, z, 22, 20, 44, 34, 3);
        f[s.Index(x, y, z)] = static_cast<uint16_t>(in ? 1400 : 1000);
      }
  ASSERT_TRUE(WriteNrrd(s, dir + "/fork.nrrd").ok());
  const std::string server_bin = ShellQuote(BinaryPath("voxcast-server"));
  RunResult r = RunCommand(server_bin + " vessels " + ShellQuote(dir + "/fork.nrrd") +
                           " --seed-range 300,500 --allowed 200,500 --out " + ShellQuote(dir + "/tree.json") + " --mesh " +
                           ShellQuote(dir + "/fork.obj"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(nlohmann::json::parse(r.out)["branches"], 3);
  r = RunCommand(server_bin + " flow " + ShellQuote(dir + "/tree.json") + " --q0 0.05 --v0 0.2 --frames 3 --background " +
                 ShellQuote(dir + "/fork.nrrd") + " --size 64x48 --backend cpu --out " + ShellQuote(dir + "/frames"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(nlohmann::json::parse(r.out)["frames"], 3);
  EXPECT_GT(std::filesystem::file_size(dir + "/frames/frame_0002.png"), 100u);
  ExpectUsageError(RunCommand(server_bin + " flow " + ShellQuote(dir + "/tree.json") + " --q0 1 --v0 1 --frames 2"), "--out",
                   "flow");
  ExpectOneLineError(RunCommand(server_bin + " vessels " + ShellQuote(dir + "/fork.nrrd") +
                                " --seed-range 300 --allowed 200,500 --out " + ShellQuote(dir + "/t.json")),
                     "seed-range");

  ServerProcess server({"--ingest-root", dir});
  ASSERT_GT(server.port(), 0);
  const std::string vc = ShellQuote(BinaryPath("voxcast")) + " --server 127.0.0.1:" + std::to_string(server.port()) + " ";
  r = RunCommand(vc + "ingest " + ShellQuote(dir + "/fork.nrrd"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const std::string id = nlohmann::json::parse(r.out)["study_id"];
  r = RunCommand(vc + "vessels " + id + " --seed-range 300,500 --allowed 200,500 --out " + ShellQuote(dir + "/remote.json"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const nlohmann::json tree = nlohmann::json::parse(r.out);
  EXPECT_EQ(tree["branches"], 3);
  EXPECT_EQ(ReadBytes(dir + "/remote.json"), ReadBytes(dir + "/tree.json")) << "the server's model is the local one";
  r = RunCommand(vc + "flow " + id + " --tree " + tree["tree_id"].get<std::string>() +
                 " --q0 0.05 --v0 0.2 --frames 4 --size 64x48 --turn 5 --quiet --out-dir " + ShellQuote(dir + "/session"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const nlohmann::json summary = nlohmann::json::parse(r.out);
  EXPECT_EQ(summary["frames"], 4);
  EXPECT_EQ(summary["mip_reused"], 0) << "the view turned every step";
  EXPECT_TRUE(std::filesystem::exists(dir + "/session/frame_0003.png"));
  ExpectOneLineError(RunCommand(vc + "flow " + id + " --tree feedfacefeedface --q0 1 --v0 1 --frames 2 --quiet"),
                     "feedfacefeedface");
  EXPECT_EQ(server.Stop(), 0);
}

// TLS and tokens end to end: `serve --tls-cert --tls-key --auth-tokens` and the client's
// --tls-ca and --token (or $VOXCAST_TOKEN).
TEST(VoxcastServer, TlsAndTokensFromTheCommandLine) {
  const std::string dir = MakeTempDir("tls");
  const std::string ec = " -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes";
  const std::string openssl = absl::StrCat(
      "set -e; cd ", ShellQuote(dir), "; openssl req -x509", ec,
      " -keyout ca.key -out ca.pem -days 2 -subj /CN=voxcast-test-ca; openssl req", ec,
      " -keyout server.key -out server.csr -subj /CN=127.0.0.1; printf 'subjectAltName=IP:127.0.0.1\\n' > ext.cnf; "
      "openssl x509 -req -in server.csr -CA ca.pem -CAkey ca.key -CAcreateserial -out server.pem -days 2 "
      "-extfile ext.cnf");
  RunResult certs = RunCommand("(" + openssl + ")");
  ASSERT_EQ(certs.exit_code, 0) << "openssl (is the command installed?): " << certs.err;
  const std::string token = "cli-test-reader-token-5d0c3e";
  {
    std::ofstream(dir + "/tokens") << "# the one reader, and a scraper\n" << token << " reader *\n"
                                   << "cli-test-metrics-token-9a7c1e metrics *\n";
  }
  std::filesystem::permissions(dir + "/tokens", std::filesystem::perms::owner_read | std::filesystem::perms::owner_write,
                               std::filesystem::perm_options::replace);
  ServerProcess server({"--tls-cert", dir + "/server.pem", "--tls-key", dir + "/server.key", "--auth-tokens",
                        dir + "/tokens", "--audit-log", dir + "/audit.log", "--metrics-listen", "127.0.0.1:0"});
  ASSERT_GT(server.port(), 0) << ReadBytes(server.dir() + "/stderr");
  const std::string vc = "env -u VOXCAST_TOKEN " + ShellQuote(BinaryPath("voxcast")) + " --server 127.0.0.1:" +
                         std::to_string(server.port()) + " ";
  const std::string ca = " --tls-ca " + ShellQuote(dir + "/ca.pem");

  RunResult r = RunCommand(vc + ca + " --token " + token + " studies");
  EXPECT_EQ(r.exit_code, 0) << r.err;
  EXPECT_TRUE(r.out.empty()) << r.out;  // an empty store
  r = RunCommand(vc + ca + " --token " + token + " health");
  EXPECT_EQ(r.exit_code, 0) << r.err;
  r = RunCommand("VOXCAST_TOKEN=" + token + " " + ShellQuote(BinaryPath("voxcast")) + " --server 127.0.0.1:" +
                 std::to_string(server.port()) + ca + " studies");
  EXPECT_EQ(r.exit_code, 0) << r.err;
  ExpectOneLineError(RunCommand(vc + ca + " studies"), "bearer token");
  ExpectOneLineError(RunCommand(vc + ca + " --token not-the-token-000000 studies"), "bearer token");
  r = RunCommand(vc + " --token " + token + " studies");  // plaintext to the TLS port
  EXPECT_EQ(r.exit_code, 1) << r.err;
  EXPECT_TRUE(r.out.empty()) << r.out;
  // /metrics answers the metrics token only (basic auth, the token as password).
  ASSERT_GT(server.metrics_port(), 0);
  const std::string metrics = " http://127.0.0.1:" + std::to_string(server.metrics_port()) + "/metrics";
  EXPECT_EQ(RunCommand("curl -s -o /dev/null -w '%{http_code}'" + metrics).out, "401");
  EXPECT_EQ(RunCommand("curl -s -o /dev/null -w '%{http_code}' -u prometheus:" + token + metrics).out, "401");
  r = RunCommand("curl -s -w '\n%{http_code}' -u prometheus:cli-test-metrics-token-9a7c1e" + metrics);
  EXPECT_TRUE(absl::EndsWith(r.out, "\n200")) << r.out;
  EXPECT_TRUE(absl::StrContains(r.out, "voxcast_brick_cache_budget_bytes")) << r.out;
  EXPECT_FALSE(absl::StrContains(r.out, "study_id")) << "no study ids in metrics";
  // A metrics token reads nothing else.
  ExpectOneLineError(RunCommand(vc + ca + " --token cli-test-metrics-token-9a7c1e studies"), "metrics token");
  // The server says how it runs; the audit log names the reader, never the token.
  EXPECT_FALSE(absl::StrContains(ReadBytes(server.dir() + "/stderr"), "every client has full access"));
  const std::string audit = ReadBytes(dir + "/audit.log");
  EXPECT_TRUE(absl::StrContains(audit, "\"principal\":\"#1:")) << audit;
  EXPECT_FALSE(absl::StrContains(audit, token)) << audit;
  EXPECT_EQ(server.Stop(), 0);
}

TEST(VoxcastServer, ServeRefusesATokensFileOthersCanRead) {
  const std::string dir = MakeTempDir("tokens");
  std::ofstream(dir + "/tokens") << "cli-test-reader-token-5d0c3e reader *\n";
  std::filesystem::permissions(dir + "/tokens", std::filesystem::perms(0644), std::filesystem::perm_options::replace);
  RunResult r = RunCommand(ShellQuote(BinaryPath("voxcast-server")) + " serve --listen 127.0.0.1:0 --store " +
                           ShellQuote(dir + "/store") + " --auth-tokens " + ShellQuote(dir + "/tokens"));
  ExpectOneLineError(r, "chmod 600");
  r = RunCommand(ShellQuote(BinaryPath("voxcast-server")) + " serve --listen 127.0.0.1:0 --store " + ShellQuote(dir + "/store") +
                 " --tls-cert " + ShellQuote(dir + "/tokens"));
  ExpectOneLineError(r, "--tls-key");
}

// Safe defaults: beyond loopback only with tokens (or --insecure); ingest roots that would
// expose the store or the tokens are refused. Each case exits before it listens.
TEST(VoxcastServer, ServeRefusesUnsafeSettings) {
  const std::string dir = MakeTempDir("unsafe");
  std::filesystem::create_directories(dir + "/scans");
  const std::string serve = ShellQuote(BinaryPath("voxcast-server")) + " serve --store " + ShellQuote(dir + "/store");
  ExpectOneLineError(RunCommand(serve + " --listen 0.0.0.0:0"), "--insecure");
  ExpectOneLineError(RunCommand(serve + " --listen [::]:0"), "--auth-tokens");
  ExpectOneLineError(RunCommand(serve + " --listen 127.0.0.1:0 --ingest-root " + ShellQuote(dir)), "overlaps the store");
  ExpectOneLineError(RunCommand(serve + " --listen 127.0.0.1:0 --ingest-root " + ShellQuote(dir + "/nope")),
                     "--ingest-root");
  ExpectUsageError(RunCommand(serve + " --listen 127.0.0.1:0 --max-study-bytes 12Q"), "--max-study-bytes", "serve");
}

// A gzip NRRD of 12.7 MB declaring 1024x1024x1024x12 u8 (12 GiB): deflate blocks of zeros
// (each 1 MiB of zeros after a sync flush compresses to the same bytes, so the stream is
// built by repetition) inflating to about 12 GiB, then corrupt. Loaded naively, the server
// committed 12.4 GB before it found out.
std::string LyingGzipNrrd() {
  z_stream zs{};
  EXPECT_EQ(deflateInit2(&zs, 9, Z_DEFLATED, -15, 9, Z_DEFAULT_STRATEGY), Z_OK);
  const std::vector<unsigned char> zeros(1 << 20, 0);
  std::vector<unsigned char> out(1 << 20);
  std::vector<std::string> mib;
  for (int i = 0; i < 4; ++i) {
    zs.next_in = const_cast<unsigned char*>(zeros.data());
    zs.avail_in = static_cast<uInt>(zeros.size());
    std::string c;
    do {
      zs.next_out = out.data();
      zs.avail_out = static_cast<uInt>(out.size());
      deflate(&zs, Z_SYNC_FLUSH);
      c.append(reinterpret_cast<const char*>(out.data()), out.size() - zs.avail_out);
    } while (zs.avail_out == 0);
    mib.push_back(c);
  }
  deflateEnd(&zs);
  EXPECT_EQ(mib[2], mib[3]) << "a MiB of zeros after the window filled compresses alike";
  std::string gz("\x1f\x8b\x08\x00\x00\x00\x00\x00\x00\x03", 10);  // gzip header, raw deflate follows
  gz += mib[0] + mib[1];
  for (int i = 2; i < 12 * 1024 - 8; ++i) gz += mib[2];
  gz += std::string(64, '\xff');  // not deflate: "compressed data is corrupt"
  return "NRRD0004\ntype: uint8\ndimension: 4\nsizes: 1024 1024 1024 12\nkinds: domain domain domain time\n"
         "encoding: gzip\n\n" +
         gz;
}

// Declared sizes are checked against the bytes present before the study is allocated: the
// lying upload fails with the server's peak memory under 1 GiB above its baseline, whether
// the size bound refuses it at once (the default: a quarter of the memory) or, with a bound
// above its 12 GiB, the stream is inflated once into a scratch buffer first.
TEST(VoxcastServer, LyingUploadIsRefusedBeforeItsMemoryIsCommitted) {
  const std::string dir = MakeTempDir("lying");
  testing::WriteBytes(dir + "/bomb.nrrd", LyingGzipNrrd());
  ASSERT_GT(std::filesystem::file_size(dir + "/bomb.nrrd"), 12u << 20);
  for (const bool bounded : {true, false}) {
    SCOPED_TRACE(bounded ? "default --max-study-bytes" : "--max-study-bytes 16G");
    std::vector<std::string> extra;
    if (!bounded) extra = {"--max-study-bytes", "16G"};
    ServerProcess server(extra);
    ASSERT_GT(server.port(), 0);
    const std::string vc = ShellQuote(BinaryPath("voxcast")) + " --server 127.0.0.1:" + std::to_string(server.port()) + " ";
    ASSERT_EQ(RunCommand(vc + "health").exit_code, 0);
    const int64_t baseline_kb = testing::ProcessStatusKb(server.pid(), "VmRSS");
    ASSERT_GT(baseline_kb, 0);
    ASSERT_TRUE(testing::ResetPeakRss(server.pid()));
    const auto t0 = std::chrono::steady_clock::now();
    RunResult r = RunCommand(vc + "ingest --upload " + ShellQuote(dir + "/bomb.nrrd"), 300);
    const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
    EXPECT_EQ(r.exit_code, 1) << r.out << r.err;
    EXPECT_TRUE(absl::StrContains(r.err, bounded ? "accepted per study" : "corrupt")) << r.err;
    EXPECT_TRUE(absl::StrContains(r.err, "bomb.nrrd")) << r.err;
    const int64_t peak_kb = testing::ProcessStatusKb(server.pid(), "VmHWM");
    EXPECT_LT(peak_kb - baseline_kb, 1 << 20) << "peak " << peak_kb << " KiB, baseline " << baseline_kb << " KiB";
    std::cout << "[          ] " << (bounded ? "bounded" : "inflated once") << ": refused in " << seconds
              << " s; server peak " << (peak_kb - baseline_kb) / 1024 << " MiB above its baseline of "
              << baseline_kb / 1024 << " MiB" << std::endl;
    EXPECT_EQ(RunCommand(vc + "studies").out, "") << "nothing was stored";
  }
}

// Frames are bounded by --max-pixels (default 4096x4096), and a frame far larger than the
// interactive ones hands its memory back when it is done.
TEST(VoxcastServer, LargeFramesAreBoundedAndGiveTheirMemoryBack) {
  const std::string dir = MakeTempDir("large_frames");
  ASSERT_TRUE(WriteNrrd(testing::NestedSpheresPhantom(2), dir + "/nested.nrrd").ok());
  ServerProcess server({"--ingest-root", dir, "--backend", "cpu"});
  ASSERT_GT(server.port(), 0);
  const std::string vc = ShellQuote(BinaryPath("voxcast")) + " --server 127.0.0.1:" + std::to_string(server.port()) + " ";
  RunResult r = RunCommand(vc + "ingest " + ShellQuote(dir + "/nested.nrrd"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const std::string id = nlohmann::json::parse(r.out)["study_id"];
  ASSERT_EQ(RunCommand(vc + "render " + id + " --size 256x256 --out " + ShellQuote(dir + "/small.png")).exit_code, 0);
  // Hostile values the client refuses, or the server answers with their name (not silently).
  const std::string render = vc + "render " + id + " --size 64x64 --out " + ShellQuote(dir + "/x.png");
  ExpectUsageError(RunCommand(render + " --zoom 0"), "--zoom", "render");
  // The client checks the view with the service's own validation (ValidateRenderView)
  // before it sends anything, so these are usage errors naming the flag.
  ExpectUsageError(RunCommand(render + " --step 1e-9"), "--step", "render");
  ExpectUsageError(RunCommand(render + " --elevation 1e308"), "--elevation", "render");
  testing::WriteBytes(dir + "/notes.json", "patient notes, not a transfer function");
  RunResult tf = RunCommand(render + " --tf " + ShellQuote(dir + "/notes.json"));
  ExpectOneLineError(tf, "not a transfer-function file");
  EXPECT_FALSE(absl::StrContains(tf.err, "patient notes")) << tf.err;
  const int64_t before_kb = testing::ProcessStatusKb(server.pid(), "VmRSS");
  ExpectOneLineError(RunCommand(vc + "render " + id + " --size 8192x8192 --out " + ShellQuote(dir + "/huge.png")),
                     "--max-pixels");
  r = RunCommand(vc + "render " + id + " --size 4096x4096 --mode mip --out " + ShellQuote(dir + "/large.png"), 300);
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const int64_t peak_kb = testing::ProcessStatusKb(server.pid(), "VmHWM");
  const int64_t after_kb = testing::ProcessStatusKb(server.pid(), "VmRSS");
  std::cout << "[          ] 4096x4096 frame: server RSS " << before_kb / 1024 << " MiB before, peak " << peak_kb / 1024
            << " MiB, " << after_kb / 1024 << " MiB after" << std::endl;
  EXPECT_GT(peak_kb - before_kb, 256 << 10) << "a 16-megapixel float frame is over 256 MiB";
  EXPECT_LT(after_kb - before_kb, 64 << 10) << "its memory went back";
}

// Two replicas on loopback over one store; a client balancing over both; the replica that
// serves a playback session is killed mid-session, and the client reconnects to the other
// and plays on to the end.
TEST(VoxcastReplicas, SessionSurvivesTheLossOfItsReplica) {
  const std::string store = MakeTempDir("shared_store");
  const std::string dir = MakeTempDir("replicas");
  ServerProcess a({"--store", store, "--ingest-root", dir}), b({"--store", store, "--ingest-root", dir});
  ASSERT_GT(a.port(), 0);
  ASSERT_GT(b.port(), 0);
  Study s = Study::Create({40, 36, 24, 6}, VoxelType::kU16).value();
  s.modality = "CT";
  for (int64_t t = 0; t < 6; ++t) {
    auto f = s.Frame<uint16_t>(t);
    for (int64_t z = 0; z < 24; ++z)
      for (int64_t y = 0; y < 36; ++y)
        for (int64_t x = 0; x < 40; ++x) {
          const double d2 = (x - 12 - 3 * t) * (x - 12 - 3 * t) + (y - 18) * (y - 18) + (z - 12) * (z - 12);
          f[s.Index(x, y, z)] = static_cast<uint16_t>(d2 < 49 ? 2200 : 900);
        }
  }
  ASSERT_TRUE(WriteNrrd(s, dir + "/phantom.nrrd").ok());
  const std::string vca = ShellQuote(BinaryPath("voxcast")) + " --server 127.0.0.1:" + std::to_string(a.port()) + " ";
  const std::string vcb = ShellQuote(BinaryPath("voxcast")) + " --server 127.0.0.1:" + std::to_string(b.port()) + " ";
  RunResult r = RunCommand(vca + "ingest " + ShellQuote(dir + "/phantom.nrrd"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const std::string id = nlohmann::json::parse(r.out)["study_id"];
  r = RunCommand(vcb + "study " + id);  // one catalog: what A stored, B knows
  ASSERT_EQ(r.exit_code, 0) << r.err;

  const std::string both = "ipv4:127.0.0.1:" + std::to_string(a.port()) + ",127.0.0.1:" + std::to_string(b.port());
  const std::string cmd = ShellQuote(BinaryPath("voxcast")) + " --server " + ShellQuote(both) + " play " + id +
                          " --codec original --size 64x64 --loops 40 2>" + ShellQuote(dir + "/play.err");
  FILE* play = popen(cmd.c_str(), "r");
  ASSERT_NE(play, nullptr);
  std::vector<nlohmann::json> frames;
  nlohmann::json summary;
  std::string killed_server;
  char line[8192];
  while (fgets(line, sizeof(line), play)) {
    auto j = nlohmann::json::parse(line, nullptr, false);
    if (j.is_discarded()) continue;
    if (j.contains("fps")) {
      summary = j;
      break;
    }
    frames.push_back(j);
    if (frames.size() == 10) {
      // Kill whichever replica served the last frame.
      killed_server = j["server"];
      const std::string pid_a = "/" + std::to_string(a.pid()), pid_b = "/" + std::to_string(b.pid());
      if (absl::EndsWith(killed_server, pid_a)) a.Kill();
      else if (absl::EndsWith(killed_server, pid_b)) b.Kill();
      else FAIL() << "frame from an unknown server " << killed_server;
    }
  }
  const int rc = pclose(play);
  const std::string err = ReadBytes(dir + "/play.err");
  ASSERT_FALSE(summary.is_null()) << err;
  EXPECT_EQ(WIFEXITED(rc) ? WEXITSTATUS(rc) : -1, 0) << err;
  EXPECT_EQ(summary["frames"], 240);
  EXPECT_GE(summary["reconnects"].get<int>(), 1) << err;
  ASSERT_EQ(frames.size(), 240u);
  for (size_t i = 0; i < frames.size(); ++i) EXPECT_EQ(frames[i]["index"], static_cast<int>(i)) << "every frame, in order";
  for (size_t i = 12; i < frames.size(); ++i) EXPECT_NE(frames[i]["server"], killed_server) << "frame " << i;
  EXPECT_TRUE(absl::StrContains(err, "\"event\":\"reconnect\"")) << err;
}

// `serve --objects s3://...`: the studies' objects in an S3-compatible store (the test
// double, which checks every signature). Everything a client sees is what a server with
// the objects on its disk gives: the same renders, the same fetched units; the disk holds
// no study file.
TEST(VoxcastServer, ObjectsInAnS3BucketServeWhatFilesServe) {
  testing::FakeS3 s3;
  ASSERT_TRUE(s3.ok()) << "the S3 test double did not start";
  testing::FakeS3::SetCredentials();  // inherited by the server process
  const std::string dir = MakeTempDir("s3cli");
  ServerProcess files({"--ingest-root", dir}), bucket({"--objects", s3.Url("voxcast-test"), "--ingest-root", dir});
  ASSERT_GT(files.port(), 0);
  ASSERT_GT(bucket.port(), 0) << ReadBytes(bucket.dir() + "/stderr");
  EXPECT_TRUE(absl::StrContains(ReadBytes(bucket.dir() + "/stdout"), "\"objects\":\"s3://voxcast/voxcast-test\""));
  Study s = Study::Create({40, 32, 18, 3}, VoxelType::kI16).value();
  s.modality = "CT";
  std::mt19937 rng(3);
  for (int64_t t = 0; t < 3; ++t) {
    auto f = s.Frame<int16_t>(t);
    for (int64_t z = 0; z < 18; ++z)
      for (int64_t y = 0; y < 32; ++y)
        for (int64_t x = 0; x < 40; ++x) {
          const double d2 = (x - 14 - 4 * t) * (x - 14 - 4 * t) + (y - 16) * (y - 16) + (z - 9) * (z - 9);
          f[s.Index(x, y, z)] = static_cast<int16_t>((d2 < 50 ? 1200 : -300) + static_cast<int>(rng() % 30));
        }
  }
  ASSERT_TRUE(WriteNrrd(s, dir + "/phantom.nrrd").ok());
  std::string out[2];
  const ServerProcess* servers[2] = {&files, &bucket};
  for (int i = 0; i < 2; ++i) {
    const std::string vc = ShellQuote(BinaryPath("voxcast")) + " --server 127.0.0.1:" + std::to_string(servers[i]->port()) + " ";
    RunResult r = RunCommand(vc + "ingest " + ShellQuote(dir + "/phantom.nrrd"));
    ASSERT_EQ(r.exit_code, 0) << r.err;
    const std::string id = nlohmann::json::parse(r.out)["study_id"];
    for (const char* codec : {"esw", "keyblock --block 8x8x6 --dthres 0.05"}) {
      r = RunCommand(vc + "encode " + id + " --codec " + codec + " --quiet");
      ASSERT_EQ(r.exit_code, 0) << r.err;
      EXPECT_EQ(nlohmann::json::parse(r.out)["state"], "succeeded") << r.out;
    }
    const std::string tag = dir + "/" + std::to_string(i);
    for (const char* codec : {"original", "esw", "keyblock"}) {
      r = RunCommand(vc + "render " + id + " --codec " + codec + " --size 48x40 --frame 1 --out " +
                     ShellQuote(tag + codec + ".png"));
      ASSERT_EQ(r.exit_code, 0) << codec << ": " << r.err;
      absl::StrAppend(&out[i], ReadBytes(tag + codec + ".png"));
    }
    r = RunCommand(vc + "fetch " + id + " --codec esw --frame 2 --region 4,4,2,30,28,15 --out " + ShellQuote(tag + "f.nrrd"));
    ASSERT_EQ(r.exit_code, 0) << r.err;
    absl::StrAppend(&out[i], ReadBytes(tag + "f.nrrd"));
    if (i == 1) {
      EXPECT_FALSE(std::filesystem::exists(bucket.dir() + "/studies/" + id)) << "no study file on the disk";
      r = RunCommand(vc + "delete " + id);
      ASSERT_EQ(r.exit_code, 0) << r.err;
    }
  }
  EXPECT_FALSE(out[0].empty());
  EXPECT_TRUE(out[0] == out[1]) << "the bucket-backed server must answer byte for byte as the file-backed one";
  // Ranged reads, not whole-object downloads, served the encodings; the delete emptied it.
  int ranged = 0, whole = 0;
  for (const std::string& line : s3.Log()) {
    const bool encoding = absl::StrContains(line, ".esw ") || absl::StrContains(line, ".kbk ");
    ranged += encoding && absl::StrContains(line, " bytes=") && absl::EndsWith(line, " 206");
    whole += encoding && absl::StartsWith(line, "GET ") && absl::StrContains(line, " - ");
  }
  EXPECT_GT(ranged, 1);
  EXPECT_EQ(whole, 0) << "an encoding is never downloaded whole";
  std::error_code ec;
  int left = 0;
  for (auto it = std::filesystem::recursive_directory_iterator(s3.root(), ec);
       !ec && it != std::filesystem::recursive_directory_iterator(); ++it) {
    left += it->is_regular_file() && it->path().filename().string().find("studies") != std::string::npos;
  }
  EXPECT_EQ(left, 0) << "the deleted study's objects are gone from the bucket";
}

// Automatic transfer functions from the command line: `voxcast-server tf auto` and
// `render --tf tf.json` offline, and through a server `voxcast tf` and `render --cluster-tf`.
TEST(VoxcastTf, AutoOfflineAndThroughTheServer) {
  const std::string dir = MakeTempDir("tfcli");
  ASSERT_TRUE(WriteNrrd(testing::NestedSpheresPhantom(5), dir + "/nested.nrrd").ok());
  const std::string vs = ShellQuote(BinaryPath("voxcast-server"));
  RunResult r = RunCommand(vs + " tf auto " + ShellQuote(dir + "/nested.nrrd") + " --out " + ShellQuote(dir + "/tf.json") +
                           " --labels " + ShellQuote(dir + "/labels.nrrd") + " --histogram " + ShellQuote(dir + "/lh.png") +
                           " --clusters 3 --bins 256");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(nlohmann::json::parse(r.out)["clusters"], 3);
  EXPECT_EQ(ReadBytes(dir + "/lh.png").substr(1, 3), "PNG");
  r = RunCommand(vs + " render " + ShellQuote(dir + "/nested.nrrd") + " --tf " + ShellQuote(dir + "/tf.json") +
                 " --size 64x64 --out " + ShellQuote(dir + "/auto.png"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  ExpectOneLineError(RunCommand(vs + " tf auto " + ShellQuote(dir + "/nested.nrrd") + " --out x.json --clusters 0"),
                     "--clusters");

  ServerProcess server({"--ingest-root", dir});
  ASSERT_GT(server.port(), 0);
  const std::string vc = ShellQuote(BinaryPath("voxcast")) + " --server 127.0.0.1:" + std::to_string(server.port()) + " ";
  r = RunCommand(vc + "ingest " + ShellQuote(dir + "/nested.nrrd"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const std::string id = nlohmann::json::parse(r.out)["study_id"];
  r = RunCommand(vc + "tf " + id + " --clusters 3 --out " + ShellQuote(dir + "/server_tf.json"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const std::string tf_id = nlohmann::json::parse(r.out)["tf_id"];
  EXPECT_NE(ReadBytes(dir + "/server_tf.json").find("lh-clusters"), std::string::npos);
  r = RunCommand(vc + "render " + id + " --cluster-tf " + tf_id + " --clusters 2 --cluster-opacity 1=0.5 --size 64x64 --out " +
                 ShellQuote(dir + "/server.png"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  ExpectOneLineError(RunCommand(vc + "render " + id + " --cluster-tf nosuch --out " + ShellQuote(dir + "/x.png")), "nosuch");
}

TEST(VoxcastServer, SighupReopensTheLogsAfterRotation) {
  const std::string dir = MakeTempDir("rotate");
  ServerProcess server({"--log", dir + "/access.log", "--audit-log", dir + "/audit.log"});
  ASSERT_GT(server.port(), 0);
  const std::string vc = ShellQuote(BinaryPath("voxcast")) + " --server 127.0.0.1:" + std::to_string(server.port()) + " ";
  ASSERT_EQ(RunCommand(vc + "studies").exit_code, 0);
  std::filesystem::rename(dir + "/access.log", dir + "/access.log.1");
  std::filesystem::rename(dir + "/audit.log", dir + "/audit.log.1");
  kill(server.pid(), SIGHUP);
  for (int i = 0; i < 100 && !std::filesystem::exists(dir + "/access.log"); ++i) {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  ASSERT_EQ(RunCommand(vc + "studies").exit_code, 0);
  EXPECT_EQ(server.Stop(), 0);
  const std::string old_access = ReadBytes(dir + "/access.log.1"), new_access = ReadBytes(dir + "/access.log");
  EXPECT_EQ(Lines(old_access), 1) << old_access;
  EXPECT_TRUE(absl::StrContains(new_access, "logs_reopened")) << new_access;
  EXPECT_TRUE(absl::StrContains(new_access, "ListStudies")) << new_access;
  EXPECT_TRUE(absl::StrContains(ReadBytes(dir + "/audit.log.1"), "ListStudies"));
  EXPECT_TRUE(absl::StrContains(ReadBytes(dir + "/audit.log"), "ListStudies"));
}

TEST(VoxcastServer, UnreachableServerIsOneLineError) {
  // Port 1 on loopback: nothing listens there.
  RunResult r = RunCommand(ShellQuote(BinaryPath("voxcast")) + " --server 127.0.0.1:1 server-info");
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_EQ(Lines(r.err), 1) << r.err;
}

// One strict parser for both binaries (common/base/cli.h): each command's own options,
// usage errors exit 2 with a hint to the command's usage, runtime failures exit 1.
TEST(VoxcastCommandLine, UnknownOptionNamesTheClosestOfThatCommand) {
  const std::string vs = ShellQuote(BinaryPath("voxcast-server"));
  const std::string out = MakeTempDir("cli_typo") + "/x.png";
  RunResult r = RunCommand(vs + " render in.nrrd --out " + ShellQuote(out) + " --azimth 30");
  ExpectUsageError(r, "--azimth", "render");
  EXPECT_TRUE(absl::StrContains(r.err, "did you mean --azimuth?")) << r.err;
  EXPECT_FALSE(std::filesystem::exists(out));
  // The client, before it talks to any server (nothing listens on port 1).
  r = RunCommand(ShellQuote(BinaryPath("voxcast")) + " --server 127.0.0.1:1 render S --out " + ShellQuote(out) +
                 " --azimth 30");
  ExpectUsageError(r, "unknown option --azimth for 'render' (did you mean --azimuth?)", "render");
  // An option unknown to the client followed by a value is not taken for a switch.
  ExpectUsageError(RunCommand(ShellQuote(BinaryPath("voxcast")) + " --server 127.0.0.1:1 play S --x 3"), "--x", "play");
}

TEST(VoxcastCommandLine, OptionsOfOneCommandAreNotAcceptedByAnother) {
  const std::string vs = ShellQuote(BinaryPath("voxcast-server"));
  const std::string vc = ShellQuote(BinaryPath("voxcast"));
  ExpectUsageError(RunCommand(vs + " render in.nrrd --out x.png --codebook-bits 8"),
                   "unknown option --codebook-bits for 'render'", "render");
  ExpectUsageError(RunCommand(vs + " encode --codec esw in.nrrd x.esw --azimuth 30"), "--azimuth", "encode");
  ExpectUsageError(RunCommand(vs + " encode --codec esw in.nrrd x.esw --dthres 0.1"), "--dthres is an option of --codec keyblock",
                   "encode");
  ExpectUsageError(RunCommand(vs + " bench tf --suite all --json"), "--suite", "bench tf");
  ExpectUsageError(RunCommand(vs + " serve --out x.png"), "--out", "serve");
  ExpectUsageError(RunCommand(vc + " info in.nrrd --frame 1"), "unknown option --frame for 'info'", "info");
  ExpectUsageError(RunCommand(vc + " --server 127.0.0.1:1 studies --upload"), "--upload", "studies");
  ExpectUsageError(RunCommand(vc + " --server 127.0.0.1:1 encode S --codec keyblock --theta1 50"),
                   "--theta1 is an option of --codec esw", "encode");
}

// Each command writes the types it says; a wrong one is refused before anything is read
// or asked, and no file appears.
TEST(VoxcastCommandLine, OutputsOfTheWrongTypeAreRefused) {
  VOXCAST_REQUIRE_SHARED_DATA(data);
  const std::string vs = ShellQuote(BinaryPath("voxcast-server"));
  const std::string vc = ShellQuote(BinaryPath("voxcast"));
  const std::string in = ShellQuote(data + "/cta_aorta_stent/stent.nhdr");
  const std::string dir = MakeTempDir("cli_ext");
  auto q = [&](const std::string& name) { return ShellQuote(dir + "/" + name); };
  ExpectUsageError(RunCommand(vs + " render " + in + " --out " + q("x.gif")), "x.gif", "render");
  ExpectUsageError(RunCommand(vs + " tf auto " + in + " --out " + q("tf.txt")), ".json", "tf auto");
  ExpectUsageError(RunCommand(vs + " vessels " + in + " --seed-range 300,600 --allowed 200,800 --out " + q("t.json") +
                              " --mesh " + q("v.stl")),
                   ".obj", "vessels");
  ExpectUsageError(RunCommand(vs + " ingest " + in + " --out " + q("x.nii")), ".nrrd", "ingest");
  ExpectUsageError(RunCommand(vs + " encode --codec keyblock " + in + " " + q("x.esw")), ".kbk", "encode");
  ExpectUsageError(RunCommand(vs + " encode " + in + " " + q("x.kbk")), ".esw", "encode");
  ExpectUsageError(RunCommand(vc + " decode x.esw " + q("x.raw")), ".nrrd", "decode");
  ExpectUsageError(RunCommand(vc + " --server 127.0.0.1:1 render S --out " + q("x.gif")), "x.gif", "render");
  ExpectUsageError(RunCommand(vc + " --server 127.0.0.1:1 play S --out " + q("x.bmp")), "x.bmp", "play");
  ExpectUsageError(RunCommand(vc + " --server 127.0.0.1:1 fetch S --out " + q("x.raw")), ".nrrd", "fetch");
  ExpectUsageError(RunCommand(vc + " --server 127.0.0.1:1 tf S --out " + q("tf.png")), ".json", "tf");
  EXPECT_TRUE(std::filesystem::is_empty(dir)) << "nothing written";
}

TEST(VoxcastCommandLine, MissingValuesSwitchValuesAndArgumentCounts) {
  const std::string vs = ShellQuote(BinaryPath("voxcast-server"));
  const std::string vc = ShellQuote(BinaryPath("voxcast"));
  ExpectUsageError(RunCommand(vs + " render in.nrrd --out"), "--out needs a value", "render");
  ExpectUsageError(RunCommand(vs + " render in.nrrd --size --out x.png"), "--size needs a value", "render");
  ExpectUsageError(RunCommand(vs + " render in.nrrd --out x.png --perspective=1"), "--perspective is a switch", "render");
  ExpectUsageError(RunCommand(vs + " render in.nrrd --out x.png --azimuth left"), "--azimuth 'left' is not a number", "render");
  ExpectUsageError(RunCommand(vs + " render in.nrrd --out x.png --mode sideways"), "--mode 'sideways'", "render");
  ExpectUsageError(RunCommand(vs + " render --out x.png"), "'render' needs an INPUT", "render");
  ExpectUsageError(RunCommand(vs + " render in.nrrd"), "'render' needs --out", "render");
  ExpectUsageError(RunCommand(vs + " encode in.nrrd"), "INPUT and OUTPUT", "encode");
  ExpectUsageError(RunCommand(vs + " serve --jobs many"), "--jobs 'many' is not an integer", "serve");
  ExpectUsageError(RunCommand(vs + " bench"), "'bench' takes one of", "bench");
  ExpectUsageError(RunCommand(vs + " rendr"), "unknown command 'rendr' (did you mean render?)");
  ExpectUsageError(RunCommand(vc + " compare a.nrrd"), "ORIGINAL and RECONSTRUCTION", "compare");
  ExpectUsageError(RunCommand(vc + " --server 127.0.0.1:1 study"), "'study' needs a STUDY id", "study");
  ExpectUsageError(RunCommand(vc + " --server 127.0.0.1:1 studies extra"), "'studies' takes no arguments", "studies");
  ExpectUsageError(RunCommand(vc + " --server 127.0.0.1:1 fetch S --frame one --out x.nrrd"), "--frame 'one'", "fetch");
  ExpectUsageError(RunCommand(vc + " --server"), "--server needs a value");
}

TEST(VoxcastCommandLine, RemoteCommandsNeedAServerBeforeOrAfterThem) {
  const std::string vc = ShellQuote(BinaryPath("voxcast"));
  for (const char* cmd : {"studies", "study S", "render S --out x.png", "fetch S --out x.nrrd", "server-info", "health"}) {
    SCOPED_TRACE(cmd);
    ExpectUsageError(RunCommand(vc + " " + cmd), "needs --server ADDR");
  }
  // After the command as well as before it: accepted, then the unreachable server is a
  // runtime failure (1).
  for (const char* cmd : {" studies --server 127.0.0.1:1", " --server 127.0.0.1:1 studies", " studies --server=127.0.0.1:1"}) {
    SCOPED_TRACE(cmd);
    RunResult r = RunCommand(vc + cmd);
    EXPECT_EQ(r.exit_code, 1) << r.err;
    EXPECT_EQ(Lines(r.err), 1) << r.err;
  }
}

TEST(VoxcastCommandLine, HelpVersionAndTheOverview) {
  const std::string vs = ShellQuote(BinaryPath("voxcast-server"));
  const std::string vc = ShellQuote(BinaryPath("voxcast"));
  for (const std::string cmd : {vs + " render --help", vs + " help render", vs + " render in.nrrd --out x.gif --help"}) {
    SCOPED_TRACE(cmd);
    RunResult r = RunCommand(cmd);
    EXPECT_EQ(r.exit_code, 0) << r.err;
    EXPECT_TRUE(absl::StartsWith(r.out, "usage: voxcast-server render INPUT")) << r.out;
    EXPECT_TRUE(absl::StrContains(r.out, "--azimuth")) << r.out;
    EXPECT_FALSE(absl::StrContains(r.out, "--codebook-bits")) << "render's usage only";
    EXPECT_EQ(r.err, "");
  }
  RunResult r = RunCommand(vs + " bench codec --help");
  EXPECT_EQ(r.exit_code, 0);
  EXPECT_TRUE(absl::StartsWith(r.out, "usage: voxcast-server bench codec")) << r.out;
  r = RunCommand(vs + " tf auto --help");
  EXPECT_TRUE(absl::StartsWith(r.out, "usage: voxcast-server tf auto INPUT")) << r.out;
  for (const std::string cmd : {vc + " render --help", vc + " --server 127.0.0.1:1 render --help", vc + " help render"}) {
    SCOPED_TRACE(cmd);
    r = RunCommand(cmd);
    EXPECT_EQ(r.exit_code, 0) << r.err;
    EXPECT_TRUE(absl::StartsWith(r.out, "usage: voxcast --server ADDR render STUDY --out")) << r.out;
  }
  for (const std::string cmd : {vs + " help", vs + " --help", vc + " help", vc + " --help"}) {
    SCOPED_TRACE(cmd);
    r = RunCommand(cmd);
    EXPECT_EQ(r.exit_code, 0) << r.err;
    EXPECT_TRUE(absl::StartsWith(r.out, "usage: voxcast")) << r.out;
    EXPECT_TRUE(absl::StrContains(r.out, "  render ") || absl::StrContains(r.out, "ADDR render ")) << r.out;
    EXPECT_TRUE(absl::StrContains(r.out, "--version")) << r.out;
  }
  EXPECT_TRUE(absl::StrContains(RunCommand(vc + " help").out, "--server ADDR studies"));
  for (const std::string cmd : {vs + " --version", vs + " version", vc + " --version", vc + " version"}) {
    SCOPED_TRACE(cmd);
    r = RunCommand(cmd);
    EXPECT_EQ(r.exit_code, 0) << r.err;
    EXPECT_EQ(r.out, std::string(kVoxcastVersion) + "\n");
  }
  // No command at all: the overview on stderr, a usage error.
  r = RunCommand(vs);
  EXPECT_EQ(r.exit_code, 2);
  EXPECT_TRUE(absl::StartsWith(r.err, "usage: voxcast-server")) << r.err;
  ExpectUsageError(RunCommand(vc + " help nosuch"), "unknown command 'nosuch'");
}


// ---- voxcast slice (issue 20) ------------------------------------------------------------------

// Grey pixels of a PNG file (the red channel of an RGB or grey image).
std::vector<uint8_t> PngGrey(const std::string& path) {
  const Rgba8Image img = ReadPng(path).value();
  std::vector<uint8_t> g;
  for (size_t i = 0; i < img.rgba.size(); i += 4) g.push_back(img.rgba[i]);
  return g;
}

// Axial slice k of `s` windowed 400/40 by DICOM's linear VOI, as uint8.
std::vector<uint8_t> Windowed(const Study& s, int64_t k) {
  std::vector<uint8_t> g;
  const double w = 400, c = 40;
  for (int64_t y = 0; y < s.dims().y; ++y)
    for (int64_t x = 0; x < s.dims().x; ++x) {
      const double v = s.StoredValue(x, y, k, 0) * s.rescale_slope + s.rescale_intercept;
      g.push_back(v <= c - 0.5 - (w - 1) / 2   ? 0
                  : v > c - 0.5 + (w - 1) / 2 ? 255
                                              : static_cast<uint8_t>(std::lround(((v - (c - 0.5)) / (w - 1) + 0.5) * 255)));
    }
  return g;
}

TEST(VoxcastSlice, LocallyFromFilesAndThroughTheServerTheSliceIsTheStoredVoxels) {
  const std::string dir = MakeTempDir("slice");
  Study s = Study::Create({48, 40, 20, 1}, VoxelType::kU16).value();
  s.modality = "CT";
  s.rescale_intercept = -1000;
  std::mt19937 rng(11);
  auto f = s.Frame<uint16_t>(0);
  for (int64_t z = 0; z < 20; ++z)
    for (int64_t y = 0; y < 40; ++y)
      for (int64_t x = 0; x < 48; ++x) {
        const double d2 = (x - 16) * (x - 16) + (y - 20) * (y - 20) + (z - 10) * (z - 10);
        f[s.Index(x, y, z)] = static_cast<uint16_t>((d2 < 64 ? 1300 : 900) + rng() % 200);
      }
  ASSERT_TRUE(WriteNrrd(s, dir + "/p.nrrd").ok());
  const std::string vc = ShellQuote(BinaryPath("voxcast")) + " ";
  // The comparisons switch the LOSSY label off (tested on its own below).
  const std::string flags = " --plane axial --index 9 --window 400 --level 40 --no-lossy-label ";
  // A local file in an input format: its stored voxels.
  RunResult r = RunCommand(vc + "slice " + ShellQuote(dir + "/p.nrrd") + flags + "--out " + ShellQuote(dir + "/a.png"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  auto j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["source"], "original");
  EXPECT_EQ(j["lossy"], false);
  EXPECT_EQ(j["backend"], "cpu");
  EXPECT_EQ(j["edges"]["left"], "R");
  EXPECT_EQ(PngGrey(dir + "/a.png"), Windowed(s, 9));
  // The values as NRRD: the stored voxels on the plane's grid.
  r = RunCommand(vc + "slice " + ShellQuote(dir + "/p.nrrd") + flags + "--out " + ShellQuote(dir + "/a.nrrd"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const Study back = ReadNrrd(dir + "/a.nrrd").value();
  ASSERT_EQ(back.dims(), (Dims{48, 40, 1, 1}));
  for (int64_t y = 0; y < 40; ++y)
    for (int64_t x = 0; x < 48; ++x) ASSERT_EQ(back.StoredValue(x, y, 0, 0), s.StoredValue(x, y, 9, 0));
  // An ESW file, decoded here for the box the slice crosses: its decoded voxels.
  r = RunCommand(ShellQuote(BinaryPath("voxcast-server")) + " encode --codec esw " + ShellQuote(dir + "/p.nrrd") + " " +
                 ShellQuote(dir + "/p.esw"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  r = RunCommand(vc + "decode " + ShellQuote(dir + "/p.esw") + " " + ShellQuote(dir + "/d.nrrd"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const Study decoded = ReadNrrd(dir + "/d.nrrd").value();
  r = RunCommand(vc + "slice " + ShellQuote(dir + "/p.esw") + flags + "--out " + ShellQuote(dir + "/e.png"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["source"], "esw");
  EXPECT_EQ(j["lossy"], true);
  EXPECT_EQ(j["region"], nlohmann::json({0, 0, 9, 48, 40, 10}));
  EXPECT_EQ(PngGrey(dir + "/e.png"), Windowed(decoded, 9));

  // Through a server: the units the slice crosses, fetched and decoded here, and the server's
  // own render, equal the same decoded voxels.
  ServerProcess server({"--ingest-root", dir});
  ASSERT_GT(server.port(), 0);
  const std::string remote = vc + "--server " + server.address() + " ";
  r = RunCommand(remote + "ingest " + ShellQuote(dir + "/p.nrrd"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const std::string id = nlohmann::json::parse(r.out)["study_id"];
  // Only the original stored: the server draws it (from the original, exactly).
  r = RunCommand(remote + "slice " + id + flags + "--out " + ShellQuote(dir + "/o.png"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(nlohmann::json::parse(r.out)["path"], "server");
  EXPECT_EQ(PngGrey(dir + "/o.png"), Windowed(s, 9));
  r = RunCommand(remote + "encode " + id + " --codec esw --quiet");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  r = RunCommand(remote + "fetch " + id + " --out " + ShellQuote(dir + "/f.nrrd"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const Study fetched = ReadNrrd(dir + "/f.nrrd").value();
  r = RunCommand(remote + "slice " + id + flags + "--out " + ShellQuote(dir + "/r.png"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  j = nlohmann::json::parse(r.out);
  EXPECT_EQ(j["path"], "local decode of fetched units");
  EXPECT_EQ(j["source"], "esw");
  EXPECT_TRUE(j.contains("max_abs_err"));
  EXPECT_GT(j["bytes_received"].get<int64_t>(), 0);
  EXPECT_EQ(PngGrey(dir + "/r.png"), Windowed(fetched, 9));
  // By default a slice from a lossy source carries the amber LOSSY label, here and from the server.
  for (const std::string& where : {std::string(""), std::string("--on-server --codec esw ")}) {
    r = RunCommand(remote + "slice " + id + " --plane axial --index 9 --window 400 --level 40 " + where + "--out " +
                   ShellQuote(dir + "/l.png"));
    ASSERT_EQ(r.exit_code, 0) << r.err;
    const Rgba8Image labelled = ReadPng(dir + "/l.png").value();
    int amber = 0;
    for (size_t i = 0; i < labelled.rgba.size(); i += 4) {
      amber += labelled.rgba[i] > 150 && labelled.rgba[i] > labelled.rgba[i + 2] + 80;
    }
    EXPECT_GT(amber, 0) << where;
  }
  r = RunCommand(remote + "slice " + id + flags + "--codec esw --on-server --out " + ShellQuote(dir + "/s.png"));
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(nlohmann::json::parse(r.out)["path"], "server");
  EXPECT_EQ(PngGrey(dir + "/s.png"), Windowed(fetched, 9));
  // Measurement on the server: 3-4-5 voxels on a 1 mm grid.
  r = RunCommand(remote + "measure " + id + " --codec original --plane axial --index 10 --pixels 16,20,19,24");
  ASSERT_EQ(r.exit_code, 0) << r.err;
  j = nlohmann::json::parse(r.out);
  EXPECT_DOUBLE_EQ(j["distance_mm"].get<double>(), 5);
  EXPECT_EQ(j["unit"], "HU");
  EXPECT_DOUBLE_EQ(j["points"][0]["value"].get<double>(), s.StoredValue(16, 20, 10, 0) - 1000);
  // Bad planes: one line naming the cause.
  ExpectOneLineError(RunCommand(remote + "slice " + id + " --plane axial --index 20 --out " + ShellQuote(dir + "/x.png")),
                     "index 20");
  ExpectUsageError(RunCommand(vc + "slice " + ShellQuote(dir + "/p.nrrd") + " --plane axial --out x.png"), "--index",
                   "slice");
  std::filesystem::remove_all(dir);
}
}  // namespace
}  // namespace voxcast
