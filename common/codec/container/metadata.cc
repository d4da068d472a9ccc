#include "common/codec/container/metadata.h"

#include <string>
#include <vector>

#include "absl/strings/str_cat.h"
#include "nlohmann/json.hpp"

namespace voxcast::container {

std::string MetadataJson(const Study& s) {
  nlohmann::json j;
  j["bits_stored"] = s.bits_stored;
  j["rescale_slope"] = s.rescale_slope;
  j["rescale_intercept"] = s.rescale_intercept;
  j["spacing"] = s.spacing;
  j["origin"] = s.origin;
  j["direction"] = s.direction;
  j["acquisition"] = {{"slices", s.acquisition.slices},
                      {"min_gap_mm", s.acquisition.min_gap_mm},
                      {"max_gap_mm", s.acquisition.max_gap_mm},
                      {"gantry_tilt_deg", s.acquisition.gantry_tilt_deg},
                      {"regular", s.acquisition.regular},
                      {"resampled", s.acquisition.resampled}};
  j["modality"] = s.modality;
  j["patient_id"] = s.patient_id;
  j["study_uid"] = s.study_uid;
  j["series_uid"] = s.series_uid;
  j["series_description"] = s.series_description;
  j["source_format"] = s.source_format;
  j["frame_times_s"] = s.frame_times_s;
  return j.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
}

absl::Status ApplyMetadataJson(absl::string_view text, Study& s, absl::string_view what) {
  const nlohmann::json j = nlohmann::json::parse(text.begin(), text.end(), nullptr, /*allow_exceptions=*/false);
  if (!j.is_object()) return absl::DataLossError(absl::StrCat(what, ": metadata: not a JSON object"));
  try {
    s.bits_stored = j.at("bits_stored").get<int>();
    s.rescale_slope = j.at("rescale_slope").get<double>();
    s.rescale_intercept = j.at("rescale_intercept").get<double>();
    s.spacing = j.at("spacing").get<std::array<double, 3>>();
    s.origin = j.at("origin").get<std::array<double, 3>>();
    s.direction = j.at("direction").get<std::array<double, 9>>();
    const auto& a = j.at("acquisition");
    s.acquisition.slices = a.at("slices").get<int64_t>();
    s.acquisition.min_gap_mm = a.at("min_gap_mm").get<double>();
    s.acquisition.max_gap_mm = a.at("max_gap_mm").get<double>();
    s.acquisition.gantry_tilt_deg = a.at("gantry_tilt_deg").get<double>();
    s.acquisition.regular = a.at("regular").get<bool>();
    s.acquisition.resampled = a.at("resampled").get<bool>();
    s.modality = j.at("modality").get<std::string>();
    s.patient_id = j.at("patient_id").get<std::string>();
    s.study_uid = j.at("study_uid").get<std::string>();
    s.series_uid = j.at("series_uid").get<std::string>();
    s.series_description = j.at("series_description").get<std::string>();
    s.source_format = j.at("source_format").get<std::string>();
    s.frame_times_s = j.at("frame_times_s").get<std::vector<double>>();
  } catch (const nlohmann::json::exception& e) {
    return absl::DataLossError(absl::StrCat(what, ": metadata: ", e.what()));
  }
  if (absl::Status v = ValidateGeometry(s, absl::StrCat(what, ": metadata")); !v.ok()) {
    return absl::DataLossError(v.message());
  }
  return absl::OkStatus();
}

void CopyStudyMetadata(const Study& meta, const std::array<int64_t, 3>& lo, int64_t t0, int64_t frames, Study& out) {
  out.bits_stored = meta.bits_stored;
  out.rescale_slope = meta.rescale_slope;
  out.rescale_intercept = meta.rescale_intercept;
  out.spacing = meta.spacing;
  out.direction = meta.direction;
  out.origin = meta.origin;
  for (int r = 0; r < 3; ++r)
    for (int a = 0; a < 3; ++a) out.origin[r] += meta.direction[3 * a + r] * meta.spacing[a] * static_cast<double>(lo[a]);
  out.acquisition = meta.acquisition;
  out.modality = meta.modality;
  out.patient_id = meta.patient_id;
  out.study_uid = meta.study_uid;
  out.series_uid = meta.series_uid;
  out.series_description = meta.series_description;
  out.source_format = meta.source_format;
  out.frame_times_s.clear();
  for (int64_t t = t0; t < t0 + frames && t < static_cast<int64_t>(meta.frame_times_s.size()); ++t) {
    out.frame_times_s.push_back(meta.frame_times_s[t]);
  }
}

}  // namespace voxcast::container
