#include "common/codec/keyblock/decoder.h"

#include <algorithm>
#include <cstring>

#include <nlohmann/json.hpp>

#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "common/codec/container/container.h"
#include "common/codec/container/metadata.h"

namespace voxcast::keyblock {

absl::StatusOr<std::unique_ptr<KeyBlockReader>> KeyBlockReader::OpenFile(const std::string& path) {
  VOXCAST_ASSIGN_OR_RETURN(auto source, container::OpenFileSource(path));
  return Open(std::move(source));
}

absl::StatusOr<std::unique_ptr<KeyBlockReader>> KeyBlockReader::Open(std::unique_ptr<container::ByteSource> source) {
  std::unique_ptr<KeyBlockReader> r(new KeyBlockReader());
  r->name_ = source->name();
  VOXCAST_ASSIGN_OR_RETURN(container::OpenedContainer opened, container::OpenContainer(*source, kKeyBlockFormat));
  VOXCAST_ASSIGN_OR_RETURN(r->index_, container::ParseIndexOf(opened, *source, ParseKeyBlockIndex));
  r->source_ = std::move(source);
  r->bytes_read_ = opened.bytes_read();
  VOXCAST_ASSIGN_OR_RETURN(std::string meta, r->ReadUnit(r->index_.metadata, "metadata"));
  VOXCAST_ASSIGN_OR_RETURN(r->meta_, Study::Create({1, 1, 1, 1}, r->index_.type));
  VOXCAST_RETURN_IF_ERROR(container::ApplyMetadataJson(meta, r->meta_, r->name_));
  r->meta_.bits_stored = r->index_.bits_stored;
  return r;
}

absl::StatusOr<std::string> KeyBlockReader::ReadUnit(const container::UnitRef& ref, const std::string& what) {
  bytes_read_ += ref.stored_bytes;
  return units_.Read(*source_, ref, what);
}

absl::StatusOr<const std::string*> KeyBlockReader::Chunk(size_t group, uint32_t chunk) {
  const auto key = std::make_pair(group, chunk);
  if (auto it = chunks_.find(key); it != chunks_.end()) return &it->second;
  VOXCAST_ASSIGN_OR_RETURN(std::string b, ReadUnit(index_.groups[group].chunks[chunk],
                                                   absl::StrCat("group ", group, " KeyBlock chunk ", chunk)));
  return &chunks_.emplace(key, std::move(b)).first->second;
}

void KeyBlockReader::ReleaseChunksExcept(size_t group) {
  for (auto it = chunks_.begin(); it != chunks_.end();) it = it->first.first != group ? chunks_.erase(it) : std::next(it);
}

uint64_t KeyBlockReader::resident_chunk_bytes() const {
  uint64_t n = 0;
  for (const auto& [key, bytes] : chunks_) n += bytes.size();
  return n;
}

size_t KeyBlockReader::GroupOf(int64_t t) const {
  size_t g = 0;
  while (g + 1 < index_.groups.size() && t >= index_.groups[g].first_frame + index_.groups[g].frames) ++g;
  return g;
}

absl::StatusOr<std::vector<uint32_t>> KeyBlockReader::FrameTable(int64_t t) {
  if (t < 0 || t >= index_.dims.t) {
    return absl::OutOfRangeError(absl::StrCat(name_, ": frame ", t, " outside 0..", index_.dims.t - 1));
  }
  VOXCAST_ASSIGN_OR_RETURN(std::string bytes, ReadUnit(index_.tables[t], absl::StrCat("frame ", t, " table")));
  const int64_t blocks = BlocksPerFrame(index_);
  if (bytes.size() != static_cast<size_t>(blocks) * sizeof(uint32_t)) {
    return absl::DataLossError(absl::StrCat(name_, ": frame ", t, " table holds ", bytes.size(), " bytes for ", blocks,
                                            " blocks"));
  }
  std::vector<uint32_t> table(blocks);
  std::memcpy(table.data(), bytes.data(), bytes.size());
  const uint32_t keyblocks = index_.groups[GroupOf(t)].keyblocks;
  for (int64_t b = 0; b < blocks; ++b) {
    if (table[b] >= keyblocks) {
      return absl::DataLossError(absl::StrCat(name_, ": frame ", t, " block ", b, " refers to KeyBlock ", table[b],
                                              " of ", keyblocks));
    }
  }
  return table;
}

absl::StatusOr<KeyBlockReader::KeyBlockRef> KeyBlockReader::KeyBlock(size_t group, uint32_t k) {
  if (group >= index_.groups.size() || k >= index_.groups[group].keyblocks) {
    return absl::OutOfRangeError(absl::StrCat(name_, ": no KeyBlock ", k, " in group ", group));
  }
  const GroupOfFrames& g = index_.groups[group];
  VOXCAST_ASSIGN_OR_RETURN(const std::string* chunk, Chunk(group, k / kChunkKeyBlocks));
  const size_t record = KeyBlockRecordBytes(index_);
  if (chunk->size() < (k % kChunkKeyBlocks + 1) * record) {
    return absl::DataLossError(absl::StrCat(name_, ": group ", group, " KeyBlock chunk ", k / kChunkKeyBlocks,
                                            " too short for KeyBlock ", k));
  }
  KeyBlockRef ref;
  ref.voxels = chunk->data() + (k % kChunkKeyBlocks) * record;
  std::memcpy(&ref.lvn, ref.voxels + record - sizeof(uint32_t), sizeof(ref.lvn));
  if (ref.lvn < g.first_frame || ref.lvn >= g.first_frame + g.frames) {
    return absl::DataLossError(absl::StrCat(name_, ": group ", group, " KeyBlock ", k, " has last-volume number ", ref.lvn,
                                            " outside frames ", g.first_frame, "..", g.first_frame + g.frames - 1));
  }
  return ref;
}

absl::StatusOr<Study> KeyBlockReader::DecodeRegion(int64_t t, const Box& box) {
  // Checked before allocating: a box outside the frame must not size the output.
  VOXCAST_RETURN_IF_ERROR(CheckBoxInFrame(box, index_.dims, name_));
  VOXCAST_ASSIGN_OR_RETURN(Study out, Study::Create({box.size(0), box.size(1), box.size(2), 1}, index_.type));
  container::CopyStudyMetadata(meta_, box.lo, t, 1, out);
  VOXCAST_RETURN_IF_ERROR(DecodeInto(t, box, out, 0));
  return out;
}

absl::Status KeyBlockReader::DecodeInto(int64_t t, const Box& box, Study& out, int64_t t_out) {
  const Dims& d = index_.dims;
  VOXCAST_RETURN_IF_ERROR(CheckFrame(d, t, name_));
  VOXCAST_RETURN_IF_ERROR(CheckBoxInFrame(box, d, name_));
  size_t group = 0;
  while (!(t >= index_.groups[group].first_frame && t < index_.groups[group].first_frame + index_.groups[group].frames)) ++group;
  const GroupOfFrames& g = index_.groups[group];
  if (out.type() != index_.type || out.dims().x != box.size(0) || out.dims().y != box.size(1) ||
      out.dims().z != box.size(2) || t_out < 0 || t_out >= out.dims().t) {
    return absl::InvalidArgumentError(absl::StrCat(name_, ": output does not match the requested region"));
  }
  VOXCAST_ASSIGN_OR_RETURN(std::string table, ReadUnit(index_.tables[t], absl::StrCat("frame ", t, " table")));
  const auto grid = BlockGrid(index_);
  const auto& bs = index_.block;
  const size_t vs = VoxelSize(index_.type);
  const size_t record = KeyBlockRecordBytes(index_);
  const size_t voxels = record - sizeof(uint32_t);
  for (int64_t bz = box.lo[2] / bs[2]; bz <= (box.hi[2] - 1) / bs[2]; ++bz)
    for (int64_t by = box.lo[1] / bs[1]; by <= (box.hi[1] - 1) / bs[1]; ++by)
      for (int64_t bx = box.lo[0] / bs[0]; bx <= (box.hi[0] - 1) / bs[0]; ++bx) {
        const int64_t b = (bz * grid[1] + by) * grid[0] + bx;
        uint32_t k;
        std::memcpy(&k, table.data() + b * sizeof(uint32_t), sizeof(k));
        if (k >= g.keyblocks) {
          return absl::DataLossError(absl::StrCat(name_, ": frame ", t, " block ", b, " refers to KeyBlock ", k, " of ",
                                                  g.keyblocks));
        }
        VOXCAST_ASSIGN_OR_RETURN(const std::string* chunk, Chunk(group, k / kChunkKeyBlocks));
        const char* rec = chunk->data() + (k % kChunkKeyBlocks) * record;
        uint32_t lvn;
        std::memcpy(&lvn, rec + voxels, sizeof(lvn));
        if (lvn < t || lvn >= g.first_frame + g.frames) {
          return absl::DataLossError(absl::StrCat(name_, ": frame ", t, " block ", b, " uses KeyBlock ", k,
                                                  " whose last-volume number is ", lvn));
        }
        const Box blk{{bx * bs[0], by * bs[1], bz * bs[2]}, {(bx + 1) * bs[0], (by + 1) * bs[1], (bz + 1) * bs[2]}};
        const Box w = Intersect(blk, box);
        for (int64_t z = w.lo[2]; z < w.hi[2]; ++z)
          for (int64_t y = w.lo[1]; y < w.hi[1]; ++y) {
            const char* src = rec + (((z - blk.lo[2]) * bs[1] + (y - blk.lo[1])) * bs[0] + (w.lo[0] - blk.lo[0])) * vs;
            std::byte* dst =
                out.FrameBytesMutable(t_out).data() + out.Index(w.lo[0] - box.lo[0], y - box.lo[1], z - box.lo[2]) * vs;
            std::memcpy(dst, src, static_cast<size_t>(w.size(0)) * vs);
          }
      }
  return absl::OkStatus();
}

absl::StatusOr<Study> KeyBlockReader::DecodeFrame(int64_t t) { return DecodeRegion(t, WholeFrame(index_.dims)); }

absl::StatusOr<Study> KeyBlockReader::DecodeAll() {
  VOXCAST_ASSIGN_OR_RETURN(Study out, Study::Create(index_.dims, index_.type));
  container::CopyStudyMetadata(meta_, {0, 0, 0}, 0, index_.dims.t, out);
  for (int64_t t = 0; t < index_.dims.t; ++t) VOXCAST_RETURN_IF_ERROR(DecodeInto(t, WholeFrame(index_.dims), out, t));
  return out;
}

absl::StatusOr<Study> KeyBlockPlayer::Next() {
  const KeyBlockIndex& x = reader_.index();
  const Dims& d = x.dims;
  if (next_ >= d.t) return absl::OutOfRangeError(absl::StrCat(reader_.name_, ": no frame after ", d.t - 1));
  const int64_t t = next_;
  while (t >= x.groups[group_].first_frame + x.groups[group_].frames) {
    ++group_;
    live_.clear();  // a new group of frames: its KeyBlocks are its own
  }
  const GroupOfFrames& g = x.groups[group_];
  VOXCAST_ASSIGN_OR_RETURN(std::string table, reader_.ReadUnit(x.tables[t], absl::StrCat("frame ", t, " table")));
  const size_t record = KeyBlockRecordBytes(x);
  const size_t voxel_bytes = record - sizeof(uint32_t);
  const int64_t blocks = BlocksPerFrame(x);
  // Load what this frame uses for the first time; chunks are read only for that.
  std::string chunk;
  uint32_t chunk_no = UINT32_MAX;
  for (int64_t b = 0; b < blocks; ++b) {
    uint32_t k;
    std::memcpy(&k, table.data() + b * sizeof(uint32_t), sizeof(k));
    if (k >= g.keyblocks) {
      return absl::DataLossError(absl::StrCat(reader_.name_, ": frame ", t, " block ", b, " refers to KeyBlock ", k));
    }
    if (live_.count(k)) continue;
    if (k / kChunkKeyBlocks != chunk_no) {
      chunk_no = k / kChunkKeyBlocks;
      VOXCAST_ASSIGN_OR_RETURN(chunk, reader_.ReadUnit(g.chunks[chunk_no], absl::StrCat("group ", group_, " KeyBlock chunk ",
                                                                                        chunk_no)));
    }
    std::string rec = chunk.substr((k % kChunkKeyBlocks) * record, record);
    uint32_t lvn;
    std::memcpy(&lvn, rec.data() + voxel_bytes, sizeof(lvn));
    if (lvn < t || lvn >= g.first_frame + g.frames) {
      return absl::DataLossError(absl::StrCat(reader_.name_, ": frame ", t, " uses KeyBlock ", k,
                                              " whose last-volume number is ", lvn));
    }
    live_.emplace(k, std::move(rec));
    ++loaded_;
  }
  peak_ = std::max(peak_, static_cast<int64_t>(live_.size()));
  VOXCAST_ASSIGN_OR_RETURN(Study out, Study::Create({d.x, d.y, d.z, 1}, x.type));
  container::CopyStudyMetadata(reader_.meta_, {0, 0, 0}, t, 1, out);
  const auto grid = BlockGrid(x);
  const auto& bs = x.block;
  const size_t vs = VoxelSize(x.type);
  for (int64_t b = 0; b < blocks; ++b) {
    uint32_t k;
    std::memcpy(&k, table.data() + b * sizeof(uint32_t), sizeof(k));
    const std::string& rec = live_.at(k);
    const int64_t bx = b % grid[0], by = (b / grid[0]) % grid[1], bz = b / (grid[0] * grid[1]);
    for (int64_t z = bz * bs[2]; z < std::min<int64_t>(d.z, (bz + 1) * bs[2]); ++z)
      for (int64_t y = by * bs[1]; y < std::min<int64_t>(d.y, (by + 1) * bs[1]); ++y) {
        const int64_t x0 = bx * bs[0], nx = std::min<int64_t>(d.x, x0 + bs[0]) - x0;
        std::memcpy(out.FrameBytesMutable(0).data() + out.Index(x0, y, z) * vs,
                    rec.data() + (((z - bz * bs[2]) * bs[1] + (y - by * bs[1])) * bs[0]) * vs, static_cast<size_t>(nx) * vs);
      }
  }
  // Release what this frame used for the last time (LVN == t).
  for (auto it = live_.begin(); it != live_.end();) {
    uint32_t lvn;
    std::memcpy(&lvn, it->second.data() + voxel_bytes, sizeof(lvn));
    it = lvn <= t ? live_.erase(it) : std::next(it);
  }
  ++next_;
  return out;
}

std::vector<uint32_t> KeyBlockPlayer::ResidentLvns() const {
  std::vector<uint32_t> v;
  const size_t voxel_bytes = KeyBlockRecordBytes(reader_.index()) - sizeof(uint32_t);
  for (const auto& [k, rec] : live_) {
    uint32_t lvn;
    std::memcpy(&lvn, rec.data() + voxel_bytes, sizeof(lvn));
    v.push_back(lvn);
  }
  return v;
}

std::string KeyBlockSummaryJson(const KeyBlockReader& r, const std::string& path) {
  const Study& m = r.metadata();
  const KeyBlockIndex& x = r.index();
  const Dims& d = x.dims;
  nlohmann::json j =
      container::SummaryJsonHead(path, "keyblock", kVersionMajor, kVersionMinor, m, d, x.type, x.bits_stored);
  j["block"] = {x.block[0], x.block[1], x.block[2]};
  j["dthres"] = x.dthres;
  j["branching"] = x.branching;
  int64_t kb = 0;
  for (const auto& g : x.groups) kb += g.keyblocks;
  j["keyblocks"] = kb;
  j["groups_of_frames"] = x.groups.size();
  j["blocks"] = BlocksPerFrame(x) * d.t;
  const double raw = static_cast<double>(d.VoxelsPerFrame()) * d.t * VoxelSize(x.type);
  j["bytes"] = raw;
  j["file_bytes"] = r.file_bytes();
  j["space_savings"] = 1.0 - static_cast<double>(r.file_bytes()) / raw;
  return j.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
}

bool IsKeyBlockFile(const std::string& path) { return container::FileStartsWith(path, kMagic); }

}  // namespace voxcast::keyblock
