#include "common/volume/metaimage.h"

#include <bit>
#include <fstream>
#include <map>

#include "absl/strings/ascii.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/strip.h"
#include "common/base/status_macros.h"
#include "common/volume/internal/raw_samples.h"
#include "common/volume/internal/text_header.h"

namespace voxcast {
namespace {

using internal::SampleType;

absl::StatusOr<SampleType> ParseElementType(const std::string& t, const std::string& path) {
  static const std::map<std::string, SampleType> kTypes = {
      {"MET_CHAR", SampleType::kI8},     {"MET_UCHAR", SampleType::kU8},
      {"MET_SHORT", SampleType::kI16},   {"MET_USHORT", SampleType::kU16},
      {"MET_INT", SampleType::kI32},     {"MET_UINT", SampleType::kU32},
      {"MET_LONG", SampleType::kI32},    {"MET_ULONG", SampleType::kU32},
      {"MET_LONG_LONG", SampleType::kI64}, {"MET_ULONG_LONG", SampleType::kU64},
      {"MET_FLOAT", SampleType::kF32},   {"MET_DOUBLE", SampleType::kF64},
  };
  auto it = kTypes.find(absl::AsciiStrToUpper(t));
  if (it == kTypes.end()) {
    return absl::UnimplementedError(absl::StrCat(path, ": MetaImage ElementType '", t,
                                                 "' is not supported"));
  }
  return it->second;
}

// Parse errors from the shared helpers do not know the file; prefix it.
template <typename T>
absl::StatusOr<T> NamingPath(absl::StatusOr<T> v, const std::string& path) {
  if (v.ok()) return v;
  return absl::Status(v.status().code(), absl::StrCat(path, ": ", v.status().message()));
}

bool IsTrue(const std::string& v) {
  const std::string l = absl::AsciiStrToLower(v);
  return l == "true" || l == "1" || l == "yes";
}

// The header's "Key = Value" lines (keys lower-cased) up to ElementDataFile, always the last
// field; header_end is the offset just past that line (LOCAL data starts there).
struct MetaHeader {
  std::map<std::string, std::string> fields;
  int64_t header_end = 0;
  bool Has(const char* key) const { return fields.count(key) > 0; }
  const std::string& Field(const char* key) const { return fields.at(key); }
};

absl::StatusOr<MetaHeader> ParseHeader(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) return absl::NotFoundError(absl::StrCat(path, ": cannot open"));
  MetaHeader h;
  std::string line;
  int lines = 0;
  bool found_data_file = false;
  while (std::getline(f, line)) {
    if (++lines > 1000) break;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    const size_t eq = line.find('=');
    if (eq == std::string::npos) continue;
    std::string key = absl::AsciiStrToLower(absl::StripAsciiWhitespace(line.substr(0, eq)));
    h.fields[key] = std::string(absl::StripAsciiWhitespace(line.substr(eq + 1)));
    if (key == "elementdatafile") { found_data_file = true; break; }  // always the last field
  }
  if (!found_data_file || !h.Has("ndims") || !h.Has("dimsize") || !h.Has("elementtype")) {
    return absl::InvalidArgumentError(
        absl::StrCat(path, ": not a MetaImage header (needs NDims, DimSize, ElementType, "
                           "ElementDataFile)"));
  }
  h.header_end = f.tellg();
  return h;
}

// NDims (2-4), one channel, DimSize, ElementType, and the size bounds: the image's own and
// the policy's.
struct MetaLayout {
  int64_t ndims = 0;
  Dims dims;
  SampleType type = SampleType::kU8;
  size_t need = 0;  // bytes of samples
};

absl::StatusOr<MetaLayout> ParseLayout(const MetaHeader& h, const std::string& path, const ReadPolicy& policy) {
  MetaLayout l;
  if (!absl::SimpleAtoi(h.Field("ndims"), &l.ndims) || l.ndims < 2 || l.ndims > 4) {
    return absl::UnimplementedError(absl::StrCat(path, ": MetaImage NDims '", h.Field("ndims"),
                                                 "' is not 2-4"));
  }
  const int64_t ndims = l.ndims;
  if (h.Has("elementnumberofchannels") && h.Field("elementnumberofchannels") != "1") {
    return absl::UnimplementedError(absl::StrCat(path, ": multi-channel MetaImage is not supported"));
  }
  VOXCAST_ASSIGN_OR_RETURN(auto sizes,
                           NamingPath(internal::ParseIntegers(h.Field("dimsize"), "DimSize"), path));
  if (static_cast<int64_t>(sizes.size()) != ndims) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": DimSize has ", sizes.size(),
                                                   " entries for NDims ", ndims));
  }
  for (int64_t s : sizes) {
    if (s < 1 || s > (int64_t{1} << 31)) {
      return absl::InvalidArgumentError(absl::StrCat(path, ": DimSize ", s, " out of range"));
    }
  }
  const Dims dims{sizes[0], sizes[1], ndims > 2 ? sizes[2] : 1, ndims > 3 ? sizes[3] : 1};
  l.dims = dims;
  VOXCAST_ASSIGN_OR_RETURN(l.type, ParseElementType(h.Field("elementtype"), path));
  if (static_cast<double>(dims.x) * dims.y * dims.z * dims.t * internal::SampleSize(l.type) >
      internal::kMaxImageBytes) {
    return absl::ResourceExhaustedError(absl::StrCat(path, ": MetaImage DimSize '", h.Field("dimsize"),
                                                     "' describes an image too large to load"));
  }
  VOXCAST_RETURN_IF_ERROR(CheckStudyBytes(policy, internal::DecodedBytes(dims, l.type), path));
  l.need = static_cast<size_t>(dims.VoxelsPerFrame() * dims.t) * internal::SampleSize(l.type);
  return l;
}

// Where the samples are: the file (LOCAL, after the header) or ElementDataFile beside it,
// HeaderSize bytes skipped (-1: the last `need` bytes of an uncompressed file), zlib or not,
// and their byte order.
struct MetaData {
  std::string path;
  int64_t offset = 0;
  bool compressed = false;
  bool swap = false;
};

absl::StatusOr<MetaData> LocateData(const MetaHeader& h, const MetaLayout& l, const std::string& path,
                                    const ReadPolicy& policy) {
  const std::string& data_file = h.Field("elementdatafile");
  if (data_file.empty()) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": MetaImage ElementDataFile is empty"));
  }
  if (data_file == "LIST" || data_file.find('%') != std::string::npos) {
    return absl::UnimplementedError(absl::StrCat(path, ": multi-file MetaImage data is not supported"));
  }
  MetaData m;
  const bool local = absl::AsciiStrToUpper(data_file) == "LOCAL";
  m.path = path;
  if (!local) {
    VOXCAST_ASSIGN_OR_RETURN(m.path, ResolveDataFile(policy, path, data_file, "ElementDataFile"));
  }
  m.compressed = h.Has("compresseddata") && IsTrue(h.Field("compresseddata"));
  m.offset = local ? h.header_end : 0;
  if (h.Has("headersize")) {
    int64_t hs = 0;
    if (!absl::SimpleAtoi(h.Field("headersize"), &hs) || hs < -1) {
      return absl::InvalidArgumentError(absl::StrCat(path, ": bad HeaderSize"));
    }
    if (hs == -1 && !m.compressed) {
      std::ifstream d(m.path, std::ios::binary | std::ios::ate);
      if (!d) return absl::NotFoundError(absl::StrCat(m.path, ": cannot open MetaImage data"));
      m.offset = static_cast<int64_t>(d.tellg()) - static_cast<int64_t>(l.need);
      if (m.offset < 0) {
        return absl::DataLossError(absl::StrCat(m.path, ": file is truncated"));
      }
    } else if (hs > 0) {
      m.offset += hs;
    }
  }
  bool msb = false;
  if (h.Has("binarydatabyteordermsb")) msb = IsTrue(h.Field("binarydatabyteordermsb"));
  if (h.Has("elementbyteordermsb")) msb = IsTrue(h.Field("elementbyteordermsb"));
  m.swap = msb != (std::endian::native == std::endian::big);
  return m;
}

// Spacing (ElementSpacing over ElementSize; a negative one flips its axis, zero is
// refused), the direction matrix (TransformMatrix, Rotation or Orientation) and the origin
// (Offset, Origin or Position).
absl::Status SetGeometry(const MetaHeader& h, int64_t ndims, const std::string& path, Study& study) {
  std::vector<double> spacing = {1, 1, 1};
  for (const char* key : {"elementsize", "elementspacing"}) {  // ElementSpacing wins
    if (!h.Has(key)) continue;
    VOXCAST_ASSIGN_OR_RETURN(auto v, NamingPath(internal::ParseNumbers(h.Field(key), key), path));
    for (size_t i = 0; i < v.size() && i < static_cast<size_t>(std::min<int64_t>(3, ndims)); ++i) {
      if (v[i] == 0) {
        return absl::InvalidArgumentError(absl::StrCat(path, ": ", key == std::string("elementsize") ? "ElementSize" : "ElementSpacing",
                                                       " ", i, " is 0 (spacings must be non-zero)"));
      }
      spacing[i] = v[i];
    }
  }
  std::vector<double> matrix = {1, 0, 0, 0, 1, 0, 0, 0, 1};
  for (const char* key : {"transformmatrix", "rotation", "orientation"}) {
    if (!h.Has(key)) continue;
    VOXCAST_ASSIGN_OR_RETURN(auto v, NamingPath(internal::ParseNumbers(h.Field(key), key), path));
    if (static_cast<int64_t>(v.size()) == ndims * ndims && ndims >= 3) {
      for (int i = 0; i < 3; ++i)
        for (int k = 0; k < 3; ++k) matrix[3 * i + k] = v[i * ndims + k];
    } else if (ndims == 2 && v.size() == 4) {
      matrix = {v[0], v[1], 0, v[2], v[3], 0, 0, 0, 1};
    }
    break;
  }
  std::array<std::array<double, 3>, 3> axes{};
  for (int i = 0; i < 3; ++i)
    for (int k = 0; k < 3; ++k) axes[i][k] = matrix[3 * i + k] * spacing[i];
  VOXCAST_RETURN_IF_ERROR(SetGridAxes(study, axes, path));
  for (const char* key : {"offset", "origin", "position"}) {
    if (!h.Has(key)) continue;
    VOXCAST_ASSIGN_OR_RETURN(auto v, NamingPath(internal::ParseNumbers(h.Field(key), key), path));
    for (size_t i = 0; i < v.size() && i < 3; ++i) study.origin[i] = v[i];
    break;
  }
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<Study> ReadMetaImage(const std::string& path, const ReadPolicy& policy) {
  VOXCAST_ASSIGN_OR_RETURN(const MetaHeader h, ParseHeader(path));
  VOXCAST_ASSIGN_OR_RETURN(const MetaLayout l, ParseLayout(h, path, policy));
  VOXCAST_ASSIGN_OR_RETURN(const MetaData data, LocateData(h, l, path, policy));
  VOXCAST_ASSIGN_OR_RETURN(Study study, internal::ReadStudySamples(data.path, data.offset, data.compressed, 0,
                                                                   l.dims, l.type, data.swap));
  study.source_format = "metaimage";
  VOXCAST_RETURN_IF_ERROR(SetGeometry(h, l.ndims, path, study));
  return study;
}

}  // namespace voxcast
