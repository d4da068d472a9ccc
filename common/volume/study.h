// The study model every reader produces and every codec, renderer and analysis consumes:
// T frames of X*Y*Z voxels on one regular grid, with the geometry and the DICOM identity
// of the series they came from.
#ifndef VOXCAST_COMMON_VOLUME_STUDY_H_
#define VOXCAST_COMMON_VOLUME_STUDY_H_

#include <array>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <span>
#include <string>
#include "absl/strings/string_view.h"
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"

namespace voxcast {

enum class VoxelType : uint8_t { kU8, kI16, kU16, kF32 };

// Bytes per voxel of `type`.
size_t VoxelSize(VoxelType type);
// "u8", "i16", "u16", "f32".
absl::string_view VoxelTypeName(VoxelType type);
absl::StatusOr<VoxelType> ParseVoxelType(absl::string_view name);

// Voxel counts along x (fastest), y, z and time.
struct Dims {
  int64_t x = 0, y = 0, z = 0, t = 0;
  int64_t VoxelsPerFrame() const { return x * y * z; }
  bool operator==(const Dims&) const = default;
};

// How the slices were laid out when acquired, before any resampling. Readers fill it so a
// caller can tell a regular stack from one that was (or would need to be) resampled.
struct AcquisitionGeometry {
  int64_t slices = 0;            // distinct slice positions as acquired
  double min_gap_mm = 0;         // smallest distance between consecutive slice positions
  double max_gap_mm = 0;         // largest distance between consecutive slice positions
  double gantry_tilt_deg = 0;    // angle between slice normal and stacking direction
  bool regular = true;           // gaps equal (within tolerance) and no tilt
  bool resampled = false;        // the voxels were resampled onto the regular grid below
};

// One frame's voxels: a heap block, zeroed unless made uninitialized for a reader that
// writes every byte (then a reader that fails part-way has committed only the pages it
// wrote: a header that lies about its size costs no more memory than its data). Copies are
// deep.
class FrameBuffer {
 public:
  FrameBuffer() = default;
  FrameBuffer(size_t bytes, bool zeroed);
  FrameBuffer(const FrameBuffer& o);
  FrameBuffer& operator=(const FrameBuffer& o);
  FrameBuffer(FrameBuffer&& o) noexcept : data_(std::move(o.data_)), size_(o.size_) { o.size_ = 0; }
  FrameBuffer& operator=(FrameBuffer&& o) noexcept {
    data_ = std::move(o.data_);
    size_ = o.size_;
    o.size_ = 0;
    return *this;
  }

  std::byte* data() { return data_.get(); }
  const std::byte* data() const { return data_.get(); }
  size_t size() const { return size_; }
  operator std::span<std::byte>() { return {data_.get(), size_}; }
  operator std::span<const std::byte>() const { return {data_.get(), size_}; }

 private:
  std::unique_ptr<std::byte[]> data_;
  size_t size_ = 0;
};

// One study: `dims.t` frames of `dims.x*dims.y*dims.z` voxels, x fastest. Frame storage is
// one contiguous buffer per frame so a frame can be handed to a codec without copying.
class Study {
 public:
  Study() = default;
  // Allocates zeroed frames. Fails with InvalidArgument for non-positive dims and
  // ResourceExhausted for a size that does not fit in memory arithmetic.
  static absl::StatusOr<Study> Create(Dims dims, VoxelType type);
  // The same with frames left uninitialized, for a reader that writes every voxel (or fails
  // and drops the study): no page is touched before its data arrives.
  static absl::StatusOr<Study> CreateUninitialized(Dims dims, VoxelType type);
  // `metadata`'s spacing, orientation, rescale and descriptions on `dims` and `type` with no
  // voxel storage: what a renderer that reads voxels through a BrickSource needs of a study
  // held compressed. has_voxels() is false; the frame accessors must not be used.
  static Study Shell(const Study& metadata, Dims dims, VoxelType type);
  bool has_voxels() const { return !frames_.empty(); }

  const Dims& dims() const { return dims_; }
  VoxelType type() const { return type_; }
  size_t FrameBytes() const { return static_cast<size_t>(dims_.VoxelsPerFrame()) * VoxelSize(type_); }
  size_t TotalBytes() const { return FrameBytes() * static_cast<size_t>(dims_.t); }

  std::span<std::byte> FrameBytesMutable(int64_t t) { return frames_[t]; }
  std::span<const std::byte> FrameBytesView(int64_t t) const { return frames_[t]; }
  template <typename T>
  std::span<T> Frame(int64_t t) {
    return {reinterpret_cast<T*>(frames_[t].data()), frames_[t].size() / sizeof(T)};
  }
  template <typename T>
  std::span<const T> Frame(int64_t t) const {
    return {reinterpret_cast<const T*>(frames_[t].data()), frames_[t].size() / sizeof(T)};
  }

  // Voxel value at (x, y, z, t) as stored, converted to double. No bounds check.
  double StoredValue(int64_t x, int64_t y, int64_t z, int64_t t) const;
  // Index of (x, y, z) inside a frame.
  int64_t Index(int64_t x, int64_t y, int64_t z) const { return (z * dims_.y + y) * dims_.x + x; }

  // Minimum and maximum stored value over all frames (NaN-free for f32: NaNs are skipped).
  std::pair<double, double> StoredRange() const;
  std::pair<double, double> StoredRange(int64_t t) const;

  // --- Value semantics -------------------------------------------------------------------
  // Bits that carry the value (12 for most CT); equals 8 * VoxelSize for data without one.
  int bits_stored = 0;
  // Real value = stored * rescale_slope + rescale_intercept (Hounsfield units for CT).
  double rescale_slope = 1.0;
  double rescale_intercept = 0.0;

  // --- Geometry (DICOM patient coordinates, LPS, millimetres) ---------------------------
  std::array<double, 3> spacing = {1, 1, 1};
  // Position of the centre of voxel (0, 0, 0).
  std::array<double, 3> origin = {0, 0, 0};
  // Columns of a 3x3 matrix, row-major in memory: direction[0..2] is the unit vector of +x
  // (row direction), [3..5] of +y (column direction), [6..8] of +z (slice direction).
  std::array<double, 9> direction = {1, 0, 0, 0, 1, 0, 0, 0, 1};
  AcquisitionGeometry acquisition;

  // --- Identity (kIdentityFieldNames) ---------------------------------------------------
  // The DICOM attributes of the series, as text; each empty where the format has none.
  std::string modality;            // Modality (0008,0060): "CT", "MR"
  std::string patient_id;          // PatientID (0010,0020)
  std::string patient_name;        // PatientName (0010,0010), PN: "FAMILY^GIVEN"
  std::string study_uid;           // StudyInstanceUID (0020,000D)
  std::string series_uid;          // SeriesInstanceUID (0020,000E)
  std::string study_date;          // StudyDate (0008,0020): DA, YYYYMMDD (NormalizeDicomDate)
  std::string study_time;          // StudyTime (0008,0030): TM, HHMMSS.FFFFFF or a prefix
  std::string study_description;   // StudyDescription (0008,1030)
  std::string series_description;  // SeriesDescription (0008,103E)
  std::string body_part_examined;  // BodyPartExamined (0018,0015)
  std::string accession_number;    // AccessionNumber (0008,0050)
  std::string source_format;  // "dicom", "nifti", "nrrd", "metaimage"
  // Acquisition time of each frame in seconds, relative to frame 0 (size dims.t).
  std::vector<double> frame_times_s;

 private:
  Dims dims_;
  VoxelType type_ = VoxelType::kU8;
  static absl::StatusOr<Study> Allocate(Dims dims, VoxelType type, bool zeroed);

  std::vector<FrameBuffer> frames_;
};

// Sets spacing and direction from three axis vectors (patient LPS, mm per voxel step) whose
// lengths are the spacings. A missing third axis (zero vector) becomes the unit normal of
// the first two. InvalidArgument, naming `what`, for non-finite, zero or parallel axes.
absl::Status SetGridAxes(Study& study, const std::array<std::array<double, 3>, 3>& axes,
                         absl::string_view what);

// Whether `s`'s geometry and value mapping are usable: spacing finite and positive, origin
// finite, direction three finite unit axes that are not (nearly) parallel, rescale slope
// finite and non-zero, intercept finite, frame times finite. InvalidArgument naming `what`
// and the field otherwise. Every reader's study, every codec's metadata and every stored
// study passes it, so nothing downstream meets a NaN scale or a zero spacing.
absl::Status ValidateGeometry(const Study& s, absl::string_view what);
// ValidateGeometry, and for float voxels every value finite: NaN and infinities are refused,
// naming how many there are and the first one's frame and position (a single infinite voxel
// would make every range, lookup table and histogram infinite).
absl::Status ValidateStudy(const Study& s, absl::string_view what);

// The identity fields by name, in the order IdentityFields gives them: the keys NRRD files
// (voxcast_NAME), JSON summaries and the store's catalog columns use.
inline constexpr std::array<const char*, 11> kIdentityFieldNames = {
    "modality",          "patient_id",         "patient_name",      "study_uid",
    "series_uid",        "study_date",         "study_time",        "study_description",
    "series_description", "body_part_examined", "accession_number"};
// Pointers to the identity fields of `s` (a Study, or anything with members of the same
// names), in kIdentityFieldNames order, for code that treats them alike.
template <typename T>
auto IdentityFields(T& s) {
  return std::array{&s.modality,   &s.patient_id, &s.patient_name,      &s.study_uid,
                    &s.series_uid, &s.study_date, &s.study_time,        &s.study_description,
                    &s.series_description, &s.body_part_examined, &s.accession_number};
}
template <typename From, typename To>
void CopyIdentity(const From& from, To& to) {
  const auto src = IdentityFields(from);
  const auto dst = IdentityFields(to);
  for (size_t i = 0; i < src.size(); ++i) *dst[i] = *src[i];
}

// Identity text is bounded by this many bytes (DICOM's longest, a PN of three 64-character
// groups of up to 4 UTF-8 bytes each, fits).
inline constexpr size_t kMaxIdentityBytes = 1024;
// `raw` as identity text: valid UTF-8 (a byte that does not start a valid sequence is read
// as ISO 8859-1, the commonest DICOM character set after ASCII), control characters
// (newlines, NUL) turned into spaces, outer spaces trimmed, at most kMaxIdentityBytes (cut
// at a character boundary). What comes from a file is hostile: every reader's study passes
// through this (LoadStudy), and so does what the store keeps.
std::string CleanIdentityText(absl::string_view raw);
// A DICOM date as YYYYMMDD: the DA form, or the ACR-NEMA "YYYY.MM.DD" the standard still
// asks readers to take, when it is a calendar date; "" for anything else (a date that does
// not compare as one would make date ranges wrong).
std::string NormalizeDicomDate(absl::string_view raw);
// Whether `date` is exactly YYYYMMDD and a calendar date (proleptic Gregorian, year >= 1).
bool IsDicomDate(absl::string_view date);
// CleanIdentityText on every identity field, NormalizeDicomDate on study_date.
template <typename T>
void CleanIdentity(T& s) {
  for (std::string* f : IdentityFields(s)) *f = CleanIdentityText(*f);
  s.study_date = NormalizeDicomDate(s.study_date);
}

// Converts stored values of `frame` to double, in index order.
std::vector<double> FrameAsDouble(const Study& study, int64_t t);
// The same in single precision (exact for the integer types).
std::vector<float> FrameAsFloat(const Study& study, int64_t t);

}  // namespace voxcast

#endif  // VOXCAST_COMMON_VOLUME_STUDY_H_
