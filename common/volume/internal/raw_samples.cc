#include "common/volume/internal/raw_samples.h"

#include <zlib.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <memory>
#include <limits>

#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"

namespace voxcast::internal {

size_t SampleSize(SampleType type) {
  switch (type) {
    case SampleType::kI8:
    case SampleType::kU8: return 1;
    case SampleType::kI16:
    case SampleType::kU16: return 2;
    case SampleType::kI32:
    case SampleType::kU32:
    case SampleType::kF32: return 4;
    case SampleType::kI64:
    case SampleType::kU64:
    case SampleType::kF64: return 8;
  }
  return 1;
}

absl::string_view SampleTypeName(SampleType type) {
  switch (type) {
    case SampleType::kI8: return "int8";
    case SampleType::kU8: return "uint8";
    case SampleType::kI16: return "int16";
    case SampleType::kU16: return "uint16";
    case SampleType::kI32: return "int32";
    case SampleType::kU32: return "uint32";
    case SampleType::kI64: return "int64";
    case SampleType::kU64: return "uint64";
    case SampleType::kF32: return "float32";
    case SampleType::kF64: return "float64";
  }
  return "?";
}

namespace {

template <typename T>
T Load(const std::byte* p) {
  T v;
  std::memcpy(&v, p, sizeof(T));
  return v;
}

template <typename T>
void MinMax(std::span<const std::byte> data, double& lo, double& hi, bool& all_integral) {
  lo = std::numeric_limits<double>::infinity();
  hi = -lo;
  all_integral = true;
  const size_t n = data.size() / sizeof(T);
  for (size_t i = 0; i < n; ++i) {
    const double v = static_cast<double>(Load<T>(data.data() + i * sizeof(T)));
    if (std::isnan(v)) continue;
    lo = std::min(lo, v);
    hi = std::max(hi, v);
    if constexpr (std::is_floating_point_v<T>) {
      if (all_integral && v != std::floor(v)) all_integral = false;
    }
  }
  if (lo > hi) lo = hi = 0;
}

template <typename S, typename D>
void Copy(const std::byte* src, size_t count, std::byte* dst) {
  for (size_t i = 0; i < count; ++i) {
    const D v = static_cast<D>(Load<S>(src + i * sizeof(S)));
    std::memcpy(dst + i * sizeof(D), &v, sizeof(D));
  }
}

template <typename S>
void CopyTo(const std::byte* src, size_t count, VoxelType out, std::byte* dst) {
  switch (out) {
    case VoxelType::kU8: Copy<S, uint8_t>(src, count, dst); break;
    case VoxelType::kI16: Copy<S, int16_t>(src, count, dst); break;
    case VoxelType::kU16: Copy<S, uint16_t>(src, count, dst); break;
    case VoxelType::kF32: Copy<S, float>(src, count, dst); break;
  }
}

}  // namespace

absl::StatusOr<VoxelType> ChooseVoxelType(SampleType type, std::span<const std::byte> data,
                                          absl::string_view what) {
  switch (type) {
    case SampleType::kU8: return VoxelType::kU8;
    case SampleType::kI8:
    case SampleType::kI16: return VoxelType::kI16;
    case SampleType::kU16: return VoxelType::kU16;
    case SampleType::kF32:
    case SampleType::kF64: return VoxelType::kF32;
    default: break;
  }
  double lo, hi;
  bool integral;
  switch (type) {
    case SampleType::kI32: MinMax<int32_t>(data, lo, hi, integral); break;
    case SampleType::kU32: MinMax<uint32_t>(data, lo, hi, integral); break;
    case SampleType::kI64: MinMax<int64_t>(data, lo, hi, integral); break;
    default: MinMax<uint64_t>(data, lo, hi, integral); break;
  }
  if (lo >= 0 && hi <= 255) return VoxelType::kU8;
  if (lo >= -32768 && hi <= 32767) return VoxelType::kI16;
  if (lo >= 0 && hi <= 65535) return VoxelType::kU16;
  constexpr double kF32Exact = 16777216.0;  // 2^24: every integer up to here is exact in f32
  if (lo >= -kF32Exact && hi <= kF32Exact) return VoxelType::kF32;
  return absl::UnimplementedError(absl::StrCat(what, ": ", SampleTypeName(type), " values ",
                                               lo, "..", hi,
                                               " cannot be held exactly by any voxel type"));
}

void ConvertSamples(SampleType type, const std::byte* src, size_t count, VoxelType out,
                    std::byte* dst) {
  switch (type) {
    case SampleType::kI8: CopyTo<int8_t>(src, count, out, dst); break;
    case SampleType::kU8: CopyTo<uint8_t>(src, count, out, dst); break;
    case SampleType::kI16: CopyTo<int16_t>(src, count, out, dst); break;
    case SampleType::kU16: CopyTo<uint16_t>(src, count, out, dst); break;
    case SampleType::kI32: CopyTo<int32_t>(src, count, out, dst); break;
    case SampleType::kU32: CopyTo<uint32_t>(src, count, out, dst); break;
    case SampleType::kI64: CopyTo<int64_t>(src, count, out, dst); break;
    case SampleType::kU64: CopyTo<uint64_t>(src, count, out, dst); break;
    case SampleType::kF32: CopyTo<float>(src, count, out, dst); break;
    case SampleType::kF64: CopyTo<double>(src, count, out, dst); break;
  }
}

absl::StatusOr<Study> StudyFromSamples(Dims dims, SampleType type, std::span<const std::byte> data,
                                       absl::string_view what) {
  const size_t per_frame = static_cast<size_t>(dims.VoxelsPerFrame());
  const size_t need = per_frame * static_cast<size_t>(dims.t) * SampleSize(type);
  if (data.size() < need) {
    return absl::DataLossError(absl::StrCat(what, ": voxel data holds ", data.size(),
                                            " bytes, the header needs ", need));
  }
  auto voxel_type = ChooseVoxelType(type, data.first(need), what);
  if (!voxel_type.ok()) return voxel_type.status();
  auto study = Study::CreateUninitialized(dims, *voxel_type);  // every voxel is converted below
  if (!study.ok()) {
    return absl::Status(study.status().code(), absl::StrCat(what, ": ", study.status().message()));
  }
  for (int64_t t = 0; t < dims.t; ++t) {
    ConvertSamples(type, data.data() + t * per_frame * SampleSize(type), per_frame, *voxel_type,
                   study->FrameBytesMutable(t).data());
  }
  if (type == SampleType::kU8 || type == SampleType::kI8) study->bits_stored = 8;
  return study;
}

std::optional<VoxelType> DirectVoxelType(SampleType type) {
  switch (type) {
    case SampleType::kU8: return VoxelType::kU8;
    case SampleType::kI16: return VoxelType::kI16;
    case SampleType::kU16: return VoxelType::kU16;
    case SampleType::kF32: return VoxelType::kF32;
    default: return std::nullopt;
  }
}

namespace {

// The zlib/gzip stream at `offset` of `path`, inflated a chunk at a time: the file is read
// 1 MiB at a time and the output goes straight where the caller wants it, so memory is the
// caller's buffer plus two small ones.
class InflateReader {
 public:
  ~InflateReader() {
    if (init_) inflateEnd(&zs_);
  }

  absl::Status Open(const std::string& path, int64_t offset) {
    path_ = path;
    std::error_code ec;
    if (!std::filesystem::is_regular_file(path, ec)) {
      return absl::NotFoundError(absl::StrCat(path, ": not a readable file"));
    }
    file_.open(path, std::ios::binary);
    if (!file_) return absl::NotFoundError(absl::StrCat(path, ": cannot open"));
    file_.seekg(0, std::ios::end);
    const int64_t size = file_.tellg();
    if (offset < 0 || offset > size) {
      return absl::DataLossError(absl::StrCat(path, ": offset ", offset, " beyond file size ", size));
    }
    compressed_bytes_ = size - offset;
    file_.seekg(offset);
    if (inflateInit2(&zs_, 15 + 32) != Z_OK) return absl::InternalError(absl::StrCat(path, ": zlib init failed"));
    init_ = true;
    in_.resize(1 << 20);
    return absl::OkStatus();
  }

  uint64_t compressed_bytes() const { return static_cast<uint64_t>(compressed_bytes_); }

  // Inflates exactly out.size() bytes into `out`; DataLoss naming `where` when the stream
  // is corrupt or ends first.
  absl::Status Read(std::span<std::byte> out, absl::string_view where) {
    size_t done = 0;
    while (done < out.size()) {
      if (ended_) return EndsEarly(where);
      VOXCAST_RETURN_IF_ERROR(Refill());
      zs_.next_out = reinterpret_cast<Bytef*>(out.data() + done);
      zs_.avail_out = static_cast<uInt>(std::min<size_t>(out.size() - done, size_t{1} << 30));
      const uInt before = zs_.avail_out;
      const int rc = inflate(&zs_, Z_NO_FLUSH);
      done += before - zs_.avail_out;
      if (rc == Z_STREAM_END) {
        ended_ = true;
        continue;
      }
      if (rc == Z_BUF_ERROR && zs_.avail_in == 0 && eof_) return EndsEarly(where);
      if (rc != Z_OK && rc != Z_BUF_ERROR) {
        return absl::DataLossError(absl::StrCat(path_, ": compressed data is corrupt (zlib error ", rc, ") in ", where));
      }
    }
    return absl::OkStatus();
  }

  // Inflates and drops `n` bytes.
  absl::Status Skip(uint64_t n, absl::string_view where) {
    std::vector<std::byte> scratch(static_cast<size_t>(std::min<uint64_t>(n, 1 << 20)));
    for (uint64_t left = n; left > 0;) {
      const size_t k = static_cast<size_t>(std::min<uint64_t>(left, scratch.size()));
      VOXCAST_RETURN_IF_ERROR(Read(std::span<std::byte>(scratch).first(k), where));
      left -= k;
    }
    return absl::OkStatus();
  }

  // After the data: reads on (at most 1 MiB more) to the stream's end, where zlib checks the
  // gzip CRC-32 or zlib Adler-32 of everything inflated. A stream that goes on further is
  // left unchecked: its tail is not the image's.
  absl::Status Finish() {
    std::vector<std::byte> scratch(1 << 16);
    for (int i = 0; i < 16 && !ended_; ++i) {
      VOXCAST_RETURN_IF_ERROR(Refill());
      zs_.next_out = reinterpret_cast<Bytef*>(scratch.data());
      zs_.avail_out = static_cast<uInt>(scratch.size());
      const int rc = inflate(&zs_, Z_NO_FLUSH);
      if (rc == Z_STREAM_END) ended_ = true;
      else if (rc == Z_BUF_ERROR && zs_.avail_in == 0 && eof_) return absl::OkStatus();  // no trailer: as before
      else if (rc != Z_OK && rc != Z_BUF_ERROR) {
        return absl::DataLossError(absl::StrCat(path_, ": compressed data is corrupt (zlib error ", rc,
                                                ") after the image data (its checksum)"));
      }
    }
    return absl::OkStatus();
  }

 private:
  absl::Status Refill() {
    if (zs_.avail_in > 0 || eof_) return absl::OkStatus();
    file_.read(reinterpret_cast<char*>(in_.data()), static_cast<std::streamsize>(in_.size()));
    const std::streamsize n = file_.gcount();
    if (n <= 0) {
      if (!file_.eof()) return absl::DataLossError(absl::StrCat(path_, ": read failed"));
      eof_ = true;
      return absl::OkStatus();
    }
    if (file_.eof()) eof_ = true;
    file_.clear();
    zs_.next_in = reinterpret_cast<Bytef*>(in_.data());
    zs_.avail_in = static_cast<uInt>(n);
    return absl::OkStatus();
  }

  absl::Status EndsEarly(absl::string_view where) const {
    return absl::DataLossError(absl::StrCat(path_, ": compressed data ends early, in ", where));
  }

  std::string path_;
  std::ifstream file_;
  int64_t compressed_bytes_ = 0;
  std::vector<std::byte> in_;
  z_stream zs_{};
  bool init_ = false, eof_ = false, ended_ = false;
};

// Opens the stream and checks the declared size against what deflate can hold; for large
// declarations also inflates the whole stream once into a scratch buffer, so that a header
// promising more than the stream holds (or a stream corrupt part-way) is refused before the
// study is allocated: a lying header then costs CPU, never memory.
absl::Status OpenCheckedStream(InflateReader& z, const std::string& path, int64_t offset, uint64_t skip, uint64_t need) {
  VOXCAST_RETURN_IF_ERROR(z.Open(path, offset));
  // Deflate expands at most 1032:1: refuse a header asking for more before reading.
  if (static_cast<double>(need) + static_cast<double>(skip) > static_cast<double>(z.compressed_bytes()) * kMaxDeflateRatio) {
    return absl::DataLossError(absl::StrCat(path, ": ", z.compressed_bytes(), " compressed bytes cannot hold the ", need,
                                            " bytes the header needs"));
  }
  if (need + skip <= kVerifyBeforeAllocateBytes) return absl::OkStatus();
  InflateReader probe;
  VOXCAST_RETURN_IF_ERROR(probe.Open(path, offset));
  VOXCAST_RETURN_IF_ERROR(probe.Skip(skip + need, "the image data (checked before allocating)"));
  return probe.Finish();
}

}  // namespace

absl::StatusOr<Study> ReadFramesDirect(const std::string& path, int64_t offset, bool compressed, int64_t skip,
                                       Dims dims, SampleType type, bool swap) {
  const std::optional<VoxelType> vt = DirectVoxelType(type);
  if (!vt) return absl::InternalError(absl::StrCat(path, ": ", SampleTypeName(type), " has no direct voxel type"));
  const size_t need = static_cast<size_t>(dims.VoxelsPerFrame() * dims.t) * SampleSize(type);
  if (!compressed) {
    std::error_code ec;
    if (!std::filesystem::is_regular_file(path, ec)) {
      return absl::NotFoundError(absl::StrCat(path, ": not a readable file"));
    }
    const uintmax_t size = std::filesystem::file_size(path, ec);
    if (ec || offset < 0 || size < static_cast<uintmax_t>(offset) + need) {
      return absl::DataLossError(absl::StrCat(path, ": file is truncated: needs ", offset + need,
                                              " bytes, has ", ec ? 0 : size));
    }
    std::ifstream f(path, std::ios::binary);
    if (!f) return absl::NotFoundError(absl::StrCat(path, ": cannot open"));
    f.seekg(offset);
    auto study = Study::CreateUninitialized(dims, *vt);  // every frame is read in below, or the study dropped
    if (!study.ok()) return absl::Status(study.status().code(), absl::StrCat(path, ": ", study.status().message()));
    for (int64_t t = 0; t < dims.t; ++t) {
      auto frame = study->FrameBytesMutable(t);
      f.read(reinterpret_cast<char*>(frame.data()), static_cast<std::streamsize>(frame.size()));
      if (!f) return absl::DataLossError(absl::StrCat(path, ": read failed in frame ", t));
      if (swap) SwapSampleBytes(type, frame);
    }
    if (type == SampleType::kU8) study->bits_stored = 8;
    return study;
  }
  InflateReader z;
  VOXCAST_RETURN_IF_ERROR(OpenCheckedStream(z, path, offset, static_cast<uint64_t>(skip), need));
  VOXCAST_RETURN_IF_ERROR(z.Skip(static_cast<uint64_t>(skip), "the skipped bytes"));
  auto study = Study::CreateUninitialized(dims, *vt);  // every frame is read in below, or the study dropped
  if (!study.ok()) return absl::Status(study.status().code(), absl::StrCat(path, ": ", study.status().message()));
  for (int64_t t = 0; t < dims.t; ++t) {
    auto frame = study->FrameBytesMutable(t);
    VOXCAST_RETURN_IF_ERROR(z.Read(frame, absl::StrCat("frame ", t)));
    if (swap) SwapSampleBytes(type, frame);
  }
  VOXCAST_RETURN_IF_ERROR(z.Finish());
  if (type == SampleType::kU8) study->bits_stored = 8;
  return study;
}

absl::StatusOr<std::vector<std::byte>> ReadSampleBytes(const std::string& path, int64_t offset, bool compressed,
                                                       int64_t skip, size_t need, SampleType type, bool swap) {
  std::vector<std::byte> out;
  if (compressed) {
    InflateReader z;
    VOXCAST_RETURN_IF_ERROR(OpenCheckedStream(z, path, offset, static_cast<uint64_t>(skip), need));
    VOXCAST_RETURN_IF_ERROR(z.Skip(static_cast<uint64_t>(skip), "the skipped bytes"));
    out.resize(need);
    VOXCAST_RETURN_IF_ERROR(z.Read(out, "the image data"));
    VOXCAST_RETURN_IF_ERROR(z.Finish());
  } else {
    auto raw = ReadFileBytes(path, offset, static_cast<int64_t>(need));
    if (!raw.ok()) return raw.status();
    out.resize(need);
    std::memcpy(out.data(), raw->data(), need);
  }
  if (swap) SwapSampleBytes(type, out);
  return out;
}

absl::StatusOr<Study> ReadStudySamples(const std::string& path, int64_t offset, bool compressed, int64_t skip,
                                       Dims dims, SampleType type, bool swap) {
  if (DirectVoxelType(type)) return ReadFramesDirect(path, offset, compressed, skip, dims, type, swap);
  const size_t need = static_cast<size_t>(dims.VoxelsPerFrame() * dims.t) * SampleSize(type);
  auto samples = ReadSampleBytes(path, offset, compressed, skip, need, type, swap);
  if (!samples.ok()) return samples.status();
  return StudyFromSamples(dims, type, *samples, path);
}

void SwapSampleBytes(SampleType type, std::span<std::byte> data) {
  const size_t w = SampleSize(type);
  if (w == 1) return;
  for (size_t i = 0; i + w <= data.size(); i += w) std::reverse(data.begin() + i, data.begin() + i + w);
}

double DecodedBytes(Dims dims, SampleType type) {
  // i8 widens to i16; every other type is held in at most its own width, the wide integer
  // and f64 types only transiently.
  const double width = type == SampleType::kI8 ? 2.0 : static_cast<double>(SampleSize(type));
  return static_cast<double>(dims.x) * static_cast<double>(dims.y) * static_cast<double>(dims.z) *
         static_cast<double>(dims.t) * width;
}

absl::StatusOr<std::string> ReadFileBytes(const std::string& path, int64_t offset,
                                          int64_t length) {
  std::ifstream f(path, std::ios::binary);
  if (!f) return absl::NotFoundError(absl::StrCat(path, ": cannot open"));
  // A directory opens, but its "size" is meaningless (ext4 reports 2^63 - 1).
  std::error_code ec;
  if (!std::filesystem::is_regular_file(path, ec)) {
    return absl::InvalidArgumentError(absl::StrCat(path, ": not a regular file"));
  }
  f.seekg(0, std::ios::end);
  const int64_t size = f.tellg();
  if (offset < 0 || offset > size) {
    return absl::DataLossError(absl::StrCat(path, ": offset ", offset, " beyond file size ", size));
  }
  if (length < 0) length = size - offset;
  if (offset + length > size) {
    return absl::DataLossError(absl::StrCat(path, ": file is truncated: needs ", offset + length,
                                            " bytes, has ", size));
  }
  std::string out(static_cast<size_t>(length), '\0');
  f.seekg(offset);
  f.read(out.data(), length);
  if (!f) return absl::DataLossError(absl::StrCat(path, ": read failed"));
  return out;
}

}  // namespace voxcast::internal
