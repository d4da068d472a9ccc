// Writes synthetic DICOM files through DCMTK, so DICOM tests know the exact answer:
// single slices in any transfer syntax DCMTK encodes, enhanced multi-frame files, and
// Siemens-style mosaics.
#ifndef VOXCAST_TESTS_TESTING_DICOM_WRITER_H_
#define VOXCAST_TESTS_TESTING_DICOM_WRITER_H_

#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/status.h"

namespace voxcast::testing {

// kJpeg2000Lossless is encoded here with OpenJPEG (DCMTK's free toolkit has no JPEG 2000
// codec) and stored encapsulated; single-slice files only.
enum class TransferSyntax {
  kExplicitLE, kImplicitLE, kExplicitBE, kDeflatedLE, kJpegLsLossless, kRle, kJpegLossless, kJpeg2000Lossless
};

struct SyntheticSlice {
  int rows = 4, cols = 4;
  bool is_signed = false;
  int bits_allocated = 16;
  int bits_stored = 16;
  int high_bit = -1;                 // -1: bits_stored - 1
  std::vector<int32_t> pixels;       // rows*cols values, row-major
  uint32_t garbage_above_stored = 0; // OR'd into the bits above HighBit of every word
  std::array<double, 3> position = {0, 0, 0};
  bool write_position = true;
  std::array<double, 6> orientation = {1, 0, 0, 0, 1, 0};
  double row_spacing = 1.0, col_spacing = 1.0;
  double slice_thickness = 1.0;
  double slope = 1.0, intercept = 0.0;
  bool write_rescale = true;
  std::optional<int> temporal_position, instance_number, acquisition_number;
  std::optional<std::string> acquisition_time;  // DICOM TM
  std::optional<std::string> philips_label;     // (2005,1429)
  std::optional<double> gantry_tilt;
  std::optional<double> repetition_time_ms;
  int samples_per_pixel = 1;
  std::string image_type = "ORIGINAL\\PRIMARY\\AXIAL";
  std::string series_uid = "1.2.826.0.1.3680043.10.1072.1";
  std::string study_uid = "1.2.826.0.1.3680043.10.1072.2";
  std::string modality = "CT";
  // The identity attributes (written when not empty), as bytes in `character_set`
  // (SpecificCharacterSet; "" the default repertoire).
  std::string patient_id = "SYNTHETIC";
  std::string patient_name, study_date, study_time, study_description, body_part, accession_number;
  std::string series_description = "voxcast synthetic phantom";
  std::string character_set;
  TransferSyntax syntax = TransferSyntax::kExplicitLE;
};

absl::Status WriteDicomSlice(const SyntheticSlice& slice, const std::string& path);

// An enhanced multi-frame file: frame f uses frames[f]'s pixels, position and temporal
// position (as TemporalPositionIndex); orientation and spacing come from frames[0] through
// the shared functional groups.
absl::Status WriteEnhancedMultiFrame(const std::vector<SyntheticSlice>& frames, const std::string& path);

// A Siemens mosaic: tiles[k] (all the same size) is slice k, placed row-major on a
// ceil(sqrt(n)) grid; position/orientation of tiles[0] give the geometry of tile 0, spacing
// along the normal is `slice_spacing`. The file's ImagePositionPatient is written the way
// Siemens does: for the top-left corner of the whole mosaic.
absl::Status WriteMosaic(const std::vector<SyntheticSlice>& tiles, double slice_spacing, const std::string& path);

// A DICOM object with no pixel data (as a structured report or presentation state is).
absl::Status WriteDicomWithoutPixels(const std::string& path);

}  // namespace voxcast::testing

#endif  // VOXCAST_TESTS_TESTING_DICOM_WRITER_H_
