// Per-brick value ranges of an encoding's frames, kept among its study's derived objects so a
// render decides which bricks it needs without decoding them (server/cache/brick_cache.h).
// Encode jobs write the table of the encoding they store; the render path computes it when
// it is missing or damaged.
#ifndef VOXCAST_SERVER_CACHE_BRICK_RANGES_H_
#define VOXCAST_SERVER_CACHE_BRICK_RANGES_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/volume/bricks.h"
#include "common/volume/study.h"
#include "server/store/study_store.h"

namespace voxcast {

// Per-frame, per-brick value ranges of an encoding (BrickRange's footprint rule), with a
// small checked file format: "VXRANGE1", u64 x, y, z, t, then t * bricks pairs of f32
// (min, max), then the CRC-32C of everything before it.
struct BrickRangeTable {
  Dims dims;
  std::vector<std::vector<BrickRange>> frames;
  std::string Serialize() const;
  // DataLoss naming `name` for a corrupt or mismatching file.
  static absl::StatusOr<BrickRangeTable> Parse(const std::string& bytes, const std::string& name, const Dims& expect);
};

// The object key of `encoding`'s table (study `study_id`'s derived/STEM.ranges, STEM the
// encoding's file name without its extension): a re-encode, under a new name, never meets
// the old file's table, and the store removes the table with its encoding.
std::string BrickRangesKey(const std::string& study_id, const StoredEncoding& encoding);
// The table of every frame of `decoded` (the encoding's decoded voxels), stored as `key`.
absl::Status WriteBrickRanges(const Study& decoded, ObjectStore& objects, const std::string& key);
// Removes the study's tables of `encoding`'s codec other than `encoding`'s own (older encodes).
absl::Status RemoveStaleBrickRanges(ObjectStore& objects, const std::string& study_id, const StoredEncoding& encoding);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_CACHE_BRICK_RANGES_H_
