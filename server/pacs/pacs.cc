#include "server/pacs/pacs.h"

#include <vector>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_replace.h"
#include "common/base/status_macros.h"
#include "common/volume/volume_io.h"
#include "server/pacs/dicomweb_client.h"
#include "server/pacs/dimse_client.h"
#include "server/pacs/pacs_types.h"

namespace voxcast {
namespace {

constexpr char kSchemes[] = "use http://HOST[:PORT]/PATH, https://... or dicom://AET@HOST:PORT";

absl::Status BadUrl(const std::string& shown, absl::string_view why) {
  return absl::InvalidArgumentError(absl::StrCat("PACS URL '", shown, "': ", why));
}

// "host", "host:port", "[v6]" or "[v6]:port" into host and port (`port` kept when absent).
absl::Status SplitHostPort(absl::string_view hp, const std::string& shown, std::string* host, int* port) {
  absl::string_view port_text;
  if (absl::StartsWith(hp, "[")) {
    const size_t close = hp.find(']');
    if (close == absl::string_view::npos) return BadUrl(shown, "an IPv6 address without its closing ']'");
    *host = std::string(hp.substr(1, close - 1));
    absl::string_view rest = hp.substr(close + 1);
    if (!rest.empty()) {
      if (rest.front() != ':') return BadUrl(shown, "text after the IPv6 address");
      port_text = rest.substr(1);
      if (port_text.empty()) return BadUrl(shown, "an empty port");
    }
  } else {
    const size_t colon = hp.rfind(':');
    *host = std::string(hp.substr(0, colon));
    if (colon != absl::string_view::npos) {
      port_text = hp.substr(colon + 1);
      if (port_text.empty()) return BadUrl(shown, "an empty port");
    }
  }
  if (host->empty()) return BadUrl(shown, "no host");
  if (!port_text.empty()) {
    int p = 0;
    bool digits = true;
    for (char c : port_text) digits = digits && absl::ascii_isdigit(static_cast<unsigned char>(c));
    if (!digits || !absl::SimpleAtoi(port_text, &p) || p < 1 || p > 65535) {
      return BadUrl(shown, absl::StrCat("port '", port_text, "' is not a number from 1 to 65535"));
    }
    *port = p;
  }
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<PacsEndpoint> ParsePacsUrl(absl::string_view url_view) {
  const std::string url(url_view);
  PacsEndpoint ep;
  ep.shown = RedactUrl(url);
  if (url.empty()) return absl::InvalidArgumentError(absl::StrCat("PACS URL is empty: ", kSchemes));
  for (char c : url) {
    if (static_cast<unsigned char>(c) <= 0x20 || c == 0x7f) return BadUrl(ep.shown, "holds a space or control character");
  }
  const size_t sep = url.find("://");
  if (sep == std::string::npos) return BadUrl(ep.shown, kSchemes);
  const std::string scheme = absl::AsciiStrToLower(url.substr(0, sep));
  const std::string rest = url.substr(sep + 3);
  const size_t path = rest.find_first_of("/?#");
  const absl::string_view authority = absl::string_view(rest).substr(0, path);
  const absl::string_view tail = path == std::string::npos ? absl::string_view() : absl::string_view(rest).substr(path);

  if (scheme == "http" || scheme == "https") {
    ep.protocol = PacsEndpoint::Protocol::kDicomWeb;
    if (absl::StrContains(tail, "?") || absl::StrContains(tail, "#")) {
      return BadUrl(ep.shown, "a DICOMweb base URL takes no query or fragment");
    }
    const size_t at = authority.rfind('@');
    const absl::string_view hp = at == absl::string_view::npos ? authority : authority.substr(at + 1);
    std::string host;
    int port = scheme == "https" ? 443 : 80;
    VOXCAST_RETURN_IF_ERROR(SplitHostPort(hp, ep.shown, &host, &port));
    ep.host = host;
    ep.port = port;
    ep.base_url = url;
    while (absl::EndsWith(ep.base_url, "/")) ep.base_url.pop_back();
    return ep;
  }
  if (scheme == "dicom") {
    ep.protocol = PacsEndpoint::Protocol::kDimse;
    ep.shown = url;  // "AET@" is no secret here
    if (!tail.empty() && tail != "/") return BadUrl(ep.shown, "a dicom:// URL is AET@HOST:PORT, without a path");
    const size_t at = authority.find('@');
    if (at == absl::string_view::npos || at == 0) return BadUrl(ep.shown, "no AE title (dicom://AET@HOST:PORT)");
    ep.called_aet = std::string(authority.substr(0, at));
    // PS3.5 AE VR: at most 16 characters, no backslash; we take printable ASCII only.
    if (ep.called_aet.size() > 16) return BadUrl(ep.shown, "the AE title has more than 16 characters");
    if (absl::StrContains(ep.called_aet, "\\")) return BadUrl(ep.shown, "the AE title holds a backslash");
    for (char c : ep.called_aet) {
      if (static_cast<unsigned char>(c) >= 0x7f) return BadUrl(ep.shown, "the AE title is not ASCII");
    }
    VOXCAST_RETURN_IF_ERROR(SplitHostPort(authority.substr(at + 1), ep.shown, &ep.host, &ep.port));
    return ep;
  }
  return BadUrl(ep.shown, absl::StrCat("unknown scheme '", scheme, "': ", kSchemes));
}

absl::StatusOr<Study> IngestFromPacs(const PacsRequest& request, const std::string& dir, const PacsOptions& options) {
  VOXCAST_ASSIGN_OR_RETURN(const PacsEndpoint ep, ParsePacsUrl(request.url));
  VOXCAST_RETURN_IF_ERROR(CheckDicomUid(request.study_uid, "study UID"));
  if (!request.series_uid.empty()) VOXCAST_RETURN_IF_ERROR(CheckDicomUid(request.series_uid, "series UID"));

  DicomWebOptions web_options;
  web_options.cancelled = options.cancelled;
  const DicomWebClient web(ep.base_url, web_options);
  const DimseClient dimse(ep.host, ep.port, ep.called_aet);
  const bool is_web = ep.protocol == PacsEndpoint::Protocol::kDicomWeb;

  VOXCAST_ASSIGN_OR_RETURN(const std::vector<PacsSeries> series,
                           is_web ? web.ListSeries(request.study_uid) : dimse.FindSeries(request.study_uid));
  if (series.empty()) {
    return absl::NotFoundError(absl::StrCat("PACS ", ep.shown, ": study ", request.study_uid, " not found (no series)"));
  }
  std::string chosen = request.series_uid;
  if (chosen.empty()) {
    if (series.size() > 1) {
      return absl::InvalidArgumentError(absl::StrCat("PACS ", ep.shown, ": study ", request.study_uid, " holds ",
                                                     series.size(), " series; choose one: ", DescribeSeries(series)));
    }
    chosen = series[0].series_uid;
  } else {
    bool known = false;
    for (const PacsSeries& s : series) known = known || s.series_uid == chosen;
    if (!known) {
      return absl::NotFoundError(absl::StrCat("PACS ", ep.shown, ": study ", request.study_uid, " has no series ",
                                              chosen, "; it holds ", DescribeSeries(series)));
    }
  }

  VOXCAST_ASSIGN_OR_RETURN(const int files, is_web ? web.RetrieveSeries(request.study_uid, chosen, dir)
                                                   : dimse.GetSeries(request.study_uid, chosen, dir));
  if (files == 0) {
    return absl::NotFoundError(absl::StrCat("PACS ", ep.shown, ": series ", chosen, " sent no instances"));
  }
  LoadOptions load;
  load.dicom.series_uid = chosen;
  load.policy = options.policy;
  absl::StatusOr<Study> study = LoadStudy(dir, load);
  if (!study.ok()) {
    // Name the series, not the scratch folder.
    const std::string shown = absl::StrCat("PACS series ", chosen);
    const std::string msg = absl::StrReplaceAll(study.status().message(), {{dir + "/", shown + ": "}, {dir, shown}});
    return absl::Status(study.status().code(), absl::StrContains(msg, shown) ? msg : absl::StrCat(shown, ": ", msg));
  }
  return study;
}

}  // namespace voxcast
