// DICOM series reader (DCMTK): single-frame series, multi-frame (enhanced and legacy) files
// and Siemens mosaics, 3-D and 4-D, uncompressed or in any transfer syntax DCMTK decodes
// here (JPEG baseline/extended/lossless, JPEG-LS, RLE).
//
// Assembly, in order:
//  1. Every file is parsed once without its pixel data; each 2-D image it holds (a slice,
//     a frame of a multi-frame file, a mosaic tile) becomes one slice record.
//  2. Slices are grouped by SeriesInstanceUID; a folder holding several series is refused
//     unless one is chosen.
//  3. Slices are sorted by ImagePositionPatient projected on the slice normal (never by
//     file name); equal positions are time points, ordered by TemporalPositionIdentifier,
//     the Philips label type (2005,1429), AcquisitionNumber, TriggerTime, AcquisitionTime,
//     ContentTime and InstanceNumber, whichever are present on every slice and vary.
//  4. The stack is checked: every position holds the same number of time points, sizes and
//     orientations agree, no slice is missing (a gap that is a whole multiple of the
//     spacing). Irregular gaps and gantry tilt are resampled onto a regular grid, kept as
//     acquired, or refused, as the caller asks.
//  5. Pixel data are read file by file straight into the study, so peak memory is the
//     study plus one file.
#ifndef VOXCAST_COMMON_VOLUME_DICOM_H_
#define VOXCAST_COMMON_VOLUME_DICOM_H_

#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "common/volume/read_policy.h"
#include "common/volume/study.h"

namespace voxcast {

// What to do with a stack whose slices are not on a regular grid (unequal gaps or gantry
// tilt).
enum class IrregularGeometry {
  kResample,  // resample onto a regular grid along the slice normal (the default)
  kAcquired,  // keep the slices as acquired; `acquisition` says how they lie
  kRefuse,    // fail with InvalidArgument saying why
};

// "resample", "acquired", "refuse" (the CLI's --geometry values).
absl::StatusOr<IrregularGeometry> ParseIrregularGeometry(absl::string_view name);

struct DicomReadOptions {
  IrregularGeometry irregular = IrregularGeometry::kResample;
  // Series to read when the input holds several; empty: the input must hold exactly one.
  std::string series_uid;
  // Which files may be read and how large a series may be (common/volume/read_policy.h).
  ReadPolicy policy;
};

// Reads the series made of `files`. Files that are not DICOM are refused.
absl::StatusOr<Study> ReadDicomFiles(const std::vector<std::string>& files,
                                     const DicomReadOptions& options = {});

// Reads the series in `folder` (recursively). Files that are not DICOM (no "DICM" preamble
// and not parseable as a dataset) are skipped; DICOMDIR files are skipped.
absl::StatusOr<Study> ReadDicomFolder(const std::string& folder,
                                      const DicomReadOptions& options = {});

// True when `path` starts like a DICOM Part 10 file ("DICM" at offset 128).
bool LooksLikeDicomFile(const std::string& path);

}  // namespace voxcast

#endif  // VOXCAST_COMMON_VOLUME_DICOM_H_
