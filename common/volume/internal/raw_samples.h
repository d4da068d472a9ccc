// Shared by the NRRD, MetaImage and NIfTI readers: the sample types those formats may carry,
// and an exact conversion of a decoded sample buffer into a Study frame.
#ifndef VOXCAST_COMMON_VOLUME_INTERNAL_RAW_SAMPLES_H_
#define VOXCAST_COMMON_VOLUME_INTERNAL_RAW_SAMPLES_H_

#include <cstddef>
#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <vector>
#include "absl/strings/string_view.h"

#include "absl/status/statusor.h"
#include "common/volume/study.h"

namespace voxcast::internal {

enum class SampleType : uint8_t { kI8, kU8, kI16, kU16, kI32, kU32, kI64, kU64, kF32, kF64 };

size_t SampleSize(SampleType type);
absl::string_view SampleTypeName(SampleType type);

// Chooses the Study voxel type that holds every sample of `data` exactly: i8 -> i16,
// i32/u32/i64/u64 -> the narrowest of u8/i16/u16 the values fit, else f32 where every value
// is an integer below 2^24 in magnitude. f64 -> f32 (rounded to nearest; the only lossy
// case, as f32 is the widest voxel type). `data` is in native byte order.
// Fails with Unimplemented for integers that f32 cannot hold exactly; `what` names the file.
absl::StatusOr<VoxelType> ChooseVoxelType(SampleType type, std::span<const std::byte> data,
                                          absl::string_view what);

// Copies `count` samples from `src` (native byte order) into `dst` of type `out`.
void ConvertSamples(SampleType type, const std::byte* src, size_t count, VoxelType out,
                    std::byte* dst);

// Builds a Study of `dims` from samples in native byte order, x fastest then y, z, t,
// choosing the voxel type by ChooseVoxelType. DataLoss when `data` is too short.
absl::StatusOr<Study> StudyFromSamples(Dims dims, SampleType type, std::span<const std::byte> data,
                                       absl::string_view what);

// The voxel type that holds `type` as it is (u8, i16, u16, f32), if there is one.
std::optional<VoxelType> DirectVoxelType(SampleType type);

// Reads `dims` samples of `type` (which must have a DirectVoxelType) from `path` at
// `offset`, raw or zlib/gzip-compressed (then `skip` decompressed bytes come first),
// straight into the frames of a new Study: no intermediate copy, so peak memory is the
// study plus the compressed bytes. `swap`: the file's byte order is not native. DataLoss
// for truncated or corrupt data, checked before the study is allocated where the sizes
// tell.
absl::StatusOr<Study> ReadFramesDirect(const std::string& path, int64_t offset, bool compressed, int64_t skip,
                                       Dims dims, SampleType type, bool swap);

// The samples of `need` bytes at `offset` of `path` (raw, or zlib/gzip-inflated after
// skipping `skip` decompressed bytes), byte-swapped to native order when `swap`. DataLoss
// when truncated or corrupt; a compressed size that cannot hold `need`, or (above
// kVerifyBeforeAllocateBytes) a stream that does not, is refused before allocating.
absl::StatusOr<std::vector<std::byte>> ReadSampleBytes(const std::string& path, int64_t offset, bool compressed,
                                                       int64_t skip, size_t need, SampleType type, bool swap);

// A Study of `dims` from the samples at `offset` of `path`: straight into the frames where
// the sample type is a voxel type (ReadFramesDirect), else read whole and converted
// (ReadSampleBytes, StudyFromSamples).
absl::StatusOr<Study> ReadStudySamples(const std::string& path, int64_t offset, bool compressed, int64_t skip,
                                       Dims dims, SampleType type, bool swap);

// Swaps the bytes of every sample in place (for big-endian files).
void SwapSampleBytes(SampleType type, std::span<std::byte> data);

// The largest image a reader accepts (Study::Create's limit); checked on the header's sizes
// so that byte counts computed from them cannot overflow.
inline constexpr double kMaxImageBytes = 1099511627776.0;  // 2^40

// Deflate's largest expansion (decompressed : compressed bytes); a reader refuses a header
// that asks for more than this many bytes per compressed byte before allocating.
inline constexpr double kMaxDeflateRatio = 1032;

// Declared sizes above this are checked against the compressed stream (inflated once into a
// scratch buffer) before the study is allocated; below it, memory is bounded by it anyway.
inline constexpr uint64_t kVerifyBeforeAllocateBytes = uint64_t{64} << 20;

// The bytes a study of `dims` read from `type` samples holds at most (the check against
// ReadPolicy::max_study_bytes).
double DecodedBytes(Dims dims, SampleType type);

// Reads a whole file, or `length` bytes from `offset` (length < 0: to the end).
absl::StatusOr<std::string> ReadFileBytes(const std::string& path, int64_t offset = 0,
                                          int64_t length = -1);

}  // namespace voxcast::internal

#endif  // VOXCAST_COMMON_VOLUME_INTERNAL_RAW_SAMPLES_H_
