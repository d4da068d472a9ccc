// Parser for the Siemens CSA image header (private element (0029,1010), "SV10" layout):
// the fields the mosaic splitter needs. Every read is bounds-checked: a damaged header
// yields an empty result, never a crash.
#ifndef VOXCAST_COMMON_VOLUME_INTERNAL_SIEMENS_CSA_H_
#define VOXCAST_COMMON_VOLUME_INTERNAL_SIEMENS_CSA_H_

#include <array>
#include <cstddef>
#include <cstdint>

namespace voxcast {

struct SiemensCsa {
  int number_of_images_in_mosaic = 0;
  bool have_slice_normal = false;
  std::array<double, 3> slice_normal = {0, 0, 0};
};

SiemensCsa ParseSiemensCsa(const uint8_t* data, size_t size);

}  // namespace voxcast

#endif  // VOXCAST_COMMON_VOLUME_INTERNAL_SIEMENS_CSA_H_
