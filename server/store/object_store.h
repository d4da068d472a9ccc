// The storage interface under the study store (server/store): named objects of bytes, with
// whole-object writes that replace atomically and ranged reads. Two implementations:
//
//   FileObjectStore  files under a directory: a local disk or a shared volume (the default;
//                    file_object_store.cc). An object is a file; a write goes to a
//                    temporary name, is fsynced and renamed, and the directory is fsynced.
//   S3ObjectStore    an S3-compatible object store (Amazon S3, MinIO, Ceph RGW, ...) over
//                    HTTP with AWS Signature Version 4 (s3_object_store.cc): a ranged read is
//                    one ranged GET, so a render fetches only the units it decodes.
//
// Keys are '/'-separated segments of [A-Za-z0-9._-], none empty, "." or ".."; anything else
// is refused (InvalidArgument) before it reaches a path or a URL.
#ifndef VOXCAST_SERVER_STORE_OBJECT_STORE_H_
#define VOXCAST_SERVER_STORE_OBJECT_STORE_H_

#include <cstdint>
#include <memory>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "common/codec/container/byte_source.h"

namespace voxcast {

struct ObjectInfo {
  std::string key;
  uint64_t size = 0;
  int64_t modified_unix_ms = 0;
};

class ObjectStore {
 public:
  virtual ~ObjectStore() = default;

  // Where the objects are, for messages: "/abs/dir" or "s3://bucket/prefix" (never a secret).
  virtual std::string Describe() const = 0;
  // Stores `bytes` as `key`, replacing any object there: a reader sees either the old object
  // or all of the new one.
  virtual absl::Status Put(const std::string& key, const std::string& bytes) = 0;
  // Stores the local file `path` as `key` and removes the file (a rename when the objects
  // are files on the same file system).
  virtual absl::Status PutFile(const std::string& key, const std::string& path) = 0;
  // The whole object; NOT_FOUND naming the key when there is none.
  virtual absl::StatusOr<std::string> Get(const std::string& key) const = 0;
  // Random access to the object as it is now. Reads of an object replaced after Open fail
  // (DataLoss) rather than mix two versions' bytes where the store can tell (S3: If-Match);
  // a file stays readable as it was (the open descriptor keeps the old file).
  virtual absl::StatusOr<std::unique_ptr<container::ByteSource>> Open(const std::string& key) const = 0;
  // The objects whose keys start with `prefix`, in key order.
  virtual absl::StatusOr<std::vector<ObjectInfo>> List(const std::string& prefix) const = 0;
  // Removes `key`; OK when there is none.
  virtual absl::Status Delete(const std::string& key) = 0;
  // Removes every object whose key starts with `prefix` (which must end in '/').
  virtual absl::Status DeletePrefix(const std::string& prefix);
  // The file that holds `key` when the objects are local files; "" otherwise.
  virtual std::string LocalPath(const std::string& key) const { return ""; }
};

// InvalidArgument naming `key` unless it is a well-formed key (see above).
absl::Status CheckObjectKey(const std::string& key);

// Files under `dir` (created if needed).
absl::StatusOr<std::unique_ptr<ObjectStore>> OpenFileObjectStore(const std::string& dir);

// An S3-compatible store:
//   s3://BUCKET[/PREFIX][?endpoint=URL][&region=REGION]
// Objects are BUCKET/PREFIX/KEY, addressed path-style at `endpoint` (default
// https://s3.REGION.amazonaws.com; e.g. http://minio:9000). The region defaults to
// $AWS_REGION, then us-east-1. Credentials come from the environment, as every S3 tool
// takes them: AWS_ACCESS_KEY_ID, AWS_SECRET_ACCESS_KEY, and AWS_SESSION_TOKEN when set.
// FailedPrecondition when they are missing; UNAVAILABLE when the endpoint cannot be reached;
// PermissionDenied when it refuses the credentials or NOT_FOUND when the bucket is missing.
absl::StatusOr<std::unique_ptr<ObjectStore>> OpenS3ObjectStore(const std::string& url);

// "s3://..." -> OpenS3ObjectStore; anything else is a directory.
absl::StatusOr<std::unique_ptr<ObjectStore>> OpenObjectStore(const std::string& url);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_STORE_OBJECT_STORE_H_
