// NRRD (teem's "nearly raw raster data", format version 1-5) reader and writer.
// Supported: attached (.nrrd) and detached (.nhdr + one data file) headers, raw and gzip
// encodings, 2-, 3- and 4-D scalar images (the 4th axis is time), any scalar type.
// Geometry is read from `space directions`/`space origin` (converted to LPS), or from
// `spacings` where those are absent.
#ifndef VOXCAST_COMMON_VOLUME_NRRD_H_
#define VOXCAST_COMMON_VOLUME_NRRD_H_

#include <string>

#include "absl/status/statusor.h"
#include "common/volume/read_policy.h"
#include "common/volume/study.h"

namespace voxcast {

// `policy` confines a detached data file (common/volume/read_policy.h) and bounds the
// declared size.
absl::StatusOr<Study> ReadNrrd(const std::string& path, const ReadPolicy& policy = {});

struct NrrdWriteOptions {
  bool gzip = false;
  // Write a detached header: `path` is the .nhdr, data go to `path` with ".raw" (or
  // ".raw.gz") in place of the extension.
  bool detached = false;
};

// Writes every frame; 4-D when dims.t > 1. Rescale, modality and UIDs travel as
// `voxcast_*:=` key/value pairs so a round trip through NRRD keeps them.
absl::Status WriteNrrd(const Study& study, const std::string& path,
                       const NrrdWriteOptions& options = {});

}  // namespace voxcast

#endif  // VOXCAST_COMMON_VOLUME_NRRD_H_
