#ifndef VOXCAST_COMMON_BASE_VERSION_H_
#define VOXCAST_COMMON_BASE_VERSION_H_

namespace voxcast {

// The release of the whole system. Each binary format carries its own codec version
// (docs/formats/), independent of this one.
inline constexpr char kVoxcastVersion[] = "0.1.0";

}  // namespace voxcast

#endif  // VOXCAST_COMMON_BASE_VERSION_H_
