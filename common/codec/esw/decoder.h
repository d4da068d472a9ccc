// Random-access ESW decoder (docs/formats/esw.md). Opening reads the footer, the index and
// the metadata only; every later request reads and checks just the units it needs: one cube,
// one brick, a region or a whole frame. A predicted frame first decodes the part of the frame
// before it that its motion vectors can reach (the request grown by the search window), back
// to its key frame, through a cache of decoded regions.
//
// This is the library the thin client links; it has no encoder code.
#ifndef VOXCAST_COMMON_CODEC_ESW_DECODER_H_
#define VOXCAST_COMMON_CODEC_ESW_DECODER_H_

#include <cstdint>
#include <list>
#include <map>
#include <memory>
#include <mutex>
#include <string>
#include <unordered_map>
#include <vector>

#include "absl/status/statusor.h"
#include "common/codec/container/unit_io.h"
#include "common/codec/esw/brick_codec.h"
#include "common/codec/esw/format.h"
#include "common/volume/study.h"

namespace voxcast::esw {

struct EswReaderOptions {
  size_t region_cache_bytes = size_t{512} << 20;  // decoded reference regions
  size_t brick_cache_bytes = size_t{64} << 20;    // checked, indexed brick payloads
};

struct EswReaderStats {
  uint64_t bytes_read = 0;       // from the source, index included
  uint64_t units_read = 0;
  uint64_t bricks_parsed = 0;
  uint64_t brick_cache_hits = 0;
  uint64_t region_cache_hits = 0;
  uint64_t cubes_decoded = 0;    // every cube reconstructed, references included
};

class EswReader {
 public:
  static absl::StatusOr<std::unique_ptr<EswReader>> Open(std::unique_ptr<ByteSource> source,
                                                         EswReaderOptions options = {});
  static absl::StatusOr<std::unique_ptr<EswReader>> OpenFile(const std::string& path, EswReaderOptions options = {});

  const EswIndex& index() const { return index_; }
  const Dims& dims() const { return index_.dims; }
  VoxelType type() const { return index_.type; }
  // The study's metadata (spacing, orientation, modality, ...) on a 1x1x1x1 shell.
  const Study& metadata() const { return meta_; }
  const std::string& name() const { return name_; }
  uint64_t file_bytes() const { return source_->size(); }

  // Frame `t` (dims.t = 1) or a box of it; the result carries the study's metadata with its
  // origin moved to the box's first voxel.
  absl::StatusOr<Study> DecodeFrame(int64_t t);
  absl::StatusOr<Study> DecodeRegion(int64_t t, const Box& box);
  // Every frame.
  absl::StatusOr<Study> DecodeAll();
  // Decodes a box of frame `t` into frame `t_out` of `out`, whose dims and type must match
  // the box (voxels only; no metadata, no allocation: for callers that reuse buffers).
  absl::Status DecodeInto(int64_t t, const Box& box, Study& out, int64_t t_out);
  // Voxels of a box of frame `t` as int32 (x fastest), the form bricks and cubes come in.
  absl::StatusOr<Region> DecodeRegionValues(int64_t t, const Box& box);
  // Brick (bx, by, bz) of frame t: its voxels inside the frame (up to 32^3).
  absl::StatusOr<Region> DecodeBrick(int64_t t, int64_t bx, int64_t by, int64_t bz);
  // One 4x4x4 cube (voxels beyond the frame's edge are the decoder's padding).
  absl::Status DecodeCubeValues(int64_t t, int64_t cx, int64_t cy, int64_t cz, int32_t out[kCubeVoxels]);

  // The cube means of frame `t` (CubeMean): a volume of ceil(dims / 4) values per axis,
  // `box` in cube units, that reads each brick's unit and none of the codebooks, reference
  // frames or VQ indices. The coarse level a first frame is drawn from before the bricks
  // decode (docs/formats/esw.md, "Coarse level").
  absl::StatusOr<Region> DecodeCubeMeans(int64_t t);

  EswReaderStats stats() const;
  void DropCaches();

 private:
  EswReader() = default;
  absl::StatusOr<std::string> ReadUnit(const UnitRef& ref, absl::string_view what);
  absl::StatusOr<const FrameCodebooks*> Codebooks(int64_t t);
  absl::StatusOr<std::shared_ptr<const ParsedBrick>> Brick(int64_t t, int64_t b);
  absl::StatusOr<std::shared_ptr<const Region>> Values(int64_t t, const Box& box);
  template <typename T>
  absl::Status DecodeKeyInto(int64_t t, const Box& box, T* dst);
  DecodeContext Context(int64_t t, const Region* reference);
  std::string Where(int64_t t, int64_t b) const;

  std::unique_ptr<ByteSource> source_;
  std::string name_;
  EswIndex index_;
  Study meta_;
  EswReaderOptions options_;
  std::mutex mu_;  // one request at a time
  // CRC check and zstd, one context for every unit (creating one per call costs more than a
  // brick).
  container::UnitReader units_;
  // Per frame; frames that share one codebook unit (the shared-codebook mode) share one entry.
  std::vector<std::shared_ptr<const FrameCodebooks>> codebooks_;
  // LRU caches: most recent at the front.
  using BrickList = std::list<std::pair<uint64_t, std::shared_ptr<const ParsedBrick>>>;
  BrickList bricks_;  // key: frame << 32 | brick
  std::unordered_map<uint64_t, BrickList::iterator> brick_map_;
  size_t brick_bytes_ = 0;
  std::list<std::pair<int64_t, std::shared_ptr<const Region>>> regions_;
  size_t region_bytes_ = 0;
  EswReaderStats stats_;
};

// `voxcast info` on an .esw file: the keys of a study summary (dims, spacing, dtype,
// bits_stored, min, max, modality, ...) plus the coding of every frame. Reads nothing beyond
// what Open read.
std::string EswSummaryJson(const EswReader& reader, const std::string& path);

// Whether `path` starts with the ESW magic.
bool IsEswFile(const std::string& path);

}  // namespace voxcast::esw

#endif  // VOXCAST_COMMON_CODEC_ESW_DECODER_H_
