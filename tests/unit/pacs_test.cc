// server/pacs: the WADO-RS multipart parser, QIDO-RS series parsing and PACS URLs, on
// synthetic input. (The clients against a real Orthanc: tests/integration/pacs_test.cc.)
#include <string>

#include <gtest/gtest.h>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "server/pacs/dicomweb_client.h"
#include "server/pacs/multipart.h"
#include "server/pacs/pacs.h"
#include "server/pacs/pacs_types.h"
#include "server/pacs/qido.h"

namespace voxcast {
namespace {

// A body of three parts whose bytes hold CR, LF, "--", and the boundary followed by other
// text (ordinary data by RFC 2046), and an empty part.
const std::string kBoundary = "b0undary-42";
std::string ThreePartBody() {
  return absl::StrCat(
      "preamble, ignored\r\n",
      "--", kBoundary, "\r\n",
      "Content-Type: application/dicom\r\n",
      "Content-Length: 13\r\n",
      "\r\n",
      std::string("DICM\r\n\0\x01--x\n", 13),
      "\r\n--", kBoundary, "  \r\n",  // transport padding after the boundary
      "content-type: application/dicom\r\n",
      "X-Long: first\r\n",
      "  folded\r\n",
      "\r\n",
      "line\r\n--", kBoundary, "xyz is data, not a delimiter\r\n",
      "\r\n--", kBoundary, "\r\n",
      "Content-Type: application/dicom\r\n",
      "\r\n",
      "\r\n--", kBoundary, "--\r\n",
      "epilogue, ignored");
}

TEST(Multipart, SplitsPartsKeepingTheirBytesExactly) {
  const std::string body = ThreePartBody();
  auto parts = ParseMultipart(body, kBoundary);
  ASSERT_TRUE(parts.ok()) << parts.status();
  ASSERT_EQ(parts->size(), 3u);
  EXPECT_EQ((*parts)[0].body, absl::string_view(std::string("DICM\r\n\0\x01--x\n", 13)));
  EXPECT_EQ((*parts)[0].Header("CONTENT-TYPE"), "application/dicom");
  EXPECT_EQ((*parts)[0].Header("content-length"), "13");
  EXPECT_EQ((*parts)[1].body, absl::StrCat("line\r\n--", kBoundary, "xyz is data, not a delimiter\r\n"));
  EXPECT_EQ((*parts)[1].Header("x-long"), "first folded");
  EXPECT_EQ((*parts)[1].Header("missing"), "");
  EXPECT_EQ((*parts)[2].body, "");
}

TEST(Multipart, TakesBareLineFeeds) {
  const std::string body =
      absl::StrCat("--", kBoundary, "\nContent-Type: application/dicom\n\nAB\r\n\n--", kBoundary, "\n\nC\n--",
                   kBoundary, "--");
  auto parts = ParseMultipart(body, kBoundary);
  ASSERT_TRUE(parts.ok()) << parts.status();
  ASSERT_EQ(parts->size(), 2u);
  EXPECT_EQ((*parts)[0].body, "AB\r\n");  // only the delimiter's own line break is dropped
  EXPECT_EQ((*parts)[1].body, "C");
  EXPECT_TRUE((*parts)[1].headers.empty());
}

TEST(Multipart, NoPartsBetweenTheDelimitersIsAnEmptyList) {
  auto parts = ParseMultipart(absl::StrCat("--", kBoundary, "--\r\n"), kBoundary);
  ASSERT_TRUE(parts.ok()) << parts.status();
  EXPECT_TRUE(parts->empty());
}

TEST(Multipart, MissingClosingDelimiterIsDataLoss) {
  std::string body = ThreePartBody();
  body = body.substr(0, body.find(absl::StrCat("--", kBoundary, "--")));  // cut before the closing line
  auto parts = ParseMultipart(body, kBoundary);
  EXPECT_EQ(parts.status().code(), absl::StatusCode::kDataLoss);
  EXPECT_TRUE(absl::StrContains(parts.status().message(), "closing delimiter")) << parts.status();
  // Cut inside a part, and cut right after a delimiter, the same.
  for (size_t cut : {body.size() / 2, ThreePartBody().find(absl::StrCat("--", kBoundary, "--")) + 2 + kBoundary.size()}) {
    auto p = ParseMultipart(ThreePartBody().substr(0, cut), kBoundary);
    EXPECT_EQ(p.status().code(), absl::StatusCode::kDataLoss) << "cut at " << cut;
  }
}

TEST(Multipart, WrongBoundaryIsDataLoss) {
  for (const char* wrong : {"other", "b0undary", "b0undary-42-and-more"}) {
    auto parts = ParseMultipart(ThreePartBody(), wrong);
    EXPECT_EQ(parts.status().code(), absl::StatusCode::kDataLoss) << wrong;
  }
  auto parts = ParseMultipart("no multipart at all", kBoundary);
  EXPECT_EQ(parts.status().code(), absl::StatusCode::kDataLoss);
  EXPECT_TRUE(absl::StrContains(parts.status().message(), "wrong boundary")) << parts.status();
}

TEST(Multipart, MalformedHeaderIsDataLoss) {
  auto parts = ParseMultipart(absl::StrCat("--", kBoundary, "\r\nno colon here\r\n\r\nx\r\n--", kBoundary, "--"),
                              kBoundary);
  EXPECT_EQ(parts.status().code(), absl::StatusCode::kDataLoss);
  EXPECT_TRUE(absl::StrContains(parts.status().message(), "no colon here")) << parts.status();
  parts = ParseMultipart(absl::StrCat("--", kBoundary, "\r\nContent-Type: application/dicom"), kBoundary);
  EXPECT_EQ(parts.status().code(), absl::StatusCode::kDataLoss);
}

TEST(Multipart, BoundaryFromContentType) {
  auto b = MultipartBoundary("multipart/related; type=\"application/dicom\"; boundary=abc-123");
  ASSERT_TRUE(b.ok()) << b.status();
  EXPECT_EQ(*b, "abc-123");
  b = MultipartBoundary("Multipart/Related;BOUNDARY=\"quoted; with semicolon\";type=\"application/dicom\"");
  ASSERT_TRUE(b.ok()) << b.status();
  EXPECT_EQ(*b, "quoted; with semicolon");
  for (const char* bad : {"application/dicom", "multipart/related; type=\"application/dicom\"", "multipart/related; boundary=",
                          "multipart/related; boundary=\"\""}) {
    EXPECT_EQ(MultipartBoundary(bad).status().code(), absl::StatusCode::kDataLoss) << bad;
  }
  EXPECT_EQ(MultipartBoundary(absl::StrCat("multipart/related; boundary=", std::string(71, 'x'))).status().code(),
            absl::StatusCode::kDataLoss);
}

// What Orthanc's DICOMweb plugin answers (trimmed): IS values as numbers; a second server
// style with IS as strings and lower-case tags.
TEST(Qido, ParsesSeriesOfAStudy) {
  const std::string json = R"([
    {"0008103E": {"vr": "LO", "Value": ["Axial EPI"]}, "00080060": {"vr": "CS", "Value": ["MR"]},
     "0020000E": {"vr": "UI", "Value": ["1.2.840.113619.2.408.5282380.4562341.27283.1537222031.341"]},
     "00201209": {"vr": "IS", "Value": [45]}, "00080050": {"vr": "SH"}},
    {"0020000e": {"vr": "UI", "Value": ["1.2.3"]}, "00201209": {"vr": "IS", "Value": ["7"]}}
  ])";
  auto s = ParseQidoSeries(json);
  ASSERT_TRUE(s.ok()) << s.status();
  ASSERT_EQ(s->size(), 2u);
  EXPECT_EQ((*s)[0].series_uid, "1.2.840.113619.2.408.5282380.4562341.27283.1537222031.341");
  EXPECT_EQ((*s)[0].modality, "MR");
  EXPECT_EQ((*s)[0].description, "Axial EPI");
  EXPECT_EQ((*s)[0].instances, 45);
  EXPECT_EQ((*s)[1].series_uid, "1.2.3");
  EXPECT_EQ((*s)[1].modality, "");
  EXPECT_EQ((*s)[1].instances, 7);
  EXPECT_EQ(DescribeSeries(*s),
            "1.2.840.113619.2.408.5282380.4562341.27283.1537222031.341 (MR, 45 instances, 'Axial EPI'); "
            "1.2.3 (?, 7 instances)");
}

TEST(Qido, EmptyBodyAndEmptyArrayAreNoSeries) {
  for (const char* empty : {"", "  \r\n", "[]"}) {
    auto s = ParseQidoSeries(empty);
    ASSERT_TRUE(s.ok()) << s.status();
    EXPECT_TRUE(s->empty());
  }
}

TEST(Qido, MalformedResponsesAreDataLoss) {
  for (const char* bad : {"<html>error</html>", "{\"0020000E\": {}}", "[1, 2]", "[{\"00080060\": {\"Value\": [\"MR\"]}}]",
                          "[{\"0020000E\": {\"vr\": \"UI\", \"Value\": [\"1.2/../x\"]}}]", "[{\"0020000E\": "}) {
    auto s = ParseQidoSeries(bad);
    EXPECT_EQ(s.status().code(), absl::StatusCode::kDataLoss) << bad << ": " << s.status();
  }
}

TEST(PacsUrl, DicomWebUrls) {
  auto ep = ParsePacsUrl("http://127.0.0.1:8042/dicom-web/");
  ASSERT_TRUE(ep.ok()) << ep.status();
  EXPECT_EQ(ep->protocol, PacsEndpoint::Protocol::kDicomWeb);
  EXPECT_EQ(ep->base_url, "http://127.0.0.1:8042/dicom-web");
  EXPECT_EQ(ep->host, "127.0.0.1");
  EXPECT_EQ(ep->port, 8042);
  ep = ParsePacsUrl("HTTPS://user:secret@[::1]/wado");
  ASSERT_TRUE(ep.ok()) << ep.status();
  EXPECT_EQ(ep->host, "::1");
  EXPECT_EQ(ep->port, 443);
  EXPECT_EQ(ep->base_url, "HTTPS://user:secret@[::1]/wado");  // curl sends the user as basic auth
  EXPECT_EQ(ep->shown, "HTTPS://[::1]/wado");
  EXPECT_EQ(RedactUrl("http://a:b@h:1/x@y"), "http://h:1/x@y");
  EXPECT_EQ(RedactUrl("http://h/x"), "http://h/x");
}

TEST(PacsUrl, DimseUrls) {
  auto ep = ParsePacsUrl("dicom://ORTHANC@127.0.0.1:4242");
  ASSERT_TRUE(ep.ok()) << ep.status();
  EXPECT_EQ(ep->protocol, PacsEndpoint::Protocol::kDimse);
  EXPECT_EQ(ep->called_aet, "ORTHANC");
  EXPECT_EQ(ep->host, "127.0.0.1");
  EXPECT_EQ(ep->port, 4242);
  EXPECT_EQ(ep->shown, "dicom://ORTHANC@127.0.0.1:4242");
  ep = ParsePacsUrl("DICOM://PACS_1@pacs.example.org/");
  ASSERT_TRUE(ep.ok()) << ep.status();
  EXPECT_EQ(ep->port, 104);
  EXPECT_EQ(ep->host, "pacs.example.org");
  ep = ParsePacsUrl("dicom://A@[fe80::1]:11112");
  ASSERT_TRUE(ep.ok()) << ep.status();
  EXPECT_EQ(ep->host, "fe80::1");
  EXPECT_EQ(ep->port, 11112);
}

TEST(PacsUrl, BadUrlsAreInvalidArgumentWithoutThePassword) {
  for (const char* bad : {"", "127.0.0.1:8042", "ftp://host/x", "http://", "http:///dicom-web", "http://host:0/x",
                          "http://host:99999/x", "http://host:80x/x", "http://host:/x", "http://host/x?y=1",
                          "http://host/a b", "dicom://127.0.0.1:4242", "dicom://@host:4242",
                          "dicom://A_TITLE_LONGER_THAN_16@host:4242", "dicom://A\\B@host:4242", "dicom://AET@:4242",
                          "dicom://AET@host:4242/path", "dicom://AET@[::1:4242", "https://u:hunter2@host:-1/x"}) {
    auto ep = ParsePacsUrl(bad);
    EXPECT_EQ(ep.status().code(), absl::StatusCode::kInvalidArgument) << "'" << bad << "'";
    EXPECT_FALSE(absl::StrContains(ep.status().message(), "hunter2")) << ep.status();
  }
}

TEST(PacsUids, OnlyDigitsAndDots) {
  EXPECT_TRUE(CheckDicomUid("1.2.840.10008.1.2.1", "uid").ok());
  for (const char* bad : {"", "1.2.x", "1..2/../3", ".1", "1.", "1.2 3"}) {
    EXPECT_EQ(CheckDicomUid(bad, "uid").code(), absl::StatusCode::kInvalidArgument) << bad;
  }
  EXPECT_EQ(CheckDicomUid(std::string(65, '1'), "uid").code(), absl::StatusCode::kInvalidArgument);
}

// Before any network: a bad URL or UID is refused, and an unreachable PACS is Unavailable
// with its URL (port 1 on loopback: nothing listens there).
TEST(IngestFromPacs, RefusesBadRequestsAndReportsUnreachablePacs) {
  const std::string dir = ::testing::TempDir();
  EXPECT_EQ(IngestFromPacs({"gopher://x", "1.2.3", ""}, dir).status().code(), absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(IngestFromPacs({"http://127.0.0.1:1/dicom-web", "1.2.3/../4", ""}, dir).status().code(),
            absl::StatusCode::kInvalidArgument);
  EXPECT_EQ(IngestFromPacs({"http://127.0.0.1:1/dicom-web", "1.2.3", "x"}, dir).status().code(),
            absl::StatusCode::kInvalidArgument);
  auto web = IngestFromPacs({"http://127.0.0.1:1/dicom-web", "1.2.3", ""}, dir);
  EXPECT_EQ(web.status().code(), absl::StatusCode::kUnavailable) << web.status();
  EXPECT_TRUE(absl::StrContains(web.status().message(), "http://127.0.0.1:1/dicom-web/studies/1.2.3/series"))
      << web.status();
  auto dimse = IngestFromPacs({"dicom://PACS@127.0.0.1:1", "1.2.3", ""}, dir);
  EXPECT_EQ(dimse.status().code(), absl::StatusCode::kUnavailable) << dimse.status();
  EXPECT_TRUE(absl::StrContains(dimse.status().message(), "PACS@127.0.0.1:1")) << dimse.status();
}

}  // namespace
}  // namespace voxcast
