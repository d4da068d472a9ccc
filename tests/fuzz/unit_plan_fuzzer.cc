// Fuzz target for the thin client's fetch path (client/lib/fetch.h): the unit planners of
// both formats (common/codec/esw/unit_plan.h, common/codec/keyblock/unit_plan.h) and a
// reader over a sparse copy holding only the planned units. The input is a whole ESW or
// KeyBlock file (by its magic). For every frame (capped), planning must stay inside the file,
// and the sparse decode must agree with the full reader's: the same voxels when both
// succeed, and a refusal (never voxels) when the full reader refuses.
#include <algorithm>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <string>
#include <vector>

#include "common/codec/container/byte_source.h"
#include "common/codec/container/sparse_source.h"
#include "common/codec/container/unit.h"
#include "common/codec/esw/decoder.h"
#include "common/codec/esw/unit_plan.h"
#include "common/codec/keyblock/decoder.h"
#include "common/codec/keyblock/format.h"
#include "common/codec/keyblock/unit_plan.h"
#include "common/volume/box.h"

namespace {

using voxcast::Study;
using voxcast::container::PlannedUnit;

constexpr int64_t kMaxFrameVoxels = int64_t{1} << 20;
constexpr int64_t kMaxFrames = 6;

bool Inside(const std::vector<PlannedUnit>& units, uint64_t size) {
  for (const auto& u : units)
    if (u.offset > size || u.bytes > size - u.offset) return false;
  return true;
}

std::unique_ptr<voxcast::container::SparseSource> Sparse(const std::string& file,
                                                         const std::vector<PlannedUnit>& units) {
  auto s = std::make_unique<voxcast::container::SparseSource>(file.size(), "sparse");
  for (const auto& u : units) {
    if (!s->Add(u.offset, file.substr(u.offset, u.bytes)).ok()) std::abort();  // bytes of one file never conflict
  }
  return s;
}

void Agree(const absl::StatusOr<Study>& full, const absl::StatusOr<Study>& sparse) {
  if (!full.ok()) {
    if (sparse.ok()) std::abort();  // the sparse copy decoded what the whole file refuses
    return;
  }
  if (!sparse.ok()) std::abort();  // planned units did not suffice
  const auto a = full->FrameBytesView(0), b = sparse->FrameBytesView(0);
  if (!std::equal(a.begin(), a.end(), b.begin(), b.end())) std::abort();
}

void Esw(const std::string& file) {
  auto full = voxcast::esw::EswReader::Open(voxcast::container::MemorySource(file, "full"));
  auto layout = voxcast::esw::PlanEswLayout(*voxcast::container::MemorySource(file, "full"));
  if (!full.ok() || !layout.ok()) return;
  if (!Inside(*layout, file.size())) std::abort();
  const voxcast::Dims d = (*full)->dims();
  if (d.x * d.y * d.z > kMaxFrameVoxels) return;
  for (int64_t t = 0; t < std::min(d.t, kMaxFrames); ++t) {
    auto books = voxcast::esw::PlanEswCodebooks((*full)->index(), t);
    auto bricks = voxcast::esw::PlanEswBricks((*full)->index(), t, voxcast::WholeFrame(d));
    if (!books.ok() || !bricks.ok()) continue;
    if (!Inside(*books, file.size()) || !Inside(*bricks, file.size())) std::abort();
    std::vector<PlannedUnit> all = *layout;
    all.insert(all.end(), books->begin(), books->end());
    all.insert(all.end(), bricks->begin(), bricks->end());
    auto reader = voxcast::esw::EswReader::Open(Sparse(file, all));
    if (!reader.ok()) std::abort();  // the layout alone must open it, as it opened the whole file
    Agree((*full)->DecodeFrame(t), (*reader)->DecodeFrame(t));
  }
}

void KeyBlock(const std::string& file) {
  auto full = voxcast::keyblock::KeyBlockReader::Open(voxcast::container::MemorySource(file, "full"));
  auto layout = voxcast::keyblock::PlanKeyBlockLayout(*voxcast::container::MemorySource(file, "full"));
  if (!full.ok() || !layout.ok()) return;
  if (!Inside(*layout, file.size())) std::abort();
  const auto& x = (*full)->index();
  if (x.dims.x * x.dims.y * x.dims.z > kMaxFrameVoxels) return;
  const auto source = voxcast::container::MemorySource(file, "full");
  for (int64_t t = 0; t < std::min(x.dims.t, kMaxFrames); ++t) {
    auto table_units = voxcast::keyblock::PlanKeyBlockTable(x, t);
    auto table = voxcast::keyblock::ReadKeyBlockTable(x, t, *source);
    if (!table_units.ok() || !table.ok()) continue;
    auto chunks = voxcast::keyblock::PlanKeyBlockChunks(x, t, voxcast::WholeFrame(x.dims), *table);
    if (!chunks.ok()) continue;
    if (!Inside(*table_units, file.size()) || !Inside(*chunks, file.size())) std::abort();
    std::vector<PlannedUnit> all = *layout;
    all.insert(all.end(), table_units->begin(), table_units->end());
    all.insert(all.end(), chunks->begin(), chunks->end());
    auto reader = voxcast::keyblock::KeyBlockReader::Open(Sparse(file, all));
    if (!reader.ok()) std::abort();
    Agree((*full)->DecodeFrame(t), (*reader)->DecodeFrame(t));
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string file(reinterpret_cast<const char*>(data), size);
  if (size >= 8 && std::memcmp(data, voxcast::keyblock::kMagic.data(), 8) == 0) KeyBlock(file);
  else Esw(file);
  return 0;
}
