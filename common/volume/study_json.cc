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
  // The other identity fields where the input has them (modality always, above).
  const auto identity = IdentityFields(study);
  for (size_t i = 1; i < identity.size(); ++i) {
    if (!identity[i]->empty()) j[kIdentityFieldNames[i]] = *identity[i];
  }
  const AcquisitionGeometry& g = study.acquisition;
  if (g.slices > 0) {
    j["acquisition"] = {{"slices", g.slices},       {"min_gap_mm", g.min_gap_mm},
                        {"max_gap_mm", g.max_gap_mm}, {"gantry_tilt_deg", g.gantry_tilt_deg},
                        {"regular", g.regular},     {"resampled", g.resampled}};
  }
  return j.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
}

}  // namespace voxcast
