#include "common/volume/volume_io.h"

#include <cstring>
#include <filesystem>
#include <fstream>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "common/volume/internal/text_header.h"
#include "common/volume/metaimage.h"
#include "common/volume/nifti.h"
#include "common/volume/nrrd.h"
#include "common/volume/numpy.h"

namespace voxcast {

absl::StatusOr<std::string> DetectFormat(const std::string& path) {
  std::error_code ec;
  const auto status = std::filesystem::status(path, ec);
  if (ec || !std::filesystem::exists(status)) {
    return absl::NotFoundError(absl::StrCat(path, ": no such file or folder"));
  }
  if (std::filesystem::is_directory(status)) return std::string("dicom");
  std::ifstream f(path, std::ios::binary);
  if (!f) return absl::PermissionDeniedError(absl::StrCat(path, ": cannot open"));
  char head[352] = {};
  f.read(head, sizeof(head));
  const std::streamsize n = f.gcount();
  if (n >= 132 && std::memcmp(head + 128, "DICM", 4) == 0) return std::string("dicom");
  if (n >= 7 && std::memcmp(head, "NRRD000", 7) == 0) return std::string("nrrd");
  if (n >= 6 && std::memcmp(head, "\x93NUMPY", 6) == 0) return std::string("numpy");
  // NIfTI-1: sizeof_hdr 348 and magic "n+1"/"ni1" at 344; NIfTI-2: 540 and "n+2"/"ni2" at 4.
  int32_t sizeof_hdr = 0;
  std::memcpy(&sizeof_hdr, head, 4);
  const int32_t swapped = static_cast<int32_t>(__builtin_bswap32(static_cast<uint32_t>(sizeof_hdr)));
  if (n >= 348 && (sizeof_hdr == 348 || swapped == 348)) return std::string("nifti");
  if (n >= 8 && (sizeof_hdr == 540 || swapped == 540) &&
      (std::memcmp(head + 4, "n+2", 3) == 0 || std::memcmp(head + 4, "ni2", 3) == 0)) {
    return std::string("nifti");
  }
  const std::string ext = internal::LowerExtension(path);
  if (absl::EndsWith(ext, ".nii.gz") || absl::EndsWith(ext, ".nii") || absl::EndsWith(ext, ".hdr") ||
      absl::EndsWith(ext, ".img") || absl::EndsWith(ext, ".img.gz")) {
    return std::string("nifti");
  }
  if (absl::EndsWith(ext, ".mhd") || absl::EndsWith(ext, ".mha")) return std::string("metaimage");
  if (absl::EndsWith(ext, ".nrrd") || absl::EndsWith(ext, ".nhdr")) return std::string("nrrd");
  if (absl::EndsWith(ext, ".npz") || absl::EndsWith(ext, ".npy")) return std::string("numpy");
  if (absl::EndsWith(ext, ".dcm") || absl::EndsWith(ext, ".ima")) return std::string("dicom");
  const std::string text(head, static_cast<size_t>(n));
  if (absl::StrContains(text, "NDims") && absl::StrContains(text, "DimSize")) return std::string("metaimage");
  return absl::InvalidArgumentError(absl::StrCat(path, ": unknown format (not DICOM, NIfTI, NRRD, MetaImage or NumPy)"));
}

namespace {

absl::StatusOr<Study> Validated(absl::StatusOr<Study> s, const std::string& what) {
  if (!s.ok()) return s;
  CleanIdentity(*s);
  VOXCAST_RETURN_IF_ERROR(ValidateStudy(*s, what));
  return s;
}

absl::StatusOr<Study> LoadUnchecked(const std::vector<std::string>& paths, const LoadOptions& options);

}  // namespace

absl::StatusOr<Study> LoadStudy(const std::vector<std::string>& paths, const LoadOptions& options) {
  if (paths.empty()) return absl::InvalidArgumentError("no input given");
  // Whatever the format, what comes out has a usable geometry and finite values.
  return Validated(LoadUnchecked(paths, options), paths[0]);
}

namespace {

absl::StatusOr<Study> LoadUnchecked(const std::vector<std::string>& paths, const LoadOptions& options) {
  DicomReadOptions dicom = options.dicom;
  dicom.policy = options.policy;
  if (paths.size() > 1) return ReadDicomFiles(paths, dicom);
  VOXCAST_ASSIGN_OR_RETURN(const std::string path, ResolveAllowed(options.policy, paths[0], paths[0]));
  auto format = DetectFormat(path);
  if (!format.ok()) return format.status();
  if (*format == "dicom") {
    if (std::filesystem::is_directory(path)) return ReadDicomFolder(path, dicom);
    return ReadDicomFiles({path}, dicom);
  }
  if (*format == "nifti") return ReadNifti(path, options.policy);
  if (*format == "nrrd") return ReadNrrd(path, options.policy);
  if (*format == "numpy") return ReadNumpy(path, options.policy);
  return ReadMetaImage(path, options.policy);
}

}  // namespace

absl::StatusOr<Study> LoadStudy(const std::string& path, const LoadOptions& options) {
  return LoadStudy(std::vector<std::string>{path}, options);
}

}  // namespace voxcast
