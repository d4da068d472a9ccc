// JPEG 2000 codestreams (DICOM transfer syntaxes 1.2.840.10008.1.2.4.90 and .91, which
// DCMTK's free toolkit does not decode) through OpenJPEG.
#ifndef VOXCAST_COMMON_VOLUME_INTERNAL_JPEG2000_H_
#define VOXCAST_COMMON_VOLUME_INTERNAL_JPEG2000_H_

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/status.h"

namespace voxcast::internal {

// Decodes one single-component codestream (raw J2K or a JP2 box file) of `rows` x `cols`
// samples and appends them to `out` as little-endian words of `bits_allocated` bits
// (8, 16 or 32), each holding the sample value in two's complement. DataLoss, naming
// `what`, for a corrupt stream or one whose size or component count does not match.
absl::Status DecodeJpeg2000(const uint8_t* data, size_t size, int rows, int cols, int bits_allocated,
                            std::vector<uint8_t>& out, const std::string& what);

}  // namespace voxcast::internal

#endif  // VOXCAST_COMMON_VOLUME_INTERNAL_JPEG2000_H_
