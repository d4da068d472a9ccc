// CRC-32C (Castagnoli, reflected polynomial 0x82F63B78), the checksum of every independently
// decodable unit and of the index in both container formats (docs/formats/container.md).
// Uses the SSE4.2 crc32 instruction where the CPU has it and a slicing-by-8 table otherwise;
// both give the same value.
#ifndef VOXCAST_COMMON_CODEC_CONTAINER_CRC32C_H_
#define VOXCAST_COMMON_CODEC_CONTAINER_CRC32C_H_

#include <cstddef>
#include <cstdint>

namespace voxcast::container {

// CRC-32C of `n` bytes continuing from `crc` (0 to start). Crc32c("123456789") == 0xE3069283.
uint32_t Crc32c(const void* data, size_t n, uint32_t crc = 0);

}  // namespace voxcast::container

#endif  // VOXCAST_COMMON_CODEC_CONTAINER_CRC32C_H_
