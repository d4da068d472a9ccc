#include "tests/testing/dicom_writer.h"

#include <openjpeg.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <memory>
#include <mutex>
#include <utility>

#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "dcmtk/config/osconfig.h"
#include "dcmtk/dcmdata/dcdeftag.h"
#include "dcmtk/dcmdata/dcfilefo.h"
#include "dcmtk/dcmdata/dcpixel.h"
#include "dcmtk/dcmdata/dcpixseq.h"
#include "dcmtk/dcmdata/dcpxitem.h"
#include "dcmtk/dcmdata/dcrleerg.h"
#include "dcmtk/dcmdata/dcrlerp.h"
#include "dcmtk/dcmdata/dcuid.h"
#include "dcmtk/dcmjpeg/djencode.h"
#include "dcmtk/dcmjpeg/djrplol.h"
#include "dcmtk/dcmjpls/djencode.h"
#include "dcmtk/dcmjpls/djrparam.h"
#include "dcmtk/oflog/oflog.h"

namespace voxcast::testing {
namespace {

void InitEncodersOnce() {
  static std::once_flag once;
  std::call_once(once, [] {
    OFLog::configure(OFLogger::FATAL_LOG_LEVEL);
    DJEncoderRegistration::registerCodecs();
    DJLSEncoderRegistration::registerCodecs();
    DcmRLEEncoderRegistration::registerCodecs();
  });
}

std::string Ds(const double* v, int n) {
  std::string s;
  for (int i = 0; i < n; ++i) absl::StrAppendFormat(&s, "%s%.6f", i ? "\\" : "", v[i]);
  return s;
}

std::string NewUid() {
  char buf[100];
  dcmGenerateUniqueIdentifier(buf, SITE_INSTANCE_UID_ROOT);
  return buf;
}

absl::Status Check(OFCondition c, const std::string& what) {
  if (c.good()) return absl::OkStatus();
  return absl::InternalError(absl::StrCat(what, ": ", c.text()));
}

// The stored words of `values` under the slice's bit layout.
template <typename Word>
std::vector<Word> Words(const SyntheticSlice& s, const std::vector<int32_t>& values) {
  const int high_bit = s.high_bit < 0 ? s.bits_stored - 1 : s.high_bit;
  const int shift = high_bit + 1 - s.bits_stored;
  const uint64_t mask = (uint64_t{1} << s.bits_stored) - 1;
  const uint64_t above = ~((uint64_t{1} << (high_bit + 1)) - 1);
  std::vector<Word> out(values.size());
  for (size_t i = 0; i < values.size(); ++i) {
    const uint64_t v = (static_cast<uint64_t>(static_cast<int64_t>(values[i])) & mask) << shift;
    out[i] = static_cast<Word>(v | (s.garbage_above_stored & above));
  }
  return out;
}

absl::Status PutCommon(DcmDataset* ds, const SyntheticSlice& s, const char* sop_class) {
  ds->putAndInsertString(DCM_SOPClassUID, sop_class);
  ds->putAndInsertString(DCM_SOPInstanceUID, NewUid().c_str());
  ds->putAndInsertString(DCM_StudyInstanceUID, s.study_uid.c_str());
  ds->putAndInsertString(DCM_SeriesInstanceUID, s.series_uid.c_str());
  ds->putAndInsertString(DCM_Modality, s.modality.c_str());
  for (const auto& [tag, value] :
       {std::pair<DcmTagKey, const std::string&>{DCM_SpecificCharacterSet, s.character_set}, {DCM_PatientID, s.patient_id},
        {DCM_PatientName, s.patient_name}, {DCM_StudyDate, s.study_date}, {DCM_StudyTime, s.study_time},
        {DCM_StudyDescription, s.study_description}, {DCM_SeriesDescription, s.series_description},
        {DCM_BodyPartExamined, s.body_part}, {DCM_AccessionNumber, s.accession_number}}) {
    if (!value.empty()) ds->putAndInsertString(tag, value.c_str());
  }
  ds->putAndInsertString(DCM_ImageType, s.image_type.c_str());
  ds->putAndInsertUint16(DCM_Rows, static_cast<Uint16>(s.rows));
  ds->putAndInsertUint16(DCM_Columns, static_cast<Uint16>(s.cols));
  ds->putAndInsertUint16(DCM_SamplesPerPixel, static_cast<Uint16>(s.samples_per_pixel));
  ds->putAndInsertString(DCM_PhotometricInterpretation, s.samples_per_pixel == 3 ? "RGB" : "MONOCHROME2");
  if (s.samples_per_pixel == 3) ds->putAndInsertUint16(DCM_PlanarConfiguration, 0);
  ds->putAndInsertUint16(DCM_BitsAllocated, static_cast<Uint16>(s.bits_allocated));
  ds->putAndInsertUint16(DCM_BitsStored, static_cast<Uint16>(s.bits_stored));
  ds->putAndInsertUint16(DCM_HighBit, static_cast<Uint16>(s.high_bit < 0 ? s.bits_stored - 1 : s.high_bit));
  ds->putAndInsertUint16(DCM_PixelRepresentation, s.is_signed ? 1 : 0);
  if (s.write_rescale) {
    ds->putAndInsertString(DCM_RescaleSlope, absl::StrFormat("%.10g", s.slope).c_str());
    ds->putAndInsertString(DCM_RescaleIntercept, absl::StrFormat("%.10g", s.intercept).c_str());
  }
  ds->putAndInsertString(DCM_SliceThickness, absl::StrFormat("%.6f", s.slice_thickness).c_str());
  if (s.repetition_time_ms) ds->putAndInsertString(DCM_RepetitionTime, absl::StrFormat("%.3f", *s.repetition_time_ms).c_str());
  if (s.gantry_tilt) ds->putAndInsertString(DCM_GantryDetectorTilt, absl::StrFormat("%.4f", *s.gantry_tilt).c_str());
  if (s.instance_number) ds->putAndInsertString(DCM_InstanceNumber, absl::StrCat(*s.instance_number).c_str());
  if (s.acquisition_number) ds->putAndInsertString(DCM_AcquisitionNumber, absl::StrCat(*s.acquisition_number).c_str());
  if (s.temporal_position) ds->putAndInsertString(DCM_TemporalPositionIdentifier, absl::StrCat(*s.temporal_position).c_str());
  if (s.acquisition_time) ds->putAndInsertString(DCM_AcquisitionTime, s.acquisition_time->c_str());
  if (s.philips_label) {
    ds->putAndInsertString(DcmTag(0x2005, 0x0014, EVR_LO), "Philips MR Imaging DD 005");
    ds->putAndInsertString(DcmTag(0x2005, 0x1429, EVR_CS), s.philips_label->c_str());
  }
  return absl::OkStatus();
}

absl::Status PutPixels(DcmDataset* ds, const SyntheticSlice& s, const std::vector<int32_t>& values) {
  if (s.bits_allocated == 8) {
    auto w = Words<Uint8>(s, values);
    return Check(ds->putAndInsertUint8Array(DCM_PixelData, w.data(), w.size()), "pixel data");
  }
  auto w = Words<Uint16>(s, values);
  return Check(ds->putAndInsertUint16Array(DCM_PixelData, w.data(), w.size()), "pixel data");
}

// --- JPEG 2000 (lossless 5/3) through OpenJPEG, into memory ---------------------------
struct OutStream {
  std::vector<uint8_t> bytes;
  size_t pos = 0;
};
OPJ_SIZE_T WriteFn(void* buf, OPJ_SIZE_T n, void* user) {
  auto* o = static_cast<OutStream*>(user);
  if (o->pos + n > o->bytes.size()) o->bytes.resize(o->pos + n);
  std::memcpy(o->bytes.data() + o->pos, buf, n);
  o->pos += n;
  return n;
}
OPJ_OFF_T SkipFn(OPJ_OFF_T n, void* user) {
  auto* o = static_cast<OutStream*>(user);
  o->pos += n;
  if (o->pos > o->bytes.size()) o->bytes.resize(o->pos);
  return n;
}
OPJ_BOOL SeekFn(OPJ_OFF_T to, void* user) {
  static_cast<OutStream*>(user)->pos = static_cast<size_t>(to);
  return OPJ_TRUE;
}

absl::StatusOr<std::vector<uint8_t>> EncodeJ2k(const SyntheticSlice& s) {
  opj_image_cmptparm_t cp{};
  cp.dx = cp.dy = 1;
  cp.w = s.cols;
  cp.h = s.rows;
  cp.prec = s.bits_stored;
  cp.sgnd = s.is_signed ? 1 : 0;
  std::unique_ptr<opj_image_t, void (*)(opj_image_t*)> image(opj_image_create(1, &cp, OPJ_CLRSPC_GRAY),
                                                            opj_image_destroy);
  image->x0 = image->y0 = 0;
  image->x1 = s.cols;
  image->y1 = s.rows;
  for (size_t i = 0; i < s.pixels.size(); ++i) image->comps[0].data[i] = s.pixels[i];
  opj_cparameters_t p;
  opj_set_default_encoder_parameters(&p);
  p.tcp_numlayers = 1;
  p.tcp_rates[0] = 0;  // lossless
  p.cp_disto_alloc = 1;
  p.irreversible = 0;
  int levels = 1;
  while ((2 << levels) <= std::min(s.rows, s.cols) && levels < 6) ++levels;
  p.numresolution = levels;
  std::unique_ptr<opj_codec_t, void (*)(opj_codec_t*)> codec(opj_create_compress(OPJ_CODEC_J2K), opj_destroy_codec);
  if (!opj_setup_encoder(codec.get(), &p, image.get())) return absl::InternalError("opj_setup_encoder");
  OutStream out;
  std::unique_ptr<opj_stream_t, void (*)(opj_stream_t*)> stream(opj_stream_create(1 << 16, OPJ_FALSE), opj_stream_destroy);
  opj_stream_set_user_data(stream.get(), &out, nullptr);
  opj_stream_set_write_function(stream.get(), WriteFn);
  opj_stream_set_skip_function(stream.get(), SkipFn);
  opj_stream_set_seek_function(stream.get(), SeekFn);
  if (!opj_start_compress(codec.get(), image.get(), stream.get()) || !opj_encode(codec.get(), stream.get()) ||
      !opj_end_compress(codec.get(), stream.get())) {
    return absl::InternalError("JPEG 2000 encoding failed");
  }
  return out.bytes;
}

absl::Status Save(DcmFileFormat& ff, TransferSyntax syntax, const std::string& path) {
  InitEncodersOnce();
  DcmDataset* ds = ff.getDataset();
  E_TransferSyntax xfer = EXS_LittleEndianExplicit;
  OFCondition c = EC_Normal;
  switch (syntax) {
    case TransferSyntax::kExplicitLE: break;
    case TransferSyntax::kImplicitLE: xfer = EXS_LittleEndianImplicit; break;
    case TransferSyntax::kExplicitBE: xfer = EXS_BigEndianExplicit; break;
    case TransferSyntax::kDeflatedLE: xfer = EXS_DeflatedLittleEndianExplicit; break;
    case TransferSyntax::kJpegLsLossless: {
      xfer = EXS_JPEGLSLossless;
      DJLSRepresentationParameter p(0, OFTrue);
      c = ds->chooseRepresentation(xfer, &p);
      break;
    }
    case TransferSyntax::kRle: {
      xfer = EXS_RLELossless;
      DcmRLERepresentationParameter p;
      c = ds->chooseRepresentation(xfer, &p);
      break;
    }
    case TransferSyntax::kJpeg2000Lossless:
      xfer = EXS_JPEG2000LosslessOnly;  // pixel data already encapsulated by the caller
      break;
    case TransferSyntax::kJpegLossless: {
      xfer = EXS_JPEGProcess14SV1;
      DJ_RPLossless p(1, 0);
      c = ds->chooseRepresentation(xfer, &p);
      break;
    }
  }
  if (c.bad() || !ds->canWriteXfer(xfer)) {
    return absl::InternalError(absl::StrCat(path, ": cannot encode (", c.text(), ")"));
  }
  return Check(ff.saveFile(path.c_str(), xfer), path);
}

}  // namespace

absl::Status WriteDicomSlice(const SyntheticSlice& s, const std::string& path) {
  DcmFileFormat ff;
  DcmDataset* ds = ff.getDataset();
  if (auto st = PutCommon(ds, s, s.modality == "MR" ? UID_MRImageStorage : UID_CTImageStorage); !st.ok()) return st;
  if (s.write_position) ds->putAndInsertString(DCM_ImagePositionPatient, Ds(s.position.data(), 3).c_str());
  ds->putAndInsertString(DCM_ImageOrientationPatient, Ds(s.orientation.data(), 6).c_str());
  const double ps[2] = {s.row_spacing, s.col_spacing};
  ds->putAndInsertString(DCM_PixelSpacing, Ds(ps, 2).c_str());
  if (s.syntax == TransferSyntax::kJpeg2000Lossless) {
    auto j2k = EncodeJ2k(s);
    if (!j2k.ok()) return j2k.status();
    if (j2k->size() % 2) j2k->push_back(0);  // fragments have even length
    auto* seq = new DcmPixelSequence(DCM_PixelSequenceTag);
    seq->insert(new DcmPixelItem(DCM_PixelItemTag));  // empty basic offset table
    // Two fragments for one frame, as some encoders write: the reader must join them.
    const size_t half = (j2k->size() / 4) * 2;
    const std::pair<size_t, size_t> parts[] = {{0, half}, {half, j2k->size()}};
    for (auto [from, to] : parts) {
      auto* item = new DcmPixelItem(DCM_PixelItemTag);
      item->putUint8Array(j2k->data() + from, static_cast<Uint32>(to - from));
      seq->insert(item);
    }
    auto* pd = new DcmPixelData(DCM_PixelData);
    pd->putOriginalRepresentation(EXS_JPEG2000LosslessOnly, nullptr, seq);
    ds->insert(pd, OFTrue);
  } else if (auto st = PutPixels(ds, s, s.pixels); !st.ok()) {
    return st;
  }
  return Save(ff, s.syntax, path);
}

absl::Status WriteDicomWithoutPixels(const std::string& path) {
  DcmFileFormat ff;
  DcmDataset* ds = ff.getDataset();
  ds->putAndInsertString(DCM_SOPClassUID, UID_BasicTextSRStorage);
  ds->putAndInsertString(DCM_SOPInstanceUID, NewUid().c_str());
  ds->putAndInsertString(DCM_Modality, "SR");
  ds->putAndInsertString(DCM_SeriesInstanceUID, SyntheticSlice().series_uid.c_str());
  return Check(ff.saveFile(path.c_str(), EXS_LittleEndianExplicit), path);
}

absl::Status WriteEnhancedMultiFrame(const std::vector<SyntheticSlice>& frames, const std::string& path) {
  if (frames.empty()) return absl::InvalidArgumentError("no frames");
  const SyntheticSlice& f0 = frames[0];
  DcmFileFormat ff;
  DcmDataset* ds = ff.getDataset();
  if (auto st = PutCommon(ds, f0, UID_EnhancedCTImageStorage); !st.ok()) return st;
  ds->putAndInsertString(DCM_NumberOfFrames, absl::StrCat(frames.size()).c_str());
  DcmItem* shared = nullptr;
  ds->findOrCreateSequenceItem(DCM_SharedFunctionalGroupsSequence, shared, 0);
  DcmItem* item = nullptr;
  shared->findOrCreateSequenceItem(DCM_PlaneOrientationSequence, item, 0);
  item->putAndInsertString(DCM_ImageOrientationPatient, Ds(f0.orientation.data(), 6).c_str());
  shared->findOrCreateSequenceItem(DCM_PixelMeasuresSequence, item, 0);
  const double ps[2] = {f0.row_spacing, f0.col_spacing};
  item->putAndInsertString(DCM_PixelSpacing, Ds(ps, 2).c_str());
  item->putAndInsertString(DCM_SliceThickness, absl::StrFormat("%.6f", f0.slice_thickness).c_str());
  std::vector<int32_t> all;
  for (size_t f = 0; f < frames.size(); ++f) {
    DcmItem* per = nullptr;
    ds->findOrCreateSequenceItem(DCM_PerFrameFunctionalGroupsSequence, per, static_cast<long>(f));
    per->findOrCreateSequenceItem(DCM_PlanePositionSequence, item, 0);
    item->putAndInsertString(DCM_ImagePositionPatient, Ds(frames[f].position.data(), 3).c_str());
    per->findOrCreateSequenceItem(DCM_FrameContentSequence, item, 0);
    if (frames[f].temporal_position) {
      item->putAndInsertString(DCM_TemporalPositionIndex, absl::StrCat(*frames[f].temporal_position).c_str());
    }
    all.insert(all.end(), frames[f].pixels.begin(), frames[f].pixels.end());
  }
  if (auto st = PutPixels(ds, f0, all); !st.ok()) return st;
  return Save(ff, f0.syntax, path);
}

absl::Status WriteMosaic(const std::vector<SyntheticSlice>& tiles, double slice_spacing, const std::string& path) {
  if (tiles.empty()) return absl::InvalidArgumentError("no tiles");
  const SyntheticSlice& t0 = tiles[0];
  const int n = static_cast<int>(tiles.size());
  const int side = static_cast<int>(std::ceil(std::sqrt(static_cast<double>(n)) - 1e-9));
  SyntheticSlice m = t0;
  m.rows = t0.rows * side;
  m.cols = t0.cols * side;
  std::vector<int32_t> pixels(static_cast<size_t>(m.rows) * m.cols, 0);
  for (int k = 0; k < n; ++k) {
    const int r0 = (k / side) * t0.rows, c0 = (k % side) * t0.cols;
    for (int r = 0; r < t0.rows; ++r)
      for (int c = 0; c < t0.cols; ++c) pixels[(r0 + r) * m.cols + c0 + c] = tiles[k].pixels[r * t0.cols + c];
  }
  DcmFileFormat ff;
  DcmDataset* ds = ff.getDataset();
  if (auto st = PutCommon(ds, m, UID_MRImageStorage); !st.ok()) return st;
  ds->putAndInsertString(DCM_ImageType, "ORIGINAL\\PRIMARY\\M\\ND\\MOSAIC");
  ds->putAndInsertString(DCM_SpacingBetweenSlices, absl::StrFormat("%.6f", slice_spacing).c_str());
  ds->putAndInsertString(DcmTag(0x0019, 0x0010, EVR_LO), "SIEMENS MR HEADER");
  ds->putAndInsertUint16(DcmTag(0x0019, 0x100a, EVR_US), static_cast<Uint16>(n));
  // Siemens writes the position of the mosaic's own top-left pixel.
  const auto& o = t0.orientation;
  std::array<double, 3> p;
  for (int k = 0; k < 3; ++k) {
    p[k] = t0.position[k] - o[k] * t0.col_spacing * (m.cols - t0.cols) / 2.0 -
           o[3 + k] * t0.row_spacing * (m.rows - t0.rows) / 2.0;
  }
  ds->putAndInsertString(DCM_ImagePositionPatient, Ds(p.data(), 3).c_str());
  ds->putAndInsertString(DCM_ImageOrientationPatient, Ds(o.data(), 6).c_str());
  const double ps[2] = {t0.row_spacing, t0.col_spacing};
  ds->putAndInsertString(DCM_PixelSpacing, Ds(ps, 2).c_str());
  if (auto st = PutPixels(ds, m, pixels); !st.ok()) return st;
  return Save(ff, m.syntax, path);
}

}  // namespace voxcast::testing
