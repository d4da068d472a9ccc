#include "server/api/source_facts.h"

#include <cmath>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"

namespace voxcast {
namespace {

std::string CodecLabel(StoredCodec c) { return absl::AsciiStrToUpper(StoredCodecName(c)); }

}  // namespace

std::string RealErrorText(double stored, double rescale_slope, const std::string& modality) {
  const double real = stored * std::abs(rescale_slope);
  const std::string number = real >= 100 ? absl::StrFormat("%.0f", real) : absl::StrFormat("%.3g", real);
  return absl::EqualsIgnoreCase(modality, "CT") ? absl::StrCat(number, " HU") : number;
}

SourceFacts SourceFactsOf(const StoredEncoding& e, double rescale_slope, const std::string& modality) {
  SourceFacts s;
  s.codec = e.codec;
  s.params = e.params;
  s.lossy = e.codec != StoredCodec::kOriginal && e.max_abs_err > 0;
  s.max_abs_err = e.max_abs_err;
  s.psnr_range_db = e.psnr_range_db;
  s.label = e.codec == StoredCodec::kOriginal ? "ORIGINAL"
            : s.lossy ? absl::StrCat("LOSSY ", CodecLabel(e.codec), " max err ",
                                     RealErrorText(e.max_abs_err, rescale_slope, modality))
                      : absl::StrCat(CodecLabel(e.codec), " LOSSLESS");
  return s;
}

SourceFacts CoarseLevelFacts(SourceFacts encoding, const std::string& level) {
  encoding.lossy = true;
  encoding.params["coarse_level"] = level;
  encoding.label = absl::StrCat("LOSSY PREVIEW ", CodecLabel(encoding.codec), " coarse level");
  return encoding;
}

SourceFacts FileSourceFacts(StoredCodec codec, std::optional<double> max_err_bound, double rescale_slope,
                            const std::string& modality) {
  SourceFacts s;
  s.codec = codec;
  if (codec == StoredCodec::kOriginal) {
    s.label = "ORIGINAL";
    return s;
  }
  s.lossy = !(max_err_bound && *max_err_bound == 0);
  s.max_abs_err = max_err_bound.value_or(0);
  s.label = !s.lossy ? absl::StrCat(CodecLabel(codec), " LOSSLESS")
            : max_err_bound
                ? absl::StrCat("LOSSY ", CodecLabel(codec), " max err <= ", RealErrorText(*max_err_bound, rescale_slope, modality))
                : absl::StrCat("LOSSY ", CodecLabel(codec));
  return s;
}

FrameAnnotations AnnotationsOf(const SourceFacts& source, const ImagePlacement& placement) {
  const std::array<double, 3>& up = placement.up;
  return FrameAnnotations{mpr::EdgeLabelsOf(placement.right, {-up[0], -up[1], -up[2]}), placement.mm_per_pixel,
                          source.label, source.lossy};
}

}  // namespace voxcast
