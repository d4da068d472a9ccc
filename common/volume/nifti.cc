#include "common/volume/nifti.h"

#include <nifti2_io.h>
#include <sys/stat.h>
#include <zlib.h>

#include <cstring>

#include <algorithm>
#include <cmath>
#include <memory>
#include <mutex>
#include <vector>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "common/volume/internal/raw_samples.h"

namespace voxcast {
namespace {

using internal::SampleType;

absl::StatusOr<SampleType> FromNiftiType(int datatype, const std::string& path) {
  switch (datatype) {
    case NIFTI_TYPE_UINT8: return SampleType::kU8;
    case NIFTI_TYPE_INT8: return SampleType::kI8;
    case NIFTI_TYPE_INT16: return SampleType::kI16;
    case NIFTI_TYPE_UINT16: return SampleType::kU16;
    case NIFTI_TYPE_INT32: return SampleType::kI32;
    case NIFTI_TYPE_UINT32: return SampleType::kU32;
    case NIFTI_TYPE_INT64: return SampleType::kI64;
    case NIFTI_TYPE_UINT64: return SampleType::kU64;
    case NIFTI_TYPE_FLOAT32: return SampleType::kF32;
    case NIFTI_TYPE_FLOAT64: return SampleType::kF64;
    default:
      return absl::UnimplementedError(absl::StrCat(path, ": NIfTI datatype ", datatype,
                                                   " (", nifti_datatype_string(datatype),
                                                   ") is not a supported scalar type"));
  }
}

// nifticlib prints its own complaints about a bad header to stderr before returning NULL,
// which would break the one-line error contract; the checks it makes are repeated here
// first, with messages of our own.
absl::Status PrevalidateHeader(const std::string& path) {
  if (absl::EndsWithIgnoreCase(path, ".img") || absl::EndsWithIgnoreCase(path, ".img.gz")) return absl::OkStatus();
  gzFile g = gzopen(path.c_str(), "rb");
  if (!g) return absl::NotFoundError(absl::StrCat(path, ": cannot open"));
  unsigned char h[540] = {};
  const int n = gzread(g, h, sizeof(h));
  gzclose(g);
  if (n < 348) return absl::DataLossError(absl::StrCat(path, ": NIfTI header truncated (", n < 0 ? 0 : n, " bytes)"));
  auto i32 = [&](int at, bool swap) {
    uint32_t v;
    std::memcpy(&v, h + at, 4);
    return static_cast<int32_t>(swap ? __builtin_bswap32(v) : v);
  };
  auto i16 = [&](int at, bool swap) {
    uint16_t v;
    std::memcpy(&v, h + at, 2);
    return static_cast<int16_t>(swap ? __builtin_bswap16(v) : v);
  };
  auto i64 = [&](int at, bool swap) {
    uint64_t v;
    std::memcpy(&v, h + at, 8);
    return static_cast<int64_t>(swap ? __builtin_bswap64(v) : v);
  };
  const int32_t raw = i32(0, false);
  const bool swap = raw != 348 && raw != 540;
  const int32_t size = i32(0, swap);
  int64_t dim[8];
  int datatype;
  bool is_nifti = true;  // false: an Analyze 7.5 header, which allows fewer datatypes
  if (size == 348) {
    is_nifti = (std::memcmp(h + 344, "n+1", 4) == 0 || std::memcmp(h + 344, "ni1", 4) == 0);
    for (int i = 0; i < 8; ++i) dim[i] = i16(40 + 2 * i, swap);
    datatype = i16(70, swap);
  } else if (size == 540) {
    if (n < 540) return absl::DataLossError(absl::StrCat(path, ": NIfTI-2 header truncated (", n, " bytes)"));
    for (int i = 0; i < 8; ++i) dim[i] = i64(16 + 8 * i, swap);
    datatype = i16(12, swap);
  } else {
    return absl::InvalidArgumentError(absl::StrCat(path, ": not a NIfTI file (header size ", raw, ")"));
  }
  if (dim[0] < 1 || dim[0] > 7) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": NIfTI dim[0] = ", dim[0], " (must be 1..7)"));
  }
  for (int i = 1; i <= dim[0]; ++i) {
    if (dim[i] < 1) return absl::InvalidArgumentError(absl::StrCat(path, ": NIfTI dim[", i, "] = ", dim[i]));
  }
  if (datatype == DT_UNKNOWN || !nifti_datatype_is_valid(datatype, is_nifti ? 1 : 0)) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": NIfTI datatype ", datatype, " is not valid"));
  }
  return absl::OkStatus();
}

struct NiftiFree {
  void operator()(nifti_image* nim) const { nifti_image_free(nim); }
};

// nifticlib keeps global state (debug level, error printing); serialise calls into it.
std::mutex& NiftiMutex() {
  static std::mutex m;
  return m;
}

// The gzip image of `iname` holds `offset` + `bytes` inflated bytes: checked by inflating it
// once into a scratch buffer, so a header declaring more than the file holds fails before
// nifticlib allocates the image.
absl::Status CheckGzipHolds(const char* iname, double offset, double bytes) {
  gzFile g = gzopen(iname, "rb");
  if (!g) return absl::NotFoundError(absl::StrCat(iname, ": cannot open NIfTI image file"));
  std::vector<char> scratch(1 << 20);
  double got = 0;
  const double need = offset + bytes;
  while (got < need) {
    const int n = gzread(g, scratch.data(), static_cast<unsigned>(std::min<double>(scratch.size(), need - got)));
    if (n <= 0) break;
    got += n;
  }
  int err = Z_OK;
  const char* msg = gzerror(g, &err);
  const std::string why = err != Z_OK && err != Z_BUF_ERROR && msg ? msg : "";
  gzclose(g);
  if (got < need) {
    return absl::DataLossError(absl::StrCat(iname, ": compressed image holds ", static_cast<uint64_t>(got),
                                            " bytes, the header needs ", static_cast<uint64_t>(need),
                                            why.empty() ? "" : absl::StrCat(" (", why, ")")));
  }
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<Study> ReadNifti(const std::string& path, const ReadPolicy& policy) {
  std::lock_guard<std::mutex> lock(NiftiMutex());
  nifti_set_debug_level(0);
  VOXCAST_RETURN_IF_ERROR(PrevalidateHeader(path));
  std::unique_ptr<nifti_image, NiftiFree> nim(nifti_image_read(path.c_str(), /*read_data=*/0));
  if (!nim) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": not a readable NIfTI-1/2 header"));
  }
  if (nim->ndim < 1 || nim->ndim > 4 || nim->nu > 1 || nim->nv > 1 || nim->nw > 1) {
    return absl::UnimplementedError(absl::StrCat(path, ": NIfTI with ", nim->ndim,
                                                 " dimensions (more than x, y, z, t) is not supported"));
  }
  const Dims dims{std::max<int64_t>(nim->nx, 1), std::max<int64_t>(nim->ny, 1),
                  std::max<int64_t>(nim->nz, 1), std::max<int64_t>(nim->nt, 1)};
  if (dims.x > (int64_t{1} << 31) || dims.y > (int64_t{1} << 31) || dims.z > (int64_t{1} << 31) ||
      dims.t > (int64_t{1} << 31)) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": NIfTI dims out of range"));
  }
  VOXCAST_ASSIGN_OR_RETURN(const SampleType type, FromNiftiType(nim->datatype, path));
  const double bytes = static_cast<double>(dims.VoxelsPerFrame()) * dims.t * internal::SampleSize(type);
  if (bytes > static_cast<double>(int64_t{1} << 36)) {
    return absl::ResourceExhaustedError(absl::StrCat(path, ": NIfTI image of ", bytes,
                                                     " bytes is too large"));
  }
  VOXCAST_RETURN_IF_ERROR(CheckStudyBytes(policy, internal::DecodedBytes(dims, type), path));
  // The image file beside a .hdr is found by nifticlib, by name: it must be as allowed as the
  // header (a symlink out of the ingest roots is refused).
  if (nim->iname && std::string(nim->iname) != path) {
    VOXCAST_RETURN_IF_ERROR(ResolveAllowed(policy, nim->iname, nim->iname).status());
  }
  if (nim->iname && nifti_is_gzfile(nim->iname) && bytes > static_cast<double>(internal::kVerifyBeforeAllocateBytes)) {
    VOXCAST_RETURN_IF_ERROR(CheckGzipHolds(nim->iname, static_cast<double>(nim->iname_offset), bytes));
  }
  // For an uncompressed file the size must cover the voxels before anything is allocated.
  if (nim->iname && !nifti_is_gzfile(nim->iname)) {
    struct stat st{};
    if (stat(nim->iname, &st) != 0) {
      return absl::NotFoundError(absl::StrCat(nim->iname, ": cannot open NIfTI image file"));
    }
    const double need = static_cast<double>(nim->iname_offset) + bytes;
    if (static_cast<double>(st.st_size) < need) {
      return absl::DataLossError(absl::StrCat(nim->iname, ": file is truncated: ", st.st_size,
                                              " bytes, the header needs ", need));
    }
  }
  if (nifti_image_load(nim.get()) != 0 || nim->data == nullptr) {
    return absl::DataLossError(absl::StrCat(path, ": NIfTI voxel data could not be read "
                                                  "(truncated or corrupt)"));
  }
  std::span<const std::byte> data(static_cast<const std::byte*>(nim->data),
                                  static_cast<size_t>(bytes));
  VOXCAST_ASSIGN_OR_RETURN(Study study, internal::StudyFromSamples(dims, type, data, path));
  study.source_format = "nifti";
  if (std::isfinite(nim->scl_slope) && nim->scl_slope != 0) {
    study.rescale_slope = nim->scl_slope;
    study.rescale_intercept = std::isfinite(nim->scl_inter) ? nim->scl_inter : 0.0;
  }
  // NIfTI maps (i, j, k) to RAS+; the Study model is LPS, so x and y change sign.
  std::array<std::array<double, 3>, 3> axes{};
  const nifti_dmat44* m = nim->sform_code > 0 ? &nim->sto_xyz
                          : nim->qform_code > 0 ? &nim->qto_xyz
                                                : nullptr;
  if (m) {
    for (int i = 0; i < 3; ++i) {
      axes[i] = {-m->m[0][i], -m->m[1][i], m->m[2][i]};
    }
    study.origin = {-m->m[0][3], -m->m[1][3], m->m[2][3]};
  } else {
    // pixdim alone: its magnitudes (NIfTI puts flips in qfac, not in pixdim's signs); a zero
    // or non-finite pixdim of a spatial axis is refused rather than taken as 1 mm.
    const double d[3] = {nim->dx, nim->dy, nim->dz};
    const int64_t n[3] = {dims.x, dims.y, dims.z};
    for (int i = 0; i < 3; ++i) {
      if (!(std::isfinite(d[i]) && d[i] != 0)) {
        if (n[i] > 1) {
          return absl::InvalidArgumentError(absl::StrCat(path, ": pixdim[", i + 1, "] is ", d[i],
                                                         " (a voxel size must be finite and non-zero)"));
        }
        axes[i][i] = 1.0;  // a single slice: its thickness is not known
        continue;
      }
      axes[i][i] = std::abs(d[i]);
    }
  }
  VOXCAST_RETURN_IF_ERROR(SetGridAxes(study, axes, path));
  double dt = std::isfinite(nim->dt) ? nim->dt : 0.0;
  double toffset = std::isfinite(nim->toffset) ? nim->toffset : 0.0;
  if (nim->time_units == NIFTI_UNITS_MSEC) { dt *= 1e-3; toffset *= 1e-3; }
  if (nim->time_units == NIFTI_UNITS_USEC) { dt *= 1e-6; toffset *= 1e-6; }
  for (int64_t t = 0; t < dims.t; ++t) study.frame_times_s[t] = dt * static_cast<double>(t);
  (void)toffset;
  if (nim->descrip[0]) study.series_description = std::string(nim->descrip, strnlen(nim->descrip, 80));
  return study;
}

}  // namespace voxcast
