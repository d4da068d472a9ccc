// Serving an encoding's compressed units byte for byte (the block service, and any front end
// that lets a thin client decode frames itself, client/lib/fetch.h). Nothing here decodes a
// voxel: units are planned from the file's index (common/codec/{esw,keyblock}/unit_plan.h;
// for KeyBlock the frame's table is read too) and read as stored. The client checks each
// unit's CRC-32C and its reader checks it again.
//
// Open encodings are kept in a small LRU cache keyed by object key: the checked index and
// layout of each, plus its byte source (a file read with pread, or ranged GETs from an
// object store; thread-safe, so concurrent requests share an entry). An entry is reopened
// when the encoding changed (a new encode: another creation time; for a file also another
// inode, size or mtime).
#ifndef VOXCAST_SERVER_ENGINE_UNIT_FETCH_H_
#define VOXCAST_SERVER_ENGINE_UNIT_FETCH_H_

#include <sys/stat.h>

#include <cstddef>
#include <list>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/codec/container/byte_source.h"
#include "common/codec/container/unit.h"
#include "common/codec/esw/format.h"
#include "common/codec/esw/unit_plan.h"
#include "common/codec/keyblock/format.h"
#include "server/api/requests.h"
#include "server/api/results.h"
#include "server/store/study_store.h"

namespace voxcast {

// What is kept of one open encoding: the reader's checked index (the reader itself is
// dropped after Open), the layout units, and the object to read units from.
struct OpenEncoding {
  std::string key;
  int64_t created_unix_ms = 0;
  dev_t dev = 0;  // dev, ino, mtime_ns: 0 for a remote object
  ino_t ino = 0;
  off_t size = 0;
  int64_t mtime_ns = 0;
  EncodingChoice codec = EncodingChoice::kEsw;  // kEsw or kKeyBlock
  Dims dims;
  std::unique_ptr<container::ByteSource> source;
  esw::EswIndex esw;            // codec ESW
  keyblock::KeyBlockIndex kbk;  // codec KEYBLOCK
  std::vector<container::PlannedUnit> layout;
  SourceFacts source_facts;  // what every answer names of the encoding (server/api/source_facts.h)
};


class UnitFetch {
 public:
  // `store` outlives the fetcher; `open_files` entries are kept (at least 1).
  UnitFetch(StudyStore& store, size_t open_files) : store_(store), open_files_(std::max<size_t>(open_files, 1)) {}

  // The study's compressed encoding `codec` (kNewest: the newest compressed one).
  // FailedPrecondition for the original or a missing or unavailable encoding.
  absl::StatusOr<std::shared_ptr<const OpenEncoding>> Open(const std::string& study_id, EncodingChoice codec);
  // The codebook units decoding `call`'s frame reads (ESW: its reference chain's; KeyBlock:
  // the frame's table), and the brick units decoding its region reads. The call is checked
  // against the encoding's dims (ValidateFetchCall).
  static absl::StatusOr<std::vector<container::PlannedUnit>> CodebookPlan(const OpenEncoding& e, const FetchCall& call);
  static absl::StatusOr<std::vector<container::PlannedUnit>> BrickPlan(const OpenEncoding& e, const FetchCall& call);
  // `n` stored bytes at `offset` of the encoding.
  static absl::StatusOr<std::string> ReadBytes(const OpenEncoding& e, uint64_t offset, size_t n);

 private:
  StudyStore& store_;
  const size_t open_files_;
  std::mutex mu_;
  std::list<std::shared_ptr<const OpenEncoding>> files_;  // most recently used first
};

}  // namespace voxcast

#endif  // VOXCAST_SERVER_ENGINE_UNIT_FETCH_H_
