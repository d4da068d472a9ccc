// Golden files of both container formats (tests/golden/): small ESW and KeyBlock files the
// encoders wrote from seeded integer phantoms. The test holds the format to its bytes:
//   (a) encoding the same phantom with the same options gives the committed file exactly
//       (the encoders are single-threaded and deterministic), and
//   (b) each committed file opens, decodes to the phantom within the codec's error (exactly
//       where the settings are lossless), and its unit plans still read: a sparse copy
//       holding only the planned units decodes what the whole file decodes.
// A format change that moves a byte fails (a); a reader that stops reading old files fails
// (b). To write the files again (only with a format change, which lands with its spec):
//   VOXCAST_WRITE_GOLDEN=tests/golden build/voxcast_container_golden_test
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <fstream>
#include <functional>
#include <limits>
#include <memory>
#include <random>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

#include <gtest/gtest.h>

#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "common/codec/esw/decoder.h"
#include "common/codec/esw/encoder.h"
#include "common/codec/esw/unit_plan.h"
#include "common/codec/keyblock/decoder.h"
#include "common/codec/keyblock/encoder.h"
#include "common/codec/keyblock/unit_plan.h"
#include "common/volume/box.h"
#include "common/volume/study.h"
#include "tests/testing/sparse_copy.h"

namespace voxcast {
namespace {

using container::MemorySource;
using container::PlannedUnit;
using testing::Concat;
using testing::SameVoxels;
using testing::Sparse;

// ---- Phantoms ---------------------------------------------------------------------------

// Integer arithmetic and raw mt19937 draws only (the engine's sequence is fixed by the
// standard; distributions and libm are not), so the phantom, and with it the golden bytes,
// is the same on every host. A background ramp in x, a sphere of value `hi` moving by `step`
// voxels per frame, a static texture of period 5 and `noise` (0: none) of fresh noise per
// voxel per frame; stored values lo..hi.
Study GoldenPhantom(Dims d, VoxelType type, int bits, int lo, int hi, uint32_t seed, std::array<int, 3> step,
                    int noise) {
  Study s = Study::Create(d, type).value();
  s.bits_stored = bits;
  s.spacing = {0.75, 0.8, 1.25};
  s.origin = {-12.5, 30, 4};
  s.modality = "CT";
  s.patient_id = "GOLDEN";
  s.study_uid = "1.2.826.0.1.3680043.2.1125.1";
  s.series_uid = "1.2.826.0.1.3680043.2.1125.1.2";
  s.series_description = "golden phantom";
  s.source_format = "synthetic";
  s.frame_times_s.clear();
  for (int64_t t = 0; t < d.t; ++t) s.frame_times_s.push_back(0.5 * static_cast<double>(t));
  std::mt19937 rng(seed);
  const int64_t span = hi - lo;
  const int64_t r = std::max<int64_t>(3, std::min({d.x, d.y, d.z}) / 3);
  for (int64_t t = 0; t < d.t; ++t) {
    const int64_t cx = d.x / 3 + step[0] * t, cy = d.y / 2 + step[1] * t, cz = d.z / 2 + step[2] * t;
    for (int64_t z = 0; z < d.z; ++z)
      for (int64_t y = 0; y < d.y; ++y)
        for (int64_t x = 0; x < d.x; ++x) {
          int64_t v = lo + span / 8 + span * x / (4 * d.x);
          v += ((x + 2 * y + 3 * z) % 5) * (span / 64);
          const int64_t q = (x - cx) * (x - cx) + (y - cy) * (y - cy) + (z - cz) * (z - cz);
          if (q <= r * r) v = hi - span / 10 + (q * (span / 20)) / (r * r);
          if (noise > 0) v += static_cast<int64_t>(rng() % (2 * noise + 1)) - noise;
          v = std::clamp<int64_t>(v, lo, hi);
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

// ---- The cases --------------------------------------------------------------------------

enum class Codec { kEsw, kKeyBlock };

struct GoldenCase {
  std::string file;  // under tests/golden
  Codec codec;
  std::function<Study()> phantom;
  esw::EswOptions esw;
  keyblock::KeyBlockOptions keyblock;
};

GoldenCase Case(std::string file, Codec codec, std::function<Study()> phantom) {
  GoldenCase g;
  g.file = std::move(file);
  g.codec = codec;
  g.phantom = std::move(phantom);
  return g;
}

// The ESW goldens were written by the thesis's scheme, before the encoder's default error
// bound (issue 20): their cases keep it off. The bound changes which cubes are corrected, not
// the format; esw_max_error.esw holds corrected cubes.
GoldenCase Esw(std::string file, std::function<Study()> phantom) {
  GoldenCase g = Case(std::move(file), Codec::kEsw, std::move(phantom));
  g.esw.max_error_of_range = 0;
  return g;
}

std::vector<GoldenCase> Cases() {
  std::vector<GoldenCase> c;
  // The thesis's defaults, zstd on.
  c.push_back(Esw("esw_default_zstd.esw", [] {
    return GoldenPhantom({45, 38, 21, 1}, VoxelType::kI16, 12, -1024, 1400, 11, {0, 0, 0}, 6);
  }));
  c.push_back(Esw("esw_entropy_none.esw", [] {
    return GoldenPhantom({35, 27, 13, 1}, VoxelType::kI16, 12, -800, 900, 12, {0, 0, 0}, 6);
  }));
  c.back().esw.zstd = false;
  c.push_back(Esw("esw_motion_4d.esw", [] {
    return GoldenPhantom({37, 29, 19, 4}, VoxelType::kI16, 12, -500, 1500, 13, {1, 0, 1}, 4);
  }));
  c.back().esw.motion = true;
  c.back().esw.gop = 8;
  c.push_back(Esw("esw_max_error.esw", [] {
    return GoldenPhantom({33, 30, 17, 1}, VoxelType::kI16, 12, -1000, 1000, 14, {0, 0, 0}, 12);
  }));
  c.back().esw.max_error = 3;
  // Static texture, no fresh noise: background blocks repeat from frame to frame, so
  // KeyBlocks are shared; two groups of frames.
  c.push_back(Case("keyblock_4d.kbk", Codec::kKeyBlock, [] {
    return GoldenPhantom({21, 19, 11, 4}, VoxelType::kI16, 12, -600, 1200, 15, {2, 1, 0}, 0);
  }));
  c.back().keyblock.block = {8, 8, 8};
  c.back().keyblock.gof = 2;
  return c;
}

std::string Encode(const GoldenCase& g, const Study& s) {
  std::string out;
  if (g.codec == Codec::kEsw) {
    auto st = esw::EncodeEsw(s, g.esw, out);
    EXPECT_TRUE(st.ok()) << g.file << ": " << st.status();
  } else {
    auto st = keyblock::EncodeKeyBlock(s, g.keyblock, out);
    EXPECT_TRUE(st.ok()) << g.file << ": " << st.status();
  }
  return out;
}

std::string GoldenPath(const std::string& file) { return absl::StrCat(VOXCAST_SOURCE_DIR, "/tests/golden/", file); }

bool ReadFile(const std::string& path, std::string& out) {
  std::ifstream f(path, std::ios::binary);
  if (!f) return false;
  std::ostringstream ss;
  ss << f.rdbuf();
  out = ss.str();
  return true;
}

// The committed file of every case of `codec`, with its case (a missing file fails the test).
std::vector<std::pair<GoldenCase, std::string>> Goldens(Codec codec) {
  std::vector<std::pair<GoldenCase, std::string>> out;
  for (const GoldenCase& g : Cases()) {
    if (g.codec != codec) continue;
    std::string bytes;
    if (!ReadFile(GoldenPath(g.file), bytes)) {
      ADD_FAILURE() << "cannot read " << GoldenPath(g.file);
      continue;
    }
    out.emplace_back(g, std::move(bytes));
  }
  return out;
}

// Generator mode: VOXCAST_WRITE_GOLDEN=DIR writes every case's file to DIR.
const char* WriteDir() { return std::getenv("VOXCAST_WRITE_GOLDEN"); }

int64_t VoxelAt(const Study& s, int64_t t, int64_t i) {
  switch (s.type()) {
    case VoxelType::kU8: return s.Frame<uint8_t>(t)[i];
    case VoxelType::kI16: return s.Frame<int16_t>(t)[i];
    case VoxelType::kU16: return s.Frame<uint16_t>(t)[i];
    case VoxelType::kF32: return static_cast<int64_t>(s.Frame<float>(t)[i]);
  }
  return 0;
}

struct Error {
  int64_t max_abs = 0;
  double psnr_db = std::numeric_limits<double>::infinity();  // peak: the phantom's max - min
};

Error Compare(const Study& want, const Study& got) {
  Error e;
  int64_t lo = std::numeric_limits<int64_t>::max(), hi = std::numeric_limits<int64_t>::min();
  double sq = 0;
  const int64_t n = want.dims().VoxelsPerFrame();
  for (int64_t t = 0; t < want.dims().t; ++t)
    for (int64_t i = 0; i < n; ++i) {
      const int64_t a = VoxelAt(want, t, i), b = VoxelAt(got, t, i);
      lo = std::min(lo, a), hi = std::max(hi, a);
      e.max_abs = std::max<int64_t>(e.max_abs, std::abs(a - b));
      sq += static_cast<double>(a - b) * static_cast<double>(a - b);
    }
  const double mse = sq / static_cast<double>(n * want.dims().t);
  if (mse > 0) e.psnr_db = 10 * std::log10(static_cast<double>(hi - lo) * static_cast<double>(hi - lo) / mse);
  return e;
}

// A committed file opened by `Reader` and every frame it decodes, checked to have the
// phantom's grid and metadata; an error where the reader fails or the grid differs.
template <typename Reader>
struct Decoded {
  std::unique_ptr<Reader> reader;
  Study study;
};
template <typename Reader>
absl::StatusOr<Decoded<Reader>> OpenAndDecode(const std::string& bytes, const std::string& name, const Study& want) {
  Decoded<Reader> d;
  VOXCAST_ASSIGN_OR_RETURN(d.reader, Reader::Open(MemorySource(bytes, name)));
  VOXCAST_ASSIGN_OR_RETURN(d.study, d.reader->DecodeAll());
  if (!(d.study.dims() == want.dims()) || d.study.type() != want.type()) {
    return absl::InternalError("decoded grid or voxel type differs from the phantom's");
  }
  EXPECT_EQ(d.study.spacing, want.spacing);
  EXPECT_EQ(d.study.origin, want.origin);
  EXPECT_EQ(d.study.patient_id, want.patient_id);
  EXPECT_EQ(d.study.series_description, want.series_description);
  EXPECT_EQ(d.study.frame_times_s, want.frame_times_s);
  return d;
}

// A box inside the frame that crosses block and brick edges and does not start at 0.
Box InnerBox(const Dims& d) {
  return Box{{d.x / 4, d.y / 3, 1}, {std::min(d.x, d.x / 4 + 24), std::min(d.y, d.y / 3 + 11), d.z}};
}

// ---- (a) byte identity --------------------------------------------------------------------

TEST(ContainerGolden, EncodersAreDeterministic) {
  for (const GoldenCase& g : Cases()) {
    const Study s = g.phantom();
    EXPECT_EQ(Encode(g, s), Encode(g, s)) << g.file << ": two encodes of one phantom differ";
  }
}

TEST(ContainerGolden, EncodingThePhantomsGivesTheGoldenBytes) {
  if (const char* dir = WriteDir()) {
    for (const GoldenCase& g : Cases()) {
      const std::string bytes = Encode(g, g.phantom());
      std::ofstream f(absl::StrCat(dir, "/", g.file), std::ios::binary | std::ios::trunc);
      ASSERT_TRUE(f) << dir << "/" << g.file;
      f.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
      std::cout << "wrote " << dir << "/" << g.file << " (" << bytes.size() << " bytes)\n";
    }
    GTEST_SKIP() << "golden files written to " << dir;
  }
  for (const GoldenCase& g : Cases()) {
    SCOPED_TRACE(g.file);
    std::string golden;
    ASSERT_TRUE(ReadFile(GoldenPath(g.file), golden)) << GoldenPath(g.file);
    const std::string bytes = Encode(g, g.phantom());
    ASSERT_EQ(bytes.size(), golden.size()) << "the encoder's output changed size";
    const auto diff = std::mismatch(bytes.begin(), bytes.end(), golden.begin());
    EXPECT_TRUE(diff.first == bytes.end()) << "first differing byte at offset " << (diff.first - bytes.begin());
  }
}

// ---- (b) the committed files decode -------------------------------------------------------

TEST(ContainerGolden, GoldenEswFilesDecodeToThePhantom) {
  if (WriteDir()) GTEST_SKIP() << "writing golden files";
  for (const auto& [g, golden] : Goldens(Codec::kEsw)) {
    SCOPED_TRACE(g.file);
    const Study want = g.phantom();
    auto decoded = OpenAndDecode<esw::EswReader>(golden, g.file, want);
    ASSERT_TRUE(decoded.ok()) << decoded.status();
    auto& reader = decoded->reader;
    const Study& got = decoded->study;
    EXPECT_EQ((reader->index().flags & esw::kFlagZstd) != 0, g.esw.zstd);
    // The decoder reconstructs exactly what the closed-loop encoder did: its reported error
    // is the error of the committed file.
    esw::EncodeProgress last;
    esw::EswOptions o = g.esw;
    o.progress = [&last](const esw::EncodeProgress& p) {
      last = p;
      return true;
    };
    std::string again;
    auto stats = esw::EncodeEsw(want, o, again);
    ASSERT_TRUE(stats.ok()) << stats.status();
    const Error e = Compare(want, got);
    EXPECT_EQ(static_cast<double>(e.max_abs), last.max_abs_err);
    EXPECT_GT(e.psnr_db, 30) << "max abs error " << e.max_abs;
    if (g.esw.max_error >= 0) {
      EXPECT_LE(e.max_abs, g.esw.max_error);
      EXPECT_GT(stats->frames[0].corrected, 0) << "the bound needed no residual correction";
      EXPECT_GT(reader->index().frames[0].correction_step, 0);
    }
    if (g.esw.motion && want.dims().t > 1) {
      EXPECT_EQ(reader->index().frames[1].kind, esw::FrameKind::kPredicted);
    }
  }
}

TEST(ContainerGolden, GoldenKeyBlockFileDecodesToThePhantom) {
  if (WriteDir()) GTEST_SKIP() << "writing golden files";
  for (const auto& [g, golden] : Goldens(Codec::kKeyBlock)) {
    SCOPED_TRACE(g.file);
    const Study want = g.phantom();
    auto decoded = OpenAndDecode<keyblock::KeyBlockReader>(golden, g.file, want);
    ASSERT_TRUE(decoded.ok()) << decoded.status();
    auto& reader = decoded->reader;
    const Study& got = decoded->study;
    const keyblock::KeyBlockIndex& x = reader->index();
    EXPECT_EQ(x.groups.size(), 2u);
    int64_t keyblocks = 0;
    for (const auto& gof : x.groups) keyblocks += gof.keyblocks;
    EXPECT_LT(keyblocks, keyblock::BlocksPerFrame(x) * x.dims.t) << "no KeyBlock is shared";
    // A KeyBlock is a cluster centroid within D_thres (on the 0..255 scale) of its blocks.
    const Error e = Compare(want, got);
    EXPECT_GT(e.psnr_db, 35) << "max abs error " << e.max_abs;
    // The player (the LVN scheme) yields the same frames as random access.
    keyblock::KeyBlockPlayer player(*reader);
    for (int64_t t = 0; t < x.dims.t; ++t) {
      auto frame = player.Next();
      ASSERT_TRUE(frame.ok()) << frame.status();
      auto random = reader->DecodeFrame(t);
      ASSERT_TRUE(random.ok()) << random.status();
      EXPECT_TRUE(SameVoxels(*frame, *random)) << "frame " << t;
    }
  }
}

// ---- (b) the unit plans of the committed files still read ---------------------------------

TEST(ContainerGolden, GoldenEswPlansRead) {
  if (WriteDir()) GTEST_SKIP() << "writing golden files";
  for (const auto& [g, golden] : Goldens(Codec::kEsw)) {
    SCOPED_TRACE(g.file);
    auto full = esw::EswReader::Open(MemorySource(golden, g.file)).value();
    const esw::EswIndex& x = full->index();
    auto layout = esw::PlanEswLayout(*MemorySource(golden, g.file));
    ASSERT_TRUE(layout.ok()) << layout.status();
    ASSERT_EQ(layout->size(), 4u);
    EXPECT_EQ(layout->front().what, "header");
    EXPECT_EQ(layout->back().what, "footer");
    for (int64_t t = 0; t < x.dims.t; ++t) {
      for (const Box& box : {WholeFrame(x.dims), InnerBox(x.dims)}) {
        SCOPED_TRACE(absl::StrCat("frame ", t, " box ", box.lo[0], ",", box.lo[1], ",", box.lo[2]));
        auto codebooks = esw::PlanEswCodebooks(x, t);
        auto bricks = esw::PlanEswBricks(x, t, box);
        ASSERT_TRUE(codebooks.ok() && bricks.ok());
        const auto plan = Concat(Concat(*layout, *codebooks), *bricks);
        auto sparse = esw::EswReader::Open(Sparse(golden, plan));
        ASSERT_TRUE(sparse.ok()) << sparse.status();
        auto got = (*sparse)->DecodeRegion(t, box);
        ASSERT_TRUE(got.ok()) << got.status();
        EXPECT_TRUE(SameVoxels(*got, full->DecodeRegion(t, box).value()));
        EXPECT_EQ((*sparse)->stats().units_read, 1 + codebooks->size() + bricks->size());
      }
    }
  }
}

TEST(ContainerGolden, GoldenKeyBlockPlansRead) {
  if (WriteDir()) GTEST_SKIP() << "writing golden files";
  for (const auto& [g, golden] : Goldens(Codec::kKeyBlock)) {
    SCOPED_TRACE(g.file);
    auto full = keyblock::KeyBlockReader::Open(MemorySource(golden, g.file)).value();
    const keyblock::KeyBlockIndex& x = full->index();
    auto source = MemorySource(golden, g.file);
    auto layout = keyblock::PlanKeyBlockLayout(*source);
    ASSERT_TRUE(layout.ok()) << layout.status();
    ASSERT_EQ(layout->size(), 4u);
    for (int64_t t = 0; t < x.dims.t; ++t) {
      auto table = keyblock::ReadKeyBlockTable(x, t, *source);
      ASSERT_TRUE(table.ok()) << table.status();
      EXPECT_EQ(*table, full->FrameTable(t).value());
      for (const Box& box : {WholeFrame(x.dims), InnerBox(x.dims)}) {
        SCOPED_TRACE(absl::StrCat("frame ", t, " box ", box.lo[0], ",", box.lo[1], ",", box.lo[2]));
        auto table_unit = keyblock::PlanKeyBlockTable(x, t);
        auto chunks = keyblock::PlanKeyBlockChunks(x, t, box, *table);
        ASSERT_TRUE(table_unit.ok() && chunks.ok());
        auto sparse = keyblock::KeyBlockReader::Open(Sparse(golden, Concat(Concat(*layout, *table_unit), *chunks)));
        ASSERT_TRUE(sparse.ok()) << sparse.status();
        auto got = (*sparse)->DecodeRegion(t, box);
        ASSERT_TRUE(got.ok()) << got.status();
        EXPECT_TRUE(SameVoxels(*got, full->DecodeRegion(t, box).value()));
      }
    }
  }
}

}  // namespace
}  // namespace voxcast
