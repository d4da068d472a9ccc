#include "server/serve_config.h"

#include <unistd.h>

#include <algorithm>
#include <cstdlib>
#include <fstream>
#include <memory>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "common/volume/read_policy.h"

namespace voxcast {
namespace {

// A cgroup memory limit file's value, or 0 for "max", absent or unreadable.
uint64_t CgroupLimit(const char* path) {
  std::ifstream f(path);
  std::string text;
  if (!(f >> text)) return 0;
  uint64_t v = 0;
  if (!absl::SimpleAtoi(text, &v)) return 0;
  return v;
}

std::string RealPathOrEmpty(const std::string& path) {
  std::unique_ptr<char, decltype(&std::free)> r(::realpath(path.c_str(), nullptr), &std::free);
  return r ? std::string(r.get()) : std::string();
}

}  // namespace

uint64_t AvailableMemoryBytes() {
  const long pages = ::sysconf(_SC_PHYS_PAGES), page = ::sysconf(_SC_PAGESIZE);
  uint64_t bytes = pages > 0 && page > 0 ? static_cast<uint64_t>(pages) * static_cast<uint64_t>(page) : uint64_t{4} << 30;
  for (const char* f : {"/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"}) {
    const uint64_t limit = CgroupLimit(f);
    if (limit > 0 && limit < bytes) bytes = limit;
  }
  return bytes;
}

uint64_t DefaultMaxStudyBytes() { return AvailableMemoryBytes() / 4; }

absl::StatusOr<std::vector<std::string>> IngestRoots(const std::vector<std::string>& flags, const std::string& store_root,
                                                     const std::vector<std::string>& secrets) {
  std::vector<std::string> roots;
  const std::string store = RealPathOrEmpty(store_root);
  for (const std::string& flag : flags) {
    absl::StatusOr<std::string> root = CanonicalRoot(flag);
    if (!root.ok()) return absl::InvalidArgumentError(absl::StrCat("--ingest-root ", root.status().message()));
    if (!store.empty() && (IsInsideRoot(store, *root) || IsInsideRoot(*root, store))) {
      return absl::InvalidArgumentError(absl::StrCat("--ingest-root ", flag, " overlaps the store ", store_root,
                                                     ": clients could ingest other studies' files and the catalog"));
    }
    for (const std::string& secret : secrets) {
      const std::string s = RealPathOrEmpty(secret);
      if (!s.empty() && IsInsideRoot(s, *root)) {
        return absl::InvalidArgumentError(
            absl::StrCat("--ingest-root ", flag, " holds ", secret, ", which no client may read through an ingest"));
      }
    }
    if (std::find(roots.begin(), roots.end(), *root) == roots.end()) roots.push_back(*root);
  }
  return roots;
}

bool IsLoopbackListen(absl::string_view listen) {
  absl::string_view host = listen;
  if (absl::StartsWith(host, "[")) {
    const size_t close = host.find(']');
    if (close == absl::string_view::npos) return false;
    host = host.substr(1, close - 1);
    return host == "::1";
  }
  const size_t colon = host.rfind(':');
  if (colon != absl::string_view::npos) host = host.substr(0, colon);
  if (absl::EqualsIgnoreCase(host, "localhost")) return true;
  return absl::StartsWith(host, "127.") && std::count(host.begin(), host.end(), '.') == 3;
}

}  // namespace voxcast
