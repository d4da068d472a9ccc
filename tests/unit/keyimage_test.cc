// KeyImage rendering (thesis §2.2.2) against the regular CPU ray caster on seeded phantoms:
// the composed image matches a regular render of the same decoded frame, Rules 1 and 2
// decide what is rendered again, and what KeyImages cannot do falls back and says so.
#include "common/codec/container/byte_source.h"
#include "server/render/keyimage.h"

#include <algorithm>
#include <cmath>
#include <optional>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "common/codec/keyblock/encoder.h"
#include "common/volume/bricks.h"
#include "server/render/cpu_raycaster.h"

namespace voxcast {
namespace {

// Two smooth blobs of different intensity (so different colours) one behind the other along
// y, on a grid that is no multiple of the blocks, with anisotropic spacing. Frames 0 and 1
// are identical; frame 2 adds a small blob in a far corner.
Study Phantom() {
  Study s = Study::Create({37, 30, 21, 3}, VoxelType::kU16).value();
  s.spacing = {1.0, 1.2, 2.0};
  s.modality = "CT";
  for (int64_t t = 0; t < 3; ++t) {
    auto f = s.Frame<uint16_t>(t);
    for (int64_t z = 0; z < 21; ++z)
      for (int64_t y = 0; y < 30; ++y)
        for (int64_t x = 0; x < 37; ++x) {
          auto blob = [&](double cx, double cy, double cz, double r) {
            // Smooth with compact support, so blocks away from a moved blob stay identical.
            const double d2 = ((x - cx) * (x - cx) + (y - cy) * (y - cy) + (z - cz) * (z - cz) * 4) / (r * r);
            return d2 < 1 ? (1 - d2) * (1 - d2) : 0.0;
          };
          const double v = 200 + 900 * blob(15, 9, 10, 9) + 1800 * blob(21, 20, 11, 10) +
                           (t == 2 ? 1800 * blob(32, 4, 3, 3) : 0.0);
          f[s.Index(x, y, z)] = static_cast<uint16_t>(std::lround(v));
        }
  }
  return s;
}

TransferFunction TwoColours() {
  return TransferFunction::Create(TfSpace::kStored, {{0, {0, 0, 0, 0}},
                                                     {500, {1, 0.2f, 0.1f, 0}},
                                                     {900, {1, 0.2f, 0.1f, 0.25f}},
                                                     {1200, {0.2f, 1, 0.3f, 0.05f}},
                                                     {1800, {0.2f, 1, 0.3f, 0.6f}},
                                                     {2500, {0.2f, 1, 0.3f, 0.9f}}})
      .value();
}

struct Encoded {
  Study study;
  std::unique_ptr<keyblock::KeyBlockReader> reader;
};

Encoded Encode(const Study& s, double dthres, std::array<int, 3> block) {
  keyblock::KeyBlockOptions o;
  o.block = block;
  o.dthres = dthres;
  std::string bytes;
  EXPECT_TRUE(keyblock::EncodeKeyBlock(s, o, bytes).ok());
  return {s, keyblock::KeyBlockReader::Open(container::MemorySource(std::move(bytes), "phantom.kbk")).value()};
}

RenderRequest Request(double azimuth, double elevation) {
  RenderRequest r;
  r.width = 96;
  r.height = 80;
  r.camera.azimuth_deg = azimuth;
  r.camera.elevation_deg = elevation;
  r.tf = TwoColours();
  return r;
}

// What the default fit frames for the whole file (Camera::visible): the visible bricks of
// every decoded frame. A source over one decoded frame sees that frame alone, so the regular
// render below is told the series' box, as the KeyImage renderer's own fallback is.
std::optional<IndexBox> SeriesVisibleBox(keyblock::KeyBlockReader& reader, const RenderRequest& req,
                                         std::pair<double, double> range) {
  std::vector<std::vector<BrickRange>> frames;
  for (int64_t t = 0; t < reader.index().dims.t; ++t) {
    const Study f = reader.DecodeFrame(t).value();
    StudyBrickSource source(f, range);
    frames.push_back(source.Ranges(0).value());
  }
  std::vector<const std::vector<BrickRange>*> pointers;
  for (const auto& f : frames) pointers.push_back(&f);
  return VisibleBoxOfFrames(req, BrickLayout(reader.index().dims), pointers,
                            BakeForRendering(req, reader.metadata(), range));
}

// Regular CPU render of frame `t` as the KeyBlock file decodes it, framed as the file.
RenderImage RegularOfDecoded(keyblock::KeyBlockReader& reader, const RenderRequest& req, std::pair<double, double> range) {
  Study frame = reader.DecodeFrame(req.frame).value();
  StudyBrickSource source(frame, range);
  CpuRayCaster cpu;
  RenderRequest r = req;
  r.frame = 0;
  if (!r.camera.visible) r.camera.visible = SeriesVisibleBox(reader, req, range);
  r.jitter = false;  // KeyImages sample from each ray's entry; the regular render must too
  return cpu.Render(frame, source, r).value();
}

struct Diff {
  double max = 0, mean = 0;
  size_t at = 0;
};
Diff Compare(const RenderImage& a, const RenderImage& b) {
  Diff d;
  EXPECT_EQ(a.rgba.size(), b.rgba.size());
  for (size_t i = 0; i < a.rgba.size(); ++i) {
    const double e = std::abs(a.rgba[i] - b.rgba[i]);
    if (e > d.max) d.at = i;
    d.max = std::max(d.max, e);
    d.mean += e;
  }
  d.mean /= std::max<size_t>(1, a.rgba.size());
  return d;
}

double Coverage(const RenderImage& a) {
  double s = 0;
  for (size_t i = 3; i < a.rgba.size(); i += 4) s += a.rgba[i];
  return s / (a.rgba.size() / 4);
}

TEST(KeyImage, ComposedFrameMatchesTheRegularRenderOfTheDecodedFrame) {
  const Study s = Phantom();
  auto e = Encode(s, 0.0, {8, 8, 4});  // D_thres 0: lossless, so only rendering differs
  StudyBrickSource raw(s);
  CpuRayCaster cpu(2);
  KeyImageRenderer renderer(*e.reader, cpu, {raw.StudyRange(), KeyImageReuse::kNeighbourhood});
  for (auto [az, el] : {std::pair{30.0, 20.0}, {0.0, 0.0}, {-125.0, -40.0}, {90.0, 0.0}}) {
    RenderRequest req = Request(az, el);
    const RenderImage k = renderer.Render(req).value();
    EXPECT_EQ(k.stats.method, "keyimage");
    const RenderImage r = RegularOfDecoded(*e.reader, req, raw.StudyRange());
    ASSERT_GT(Coverage(r), 0.02) << "the phantom must show";
    const Diff d = Compare(k, r);
    // At its first place a KeyImage holds the regular renderer's samples of its block (the
    // apron gives the faces their neighbours), so the frame is the regular render up to
    // float rounding and the resampling of KeyBlocks that recur elsewhere.
    EXPECT_LT(d.mean, 2e-4) << "azimuth " << az << " elevation " << el;
    EXPECT_LT(d.max, 0.02) << "azimuth " << az << " elevation " << el << " at pixel " << d.at / 4 % req.width << ","
                           << d.at / 4 / req.width << " channel " << d.at % 4 << ": " << k.rgba[d.at] << " vs "
                           << r.rgba[d.at];
    req.shading = false;
    const Diff u = Compare(renderer.Render(req).value(), RegularOfDecoded(*e.reader, req, raw.StudyRange()));
    EXPECT_LT(u.mean, 2e-4);
  }
}

TEST(KeyImage, BackToFrontWouldBeVisiblyWrong) {
  // The check above can fail: the two blobs have different colours, so composing in the
  // wrong order changes the image by far more than its tolerance. Rendering from the
  // opposite side composes the other blob first and must differ from the first view.
  const Study s = Phantom();
  auto e = Encode(s, 0.0, {8, 8, 4});
  CpuRayCaster cpu(2);
  KeyImageRenderer renderer(*e.reader, cpu);
  // Along the line through both blob centres (6, 13.2, 2) mm apart.
  const double az = std::atan2(6.0, 13.2) * 180 / M_PI, el = -std::asin(2 / std::sqrt(36 + 13.2 * 13.2 + 4)) * 180 / M_PI;
  const RenderImage front = renderer.Render(Request(az, el)).value();
  const RenderImage back = renderer.Render(Request(az + 180, -el)).value();
  // Mirror the back view so the same pixels line up.
  RenderImage mirrored = back;
  for (int y = 0; y < back.height; ++y)
    for (int x = 0; x < back.width; ++x)
      for (int c = 0; c < 4; ++c)
        mirrored.rgba[(y * back.width + x) * 4 + c] = back.rgba[(y * back.width + (back.width - 1 - x)) * 4 + c];
  // Relative to the image's coverage, the difference is large (the tolerance above is a
  // tenth of it).
  EXPECT_GT(Compare(front, mirrored).mean / Coverage(front), 0.04);
}

TEST(KeyImage, FramesTheVisiblePartOfEveryFrameAsTheSeriesRenders) {
  // Frames 0 and 1 show nothing in the upper brick along x; frame 2 does. The default fit
  // frames the visible part of the whole series, so every frame - by KeyImages or by the
  // fallback - has the view a regular render of the series itself has.
  const Study s = Phantom();
  auto e = Encode(s, 0.0, {8, 8, 4});
  StudyBrickSource raw(s);
  CpuRayCaster cpu(2);
  KeyImageRenderer renderer(*e.reader, cpu, {raw.StudyRange(), KeyImageReuse::kNeighbourhood});
  for (bool perspective : {false, true}) {
    RenderRequest req = Request(30, 20);
    req.camera.perspective = perspective;
    req.camera.fit = CameraFit::kTight;
    const RenderImage k = renderer.Render(req).value();
    EXPECT_EQ(k.stats.method, perspective ? "regular" : "keyimage");
    const RenderImage series = cpu.Render(s, raw, req).value();
    EXPECT_LT(Compare(k, series).mean, 2e-4) << (perspective ? "perspective" : "orthographic");
    // A source over frame 0 alone fits less of the volume: a different view.
    Study first = e.reader->DecodeFrame(0).value();
    StudyBrickSource alone(first, raw.StudyRange());
    EXPECT_GT(Compare(k, cpu.Render(first, alone, req).value()).mean, 1e-3);
  }
}

TEST(KeyImage, ReuseByKeyBlockRendersEachKeyBlockOnceAndStaysClose) {
  // The thesis's reuse: one KeyImage per KeyBlock and clip box, wherever it recurs; places
  // whose neighbours differ from the first place's differ only at the faces.
  const Study s = Phantom();
  auto e = Encode(s, 0.0, {8, 8, 4});
  CpuRayCaster cpu(2);
  StudyBrickSource raw(s);
  KeyImageRenderer thesis(*e.reader, cpu, {raw.StudyRange(), KeyImageReuse::kKeyBlock});
  KeyImageRenderer exact(*e.reader, cpu, {raw.StudyRange(), KeyImageReuse::kNeighbourhood});
  const RenderRequest req = Request(30, 20);
  const RenderImage a = thesis.Render(req).value();
  const RenderImage b = exact.Render(req).value();
  EXPECT_LT(a.stats.keyimages_rendered, b.stats.keyimages_rendered);  // background KeyBlocks recur
  EXPECT_LT(Compare(a, RegularOfDecoded(*e.reader, req, raw.StudyRange())).mean, 0.004);
}

TEST(KeyImage, OnlyNewKeyBlocksAreRenderedWhileViewAndTransferFunctionStay) {
  const Study s = Phantom();
  auto e = Encode(s, 0.0, {8, 8, 4});
  CpuRayCaster cpu(2);
  KeyImageRenderer renderer(*e.reader, cpu, {std::nullopt, KeyImageReuse::kNeighbourhood});
  RenderRequest req = Request(30, 20);
  const RenderImage f0 = renderer.Render(req).value();
  EXPECT_GT(f0.stats.keyimages_rendered, 0);  // Rule 1: everything on the first frame
  EXPECT_EQ(f0.stats.keyimages_reused, 0);
  req.frame = 1;  // identical to frame 0: every KeyImage is reused, the image is the same
  const RenderImage f1 = renderer.Render(req).value();
  EXPECT_EQ(f1.stats.keyimages_rendered, 0);
  EXPECT_EQ(f1.stats.keyimages_reused, f0.stats.keyimages_rendered);
  EXPECT_EQ(Compare(f0, f1).max, 0.0);
  req.frame = 2;  // a new blob: only the blocks around it are new
  const RenderImage f2 = renderer.Render(req).value();
  EXPECT_GT(f2.stats.keyimages_rendered, 0);
  EXPECT_GT(f2.stats.keyimages_reused, 0);
  EXPECT_LT(Compare(f2, RegularOfDecoded(*e.reader, req, {0.0, 2000.0})).mean, 2e-4);
  // Rule 2: a new view or transfer function renders everything again.
  req.camera.azimuth_deg = 31;
  const RenderImage v = renderer.Render(req).value();
  EXPECT_EQ(v.stats.keyimages_reused, 0);
  EXPECT_GT(v.stats.keyimages_rendered, 0);
  req.tf = TransferFunction::Create(TfSpace::kStored, {{0, {1, 1, 1, 0}}, {3000, {1, 1, 1, 0.5f}}}).value();
  EXPECT_EQ(renderer.Render(req).value().stats.keyimages_reused, 0);
}

TEST(KeyImage, KeyImagesGoWithTheirKeyBlocksAfterTheLastVolume) {
  // The corner blob shows in frame 0 only (frames 1 and 2 are the phantom's frame 0).
  const Study p = Phantom();
  Study s = p;
  for (int64_t t = 0; t < 3; ++t) {
    const auto src = p.FrameBytesView(t == 0 ? 2 : 0);
    std::copy(src.begin(), src.end(), s.FrameBytesMutable(t).begin());
  }
  auto e = Encode(s, 0.0, {8, 8, 4});
  CpuRayCaster cpu(2);
  KeyImageRenderer renderer(*e.reader, cpu);
  RenderRequest req = Request(30, 20);
  int64_t rendered = 0;
  for (int64_t t = 0; t < 3; ++t) {
    req.frame = t;
    rendered += renderer.Render(req).value().stats.keyimages_rendered;
  }
  // The corner's KeyBlocks (last volume 0) went after frame 0, and their KeyImages with
  // them, so fewer KeyImages stay than were ever rendered.
  EXPECT_LT(renderer.resident_keyimages(), rendered);
  EXPECT_GT(renderer.resident_keyimages(), 0);
  EXPECT_GT(renderer.resident_bytes(), 0u);
}

TEST(KeyImage, CropBoxAndLossyClusteringStayCloseToTheRegularRender) {
  const Study s = Phantom();
  auto e = Encode(s, 0.02, {8, 8, 4});
  StudyBrickSource raw(s);
  CpuRayCaster cpu(2);
  KeyImageRenderer renderer(*e.reader, cpu, {raw.StudyRange(), KeyImageReuse::kNeighbourhood});
  RenderRequest req = Request(40, 25);
  req.crop = CropBox{{3, 2, 1}, {30, 25, 17}};
  const RenderImage k = renderer.Render(req).value();
  EXPECT_EQ(k.stats.method, "keyimage");
  EXPECT_LT(Compare(k, RegularOfDecoded(*e.reader, req, raw.StudyRange())).mean, 2e-4);
  // Blocks outside the crop box are skipped, not composed.
  EXPECT_GT(k.stats.bricks_skipped, 0);
}

TEST(KeyImage, PerspectiveAndMipFallBackToRegularRenderingAndSaySo) {
  const Study s = Phantom();
  auto e = Encode(s, 0.0, {8, 8, 4});
  CpuRayCaster cpu(2);
  KeyImageRenderer renderer(*e.reader, cpu);
  RenderRequest req = Request(30, 20);
  req.camera.perspective = true;
  const RenderImage p = renderer.Render(req).value();
  EXPECT_EQ(p.stats.method, "regular");
  EXPECT_NE(p.stats.note.find("perspective"), std::string::npos);
  EXPECT_GT(Coverage(p), 0.01);
  req.camera.perspective = false;
  req.mode = RenderMode::kMip;
  const RenderImage m = renderer.Render(req).value();
  EXPECT_EQ(m.stats.method, "regular");
  EXPECT_NE(m.stats.note.find("mip"), std::string::npos);
}

TEST(KeyImage, DegenerateInputs) {
  // One slice, a constant volume, and blocks larger than the volume.
  Study s = Study::Create({9, 7, 1, 2}, VoxelType::kU16).value();
  for (int64_t t = 0; t < 2; ++t) {
    auto f = s.Frame<uint16_t>(t);
    std::fill(f.begin(), f.end(), static_cast<uint16_t>(1500));
  }
  auto e = Encode(s, 0.15, {16, 16, 16});
  CpuRayCaster cpu(1);
  KeyImageRenderer renderer(*e.reader, cpu, {std::make_pair(0.0, 3000.0), KeyImageReuse::kNeighbourhood});
  RenderRequest req = Request(20, 10);
  const RenderImage k = renderer.Render(req).value();
  const RenderImage r = RegularOfDecoded(*e.reader, req, {0.0, 3000.0});
  EXPECT_LT(Compare(k, r).mean, 2e-4);
  req.frame = 5;
  EXPECT_EQ(renderer.Render(req).status().code(), absl::StatusCode::kOutOfRange);
  req.frame = 0;
  req.early_termination = 0;
  EXPECT_EQ(renderer.Render(req).status().code(), absl::StatusCode::kInvalidArgument);
}

TEST(KeyImage, CellSkippingKeepsSamplesThatInterpolateIntoANeighbouringCell) {
  // A KeyImage skips the 4^3 cells of its block that the transfer table leaves transparent.
  // One bright voxel on either side of a cell boundary (the last voxel of a cell, or the
  // first of the next) is read by samples in both cells: dropping it from either cell's
  // range loses those samples, which the regular render keeps.
  RenderRequest req = Request(35, 25);
  req.shading = false;
  req.tf = TransferFunction::Create(TfSpace::kStored, {{0, {1, 1, 1, 0}}, {500, {1, 1, 1, 0}}, {2500, {1, 1, 1, 0.9f}}})
               .value();
  for (const std::array<int64_t, 3> at : {std::array<int64_t, 3>{3, 8, 8}, {4, 8, 8}, {8, 7, 8}, {8, 12, 8}, {8, 8, 11},
                                          {8, 8, 4}}) {
    Study s = Study::Create({16, 16, 16, 1}, VoxelType::kU16).value();
    s.modality = "CT";
    s.Frame<uint16_t>(0)[s.Index(at[0], at[1], at[2])] = 3000;
    auto e = Encode(s, 0.0, {16, 16, 16});
    CpuRayCaster cpu(1);
    KeyImageRenderer renderer(*e.reader, cpu, {std::make_pair(0.0, 3000.0), KeyImageReuse::kNeighbourhood});
    const RenderImage k = renderer.Render(req).value();
    const RenderImage r = RegularOfDecoded(*e.reader, req, {0.0, 3000.0});
    ASSERT_GT(Coverage(r), 1e-4) << "the voxel must show";
    const Diff d = Compare(k, r);
    EXPECT_LT(d.max, 1e-4) << "voxel " << at[0] << "," << at[1] << "," << at[2];
  }
}

TEST(KeyImage, GroupsOfFramesStartAfreshAndLeaveOnlyTheirOwnChunksResident) {
  const Study s = Phantom();
  keyblock::KeyBlockOptions o;
  o.block = {8, 8, 4};
  o.dthres = 0;
  o.gof = 1;  // one group per frame
  std::string bytes;
  ASSERT_TRUE(keyblock::EncodeKeyBlock(s, o, bytes).ok());
  auto reader = keyblock::KeyBlockReader::Open(container::MemorySource(std::move(bytes), "groups.kbk")).value();
  ASSERT_EQ(reader->index().groups.size(), 3u);
  StudyBrickSource raw(s);
  CpuRayCaster cpu(2);
  KeyImageRenderer renderer(*reader, cpu, {raw.StudyRange(), KeyImageReuse::kNeighbourhood});
  RenderRequest req = Request(30, 20);
  for (int64_t t = 0; t < 3; ++t) {
    req.frame = t;
    const RenderImage k = renderer.Render(req).value();
    // Every group starts with no KeyImages: all of this frame's are rendered anew.
    EXPECT_EQ(k.stats.keyimages_reused, 0) << "frame " << t;
    EXPECT_GT(k.stats.keyimages_rendered, 0) << "frame " << t;
    EXPECT_GT(reader->resident_chunk_bytes(), 0u);
    // Chunks are held parsed (at most their raw size, stored sizes are compressed or equal).
    const uint64_t raw_group = static_cast<uint64_t>(reader->index().groups[t].keyblocks) *
                               keyblock::KeyBlockRecordBytes(reader->index());
    EXPECT_LE(reader->resident_chunk_bytes(), raw_group) << "frame " << t << ": other groups' chunks still held";
    EXPECT_LT(Compare(k, RegularOfDecoded(*reader, req, raw.StudyRange())).mean, 2e-4) << "frame " << t;
  }
}

TEST(KeyImage, BlocksOutsideAZoomedViewAreNeitherRenderedNorComposed) {
  const Study s = Phantom();
  auto e = Encode(s, 0.0, {8, 8, 4});
  StudyBrickSource raw(s);
  CpuRayCaster cpu(2);
  KeyImageRenderer renderer(*e.reader, cpu, {raw.StudyRange(), KeyImageReuse::kNeighbourhood});
  RenderRequest req = Request(30, 20);
  const RenderImage whole = renderer.Render(req).value();
  req.camera.zoom = 6;
  const RenderImage zoomed = renderer.Render(req).value();
  // (The blocks around the phantom are transparent anyway; those that leave the view are
  // the blobs' own.)
  EXPECT_LT(zoomed.stats.keyimages_rendered, whole.stats.keyimages_rendered);
  EXPECT_LT(zoomed.stats.blocks_composed, whole.stats.blocks_composed);
  // Culling changes no pixel (the same frame without it measured 4.45e-4 too); at 6x the
  // KeyImages of uniform regions, reused at sub-pixel offsets, resample more visibly than at 1x.
  EXPECT_LT(Compare(zoomed, RegularOfDecoded(*e.reader, req, raw.StudyRange())).mean, 1e-3);
}

TEST(KeyImage, CorruptKeyBlockChunkIsRefusedNotRendered) {
  const Study s = Phantom();
  keyblock::KeyBlockOptions o;
  o.block = {8, 8, 4};
  o.dthres = 0;
  std::string bytes;
  ASSERT_TRUE(keyblock::EncodeKeyBlock(s, o, bytes).ok());
  auto clean = keyblock::KeyBlockReader::Open(container::MemorySource(bytes, "clean.kbk")).value();
  const auto& chunk = clean->index().groups[0].chunks[0];
  bytes[chunk.offset + chunk.stored_bytes / 2] ^= 0x40;
  auto reader = keyblock::KeyBlockReader::Open(container::MemorySource(bytes, "corrupt.kbk")).value();
  CpuRayCaster cpu(1);
  KeyImageRenderer renderer(*reader, cpu, KeyImageOptions{std::make_pair(0.0, 3000.0)});
  auto image = renderer.Render(Request(30, 20));
  ASSERT_FALSE(image.ok());
  EXPECT_EQ(image.status().code(), absl::StatusCode::kDataLoss);
  EXPECT_NE(std::string(image.status().message()).find("CRC32C"), std::string::npos);
}

TEST(KeyImageOps, MalformedJobsAndPlacementsAreRefused) {
  auto ops = CreateCpuKeyImageOps(1);
  Study g = Study::Create({8, 8, 8, 1}, VoxelType::kU16).value();
  RenderRequest req = Request(0, 0);
  KeyImageSetup setup;
  setup.request = req;
  setup.view = MakeView(g, req).value();
  setup.lut = std::make_shared<const TransferLut>(BakeForRendering(req, g, {0.0, 3000.0}));
  setup.block = {8, 8, 8};
  CompleteKeyImageSetup(setup);
  ASSERT_TRUE(ops->Reset(setup).ok());
  KeyImageJob bad;
  bad.slot = -1;
  EXPECT_FALSE(ops->RenderKeyImages({bad}).ok());
  // Two jobs naming one slot in one call would race for it: refused.
  const std::vector<float> voxels(12 * 12 * 12, 1000.0f);  // 8^3 plus the apron
  KeyImageJob job;
  job.slot = 3;
  job.voxels = voxels.data();
  job.clip_lo = {-0.5, -0.5, -0.5};
  job.clip_hi = {7.5, 7.5, 7.5};
  job.w = job.h = 4;
  const absl::Status twice = ops->RenderKeyImages({job, job});
  EXPECT_EQ(twice.code(), absl::StatusCode::kInvalidArgument);
  EXPECT_TRUE(ops->RenderKeyImages({job}).ok());
  RenderImage out;
  out.width = req.width;
  out.height = req.height;
  out.rgba.assign(static_cast<size_t>(req.width) * req.height * 4, 0.0f);
  EXPECT_FALSE(ops->Compose({{7, 0, 0}}, out).ok());
}

}  // namespace
}  // namespace voxcast
