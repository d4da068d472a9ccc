#include "server/pacs/dicomweb_client.h"

#include <curl/curl.h>
#include <fcntl.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <memory>
#include <mutex>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "server/pacs/multipart.h"
#include "server/pacs/qido.h"

namespace voxcast {
namespace {

void InitCurlOnce() {
  static std::once_flag once;
  std::call_once(once, [] { curl_global_init(CURL_GLOBAL_DEFAULT); });
}

struct HttpResponse {
  long status = 0;
  std::string content_type;
  std::string body;
};

struct Transfer {
  std::string* body;
  uint64_t limit;
  bool over_limit = false;
  const std::function<bool()>* cancelled;
};

size_t OnData(char* data, size_t size, size_t n, void* user) {
  auto* t = static_cast<Transfer*>(user);
  const size_t bytes = size * n;
  if (t->body->size() + bytes > t->limit) {
    t->over_limit = true;
    return 0;  // CURLE_WRITE_ERROR
  }
  t->body->append(data, bytes);
  return bytes;
}

int OnProgress(void* user, curl_off_t, curl_off_t, curl_off_t, curl_off_t) {
  auto* t = static_cast<Transfer*>(user);
  return (*t->cancelled && (*t->cancelled)()) ? 1 : 0;
}

// The status a failed transfer becomes: what the caller can do about it.
absl::StatusCode CodeOf(CURLcode c) {
  switch (c) {
    case CURLE_OPERATION_TIMEDOUT: return absl::StatusCode::kDeadlineExceeded;
    case CURLE_ABORTED_BY_CALLBACK: return absl::StatusCode::kCancelled;
    case CURLE_URL_MALFORMAT:
    case CURLE_UNSUPPORTED_PROTOCOL: return absl::StatusCode::kInvalidArgument;
    case CURLE_OUT_OF_MEMORY: return absl::StatusCode::kResourceExhausted;
    default: return absl::StatusCode::kUnavailable;  // resolve, connect, TLS, send, receive
  }
}

absl::StatusCode CodeOfHttp(long status) {
  if (status == 404 || status == 410) return absl::StatusCode::kNotFound;
  if (status == 401) return absl::StatusCode::kUnauthenticated;
  if (status == 403) return absl::StatusCode::kPermissionDenied;
  if (status == 400) return absl::StatusCode::kInvalidArgument;
  if (status == 406 || status == 415) return absl::StatusCode::kFailedPrecondition;
  if (status == 429) return absl::StatusCode::kResourceExhausted;
  if (status >= 500) return absl::StatusCode::kUnavailable;
  return absl::StatusCode::kUnknown;
}

// The start of an error body, printable, for the message.
std::string Snippet(const std::string& body) {
  std::string s = body.substr(0, 160);
  for (char& c : s) {
    if (static_cast<unsigned char>(c) < 0x20 || static_cast<unsigned char>(c) >= 0x7f) c = ' ';
  }
  s = std::string(absl::StripAsciiWhitespace(s));
  if (body.size() > 160) s += "...";
  return s;
}

absl::StatusOr<HttpResponse> HttpGet(const std::string& url, const std::string& accept, const DicomWebOptions& o) {
  InitCurlOnce();
  const std::string shown = RedactUrl(url);
  std::unique_ptr<CURL, void (*)(CURL*)> curl(curl_easy_init(), curl_easy_cleanup);
  if (!curl) return absl::InternalError(absl::StrCat("GET ", shown, ": curl_easy_init failed"));
  HttpResponse r;
  Transfer t{&r.body, o.max_response_bytes, false, &o.cancelled};
  char error[CURL_ERROR_SIZE] = {0};
  curl_slist* headers = curl_slist_append(nullptr, absl::StrCat("Accept: ", accept).c_str());
  std::unique_ptr<curl_slist, void (*)(curl_slist*)> header_list(headers, curl_slist_free_all);
  CURL* h = curl.get();
  curl_easy_setopt(h, CURLOPT_URL, url.c_str());
  curl_easy_setopt(h, CURLOPT_HTTPHEADER, headers);
  curl_easy_setopt(h, CURLOPT_PROTOCOLS_STR, "http,https");
  curl_easy_setopt(h, CURLOPT_REDIR_PROTOCOLS_STR, "http,https");
  curl_easy_setopt(h, CURLOPT_FOLLOWLOCATION, 1L);
  curl_easy_setopt(h, CURLOPT_MAXREDIRS, 5L);
  curl_easy_setopt(h, CURLOPT_NOSIGNAL, 1L);  // the server is multi-threaded
  curl_easy_setopt(h, CURLOPT_ERRORBUFFER, error);
  curl_easy_setopt(h, CURLOPT_CONNECTTIMEOUT_MS, static_cast<long>(o.connect_timeout.count()));
  curl_easy_setopt(h, CURLOPT_TIMEOUT_MS, static_cast<long>(o.total_timeout.count()));
  curl_easy_setopt(h, CURLOPT_LOW_SPEED_LIMIT, 1L);
  curl_easy_setopt(h, CURLOPT_LOW_SPEED_TIME, std::max(1L, static_cast<long>(o.stall_timeout.count() / 1000)));
  curl_easy_setopt(h, CURLOPT_HTTPAUTH, CURLAUTH_BASIC);
  curl_easy_setopt(h, CURLOPT_WRITEFUNCTION, OnData);
  curl_easy_setopt(h, CURLOPT_WRITEDATA, &t);
  curl_easy_setopt(h, CURLOPT_NOPROGRESS, 0L);
  curl_easy_setopt(h, CURLOPT_XFERINFOFUNCTION, OnProgress);
  curl_easy_setopt(h, CURLOPT_XFERINFODATA, &t);
  const CURLcode c = curl_easy_perform(h);
  if (c != CURLE_OK) {
    if (t.over_limit) {
      return absl::ResourceExhaustedError(
          absl::StrCat("GET ", shown, ": the response exceeds ", o.max_response_bytes >> 20, " MiB"));
    }
    return absl::Status(CodeOf(c), absl::StrCat("GET ", shown, ": ", error[0] ? error : curl_easy_strerror(c)));
  }
  curl_easy_getinfo(h, CURLINFO_RESPONSE_CODE, &r.status);
  char* type = nullptr;
  if (curl_easy_getinfo(h, CURLINFO_CONTENT_TYPE, &type) == CURLE_OK && type != nullptr) r.content_type = type;
  if (r.status < 200 || r.status > 299) {
    const std::string snippet = Snippet(r.body);
    return absl::Status(CodeOfHttp(r.status), absl::StrCat("GET ", shown, ": HTTP ", r.status,
                                                           snippet.empty() ? "" : ": ", snippet));
  }
  return r;
}

std::string TrimSlashes(std::string s) {
  while (!s.empty() && s.back() == '/') s.pop_back();
  return s;
}

absl::Status WriteFile(const std::string& path, absl::string_view bytes) {
  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0600);
  if (fd < 0) return absl::InternalError(absl::StrCat(path, ": cannot create: ", std::strerror(errno)));
  size_t done = 0;
  while (done < bytes.size()) {
    const ssize_t n = ::write(fd, bytes.data() + done, bytes.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) {
      const int err = errno;
      ::close(fd);
      return absl::Status(err == ENOSPC ? absl::StatusCode::kResourceExhausted : absl::StatusCode::kInternal,
                          absl::StrCat(path, ": cannot write: ", std::strerror(err)));
    }
    done += static_cast<size_t>(n);
  }
  if (::close(fd) != 0) return absl::InternalError(absl::StrCat(path, ": cannot close: ", std::strerror(errno)));
  return absl::OkStatus();
}

}  // namespace

std::string RedactUrl(const std::string& url) {
  const size_t scheme = url.find("://");
  if (scheme == std::string::npos) return url;
  const size_t host = scheme + 3;
  const size_t end = url.find_first_of("/?#", host);
  const size_t at = url.rfind('@', end == std::string::npos ? std::string::npos : end);
  if (at == std::string::npos || at < host) return url;
  return url.substr(0, host) + url.substr(at + 1);
}

DicomWebClient::DicomWebClient(std::string base_url, DicomWebOptions options)
    : base_url_(TrimSlashes(std::move(base_url))), options_(std::move(options)) {}

absl::StatusOr<std::vector<PacsSeries>> DicomWebClient::ListSeries(const std::string& study_uid) const {
  VOXCAST_RETURN_IF_ERROR(CheckDicomUid(study_uid, "StudyInstanceUID"));
  const std::string url = absl::StrCat(base_url_, "/studies/", study_uid, "/series");
  VOXCAST_ASSIGN_OR_RETURN(HttpResponse r, HttpGet(url, "application/dicom+json, application/json", options_));
  absl::StatusOr<std::vector<PacsSeries>> series = ParseQidoSeries(r.body);
  if (!series.ok()) {
    return absl::Status(series.status().code(), absl::StrCat("GET ", RedactUrl(url), ": ", series.status().message()));
  }
  return series;
}

absl::StatusOr<int> DicomWebClient::RetrieveSeries(const std::string& study_uid, const std::string& series_uid,
                                                   const std::string& dir) const {
  VOXCAST_RETURN_IF_ERROR(CheckDicomUid(study_uid, "StudyInstanceUID"));
  VOXCAST_RETURN_IF_ERROR(CheckDicomUid(series_uid, "SeriesInstanceUID"));
  const std::string url = absl::StrCat(base_url_, "/studies/", study_uid, "/series/", series_uid);
  const std::string shown = RedactUrl(url);
  VOXCAST_ASSIGN_OR_RETURN(HttpResponse r, HttpGet(url, "multipart/related; type=\"application/dicom\"", options_));
  absl::StatusOr<std::string> boundary = MultipartBoundary(r.content_type);
  if (!boundary.ok()) return absl::DataLossError(absl::StrCat("GET ", shown, ": ", boundary.status().message()));
  absl::StatusOr<std::vector<MultipartPart>> parts = ParseMultipart(r.body, *boundary);
  if (!parts.ok()) return absl::DataLossError(absl::StrCat("GET ", shown, ": ", parts.status().message()));
  int written = 0;
  for (size_t i = 0; i < parts->size(); ++i) {
    const MultipartPart& part = (*parts)[i];
    // Parts of another type (say, an error document) are not instances.
    const std::string type = absl::AsciiStrToLower(part.Header("content-type"));
    if (!type.empty() && !absl::StartsWith(type, "application/dicom")) continue;
    if (absl::StartsWith(type, "application/dicom+")) continue;  // +json, +xml: metadata
    char name[32];
    std::snprintf(name, sizeof(name), "/instance-%05d.dcm", written + 1);
    VOXCAST_RETURN_IF_ERROR(WriteFile(dir + name, part.body));
    ++written;
  }
  if (written == 0) {
    return absl::DataLossError(absl::StrCat("GET ", shown, ": the response (", parts->size(),
                                            " parts) holds no application/dicom part"));
  }
  return written;
}

}  // namespace voxcast
