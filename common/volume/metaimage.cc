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

}  // namespace

absl::StatusOr<Study> ReadMetaImage(const std::string& path, const ReadPolicy& policy) {
  std::ifstream f(path, std::ios::binary);
  if (!f) return absl::NotFoundError(absl::StrCat(path, ": cannot open"));
  std::map<std::string, std::string> fields;  // keys lower-cased
  std::string line;
  int lines = 0;
  bool found_data_file = false;
  while (std::getline(f, line)) {
    if (++lines > 1000) break;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    const size_t eq = line.find('=');
    if (eq == std::string::npos) continue;
    std::string key = absl::AsciiStrToLower(absl::StripAsciiWhitespace(line.substr(0, eq)));
    fields[key] = std::string(absl::StripAsciiWhitespace(line.substr(eq + 1)));
    if (key == "elementdatafile") { found_data_file = true; break; }  // always the last field
  }
  if (!found_data_file || !fields.count("ndims") || !fields.count("dimsize") ||
      !fields.count("elementtype")) {
    return absl::InvalidArgumentError(
        absl::StrCat(path, ": not a MetaImage header (needs NDims, DimSize, ElementType, "
                           "ElementDataFile)"));
  }
  const int64_t header_end = f.tellg();
  int64_t ndims = 0;
  if (!absl::SimpleAtoi(fields["ndims"], &ndims) || ndims < 2 || ndims > 4) {
    return absl::UnimplementedError(absl::StrCat(path, ": MetaImage NDims '", fields["ndims"],
                                                 "' is not 2-4"));
  }
  if (fields.count("elementnumberofchannels") && fields["elementnumberofchannels"] != "1") {
    return absl::UnimplementedError(absl::StrCat(path, ": multi-channel MetaImage is not supported"));
  }
  VOXCAST_ASSIGN_OR_RETURN(auto sizes,
                           NamingPath(internal::ParseIntegers(fields["dimsize"], "DimSize"), path));
  if (static_cast<int64_t>(sizes.size()) != ndims) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": DimSize has ", sizes.size(),
                                                   " entries for NDims ", ndims));
  }
  for (int64_t s : sizes) {
    if (s < 1 || s > (int64_t{1} << 31)) {
      return absl::InvalidArgumentError(absl::StrCat(path, ": DimSize ", s, " out of range"));
    }
  }
  Dims dims{sizes[0], sizes[1], ndims > 2 ? sizes[2] : 1, ndims > 3 ? sizes[3] : 1};
  VOXCAST_ASSIGN_OR_RETURN(const SampleType type, ParseElementType(fields["elementtype"], path));
  if (static_cast<double>(dims.x) * dims.y * dims.z * dims.t * internal::SampleSize(type) >
      internal::kMaxImageBytes) {
    return absl::ResourceExhaustedError(absl::StrCat(path, ": MetaImage DimSize '", fields["dimsize"],
                                                     "' describes an image too large to load"));
  }
  VOXCAST_RETURN_IF_ERROR(CheckStudyBytes(policy, internal::DecodedBytes(dims, type), path));
  const size_t need = static_cast<size_t>(dims.VoxelsPerFrame() * dims.t) * internal::SampleSize(type);

  const std::string& data_file = fields["elementdatafile"];
  if (data_file.empty()) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": MetaImage ElementDataFile is empty"));
  }
  if (data_file == "LIST" || data_file.find('%') != std::string::npos) {
    return absl::UnimplementedError(absl::StrCat(path, ": multi-file MetaImage data is not supported"));
  }
  const bool local = absl::AsciiStrToUpper(data_file) == "LOCAL";
  std::string data_path = path;
  if (!local) {
    VOXCAST_ASSIGN_OR_RETURN(data_path, ResolveDataFile(policy, path, data_file, "ElementDataFile"));
  }
  const bool compressed = fields.count("compresseddata") && IsTrue(fields["compresseddata"]);
  int64_t offset = local ? header_end : 0;
  if (fields.count("headersize")) {
    int64_t hs = 0;
    if (!absl::SimpleAtoi(fields["headersize"], &hs) || hs < -1) {
      return absl::InvalidArgumentError(absl::StrCat(path, ": bad HeaderSize"));
    }
    if (hs == -1 && !compressed) {
      std::ifstream d(data_path, std::ios::binary | std::ios::ate);
      if (!d) return absl::NotFoundError(absl::StrCat(data_path, ": cannot open MetaImage data"));
      offset = static_cast<int64_t>(d.tellg()) - static_cast<int64_t>(need);
      if (offset < 0) {
        return absl::DataLossError(absl::StrCat(data_path, ": file is truncated"));
      }
    } else if (hs > 0) {
      offset += hs;
    }
  }
  bool msb = false;
  if (fields.count("binarydatabyteordermsb")) msb = IsTrue(fields["binarydatabyteordermsb"]);
  if (fields.count("elementbyteordermsb")) msb = IsTrue(fields["elementbyteordermsb"]);
  const bool swap = msb != (std::endian::native == std::endian::big);
  VOXCAST_ASSIGN_OR_RETURN(Study study,
                           internal::ReadStudySamples(data_path, offset, compressed, 0, dims, type, swap));
  study.source_format = "metaimage";
  // A negative spacing flips its axis; zero is refused.
  std::vector<double> spacing = {1, 1, 1};
  for (const char* key : {"elementsize", "elementspacing"}) {  // ElementSpacing wins
    if (!fields.count(key)) continue;
    VOXCAST_ASSIGN_OR_RETURN(auto v, NamingPath(internal::ParseNumbers(fields[key], key), path));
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
    if (!fields.count(key)) continue;
    VOXCAST_ASSIGN_OR_RETURN(auto v, NamingPath(internal::ParseNumbers(fields[key], key), path));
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
    if (!fields.count(key)) continue;
    VOXCAST_ASSIGN_OR_RETURN(auto v, NamingPath(internal::ParseNumbers(fields[key], key), path));
    for (size_t i = 0; i < v.size() && i < 3; ++i) study.origin[i] = v[i];
    break;
  }
  return study;
}

}  // namespace voxcast
