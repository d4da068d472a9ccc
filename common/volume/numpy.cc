#include "common/volume/numpy.h"

#include <zip.h>

#include <bit>
#include <cstring>
#include <memory>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "common/base/status_macros.h"
#include "common/volume/internal/raw_samples.h"

namespace voxcast {
namespace {

using internal::SampleType;

// Value text of `'key': value` in the header dict, up to the next top-level comma.
std::string DictValue(const std::string& header, const std::string& key) {
  const size_t k = header.find("'" + key + "'");
  if (k == std::string::npos) return {};
  size_t i = header.find(':', k);
  if (i == std::string::npos) return {};
  ++i;
  int depth = 0;
  std::string out;
  for (; i < header.size(); ++i) {
    const char c = header[i];
    if (c == '(') ++depth;
    if (c == ')') --depth;
    if ((c == ',' && depth == 0) || c == '}') break;
    out += c;
  }
  return std::string(absl::StripAsciiWhitespace(out));
}

absl::StatusOr<std::pair<SampleType, bool>> ParseDescr(std::string d, const std::string& what) {
  if (d.size() < 4 || (d.front() != '\'' && d.front() != '"')) {
    return absl::InvalidArgumentError(absl::StrCat(what, ": bad NumPy dtype ", d));
  }
  d = d.substr(1, d.size() - 2);
  const char order = d[0];
  const std::string kind = d.substr(1);
  const bool big = order == '>';
  static const std::pair<const char*, SampleType> kKinds[] = {
      {"b1", SampleType::kU8}, {"u1", SampleType::kU8},  {"i1", SampleType::kI8},  {"u2", SampleType::kU16},
      {"i2", SampleType::kI16}, {"u4", SampleType::kU32}, {"i4", SampleType::kI32}, {"u8", SampleType::kU64},
      {"i8", SampleType::kI64}, {"f4", SampleType::kF32}, {"f8", SampleType::kF64}};
  for (const auto& [name, type] : kKinds) {
    if (kind == name) return std::make_pair(type, big);
  }
  return absl::UnimplementedError(absl::StrCat(what, ": NumPy dtype '", d, "' is not a supported scalar type"));
}

}  // namespace

absl::StatusOr<Study> ParseNpy(const std::string& bytes, const std::string& what, const ReadPolicy& policy) {
  if (bytes.size() < 10 || std::memcmp(bytes.data(), "\x93NUMPY", 6) != 0) {
    return absl::InvalidArgumentError(absl::StrCat(what, ": not a NumPy .npy array"));
  }
  const int major = static_cast<unsigned char>(bytes[6]);
  size_t header_len = 0, offset = 0;
  if (major == 1) {
    header_len = static_cast<unsigned char>(bytes[8]) | static_cast<unsigned char>(bytes[9]) << 8;
    offset = 10;
  } else if (major == 2 || major == 3) {
    if (bytes.size() < 12) return absl::DataLossError(absl::StrCat(what, ": truncated .npy header"));
    for (int i = 0; i < 4; ++i) header_len |= static_cast<size_t>(static_cast<unsigned char>(bytes[8 + i])) << (8 * i);
    offset = 12;
  } else {
    return absl::UnimplementedError(absl::StrCat(what, ": .npy format version ", major, " is not supported"));
  }
  if (offset + header_len > bytes.size()) return absl::DataLossError(absl::StrCat(what, ": truncated .npy header"));
  const std::string header = bytes.substr(offset, header_len);
  VOXCAST_ASSIGN_OR_RETURN(auto descr, ParseDescr(DictValue(header, "descr"), what));
  const bool fortran = DictValue(header, "fortran_order") == "True";
  std::string shape_text = DictValue(header, "shape");
  if (shape_text.size() < 2 || shape_text.front() != '(' || shape_text.back() != ')') {
    return absl::InvalidArgumentError(absl::StrCat(what, ": bad .npy shape '", shape_text, "'"));
  }
  std::vector<int64_t> shape;
  for (absl::string_view part : absl::StrSplit(shape_text.substr(1, shape_text.size() - 2), ',', absl::SkipWhitespace())) {
    int64_t v;
    if (!absl::SimpleAtoi(absl::StripAsciiWhitespace(part), &v) || v < 1 || v > (int64_t{1} << 31)) {
      return absl::InvalidArgumentError(absl::StrCat(what, ": bad .npy shape '", shape_text, "'"));
    }
    shape.push_back(v);
  }
  if (shape.size() < 2 || shape.size() > 4) {
    return absl::UnimplementedError(absl::StrCat(what, ": a ", shape.size(), "-D array is not an image or volume"));
  }
  if (!fortran) std::reverse(shape.begin(), shape.end());  // x fastest
  Dims dims{shape[0], shape[1], shape.size() > 2 ? shape[2] : 1, shape.size() > 3 ? shape[3] : 1};
  const size_t data_at = offset + header_len;
  VOXCAST_RETURN_IF_ERROR(CheckStudyBytes(policy, internal::DecodedBytes(dims, descr.first), what));
  const size_t need = static_cast<size_t>(dims.VoxelsPerFrame() * dims.t) * internal::SampleSize(descr.first);
  if (bytes.size() - data_at < need) {
    return absl::DataLossError(absl::StrCat(what, ": array data truncated: ", bytes.size() - data_at,
                                            " bytes, shape needs ", need));
  }
  const bool swap = descr.second != (std::endian::native == std::endian::big);
  Study study;
  if (const auto direct = internal::DirectVoxelType(descr.first)) {
    // Straight from the archive bytes into the frames: the only copy.
    VOXCAST_ASSIGN_OR_RETURN(study, Study::Create(dims, *direct));
    for (int64_t t = 0; t < dims.t; ++t) {
      auto frame = study.FrameBytesMutable(t);
      std::memcpy(frame.data(), bytes.data() + data_at + t * frame.size(), frame.size());
      if (swap) internal::SwapSampleBytes(descr.first, frame);
    }
    if (descr.first == SampleType::kU8) study.bits_stored = 8;
  } else {
    std::string data = bytes.substr(data_at, need);
    std::span<std::byte> samples(reinterpret_cast<std::byte*>(data.data()), data.size());
    if (swap) internal::SwapSampleBytes(descr.first, samples);
    VOXCAST_ASSIGN_OR_RETURN(study, internal::StudyFromSamples(dims, descr.first, samples, what));
  }
  study.source_format = "numpy";
  return study;
}

absl::StatusOr<Study> ReadNumpy(const std::string& path, const ReadPolicy& policy) {
  if (!absl::EndsWithIgnoreCase(path, ".npz")) {
    VOXCAST_ASSIGN_OR_RETURN(std::string bytes, internal::ReadFileBytes(path));
    return ParseNpy(bytes, path, policy);
  }
  int err = 0;
  std::unique_ptr<zip_t, int (*)(zip_t*)> zip(zip_open(path.c_str(), ZIP_RDONLY, &err), zip_close);
  if (!zip) {
    zip_error_t ze;
    zip_error_init_with_code(&ze, err);
    std::string msg = zip_error_strerror(&ze);
    zip_error_fini(&ze);
    return absl::DataLossError(absl::StrCat(path, ": not a readable .npz archive (", msg, ")"));
  }
  const zip_int64_t n = zip_get_num_entries(zip.get(), 0);
  zip_int64_t chosen = -1;
  for (zip_int64_t i = 0; i < n; ++i) {
    const char* name = zip_get_name(zip.get(), i, 0);
    if (name && absl::EndsWith(name, ".npy")) {
      if (chosen < 0 || std::string(name) == "arr_0.npy") chosen = i;
    }
  }
  if (chosen < 0) return absl::InvalidArgumentError(absl::StrCat(path, ": .npz archive holds no .npy array"));
  zip_stat_t st;
  if (zip_stat_index(zip.get(), chosen, 0, &st) != 0 || !(st.valid & ZIP_STAT_SIZE) || st.size > (uint64_t{1} << 36)) {
    return absl::DataLossError(absl::StrCat(path, ": bad .npz entry"));
  }
  const std::string what = absl::StrCat(path, ":", zip_get_name(zip.get(), chosen, 0));
  // The entry's declared size is the archive's word, not its bytes: it must fit the policy
  // (with room for the .npy header) and what the compressed bytes can hold before anything
  // is allocated, and large entries are inflated once into a scratch buffer first.
  VOXCAST_RETURN_IF_ERROR(CheckStudyBytes(policy, static_cast<double>(st.size) - 65536.0, what));
  if ((st.valid & ZIP_STAT_COMP_SIZE) &&
      static_cast<double>(st.size) > static_cast<double>(st.comp_size) * internal::kMaxDeflateRatio + 65536.0) {
    return absl::DataLossError(absl::StrCat(what, ": archive entry declares ", st.size, " bytes in ", st.comp_size,
                                            " compressed bytes"));
  }
  auto read_entry = [&](std::string* into) -> absl::Status {
    std::unique_ptr<zip_file_t, int (*)(zip_file_t*)> f(zip_fopen_index(zip.get(), chosen, 0), zip_fclose);
    if (!f) return absl::DataLossError(absl::StrCat(what, ": cannot open archive entry"));
    std::string scratch(into ? 0 : 1 << 20, '\0');
    zip_uint64_t got = 0;
    while (got < st.size) {
      char* at = into ? into->data() + got : scratch.data();
      const zip_uint64_t want = into ? st.size - got : std::min<zip_uint64_t>(scratch.size(), st.size - got);
      const zip_int64_t r = zip_fread(f.get(), at, want);
      if (r <= 0) break;
      got += static_cast<zip_uint64_t>(r);
    }
    // libzip checks the entry's CRC once the whole entry has been read.
    if (got != st.size || zip_fread(f.get(), nullptr, 0) < 0) {
      return absl::DataLossError(absl::StrCat(what, ": archive entry is corrupt or truncated (",
                                              zip_strerror(zip.get()), ")"));
    }
    return absl::OkStatus();
  };
  if (st.size > internal::kVerifyBeforeAllocateBytes) VOXCAST_RETURN_IF_ERROR(read_entry(nullptr));
  std::string bytes(st.size, '\0');
  VOXCAST_RETURN_IF_ERROR(read_entry(&bytes));
  return ParseNpy(bytes, what, policy);
}

}  // namespace voxcast
