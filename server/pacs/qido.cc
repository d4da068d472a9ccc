#include "server/pacs/qido.h"

#include <cmath>

#include <nlohmann/json.hpp>

#include "absl/strings/ascii.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"

namespace voxcast {
namespace {

// The attribute `tag` ("0020000E") of a DICOM JSON dataset; keys are upper-case hex by the
// standard, but lower case is taken too.
const nlohmann::json* Attribute(const nlohmann::json& dataset, const char* tag) {
  auto it = dataset.find(tag);
  if (it == dataset.end()) it = dataset.find(absl::AsciiStrToLower(tag));
  return it == dataset.end() ? nullptr : &*it;
}

// The first value of a string attribute, or "" when absent or empty.
std::string FirstString(const nlohmann::json& dataset, const char* tag) {
  const nlohmann::json* a = Attribute(dataset, tag);
  if (a == nullptr || !a->is_object()) return "";
  auto v = a->find("Value");
  if (v == a->end() || !v->is_array() || v->empty()) return "";
  const nlohmann::json& first = (*v)[0];
  return first.is_string() ? first.get<std::string>() : "";
}

// The first value of an IS attribute (number or numeric string), or -1.
int64_t FirstInteger(const nlohmann::json& dataset, const char* tag) {
  const nlohmann::json* a = Attribute(dataset, tag);
  if (a == nullptr || !a->is_object()) return -1;
  auto v = a->find("Value");
  if (v == a->end() || !v->is_array() || v->empty()) return -1;
  const nlohmann::json& first = (*v)[0];
  if (first.is_number_integer()) return first.get<int64_t>();
  if (first.is_number_float()) {
    const double d = first.get<double>();
    return std::isfinite(d) && d >= 0 && d < 9.2e18 ? static_cast<int64_t>(d) : -1;
  }
  int64_t n = -1;
  if (first.is_string() && absl::SimpleAtoi(first.get<std::string>(), &n)) return n;
  return -1;
}

}  // namespace

absl::StatusOr<std::vector<PacsSeries>> ParseQidoSeries(absl::string_view json) {
  std::vector<PacsSeries> out;
  if (absl::StripAsciiWhitespace(json).empty()) return out;
  const nlohmann::json doc = nlohmann::json::parse(json.begin(), json.end(), nullptr, /*allow_exceptions=*/false);
  if (doc.is_discarded()) {
    return absl::DataLossError(absl::StrCat("QIDO-RS response is not JSON (", json.size(), " bytes starting '",
                                            json.substr(0, 40), "')"));
  }
  if (!doc.is_array()) return absl::DataLossError("QIDO-RS response is not a JSON array of datasets");
  for (size_t i = 0; i < doc.size(); ++i) {
    const nlohmann::json& d = doc[i];
    if (!d.is_object()) return absl::DataLossError(absl::StrCat("QIDO-RS response: entry ", i, " is not a dataset"));
    PacsSeries s;
    s.series_uid = FirstString(d, "0020000E");
    if (absl::Status ok = CheckDicomUid(s.series_uid, "SeriesInstanceUID"); !ok.ok()) {
      return absl::DataLossError(absl::StrCat("QIDO-RS response: entry ", i, ": ", ok.message()));
    }
    s.modality = FirstString(d, "00080060");
    s.description = FirstString(d, "0008103E");
    s.instances = FirstInteger(d, "00201209");
    out.push_back(std::move(s));
  }
  return out;
}

}  // namespace voxcast
