// Unit planners (common/codec/{esw,keyblock}/unit_plan.h) and the sparse byte source a
// client decodes from. The readers run on a SparseSource holding only the layout and the
// planned units: the decode must equal the full reader's bit for bit (the plan is enough),
// removing any one planned unit must make it fail with "not fetched" (the plan is minimal
// and the decoder never reads an absent range as zeros), and a damaged byte must be
// DataLoss.
#include <cmath>
#include <cstring>
#include <memory>
#include <random>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "absl/strings/match.h"
#include "common/codec/container/byte_source.h"
#include "common/codec/container/sparse_source.h"
#include "common/codec/container/unit.h"
#include "common/codec/esw/decoder.h"
#include "common/codec/esw/encoder.h"
#include "common/codec/esw/unit_plan.h"
#include "common/codec/keyblock/decoder.h"
#include "common/codec/keyblock/encoder.h"
#include "common/codec/keyblock/unit_plan.h"
#include "common/volume/box.h"
#include "tests/testing/phantoms.h"
#include "tests/testing/sparse_copy.h"

namespace voxcast {
namespace {

using container::PlannedUnit;
using container::SparseSource;
using testing::Concat;
using testing::SameVoxels;
using testing::Sparse;

// Smooth blobs, a texture and seeded noise, moving by `step` voxels per frame (the ESW
// format tests' phantom): predicted frames find real motion.
template <typename T>
Study Phantom(Dims d, VoxelType type, int bits, double lo, double hi, uint32_t seed, std::array<int, 3> step,
              double noise = 8) {
  Study s = testing::BlobPhantom<T>(d, type, bits, lo, hi, seed, step, noise);
  s.spacing = {0.8, 0.9, 1.5};
  s.origin = {-10, 20, 5};
  return s;
}

std::string EncodeEswBytes(const Study& s, const esw::EswOptions& o) {
  std::string bytes;
  auto st = esw::EncodeEsw(s, o, bytes);
  EXPECT_TRUE(st.ok()) << st.status();
  return bytes;
}

std::string EncodeKeyBlockBytes(const Study& s, const keyblock::KeyBlockOptions& o) {
  std::string bytes;
  auto st = keyblock::EncodeKeyBlock(s, o, bytes);
  EXPECT_TRUE(st.ok()) << st.status();
  return bytes;
}

// The whole frame, random boxes, and small boxes beside brick edges (where a predicted
// frame's references reach into neighbouring bricks).
std::vector<Box> TestBoxes(const Dims& d, uint32_t seed, int random) {
  std::vector<Box> boxes = {WholeFrame(d)};
  std::mt19937 rng(seed);
  const int64_t n[3] = {d.x, d.y, d.z};
  for (int i = 0; i < random; ++i) {
    Box b;
    for (int a = 0; a < 3; ++a) {
      b.lo[a] = std::uniform_int_distribution<int64_t>(0, n[a] - 1)(rng);
      b.hi[a] = std::uniform_int_distribution<int64_t>(b.lo[a] + 1, n[a])(rng);
    }
    boxes.push_back(b);
  }
  Box edge;  // just below x = 32, one row, one slice
  edge.lo = {std::min<int64_t>(29, d.x - 2), d.y / 2, d.z / 2};
  edge.hi = {std::min<int64_t>(31, d.x), d.y / 2 + 1, d.z / 2 + 1};
  boxes.push_back(edge);
  boxes.push_back(Box{{d.x - 1, d.y - 1, d.z - 1}, {d.x, d.y, d.z}});  // the last voxel
  return boxes;
}

std::string BoxName(const Box& b) {
  return absl::StrCat("[", b.lo[0], ",", b.lo[1], ",", b.lo[2], ")-[", b.hi[0], ",", b.hi[1], ",", b.hi[2], ")");
}

// ---- SparseSource ---------------------------------------------------------------------

TEST(SparseSource, ReadsWhatItHoldsAndNamesWhatItDoesNot) {
  SparseSource s(100, "study x (esw, fetched)");
  ASSERT_TRUE(s.Add(10, "abcdef").ok());
  char b[8] = {};
  ASSERT_TRUE(s.Read(11, 3, b).ok());
  EXPECT_EQ(std::string(b, 3), "bcd");
  EXPECT_TRUE(s.Read(50, 0, b).ok());
  const absl::Status missing = s.Read(14, 4, b);  // [14, 18): 2 bytes held, 2 not
  EXPECT_EQ(missing.code(), absl::StatusCode::kDataLoss);
  EXPECT_TRUE(absl::StrContains(missing.message(), "[14, 18)")) << missing;
  EXPECT_TRUE(absl::StrContains(missing.message(), "study x (esw, fetched)")) << missing;
  EXPECT_TRUE(absl::StrContains(missing.message(), "not fetched")) << missing;
  EXPECT_EQ(s.Read(0, 4, b).code(), absl::StatusCode::kDataLoss);
  EXPECT_TRUE(absl::StrContains(s.Read(98, 4, b).message(), "past the end"));
  EXPECT_EQ(s.Read(98, 4, b).code(), absl::StatusCode::kDataLoss);
  EXPECT_EQ(s.size(), 100u);
  EXPECT_FALSE(s.Holds(9, 2));
  EXPECT_TRUE(s.Holds(10, 6));
}

TEST(SparseSource, MergesAdjacentAndIdenticalRangesAndRefusesConflictingOnes) {
  SparseSource s(64, "f");
  ASSERT_TRUE(s.Add(0, "0123").ok());
  ASSERT_TRUE(s.Add(8, "89ab").ok());
  EXPECT_EQ(s.ranges(), 2u);
  ASSERT_TRUE(s.Add(4, "4567").ok());  // touches both
  EXPECT_EQ(s.ranges(), 1u);
  EXPECT_EQ(s.held_bytes(), 12u);
  char b[12];
  ASSERT_TRUE(s.Read(0, 12, b).ok());  // one read across three adds
  EXPECT_EQ(std::string(b, 12), "0123456789ab");
  ASSERT_TRUE(s.Add(2, "234567").ok());  // a duplicate inside
  ASSERT_TRUE(s.Add(10, "abcd").ok());   // overlaps and extends
  EXPECT_EQ(s.held_bytes(), 14u);
  const absl::Status conflict = s.Add(6, "6X");
  EXPECT_EQ(conflict.code(), absl::StatusCode::kDataLoss) << conflict;
  ASSERT_TRUE(s.Read(6, 2, b).ok());  // nothing of the refused range was taken
  EXPECT_EQ(std::string(b, 2), "67");
  EXPECT_EQ(s.Add(20, "x").code(), absl::StatusCode::kOk);
  EXPECT_EQ(s.Add(60, "too long").code(), absl::StatusCode::kOutOfRange);
  EXPECT_EQ(s.Add(65, "").code(), absl::StatusCode::kOutOfRange);
  EXPECT_EQ(s.held_bytes(), 15u);
}

// ---- ESW --------------------------------------------------------------------------------

struct EswCase {
  std::string name;
  std::string file;
};

// Every frame, several boxes: layout + planned units decode what the full reader decodes;
// each unit left out fails with "not fetched".
void CheckEswPlans(const std::string& file, uint32_t seed, int random_boxes, bool leave_each_out) {
  auto full = esw::EswReader::Open(container::MemorySource(file, "full.esw")).value();
  const esw::EswIndex& x = full->index();
  const auto layout = esw::PlanEswLayout(*container::MemorySource(file)).value();
  ASSERT_EQ(layout.size(), 4u);
  for (int64_t t = 0; t < x.dims.t; ++t) {
    for (const Box& box : TestBoxes(x.dims, seed + static_cast<uint32_t>(t), random_boxes)) {
      SCOPED_TRACE(absl::StrCat("frame ", t, " box ", BoxName(box)));
      const auto codebooks = esw::PlanEswCodebooks(x, t).value();
      const auto bricks = esw::PlanEswBricks(x, t, box).value();
      const auto plan = Concat(Concat(layout, codebooks), bricks);
      const Study want = full->DecodeRegion(t, box).value();
      auto sparse = esw::EswReader::Open(Sparse(file, plan));
      ASSERT_TRUE(sparse.ok()) << sparse.status();
      auto got = (*sparse)->DecodeRegion(t, box);
      ASSERT_TRUE(got.ok()) << got.status();
      ASSERT_TRUE(SameVoxels(*got, want));
      EXPECT_EQ(got->origin, want.origin);
      // The reader read exactly the planned units: all of them, each once.
      EXPECT_EQ((*sparse)->stats().units_read, 1 + codebooks.size() + bricks.size());
      if (!(box == WholeFrame(x.dims))) {
        EXPECT_LT(container::PlannedBytes(plan), file.size());
      }
      if (!leave_each_out) continue;
      const std::vector<PlannedUnit> units = Concat(codebooks, bricks);
      for (int i = 0; i < static_cast<int>(units.size()); ++i) {
        auto r = esw::EswReader::Open(Sparse(file, Concat(layout, units), static_cast<int>(layout.size()) + i));
        ASSERT_TRUE(r.ok()) << r.status();
        const absl::Status s = (*r)->DecodeRegion(t, box).status();
        EXPECT_EQ(s.code(), absl::StatusCode::kDataLoss) << "without " << units[i].what << ": " << s;
        EXPECT_TRUE(absl::StrContains(s.message(), "not fetched")) << "without " << units[i].what << ": " << s;
      }
    }
  }
  // Open reads each layout unit.
  for (int i = 0; i < static_cast<int>(layout.size()); ++i) {
    const absl::Status s = esw::EswReader::Open(Sparse(file, layout, i)).status();
    EXPECT_TRUE(absl::StrContains(s.message(), "not fetched")) << "without " << layout[i].what << ": " << s;
  }
}

TEST(EswUnitPlan, MotionCompensatedFramesDecodeFromPlannedUnitsAlone) {
  // 70x45x37: no axis a multiple of the 32-voxel brick or of the 4-voxel cube; gop 4 gives
  // key frames 0 and 4 and chains of three predicted frames.
  const Study s = Phantom<uint16_t>({70, 45, 37, 7}, VoxelType::kU16, 12, 0, 4095, 21, {1, 0, 1});
  esw::EswOptions o;
  o.gop = 4;
  o.codebook_bits = 8;
  const std::string file = EncodeEswBytes(s, o);
  auto r = esw::EswReader::Open(container::MemorySource(file)).value();
  ASSERT_EQ(r->index().frames[3].kind, esw::FrameKind::kPredicted);
  ASSERT_EQ(r->index().frames[4].kind, esw::FrameKind::kKey);
  CheckEswPlans(file, 100, 3, /*leave_each_out=*/true);
}

TEST(EswUnitPlan, SharedCodebooksAreFetchedOncePerKeyFrameInterval) {
  const Study s = Phantom<int16_t>({50, 40, 22, 6}, VoxelType::kI16, 12, -1024, 2000, 5, {0, 1, 1});
  esw::EswOptions own, shared;
  own.gop = shared.gop = 3;
  own.codebook_bits = shared.codebook_bits = 8;
  shared.share_codebooks = true;
  const std::string a = EncodeEswBytes(s, own), b = EncodeEswBytes(s, shared);
  auto ra = esw::EswReader::Open(container::MemorySource(a)).value();
  auto rb = esw::EswReader::Open(container::MemorySource(b)).value();
  for (int64_t t = 0; t < 6; ++t) {
    // Own codebooks: one unit per frame on the chain (t % 3 + 1); shared: the key frame's.
    EXPECT_EQ(esw::PlanEswCodebooks(ra->index(), t)->size(), static_cast<size_t>(t % 3 + 1)) << t;
    const auto cb = esw::PlanEswCodebooks(rb->index(), t).value();
    ASSERT_EQ(cb.size(), 1u) << t;
    EXPECT_EQ(cb[0].offset, rb->index().frames[t / 3 * 3].codebooks.offset);
  }
  CheckEswPlans(b, 200, 2, /*leave_each_out=*/true);
}

TEST(EswUnitPlan, UncompressedCompactFilesWithASmallWindow) {
  const Study s = Phantom<uint8_t>({40, 66, 20, 5}, VoxelType::kU8, 8, 0, 255, 8, {1, 1, 0}, 3);
  esw::EswOptions o;
  o.gop = 5;
  o.zstd = false;
  o.compact = true;
  o.window = 3;
  o.codebook_bits = 8;
  CheckEswPlans(EncodeEswBytes(s, o), 300, 4, /*leave_each_out=*/false);
}

TEST(EswUnitPlan, PredictedFramesPlanTheirReferencesGrownByTheSearchWindow) {
  const Study s = Phantom<uint16_t>({70, 45, 37, 3}, VoxelType::kU16, 12, 0, 4095, 4, {1, 0, 0});
  esw::EswOptions o;
  o.gop = 3;
  o.codebook_bits = 8;
  const std::string file = EncodeEswBytes(s, o);
  auto r = esw::EswReader::Open(container::MemorySource(file)).value();
  const esw::EswIndex& x = r->index();
  ASSERT_EQ(x.frames[1].window, 7);
  // Voxels x 29..30 lie in brick x 0; their cubes (28..31) grown by 7 reach x 21..38 of frame
  // 0, bricks x 0 and 1; frame 0 (key) takes no growth.
  const Box box{{29, 3, 3}, {31, 4, 4}};
  auto bricks_of = [&](const std::vector<PlannedUnit>& plan, int64_t t) {
    std::vector<uint64_t> in;
    for (const PlannedUnit& u : plan)
      for (size_t b = 0; b < x.frames[t].bricks.size(); ++b)
        if (x.frames[t].bricks[b].offset == u.offset) in.push_back(b);
    return in;
  };
  const auto p0 = esw::PlanEswBricks(x, 0, box).value();
  EXPECT_EQ(bricks_of(p0, 0), std::vector<uint64_t>({0}));
  const auto p1 = esw::PlanEswBricks(x, 1, box).value();
  EXPECT_EQ(bricks_of(p1, 1), std::vector<uint64_t>({0}));
  EXPECT_EQ(bricks_of(p1, 0), std::vector<uint64_t>({0, 1}));
  // Frame 2: frame 1 grown by 7 (x 21..38: bricks 0, 1), frame 0 grown twice (x 13..46).
  const auto p2 = esw::PlanEswBricks(x, 2, box).value();
  EXPECT_EQ(bricks_of(p2, 2), std::vector<uint64_t>({0}));
  EXPECT_EQ(bricks_of(p2, 1), std::vector<uint64_t>({0, 1}));
  EXPECT_EQ(bricks_of(p2, 0), std::vector<uint64_t>({0, 1}));
  EXPECT_EQ(p2.size(), 5u);
}

TEST(EswUnitPlan, RefusesFramesAndBoxesOutsideTheStudy) {
  const Study s = Phantom<uint16_t>({20, 20, 9, 2}, VoxelType::kU16, 12, 0, 4095, 1, {0, 0, 0});
  const std::string file = EncodeEswBytes(s, esw::EswOptions{});
  auto r = esw::EswReader::Open(container::MemorySource(file)).value();
  const esw::EswIndex& x = r->index();
  EXPECT_EQ(esw::PlanEswCodebooks(x, 2).status().code(), absl::StatusCode::kOutOfRange);
  EXPECT_EQ(esw::PlanEswCodebooks(x, -1).status().code(), absl::StatusCode::kOutOfRange);
  EXPECT_EQ(esw::PlanEswBricks(x, 2, WholeFrame(x.dims)).status().code(), absl::StatusCode::kOutOfRange);
  EXPECT_EQ(esw::PlanEswBricks(x, 0, Box{{0, 0, 0}, {21, 5, 5}}).status().code(), absl::StatusCode::kOutOfRange);
  EXPECT_EQ(esw::PlanEswBricks(x, 0, Box{{-1, 0, 0}, {5, 5, 5}}).status().code(), absl::StatusCode::kOutOfRange);
  EXPECT_EQ(esw::PlanEswBricks(x, 0, Box{{3, 0, 0}, {3, 5, 5}}).status().code(), absl::StatusCode::kOutOfRange);
  EXPECT_EQ(esw::PlanEswLayout(*container::MemorySource(file.substr(0, file.size() - 1))).status().code(),
            absl::StatusCode::kDataLoss);
}

TEST(EswUnitPlan, ADamagedByteInAnyFetchedUnitIsDataLoss) {
  const Study s = Phantom<uint16_t>({40, 36, 20, 4}, VoxelType::kU16, 12, 0, 4095, 9, {1, 0, 1});
  esw::EswOptions o;
  o.gop = 4;
  o.codebook_bits = 8;
  const std::string file = EncodeEswBytes(s, o);
  auto full = esw::EswReader::Open(container::MemorySource(file)).value();
  const auto layout = esw::PlanEswLayout(*container::MemorySource(file)).value();
  const int64_t t = 3;
  const auto units = Concat(esw::PlanEswCodebooks(full->index(), t).value(),
                            esw::PlanEswBricks(full->index(), t, WholeFrame(full->dims())).value());
  const auto plan = Concat(layout, units);
  for (int i = 0; i < static_cast<int>(plan.size()); ++i) {
    if (plan[i].what == "header" || plan[i].what == "footer") continue;  // checked by their magic
    auto r = esw::EswReader::Open(Sparse(file, plan, -1, i));
    absl::Status st = r.status();
    if (r.ok()) st = (*r)->DecodeFrame(t).status();
    EXPECT_EQ(st.code(), absl::StatusCode::kDataLoss) << plan[i].what << ": " << st;
    EXPECT_TRUE(absl::StrContains(st.message(), "CRC32C mismatch")) << plan[i].what << ": " << st;
  }
}

// ---- KeyBlock -------------------------------------------------------------------------

void CheckKeyBlockPlans(const std::string& file, uint32_t seed, int random_boxes, bool leave_each_out) {
  auto full = keyblock::KeyBlockReader::Open(container::MemorySource(file, "full.kbk")).value();
  const keyblock::KeyBlockIndex& x = full->index();
  auto file_source = container::MemorySource(file);
  const auto layout = keyblock::PlanKeyBlockLayout(*file_source).value();
  ASSERT_EQ(layout.size(), 4u);
  for (int64_t t = 0; t < x.dims.t; ++t) {
    const auto table_unit = keyblock::PlanKeyBlockTable(x, t).value();
    const auto table = keyblock::ReadKeyBlockTable(x, t, *file_source).value();
    for (const Box& box : TestBoxes(x.dims, seed + static_cast<uint32_t>(t), random_boxes)) {
      SCOPED_TRACE(absl::StrCat("frame ", t, " box ", BoxName(box)));
      const auto chunks = keyblock::PlanKeyBlockChunks(x, t, box, table).value();
      const auto units = Concat(table_unit, chunks);
      const auto plan = Concat(layout, units);
      const Study want = full->DecodeRegion(t, box).value();
      auto sparse = keyblock::KeyBlockReader::Open(Sparse(file, plan));
      ASSERT_TRUE(sparse.ok()) << sparse.status();
      auto got = (*sparse)->DecodeRegion(t, box);
      ASSERT_TRUE(got.ok()) << got.status();
      ASSERT_TRUE(SameVoxels(*got, want));
      EXPECT_EQ(got->origin, want.origin);
      if (!(box == WholeFrame(x.dims))) {
        EXPECT_LT(container::PlannedBytes(plan), file.size());
      }
      if (!leave_each_out) continue;
      for (int i = 0; i < static_cast<int>(units.size()); ++i) {
        auto r = keyblock::KeyBlockReader::Open(Sparse(file, plan, static_cast<int>(layout.size()) + i));
        ASSERT_TRUE(r.ok()) << r.status();
        const absl::Status s = (*r)->DecodeRegion(t, box).status();
        EXPECT_EQ(s.code(), absl::StatusCode::kDataLoss) << "without " << units[i].what << ": " << s;
        EXPECT_TRUE(absl::StrContains(s.message(), "not fetched")) << "without " << units[i].what << ": " << s;
      }
    }
  }
  for (int i = 0; i < static_cast<int>(layout.size()); ++i) {
    const absl::Status s = keyblock::KeyBlockReader::Open(Sparse(file, layout, i)).status();
    EXPECT_TRUE(absl::StrContains(s.message(), "not fetched")) << "without " << layout[i].what << ": " << s;
  }
}

TEST(KeyBlockUnitPlan, GroupsOfFramesWithSeveralChunksDecodeFromPlannedUnitsAlone) {
  // 45x38x21 in anisotropic 4x4x3 blocks (12x10x7 = 840 a frame), noisy so most blocks are
  // their own KeyBlock: groups of 3 frames need more than one 1024-KeyBlock chunk.
  const Study s = Phantom<uint16_t>({45, 38, 21, 7}, VoxelType::kU16, 12, 0, 4095, 31, {1, 0, 0}, 40);
  keyblock::KeyBlockOptions o;
  o.block = {4, 4, 3};
  o.dthres = 0.02;
  o.gof = 3;
  const std::string file = EncodeKeyBlockBytes(s, o);
  auto r = keyblock::KeyBlockReader::Open(container::MemorySource(file)).value();
  const auto& x = r->index();
  ASSERT_EQ(x.groups.size(), 3u);
  ASSERT_GE(x.groups[0].chunks.size(), 2u) << x.groups[0].keyblocks << " KeyBlocks";
  // A box at the first blocks of frame 0 uses KeyBlocks of first use: chunk 0 only.
  const auto table = keyblock::ReadKeyBlockTable(x, 0, *container::MemorySource(file)).value();
  const auto first = keyblock::PlanKeyBlockChunks(x, 0, Box{{0, 0, 0}, {8, 8, 3}}, table).value();
  ASSERT_EQ(first.size(), 1u);
  EXPECT_EQ(first[0].offset, x.groups[0].chunks[0].offset);
  CheckKeyBlockPlans(file, 400, 3, /*leave_each_out=*/true);
}

TEST(KeyBlockUnitPlan, OneGroupOfCubicBlocks) {
  const Study s = Phantom<uint8_t>({30, 27, 19, 4}, VoxelType::kU8, 8, 0, 255, 6, {0, 1, 0}, 2);
  keyblock::KeyBlockOptions o;
  o.block = {8, 8, 8};
  o.dthres = 0.1;
  CheckKeyBlockPlans(EncodeKeyBlockBytes(s, o), 500, 4, /*leave_each_out=*/true);
}

TEST(KeyBlockUnitPlan, RefusesBadRequestsAndDamagedUnits) {
  const Study s = Phantom<uint16_t>({20, 18, 9, 3}, VoxelType::kU16, 12, 0, 4095, 2, {0, 0, 0});
  keyblock::KeyBlockOptions o;
  o.block = {8, 8, 8};
  o.gof = 2;
  std::string file = EncodeKeyBlockBytes(s, o);
  auto r = keyblock::KeyBlockReader::Open(container::MemorySource(file)).value();
  const auto& x = r->index();
  auto src = container::MemorySource(file);
  const auto table = keyblock::ReadKeyBlockTable(x, 1, *src).value();
  EXPECT_EQ(keyblock::PlanKeyBlockTable(x, 3).status().code(), absl::StatusCode::kOutOfRange);
  EXPECT_EQ(keyblock::ReadKeyBlockTable(x, -1, *src).status().code(), absl::StatusCode::kOutOfRange);
  EXPECT_EQ(keyblock::PlanKeyBlockChunks(x, 1, Box{{0, 0, 0}, {21, 1, 1}}, table).status().code(),
            absl::StatusCode::kOutOfRange);
  EXPECT_EQ(keyblock::PlanKeyBlockChunks(x, 1, Box{{0, 0, 0}, {1, 1, 1}}, {1, 2}).status().code(),
            absl::StatusCode::kInvalidArgument);
  std::vector<uint32_t> bad = table;
  bad[0] = x.groups[0].keyblocks;
  EXPECT_EQ(keyblock::PlanKeyBlockChunks(x, 1, Box{{0, 0, 0}, {1, 1, 1}}, bad).status().code(),
            absl::StatusCode::kDataLoss);
  EXPECT_TRUE(keyblock::PlanKeyBlockChunks(x, 1, Box{{8, 0, 0}, {9, 1, 1}}, bad).ok());  // block 0 not used
  // A damaged table is DataLoss for the planner and for the reader; so is a damaged chunk.
  const auto layout = keyblock::PlanKeyBlockLayout(*src).value();
  const auto units = Concat(keyblock::PlanKeyBlockTable(x, 1).value(),
                            keyblock::PlanKeyBlockChunks(x, 1, WholeFrame(x.dims), table).value());
  const auto plan = Concat(layout, units);
  for (int i = 0; i < static_cast<int>(plan.size()); ++i) {
    if (plan[i].what == "header" || plan[i].what == "footer") continue;
    auto sparse = Sparse(file, plan, -1, i);
    if (plan[i].what == "frame 1 table") {
      EXPECT_EQ(keyblock::ReadKeyBlockTable(x, 1, *sparse).status().code(), absl::StatusCode::kDataLoss);
    }
    auto rr = keyblock::KeyBlockReader::Open(std::move(sparse));
    absl::Status st = rr.status();
    if (rr.ok()) st = (*rr)->DecodeFrame(1).status();
    EXPECT_EQ(st.code(), absl::StatusCode::kDataLoss) << plan[i].what << ": " << st;
    EXPECT_TRUE(absl::StrContains(st.message(), "CRC32C mismatch")) << plan[i].what << ": " << st;
  }
}

}  // namespace
}  // namespace voxcast
