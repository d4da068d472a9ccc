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

void PutVoxelGrid(LeWriter& w, const Dims& d, VoxelType type, uint8_t bits_stored) {
  w.Put<uint64_t>(d.x);
  w.Put<uint64_t>(d.y);
  w.Put<uint64_t>(d.z);
  w.Put<uint64_t>(d.t);
  w.Put<uint8_t>(static_cast<uint8_t>(type));
  w.Put<uint8_t>(bits_stored);
}

absl::Status GetVoxelGrid(LeReader& r, absl::string_view what, Dims& dims, VoxelType& type, uint8_t& bits_stored) {
  uint64_t d[4];
  uint8_t t;
  if (!(r.Get(d[0]) && r.Get(d[1]) && r.Get(d[2]) && r.Get(d[3]) && r.Get(t) && r.Get(bits_stored))) return r.Truncated();
  constexpr uint64_t kMaxAxis = 1 << 20;
  if (d[0] == 0 || d[1] == 0 || d[2] == 0 || d[3] == 0 || d[0] > kMaxAxis || d[1] > kMaxAxis || d[2] > kMaxAxis ||
      d[3] > 65536 || d[0] * d[1] * d[2] > (uint64_t{1} << 36)) {
    return absl::DataLossError(absl::StrCat(what, ": implausible dimensions ", d[0], "x", d[1], "x", d[2], "x", d[3]));
  }
  dims = {static_cast<int64_t>(d[0]), static_cast<int64_t>(d[1]), static_cast<int64_t>(d[2]), static_cast<int64_t>(d[3])};
  if (t > static_cast<uint8_t>(VoxelType::kU16)) {
    return absl::DataLossError(absl::StrCat(what, ": voxel type ", t, " is not an integer type"));
  }
  type = static_cast<VoxelType>(t);
  if (bits_stored == 0 || bits_stored > 8 * VoxelSize(type)) {
    return absl::DataLossError(absl::StrCat(what, ": bits_stored ", bits_stored, " does not fit the voxel type"));
  }
  return absl::OkStatus();
}

nlohmann::json SummaryJsonHead(const std::string& path, const char* format, uint16_t version_major,
                               uint16_t version_minor, const Study& m, const Dims& d, VoxelType type, int bits_stored) {
  nlohmann::json j;
  j["path"] = path;
  j["format"] = format;
  j["codec_version"] = absl::StrCat(version_major, ".", version_minor);
  j["dims"] = {d.x, d.y, d.z, d.t};
  j["spacing"] = {m.spacing[0], m.spacing[1], m.spacing[2]};
  j["dtype"] = std::string(VoxelTypeName(type));
  j["bits_stored"] = bits_stored;
  j["modality"] = m.modality;
  j["frame_times_s"] = m.frame_times_s;
  return j;
}

}  // namespace voxcast::container
