// What `voxcast-server serve` works out from its flags before it opens a port: sizes with
// units, the memory bounds it defaults to, the ingest roots it may read, and whether a
// listening address may go without access control.
#ifndef VOXCAST_SERVER_SERVE_CONFIG_H_
#define VOXCAST_SERVER_SERVE_CONFIG_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "common/base/byte_size.h"

namespace voxcast {

// The memory this process may use: the physical memory, or the cgroup's limit (v2
// memory.max, v1 memory.limit_in_bytes) where that is smaller, as in a container.
uint64_t AvailableMemoryBytes();

// serve's default --max-study-bytes: a quarter of AvailableMemoryBytes(), so that the two
// loads ingest runs at once (each with a transient copy at most) stay under the memory.
inline constexpr int kDefaultIngestSlots = 2;
uint64_t DefaultMaxStudyBytes();

// The --ingest-root directories made canonical. Refused (InvalidArgument naming the flag):
// a root that does not exist or is not a directory; a root that holds the store or lies
// inside it (a client could then ingest other studies' files or the catalog); a root that
// holds one of `secrets` (the tokens file, the TLS key, the audit log: files no client may
// read through an ingest).
absl::StatusOr<std::vector<std::string>> IngestRoots(const std::vector<std::string>& flags, const std::string& store_root,
                                                     const std::vector<std::string>& secrets);

// Whether `listen` ("HOST:PORT") binds loopback only: 127.0.0.0/8, ::1, localhost.
bool IsLoopbackListen(absl::string_view listen);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_SERVE_CONFIG_H_
