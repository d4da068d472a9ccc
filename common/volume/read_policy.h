// What a reader may open and allocate when it reads on behalf of someone else: a server
// ingesting a client's upload or a path a client named. The offline tools read with the
// default policy (their user's own files, the readers' own size ceiling).
//
//   roots                 every file a reader opens (the header, a detached data file, each
//                         DICOM file of a folder, a NIfTI .img beside its .hdr) must resolve
//                         (realpath: symlinks followed, "..", "." and "//" folded) inside one
//                         of these directories; anything else is PERMISSION_DENIED "not
//                         allowed", worded alike whether or not the file exists.
//   plain_data_file_names a detached data file (NRRD "data file:", MetaImage
//                         ElementDataFile) must be a plain name beside its header: no
//                         directory part, no "..", no absolute path (uploads: the data must
//                         come in the same upload).
//   max_study_bytes       the largest decoded study a reader allocates. A header declaring
//                         more is RESOURCE_EXHAUSTED before anything is allocated.
#ifndef VOXCAST_COMMON_VOLUME_READ_POLICY_H_
#define VOXCAST_COMMON_VOLUME_READ_POLICY_H_

#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace voxcast {

struct ReadPolicy {
  std::vector<std::string> roots;  // canonical absolute directories; empty: unconfined
  bool plain_data_file_names = false;
  uint64_t max_study_bytes = 0;  // 0: kMaxReadableStudyBytes

  bool confined() const { return !roots.empty(); }
};

// The readers' own ceiling on a study's decoded bytes (2^40).
inline constexpr uint64_t kMaxReadableStudyBytes = uint64_t{1} << 40;

// `dir` made canonical (realpath) for ReadPolicy::roots: NotFound / InvalidArgument naming
// it when it is missing or not a directory.
absl::StatusOr<std::string> CanonicalRoot(const std::string& dir);

// Whether canonical `path` is `root` or lies below it (component-wise, not by prefix: /a/bc
// is not inside /a/b).
bool IsInsideRoot(absl::string_view path, absl::string_view root);

// `path` resolved (realpath) when `policy` lets a reader open it; unconfined policies
// return `path` unchanged. Confined:
//   - an empty path, a NUL byte or a path over PATH_MAX: InvalidArgument;
//   - a path that resolves outside every root, or a missing path whose deepest existing
//     ancestor does: PermissionDenied "`what`: not allowed (outside the ingest roots)",
//     the same words whether or not it exists;
//   - a missing path below a root: NotFound.
// A relative path is taken relative to the process's working directory.
absl::StatusOr<std::string> ResolveAllowed(const ReadPolicy& policy, const std::string& path, absl::string_view what);

// The path of a detached data file named `name` by the header at `header_path` (already
// resolved), checked against `policy`: plain names only when plain_data_file_names, and
// the resolved file inside the roots when confined. `field` names the header field in
// messages ("data file", "ElementDataFile").
absl::StatusOr<std::string> ResolveDataFile(const ReadPolicy& policy, const std::string& header_path,
                                            const std::string& name, absl::string_view field);

// OK when `bytes` (a header's declared decoded size) fits the policy's max_study_bytes;
// ResourceExhausted naming `what` otherwise.
absl::Status CheckStudyBytes(const ReadPolicy& policy, double bytes, absl::string_view what);

}  // namespace voxcast

#endif  // VOXCAST_COMMON_VOLUME_READ_POLICY_H_
