#include "common/volume/nrrd.h"

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <map>
#include <sstream>
#include <unistd.h>
#include <zlib.h>

#include <memory>

#include "absl/strings/ascii.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "absl/strings/strip.h"
#include "common/base/status_macros.h"
#include "common/volume/internal/raw_samples.h"
#include "common/volume/internal/text_header.h"

namespace voxcast {
namespace {

using internal::SampleType;

absl::StatusOr<SampleType> ParseNrrdType(std::string type, const std::string& path) {
  type = absl::AsciiStrToLower(type);
  static const std::map<std::string, SampleType> kTypes = {
      {"signed char", SampleType::kI8},  {"int8", SampleType::kI8},
      {"int8_t", SampleType::kI8},       {"uchar", SampleType::kU8},
      {"unsigned char", SampleType::kU8}, {"uint8", SampleType::kU8},
      {"uint8_t", SampleType::kU8},      {"short", SampleType::kI16},
      {"short int", SampleType::kI16},   {"signed short", SampleType::kI16},
      {"signed short int", SampleType::kI16}, {"int16", SampleType::kI16},
      {"int16_t", SampleType::kI16},     {"ushort", SampleType::kU16},
      {"unsigned short", SampleType::kU16}, {"unsigned short int", SampleType::kU16},
      {"uint16", SampleType::kU16},      {"uint16_t", SampleType::kU16},
      {"int", SampleType::kI32},         {"signed int", SampleType::kI32},
      {"int32", SampleType::kI32},       {"int32_t", SampleType::kI32},
      {"uint", SampleType::kU32},        {"unsigned int", SampleType::kU32},
      {"uint32", SampleType::kU32},      {"uint32_t", SampleType::kU32},
      {"longlong", SampleType::kI64},    {"long long", SampleType::kI64},
      {"long long int", SampleType::kI64}, {"signed long long", SampleType::kI64},
      {"signed long long int", SampleType::kI64}, {"int64", SampleType::kI64},
      {"int64_t", SampleType::kI64},     {"ulonglong", SampleType::kU64},
      {"unsigned long long", SampleType::kU64}, {"unsigned long long int", SampleType::kU64},
      {"uint64", SampleType::kU64},      {"uint64_t", SampleType::kU64},
      {"float", SampleType::kF32},       {"double", SampleType::kF64},
  };
  auto it = kTypes.find(type);
  if (it == kTypes.end()) {
    return absl::UnimplementedError(absl::StrCat(path, ": NRRD type '", type, "' is not supported"));
  }
  return it->second;
}

// "(1,0,0) (0,1,0) none" -> vectors; "none" -> empty vector.
absl::StatusOr<std::vector<std::vector<double>>> ParseVectors(absl::string_view text,
                                                              const std::string& path) {
  std::vector<std::vector<double>> out;
  size_t i = 0;
  while (i < text.size()) {
    if (absl::ascii_isspace(text[i])) { ++i; continue; }
    if (text.substr(i, 4) == "none") { out.emplace_back(); i += 4; continue; }
    if (text[i] != '(') {
      return absl::InvalidArgumentError(absl::StrCat(path, ": malformed vector list '", text, "'"));
    }
    const size_t close = text.find(')', i);
    if (close == absl::string_view::npos) {
      return absl::InvalidArgumentError(absl::StrCat(path, ": unterminated vector in '", text, "'"));
    }
    std::vector<double> v;
    for (absl::string_view c : absl::StrSplit(text.substr(i + 1, close - i - 1), ',')) {
      double x;
      if (!absl::SimpleAtod(absl::StripAsciiWhitespace(c), &x) || !std::isfinite(x)) {
        return absl::InvalidArgumentError(absl::StrCat(path, ": bad vector component '", c, "'"));
      }
      v.push_back(x);
    }
    out.push_back(std::move(v));
    i = close + 1;
  }
  return out;
}

bool IsSpatialKind(const std::string& kind) {
  return kind == "domain" || kind == "space" || kind == "???" || kind == "none" || kind.empty();
}

// A leading non-spatial axis (DWI-style "list domain domain domain") is interleaved with
// the voxels: read whole and move it outermost.
absl::StatusOr<Study> ReadLeadingTime(const std::string& data_path, int64_t data_offset, bool gzip, int64_t byte_skip,
                                      Dims dims, SampleType type, bool swap, size_t need) {
  VOXCAST_ASSIGN_OR_RETURN(std::vector<std::byte> samples,
                           internal::ReadSampleBytes(data_path, data_offset, gzip, byte_skip, need, type, swap));
  const size_t w = internal::SampleSize(type);
  const size_t n = static_cast<size_t>(dims.VoxelsPerFrame()), T = static_cast<size_t>(dims.t);
  std::vector<std::byte> transposed(need);
  for (size_t v = 0; v < n; ++v)
    for (size_t t = 0; t < T; ++t) std::memcpy(&transposed[(t * n + v) * w], &samples[(v * T + t) * w], w);
  return internal::StudyFromSamples(dims, type, transposed, data_path);
}

// The header's text: fields (names lower-cased) and key/value pairs; header_end is the
// offset of the data after the blank line, -1 when there is none.
struct NrrdHeader {
  std::map<std::string, std::string> fields, keyvalues;
  int64_t header_end = -1;
  // Field `a` (or its alternative spelling `b`); null when absent.
  const std::string* Field(const std::string& a, const std::string& b = "") const {
    auto it = fields.find(a);
    if (it == fields.end() && !b.empty()) it = fields.find(b);
    return it == fields.end() ? nullptr : &it->second;
  }
  const std::string* KeyValue(const std::string& key) const {
    auto it = keyvalues.find(key);
    return it == keyvalues.end() ? nullptr : &it->second;
  }
};

// The magic and version line, then "field: value" and "key:=value" lines up to the blank
// line.
absl::StatusOr<NrrdHeader> ParseHeader(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) return absl::NotFoundError(absl::StrCat(path, ": cannot open"));
  std::string line;
  if (!std::getline(f, line) || !absl::StartsWith(line, "NRRD000")) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": not a NRRD file (no NRRD000x magic)"));
  }
  if (line.size() < 8 || line[7] < '1' || line[7] > '5') {
    return absl::UnimplementedError(absl::StrCat(path, ": NRRD version '", line, "' is not supported"));
  }
  NrrdHeader h;
  bool blank_line = false;
  while (std::getline(f, line)) {
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (line.empty()) { blank_line = true; break; }
    if (line[0] == '#') continue;
    const size_t kv = line.find(":=");
    const size_t colon = line.find(": ");
    if (kv != std::string::npos && (colon == std::string::npos || kv < colon)) {
      h.keyvalues[line.substr(0, kv)] = line.substr(kv + 2);
      continue;
    }
    if (colon == std::string::npos) {
      return absl::InvalidArgumentError(absl::StrCat(path, ": malformed NRRD header line '", line, "'"));
    }
    h.fields[absl::AsciiStrToLower(line.substr(0, colon))] =
        std::string(absl::StripAsciiWhitespace(line.substr(colon + 2)));
  }
  h.header_end = blank_line ? static_cast<int64_t>(f.tellg()) : -1;
  for (const char* required : {"type", "dimension", "sizes", "encoding"}) {
    if (!h.Field(required)) {
      return absl::InvalidArgumentError(absl::StrCat(path, ": NRRD header lacks '", required, "'"));
    }
  }
  return h;
}

// What the header says of the samples' type and axes: which axis is time, which are space.
struct NrrdLayout {
  SampleType type = SampleType::kU8;
  int64_t dimension = 0;
  std::vector<int64_t> sizes;
  int time_axis = -1;
  std::vector<int> spatial;  // the spatial axes, in order: x, y, z
  Dims dims;
};

absl::StatusOr<NrrdLayout> ParseLayout(const NrrdHeader& h, const std::string& path) {
  NrrdLayout l;
  VOXCAST_ASSIGN_OR_RETURN(l.type, ParseNrrdType(*h.Field("type"), path));
  if (!absl::SimpleAtoi(*h.Field("dimension"), &l.dimension) || l.dimension < 1 || l.dimension > 4) {
    return absl::UnimplementedError(absl::StrCat(path, ": NRRD dimension '", *h.Field("dimension"),
                                                 "' is not 1-4"));
  }
  const int64_t dimension = l.dimension;
  auto parsed_sizes = internal::ParseIntegers(*h.Field("sizes"), "sizes");
  if (!parsed_sizes.ok()) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": ", parsed_sizes.status().message()));
  }
  l.sizes = *std::move(parsed_sizes);
  if (static_cast<int64_t>(l.sizes.size()) != dimension) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": 'sizes' has ", l.sizes.size(),
                                                   " entries for dimension ", dimension));
  }
  for (int64_t s : l.sizes) {
    if (s < 1 || s > (int64_t{1} << 31)) {
      return absl::InvalidArgumentError(absl::StrCat(path, ": size ", s, " out of range"));
    }
  }
  std::vector<std::string> kinds(dimension);
  if (const std::string* k = h.Field("kinds")) {
    std::vector<std::string> parts = absl::StrSplit(*k, ' ', absl::SkipEmpty());
    for (size_t i = 0; i < parts.size() && i < kinds.size(); ++i) kinds[i] = absl::AsciiStrToLower(parts[i]);
  }
  // The non-spatial axis of a 4-D image (time, list, vector) becomes t; it may come first
  // (DWI-style "list domain domain domain") or last.
  for (int i = 0; i < dimension; ++i) {
    if (!IsSpatialKind(kinds[i])) {
      if (l.time_axis >= 0) {
        return absl::UnimplementedError(absl::StrCat(path, ": more than one non-spatial axis"));
      }
      l.time_axis = i;
    }
  }
  if (dimension == 4 && l.time_axis < 0) l.time_axis = 3;
  if (l.time_axis >= 0 && l.time_axis != 0 && l.time_axis != dimension - 1) {
    return absl::UnimplementedError(absl::StrCat(path, ": non-spatial axis ", l.time_axis,
                                                 " must be the first or last"));
  }
  for (int i = 0; i < dimension; ++i) if (i != l.time_axis) l.spatial.push_back(i);
  if (l.spatial.size() > 3) {
    return absl::UnimplementedError(absl::StrCat(path, ": more than three spatial axes"));
  }
  l.dims = Dims{1, 1, 1, l.time_axis >= 0 ? l.sizes[l.time_axis] : 1};
  int64_t* dim_ptr[3] = {&l.dims.x, &l.dims.y, &l.dims.z};
  for (size_t i = 0; i < l.spatial.size(); ++i) *dim_ptr[i] = l.sizes[l.spatial[i]];
  return l;
}

// Where the samples are and how they are stored: the file (this one, or a detached data
// file resolved under the policy), the offset after line and byte skips, gzip, byte order.
struct NrrdData {
  std::string path;
  int64_t offset = 0;
  bool gzip = false;
  int64_t byte_skip = 0;
  bool swap = false;
  size_t need = 0;  // bytes of samples
};

absl::StatusOr<NrrdData> LocateData(const NrrdHeader& h, const NrrdLayout& l, const std::string& path,
                                    const ReadPolicy& policy) {
  NrrdData data;
  const std::string encoding = absl::AsciiStrToLower(*h.Field("encoding"));
  data.gzip = encoding == "gzip" || encoding == "gz";
  if (!data.gzip && encoding != "raw") {
    return absl::UnimplementedError(absl::StrCat(path, ": NRRD encoding '", encoding,
                                                 "' is not supported (raw, gzip)"));
  }
  data.path = path;
  data.offset = h.header_end;
  if (const std::string* df = h.Field("data file", "datafile")) {
    if (df->empty() || absl::StartsWith(*df, "LIST") || df->find('%') != std::string::npos) {
      return absl::UnimplementedError(absl::StrCat(path, ": multi-file NRRD data ('", *df,
                                                   "') is not supported"));
    }
    VOXCAST_ASSIGN_OR_RETURN(data.path, ResolveDataFile(policy, path, *df, "data file"));
    data.offset = 0;
  } else if (h.header_end < 0) {
    return absl::DataLossError(absl::StrCat(path, ": NRRD header has no data (no blank line)"));
  }
  int64_t line_skip = 0;
  if (const std::string* bs = h.Field("byte skip", "byteskip")) {
    if (!absl::SimpleAtoi(*bs, &data.byte_skip) || data.byte_skip < -1) {
      return absl::InvalidArgumentError(absl::StrCat(path, ": bad byte skip '", *bs, "'"));
    }
  }
  if (const std::string* ls = h.Field("line skip", "lineskip")) {
    if (!absl::SimpleAtoi(*ls, &line_skip) || line_skip < 0) {
      return absl::InvalidArgumentError(absl::StrCat(path, ": bad line skip '", *ls, "'"));
    }
  }
  const Dims& dims = l.dims;
  if (static_cast<double>(dims.x) * dims.y * dims.z * dims.t * internal::SampleSize(l.type) >
      internal::kMaxImageBytes) {
    return absl::ResourceExhaustedError(absl::StrCat(path, ": NRRD sizes '", *h.Field("sizes"),
                                                     "' describe an image too large to load"));
  }
  const size_t voxels = static_cast<size_t>(dims.VoxelsPerFrame() * dims.t);
  data.need = voxels * internal::SampleSize(l.type);
  if (line_skip > 0) {
    std::ifstream d(data.path, std::ios::binary);
    if (!d) return absl::NotFoundError(absl::StrCat(data.path, ": cannot open NRRD data file"));
    d.seekg(data.offset);
    std::string line;
    for (int64_t i = 0; i < line_skip; ++i) {
      if (!std::getline(d, line)) return absl::DataLossError(absl::StrCat(data.path, ": line skip past end"));
    }
    data.offset = d.tellg();
  }
  if (data.byte_skip == -1) {
    if (data.gzip) return absl::InvalidArgumentError(absl::StrCat(path, ": byte skip -1 with gzip"));
    std::ifstream d(data.path, std::ios::binary | std::ios::ate);
    if (!d) return absl::NotFoundError(absl::StrCat(data.path, ": cannot open NRRD data file"));
    const int64_t size = d.tellg();
    if (size < static_cast<int64_t>(data.need)) {
      return absl::DataLossError(absl::StrCat(data.path, ": file is truncated: ", size,
                                              " bytes, the header needs ", data.need));
    }
    data.offset = size - static_cast<int64_t>(data.need);
  } else {
    data.offset += data.gzip ? 0 : data.byte_skip;
  }
  if (internal::SampleSize(l.type) > 1) {
    const std::string* endian = h.Field("endian");
    if (!endian) {
      return absl::InvalidArgumentError(absl::StrCat(path, ": NRRD header lacks 'endian'"));
    }
    const bool big = absl::AsciiStrToLower(*endian) == "big";
    data.swap = big != (std::endian::native == std::endian::big);
  }
  return data;
}

// The grid's axes (space directions, else spacings) and origin, in LPS.
absl::Status ApplyGeometry(const NrrdHeader& h, const NrrdLayout& l, const std::string& path, Study& study) {
  std::array<double, 3> flip = {1, 1, 1};  // to LPS
  if (const std::string* space = h.Field("space")) {
    const std::string s = absl::AsciiStrToLower(*space);
    if (s == "right-anterior-superior" || s == "ras" || s == "right-anterior-superior-time" ||
        s == "ras-time") {
      flip = {-1, -1, 1};
    } else if (s == "left-anterior-superior" || s == "las" || s == "left-anterior-superior-time" ||
               s == "las-time") {
      flip = {1, -1, 1};
    }
  }
  const std::vector<int>& spatial = l.spatial;
  std::array<std::array<double, 3>, 3> axes{};
  bool have_axes = false;
  if (const std::string* sd = h.Field("space directions")) {
    VOXCAST_ASSIGN_OR_RETURN(auto vecs, ParseVectors(*sd, path));
    if (static_cast<int64_t>(vecs.size()) != l.dimension) {
      return absl::InvalidArgumentError(absl::StrCat(path, ": 'space directions' has ", vecs.size(),
                                                     " entries for dimension ", l.dimension));
    }
    for (size_t i = 0; i < spatial.size(); ++i) {
      const auto& v = vecs[spatial[i]];
      if (v.empty()) continue;
      if (v.size() != 3) {
        return absl::UnimplementedError(absl::StrCat(path, ": only 3-D spaces are supported"));
      }
      for (int k = 0; k < 3; ++k) axes[i][k] = v[k] * flip[k];
      have_axes = true;
    }
  }
  if (!have_axes) {
    // A negative spacing flips its axis; zero, or a value that is not a number, is refused
    // ("nan", NRRD's "unknown", stays 1 mm).
    std::vector<double> sp(l.dimension, 1.0);
    if (const std::string* s = h.Field("spacings")) {
      std::vector<std::string> parts = absl::StrSplit(*s, ' ', absl::SkipEmpty());
      for (size_t i = 0; i < parts.size() && i < sp.size(); ++i) {
        const std::string lower = absl::AsciiStrToLower(parts[i]);
        if (lower == "nan") continue;
        double v;
        if (!absl::SimpleAtod(parts[i], &v) || !std::isfinite(v) || v == 0) {
          if (std::find(spatial.begin(), spatial.end(), static_cast<int>(i)) == spatial.end()) continue;
          return absl::InvalidArgumentError(absl::StrCat(path, ": spacing '", parts[i], "' of axis ", i,
                                                         " (spacings must be finite and non-zero)"));
        }
        sp[i] = v;
      }
    }
    for (size_t i = 0; i < spatial.size(); ++i) axes[i][i] = sp[spatial[i]];
    for (size_t i = spatial.size(); i < 3; ++i) axes[i][i] = 1.0;
  }
  VOXCAST_RETURN_IF_ERROR(SetGridAxes(study, axes, path));
  if (const std::string* so = h.Field("space origin")) {
    VOXCAST_ASSIGN_OR_RETURN(auto vecs, ParseVectors(*so, path));
    if (vecs.size() == 1 && vecs[0].size() == 3) {
      for (int k = 0; k < 3; ++k) study.origin[k] = vecs[0][k] * flip[k];
    }
  }
  return absl::OkStatus();
}

// voxcast's own key/value pairs (written by WriteNrrd).
void ApplyVoxcastKeys(const NrrdHeader& h, Study& study) {
  if (auto* v = h.KeyValue("voxcast_rescale_slope")) (void)absl::SimpleAtod(*v, &study.rescale_slope);
  if (auto* v = h.KeyValue("voxcast_rescale_intercept")) (void)absl::SimpleAtod(*v, &study.rescale_intercept);
  if (auto* v = h.KeyValue("voxcast_bits_stored")) {
    int b;
    if (absl::SimpleAtoi(*v, &b) && b > 0 && b <= static_cast<int>(8 * VoxelSize(study.type()))) {
      study.bits_stored = b;
    }
  }
  const auto identity = IdentityFields(study);
  for (size_t i = 0; i < identity.size(); ++i) {
    if (auto* v = h.KeyValue(absl::StrCat("voxcast_", kIdentityFieldNames[i]))) *identity[i] = *v;
  }
  if (auto* v = h.KeyValue("voxcast_frame_times_s")) {
    auto times = internal::ParseNumbers(*v, "voxcast_frame_times_s");
    if (times.ok() && static_cast<int64_t>(times->size()) == study.dims().t) study.frame_times_s = *times;
  }
}

}  // namespace

absl::StatusOr<Study> ReadNrrd(const std::string& path, const ReadPolicy& policy) {
  VOXCAST_ASSIGN_OR_RETURN(const NrrdHeader header, ParseHeader(path));
  VOXCAST_ASSIGN_OR_RETURN(const NrrdLayout layout, ParseLayout(header, path));
  // The declared size against the policy before any data file is looked at.
  VOXCAST_RETURN_IF_ERROR(CheckStudyBytes(policy, internal::DecodedBytes(layout.dims, layout.type), path));
  VOXCAST_ASSIGN_OR_RETURN(const NrrdData data, LocateData(header, layout, path, policy));
  Study study;
  const int64_t skip = data.gzip ? data.byte_skip : 0;  // raw files had it added to the offset
  if (layout.time_axis == 0 && layout.dims.t > 1) {
    VOXCAST_ASSIGN_OR_RETURN(study, ReadLeadingTime(data.path, data.offset, data.gzip, skip, layout.dims, layout.type,
                                                    data.swap, data.need));
  } else {
    VOXCAST_ASSIGN_OR_RETURN(study, internal::ReadStudySamples(data.path, data.offset, data.gzip, skip, layout.dims,
                                                               layout.type, data.swap));
  }
  study.source_format = "nrrd";
  VOXCAST_RETURN_IF_ERROR(ApplyGeometry(header, layout, path, study));
  ApplyVoxcastKeys(header, study);
  return study;
}

namespace {

std::string NrrdTypeName(VoxelType t) {
  switch (t) {
    case VoxelType::kU8: return "uint8";
    case VoxelType::kI16: return "int16";
    case VoxelType::kU16: return "uint16";
    case VoxelType::kF32: return "float";
  }
  return "";
}

// Writes `header` and then, when `study` is given, every frame (little-endian, gzip when
// asked) to `path` through a temporary file that is fsync'ed and renamed into place, so a
// reader never sees half a file. Frames are streamed: no copy of the whole study is made.
absl::Status WriteAtomically(const std::string& path, const std::string& header, const Study* study, bool gzip) {
  const std::string tmp = path + ".tmp";
  std::unique_ptr<FILE, int (*)(FILE*)> f(std::fopen(tmp.c_str(), "wb"), std::fclose);
  if (!f) return absl::PermissionDeniedError(absl::StrCat(path, ": cannot create"));
  auto fail = [&](absl::string_view why) {
    f.reset();
    std::remove(tmp.c_str());
    return absl::DataLossError(absl::StrCat(path, ": ", why));
  };
  if (std::fwrite(header.data(), 1, header.size(), f.get()) != header.size()) return fail("write failed (disk full?)");
  if (study) {
    z_stream zs{};
    if (gzip && deflateInit2(&zs, 6, Z_DEFLATED, 15 + 16, 8, Z_DEFAULT_STRATEGY) != Z_OK) return fail("zlib init failed");
    std::unique_ptr<z_stream, int (*)(z_stream*)> guard(gzip ? &zs : nullptr, deflateEnd);
    std::vector<unsigned char> out(1 << 20);
    std::vector<std::byte> swapped;
    for (int64_t t = 0; t < study->dims().t; ++t) {
      std::span<const std::byte> frame = study->FrameBytesView(t);
      if constexpr (std::endian::native == std::endian::big) {
        swapped.assign(frame.begin(), frame.end());
        internal::SwapSampleBytes(study->type() == VoxelType::kF32 ? internal::SampleType::kF32
                                                                   : internal::SampleType::kU16,
                                  swapped);
        frame = swapped;
      }
      if (!gzip) {
        if (std::fwrite(frame.data(), 1, frame.size(), f.get()) != frame.size()) return fail("write failed (disk full?)");
        continue;
      }
      zs.next_in = reinterpret_cast<Bytef*>(const_cast<std::byte*>(frame.data()));
      zs.avail_in = static_cast<uInt>(frame.size());
      const int flush = t + 1 == study->dims().t ? Z_FINISH : Z_NO_FLUSH;
      int rc;
      do {
        zs.next_out = out.data();
        zs.avail_out = static_cast<uInt>(out.size());
        rc = deflate(&zs, flush);
        const size_t n = out.size() - zs.avail_out;
        if (std::fwrite(out.data(), 1, n, f.get()) != n) return fail("write failed (disk full?)");
      } while (zs.avail_out == 0 || (flush == Z_FINISH && rc != Z_STREAM_END));
    }
  }
  if (std::fflush(f.get()) != 0 || fsync(fileno(f.get())) != 0) return fail("flush failed (disk full?)");
  f.reset();
  if (std::rename(tmp.c_str(), path.c_str()) != 0) {
    std::remove(tmp.c_str());
    return absl::PermissionDeniedError(absl::StrCat(path, ": cannot rename into place"));
  }
  return absl::OkStatus();
}

}  // namespace

absl::Status WriteNrrd(const Study& study, const std::string& path, const NrrdWriteOptions& options) {
  if (study.dims().VoxelsPerFrame() <= 0 || study.dims().t <= 0) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": cannot write an empty study"));
  }
  const Dims& d = study.dims();
  const bool four_d = d.t > 1;
  std::string h = "NRRD0005\n# written by voxcast\n";
  absl::StrAppend(&h, "type: ", NrrdTypeName(study.type()), "\n");
  absl::StrAppend(&h, "dimension: ", four_d ? 4 : 3, "\n");
  absl::StrAppend(&h, "space: left-posterior-superior\n");
  absl::StrAppend(&h, "sizes: ", d.x, " ", d.y, " ", d.z, four_d ? absl::StrCat(" ", d.t) : "", "\n");
  std::string dirs;
  for (int i = 0; i < 3; ++i) {
    absl::StrAppendFormat(&dirs, "%s(%.17g,%.17g,%.17g)", i ? " " : "",
                          study.direction[3 * i] * study.spacing[i],
                          study.direction[3 * i + 1] * study.spacing[i],
                          study.direction[3 * i + 2] * study.spacing[i]);
  }
  absl::StrAppend(&h, "space directions: ", dirs, four_d ? " none" : "", "\n");
  absl::StrAppend(&h, "kinds: domain domain domain", four_d ? " time" : "", "\n");
  absl::StrAppend(&h, "endian: little\n");
  absl::StrAppend(&h, "encoding: ", options.gzip ? "gzip" : "raw", "\n");
  absl::StrAppendFormat(&h, "space origin: (%.17g,%.17g,%.17g)\n", study.origin[0], study.origin[1],
                        study.origin[2]);
  absl::StrAppendFormat(&h, "voxcast_rescale_slope:=%.17g\nvoxcast_rescale_intercept:=%.17g\n",
                        study.rescale_slope, study.rescale_intercept);
  absl::StrAppend(&h, "voxcast_bits_stored:=", study.bits_stored, "\n");
  auto clean = [](const std::string& s) {  // key/values end at a newline
    std::string o = s;
    std::replace(o.begin(), o.end(), '\n', ' ');
    return o;
  };
  const auto identity = IdentityFields(study);
  for (size_t i = 0; i < identity.size(); ++i) {
    if (!identity[i]->empty()) absl::StrAppend(&h, "voxcast_", kIdentityFieldNames[i], ":=", clean(*identity[i]), "\n");
  }
  if (four_d && static_cast<int64_t>(study.frame_times_s.size()) == d.t) {
    std::string times;
    for (double t : study.frame_times_s) absl::StrAppendFormat(&times, "%s%.17g", times.empty() ? "" : " ", t);
    absl::StrAppend(&h, "voxcast_frame_times_s:=", times, "\n");
  }

  if (options.detached) {
    std::string data_path = path;
    const size_t dot = data_path.find_last_of('.');
    const size_t slash = data_path.find_last_of('/');
    if (dot != std::string::npos && (slash == std::string::npos || dot > slash)) data_path.resize(dot);
    data_path += options.gzip ? ".raw.gz" : ".raw";
    const size_t s2 = data_path.find_last_of('/');
    absl::StrAppend(&h, "data file: ", s2 == std::string::npos ? data_path : data_path.substr(s2 + 1), "\n");
    VOXCAST_RETURN_IF_ERROR(WriteAtomically(data_path, "", &study, options.gzip));
    return WriteAtomically(path, h, nullptr, false);
  }
  h += "\n";
  return WriteAtomically(path, h, &study, options.gzip);
}

}  // namespace voxcast
