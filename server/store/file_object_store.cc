// Objects as files under a directory (object_store.h): a local disk, or a volume that
// several replicas mount.
#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstring>
#include <filesystem>
#include <utility>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "common/base/status_macros.h"
#include "common/codec/container/byte_source.h"
#include "server/store/catalog.h"
#include "server/store/object_store.h"
#include "server/store/random_id.h"

namespace voxcast {

namespace fs = std::filesystem;

absl::Status CheckObjectKey(const std::string& key) {
  auto bad = [&](absl::string_view why) {
    return absl::InvalidArgumentError(absl::StrCat("object key '", key, "' ", why));
  };
  if (key.empty() || key.size() > 512) return bad("is empty or longer than 512 bytes");
  for (absl::string_view seg : absl::StrSplit(key, '/')) {
    if (seg.empty() || seg == "." || seg == "..") return bad("has an empty, '.' or '..' segment");
    for (char c : seg) {
      const bool ok = (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '.' ||
                      c == '_' || c == '-';
      if (!ok) return bad("has a character outside [A-Za-z0-9._-]");
    }
  }
  return absl::OkStatus();
}

absl::Status ObjectStore::DeletePrefix(const std::string& prefix) {
  if (!absl::EndsWith(prefix, "/")) return absl::InvalidArgumentError(absl::StrCat("prefix '", prefix, "' must end in '/'"));
  VOXCAST_ASSIGN_OR_RETURN(std::vector<ObjectInfo> objects, List(prefix));
  for (const ObjectInfo& o : objects) VOXCAST_RETURN_IF_ERROR(Delete(o.key));
  return absl::OkStatus();
}

namespace store_internal {

absl::Status ErrnoStatus(int err, const std::string& path, absl::string_view what) {
  const std::string msg = absl::StrCat(path, ": ", what, ": ", std::strerror(err));
  switch (err) {
    case ENOENT: return absl::NotFoundError(msg);
    case EACCES:
    case EPERM:
    case EROFS: return absl::PermissionDeniedError(msg);
    case ENOSPC:
    case EDQUOT: return absl::ResourceExhaustedError(msg);
    default: return absl::InternalError(msg);
  }
}

absl::Status FsyncDir(const std::string& dir) {
  const int fd = ::open(dir.c_str(), O_RDONLY | O_DIRECTORY | O_CLOEXEC);
  if (fd < 0) return ErrnoStatus(errno, dir, "cannot open directory");
  const int rc = ::fsync(fd);
  const int err = errno;
  ::close(fd);
  if (rc != 0) return ErrnoStatus(err, dir, "fsync failed");
  return absl::OkStatus();
}

}  // namespace store_internal

namespace {

using store_internal::ErrnoStatus;
using store_internal::FsyncDir;

// Names of files being written; the study store's sweep removes whatever still carries it.
constexpr char kTmpPrefix[] = ".tmp-";

// `bytes` as `dir`/`name`: written to a temporary name in `dir`, fsynced, renamed, and the
// directory fsynced, so `name` holds either the old file or all of the new one.
absl::Status WriteFileDurably(const std::string& dir, const std::string& name, const std::string& bytes) {
  const std::string tmp = absl::StrCat(dir, "/", kTmpPrefix, name, "-", RandomHexId(4));
  const std::string path = absl::StrCat(dir, "/", name);
  const int fd = ::open(tmp.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0600);
  if (fd < 0) return ErrnoStatus(errno, tmp, "cannot create");
  auto fail = [&](absl::string_view what) {
    const int err = errno;
    ::close(fd);
    ::unlink(tmp.c_str());
    return ErrnoStatus(err, tmp, what);
  };
  size_t done = 0;
  while (done < bytes.size()) {
    const ssize_t n = ::write(fd, bytes.data() + done, bytes.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) return fail("write failed");
    done += static_cast<size_t>(n);
  }
  if (::fsync(fd) != 0) return fail("fsync failed");
  if (::close(fd) != 0) {
    const int err = errno;
    ::unlink(tmp.c_str());
    return ErrnoStatus(err, tmp, "close failed");
  }
  if (std::rename(tmp.c_str(), path.c_str()) != 0) {
    const int err = errno;
    ::unlink(tmp.c_str());
    return ErrnoStatus(err, path, "cannot rename into place");
  }
  return FsyncDir(dir);
}

int64_t ToUnixMs(fs::file_time_type t) {
  // file_time_type's clock is the system clock's on Linux (libstdc++), shifted.
  const auto sys = std::chrono::time_point_cast<std::chrono::milliseconds>(
      t - fs::file_time_type::clock::now() + std::chrono::system_clock::now());
  return sys.time_since_epoch().count();
}

class FileObjectStore final : public ObjectStore {
 public:
  explicit FileObjectStore(std::string dir) : dir_(std::move(dir)) {}

  std::string Describe() const override { return dir_; }

  std::string LocalPath(const std::string& key) const override { return absl::StrCat(dir_, "/", key); }

  absl::Status Put(const std::string& key, const std::string& bytes) override {
    VOXCAST_RETURN_IF_ERROR(CheckObjectKey(key));
    const fs::path path = LocalPath(key);
    VOXCAST_RETURN_IF_ERROR(MakeParent(path));
    return WriteFileDurably(path.parent_path().string(), path.filename().string(), bytes);
  }

  absl::Status PutFile(const std::string& key, const std::string& file) override {
    VOXCAST_RETURN_IF_ERROR(CheckObjectKey(key));
    const fs::path path = LocalPath(key);
    VOXCAST_RETURN_IF_ERROR(MakeParent(path));
    // The file may have been written without a sync (WriteNrrd renames its own temporary).
    const int fd = ::open(file.c_str(), O_RDONLY | O_CLOEXEC);
    if (fd < 0) return ErrnoStatus(errno, file, "cannot open");
    const int rc = ::fsync(fd);
    const int err = errno;
    ::close(fd);
    if (rc != 0) return ErrnoStatus(err, file, "fsync failed");
    if (std::rename(file.c_str(), path.c_str()) == 0) return FsyncDir(path.parent_path().string());
    if (errno != EXDEV) return ErrnoStatus(errno, path.string(), "cannot rename into place");
    // Another file system: copy through a durable temporary.
    std::error_code ec;
    const std::string tmp = absl::StrCat(path.parent_path().string(), "/", kTmpPrefix, path.filename().string(), "-",
                                         RandomHexId(4));
    fs::copy_file(file, tmp, ec);
    if (ec) return absl::InternalError(absl::StrCat(tmp, ": cannot copy ", file, ": ", ec.message()));
    fs::remove(file, ec);
    const int tfd = ::open(tmp.c_str(), O_RDONLY | O_CLOEXEC);
    if (tfd < 0 || ::fsync(tfd) != 0 || std::rename(tmp.c_str(), path.c_str()) != 0) {
      const int e = errno;
      if (tfd >= 0) ::close(tfd);
      ::unlink(tmp.c_str());
      return ErrnoStatus(e, path.string(), "cannot put in place");
    }
    ::close(tfd);
    return FsyncDir(path.parent_path().string());
  }

  absl::StatusOr<std::string> Get(const std::string& key) const override {
    VOXCAST_ASSIGN_OR_RETURN(std::unique_ptr<container::ByteSource> src, Open(key));
    std::string out(src->size(), '\0');
    VOXCAST_RETURN_IF_ERROR(src->Read(0, out.size(), out.data()));
    return out;
  }

  absl::StatusOr<std::unique_ptr<container::ByteSource>> Open(const std::string& key) const override {
    VOXCAST_RETURN_IF_ERROR(CheckObjectKey(key));
    return container::OpenFileSource(LocalPath(key));
  }

  absl::StatusOr<std::vector<ObjectInfo>> List(const std::string& prefix) const override {
    // Walk the deepest directory the prefix names; keep the files whose keys match.
    const size_t slash = prefix.rfind('/');
    const std::string base = slash == std::string::npos ? "" : prefix.substr(0, slash);
    if (!base.empty()) VOXCAST_RETURN_IF_ERROR(CheckObjectKey(base));
    const fs::path start = base.empty() ? fs::path(dir_) : fs::path(LocalPath(base));
    std::vector<ObjectInfo> out;
    std::error_code ec;
    if (!fs::is_directory(start, ec)) return out;
    const size_t root_len = dir_.size() + 1;
    for (auto it = fs::recursive_directory_iterator(start, ec); !ec && it != fs::recursive_directory_iterator();
         it.increment(ec)) {
      if (!it->is_regular_file(ec)) continue;
      std::string key = it->path().string().substr(root_len);
      if (!absl::StartsWith(key, prefix)) continue;
      ObjectInfo o;
      o.size = it->file_size(ec);
      if (ec) {  // removed while we walked
        ec.clear();
        continue;
      }
      o.modified_unix_ms = ToUnixMs(it->last_write_time(ec));
      if (ec) {
        ec.clear();
        continue;
      }
      o.key = std::move(key);
      out.push_back(std::move(o));
    }
    if (ec && ec != std::errc::no_such_file_or_directory) {
      return absl::InternalError(absl::StrCat(start.string(), ": cannot list: ", ec.message()));
    }
    std::sort(out.begin(), out.end(), [](const ObjectInfo& a, const ObjectInfo& b) { return a.key < b.key; });
    return out;
  }

  absl::Status Delete(const std::string& key) override {
    VOXCAST_RETURN_IF_ERROR(CheckObjectKey(key));
    const std::string path = LocalPath(key);
    if (::unlink(path.c_str()) != 0 && errno != ENOENT) return ErrnoStatus(errno, path, "cannot remove");
    return absl::OkStatus();
  }

  // The whole directory, also empty subdirectories a file listing does not see.
  absl::Status DeletePrefix(const std::string& prefix) override {
    if (!absl::EndsWith(prefix, "/")) return absl::InvalidArgumentError(absl::StrCat("prefix '", prefix, "' must end in '/'"));
    const std::string base = prefix.substr(0, prefix.size() - 1);
    VOXCAST_RETURN_IF_ERROR(CheckObjectKey(base));
    std::error_code ec;
    fs::remove_all(LocalPath(base), ec);
    if (ec) return absl::InternalError(absl::StrCat(LocalPath(base), ": cannot remove: ", ec.message()));
    return absl::OkStatus();
  }

 private:
  static absl::Status MakeParent(const fs::path& path) {
    std::error_code ec;
    fs::create_directories(path.parent_path(), ec);
    if (ec) return absl::InternalError(absl::StrCat(path.parent_path().string(), ": cannot create: ", ec.message()));
    return absl::OkStatus();
  }

  std::string dir_;
};

}  // namespace

absl::StatusOr<std::unique_ptr<ObjectStore>> OpenFileObjectStore(const std::string& dir) {
  if (dir.empty()) return absl::InvalidArgumentError("the object store needs a directory");
  std::error_code ec;
  fs::create_directories(dir, ec);
  if (ec) return absl::PermissionDeniedError(absl::StrCat(dir, ": cannot create: ", ec.message()));
  const std::string abs = fs::weakly_canonical(fs::absolute(dir), ec).string();
  if (ec) return absl::InternalError(absl::StrCat(dir, ": cannot resolve: ", ec.message()));
  return std::unique_ptr<ObjectStore>(new FileObjectStore(abs));
}

absl::StatusOr<std::unique_ptr<ObjectStore>> OpenObjectStore(const std::string& url) {
  if (absl::StartsWith(url, "s3://")) return OpenS3ObjectStore(url);
  return OpenFileObjectStore(url);
}

}  // namespace voxcast
