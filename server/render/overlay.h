// Annotations burned into a frame's pixels after it is rendered and before it is encoded:
// the patient-direction letters at the middle of each edge, a scale bar, and the source label
// (the amber "LOSSY ESW max err 890 HU" of a frame drawn from a lossy encoding, or the white
// "ORIGINAL" where asked for). A frame carries the same facts as fields (RenderedFrame's
// source, edges and mm_per_pixel); burning them in is for viewers and exported images that
// show pixels only, where a lossy frame must not pass for the original.
//
// Text is drawn through FreeType in a TrueType font found at run time (DejaVu Sans Bold from
// Debian's fonts-dejavu-core, or $VOXCAST_FONT): light letters over a dark outline, so they
// read on any background; their size follows the image's smaller side (legible at 256 and at
// 1024 pixels).
#ifndef VOXCAST_SERVER_RENDER_OVERLAY_H_
#define VOXCAST_SERVER_RENDER_OVERLAY_H_

#include <string>

#include "absl/status/status.h"
#include "common/mpr/orientation.h"
#include "server/render/render_types.h"

namespace voxcast {

// What is burned in (RenderParams.burn_in). The LOSSY label is on unless switched off; the
// rest is asked for.
struct BurnIn {
  bool lossy_label = true;    // a frame from a lossy source: its source label, amber
  bool orientation = false;   // patient-direction letters at the middle of each edge
  bool scale_bar = false;     // bottom right, a round length in mm
  bool source_label = false;  // the source label on every frame, lossless ones too
  bool operator==(const BurnIn&) const = default;
};

// What a frame says of itself, as far as it can be burned in.
struct FrameAnnotations {
  mpr::EdgeLabels edges;
  double mm_per_pixel = 0;  // at the focal plane; 0 or not finite: no scale bar
  std::string source_label;  // "LOSSY ESW max err 890 HU", "ORIGINAL"
  bool lossy = false;
};

inline constexpr char kDefaultOverlayFont[] = "/usr/share/fonts/truetype/dejavu/DejaVuSans-Bold.ttf";
// The font the overlay draws with: $VOXCAST_FONT where set, else kDefaultOverlayFont.
std::string OverlayFontPath();

// The scale bar's length: of 1, 2 and 5 x 10^n mm, the nearest to `target_mm` by ratio.
double ScaleBarMm(double target_mm);

// Burns into `image` what `what` asks for of `a`: the source label top left (amber when
// lossy; moved below the top edge's letter where the two would meet), the edge letters, the
// scale bar "50 mm" bottom right about a fifth of the width long. Whatever does not fit the
// image is left out. Nothing asked for: OK, and no font is needed. FailedPrecondition naming
// the font's path when it cannot be loaded; the image is then as it was.
absl::Status BurnInAnnotations(RenderImage& image, const FrameAnnotations& a, const BurnIn& what);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_RENDER_OVERLAY_H_
