// Fuzz target for the S3 documents the object store reads from the network
// (server/store/s3_xml.h): ListObjectsV2 pages, multipart upload ids and error documents. A
// page is either refused (DataLoss) or every key it yields is a well-formed object key under
// the prefix, and a truncated page always carries a token; an upload id is refused or
// printable without spaces.
#include <cstdint>
#include <cstdlib>
#include <string>

#include "absl/strings/match.h"
#include "server/store/object_store.h"
#include "server/store/s3_xml.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size > 1 << 20) return 0;
  const std::string xml(reinterpret_cast<const char*>(data), size);
  for (const char* prefix : {"", "site/"}) {
    const std::string full = std::string(prefix) + "studies/";
    auto page = voxcast::store_internal::ParseS3ListPage(xml, full, std::string(prefix).size(), "fuzz");
    if (!page.ok()) {
      if (page.status().code() != absl::StatusCode::kDataLoss) std::abort();
      continue;
    }
    for (const voxcast::ObjectInfo& o : page->objects) {
      if (!voxcast::CheckObjectKey(o.key).ok() || !absl::StartsWith(o.key, "studies/")) std::abort();
    }
    if (page->truncated && page->next_token.empty()) std::abort();
  }
  auto upload = voxcast::store_internal::ParseS3UploadId(xml, "fuzz");
  if (upload.ok()) {
    if (upload->empty()) std::abort();
    for (char c : *upload) {
      if (static_cast<unsigned char>(c) <= 0x20 || c == 0x7f) std::abort();
    }
  } else if (upload.status().code() != absl::StatusCode::kDataLoss) {
    std::abort();
  }
  (void)voxcast::store_internal::ParseS3Error(xml);
  return 0;
}
