#include "server/pacs/dimse_client.h"

#include <algorithm>
#include <filesystem>
#include <memory>
#include <mutex>

#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "common/base/status_macros.h"
#include "dcmtk/config/osconfig.h"  // must come first of the DCMTK headers
#include "dcmtk/dcmdata/dcdeftag.h"
#include "dcmtk/dcmdata/dcuid.h"
#include "dcmtk/dcmnet/scu.h"
#include "dcmtk/oflog/oflog.h"

namespace voxcast {
namespace {

// PS3.7 C.4: 0x0000 success, 0xB000 warning (some sub-operations failed), 0xFF00/0xFF01
// pending, 0xFE00 cancelled, anything else failure.
constexpr Uint16 kStatusSuccess = 0x0000;
constexpr Uint16 kStatusWarning = 0xB000;

// Owns the responses DcmSCU hands back.
template <typename T>
struct Responses {
  OFList<T*> list;
  ~Responses() {
    for (T* r : list) delete r;
  }
};

// DcmSCU logs every association step to stderr at INFO; our statuses carry the causes, and
// the DICOM loader configures the same (common/volume/dicom.cc).
void QuietDcmtkOnce() {
  static std::once_flag once;
  std::call_once(once, [] { OFLog::configure(OFLogger::FATAL_LOG_LEVEL); });
}

class Association {
 public:
  Association(const std::string& host, int port, const std::string& called, const DimseOptions& o)
      : where_(absl::StrCat(called, "@", host, ":", port)), calling_(o.calling_aet), called_(called) {
    QuietDcmtkOnce();
    scu_.setAETitle(o.calling_aet.c_str());
    scu_.setPeerHostName(host.c_str());
    scu_.setPeerPort(static_cast<Uint16>(port));
    scu_.setPeerAETitle(called.c_str());
    scu_.setConnectionTimeout(o.connect_timeout_s);
    scu_.setACSETimeout(static_cast<Uint32>(o.acse_timeout_s));
    scu_.setDIMSETimeout(static_cast<Uint32>(o.dimse_timeout_s));
    scu_.setDIMSEBlockingMode(DIMSE_NONBLOCKING);  // so the DIMSE timeout applies
  }
  ~Association() {
    if (scu_.isConnected()) scu_.releaseAssociation();
  }

  DcmSCU& scu() { return scu_; }
  const std::string& where() const { return where_; }

  // What a failed DcmSCU call becomes, naming the peer and the step.
  absl::Status Error(const OFCondition& c, const char* step) const {
    absl::StatusCode code = absl::StatusCode::kUnavailable;  // connect, drop, abort
    if (c == DUL_ASSOCIATIONREJECTED) code = absl::StatusCode::kPermissionDenied;
    if (c == NET_EC_NoAcceptablePresentationContexts) code = absl::StatusCode::kFailedPrecondition;
    if (c == DIMSE_NODATAAVAILABLE || c == DUL_READTIMEOUT) code = absl::StatusCode::kDeadlineExceeded;
    return absl::Status(code, absl::StrCat("DICOM ", where_, ": ", step, ": ", c.text(),
                                           code == absl::StatusCode::kPermissionDenied
                                               ? absl::StrCat(" (does the PACS know the calling AE title ", calling_,
                                                              " and answer to ", called_, "?)")
                                               : ""));
  }

  absl::Status Connect(const char* what) {
    OFCondition c = scu_.initNetwork();
    if (c.bad()) return Error(c, "network setup");
    c = scu_.negotiateAssociation();
    if (c.bad()) return Error(c, what);
    return absl::OkStatus();
  }

 private:
  DcmSCU scu_;
  std::string where_, calling_, called_;
};

OFList<OFString> UncompressedSyntaxes() {
  OFList<OFString> ts;
  ts.push_back(UID_LittleEndianExplicitTransferSyntax);
  ts.push_back(UID_LittleEndianImplicitTransferSyntax);
  return ts;
}

std::string StringOf(DcmDataset* d, const DcmTagKey& tag) {
  OFString v;
  if (d != nullptr && d->findAndGetOFString(tag, v).good()) return v.c_str();
  return "";
}

}  // namespace

DimseClient::DimseClient(std::string host, int port, std::string called_aet, DimseOptions options)
    : host_(std::move(host)), port_(port), called_aet_(std::move(called_aet)), options_(std::move(options)) {}

absl::StatusOr<std::vector<PacsSeries>> DimseClient::FindSeries(const std::string& study_uid) const {
  VOXCAST_RETURN_IF_ERROR(CheckDicomUid(study_uid, "StudyInstanceUID"));
  Association a(host_, port_, called_aet_, options_);
  a.scu().addPresentationContext(UID_FINDStudyRootQueryRetrieveInformationModel, UncompressedSyntaxes());
  VOXCAST_RETURN_IF_ERROR(a.Connect("association for C-FIND"));
  const T_ASC_PresentationContextID pc = a.scu().findPresentationContextID(UID_FINDStudyRootQueryRetrieveInformationModel, "");
  if (pc == 0) {
    return absl::FailedPreconditionError(absl::StrCat("DICOM ", a.where(), ": C-FIND (Study Root) not accepted"));
  }
  DcmDataset query;
  query.putAndInsertOFStringArray(DCM_QueryRetrieveLevel, "SERIES");
  query.putAndInsertOFStringArray(DCM_StudyInstanceUID, study_uid.c_str());
  query.putAndInsertOFStringArray(DCM_SeriesInstanceUID, "");
  query.putAndInsertOFStringArray(DCM_Modality, "");
  query.putAndInsertOFStringArray(DCM_SeriesDescription, "");
  query.putAndInsertOFStringArray(DCM_NumberOfSeriesRelatedInstances, "");
  Responses<QRResponse> responses;
  OFCondition c = a.scu().sendFINDRequest(pc, &query, &responses.list);
  if (c.bad()) return a.Error(c, "C-FIND");
  std::vector<PacsSeries> out;
  for (QRResponse* r : responses.list) {
    if (r->m_status != 0xFF00 && r->m_status != 0xFF01) {  // the final response
      if (r->m_status != kStatusSuccess) {
        return absl::UnavailableError(absl::StrFormat("DICOM %s: C-FIND of study %s failed with status 0x%04X",
                                                      a.where(), study_uid, r->m_status));
      }
      continue;
    }
    PacsSeries s;
    s.series_uid = StringOf(r->m_dataset, DCM_SeriesInstanceUID);
    if (absl::Status ok = CheckDicomUid(s.series_uid, "SeriesInstanceUID"); !ok.ok()) {
      return absl::DataLossError(absl::StrCat("DICOM ", a.where(), ": C-FIND response: ", ok.message()));
    }
    s.modality = StringOf(r->m_dataset, DCM_Modality);
    s.description = StringOf(r->m_dataset, DCM_SeriesDescription);
    long n = -1;
    if (r->m_dataset != nullptr) {
      Sint32 v = 0;
      if (r->m_dataset->findAndGetSint32(DCM_NumberOfSeriesRelatedInstances, v).good()) n = v;
    }
    s.instances = n;
    out.push_back(std::move(s));
  }
  return out;
}

absl::StatusOr<int> DimseClient::GetSeries(const std::string& study_uid, const std::string& series_uid,
                                           const std::string& dir) const {
  VOXCAST_RETURN_IF_ERROR(CheckDicomUid(study_uid, "StudyInstanceUID"));
  if (!series_uid.empty()) VOXCAST_RETURN_IF_ERROR(CheckDicomUid(series_uid, "SeriesInstanceUID"));
  Association a(host_, port_, called_aet_, options_);
  DcmSCU& scu = a.scu();
  scu.addPresentationContext(UID_GETStudyRootQueryRetrieveInformationModel, UncompressedSyntaxes());
  // The instances come back as C-STORE requests on this association, so every storage class
  // is offered with us as SCP. 120 classes in DCMTK 3.6.7; an association holds at most 128
  // contexts (odd ids 1..255), one of which is the C-GET model.
  const int storage = std::min(numberOfDcmLongSCUStorageSOPClassUIDs, 127);
  for (int i = 0; i < storage; ++i) {
    scu.addPresentationContext(dcmLongSCUStorageSOPClassUIDs[i], UncompressedSyntaxes(), ASC_SC_ROLE_SCP);
  }
  scu.setStorageDir(dir.c_str());
  scu.setStorageMode(DCMSCU_STORAGE_DISK);
  VOXCAST_RETURN_IF_ERROR(a.Connect("association for C-GET"));
  const T_ASC_PresentationContextID pc = scu.findPresentationContextID(UID_GETStudyRootQueryRetrieveInformationModel, "");
  if (pc == 0) {
    return absl::FailedPreconditionError(absl::StrCat("DICOM ", a.where(), ": C-GET (Study Root) not accepted"));
  }
  DcmDataset query;
  query.putAndInsertOFStringArray(DCM_QueryRetrieveLevel, series_uid.empty() ? "STUDY" : "SERIES");
  query.putAndInsertOFStringArray(DCM_StudyInstanceUID, study_uid.c_str());
  if (!series_uid.empty()) query.putAndInsertOFStringArray(DCM_SeriesInstanceUID, series_uid.c_str());
  Responses<RetrieveResponse> responses;
  OFCondition c = scu.sendCGETRequest(pc, &query, &responses.list);
  const std::string what = series_uid.empty() ? absl::StrCat("study ", study_uid) : absl::StrCat("series ", series_uid);
  if (c.bad()) return a.Error(c, absl::StrCat("C-GET of ", what).c_str());
  if (responses.list.empty()) {
    return absl::DataLossError(absl::StrCat("DICOM ", a.where(), ": C-GET of ", what, ": no final response"));
  }
  const RetrieveResponse* last = responses.list.back();
  // Count what arrived rather than trusting the counters (optional in pending responses).
  int received = 0;
  std::error_code ec;
  for (auto it = std::filesystem::directory_iterator(dir, ec); !ec && it != std::filesystem::directory_iterator();
       it.increment(ec)) {
    received += it->is_regular_file(ec) ? 1 : 0;
  }
  if (last->m_status != kStatusSuccess && last->m_status != kStatusWarning) {
    return absl::UnavailableError(absl::StrFormat("DICOM %s: C-GET of %s failed with status 0x%04X (%d received, %d failed)",
                                                  a.where(), what, last->m_status, received, last->m_numberOfFailedSubops));
  }
  if (last->m_numberOfFailedSubops > 0 || last->m_status == kStatusWarning) {
    return absl::DataLossError(absl::StrFormat("DICOM %s: C-GET of %s: %d instances failed to arrive (%d received)",
                                               a.where(), what, last->m_numberOfFailedSubops, received));
  }
  return received;
}

}  // namespace voxcast
