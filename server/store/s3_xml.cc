#include "server/store/s3_xml.h"

#include <libxml/parser.h>
#include <libxml/tree.h>

#include <algorithm>
#include <climits>
#include <cstring>
#include <mutex>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/time/time.h"

namespace voxcast::store_internal {
namespace {

bool Named(const xmlNode* n, const char* name) {
  return n->type == XML_ELEMENT_NODE && std::strcmp(reinterpret_cast<const char*>(n->name), name) == 0;
}

// The text of the first child element of `node` called `name`; "" when there is none.
std::string ChildText(const xmlNode* node, const char* name) {
  for (xmlNode* c = node ? node->children : nullptr; c; c = c->next) {
    if (Named(c, name)) {
      xmlChar* t = xmlNodeGetContent(c);
      std::string out = t ? reinterpret_cast<const char*>(t) : "";
      xmlFree(t);
      return out;
    }
  }
  return "";
}

class XmlDoc {
 public:
  explicit XmlDoc(absl::string_view body) {
    static std::once_flag once;
    std::call_once(once, [] { xmlInitParser(); });
    // No network, no entity expansion, no DTD loading: the document is data, not a program.
    if (body.size() < INT_MAX) {
      doc_ = xmlReadMemory(body.data(), static_cast<int>(body.size()), "s3.xml", nullptr,
                           XML_PARSE_NONET | XML_PARSE_NOERROR | XML_PARSE_NOWARNING);
    }
  }
  ~XmlDoc() {
    if (doc_) xmlFreeDoc(doc_);
  }
  XmlDoc(const XmlDoc&) = delete;
  XmlDoc& operator=(const XmlDoc&) = delete;
  const xmlNode* root() const { return doc_ ? xmlDocGetRootElement(doc_) : nullptr; }

 private:
  xmlDoc* doc_ = nullptr;
};

}  // namespace

absl::StatusOr<S3ListPage> ParseS3ListPage(absl::string_view xml, absl::string_view full_prefix, size_t strip,
                                           absl::string_view what) {
  XmlDoc doc(xml);
  const xmlNode* root = doc.root();
  if (!root || !Named(root, "ListBucketResult")) {
    return absl::DataLossError(absl::StrCat(what, ": not a ListBucketResult"));
  }
  S3ListPage page;
  for (xmlNode* c = root->children; c; c = c->next) {
    if (!Named(c, "Contents")) continue;
    std::string key = ChildText(c, "Key");
    if (!absl::StartsWith(key, full_prefix) || key.size() <= strip) continue;
    ObjectInfo o;
    o.key = key.substr(strip);
    if (!CheckObjectKey(o.key).ok()) continue;
    if (!absl::SimpleAtoi(ChildText(c, "Size"), &o.size)) {
      return absl::DataLossError(absl::StrCat(what, ": object '", o.key, "' has no size"));
    }
    absl::Time t;
    std::string err;
    if (absl::ParseTime("%Y-%m-%dT%H:%M:%E*SZ", ChildText(c, "LastModified"), absl::UTCTimeZone(), &t, &err)) {
      o.modified_unix_ms = absl::ToUnixMillis(t);
    }
    page.objects.push_back(std::move(o));
  }
  page.truncated = ChildText(root, "IsTruncated") == "true";
  if (page.truncated) {
    page.next_token = ChildText(root, "NextContinuationToken");
    if (page.next_token.empty()) return absl::DataLossError(absl::StrCat(what, ": truncated without a token"));
  }
  return page;
}

absl::StatusOr<std::string> ParseS3UploadId(absl::string_view xml, absl::string_view what) {
  XmlDoc doc(xml);
  const xmlNode* root = doc.root();
  if (!root || !Named(root, "InitiateMultipartUploadResult")) {
    return absl::DataLossError(absl::StrCat(what, ": the answer is not an InitiateMultipartUploadResult"));
  }
  std::string id = ChildText(root, "UploadId");
  // Upload ids are opaque but printable; one with controls or spaces would not survive a query.
  if (id.empty() || id.size() > 1024 ||
      std::any_of(id.begin(), id.end(), [](char c) { return static_cast<unsigned char>(c) <= 0x20 || c == 0x7f; })) {
    return absl::DataLossError(absl::StrCat(what, ": no usable UploadId"));
  }
  return id;
}

std::pair<std::string, std::string> ParseS3Error(absl::string_view xml) {
  if (xml.empty()) return {};
  XmlDoc doc(xml);
  const xmlNode* root = doc.root();
  if (!root || !Named(root, "Error")) return {};
  return {ChildText(root, "Code"), ChildText(root, "Message")};
}

}  // namespace voxcast::store_internal
