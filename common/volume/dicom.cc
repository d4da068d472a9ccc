#include "common/volume/dicom.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <map>
#include <mutex>
#include <numeric>
#include <optional>
#include <set>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "common/base/status_macros.h"
#include "common/volume/internal/jpeg2000.h"
#include "common/volume/internal/siemens_csa.h"
#include "dcmtk/config/osconfig.h"
#include "dcmtk/dcmdata/dcdeftag.h"
#include "dcmtk/dcmdata/dcfilefo.h"
#include "dcmtk/dcmdata/dcitem.h"
#include "dcmtk/dcmdata/dcpixel.h"
#include "dcmtk/dcmdata/dcpixseq.h"
#include "dcmtk/dcmdata/dcpxitem.h"
#include "dcmtk/dcmdata/dcrledrg.h"
#include "dcmtk/dcmdata/dcsequen.h"
#include "dcmtk/dcmdata/dcspchrs.h"
#include "dcmtk/dcmdata/dcxfer.h"
#include "dcmtk/dcmjpeg/djdecode.h"
#include "dcmtk/dcmjpls/djdecode.h"
#include "dcmtk/oflog/oflog.h"

namespace voxcast {
namespace {

using Vec3 = std::array<double, 3>;

double Dot(const Vec3& a, const Vec3& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
Vec3 Cross(const Vec3& a, const Vec3& b) {
  return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
}
double Norm(const Vec3& a) { return std::sqrt(Dot(a, a)); }
Vec3 Add(const Vec3& a, const Vec3& b, double s = 1.0) {
  return {a[0] + s * b[0], a[1] + s * b[1], a[2] + s * b[2]};
}

// DCMTK's decoders register globally; its logger writes warnings to stderr, which would
// break the one-line error contract of the CLI.
void InitDcmtkOnce() {
  static std::once_flag once;
  std::call_once(once, [] {
    OFLog::configure(OFLogger::FATAL_LOG_LEVEL);
    DJDecoderRegistration::registerCodecs();
    DJLSDecoderRegistration::registerCodecs();
    DcmRLEDecoderRegistration::registerCodecs();
  });
}

// How the pixels of one 2-D image sit in its file.
struct PixelLayout {
  int rows = 0, cols = 0;
  int bits_allocated = 0, bits_stored = 0, high_bit = 0;
  bool is_signed = false;
  int samples_per_pixel = 1;
  bool operator==(const PixelLayout&) const = default;
};

// One 2-D image found in the input.
struct SliceRecord {
  int file = 0;           // index into the file list
  int64_t frame = 0;      // frame within a multi-frame file
  int tile = -1;          // mosaic tile index, or -1
  int tiles_per_side = 0; // mosaic grid, when tile >= 0
  PixelLayout layout;     // of the image itself (a tile for mosaics)
  PixelLayout file_layout;  // of the stored frame (the whole mosaic)
  std::optional<Vec3> position;
  std::array<double, 6> orientation = {1, 0, 0, 0, 1, 0};
  bool have_orientation = false;
  double row_spacing = 1.0;  // PixelSpacing[0]: between rows (y)
  double col_spacing = 1.0;  // PixelSpacing[1]: between columns (x)
  double slope = 1.0, intercept = 0.0;
  // The identity attributes (common/volume/study.h, IdentityFields).
  std::string modality, patient_id, patient_name, study_uid, series_uid, study_date, study_time, study_description,
      series_description, body_part_examined, accession_number;
  double slice_spacing_hint = 0;  // SpacingBetweenSlices or SliceThickness
  // Candidate keys that order time points sharing a position (NaN where absent).
  enum TimeKey { kTemporalPosition, kLabel, kAcquisitionNumber, kTriggerTime, kAcquisitionTime,
                 kContentTime, kInstanceNumber, kFrameIndex, kNumTimeKeys };
  std::array<double, kNumTimeKeys> keys;
  std::string label;  // Philips (2005,1429) CONTROL / LABEL
  bool localizer = false;  // ImageType says LOCALIZER (a scout filed with the series)
  double time_s = std::nan("");  // acquisition time of day, seconds
  double repetition_time_ms = std::nan("");
  SliceRecord() { keys.fill(std::nan("")); }
};

std::string Str(DcmItem* item, const DcmTagKey& tag) {
  OFString s;
  if (item && item->findAndGetOFStringArray(tag, s).good()) {
    return std::string(absl::StripAsciiWhitespace(std::string(s.c_str())));
  }
  return {};
}

std::optional<double> Num(DcmItem* item, const DcmTagKey& tag, unsigned long pos = 0) {
  if (!item) return std::nullopt;
  Float64 v;
  if (item->findAndGetFloat64(tag, v, pos).good() && std::isfinite(v)) return v;
  // IS/DS elements read as strings where findAndGetFloat64 does not apply.
  OFString s;
  if (item->findAndGetOFString(tag, s, pos).good()) {
    double d;
    if (absl::SimpleAtod(absl::StripAsciiWhitespace(std::string(s.c_str())), &d) && std::isfinite(d)) {
      return d;
    }
  }
  return std::nullopt;
}

std::optional<Vec3> Vec(DcmItem* item, const DcmTagKey& tag) {
  Vec3 v;
  for (unsigned long i = 0; i < 3; ++i) {
    auto x = Num(item, tag, i);
    if (!x) return std::nullopt;
    v[i] = *x;
  }
  return v;
}

bool Orientation(DcmItem* item, std::array<double, 6>& out) {
  for (unsigned long i = 0; i < 6; ++i) {
    auto x = Num(item, DCM_ImageOrientationPatient, i);
    if (!x) return false;
    out[i] = *x;
  }
  return true;
}

// DICOM TM "HHMMSS.frac" (or "HH:MM:SS" in old files) to seconds of the day.
double ParseTime(const std::string& tm) {
  std::string t;
  for (char c : tm) if (c != ':') t += c;
  if (t.size() < 2) return std::nan("");
  auto part = [&](size_t at, size_t n) -> double {
    if (t.size() < at + n) return 0;
    int v = 0;
    return absl::SimpleAtoi(t.substr(at, n), &v) ? v : 0;
  };
  double frac = 0;
  const size_t dot = t.find('.');
  if (dot != std::string::npos) {
    double f;
    if (absl::SimpleAtod(absl::StrCat("0", t.substr(dot)), &f)) frac = f;
    t = t.substr(0, dot);
  }
  return part(0, 2) * 3600 + part(2, 2) * 60 + part(4, 2) + frac;
}

// DICOM DT "YYYYMMDDHHMMSS.frac" -> seconds of the day (date ignored: series do not span days).
double ParseDateTime(const std::string& dt) {
  if (dt.size() < 10) return std::nan("");
  return ParseTime(dt.substr(8));
}

absl::StatusOr<PixelLayout> ReadLayout(DcmItem* ds, const std::string& file) {
  PixelLayout l;
  Uint16 v;
  if (ds->findAndGetUint16(DCM_Rows, v).bad() || v == 0) {
    return absl::InvalidArgumentError(absl::StrCat(file, ": DICOM file has no image (Rows missing)"));
  }
  l.rows = v;
  if (ds->findAndGetUint16(DCM_Columns, v).bad() || v == 0) {
    return absl::InvalidArgumentError(absl::StrCat(file, ": DICOM file has no image (Columns missing)"));
  }
  l.cols = v;
  l.bits_allocated = ds->findAndGetUint16(DCM_BitsAllocated, v).good() ? v : 0;
  l.bits_stored = ds->findAndGetUint16(DCM_BitsStored, v).good() ? v : l.bits_allocated;
  l.high_bit = ds->findAndGetUint16(DCM_HighBit, v).good() ? v : l.bits_stored - 1;
  l.is_signed = ds->findAndGetUint16(DCM_PixelRepresentation, v).good() && v == 1;
  l.samples_per_pixel = ds->findAndGetUint16(DCM_SamplesPerPixel, v).good() ? v : 1;
  if (l.samples_per_pixel != 1) {
    return absl::UnimplementedError(absl::StrCat(file, ": colour images (SamplesPerPixel ",
                                                 l.samples_per_pixel, ") are not volumes"));
  }
  if (l.bits_allocated != 8 && l.bits_allocated != 16 && l.bits_allocated != 32) {
    return absl::UnimplementedError(absl::StrCat(file, ": BitsAllocated ", l.bits_allocated,
                                                 " is not supported (8, 16, 32)"));
  }
  if (l.bits_stored < 1 || l.bits_stored > l.bits_allocated || l.high_bit < l.bits_stored - 1 ||
      l.high_bit >= l.bits_allocated) {
    return absl::InvalidArgumentError(absl::StrCat(file, ": inconsistent BitsStored ", l.bits_stored,
                                                   " / HighBit ", l.high_bit, " / BitsAllocated ",
                                                   l.bits_allocated));
  }
  return l;
}

// The pixel data a file declares (rows x columns x frames at BitsAllocated) checked before a
// record per frame is made or a voxel allocated: against the policy's size bound, against
// the element's length for native pixel data, and against the fragment count for
// encapsulated (compressed) data, which must hold at least one fragment per frame.
absl::Status CheckDeclaredPixels(DcmDataset* ds, const PixelLayout& layout, long frames, const ReadPolicy& policy,
                                 const std::string& path) {
  const double declared = static_cast<double>(layout.rows) * layout.cols * static_cast<double>(frames) *
                          (layout.bits_allocated / 8);
  VOXCAST_RETURN_IF_ERROR(CheckStudyBytes(policy, declared, path));
  DcmElement* pixel = nullptr;
  if (ds->findAndGetElement(DCM_PixelData, pixel).bad() || pixel == nullptr) return absl::OkStatus();
  const E_TransferSyntax xfer = ds->getOriginalXfer();
  if (!DcmXfer(xfer).isEncapsulated()) {
    const double have = static_cast<double>(pixel->getLength());
    if (have < declared) {
      return absl::DataLossError(absl::StrCat(path, ": pixel data holds ", static_cast<uint64_t>(have), " bytes; ",
                                              layout.rows, "x", layout.cols, "x", frames, " pixels of ",
                                              layout.bits_allocated, " bits need ", static_cast<uint64_t>(declared)));
    }
    return absl::OkStatus();
  }
  DcmPixelSequence* seq = nullptr;
  if (static_cast<DcmPixelData*>(pixel)->getEncapsulatedRepresentation(xfer, nullptr, seq).good() && seq) {
    const unsigned long items = seq->card();  // the offset table, then the fragments
    if (items < 1 || static_cast<double>(items - 1) < static_cast<double>(frames)) {
      return absl::DataLossError(absl::StrCat(path, ": compressed pixel data holds ", items > 0 ? items - 1 : 0,
                                              " fragments for ", frames, " frames"));
    }
  }
  return absl::OkStatus();
}

// The identity attributes of a file (in IdentityFields order) as UTF-8. Text in the file's
// Specific Character Set (0008,0005) is converted by DCMTK; what it cannot convert (an
// unknown or wrongly declared set) stays as it is, for CleanIdentityText to make valid.
void ReadIdentity(DcmDataset* ds, SliceRecord& r) {
  static const std::array<DcmTagKey, 11> kTags = {
      DCM_Modality,     DCM_PatientID, DCM_PatientName,        DCM_StudyInstanceUID,
      DCM_SeriesInstanceUID, DCM_StudyDate, DCM_StudyTime, DCM_StudyDescription,
      DCM_SeriesDescription, DCM_BodyPartExamined, DCM_AccessionNumber};
  const auto fields = IdentityFields(r);
  std::optional<DcmSpecificCharacterSet> charset;  // selected at the first non-ASCII text
  for (size_t i = 0; i < kTags.size(); ++i) {
    std::string& f = *fields[i];
    f = Str(ds, kTags[i]);
    if (std::all_of(f.begin(), f.end(), [](char c) { return static_cast<unsigned char>(c) < 0x80; })) continue;
    if (!charset) {
      charset.emplace();
      (void)charset->selectCharacterSet(*ds);  // a set it does not know leaves it unselected
    }
    if (!*charset) continue;
    // PN's component and group delimiters switch ISO 2022 sets back to the default.
    OFString utf8;
    if (charset->convertString(f.c_str(), f.size(), utf8, kTags[i] == DCM_PatientName ? "\\^=" : "\\").good()) {
      f.assign(utf8.c_str(), utf8.size());
    }
  }
}

// The attributes every 2-D image of a file shares: identification, plane geometry (a
// non-positive PixelSpacing refused), rescale, the slice-spacing hint, and the sort keys
// and acquisition time that order a series in time.
absl::StatusOr<SliceRecord> ReadFileRecord(DcmDataset* ds, const PixelLayout& layout, int file_index,
                                           const std::string& path) {
  SliceRecord base;
  base.file = file_index;
  base.layout = base.file_layout = layout;
  ReadIdentity(ds, base);
  base.position = Vec(ds, DCM_ImagePositionPatient);
  base.have_orientation = Orientation(ds, base.orientation);
  if (auto v = Num(ds, DCM_PixelSpacing, 0)) base.row_spacing = *v;
  if (auto v = Num(ds, DCM_PixelSpacing, 1)) base.col_spacing = *v;
  if (!(base.row_spacing > 0) || !(base.col_spacing > 0)) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": PixelSpacing ", base.row_spacing, "\\",
                                                   base.col_spacing, " is not positive"));
  }
  if (auto v = Num(ds, DCM_RescaleSlope)) base.slope = *v;
  if (auto v = Num(ds, DCM_RescaleIntercept)) base.intercept = *v;
  if (base.slope == 0) base.slope = 1;
  if (auto v = Num(ds, DCM_RepetitionTime)) base.repetition_time_ms = *v;
  if (auto v = Num(ds, DCM_SpacingBetweenSlices)) base.slice_spacing_hint = std::abs(*v);
  else if (auto t = Num(ds, DCM_SliceThickness)) base.slice_spacing_hint = std::abs(*t);
  using K = SliceRecord;
  if (auto v = Num(ds, DCM_TemporalPositionIdentifier)) base.keys[K::kTemporalPosition] = *v;
  if (auto v = Num(ds, DCM_AcquisitionNumber)) base.keys[K::kAcquisitionNumber] = *v;
  if (auto v = Num(ds, DCM_TriggerTime)) base.keys[K::kTriggerTime] = *v;
  if (auto v = Num(ds, DCM_InstanceNumber)) base.keys[K::kInstanceNumber] = *v;
  base.label = Str(ds, DcmTagKey(0x2005, 0x1429));
  const std::string acq_time = Str(ds, DCM_AcquisitionTime);
  const std::string content_time = Str(ds, DCM_ContentTime);
  if (!acq_time.empty()) base.keys[K::kAcquisitionTime] = ParseTime(acq_time);
  if (!content_time.empty()) base.keys[K::kContentTime] = ParseTime(content_time);
  if (std::isnan(base.keys[K::kAcquisitionTime])) {
    const std::string adt = Str(ds, DCM_AcquisitionDateTime);
    if (!adt.empty()) base.keys[K::kAcquisitionTime] = ParseDateTime(adt);
  }
  base.time_s = !std::isnan(base.keys[K::kAcquisitionTime]) ? base.keys[K::kAcquisitionTime]
                                                             : base.keys[K::kContentTime];
  return base;
}

// Siemens mosaic: the tile count (0x0019,0x100a, else the CSA header's) and the CSA header's
// slice normal.
struct MosaicHeader {
  std::optional<double> tiles;
  SiemensCsa csa;
};

MosaicHeader ReadMosaicHeader(DcmDataset* ds) {
  MosaicHeader m;
  m.tiles = Num(ds, DcmTagKey(0x0019, 0x100a));
  const Uint8* csa_bytes = nullptr;
  unsigned long csa_len = 0;
  if (ds->findAndGetUint8Array(DcmTagKey(0x0029, 0x1010), csa_bytes, &csa_len).good() && csa_bytes) {
    m.csa = ParseSiemensCsa(csa_bytes, csa_len);
  }
  if (!m.tiles && m.csa.number_of_images_in_mosaic > 0) m.tiles = m.csa.number_of_images_in_mosaic;
  return m;
}

// One stored frame holds N tiles on a ceil(sqrt(N)) grid: a record per tile, stacked along
// the slice normal from the first tile's position.
absl::Status SplitMosaic(DcmDataset* ds, const SliceRecord& base, const MosaicHeader& m,
                         const ReadPolicy& policy, const std::string& path, std::vector<SliceRecord>& out) {
  const PixelLayout& layout = base.layout;
  VOXCAST_RETURN_IF_ERROR(CheckDeclaredPixels(ds, layout, 1, policy, path));
  if (!(*m.tiles <= 4096)) return absl::InvalidArgumentError(absl::StrCat(path, ": mosaic of ", *m.tiles, " tiles"));
  const int n = static_cast<int>(*m.tiles);
  const int side = static_cast<int>(std::ceil(std::sqrt(static_cast<double>(n)) - 1e-9));
  if (side <= 0 || layout.rows % side != 0 || layout.cols % side != 0) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": mosaic of ", n, " tiles does not divide ",
                                                   layout.rows, "x", layout.cols));
  }
  if (!base.position || !base.have_orientation) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": mosaic without position/orientation"));
  }
  PixelLayout tile = layout;
  tile.rows = layout.rows / side;
  tile.cols = layout.cols / side;
  const Vec3 r = {base.orientation[0], base.orientation[1], base.orientation[2]};
  const Vec3 cdir = {base.orientation[3], base.orientation[4], base.orientation[5]};
  Vec3 normal = Cross(r, cdir);
  if (m.csa.have_slice_normal && Norm(m.csa.slice_normal) > 0.5) normal = m.csa.slice_normal;
  normal = {normal[0] / Norm(normal), normal[1] / Norm(normal), normal[2] / Norm(normal)};
  // The stored position is that of the whole mosaic's top-left pixel; the first tile's
  // lies half the mosaic-minus-tile extent further along rows and columns.
  Vec3 p0 = Add(*base.position, r, base.col_spacing * (layout.cols - tile.cols) / 2.0);
  p0 = Add(p0, cdir, base.row_spacing * (layout.rows - tile.rows) / 2.0);
  const double gap = base.slice_spacing_hint > 0 ? base.slice_spacing_hint : 1.0;
  for (int k = 0; k < n; ++k) {
    SliceRecord s = base;
    s.layout = tile;
    s.tile = k;
    s.tiles_per_side = side;
    s.position = Add(p0, normal, gap * k);
    out.push_back(std::move(s));
  }
  return absl::OkStatus();
}

// Frame f of a multi-frame file: the file's record overridden by the frame's functional
// groups (its own, else the shared ones); a legacy stack without them is placed along the
// normal from the file's position.
absl::StatusOr<SliceRecord> ReadFrameRecord(DcmDataset* ds, const SliceRecord& base, DcmItem* shared, long f,
                                            const std::string& path) {
  using K = SliceRecord;
  auto group_item = [](DcmItem* g, const DcmTagKey& seq) -> DcmItem* {
    DcmItem* it = nullptr;
    if (g && g->findAndGetSequenceItem(seq, it, 0).good()) return it;
    return nullptr;
  };
  SliceRecord s = base;
  s.frame = f;
  s.keys[K::kFrameIndex] = static_cast<double>(f);
  DcmItem* per = nullptr;
  ds->findAndGetSequenceItem(DCM_PerFrameFunctionalGroupsSequence, per, f);
  auto pick = [&](const DcmTagKey& seq) {
    DcmItem* it = group_item(per, seq);
    return it ? it : group_item(shared, seq);
  };
  if (DcmItem* pp = pick(DCM_PlanePositionSequence)) s.position = Vec(pp, DCM_ImagePositionPatient);
  else if (base.position) {
    // Legacy multi-frame: frames stacked along the normal from the file's position.
    double offset = base.slice_spacing_hint * f;
    if (auto g = Num(ds, DCM_GridFrameOffsetVector, f)) offset = *g;
    Vec3 n = Cross({base.orientation[0], base.orientation[1], base.orientation[2]},
                   {base.orientation[3], base.orientation[4], base.orientation[5]});
    s.position = Add(*base.position, n, offset);
  }
  if (DcmItem* po = pick(DCM_PlaneOrientationSequence)) s.have_orientation = Orientation(po, s.orientation) || s.have_orientation;
  if (DcmItem* pm = pick(DCM_PixelMeasuresSequence)) {
    if (auto v = Num(pm, DCM_PixelSpacing, 0)) s.row_spacing = *v;
    if (auto v = Num(pm, DCM_PixelSpacing, 1)) s.col_spacing = *v;
    if (!(s.row_spacing > 0) || !(s.col_spacing > 0)) {
      return absl::InvalidArgumentError(absl::StrCat(path, ": frame ", f, " PixelSpacing is not positive"));
    }
    if (auto v = Num(pm, DCM_SpacingBetweenSlices)) s.slice_spacing_hint = std::abs(*v);
    else if (auto v = Num(pm, DCM_SliceThickness)) s.slice_spacing_hint = std::abs(*v);
  }
  if (DcmItem* pv = pick(DCM_PixelValueTransformationSequence)) {
    if (auto v = Num(pv, DCM_RescaleSlope)) s.slope = *v == 0 ? 1 : *v;
    if (auto v = Num(pv, DCM_RescaleIntercept)) s.intercept = *v;
  }
  if (DcmItem* fc = group_item(per, DCM_FrameContentSequence)) {
    if (auto v = Num(fc, DCM_TemporalPositionIndex)) s.keys[K::kTemporalPosition] = *v;
    const std::string fdt = Str(fc, DCM_FrameAcquisitionDateTime);
    if (!fdt.empty()) {
      s.keys[K::kAcquisitionTime] = ParseDateTime(fdt);
      s.time_s = s.keys[K::kAcquisitionTime];
    }
  }
  return s;
}

// Multi-frame: per-frame functional groups (enhanced objects) or a legacy stack; a single
// frame is the file's record itself.
absl::Status SplitFrames(DcmDataset* ds, SliceRecord base, const ReadPolicy& policy, const std::string& path,
                         std::vector<SliceRecord>& out) {
  long frames = 1;
  {
    Sint32 nf = 1;
    if (ds->findAndGetSint32(DCM_NumberOfFrames, nf).good() && nf > 1) frames = nf;
  }
  VOXCAST_RETURN_IF_ERROR(CheckDeclaredPixels(ds, base.layout, frames, policy, path));
  if (frames == 1) {
    base.keys[SliceRecord::kFrameIndex] = 0;
    out.push_back(std::move(base));
    return absl::OkStatus();
  }
  DcmItem* shared = nullptr;
  ds->findAndGetSequenceItem(DCM_SharedFunctionalGroupsSequence, shared, 0);
  for (long f = 0; f < frames; ++f) {
    VOXCAST_ASSIGN_OR_RETURN(SliceRecord s, ReadFrameRecord(ds, base, shared, f, path));
    out.push_back(std::move(s));
  }
  return absl::OkStatus();
}

// Reads one file's non-pixel attributes into slice records (one per 2-D image: per tile of a
// Siemens mosaic, per frame of a multi-frame object).
// `parsed` (when given) tells whether DCMTK read the file as DICOM at all.
absl::Status ScanFile(const std::string& path, int file_index, std::vector<SliceRecord>& out,
                      const ReadPolicy& policy, bool* parsed = nullptr) {
  DcmFileFormat ff;
  // Elements longer than 4 KiB (pixel data) are left on disk.
  OFCondition c = ff.loadFile(path.c_str(), EXS_Unknown, EGL_noChange, 4096, ERM_autoDetect);
  if (parsed) *parsed = c.good();
  if (c.bad()) {
    return absl::DataLossError(absl::StrCat(path, ": not a readable DICOM file (", c.text(), ")"));
  }
  DcmDataset* ds = ff.getDataset();
  if (!ds->tagExists(DCM_PixelData)) {
    // NotFound marks DICOM objects that are not images (SR, PR, KO): a folder skips them.
    return absl::NotFoundError(absl::StrCat(path, ": DICOM file has no pixel data"));
  }
  VOXCAST_ASSIGN_OR_RETURN(PixelLayout layout, ReadLayout(ds, path));
  VOXCAST_ASSIGN_OR_RETURN(SliceRecord base, ReadFileRecord(ds, layout, file_index, path));
  const std::string image_type = absl::AsciiStrToUpper(Str(ds, DCM_ImageType));
  base.localizer = absl::StrContains(image_type, "LOCALIZER");
  const MosaicHeader mosaic = ReadMosaicHeader(ds);
  if (absl::StrContains(image_type, "MOSAIC") && mosaic.tiles && *mosaic.tiles > 1) {
    return SplitMosaic(ds, base, mosaic, policy, path, out);
  }
  return SplitFrames(ds, std::move(base), policy, path, out);
}

// Converts pixel words to voxel values, honouring BitsStored/HighBit/PixelRepresentation.
template <typename Word>
int64_t ExtractValue(Word w, const PixelLayout& l) {
  const int shift = l.high_bit + 1 - l.bits_stored;
  uint64_t v = static_cast<uint64_t>(w) >> shift;
  const uint64_t mask = l.bits_stored >= 64 ? ~uint64_t{0} : ((uint64_t{1} << l.bits_stored) - 1);
  v &= mask;
  if (l.is_signed && (v >> (l.bits_stored - 1)) & 1) {
    return static_cast<int64_t>(v) - (int64_t{1} << l.bits_stored);
  }
  return static_cast<int64_t>(v);
}

struct Assembly {
  std::vector<std::string> files;
  std::vector<SliceRecord> slices;
  // slice_at[t * nz + z] = index into `slices`.
  std::vector<size_t> slice_at;
  int64_t nz = 0, nt = 0;
  std::vector<double> d;  // position along the normal of each z
  Vec3 row{}, col{}, normal{};
  bool rescale_varies = false;
  VoxelType type = VoxelType::kU16;
};

std::string FileOf(const Assembly& a, const SliceRecord& s) {
  std::string f = a.files[s.file];
  if (s.tile >= 0) absl::StrAppend(&f, " (mosaic tile ", s.tile, ")");
  else if (s.frame > 0 || s.keys[SliceRecord::kFrameIndex] > 0) absl::StrAppend(&f, " (frame ", s.frame, ")");
  return f;
}

// Decodes the first `frames` JPEG 2000 frames of the encapsulated pixel data into words.
// Fragments are grouped into frames at each start of a codestream (SOC marker) or JP2 file.
absl::Status DecodeJpeg2000Frames(DcmDataset* ds, const PixelLayout& l, int64_t frames, const std::string& path,
                                  std::vector<uint8_t>& out) {
  DcmElement* e = nullptr;
  if (ds->findAndGetElement(DCM_PixelData, e).bad() || e == nullptr) {
    return absl::DataLossError(absl::StrCat(path, ": no pixel data"));
  }
  auto* pd = static_cast<DcmPixelData*>(e);
  E_TransferSyntax type;
  const DcmRepresentationParameter* param = nullptr;
  pd->getOriginalRepresentationKey(type, param);
  DcmPixelSequence* seq = nullptr;
  if (pd->getEncapsulatedRepresentation(type, param, seq).bad() || seq == nullptr) {
    return absl::DataLossError(absl::StrCat(path, ": encapsulated pixel data unreadable"));
  }
  std::vector<std::vector<uint8_t>> streams;
  for (unsigned long i = 1; i < seq->card(); ++i) {  // item 0: the basic offset table
    DcmPixelItem* item = nullptr;
    Uint8* bytes = nullptr;
    if (seq->getItem(item, i).bad() || item == nullptr) break;
    const Uint32 len = item->getLength();
    if (len == 0) continue;
    if (item->getUint8Array(bytes).bad() || bytes == nullptr) {
      return absl::DataLossError(absl::StrCat(path, ": pixel data fragment ", i, " unreadable"));
    }
    const bool starts = (len >= 2 && bytes[0] == 0xFF && bytes[1] == 0x4F) ||
                        (len >= 12 && bytes[0] == 0 && bytes[1] == 0 && bytes[2] == 0 && bytes[3] == 0x0c);
    if (starts || streams.empty()) streams.emplace_back();
    streams.back().insert(streams.back().end(), bytes, bytes + len);
  }
  if (static_cast<int64_t>(streams.size()) < frames) {
    return absl::DataLossError(absl::StrCat(path, ": ", streams.size(), " JPEG 2000 frames, ", frames, " needed"));
  }
  for (int64_t f = 0; f < frames; ++f) {
    VOXCAST_RETURN_IF_ERROR(internal::DecodeJpeg2000(streams[f].data(), streams[f].size(), l.rows, l.cols,
                                                     l.bits_allocated, out, absl::StrCat(path, " frame ", f)));
  }
  return absl::OkStatus();
}

// Copies the pixel data of every slice held by file `fi` into `study`.
absl::Status ReadFilePixels(const Assembly& a, int fi, const std::vector<std::pair<size_t, size_t>>& targets,
                            Study& study) {
  const std::string& path = a.files[fi];
  DcmFileFormat ff;
  OFCondition c = ff.loadFile(path.c_str(), EXS_Unknown, EGL_noChange, DCM_MaxReadLength, ERM_autoDetect);
  if (c.bad()) return absl::DataLossError(absl::StrCat(path, ": cannot read pixel data (", c.text(), ")"));
  DcmDataset* ds = ff.getDataset();
  const SliceRecord& first = a.slices[targets.front().first];
  PixelLayout fl = first.file_layout;
  const size_t frame_pixels = static_cast<size_t>(fl.rows) * fl.cols;
  int64_t max_frame = 0;
  for (auto [si, _] : targets) max_frame = std::max<int64_t>(max_frame, a.slices[si].frame);
  const E_TransferSyntax xfer = ds->getOriginalXfer();
  DcmXfer x(xfer);
  const void* words = nullptr;
  unsigned long count = 0;
  std::vector<uint8_t> decoded;  // frames decoded outside DCMTK
  if (xfer == EXS_JPEG2000LosslessOnly || xfer == EXS_JPEG2000) {
    VOXCAST_RETURN_IF_ERROR(DecodeJpeg2000Frames(ds, fl, max_frame + 1, path, decoded));
    words = decoded.data();
    count = decoded.size() / (fl.bits_allocated / 8);
    fl.high_bit = fl.bits_stored - 1;  // decoded samples sit in the low bits
  } else {
    if (x.isEncapsulated()) {
      c = ds->chooseRepresentation(EXS_LittleEndianExplicit, nullptr);
      if (c.bad() || !ds->canWriteXfer(EXS_LittleEndianExplicit)) {
        return absl::UnimplementedError(absl::StrCat(path, ": cannot decode transfer syntax ",
                                                     x.getXferName(), " (", c.text(), ")"));
      }
    }
    OFCondition g;
    if (fl.bits_allocated == 8) {
      const Uint8* p = nullptr;
      g = ds->findAndGetUint8Array(DCM_PixelData, p, &count);
      words = p;
    } else if (fl.bits_allocated == 16) {
      const Uint16* p = nullptr;
      g = ds->findAndGetUint16Array(DCM_PixelData, p, &count);
      words = p;
    } else {
      const Uint32* p = nullptr;
      g = ds->findAndGetUint32Array(DCM_PixelData, p, &count);
      words = p;
    }
    if (g.bad() || words == nullptr) {
      return absl::DataLossError(absl::StrCat(path, ": pixel data unreadable (", g.text(), ")"));
    }
  }
  if (count < frame_pixels * static_cast<size_t>(max_frame + 1)) {
    return absl::DataLossError(absl::StrCat(path, ": pixel data truncated: ", count, " pixels, ",
                                            frame_pixels * (max_frame + 1), " expected"));
  }
  const Dims& dims = study.dims();
  for (auto [si, cell] : targets) {
    const SliceRecord& s = a.slices[si];
    const PixelLayout& l = s.layout;
    const int64_t t = static_cast<int64_t>(cell) / dims.z, z = static_cast<int64_t>(cell) % dims.z;
    const size_t frame_base = frame_pixels * static_cast<size_t>(s.frame);
    int r0 = 0, c0 = 0;
    if (s.tile >= 0) {
      r0 = (s.tile / s.tiles_per_side) * l.rows;
      c0 = (s.tile % s.tiles_per_side) * l.cols;
    }
    const int64_t out_base = study.Index(0, 0, z);
    auto store = [&](auto* dst, auto convert) {
      for (int r = 0; r < l.rows; ++r) {
        const size_t src_row = frame_base + static_cast<size_t>(r0 + r) * fl.cols + c0;
        for (int col = 0; col < l.cols; ++col) {
          int64_t v;
          if (fl.bits_allocated == 8) v = ExtractValue(static_cast<const Uint8*>(words)[src_row + col], fl);
          else if (fl.bits_allocated == 16) v = ExtractValue(static_cast<const Uint16*>(words)[src_row + col], fl);
          else v = ExtractValue(static_cast<const Uint32*>(words)[src_row + col], fl);
          dst[out_base + static_cast<int64_t>(r) * l.cols + col] = convert(v);
        }
      }
    };
    switch (study.type()) {
      case VoxelType::kU8: store(study.Frame<uint8_t>(t).data(), [](int64_t v) { return static_cast<uint8_t>(v); }); break;
      case VoxelType::kI16: store(study.Frame<int16_t>(t).data(), [](int64_t v) { return static_cast<int16_t>(v); }); break;
      case VoxelType::kU16: store(study.Frame<uint16_t>(t).data(), [](int64_t v) { return static_cast<uint16_t>(v); }); break;
      case VoxelType::kF32:
        if (a.rescale_varies) {
          const double sl = s.slope, in = s.intercept;
          store(study.Frame<float>(t).data(), [sl, in](int64_t v) { return static_cast<float>(v * sl + in); });
        } else {
          store(study.Frame<float>(t).data(), [](int64_t v) { return static_cast<float>(v); });
        }
        break;
    }
  }
  return absl::OkStatus();
}

// Resamples a stack of parallel slices with irregular gaps and/or gantry tilt onto a
// regular grid along the slice normal: linear between the two bracketing slices, bilinear
// within each (tilt shifts slice origins in-plane). The grid grows in-plane to hold every
// acquired voxel; voxels outside the acquired slab get the study's minimum.
absl::StatusOr<Study> ResampleRegular(const Study& in, const Assembly& a,
                                      const std::vector<Vec3>& origins, double step) {
  const Dims& di = in.dims();
  const double dx = in.spacing[0], dy = in.spacing[1];
  // In-plane offsets of every slice origin relative to slice 0, in pixels.
  double umin = 0, umax = 0, vmin = 0, vmax = 0;
  std::vector<double> su(di.z), sv(di.z);
  for (int64_t k = 0; k < di.z; ++k) {
    const Vec3 off = Add(origins[k], origins[0], -1.0);
    su[k] = Dot(off, a.row) / dx;
    sv[k] = Dot(off, a.col) / dy;
    umin = std::min(umin, su[k]); umax = std::max(umax, su[k]);
    vmin = std::min(vmin, sv[k]); vmax = std::max(vmax, sv[k]);
  }
  const int64_t ox = static_cast<int64_t>(std::floor(umin)), oy = static_cast<int64_t>(std::floor(vmin));
  const int64_t nx = di.x + static_cast<int64_t>(std::ceil(umax)) - ox;
  const int64_t ny = di.y + static_cast<int64_t>(std::ceil(vmax)) - oy;
  const double extent = a.d.back() - a.d.front();
  const int64_t nz = static_cast<int64_t>(std::floor(extent / step + 1e-6)) + 1;
  if (nz > 65536 || nx > 65536 || ny > 65536) {
    return absl::InvalidArgumentError("resampled grid would be too large");
  }
  VOXCAST_ASSIGN_OR_RETURN(Study out, Study::Create(Dims{nx, ny, nz, di.t}, in.type()));
  out.bits_stored = in.bits_stored;
  out.rescale_slope = in.rescale_slope;
  out.rescale_intercept = in.rescale_intercept;
  out.spacing = {dx, dy, step};
  for (int k = 0; k < 3; ++k) {
    out.direction[k] = a.row[k];
    out.direction[3 + k] = a.col[k];
    out.direction[6 + k] = a.normal[k];
  }
  out.origin = Add(Add(origins[0], a.row, ox * dx), a.col, oy * dy);
  const double fill = in.StoredRange().first;
  for (int64_t t = 0; t < di.t; ++t) {
    size_t k = 0;
    for (int64_t z = 0; z < nz; ++z) {
      const double d = a.d.front() + z * step;
      while (k + 2 < a.d.size() && a.d[k + 1] <= d) ++k;
      const size_t k1 = std::min(k + 1, a.d.size() - 1);
      const double span = a.d[k1] - a.d[k];
      const double w = span > 0 ? std::clamp((d - a.d[k]) / span, 0.0, 1.0) : 0.0;
      // Point (i, j) of the output plane lies at pixel (i + ox - su, j + oy - sv) of slice s.
      auto sample = [&](size_t s, double i, double j, bool& inside) {
        const double u = i + ox - su[s], v = j + oy - sv[s];
        const int64_t u0 = static_cast<int64_t>(std::floor(u)), v0 = static_cast<int64_t>(std::floor(v));
        const double fu = u - u0, fv = v - v0;
        if (u0 < 0 || v0 < 0 || u0 >= di.x || v0 >= di.y) { inside = false; return 0.0; }
        const int64_t u1 = std::min(u0 + 1, di.x - 1), v1 = std::min(v0 + 1, di.y - 1);
        const double a00 = in.StoredValue(u0, v0, s, t), a10 = in.StoredValue(u1, v0, s, t);
        const double a01 = in.StoredValue(u0, v1, s, t), a11 = in.StoredValue(u1, v1, s, t);
        inside = true;
        return (a00 * (1 - fu) + a10 * fu) * (1 - fv) + (a01 * (1 - fu) + a11 * fu) * fv;
      };
      for (int64_t j = 0; j < ny; ++j) {
        for (int64_t i = 0; i < nx; ++i) {
          bool in0, in1;
          const double v0 = sample(k, i, j, in0), v1 = sample(k1, i, j, in1);
          double v = fill;
          if (in0 && in1) v = v0 * (1 - w) + v1 * w;
          else if (in0 && w < 0.5) v = v0;
          else if (in1 && w >= 0.5) v = v1;
          const int64_t idx = out.Index(i, j, z);
          switch (out.type()) {
            case VoxelType::kU8: out.Frame<uint8_t>(t)[idx] = static_cast<uint8_t>(std::lround(v)); break;
            case VoxelType::kI16: out.Frame<int16_t>(t)[idx] = static_cast<int16_t>(std::lround(v)); break;
            case VoxelType::kU16: out.Frame<uint16_t>(t)[idx] = static_cast<uint16_t>(std::lround(v)); break;
            case VoxelType::kF32: out.Frame<float>(t)[idx] = static_cast<float>(v); break;
          }
        }
      }
    }
  }
  return out;
}

// Step 2: the one series to read (named, or the only one), without the scouts filed inside
// the series they planned.
absl::Status ChooseSeries(std::vector<std::string> files, std::vector<SliceRecord> all, const DicomReadOptions& options,
                          Assembly& a) {
  std::map<std::string, std::vector<size_t>> by_series;
  for (size_t i = 0; i < all.size(); ++i) by_series[all[i].series_uid].push_back(i);
  std::vector<size_t> chosen;
  if (!options.series_uid.empty()) {
    auto it = by_series.find(options.series_uid);
    if (it == by_series.end()) {
      return absl::NotFoundError(absl::StrCat("series ", options.series_uid, " not found in ",
                                              files.size(), " files"));
    }
    chosen = it->second;
  } else if (by_series.size() > 1) {
    std::vector<std::string> desc;
    for (const auto& [uid, idx] : by_series) {
      desc.push_back(absl::StrCat(uid.empty() ? "(no UID)" : uid, " [", all[idx[0]].series_description,
                                  ", ", idx.size(), " images]"));
    }
    return absl::InvalidArgumentError(absl::StrCat("input holds ", by_series.size(),
                                                   " series; choose one: ", absl::StrJoin(desc, "; ")));
  } else {
    chosen = by_series.begin()->second;
  }
  const bool all_localizers = std::all_of(chosen.begin(), chosen.end(), [&](size_t i) { return all[i].localizer; });
  a.files = std::move(files);
  for (size_t i : chosen) {
    if (all[i].localizer && !all_localizers) continue;
    a.slices.push_back(std::move(all[i]));
  }
  return absl::OkStatus();
}

// Sizes, pixel formats, orientations and spacings agree; the slice axes (row, column and
// their normal) are unit vectors.
absl::Status CheckSlicesAgree(Assembly& a) {
  const std::vector<SliceRecord>& S = a.slices;
  const SliceRecord& s0 = S[0];
  for (const SliceRecord& s : S) {
    if (s.layout.rows != s0.layout.rows || s.layout.cols != s0.layout.cols) {
      return absl::InvalidArgumentError(absl::StrCat("mixed image sizes: ", FileOf(a, s), " is ",
                                                     s.layout.cols, "x", s.layout.rows, ", ", FileOf(a, s0),
                                                     " is ", s0.layout.cols, "x", s0.layout.rows));
    }
    if (s.layout.is_signed != s0.layout.is_signed || s.layout.bits_allocated != s0.layout.bits_allocated) {
      return absl::InvalidArgumentError(absl::StrCat("mixed pixel formats: ", FileOf(a, s), " and ",
                                                     FileOf(a, s0)));
    }
    for (int k = 0; k < 6; ++k) {
      if (std::abs(s.orientation[k] - s0.orientation[k]) > 1e-3) {
        return absl::InvalidArgumentError(absl::StrCat("mixed slice orientations (a localizer in the series?): ",
                                                       FileOf(a, s), " and ", FileOf(a, s0)));
      }
    }
    if (std::abs(s.row_spacing - s0.row_spacing) > 1e-4 * s0.row_spacing ||
        std::abs(s.col_spacing - s0.col_spacing) > 1e-4 * s0.col_spacing) {
      return absl::InvalidArgumentError(absl::StrCat("mixed pixel spacings: ", FileOf(a, s), " and ",
                                                     FileOf(a, s0)));
    }
  }
  a.row = {s0.orientation[0], s0.orientation[1], s0.orientation[2]};
  a.col = {s0.orientation[3], s0.orientation[4], s0.orientation[5]};
  if (Norm(a.row) < 0.5 || Norm(a.col) < 0.5) {
    return absl::InvalidArgumentError(absl::StrCat(FileOf(a, s0), ": degenerate ImageOrientationPatient"));
  }
  a.row = {a.row[0] / Norm(a.row), a.row[1] / Norm(a.row), a.row[2] / Norm(a.row)};
  a.col = {a.col[0] / Norm(a.col), a.col[1] / Norm(a.col), a.col[2] / Norm(a.col)};
  a.normal = Cross(a.row, a.col);
  if (Norm(a.normal) < 0.5) {
    return absl::InvalidArgumentError(absl::StrCat(FileOf(a, s0), ": row and column directions are parallel"));
  }
  a.normal = {a.normal[0] / Norm(a.normal), a.normal[1] / Norm(a.normal), a.normal[2] / Norm(a.normal)};
  return absl::OkStatus();
}

// Each slice's position along the normal; where a series lacks positions, the slices are
// stacked by instance number at the spacing hint.
std::vector<double> PositionsAlongNormal(Assembly& a) {
  std::vector<SliceRecord>& S = a.slices;
  const bool have_positions = std::all_of(S.begin(), S.end(), [](const SliceRecord& s) { return s.position.has_value(); });
  std::vector<double> dpos(S.size());
  if (have_positions) {
    for (size_t i = 0; i < S.size(); ++i) dpos[i] = Dot(*S[i].position, a.normal);
    return dpos;
  }
  const double gap = S[0].slice_spacing_hint > 0 ? S[0].slice_spacing_hint : 1.0;
  std::vector<size_t> order(S.size());
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(), [&](size_t x, size_t y) {
    return S[x].keys[SliceRecord::kInstanceNumber] < S[y].keys[SliceRecord::kInstanceNumber];
  });
  for (size_t r = 0; r < order.size(); ++r) {
    dpos[order[r]] = gap * static_cast<double>(r);
    S[order[r]].position = Add({0, 0, 0}, a.normal, dpos[order[r]]);
  }
  return dpos;
}

// Step 3a: slices at equal positions (within kSamePosition) form one z; every z holds the
// same number of images, one per time point.
absl::StatusOr<std::vector<std::vector<size_t>>> GroupPositions(const Assembly& a, const std::vector<double>& dpos) {
  const std::vector<SliceRecord>& S = a.slices;
  std::vector<size_t> order(S.size());
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(), [&](size_t x, size_t y) { return dpos[x] < dpos[y]; });
  std::vector<std::vector<size_t>> positions;
  constexpr double kSamePosition = 0.01;  // mm; DS values carry at least 3 decimals
  for (size_t idx : order) {
    if (positions.empty() || dpos[idx] - dpos[positions.back().front()] > kSamePosition) positions.emplace_back();
    positions.back().push_back(idx);
  }
  const size_t nt = positions.front().size();
  for (const auto& p : positions) {
    if (p.size() != nt) {
      const auto& fewer = p.size() < nt ? p : positions.front();
      return absl::InvalidArgumentError(absl::StrCat(
          "inconsistent time series: slice position ", absl::StrFormat("%.3f", dpos[p.front()]), " mm has ",
          p.size(), " images but position ", absl::StrFormat("%.3f", dpos[positions.front().front()]),
          " mm has ", nt, " (a missing or extra file near ", FileOf(a, S[fewer.front()]), ")"));
    }
  }
  return positions;
}

// Step 3b: the images at one position in time order, by the time keys present on every
// slice and not constant; then the (t, z) table of the stack.
absl::Status OrderTimePoints(Assembly& a, std::vector<std::vector<size_t>>& positions, const std::vector<double>& dpos) {
  std::vector<SliceRecord>& S = a.slices;
  const size_t nt = positions.front().size();
  std::vector<int> keys;
  std::map<std::string, double> label_rank;
  for (const SliceRecord& s : S) label_rank[s.label] = 0;
  {
    double r = 0;
    for (auto& [label, rank] : label_rank) rank = r++;
    for (SliceRecord& s : S) s.keys[SliceRecord::kLabel] = label_rank.size() > 1 ? label_rank[s.label] : std::nan("");
  }
  for (int k = 0; k < SliceRecord::kNumTimeKeys; ++k) {
    bool all = true, varies = false;
    for (const SliceRecord& s : S) {
      if (std::isnan(s.keys[k])) { all = false; break; }
      if (s.keys[k] != S[0].keys[k]) varies = true;
    }
    if (all && varies) keys.push_back(k);
  }
  auto time_less = [&](size_t x, size_t y) {
    for (int k : keys) {
      if (S[x].keys[k] != S[y].keys[k]) return S[x].keys[k] < S[y].keys[k];
    }
    return S[x].file != S[y].file ? a.files[S[x].file] < a.files[S[y].file] : S[x].frame < S[y].frame;
  };
  for (auto& p : positions) std::stable_sort(p.begin(), p.end(), time_less);
  if (nt > 1) {
    // Two images at one position that no key tells apart are duplicates, not time points.
    for (const auto& p : positions) {
      for (size_t i = 1; i < p.size(); ++i) {
        if (!time_less(p[i - 1], p[i]) && !keys.empty()) {
          return absl::InvalidArgumentError(absl::StrCat("duplicate images at one position and time: ",
                                                         FileOf(a, S[p[i - 1]]), " and ", FileOf(a, S[p[i]])));
        }
      }
    }
  }
  a.nz = static_cast<int64_t>(positions.size());
  a.nt = static_cast<int64_t>(nt);
  a.slice_at.resize(a.nz * a.nt);
  for (int64_t z = 0; z < a.nz; ++z) {
    a.d.push_back(dpos[positions[z].front()]);
    for (int64_t t = 0; t < a.nt; ++t) a.slice_at[t * a.nz + z] = positions[z][t];
  }
  return absl::OkStatus();
}

// What step 4 finds of the stack's geometry.
struct StackGeometry {
  AcquisitionGeometry geo;
  double median_gap = 1.0;
  std::vector<Vec3> origins;  // per z, of its first image
};

// Step 4: gaps (a missing slice is refused), gantry tilt, and whether the stack is regular
// (irregular ones are refused unless resampling is allowed).
absl::StatusOr<StackGeometry> MeasureStack(const Assembly& a, const std::vector<std::vector<size_t>>& positions,
                                           const DicomReadOptions& options) {
  const std::vector<SliceRecord>& S = a.slices;
  const SliceRecord& s0 = S[0];
  StackGeometry sg;
  AcquisitionGeometry& geo = sg.geo;
  geo.slices = a.nz;
  std::vector<double> gaps;
  for (size_t i = 1; i < a.d.size(); ++i) gaps.push_back(a.d[i] - a.d[i - 1]);
  sg.median_gap = s0.slice_spacing_hint > 0 ? s0.slice_spacing_hint : 1.0;
  if (!gaps.empty()) {
    std::vector<double> g = gaps;
    std::nth_element(g.begin(), g.begin() + g.size() / 2, g.end());
    sg.median_gap = g[g.size() / 2];
    geo.min_gap_mm = *std::min_element(gaps.begin(), gaps.end());
    geo.max_gap_mm = *std::max_element(gaps.begin(), gaps.end());
  }
  const double median_gap = sg.median_gap;
  const double gap_tol = std::max(0.01, 0.01 * median_gap);
  bool gaps_regular = true;
  for (size_t i = 0; i < gaps.size(); ++i) {
    const double ratio = gaps[i] / median_gap;
    const double k = std::round(ratio);
    if (k >= 2 && std::abs(ratio - k) < 0.05) {
      return absl::InvalidArgumentError(absl::StrFormat(
          "missing slice: the gap of %.3f mm between %s and %s is %d times the slice spacing of %.3f mm",
          gaps[i], FileOf(a, S[positions[i].front()]), FileOf(a, S[positions[i + 1].front()]),
          static_cast<int>(k), median_gap));
    }
    if (std::abs(gaps[i] - median_gap) > gap_tol) gaps_regular = false;
  }
  sg.origins.resize(a.nz);
  for (int64_t z = 0; z < a.nz; ++z) sg.origins[z] = *S[positions[z].front()].position;
  double in_plane_shift = 0;  // of the last slice relative to the first, in pixels
  if (a.nz > 1) {
    const Vec3 disp = Add(sg.origins.back(), sg.origins.front(), -1.0);
    const double along = Dot(disp, a.normal);
    const Vec3 perp = Add(disp, a.normal, -along);
    in_plane_shift = std::hypot(Dot(perp, a.row) / s0.col_spacing, Dot(perp, a.col) / s0.row_spacing);
    geo.gantry_tilt_deg = std::atan2(Norm(perp), std::abs(along)) * 180.0 / M_PI;
  }
  const bool tilted = in_plane_shift > 0.1;  // a tenth of a pixel over the whole stack
  if (!tilted) geo.gantry_tilt_deg = 0;
  geo.regular = gaps_regular && !tilted;
  if (!geo.regular && options.irregular == IrregularGeometry::kRefuse) {
    return absl::InvalidArgumentError(absl::StrFormat(
        "%s: slices are not on a regular grid (gaps %.3f..%.3f mm, tilt %.2f deg); resampling was not allowed",
        a.files[s0.file], geo.min_gap_mm, geo.max_gap_mm, geo.gantry_tilt_deg));
  }
  return sg;
}

// Voxel type: rescale varying between slices -> f32 of rescaled values.
absl::Status ChooseVoxelType(Assembly& a) {
  const SliceRecord& s0 = a.slices[0];
  for (const SliceRecord& s : a.slices) {
    if (std::abs(s.slope - s0.slope) > 1e-9 * std::abs(s0.slope) || std::abs(s.intercept - s0.intercept) > 1e-9) {
      a.rescale_varies = true;
      break;
    }
  }
  const PixelLayout& l0 = s0.layout;
  if (a.rescale_varies || l0.bits_stored > 16) a.type = VoxelType::kF32;
  else if (l0.is_signed) a.type = VoxelType::kI16;
  else if (l0.bits_stored <= 8) a.type = VoxelType::kU8;
  else a.type = VoxelType::kU16;
  if (l0.bits_stored > 24 && a.type == VoxelType::kF32) {
    return absl::UnimplementedError(absl::StrCat(FileOf(a, s0), ": ", l0.bits_stored,
                                                 "-bit pixels cannot be held exactly"));
  }
  return absl::OkStatus();
}

// The study's header: rescale, identity, geometry and frame times (no voxels yet).
absl::StatusOr<Study> CreateStudy(const Assembly& a, StackGeometry& sg, const DicomReadOptions& options) {
  const std::vector<SliceRecord>& S = a.slices;
  const SliceRecord& s0 = S[0];
  const PixelLayout& l0 = s0.layout;
  VOXCAST_RETURN_IF_ERROR(CheckStudyBytes(options.policy,
                                          static_cast<double>(l0.cols) * l0.rows * static_cast<double>(a.nz) *
                                              static_cast<double>(a.nt) * static_cast<double>(VoxelSize(a.type)),
                                          FileOf(a, s0)));
  // Every (t, z) cell is one slice written whole in step 5, so no voxel needs zeroing first.
  VOXCAST_ASSIGN_OR_RETURN(Study study, Study::CreateUninitialized(Dims{l0.cols, l0.rows, a.nz, a.nt}, a.type));
  study.bits_stored = a.rescale_varies ? 32 : l0.bits_stored;
  study.rescale_slope = a.rescale_varies ? 1.0 : s0.slope;
  study.rescale_intercept = a.rescale_varies ? 0.0 : s0.intercept;
  CopyIdentity(s0, study);
  study.source_format = "dicom";
  study.origin = sg.origins.front();
  // Distances computed from positions carry the DS strings' rounding (0.99999999999994 for
  // 1 mm); a micrometre is far below any scanner's precision.
  auto micrometres = [](double mm) { return std::round(mm * 1e6) / 1e6; };
  study.spacing = {s0.col_spacing, s0.row_spacing,
                   a.nz > 1 ? micrometres((a.d.back() - a.d.front()) / static_cast<double>(a.nz - 1)) : sg.median_gap};
  sg.geo.min_gap_mm = micrometres(sg.geo.min_gap_mm);
  sg.geo.max_gap_mm = micrometres(sg.geo.max_gap_mm);
  for (int k = 0; k < 3; ++k) {
    study.direction[k] = a.row[k];
    study.direction[3 + k] = a.col[k];
    study.direction[6 + k] = a.normal[k];
  }
  // Frame times from the earliest image of each time point.
  std::vector<double> t0(a.nt, std::nan(""));
  for (int64_t t = 0; t < a.nt; ++t) {
    for (int64_t z = 0; z < a.nz; ++z) {
      const double ts = S[a.slice_at[t * a.nz + z]].time_s;
      if (!std::isnan(ts) && (std::isnan(t0[t]) || ts < t0[t])) t0[t] = ts;
    }
  }
  for (int64_t t = 0; t < a.nt; ++t) study.frame_times_s[t] = std::isnan(t0[t]) || std::isnan(t0[0]) ? 0.0 : t0[t] - t0[0];
  // Where the images carry no usable time (GE writes one AcquisitionTime for the whole
  // run), time points are one RepetitionTime apart.
  const bool times_flat = std::all_of(study.frame_times_s.begin(), study.frame_times_s.end(),
                                      [](double x) { return x == 0.0; });
  if (a.nt > 1 && times_flat && std::isfinite(s0.repetition_time_ms) && s0.repetition_time_ms > 0) {
    for (int64_t t = 0; t < a.nt; ++t) study.frame_times_s[t] = t * s0.repetition_time_ms / 1000.0;
  }
  return study;
}

absl::StatusOr<Study> Assemble(std::vector<std::string> files, std::vector<SliceRecord> all,
                               const DicomReadOptions& options) {
  Assembly a;
  VOXCAST_RETURN_IF_ERROR(ChooseSeries(std::move(files), std::move(all), options, a));  // 2.
  VOXCAST_RETURN_IF_ERROR(CheckSlicesAgree(a));
  const std::vector<double> dpos = PositionsAlongNormal(a);
  VOXCAST_ASSIGN_OR_RETURN(auto positions, GroupPositions(a, dpos));  // 3.
  VOXCAST_RETURN_IF_ERROR(OrderTimePoints(a, positions, dpos));
  VOXCAST_ASSIGN_OR_RETURN(StackGeometry sg, MeasureStack(a, positions, options));  // 4.
  VOXCAST_RETURN_IF_ERROR(ChooseVoxelType(a));
  VOXCAST_ASSIGN_OR_RETURN(Study study, CreateStudy(a, sg, options));

  // 5. Pixels, file by file.
  const std::vector<SliceRecord>& S = a.slices;
  std::map<int, std::vector<std::pair<size_t, size_t>>> by_file;  // file -> (slice, cell)
  for (size_t cell = 0; cell < a.slice_at.size(); ++cell) by_file[S[a.slice_at[cell]].file].emplace_back(a.slice_at[cell], cell);
  for (const auto& [fi, targets] : by_file) VOXCAST_RETURN_IF_ERROR(ReadFilePixels(a, fi, targets, study));

  const AcquisitionGeometry& geo = sg.geo;
  study.acquisition = geo;
  if (!geo.regular && options.irregular == IrregularGeometry::kResample) {
    const double step = std::max(geo.min_gap_mm, 0.5 * sg.median_gap);
    VOXCAST_ASSIGN_OR_RETURN(Study resampled, ResampleRegular(study, a, sg.origins, step));
    CopyIdentity(study, resampled);
    resampled.source_format = study.source_format;
    resampled.frame_times_s = study.frame_times_s;
    resampled.acquisition = geo;
    resampled.acquisition.resampled = true;
    return resampled;
  }
  return study;
}

bool IsDicomdir(const std::string& path) {
  const size_t slash = path.find_last_of('/');
  return absl::AsciiStrToUpper(slash == std::string::npos ? path : path.substr(slash + 1)) == "DICOMDIR";
}

}  // namespace

absl::StatusOr<IrregularGeometry> ParseIrregularGeometry(absl::string_view name) {
  if (name == "resample") return IrregularGeometry::kResample;
  if (name == "acquired") return IrregularGeometry::kAcquired;
  if (name == "refuse") return IrregularGeometry::kRefuse;
  return absl::InvalidArgumentError(absl::StrCat("--geometry '", name, "': use resample, acquired or refuse"));
}

bool LooksLikeDicomFile(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  char buf[132];
  if (!f.read(buf, sizeof(buf))) return false;
  return std::memcmp(buf + 128, "DICM", 4) == 0;
}

absl::StatusOr<Study> ReadDicomFiles(const std::vector<std::string>& files, const DicomReadOptions& options) {
  InitDcmtkOnce();
  if (files.empty()) return absl::InvalidArgumentError("no DICOM files given");
  std::vector<SliceRecord> slices;
  std::vector<std::string> resolved;
  for (const std::string& f : files) {
    VOXCAST_ASSIGN_OR_RETURN(std::string r, ResolveAllowed(options.policy, f, f));
    resolved.push_back(std::move(r));
  }
  for (size_t i = 0; i < resolved.size(); ++i) {
    VOXCAST_RETURN_IF_ERROR(ScanFile(resolved[i], static_cast<int>(i), slices, options.policy));
  }
  return Assemble(resolved, std::move(slices), options);
}

absl::StatusOr<Study> ReadDicomFolder(const std::string& folder, const DicomReadOptions& options) {
  InitDcmtkOnce();
  std::vector<std::string> candidates;
  std::error_code ec;
  for (auto it = std::filesystem::recursive_directory_iterator(folder, ec);
       !ec && it != std::filesystem::recursive_directory_iterator(); it.increment(ec)) {
    if (it->is_regular_file(ec) && !IsDicomdir(it->path().string())) candidates.push_back(it->path().string());
  }
  if (ec) return absl::NotFoundError(absl::StrCat(folder, ": cannot list folder (", ec.message(), ")"));
  std::sort(candidates.begin(), candidates.end());
  std::vector<std::string> files;
  std::vector<SliceRecord> slices;
  std::string first_skip;
  for (const std::string& candidate : candidates) {
    // A link out of the ingest roots is refused, not skipped: skipping could drop a slice.
    VOXCAST_ASSIGN_OR_RETURN(const std::string path, ResolveAllowed(options.policy, candidate, candidate));
    const bool dicm = LooksLikeDicomFile(path);
    const bool dcm_name = absl::EndsWithIgnoreCase(path, ".dcm") || absl::EndsWithIgnoreCase(path, ".ima");
    std::vector<SliceRecord> found;
    bool parsed = false;
    absl::Status s = ScanFile(path, static_cast<int>(files.size()), found, options.policy, &parsed);
    if (!s.ok()) {
      // Skipped: files that are not DICOM at all (a README, a licence) and DICOM objects
      // without pixels (SR, PR, KO). Any other failure of a DICOM image is an error: leaving
      // it out would silently drop a slice.
      const bool not_dicom = !dicm && !dcm_name && !parsed;
      if (!not_dicom && !absl::IsNotFound(s)) return s;
      if (first_skip.empty()) first_skip = std::string(s.message());
      continue;
    }
    files.push_back(path);
    for (auto& r : found) slices.push_back(std::move(r));
  }
  if (slices.empty()) {
    return absl::InvalidArgumentError(absl::StrCat(folder, ": no DICOM images found",
                                                   first_skip.empty() ? "" : absl::StrCat(" (", first_skip, ")")));
  }
  return Assemble(files, std::move(slices), options);
}

}  // namespace voxcast
