// The JSON summary `voxcast info` prints (docs/design.md): dims [x, y, z, t], spacing, dtype,
// bits_stored, min, max (stored values), modality, and more.
#ifndef VOXCAST_COMMON_VOLUME_STUDY_JSON_H_
#define VOXCAST_COMMON_VOLUME_STUDY_JSON_H_

#include <string>

#include "common/volume/study.h"

namespace voxcast {

// One line of JSON, no trailing newline.
std::string StudySummaryJson(const Study& study, const std::string& path);

}  // namespace voxcast

#endif  // VOXCAST_COMMON_VOLUME_STUDY_JSON_H_
