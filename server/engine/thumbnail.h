// Study thumbnails: a small 8-bit greyscale picture of a study's middle slice, made at ingest
// and kept beside the study as derived/thumbnail.png (docs/service.md, "Thumbnails").
//
//   slice     k = z / 2 of frame 0: the volume's own slice axis, rows from the top
//   window    DICOM's linear VOI function (PS3.3 C.11.2.1.2.1) on the real values
//             (stored * rescale slope + intercept) to 0..255, rounded: the window a slice
//             opens with (common/mpr/window.h): CT the abdomen preset, width 400, centre 50
//             (soft tissue, in HU); any other modality from the 1st to the 99th
//             percentile of the slice's values (nearest rank), i.e. centre
//             (p1 + p99) / 2 + 0.5 and width p99 - p1 + 1
//   size      the longest side kThumbnailSide pixels (a smaller slice keeps its size), the
//             other in proportion; each pixel the rounded mean of the windowed pixels of its
//             box (a box filter over integer bounds: column i of W takes source columns
//             floor(i * X / W) up to floor((i + 1) * X / W)). Pixel spacing is not corrected.
#ifndef VOXCAST_SERVER_ENGINE_THUMBNAIL_H_
#define VOXCAST_SERVER_ENGINE_THUMBNAIL_H_

#include <cstdint>
#include <string>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "common/volume/study.h"

namespace voxcast {

inline constexpr char kThumbnailName[] = "thumbnail.png";  // under derived/ (DerivedKey)
inline constexpr int kThumbnailSide = 128;                // the longest side, in pixels

// The thumbnail's width and height for a slice of `width` x `height` voxels.
std::pair<int, int> ThumbnailSize(int64_t width, int64_t height);

struct GreyImage {
  int width = 0, height = 0;
  std::vector<uint8_t> pixels;  // row-major from the top
};
// The thumbnail's pixels; InvalidArgument for a study without voxels.
absl::StatusOr<GreyImage> ThumbnailPixels(const Study& study);
// The same as a PNG file's bytes.
absl::StatusOr<std::string> MakeThumbnailPng(const Study& study);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_ENGINE_THUMBNAIL_H_
