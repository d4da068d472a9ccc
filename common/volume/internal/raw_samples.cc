#include "common/volume/internal/raw_samples.h"

#include <zlib.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <filesystem>
#include <fstream>
#include <memory>
#include <limits>

#include "absl/strings/str_cat.h"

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
  auto study = Study::Create(dims, *voxel_type);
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
    auto study = Study::Create(dims, *vt);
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
  auto packed = ReadFileBytes(path, offset, -1);
  if (!packed.ok()) return packed.status();
  // Deflate expands at most 1032:1: refuse a header asking for more before allocating.
  if (static_cast<double>(need) + static_cast<double>(skip) > static_cast<double>(packed->size()) * kMaxDeflateRatio) {
    return absl::DataLossError(absl::StrCat(path, ": ", packed->size(), " compressed bytes cannot hold the ", need,
                                            " bytes the header needs"));
  }
  z_stream zs{};
  if (inflateInit2(&zs, 15 + 32) != Z_OK) return absl::InternalError(absl::StrCat(path, ": zlib init failed"));
  std::unique_ptr<z_stream, int (*)(z_stream*)> guard(&zs, inflateEnd);
  zs.next_in = reinterpret_cast<Bytef*>(packed->data());
  size_t in_left = packed->size();
  constexpr size_t kChunk = size_t{1} << 30;  // zlib counts in uInt
  // Inflates exactly out.size() bytes into `out`.
  auto fill = [&](std::span<std::byte> out, absl::string_view where) -> absl::Status {
    size_t done = 0;
    while (done < out.size()) {
      if (zs.avail_in == 0 && in_left > 0) {
        zs.avail_in = static_cast<uInt>(std::min(in_left, kChunk));
        in_left -= zs.avail_in;
      }
      zs.next_out = reinterpret_cast<Bytef*>(out.data() + done);
      zs.avail_out = static_cast<uInt>(std::min(out.size() - done, kChunk));
      const uInt before = zs.avail_out;
      const int rc = inflate(&zs, Z_NO_FLUSH);
      done += before - zs.avail_out;
      if (rc == Z_STREAM_END && done < out.size()) {
        return absl::DataLossError(absl::StrCat(path, ": compressed data ends early, in ", where));
      }
      if (rc != Z_OK && rc != Z_STREAM_END) {
        if (rc == Z_BUF_ERROR && zs.avail_in == 0 && in_left == 0) {
          return absl::DataLossError(absl::StrCat(path, ": compressed data ends early, in ", where));
        }
        return absl::DataLossError(absl::StrCat(path, ": compressed data is corrupt (zlib error ", rc, ") in ", where));
      }
    }
    return absl::OkStatus();
  };
  std::vector<std::byte> scratch(static_cast<size_t>(std::min<int64_t>(skip, 1 << 16)));
  for (int64_t left = skip; left > 0;) {
    const size_t n = static_cast<size_t>(std::min<int64_t>(left, static_cast<int64_t>(scratch.size())));
    if (auto st = fill(std::span<std::byte>(scratch).first(n), "the skipped bytes"); !st.ok()) return st;
    left -= static_cast<int64_t>(n);
  }
  auto study = Study::Create(dims, *vt);
  if (!study.ok()) return absl::Status(study.status().code(), absl::StrCat(path, ": ", study.status().message()));
  for (int64_t t = 0; t < dims.t; ++t) {
    auto frame = study->FrameBytesMutable(t);
    if (auto st = fill(frame, absl::StrCat("frame ", t)); !st.ok()) return st;
    if (swap) SwapSampleBytes(type, frame);
  }
  if (type == SampleType::kU8) study->bits_stored = 8;
  return study;
}

absl::StatusOr<std::vector<std::byte>> ReadSampleBytes(const std::string& path, int64_t offset, bool compressed,
                                                       int64_t skip, size_t need, SampleType type, bool swap) {
  auto raw = ReadFileBytes(path, offset, compressed ? -1 : static_cast<int64_t>(need));
  if (!raw.ok()) return raw.status();
  std::vector<std::byte> out;
  if (compressed) {
    // Deflate expands at most 1032:1: refuse a header asking for more before allocating.
    if (static_cast<double>(need) + static_cast<double>(skip) > static_cast<double>(raw->size()) * kMaxDeflateRatio) {
      return absl::DataLossError(absl::StrCat(path, ": ", raw->size(), " compressed bytes cannot hold the ", need,
                                              " bytes the header needs"));
    }
    out.resize(need + static_cast<size_t>(skip));
    auto st = Inflate({reinterpret_cast<const std::byte*>(raw->data()), raw->size()}, out, path);
    if (!st.ok()) return st;
    out.erase(out.begin(), out.begin() + skip);
  } else {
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

absl::Status Inflate(std::span<const std::byte> in, std::span<std::byte> out,
                     absl::string_view what) {
  z_stream zs{};
  if (inflateInit2(&zs, 15 + 32) != Z_OK) {
    return absl::InternalError(absl::StrCat(what, ": zlib init failed"));
  }
  zs.next_in = reinterpret_cast<Bytef*>(const_cast<std::byte*>(in.data()));
  zs.next_out = reinterpret_cast<Bytef*>(out.data());
  size_t in_left = in.size(), out_left = out.size();
  int rc = Z_OK;
  // zlib counts in uInt; feed in chunks so inputs over 4 GiB work.
  constexpr size_t kChunk = size_t{1} << 30;
  while (rc == Z_OK) {
    if (zs.avail_in == 0 && in_left > 0) {
      zs.avail_in = static_cast<uInt>(std::min(in_left, kChunk));
      in_left -= zs.avail_in;
    }
    if (zs.avail_out == 0 && out_left > 0) {
      zs.avail_out = static_cast<uInt>(std::min(out_left, kChunk));
      out_left -= zs.avail_out;
    }
    if (zs.avail_out == 0) break;  // output full
    rc = inflate(&zs, Z_NO_FLUSH);
    if (rc == Z_BUF_ERROR && zs.avail_in == 0 && in_left == 0) break;  // input ended
  }
  const size_t produced = zs.total_out;
  inflateEnd(&zs);
  if (rc != Z_OK && rc != Z_STREAM_END && rc != Z_BUF_ERROR) {
    return absl::DataLossError(absl::StrCat(what, ": compressed data is corrupt (zlib error ",
                                            rc, ")"));
  }
  if (produced != out.size()) {
    return absl::DataLossError(absl::StrCat(what, ": compressed data holds ", produced,
                                            " bytes, expected ", out.size()));
  }
  return absl::OkStatus();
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
