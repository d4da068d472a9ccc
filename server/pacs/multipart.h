// MIME multipart bodies (RFC 2046 §5.1) as WADO-RS returns them: `multipart/related;
// type="application/dicom"; boundary=...`, one DICOM instance a part.
//
// The parser works on the whole body in memory and hands back views into it. A delimiter is
// CRLF (or a bare LF, which some servers send), "--", the boundary, then optional spaces and
// a line break; the CRLF before it belongs to the delimiter, not to the part, so a part's
// bytes come back exactly as sent, CR and LF included. The body must end with the closing
// delimiter ("--boundary--"); anything else is DataLoss, since a cut-off response would
// otherwise lose its last instance silently.
#ifndef VOXCAST_SERVER_PACS_MULTIPART_H_
#define VOXCAST_SERVER_PACS_MULTIPART_H_

#include <string>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"

namespace voxcast {

struct MultipartPart {
  // The part's header fields in order, names lower-cased, values trimmed.
  std::vector<std::pair<std::string, std::string>> headers;
  absl::string_view body;  // into the parsed body

  // The value of header `name` (any case), or "" when absent.
  std::string Header(absl::string_view name) const;
};

// The boundary parameter of a Content-Type value ("multipart/related; type=...;
// boundary=XYZ", quoted or not). DataLoss, quoting the value, when the type is not
// multipart/* or the boundary is missing, empty or longer than 70 characters.
absl::StatusOr<std::string> MultipartBoundary(absl::string_view content_type);

// The parts of `body`. Text before the first delimiter (the preamble) and after the closing
// one (the epilogue) is ignored. DataLoss, saying where, when the first delimiter is
// missing (as with a wrong boundary), a header line is malformed, or the body ends before
// the closing delimiter.
absl::StatusOr<std::vector<MultipartPart>> ParseMultipart(absl::string_view body, absl::string_view boundary);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_PACS_MULTIPART_H_
