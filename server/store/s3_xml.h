// The XML documents of the S3 REST API that the S3 object store reads (s3_object_store.cc),
// parsed with libxml2: ListObjectsV2 pages, multipart upload ids and error documents. Their bytes come from the
// network, so these are fuzzed (tests/fuzz/s3_xml_fuzzer.cc).
#ifndef VOXCAST_SERVER_STORE_S3_XML_H_
#define VOXCAST_SERVER_STORE_S3_XML_H_

#include <cstddef>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "server/store/object_store.h"

namespace voxcast::store_internal {

struct S3ListPage {
  std::vector<ObjectInfo> objects;  // keys with the first `strip` bytes removed
  bool truncated = false;
  std::string next_token;  // non-empty when truncated
};

// One ListObjectsV2 page. Keys not under `full_prefix`, or that are not well-formed object
// keys once `strip` bytes are removed (objects other tools put there), are left out.
// DataLoss naming `what` for anything that is not a well-formed page.
absl::StatusOr<S3ListPage> ParseS3ListPage(absl::string_view xml, absl::string_view full_prefix, size_t strip,
                                           absl::string_view what);

// The UploadId of an InitiateMultipartUploadResult. DataLoss naming `what` when there is none.
absl::StatusOr<std::string> ParseS3UploadId(absl::string_view xml, absl::string_view what);

// The Code and Message of an S3 error document; empty strings when `xml` is not one.
std::pair<std::string, std::string> ParseS3Error(absl::string_view xml);

}  // namespace voxcast::store_internal

#endif  // VOXCAST_SERVER_STORE_S3_XML_H_
