#include "server/pacs/multipart.h"

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"

namespace voxcast {
namespace {

bool IsLinearSpace(char c) { return c == ' ' || c == '\t'; }

// Splits "a; b=c; d=\"e;f\"" at the semicolons outside quotes.
std::vector<absl::string_view> SplitParameters(absl::string_view v) {
  std::vector<absl::string_view> out;
  bool quoted = false;
  size_t start = 0;
  for (size_t i = 0; i < v.size(); ++i) {
    if (v[i] == '"' && (i == 0 || v[i - 1] != '\\')) quoted = !quoted;
    if (v[i] == ';' && !quoted) {
      out.push_back(v.substr(start, i - start));
      start = i + 1;
    }
  }
  out.push_back(v.substr(start));
  return out;
}

// If a delimiter starts at `pos` (the "--" right after a line break or at the very start),
// the index just past "--boundary"; else npos. A boundary followed by anything but "--",
// linear space or a line break is ordinary data (RFC 2046: a delimiter line has nothing
// else on it).
size_t DelimiterEnd(absl::string_view body, size_t pos, absl::string_view dashed) {
  if (body.substr(pos, dashed.size()) != dashed) return absl::string_view::npos;
  const size_t end = pos + dashed.size();
  if (end == body.size()) return end;  // cut off right after the boundary: the caller says so
  const char c = body[end];
  if (c == '\r' || c == '\n' || IsLinearSpace(c)) return end;
  if (c == '-' && (end + 1 == body.size() || body[end + 1] == '-')) return end;  // "--": the closing one
  return absl::string_view::npos;
}

}  // namespace

std::string MultipartPart::Header(absl::string_view name) const {
  for (const auto& [k, v] : headers) {
    if (absl::EqualsIgnoreCase(k, name)) return v;
  }
  return "";
}

absl::StatusOr<std::string> MultipartBoundary(absl::string_view content_type) {
  const std::vector<absl::string_view> params = SplitParameters(content_type);
  const std::string type = absl::AsciiStrToLower(absl::StripAsciiWhitespace(params[0]));
  if (!absl::StartsWith(type, "multipart/")) {
    return absl::DataLossError(absl::StrCat("Content-Type '", content_type, "' is not multipart"));
  }
  for (size_t i = 1; i < params.size(); ++i) {
    absl::string_view p = absl::StripAsciiWhitespace(params[i]);
    const size_t eq = p.find('=');
    if (eq == absl::string_view::npos) continue;
    if (!absl::EqualsIgnoreCase(absl::StripAsciiWhitespace(p.substr(0, eq)), "boundary")) continue;
    absl::string_view value = absl::StripAsciiWhitespace(p.substr(eq + 1));
    std::string boundary;
    if (value.size() >= 2 && value.front() == '"' && value.back() == '"') {
      value = value.substr(1, value.size() - 2);
      for (size_t k = 0; k < value.size(); ++k) {
        if (value[k] == '\\' && k + 1 < value.size()) ++k;
        boundary += value[k];
      }
    } else {
      boundary = std::string(value);
    }
    // RFC 2046 §5.1.1: 1 to 70 characters.
    if (boundary.empty() || boundary.size() > 70) {
      return absl::DataLossError(
          absl::StrCat("Content-Type '", content_type, "': the boundary must have 1 to 70 characters"));
    }
    return boundary;
  }
  return absl::DataLossError(absl::StrCat("Content-Type '", content_type, "' has no boundary parameter"));
}

absl::StatusOr<std::vector<MultipartPart>> ParseMultipart(absl::string_view body, absl::string_view boundary) {
  if (boundary.empty()) return absl::InvalidArgumentError("multipart: empty boundary");
  const std::string dashed = absl::StrCat("--", boundary);

  // The first delimiter: at the very start, or at the start of a line of the preamble.
  size_t pos = absl::string_view::npos;
  if (DelimiterEnd(body, 0, dashed) != absl::string_view::npos) {
    pos = 0;
  } else {
    for (size_t lf = body.find('\n'); lf != absl::string_view::npos; lf = body.find('\n', lf + 1)) {
      if (DelimiterEnd(body, lf + 1, dashed) != absl::string_view::npos) {
        pos = lf + 1;
        break;
      }
    }
  }
  if (pos == absl::string_view::npos) {
    return absl::DataLossError(absl::StrCat("multipart body of ", body.size(), " bytes holds no delimiter '", dashed,
                                            "' (wrong boundary, or not a multipart body)"));
  }

  std::vector<MultipartPart> parts;
  while (true) {
    size_t p = DelimiterEnd(body, pos, dashed);
    if (body.substr(p, 2) == "--") return parts;  // the closing delimiter; the epilogue is ignored
    while (p < body.size() && IsLinearSpace(body[p])) ++p;
    if (p < body.size() && body[p] == '\r') ++p;
    if (p >= body.size()) {
      return absl::DataLossError(absl::StrCat("multipart body ends after the delimiter of part ", parts.size() + 1,
                                              " without the closing delimiter '", dashed, "--'"));
    }
    if (body[p] != '\n') {
      return absl::DataLossError(absl::StrCat("multipart: the delimiter of part ", parts.size() + 1, " (byte ", pos,
                                              ") is followed by text on its line"));
    }
    ++p;

    // Header lines up to an empty line.
    MultipartPart part;
    while (true) {
      const size_t lf = body.find('\n', p);
      if (lf == absl::string_view::npos) {
        return absl::DataLossError(absl::StrCat("multipart: the headers of part ", parts.size() + 1,
                                                " run to the end of the body"));
      }
      absl::string_view line = body.substr(p, lf - p);
      if (!line.empty() && line.back() == '\r') line.remove_suffix(1);
      p = lf + 1;
      if (line.empty()) break;
      if (IsLinearSpace(line.front()) && !part.headers.empty()) {  // folded continuation
        absl::StrAppend(&part.headers.back().second, " ", absl::StripAsciiWhitespace(line));
        continue;
      }
      const size_t colon = line.find(':');
      if (colon == absl::string_view::npos || colon == 0) {
        return absl::DataLossError(absl::StrCat("multipart: part ", parts.size() + 1, " has a malformed header line '",
                                                line.substr(0, 80), "'"));
      }
      part.headers.emplace_back(absl::AsciiStrToLower(absl::StripAsciiWhitespace(line.substr(0, colon))),
                                std::string(absl::StripAsciiWhitespace(line.substr(colon + 1))));
    }

    // The part runs to the line break before the next delimiter. The search starts at the
    // line break that ended the headers, so an empty part right after them is found too.
    const std::string lf_dashed = absl::StrCat("\n", dashed);
    size_t next = absl::string_view::npos;
    for (size_t lf = body.find(lf_dashed, p - 1); lf != absl::string_view::npos; lf = body.find(lf_dashed, lf + 1)) {
      if (DelimiterEnd(body, lf + 1, dashed) != absl::string_view::npos) {
        next = lf + 1;
        break;
      }
    }
    if (next == absl::string_view::npos) {
      return absl::DataLossError(absl::StrCat("multipart: part ", parts.size() + 1,
                                              " has no delimiter after it: the body ends without the closing "
                                              "delimiter '",
                                              dashed, "--'"));
    }
    size_t end = next - 1;  // the LF
    if (end < p) end = p;   // empty part: the headers' blank line was the delimiter's line break
    if (end > p && body[end - 1] == '\r') --end;
    part.body = body.substr(p, end - p);
    parts.push_back(std::move(part));
    pos = next;
  }
}

}  // namespace voxcast
