// Byte-flip and truncation sweeps over real encoded files (issue 7): the shared 4-D fMRI
// series encoded with ESW (motion compensation, key frame every 8) and with KeyBlock. Every
// damaged copy must be refused (Open fails, or a frame's decode fails with DataLoss) or
// decode to exactly the voxels of the intact file: never a crash, never wrong voxels
// returned as valid. The same holds through the thin client's path (a sparse copy holding
// only the units one frame needs).
#include <algorithm>
#include <cstdio>
#include <memory>
#include <string>

#include <gtest/gtest.h>

#include "common/codec/container/byte_source.h"
#include "common/codec/container/sparse_source.h"
#include "common/codec/container/unit.h"
#include "common/codec/esw/decoder.h"
#include "common/codec/esw/encoder.h"
#include "common/codec/esw/unit_plan.h"
#include "common/codec/keyblock/decoder.h"
#include "common/codec/keyblock/encoder.h"
#include "common/volume/box.h"
#include "common/volume/volume_io.h"
#include "tests/testing/test_data.h"

namespace voxcast {
namespace {

struct Outcome {
  int refused_at_open = 0, refused_at_decode = 0, decoded_exactly = 0;
};

absl::StatusOr<Study> LoadFmri() {
  auto dir = testing::SharedDataDir();
  if (!dir) return absl::NotFoundError("../shared/data is absent");
  return LoadStudy(*dir + "/mr_fmri4d_ge_epi/dicom");
}

// Positions to damage: every byte of the first and last `edge` bytes (header, index,
// footer) and `inner` evenly spread positions in between.
std::vector<size_t> Positions(size_t size, size_t edge, size_t inner) {
  std::vector<size_t> p;
  for (size_t i = 0; i < std::min(edge, size); ++i) p.push_back(i);
  for (size_t i = size > edge ? size - edge : 0; i < size; ++i) p.push_back(i);
  for (size_t k = 0; k < inner; ++k) p.push_back(edge + (size - 2 * edge) * k / inner);
  std::sort(p.begin(), p.end());
  p.erase(std::unique(p.begin(), p.end()), p.end());
  return p;
}

template <typename Reader>
void Judge(absl::StatusOr<std::unique_ptr<Reader>> r, const std::vector<Study>& truth, const std::string& what,
           Outcome& o) {
  if (!r.ok()) {
    EXPECT_NE(r.status().code(), absl::StatusCode::kOk);
    EXPECT_FALSE(r.status().message().empty()) << what;
    ++o.refused_at_open;
    return;
  }
  for (size_t t = 0; t < truth.size(); ++t) {
    auto f = (*r)->DecodeFrame(static_cast<int64_t>(t));
    if (!f.ok()) {
      EXPECT_EQ(f.status().code(), absl::StatusCode::kDataLoss) << what << " frame " << t << ": " << f.status();
      ++o.refused_at_decode;
      return;
    }
    const auto a = f->FrameBytesView(0), b = truth[t].FrameBytesView(0);
    ASSERT_TRUE(std::equal(a.begin(), a.end(), b.begin(), b.end())) << what << ": frame " << t
                                                                    << " decoded to wrong voxels";
  }
  ++o.decoded_exactly;
}

class CorruptionSweep : public ::testing::Test {
 protected:
  void SetUp() override {
    auto s = LoadFmri();
    if (!s.ok()) GTEST_SKIP() << "needs ../shared/data/mr_fmri4d_ge_epi: " << s.status().message();
    study_ = *std::move(s);
  }
  Study study_;
};

TEST_F(CorruptionSweep, EswFileOfTheRealFmriSeries) {
  esw::EswOptions o;
  o.motion = true;
  std::string bytes;
  ASSERT_TRUE(esw::EncodeEsw(study_, o, bytes).ok());
  auto clean = esw::EswReader::Open(container::MemorySource(bytes, "fmri.esw")).value();
  std::vector<Study> truth;
  for (int64_t t = 0; t < study_.dims().t; ++t) truth.push_back(clean->DecodeFrame(t).value());
  Outcome flips;
  for (size_t i : Positions(bytes.size(), 600, 3000)) {
    std::string b = bytes;
    b[i] ^= static_cast<char>(1 << (i % 8));
    Judge(esw::EswReader::Open(container::MemorySource(std::move(b), "flipped.esw")), truth,
          "flip at " + std::to_string(i), flips);
  }
  EXPECT_GT(flips.refused_at_open, 0);
  EXPECT_GT(flips.refused_at_decode, 0);
  std::printf("ESW %zu bytes: %d flips refused at open, %d at decode, %d decoded exactly\n", bytes.size(),
              flips.refused_at_open, flips.refused_at_decode, flips.decoded_exactly);
  Outcome cuts;
  for (size_t k = 0; k < 64; ++k) {
    const size_t n = bytes.size() * k / 64;
    Judge(esw::EswReader::Open(container::MemorySource(bytes.substr(0, n), "cut.esw")), truth,
          "cut at " + std::to_string(n), cuts);
  }
  EXPECT_EQ(cuts.decoded_exactly, 0) << "a truncated file must never open and decode";
  // Through the client's path: a sparse copy with the planned units of one predicted frame,
  // one of them damaged, must refuse that frame.
  const int64_t t = 5;
  auto layout = esw::PlanEswLayout(*container::MemorySource(bytes, "fmri.esw")).value();
  auto books = esw::PlanEswCodebooks(clean->index(), t).value();
  auto bricks = esw::PlanEswBricks(clean->index(), t, WholeFrame(study_.dims())).value();
  std::vector<container::PlannedUnit> units = books;
  units.insert(units.end(), bricks.begin(), bricks.end());
  ASSERT_FALSE(units.empty());
  for (size_t victim = 0; victim < units.size(); victim += std::max<size_t>(1, units.size() / 12)) {
    auto sparse = std::make_unique<container::SparseSource>(bytes.size(), "sparse.esw");
    for (const auto& u : layout) ASSERT_TRUE(sparse->Add(u.offset, bytes.substr(u.offset, u.bytes)).ok());
    for (size_t k = 0; k < units.size(); ++k) {
      std::string piece = bytes.substr(units[k].offset, units[k].bytes);
      if (k == victim) piece[piece.size() / 2] ^= 0x10;
      ASSERT_TRUE(sparse->Add(units[k].offset, piece).ok());
    }
    auto r = esw::EswReader::Open(std::move(sparse));
    ASSERT_TRUE(r.ok()) << r.status();
    auto f = (*r)->DecodeFrame(t);
    ASSERT_FALSE(f.ok()) << "damaged " << units[victim].what;
    EXPECT_EQ(f.status().code(), absl::StatusCode::kDataLoss) << f.status();
  }
}

TEST_F(CorruptionSweep, KeyBlockFileOfTheRealFmriSeries) {
  keyblock::KeyBlockOptions o;
  o.block = {8, 8, 4};
  o.dthres = 0.15;
  o.gof = 8;  // two groups of frames
  std::string bytes;
  ASSERT_TRUE(keyblock::EncodeKeyBlock(study_, o, bytes).ok());
  auto clean = keyblock::KeyBlockReader::Open(container::MemorySource(bytes, "fmri.kbk")).value();
  std::vector<Study> truth;
  for (int64_t t = 0; t < study_.dims().t; ++t) truth.push_back(clean->DecodeFrame(t).value());
  Outcome flips;
  for (size_t i : Positions(bytes.size(), 600, 3000)) {
    std::string b = bytes;
    b[i] ^= static_cast<char>(1 << (i % 8));
    Judge(keyblock::KeyBlockReader::Open(container::MemorySource(std::move(b), "flipped.kbk")), truth,
          "flip at " + std::to_string(i), flips);
  }
  EXPECT_GT(flips.refused_at_open, 0);
  EXPECT_GT(flips.refused_at_decode, 0);
  std::printf("KeyBlock %zu bytes: %d flips refused at open, %d at decode, %d decoded exactly\n", bytes.size(),
              flips.refused_at_open, flips.refused_at_decode, flips.decoded_exactly);
  Outcome cuts;
  for (size_t k = 0; k < 64; ++k) {
    const size_t n = bytes.size() * k / 64;
    Judge(keyblock::KeyBlockReader::Open(container::MemorySource(bytes.substr(0, n), "cut.kbk")), truth,
          "cut at " + std::to_string(n), cuts);
  }
  EXPECT_EQ(cuts.decoded_exactly, 0) << "a truncated file must never open and decode";
}

}  // namespace
}  // namespace voxcast
