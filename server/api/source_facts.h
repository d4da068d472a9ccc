// What a frame or a fetched unit stream says of its source (SourceFacts, server/api/results.h):
// which encoding, whether it is lossy, the encoding's measured maximum error and PSNR from the
// catalog, and the label a frame burns in ("LOSSY ESW max err 890 HU", "ORIGINAL").
#ifndef VOXCAST_SERVER_API_SOURCE_FACTS_H_
#define VOXCAST_SERVER_API_SOURCE_FACTS_H_

#include <optional>
#include <string>

#include "server/api/results.h"
#include "server/render/overlay.h"
#include "server/store/study_store.h"

namespace voxcast {

// An error of `stored` stored units in real units (stored * |slope|) with the modality's unit:
// "890 HU" for CT, "12" (no unit) otherwise. Three significant digits below 100.
std::string RealErrorText(double stored, double rescale_slope, const std::string& modality);

// The facts of the catalog's encoding `e` of a study whose real values are stored *
// `rescale_slope` + intercept. Lossy: an encoding whose measured maximum error is above 0 (the
// catalog's 0 is lossless, as for psnr_range_db). Labels: "ORIGINAL", "ESW LOSSLESS", "LOSSY
// ESW max err 890 HU".
SourceFacts SourceFactsOf(const StoredEncoding& e, double rescale_slope, const std::string& modality);

// A frame drawn from `encoding`'s coarse level (`level` says which: ESW's cube means, the
// KeyBlock means) is lossy whatever the encoding: a quarter of the resolution or less. The
// level is named in params["coarse_level"]; the errors stay the encoding's (the level's own are
// not measured). Label "LOSSY PREVIEW ESW coarse level".
SourceFacts CoarseLevelFacts(SourceFacts encoding, const std::string& level);

// A file read by a local render (voxcast-server render): the original for anything but an ESW
// or KeyBlock file, which are lossy unless `max_err_bound` (what the file's coding guarantees,
// ESW's --max-error; unset: nothing) is 0. No measured error: max_abs_err holds the bound, and
// the label says "max err <= E" where there is one.
SourceFacts FileSourceFacts(StoredCodec codec, std::optional<double> max_err_bound, double rescale_slope,
                            const std::string& modality);

// What a frame drawn from `source` and placed so can burn in (server/render/overlay.h): its
// edges' patient directions (left -right, right `right`, top `up`, bottom -up:
// mpr::EdgeLabelsOf with down = -up), its pixel size and the source's label.
FrameAnnotations AnnotationsOf(const SourceFacts& source, const ImagePlacement& placement);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_API_SOURCE_FACTS_H_
