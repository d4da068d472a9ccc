#include "server/pacs/pacs_types.h"

#include "absl/strings/str_cat.h"

namespace voxcast {

std::string DescribeSeries(const std::vector<PacsSeries>& series) {
  std::string out;
  for (const PacsSeries& s : series) {
    if (!out.empty()) out += "; ";
    absl::StrAppend(&out, s.series_uid, " (", s.modality.empty() ? "?" : s.modality);
    if (s.instances >= 0) absl::StrAppend(&out, ", ", s.instances, s.instances == 1 ? " instance" : " instances");
    if (!s.description.empty()) absl::StrAppend(&out, ", '", s.description, "'");
    out += ")";
  }
  return out;
}

absl::Status CheckDicomUid(absl::string_view uid, absl::string_view what) {
  bool ok = !uid.empty() && uid.size() <= 64 && uid.front() != '.' && uid.back() != '.';
  for (char c : uid) ok = ok && ((c >= '0' && c <= '9') || c == '.');
  if (ok) return absl::OkStatus();
  const absl::string_view shown = uid.substr(0, 80);
  return absl::InvalidArgumentError(
      absl::StrCat(what, " '", shown, uid.size() > shown.size() ? "..." : "", "' is not a DICOM UID (digits and dots, at most 64)"));
}

}  // namespace voxcast
