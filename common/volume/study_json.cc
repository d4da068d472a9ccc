#include "common/volume/study_json.h"

#include <nlohmann/json.hpp>

namespace voxcast {

std::string StudySummaryJson(const Study& study, const std::string& path) {
  const Dims& d = study.dims();
  const auto [lo, hi] = study.StoredRange();
  nlohmann::json j;
  j["path"] = path;
  j["format"] = study.source_format;
  j["dims"] = {d.x, d.y, d.z, d.t};
  j["spacing"] = {study.spacing[0], study.spacing[1], study.spacing[2]};
  j["dtype"] = std::string(VoxelTypeName(study.type()));
  j["bits_stored"] = study.bits_stored;
  j["min"] = lo;
  j["max"] = hi;
  j["rescale_slope"] = study.rescale_slope;
  j["rescale_intercept"] = study.rescale_intercept;
  j["rescaled_min"] = lo * study.rescale_slope + study.rescale_intercept;
  j["rescaled_max"] = hi * study.rescale_slope + study.rescale_intercept;
  j["modality"] = study.modality;
  j["origin"] = {study.origin[0], study.origin[1], study.origin[2]};
  // + 0.0 turns -0.0 (from negated zero components) into 0.0 for readers of the JSON.
  std::array<double, 9> direction;
  for (int i = 0; i < 9; ++i) direction[i] = study.direction[i] + 0.0;
  j["direction"] = direction;
  j["frame_times_s"] = study.frame_times_s;
  j["bytes"] = study.TotalBytes();
  if (!study.patient_id.empty()) j["patient_id"] = study.patient_id;
  if (!study.study_uid.empty()) j["study_uid"] = study.study_uid;
  if (!study.series_uid.empty()) j["series_uid"] = study.series_uid;
  if (!study.series_description.empty()) j["series_description"] = study.series_description;
  const AcquisitionGeometry& g = study.acquisition;
  if (g.slices > 0) {
    j["acquisition"] = {{"slices", g.slices},       {"min_gap_mm", g.min_gap_mm},
                        {"max_gap_mm", g.max_gap_mm}, {"gantry_tilt_deg", g.gantry_tilt_deg},
                        {"regular", g.regular},     {"resampled", g.resampled}};
  }
  return j.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
}

}  // namespace voxcast
