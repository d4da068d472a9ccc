// Random-access KeyBlock decoder (docs/formats/keyblock.md). Opening reads the footer, the
// index and the metadata; a frame or a region reads that frame's Volume-KeyBlock table and
// the KeyBlock chunks its blocks use, each checked by its CRC-32C.
#ifndef VOXCAST_COMMON_CODEC_KEYBLOCK_DECODER_H_
#define VOXCAST_COMMON_CODEC_KEYBLOCK_DECODER_H_

#include <map>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/codec/container/byte_source.h"
#include "common/codec/container/unit.h"
#include "common/codec/container/unit_io.h"
#include "common/codec/keyblock/format.h"
#include "common/volume/box.h"
#include "common/volume/study.h"

namespace voxcast::keyblock {

class KeyBlockReader {
 public:
  static absl::StatusOr<std::unique_ptr<KeyBlockReader>> Open(std::unique_ptr<container::ByteSource> source);
  static absl::StatusOr<std::unique_ptr<KeyBlockReader>> OpenFile(const std::string& path);

  const KeyBlockIndex& index() const { return index_; }
  const Study& metadata() const { return meta_; }
  uint64_t file_bytes() const { return source_->size(); }
  uint64_t bytes_read() const { return bytes_read_; }

  // Frame `t`, or a box of it (dims.t = 1), with the study's metadata.
  absl::StatusOr<Study> DecodeRegion(int64_t t, const Box& box);
  absl::StatusOr<Study> DecodeFrame(int64_t t);
  absl::StatusOr<Study> DecodeAll();
  // A box of frame `t` into frame `t_out` of `out` (dims and type must match the box).
  absl::Status DecodeInto(int64_t t, const Box& box, Study& out, int64_t t_out);

  // The pieces KeyImage rendering reads directly. The group of frames holding frame `t`
  // (0 <= t < dims.t).
  size_t GroupOf(int64_t t) const;
  // Frame `t`'s Volume-KeyBlock table: one KeyBlock index (within its group) per block,
  // blocks x fastest; every index checked against the group's KeyBlock count.
  absl::StatusOr<std::vector<uint32_t>> FrameTable(int64_t t);
  // KeyBlock `k` of group `group`: its voxels (KeyBlockRecordBytes - 4 bytes, the file's
  // voxel type, x fastest) and its LVN, checked to lie in the group. Valid while the reader
  // lives.
  struct KeyBlockRef {
    const char* voxels;
    uint32_t lvn;
  };
  absl::StatusOr<KeyBlockRef> KeyBlock(size_t group, uint32_t k);
  // The reader keeps the KeyBlock chunks it has read; this drops those of every group but
  // `group` (a player moving on to the next group of frames), invalidating KeyBlockRefs
  // into them.
  void ReleaseChunksExcept(size_t group);
  uint64_t resident_chunk_bytes() const;

 private:
  KeyBlockReader() = default;
  friend class KeyBlockPlayer;
  absl::StatusOr<std::string> ReadUnit(const container::UnitRef& ref, const std::string& what);
  absl::StatusOr<const std::string*> Chunk(size_t group, uint32_t chunk);

  std::unique_ptr<container::ByteSource> source_;
  std::string name_;
  KeyBlockIndex index_;
  Study meta_;
  std::map<std::pair<size_t, uint32_t>, std::string> chunks_;  // parsed chunks, kept
  container::UnitReader units_;  // CRC check (KeyBlock units are never zstd frames)
  uint64_t bytes_read_ = 0;
};

// Plays the frames in order with the LVN memory scheme of §2.2.1.3: a KeyBlock is loaded at
// its first use and released once the frame numbered by its LVN has been produced, so only
// the KeyBlocks alive at a time step stay resident.
class KeyBlockPlayer {
 public:
  explicit KeyBlockPlayer(KeyBlockReader& reader) : reader_(reader) {}
  // The next frame (dims.t = 1); OutOfRange after the last.
  absl::StatusOr<Study> Next();
  int64_t frame() const { return next_; }           // frames produced so far
  int64_t resident() const { return static_cast<int64_t>(live_.size()); }
  int64_t peak_resident() const { return peak_; }
  uint64_t peak_resident_bytes() const { return peak_ * KeyBlockRecordBytes(reader_.index()); }
  int64_t loaded() const { return loaded_; }        // KeyBlocks loaded (each exactly once)
  // LVNs of the resident KeyBlocks (for tests of the release order).
  std::vector<uint32_t> ResidentLvns() const;

 private:
  KeyBlockReader& reader_;
  int64_t next_ = 0;
  size_t group_ = 0;
  std::map<uint32_t, std::string> live_;  // KeyBlock index in the group -> its record
  int64_t peak_ = 0, loaded_ = 0;
};

// `voxcast info` on a .kbk file.
std::string KeyBlockSummaryJson(const KeyBlockReader& reader, const std::string& path);
bool IsKeyBlockFile(const std::string& path);

}  // namespace voxcast::keyblock

#endif  // VOXCAST_COMMON_CODEC_KEYBLOCK_DECODER_H_
