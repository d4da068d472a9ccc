// Fuzz target for what a PACS sends back (server/pacs): a WADO-RS response (its Content-Type
// line, then the multipart body) or a QIDO-RS JSON document, chosen by the first byte. A
// malformed response must be refused with a status that says why; the parts handed back
// must lie inside the body.
#include <cstdint>
#include <cstdlib>
#include <string>

#include "absl/strings/string_view.h"
#include "server/pacs/multipart.h"
#include "server/pacs/qido.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  if (size < 1 || size > (1 << 20)) return 0;
  const std::string in(reinterpret_cast<const char*>(data) + 1, size - 1);
  if (data[0] & 1) {
    auto series = voxcast::ParseQidoSeries(in);
    if (!series.ok() && series.status().message().empty()) std::abort();
    return 0;
  }
  const size_t eol = in.find('\n');
  const absl::string_view content_type = absl::string_view(in).substr(0, eol == std::string::npos ? in.size() : eol);
  const absl::string_view body = eol == std::string::npos ? absl::string_view() : absl::string_view(in).substr(eol + 1);
  auto boundary = voxcast::MultipartBoundary(content_type);
  if (!boundary.ok()) {
    if (boundary.status().message().empty()) std::abort();
    return 0;
  }
  auto parts = voxcast::ParseMultipart(body, *boundary);
  if (!parts.ok()) {
    if (parts.status().message().empty()) std::abort();
    return 0;
  }
  for (const auto& p : *parts) {
    if (!p.body.empty() && (p.body.data() < body.data() || p.body.data() + p.body.size() > body.data() + body.size())) {
      std::abort();  // a part outside the body it came from
    }
  }
  return 0;
}
