#include "common/volume/read_policy.h"

#include <climits>
#include <cstdlib>
#include <memory>
#include <sys/stat.h>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"

namespace voxcast {
namespace {

// realpath(3), or nullopt-like "" when any component is missing or unreadable.
std::string RealPath(const std::string& path) {
  std::unique_ptr<char, decltype(&std::free)> resolved(::realpath(path.c_str(), nullptr), &std::free);
  return resolved ? std::string(resolved.get()) : std::string();
}

bool InsideAnyRoot(const ReadPolicy& policy, absl::string_view resolved) {
  for (const std::string& root : policy.roots) {
    if (IsInsideRoot(resolved, root)) return true;
  }
  return false;
}

absl::Status NotAllowed(absl::string_view what) {
  return absl::PermissionDeniedError(absl::StrCat(what, ": not allowed (outside the ingest roots)"));
}

}  // namespace

absl::StatusOr<std::string> CanonicalRoot(const std::string& dir) {
  const std::string resolved = RealPath(dir);
  if (resolved.empty()) return absl::NotFoundError(absl::StrCat(dir, ": no such directory"));
  struct stat st {};
  if (::stat(resolved.c_str(), &st) != 0 || !S_ISDIR(st.st_mode)) {
    return absl::InvalidArgumentError(absl::StrCat(dir, ": not a directory"));
  }
  return resolved;
}

bool IsInsideRoot(absl::string_view path, absl::string_view root) {
  if (root.empty()) return false;
  if (root == "/") return absl::StartsWith(path, "/");
  if (!absl::StartsWith(path, root)) return false;
  return path.size() == root.size() || path[root.size()] == '/';
}

absl::StatusOr<std::string> ResolveAllowed(const ReadPolicy& policy, const std::string& path, absl::string_view what) {
  if (!policy.confined()) return path;
  if (path.empty()) return absl::InvalidArgumentError(absl::StrCat(what, ": empty path"));
  if (path.find('\0') != std::string::npos) return absl::InvalidArgumentError(absl::StrCat(what, ": path holds a NUL byte"));
  if (path.size() >= PATH_MAX) {
    return absl::InvalidArgumentError(absl::StrCat(what, ": path of ", path.size(), " bytes is too long"));
  }
  const std::string resolved = RealPath(path);
  if (!resolved.empty()) {
    if (!InsideAnyRoot(policy, resolved)) return NotAllowed(what);
    return resolved;
  }
  // Missing (or unreadable): where the deepest ancestor that exists resolves decides whether
  // this is "not found" (inside a root) or "not allowed" (anywhere else), so nothing outside
  // the roots can be probed. Ancestors are cut from the path as given, not lexically folded:
  // "root/link/.." is the parent of link's target, not root.
  std::string ancestor = path;
  for (;;) {
    while (ancestor.size() > 1 && ancestor.back() == '/') ancestor.pop_back();
    const size_t slash = ancestor.rfind('/');
    if (slash == std::string::npos) {
      ancestor = ".";
    } else {
      ancestor.resize(slash == 0 ? 1 : slash);
    }
    const std::string up = RealPath(ancestor);
    if (!up.empty()) {
      if (!InsideAnyRoot(policy, up)) return NotAllowed(what);
      return absl::NotFoundError(absl::StrCat(what, ": no such file or directory"));
    }
    if (ancestor == "/" || ancestor == ".") return NotAllowed(what);
  }
}

absl::StatusOr<std::string> ResolveDataFile(const ReadPolicy& policy, const std::string& header_path,
                                            const std::string& name, absl::string_view field) {
  if (name.find('\0') != std::string::npos) {
    return absl::InvalidArgumentError(absl::StrCat(header_path, ": ", field, " holds a NUL byte"));
  }
  if (policy.plain_data_file_names) {
    if (name.empty() || name == "." || name == ".." || name.find('/') != std::string::npos ||
        name.find('\\') != std::string::npos) {
      return absl::PermissionDeniedError(absl::StrCat(header_path, ": ", field, " '", name,
                                                      "' is not allowed: a detached data file must be a plain "
                                                      "file name beside its header, in the same upload"));
    }
  }
  const size_t slash = header_path.rfind('/');
  const std::string dir = slash == std::string::npos ? std::string() : header_path.substr(0, slash + 1);
  const std::string path = !name.empty() && name[0] == '/' ? name : dir + name;
  if (!policy.confined()) return path;
  return ResolveAllowed(policy, path, absl::StrCat(header_path, ": ", field, " '", name, "'"));
}

absl::Status CheckStudyBytes(const ReadPolicy& policy, double bytes, absl::string_view what) {
  const uint64_t limit = policy.max_study_bytes > 0 ? policy.max_study_bytes : kMaxReadableStudyBytes;
  if (bytes > static_cast<double>(limit)) {
    return absl::ResourceExhaustedError(absl::StrCat(what, ": the header declares ", static_cast<uint64_t>(bytes),
                                                     " bytes of voxels; at most ", limit,
                                                     " bytes are accepted per study"));
  }
  return absl::OkStatus();
}

}  // namespace voxcast
