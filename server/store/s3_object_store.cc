// Objects in an S3-compatible object store (object_store.h), over libcurl. libcurl signs
// each request with AWS Signature Version 4 (CURLOPT_AWS_SIGV4); this file supplies the
// payload's SHA-256 (x-amz-content-sha256, which S3 requires and signs), builds path-style
// URLs and canonical, pre-sorted query strings, and maps S3's answers to absl::Status.
// Listings (ListObjectsV2) and error documents are XML, parsed with libxml2 (s3_xml.h).
//
// Debian 12's libs3 (2.0) signs only with Signature Version 2, which current S3 services
// refuse; that is why this store is written over libcurl instead.
//
// Requests that fail for transient reasons (connection errors, 5xx, 429 SlowDown) are
// retried with exponential backoff, kAttempts times in all; every request here is
// idempotent (whole-object PUT, GET, HEAD, DELETE).
#include <curl/curl.h>
#include <openssl/evp.h>

#include <algorithm>
#include <chrono>
#include <cstdlib>
#include <cstring>
#include <fstream>
#include <functional>
#include <list>
#include <memory>
#include <mutex>
#include <sstream>
#include <thread>
#include <utility>
#include <vector>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "absl/time/time.h"
#include "common/base/status_macros.h"
#include "common/codec/container/byte_source.h"
#include "server/store/object_store.h"
#include "server/store/s3_xml.h"

namespace voxcast {
namespace {

constexpr int kAttempts = 4;
constexpr long kConnectTimeoutS = 5;
// A transfer slower than 1 byte/s for this long is abandoned (and retried).
constexpr long kStallTimeoutS = 30;

std::string HexSha256(absl::string_view bytes) {
  unsigned char md[EVP_MAX_MD_SIZE];
  unsigned int len = 0;
  EVP_Digest(bytes.data(), bytes.size(), md, &len, EVP_sha256(), nullptr);
  static const char kHex[] = "0123456789abcdef";
  std::string out;
  for (unsigned int i = 0; i < len; ++i) {
    out.push_back(kHex[md[i] >> 4]);
    out.push_back(kHex[md[i] & 15]);
  }
  return out;
}

// RFC 3986 unreserved characters stay; everything else is %XX (SigV4's URI encoding).
std::string UriEncode(absl::string_view s) {
  static const char kHex[] = "0123456789ABCDEF";
  std::string out;
  for (unsigned char c : s) {
    if (absl::ascii_isalnum(c) || c == '-' || c == '_' || c == '.' || c == '~') {
      out.push_back(static_cast<char>(c));
    } else {
      out.push_back('%');
      out.push_back(kHex[c >> 4]);
      out.push_back(kHex[c & 15]);
    }
  }
  return out;
}

struct Response {
  long code = 0;
  std::string body;
  std::string etag;
  uint64_t content_length = 0;
  bool has_content_length = false;
};

// Where a response body goes: a string, or a caller's buffer of exactly `cap` bytes.
struct Sink {
  std::string* str = nullptr;
  char* buf = nullptr;
  size_t cap = 0, len = 0;
  bool overflow = false;
};

size_t OnBody(char* p, size_t size, size_t n, void* user) {
  Sink* s = static_cast<Sink*>(user);
  const size_t bytes = size * n;
  if (s->buf) {
    if (s->len + bytes > s->cap) {
      s->overflow = true;
      return 0;  // aborts the transfer
    }
    std::memcpy(s->buf + s->len, p, bytes);
  } else {
    s->str->append(p, bytes);
  }
  s->len += bytes;
  return bytes;
}

size_t OnHeader(char* p, size_t size, size_t n, void* user) {
  Response* r = static_cast<Response*>(user);
  const absl::string_view line(p, size * n);
  const size_t colon = line.find(':');
  if (colon != absl::string_view::npos) {
    const std::string name = absl::AsciiStrToLower(line.substr(0, colon));
    const absl::string_view value = absl::StripAsciiWhitespace(line.substr(colon + 1));
    if (name == "etag") r->etag = std::string(value);
    if (name == "content-length") r->has_content_length = absl::SimpleAtoi(value, &r->content_length);
  }
  return size * n;
}

class S3ObjectStore;

// Ranged GETs of one object version (If-Match its ETag). A decoder reads many small units
// one after another (a full ESW frame of a chest CT: ~400 reads); each GET costs a round trip
// to the store, so small reads go through a cache of aligned chunks: the chunks a read
// misses are fetched in one GET, and neighbouring units come from memory. Reads of more
// than kDirectChunks chunks bypass the cache.
class S3Source final : public container::ByteSource {
 public:
  static constexpr uint64_t kChunk = 256 << 10;
  static constexpr size_t kCachedChunks = 64;  // 16 MiB per open object at most
  static constexpr uint64_t kDirectChunks = 8;

  S3Source(const S3ObjectStore* store, std::string key, uint64_t size, std::string etag, std::string name)
      : store_(store), key_(std::move(key)), size_(size), etag_(std::move(etag)), name_(std::move(name)) {}
  uint64_t size() const override { return size_; }
  std::string name() const override { return name_; }
  absl::Status Read(uint64_t offset, size_t n, void* dst) const override;

 private:
  using Chunk = std::shared_ptr<const std::string>;
  Chunk Cached(uint64_t index) const;  // null when not cached; refreshes its place (mu_ held)

  const S3ObjectStore* store_;
  std::string key_;
  uint64_t size_;
  std::string etag_;
  std::string name_;
  mutable std::mutex mu_;
  mutable std::list<std::pair<uint64_t, Chunk>> lru_;  // most recent first
};

class S3ObjectStore final : public ObjectStore {
 public:
  S3ObjectStore(std::string bucket, std::string prefix, std::string endpoint, std::string region,
                std::string access_key, std::string secret_key, std::string session_token, uint64_t part_bytes)
      : part_bytes_(part_bytes),
        bucket_(std::move(bucket)),
        prefix_(std::move(prefix)),
        endpoint_(std::move(endpoint)),
        sigv4_(absl::StrCat("aws:amz:", region, ":s3")),
        access_key_(std::move(access_key)),
        secret_key_(std::move(secret_key)),
        session_token_(std::move(session_token)) {}

  ~S3ObjectStore() override {
    for (CURL* h : idle_) curl_easy_cleanup(h);
  }

  std::string Describe() const override {
    return absl::StrCat("s3://", bucket_, prefix_.empty() ? "" : "/", prefix_);
  }

  // Lists one key to prove the endpoint, the credentials and the bucket.
  absl::Status Probe() const {
    VOXCAST_ASSIGN_OR_RETURN(Response r, Send("GET", ListQuery(prefix_.empty() ? "" : prefix_ + "/", "", 1), "", {}));
    return Check(r, "", "listing the bucket");
  }

  absl::Status Put(const std::string& key, const std::string& bytes) override {
    VOXCAST_RETURN_IF_ERROR(CheckObjectKey(key));
    if (bytes.size() > part_bytes_) {
      return PutParts(key, bytes.size(), [&](uint64_t offset, size_t n, std::string& part) {
        part.assign(bytes, offset, n);
        return absl::OkStatus();
      });
    }
    VOXCAST_ASSIGN_OR_RETURN(Response r, Send("PUT", ObjectPath(key), bytes, {"Content-Type: application/octet-stream"}));
    return Check(r, key, "writing");
  }

  // A file of more than one part goes up as a multipart upload, read a part at a time, so
  // memory stays at one part and objects may pass the 5 GB of a single PUT.
  absl::Status PutFile(const std::string& key, const std::string& path) override {
    VOXCAST_RETURN_IF_ERROR(CheckObjectKey(key));
    std::ifstream in(path, std::ios::binary | std::ios::ate);
    if (!in) return absl::NotFoundError(absl::StrCat(path, ": cannot open"));
    const uint64_t size = static_cast<uint64_t>(in.tellg());
    in.seekg(0);
    if (size <= part_bytes_) {
      std::string bytes(size, '\0');
      if (!in.read(bytes.data(), static_cast<std::streamsize>(size))) {
        return absl::InternalError(absl::StrCat(path, ": read failed"));
      }
      VOXCAST_RETURN_IF_ERROR(Put(key, bytes));
    } else {
      VOXCAST_RETURN_IF_ERROR(PutParts(key, size, [&](uint64_t offset, size_t n, std::string& part) {
        part.resize(n);
        in.seekg(static_cast<std::streamoff>(offset));
        if (!in.read(part.data(), static_cast<std::streamsize>(n))) {
          return absl::InternalError(absl::StrCat(path, ": read failed at byte ", offset));
        }
        return absl::OkStatus();
      }));
    }
    std::remove(path.c_str());
    return absl::OkStatus();
  }

  absl::StatusOr<std::string> Get(const std::string& key) const override {
    VOXCAST_RETURN_IF_ERROR(CheckObjectKey(key));
    VOXCAST_ASSIGN_OR_RETURN(Response r, Send("GET", ObjectPath(key), "", {}));
    VOXCAST_RETURN_IF_ERROR(Check(r, key, "reading"));
    return std::move(r.body);
  }

  absl::StatusOr<std::unique_ptr<container::ByteSource>> Open(const std::string& key) const override {
    VOXCAST_RETURN_IF_ERROR(CheckObjectKey(key));
    VOXCAST_ASSIGN_OR_RETURN(Response r, Send("HEAD", ObjectPath(key), "", {}));
    VOXCAST_RETURN_IF_ERROR(Check(r, key, "opening"));
    if (!r.has_content_length) return absl::DataLossError(absl::StrCat(Name(key), ": HEAD gave no Content-Length"));
    return std::unique_ptr<container::ByteSource>(new S3Source(this, key, r.content_length, r.etag, Name(key)));
  }

  absl::StatusOr<std::vector<ObjectInfo>> List(const std::string& prefix) const override {
    std::vector<ObjectInfo> out;
    const std::string full = prefix_.empty() ? prefix : absl::StrCat(prefix_, "/", prefix);
    std::string token;
    for (int page = 0;; ++page) {
      VOXCAST_ASSIGN_OR_RETURN(Response r, Send("GET", ListQuery(full, token, 1000), "", {}));
      VOXCAST_RETURN_IF_ERROR(Check(r, "", absl::StrCat("listing '", prefix, "'")));
      VOXCAST_ASSIGN_OR_RETURN(
          store_internal::S3ListPage p,
          store_internal::ParseS3ListPage(r.body, full, prefix_.empty() ? 0 : prefix_.size() + 1,
                                          absl::StrCat(Describe(), ": listing '", prefix, "'")));
      for (ObjectInfo& o : p.objects) out.push_back(std::move(o));
      if (!p.truncated) break;
      if (p.next_token == token || page > 1000000) {
        return absl::DataLossError(absl::StrCat(Describe(), ": listing '", prefix, "': the pages do not end"));
      }
      token = std::move(p.next_token);
    }
    std::sort(out.begin(), out.end(), [](const ObjectInfo& a, const ObjectInfo& b) { return a.key < b.key; });
    return out;
  }

  absl::Status Delete(const std::string& key) override {
    VOXCAST_RETURN_IF_ERROR(CheckObjectKey(key));
    VOXCAST_ASSIGN_OR_RETURN(Response r, Send("DELETE", ObjectPath(key), "", {}));
    if (r.code == 404) return absl::OkStatus();
    return Check(r, key, "removing");
  }

  // A ranged GET of [offset, offset + n) of the version whose ETag is `etag` into `dst`.
  absl::Status ReadRange(const std::string& key, const std::string& etag, uint64_t offset, size_t n, void* dst) const {
    std::vector<std::string> headers = {absl::StrCat("Range: bytes=", offset, "-", offset + n - 1)};
    if (!etag.empty()) headers.push_back(absl::StrCat("If-Match: ", etag));
    Sink sink;
    sink.buf = static_cast<char*>(dst);
    sink.cap = n;
    VOXCAST_ASSIGN_OR_RETURN(Response r, Send("GET", ObjectPath(key), "", headers, &sink));
    if (r.code == 412) {
      return absl::DataLossError(absl::StrCat(Name(key), ": the object was replaced while it was being read"));
    }
    if (r.code == 416) return absl::DataLossError(absl::StrCat(Name(key), ": bytes ", offset, "+", n, " are past its end"));
    VOXCAST_RETURN_IF_ERROR(Check(r, key, "reading"));
    if (sink.overflow || sink.len != n) {
      return absl::DataLossError(absl::StrCat(Name(key), ": asked for ", n, " bytes at ", offset, ", got ",
                                              sink.overflow ? "more" : absl::StrCat(sink.len)));
    }
    return absl::OkStatus();
  }

 private:
  // Multipart upload of `size` bytes in parts of part_bytes_ (the last shorter), `read`
  // filling each part: CreateMultipartUpload, UploadPart per part, CompleteMultipartUpload;
  // any failure aborts the upload, so no parts are left behind to be billed.
  using PartReader = std::function<absl::Status(uint64_t offset, size_t n, std::string& part)>;
  absl::Status PutParts(const std::string& key, uint64_t size, const PartReader& read) {
    const uint64_t parts = (size + part_bytes_ - 1) / part_bytes_;
    if (parts > 10000) {
      return absl::InvalidArgumentError(absl::StrCat(Name(key), ": ", size, " bytes need ", parts,
                                                     " parts of ", part_bytes_, " (S3 allows 10000)"));
    }
    VOXCAST_ASSIGN_OR_RETURN(Response created, Send("POST", ObjectPath(key) + "?uploads=", "",
                                                    {"Content-Type: application/octet-stream"}));
    VOXCAST_RETURN_IF_ERROR(Check(created, key, "starting a multipart upload"));
    VOXCAST_ASSIGN_OR_RETURN(const std::string upload,
                             store_internal::ParseS3UploadId(created.body, absl::StrCat(Name(key), ": starting a multipart upload")));
    const std::string base = absl::StrCat(ObjectPath(key), "?");
    auto abort = [&](absl::Status why) {
      (void)Send("DELETE", absl::StrCat(base, "uploadId=", UriEncode(upload)), "", {});
      return why;
    };
    std::string complete = "<CompleteMultipartUpload>";
    std::string part;
    for (uint64_t k = 0; k < parts; ++k) {
      const uint64_t offset = k * part_bytes_;
      const size_t n = static_cast<size_t>(std::min(part_bytes_, size - offset));
      if (absl::Status r = read(offset, n, part); !r.ok()) return abort(r);
      // Query parameters in SigV4's canonical order.
      absl::StatusOr<Response> sent =
          Send("PUT", absl::StrCat(base, "partNumber=", k + 1, "&uploadId=", UriEncode(upload)), part, {});
      if (!sent.ok()) return abort(sent.status());
      if (absl::Status c = Check(*sent, key, absl::StrCat("writing part ", k + 1, " of ", parts)); !c.ok()) return abort(c);
      if (sent->etag.empty()) return abort(absl::DataLossError(absl::StrCat(Name(key), ": part ", k + 1, " has no ETag")));
      absl::StrAppend(&complete, "<Part><PartNumber>", k + 1, "</PartNumber><ETag>", XmlEscape(sent->etag),
                      "</ETag></Part>");
    }
    absl::StrAppend(&complete, "</CompleteMultipartUpload>");
    absl::StatusOr<Response> done = Send("POST", absl::StrCat(base, "uploadId=", UriEncode(upload)), complete,
                                         {"Content-Type: application/xml"});
    if (!done.ok()) return abort(done.status());
    if (absl::Status c = Check(*done, key, "completing a multipart upload"); !c.ok()) return abort(c);
    // S3 may answer 200 with an error document when completion fails late.
    if (const auto [code, message] = store_internal::ParseS3Error(done->body); !code.empty()) {
      return abort(absl::UnavailableError(absl::StrCat(Name(key), ": completing a multipart upload: ", code, ": ",
                                                       message.substr(0, 300))));
    }
    return absl::OkStatus();
  }

  static std::string XmlEscape(absl::string_view s) {
    std::string out;
    for (char c : s) {
      switch (c) {
        case '&': out += "&amp;"; break;
        case '<': out += "&lt;"; break;
        case '>': out += "&gt;"; break;
        case '"': out += "&quot;"; break;
        default: out += c;
      }
    }
    return out;
  }

  std::string Name(const std::string& key) const { return absl::StrCat(Describe(), "/", key); }
  std::string ObjectPath(const std::string& key) const {
    return absl::StrCat("/", bucket_, "/", prefix_.empty() ? "" : prefix_ + "/", key);
  }
  // ListObjectsV2 with the parameters in SigV4's canonical (sorted, encoded) order.
  std::string ListQuery(const std::string& prefix, const std::string& token, int max_keys) const {
    std::string q = absl::StrCat("/", bucket_, "?");
    if (!token.empty()) absl::StrAppend(&q, "continuation-token=", UriEncode(token), "&");
    absl::StrAppend(&q, "list-type=2&max-keys=", max_keys, "&prefix=", UriEncode(prefix));
    return q;
  }

  // OK for 2xx; otherwise a status naming the object (or the store) and S3's error code.
  absl::Status Check(const Response& r, const std::string& key, absl::string_view what) const {
    if (r.code >= 200 && r.code < 300) return absl::OkStatus();
    const auto [code, message] = store_internal::ParseS3Error(r.body);
    const std::string where = key.empty() ? Describe() : Name(key);
    const std::string msg = absl::StrCat(where, ": ", what, ": HTTP ", r.code, code.empty() ? "" : " ", code,
                                         message.empty() ? "" : ": ", message.substr(0, 300));
    if (r.code == 404) {
      return absl::NotFoundError(code == "NoSuchBucket" ? msg : absl::StrCat(where, ": no such object"));
    }
    if (r.code == 401) return absl::UnauthenticatedError(msg);
    if (r.code == 403) return absl::PermissionDeniedError(msg);
    if (r.code == 429 || r.code >= 500) return absl::UnavailableError(msg);
    return absl::InternalError(msg);
  }

  CURL* Acquire() const {
    {
      std::lock_guard<std::mutex> lock(mu_);
      if (!idle_.empty()) {
        CURL* h = idle_.back();
        idle_.pop_back();
        curl_easy_reset(h);  // keeps the connection cache
        return h;
      }
    }
    return curl_easy_init();
  }
  void Release(CURL* h) const {
    std::lock_guard<std::mutex> lock(mu_);
    if (idle_.size() < 16) {
      idle_.push_back(h);
    } else {
      curl_easy_cleanup(h);
    }
  }

  // One request, retried on transient failures. `sink` (else Response::body) takes the body.
  absl::StatusOr<Response> Send(const std::string& method, const std::string& path, const std::string& body,
                                const std::vector<std::string>& extra, Sink* sink = nullptr) const {
    absl::Status last;
    for (int attempt = 0; attempt < kAttempts; ++attempt) {
      if (attempt > 0) std::this_thread::sleep_for(std::chrono::milliseconds(100 << (2 * (attempt - 1))));
      Response r;
      Sink own;
      own.str = &r.body;
      Sink* s = sink ? sink : &own;
      s->len = 0;
      s->overflow = false;
      CURL* h = Acquire();
      if (!h) return absl::ResourceExhaustedError("curl_easy_init failed");
      const std::string url = endpoint_ + path;
      curl_slist* headers = nullptr;
      const std::vector<std::string> fixed = {absl::StrCat("x-amz-content-sha256: ", HexSha256(body)), "Expect:"};
      for (const std::string& line : fixed) headers = curl_slist_append(headers, line.c_str());
      if (!session_token_.empty()) {
        headers = curl_slist_append(headers, absl::StrCat("x-amz-security-token: ", session_token_).c_str());
      }
      for (const std::string& line : extra) headers = curl_slist_append(headers, line.c_str());
      curl_easy_setopt(h, CURLOPT_URL, url.c_str());
      curl_easy_setopt(h, CURLOPT_NOSIGNAL, 1L);
      curl_easy_setopt(h, CURLOPT_CONNECTTIMEOUT, kConnectTimeoutS);
      curl_easy_setopt(h, CURLOPT_LOW_SPEED_LIMIT, 1L);
      curl_easy_setopt(h, CURLOPT_LOW_SPEED_TIME, kStallTimeoutS);
      curl_easy_setopt(h, CURLOPT_AWS_SIGV4, sigv4_.c_str());
      curl_easy_setopt(h, CURLOPT_USERNAME, access_key_.c_str());
      curl_easy_setopt(h, CURLOPT_PASSWORD, secret_key_.c_str());
      curl_easy_setopt(h, CURLOPT_HTTPHEADER, headers);
      curl_easy_setopt(h, CURLOPT_WRITEFUNCTION, OnBody);
      curl_easy_setopt(h, CURLOPT_WRITEDATA, s);
      curl_easy_setopt(h, CURLOPT_HEADERFUNCTION, OnHeader);
      curl_easy_setopt(h, CURLOPT_HEADERDATA, &r);
      if (method == "HEAD") {
        curl_easy_setopt(h, CURLOPT_NOBODY, 1L);
      } else if (method == "PUT" || method == "POST") {
        curl_easy_setopt(h, CURLOPT_CUSTOMREQUEST, method.c_str());
        curl_easy_setopt(h, CURLOPT_POSTFIELDSIZE_LARGE, static_cast<curl_off_t>(body.size()));
        curl_easy_setopt(h, CURLOPT_POSTFIELDS, body.data());
      } else if (method != "GET") {
        curl_easy_setopt(h, CURLOPT_CUSTOMREQUEST, method.c_str());
      }
      const CURLcode rc = curl_easy_perform(h);
      curl_easy_getinfo(h, CURLINFO_RESPONSE_CODE, &r.code);
      curl_slist_free_all(headers);
      Release(h);
      if (rc == CURLE_WRITE_ERROR && s->overflow) return r;  // the caller reports the short/long read
      if (rc != CURLE_OK) {
        last = absl::UnavailableError(absl::StrCat(Describe(), ": ", method, " ", path, " at ", endpoint_, ": ",
                                                   curl_easy_strerror(rc)));
        continue;
      }
      if (r.code == 429 || r.code >= 500) {
        last = Check(r, "", absl::StrCat(method, " ", path));
        continue;
      }
      return r;
    }
    return last;
  }

  uint64_t part_bytes_;  // multipart above this, in parts of this size
  std::string bucket_, prefix_, endpoint_, sigv4_;
  std::string access_key_, secret_key_, session_token_;
  mutable std::mutex mu_;
  mutable std::vector<CURL*> idle_;
};

absl::Status S3Source::Read(uint64_t offset, size_t n, void* dst) const {
  if (n == 0) return absl::OkStatus();
  if (offset > size_ || n > size_ - offset) {
    return absl::DataLossError(absl::StrCat(name_, ": truncated: ", n, " bytes at ", offset, " of ", size_));
  }
  const uint64_t first = offset / kChunk, last = (offset + n - 1) / kChunk;
  if (last - first + 1 > kDirectChunks) return store_->ReadRange(key_, etag_, offset, n, dst);
  std::vector<Chunk> chunks(last - first + 1);
  {
    std::lock_guard<std::mutex> lock(mu_);
    for (uint64_t c = first; c <= last; ++c) chunks[c - first] = Cached(c);
  }
  // The missing chunks, as runs of consecutive ones: one GET per run (fetched without the
  // lock; two readers missing the same chunk may both fetch it).
  for (uint64_t c = first; c <= last;) {
    if (chunks[c - first]) {
      ++c;
      continue;
    }
    uint64_t end = c;
    while (end + 1 <= last && !chunks[end + 1 - first]) ++end;
    const uint64_t lo = c * kChunk, hi = std::min(size_, (end + 1) * kChunk);
    std::string run(hi - lo, '\0');
    VOXCAST_RETURN_IF_ERROR(store_->ReadRange(key_, etag_, lo, run.size(), run.data()));
    std::lock_guard<std::mutex> lock(mu_);
    for (uint64_t k = c; k <= end; ++k) {
      const uint64_t at = (k - c) * kChunk;
      auto chunk = std::make_shared<const std::string>(run.substr(at, std::min<uint64_t>(kChunk, run.size() - at)));
      chunks[k - first] = chunk;
      lru_.emplace_front(k, std::move(chunk));
    }
    while (lru_.size() > kCachedChunks) lru_.pop_back();
    c = end + 1;
  }
  char* out = static_cast<char*>(dst);
  for (uint64_t c = first; c <= last; ++c) {
    const uint64_t lo = std::max(offset, c * kChunk), hi = std::min(offset + n, (c + 1) * kChunk);
    const std::string& bytes = *chunks[c - first];
    if (hi - c * kChunk > bytes.size()) return absl::DataLossError(absl::StrCat(name_, ": short chunk ", c));
    std::memcpy(out + (lo - offset), bytes.data() + (lo - c * kChunk), hi - lo);
  }
  return absl::OkStatus();
}

S3Source::Chunk S3Source::Cached(uint64_t index) const {
  for (auto it = lru_.begin(); it != lru_.end(); ++it) {
    if (it->first == index) {
      lru_.splice(lru_.begin(), lru_, it);
      return lru_.front().second;
    }
  }
  return nullptr;
}

std::string Env(const char* name) {
  const char* v = std::getenv(name);
  return v ? v : "";
}

}  // namespace

absl::StatusOr<std::unique_ptr<ObjectStore>> OpenS3ObjectStore(const std::string& url) {
  static std::once_flag once;
  std::call_once(once, [] {
    curl_global_init(CURL_GLOBAL_DEFAULT);
  });
  auto bad = [&](absl::string_view why) {
    return absl::InvalidArgumentError(absl::StrCat("object store URL '", url, "': ", why));
  };
  if (!absl::StartsWith(url, "s3://")) return bad("does not start with s3://");
  absl::string_view rest = absl::string_view(url).substr(5);
  absl::string_view query;
  if (const size_t q = rest.find('?'); q != absl::string_view::npos) {
    query = rest.substr(q + 1);
    rest = rest.substr(0, q);
  }
  std::string bucket(rest.substr(0, rest.find('/')));
  std::string prefix(rest.find('/') == absl::string_view::npos ? "" : rest.substr(rest.find('/') + 1));
  while (absl::EndsWith(prefix, "/")) prefix.pop_back();
  if (bucket.empty() || bucket.size() > 63 || !CheckObjectKey(bucket).ok() || absl::StrContains(bucket, "/")) {
    return bad("needs a bucket name of [a-z0-9.-]");
  }
  if (!prefix.empty() && !CheckObjectKey(prefix).ok()) return bad("the prefix has characters outside [A-Za-z0-9._-/]");
  std::string endpoint, region = Env("AWS_REGION");
  uint64_t part_mb = 64;
  for (absl::string_view kv : absl::StrSplit(query, '&', absl::SkipEmpty())) {
    const size_t eq = kv.find('=');
    const absl::string_view k = kv.substr(0, eq), v = eq == absl::string_view::npos ? "" : kv.substr(eq + 1);
    if (k == "endpoint") {
      endpoint = std::string(v);
    } else if (k == "region") {
      region = std::string(v);
    } else if (k == "part_mb") {
      // S3's parts are 5 MiB to 5 GiB.
      if (!absl::SimpleAtoi(v, &part_mb) || part_mb < 5 || part_mb > 5120) return bad("part_mb must be 5..5120");
    } else {
      return bad(absl::StrCat("unknown parameter '", k, "' (endpoint, region, part_mb)"));
    }
  }
  if (region.empty()) region = "us-east-1";
  for (char c : region) {
    if (!(absl::ascii_isalnum(c) || c == '-')) return bad("the region has characters outside [a-z0-9-]");
  }
  if (endpoint.empty()) endpoint = absl::StrCat("https://s3.", region, ".amazonaws.com");
  while (absl::EndsWith(endpoint, "/")) endpoint.pop_back();
  if (!absl::StartsWith(endpoint, "http://") && !absl::StartsWith(endpoint, "https://")) {
    return bad("the endpoint must be an http:// or https:// URL");
  }
  const std::string key = Env("AWS_ACCESS_KEY_ID"), secret = Env("AWS_SECRET_ACCESS_KEY");
  if (key.empty() || secret.empty()) {
    return absl::FailedPreconditionError(
        absl::StrCat("object store s3://", bucket, ": set AWS_ACCESS_KEY_ID and AWS_SECRET_ACCESS_KEY"));
  }
  auto store = std::make_unique<S3ObjectStore>(bucket, prefix, endpoint, region, key, secret, Env("AWS_SESSION_TOKEN"),
                                               part_mb << 20);
  VOXCAST_RETURN_IF_ERROR(store->Probe());
  return std::unique_ptr<ObjectStore>(std::move(store));
}

}  // namespace voxcast
