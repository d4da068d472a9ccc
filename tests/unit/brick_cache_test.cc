#include "common/codec/container/byte_source.h"
#include "common/volume/box.h"
#include "server/cache/brick_cache.h"

#include <atomic>
#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <thread>

#include <gtest/gtest.h>

#include "common/codec/esw/decoder.h"
#include "common/codec/esw/encoder.h"
#include "server/render/cpu_raycaster.h"

namespace voxcast {
namespace {

BrickSamples Samples(float v, size_t n = 1000) { return std::make_shared<const std::vector<float>>(n, v); }

TEST(BrickCache, KeepsTheMostRecentlyUsedBricksWithinItsBudget) {
  BrickCache cache(3 * 1000 * sizeof(float));
  int decodes = 0;
  auto get = [&](int64_t b) {
    return cache.Get(1, 0, b, [&]() -> absl::StatusOr<BrickSamples> {
      ++decodes;
      return Samples(static_cast<float>(b));
    });
  };
  for (int64_t b = 0; b < 3; ++b) ASSERT_TRUE(get(b).ok());
  ASSERT_EQ((*get(0))->front(), 0.0f);  // hit: 0 becomes the most recent
  EXPECT_EQ(decodes, 3);
  ASSERT_TRUE(get(3).ok());  // evicts 1, the least recently used
  EXPECT_TRUE(cache.Contains(1, 0, 0));
  EXPECT_FALSE(cache.Contains(1, 0, 1));
  EXPECT_TRUE(cache.Contains(1, 0, 2));
  EXPECT_TRUE(cache.Contains(1, 0, 3));
  const BrickCacheStats s = cache.stats();
  EXPECT_EQ(s.hits, 1u);
  EXPECT_EQ(s.misses, 4u);
  EXPECT_EQ(s.evictions, 1u);
  EXPECT_EQ(s.bricks, 3u);
  EXPECT_LE(s.bytes, s.budget);
  // Other frames and sources are other bricks.
  EXPECT_FALSE(cache.Contains(1, 1, 0));
  EXPECT_FALSE(cache.Contains(2, 0, 0));
  cache.Drop(1);
  EXPECT_EQ(cache.stats().bricks, 0u);
  EXPECT_EQ(cache.stats().bytes, 0u);
}

TEST(BrickCache, DecodesAMissingBrickOnceForConcurrentRequests) {
  BrickCache cache(1 << 20);
  std::atomic<int> decodes{0};
  std::vector<std::thread> threads;
  std::atomic<int> ok{0};
  for (int i = 0; i < 8; ++i) {
    threads.emplace_back([&] {
      auto r = cache.Get(7, 2, 5, [&]() -> absl::StatusOr<BrickSamples> {
        ++decodes;
        std::this_thread::sleep_for(std::chrono::milliseconds(30));
        return Samples(5);
      });
      if (r.ok() && (*r)->front() == 5) ++ok;
    });
  }
  for (auto& t : threads) t.join();
  EXPECT_EQ(decodes.load(), 1);
  EXPECT_EQ(ok.load(), 8);
}

TEST(BrickCache, ErrorsAreReturnedAndNotCachedAndOversizedBricksAreNotKept) {
  BrickCache cache(100 * sizeof(float));
  auto bad = cache.Get(1, 0, 0, []() -> absl::StatusOr<BrickSamples> { return absl::DataLossError("brick 0: CRC"); });
  ASSERT_FALSE(bad.ok());
  EXPECT_EQ(bad.status().code(), absl::StatusCode::kDataLoss);
  EXPECT_FALSE(cache.Contains(1, 0, 0));
  auto big = cache.Get(1, 0, 1, []() -> absl::StatusOr<BrickSamples> { return Samples(1, 1000); });
  ASSERT_TRUE(big.ok());
  EXPECT_EQ((*big)->size(), 1000u);
  EXPECT_FALSE(cache.Contains(1, 0, 1));
  EXPECT_EQ(cache.stats().bytes, 0u);
}

// Not a multiple of the 32-voxel brick, negative values, two frames.
Study Phantom() {
  Study s = Study::Create({70, 45, 37, 2}, VoxelType::kI16).value();
  s.modality = "CT";
  for (int64_t t = 0; t < 2; ++t) {
    auto f = s.Frame<int16_t>(t);
    for (int64_t z = 0; z < 37; ++z)
      for (int64_t y = 0; y < 45; ++y)
        for (int64_t x = 0; x < 70; ++x) {
          const double r2 = (x - 20 - 8 * t) * (x - 20 - 8 * t) + (y - 22) * (y - 22) + (z - 18) * (z - 18);
          f[s.Index(x, y, z)] = static_cast<int16_t>(r2 < 144 ? 1500 : -1000 + (x * 7 + y * 3 + z) % 50);
        }
  }
  return s;
}

// A "decoder" that cuts boxes from the study in memory, counting its calls.
DecodingBrickSource::DecodeRegion CutFrom(const Study& s, std::atomic<int>* calls) {
  return [&s, calls](int64_t t, const Box& box) -> absl::StatusOr<Study> {
    if (calls) ++*calls;
    Study out = Study::Create({box.size(0), box.size(1), box.size(2), 1}, s.type()).value();
    auto dst = out.Frame<int16_t>(0);
    auto src = s.Frame<int16_t>(t);
    size_t i = 0;
    for (int64_t z = box.lo[2]; z < box.hi[2]; ++z)
      for (int64_t y = box.lo[1]; y < box.hi[1]; ++y)
        for (int64_t x = box.lo[0]; x < box.hi[0]; ++x) dst[i++] = src[s.Index(x, y, z)];
    return out;
  };
}

std::string TempDir() {
  char tmpl[] = "/tmp/voxcast_cache_XXXXXX";
  return mkdtemp(tmpl);
}

TEST(DecodingBrickSource, BricksAndRangesEqualThoseCutFromTheDecodedVolume) {
  const Study s = Phantom();
  StudyBrickSource reference(s);
  BrickCache cache(64 << 20);
  DecodingBrickSource source(s.dims(), reference.StudyRange(), CutFrom(s, nullptr), cache, nullptr, "", "phantom");
  ASSERT_EQ(source.layout().count(), reference.layout().count());
  for (int64_t t = 0; t < 2; ++t) {
    const auto a = source.Ranges(t).value(), b = reference.Ranges(t).value();
    ASSERT_EQ(a.size(), b.size());
    for (size_t i = 0; i < a.size(); ++i) {
      EXPECT_EQ(a[i].min, b[i].min) << "frame " << t << " brick " << i;
      EXPECT_EQ(a[i].max, b[i].max) << "frame " << t << " brick " << i;
    }
    for (int64_t i = 0; i < source.layout().count(); ++i) {
      EXPECT_EQ(*source.Load(t, i).value(), *reference.Load(t, i).value()) << "frame " << t << " brick " << i;
    }
  }
  EXPECT_EQ(source.Load(2, 0).status().code(), absl::StatusCode::kOutOfRange);
  EXPECT_EQ(source.Load(0, source.layout().count()).status().code(), absl::StatusCode::kOutOfRange);
}

TEST(DecodingBrickSource, RangeTableIsKeptOnDiskAndADamagedOneIsRecomputed) {
  const Study s = Phantom();
  const std::string dir = TempDir();
  auto objects = OpenFileObjectStore(dir).value();
  const std::string key = "derived/esw.ranges", path = dir + "/" + key;
  BrickCache cache(64 << 20);
  std::atomic<int> calls{0};
  std::vector<BrickRange> first;
  {
    DecodingBrickSource source(s.dims(), {-1000, 1500}, CutFrom(s, &calls), cache, objects.get(), key, "phantom");
    first = source.Ranges(1).value();
  }
  ASSERT_TRUE(std::filesystem::exists(path));
  EXPECT_EQ(calls.load(), 2);  // one full decode per frame
  {
    // The table comes from the file: no decode at all.
    auto failing = [](int64_t, const Box&) -> absl::StatusOr<Study> { return absl::DataLossError("no"); };
    DecodingBrickSource source(s.dims(), {-1000, 1500}, failing, cache, objects.get(), key, "phantom");
    const auto again = source.Ranges(1).value();
    ASSERT_EQ(again.size(), first.size());
    for (size_t i = 0; i < first.size(); ++i) EXPECT_EQ(again[i].max, first[i].max);
  }
  {
    std::fstream f(path, std::ios::in | std::ios::out | std::ios::binary);
    f.seekp(50);
    f.put('\x7f');
  }
  calls = 0;
  {
    DecodingBrickSource source(s.dims(), {-1000, 1500}, CutFrom(s, &calls), cache, objects.get(), key, "phantom");
    const auto fixed = source.Ranges(1).value();
    EXPECT_EQ(calls.load(), 2) << "a damaged table must be recomputed, not trusted";
    for (size_t i = 0; i < first.size(); ++i) EXPECT_EQ(fixed[i].max, first[i].max);
  }
  EXPECT_FALSE(BrickRangeTable::Parse("short", "x", s.dims()).ok());
  std::filesystem::remove_all(dir);
}

TEST(DecodingBrickSource, RendersDecodeOnlyTheBricksTheSceneNeedsAndMatchTheInMemoryRender) {
  const Study s = Phantom();
  StudyBrickSource reference(s);
  BrickCache cache(64 << 20);
  std::atomic<int> calls{0};
  DecodingBrickSource source(s.dims(), reference.StudyRange(), CutFrom(s, &calls), cache, nullptr, "", "phantom");
  (void)source.Ranges(0).value();
  calls = 0;
  RenderRequest req;
  req.width = 96;
  req.height = 80;
  req.camera.azimuth_deg = 30;
  req.camera.elevation_deg = 20;
  // Only the sphere (1500) is visible; the noisy background (-1000..-951) is transparent.
  req.tf = TransferFunction::Create(TfSpace::kStored, {{0, {1, 1, 1, 0}}, {1000, {1, 0.8f, 0.6f, 0}}, {1500, {1, 0.8f, 0.6f, 0.8f}}})
               .value();
  CpuRayCaster a(2), b(2);
  const RenderImage x = a.Render(s, source, req).value();
  const RenderImage y = b.Render(s, reference, req).value();
  EXPECT_EQ(x.rgba, y.rgba);
  EXPECT_GT(x.stats.bricks_skipped, 0);
  EXPECT_EQ(calls.load(), x.stats.bricks_total - x.stats.bricks_skipped) << "one decode per needed brick";
  EXPECT_LT(calls.load(), x.stats.bricks_total);
  // Prefetching the next frame's bricks makes its render hit the cache only.
  RenderRequest next = req;
  next.frame = 1;
  std::vector<uint8_t> needed(source.layout().count(), 1);
  source.Prefetch(1, needed);
  source.WaitForPrefetch();
  EXPECT_EQ(cache.stats().prefetched, static_cast<uint64_t>(source.layout().count()));
  const uint64_t misses = cache.stats().misses;
  CpuRayCaster c(2);
  ASSERT_TRUE(c.Render(s, source, next).ok());
  EXPECT_EQ(cache.stats().misses, misses);
}

TEST(DecodingBrickSource, EswDecodedBricksRenderAsTheDecodedFrame) {
  const Study s = Phantom();
  esw::EswOptions o;
  std::string bytes;
  ASSERT_TRUE(esw::EncodeEsw(s, o, bytes).ok());
  auto reader = esw::EswReader::Open(container::MemorySource(bytes, "phantom.esw")).value();
  BrickCache cache(64 << 20);
  StudyBrickSource raw(s);
  DecodingBrickSource source(
      s.dims(), raw.StudyRange(), [&](int64_t t, const Box& box) { return reader->DecodeRegion(t, box); }, cache,
      nullptr, "", "phantom.esw");
  const Study shell = Study::Shell(reader->metadata(), reader->dims(), reader->type());
  EXPECT_FALSE(shell.has_voxels());
  for (int64_t t = 0; t < 2; ++t) {
    const Study frame = reader->DecodeFrame(t).value();
    StudyBrickSource decoded(frame, raw.StudyRange());
    RenderRequest req;
    req.width = req.height = 64;
    req.camera.azimuth_deg = -40;
    req.tf = TransferFunction::Preset("ct-bone").value();
    RenderRequest r0 = req;
    r0.frame = 0;
    // The decoded frame alone cannot know the series' visible part (Camera::fit); it is
    // told, as a frame cut from a series is told the series' range.
    r0.camera.visible = VisibleBox(req, source, BakeForRendering(req, shell, raw.StudyRange())).value();
    req.frame = t;
    CpuRayCaster a(2), b(2);
    EXPECT_EQ(a.Render(shell, source, req).value().rgba, b.Render(frame, decoded, r0).value().rgba) << "frame " << t;
  }
}

}  // namespace
}  // namespace voxcast
