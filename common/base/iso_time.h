// UTC timestamps for logs.
#ifndef VOXCAST_COMMON_BASE_ISO_TIME_H_
#define VOXCAST_COMMON_BASE_ISO_TIME_H_

#include <cstdint>
#include <cstdio>
#include <ctime>
#include <string>

namespace voxcast {

// ISO 8601 in UTC with milliseconds, e.g. "2026-12-12T13:49:37.073Z".
inline std::string IsoTimeUtc(int64_t unix_ms) {
  const std::time_t secs = static_cast<std::time_t>(unix_ms / 1000);
  std::tm tm;
  gmtime_r(&secs, &tm);
  char buf[40];
  const size_t n = std::strftime(buf, sizeof buf, "%Y-%m-%dT%H:%M:%S", &tm);
  std::snprintf(buf + n, sizeof buf - n, ".%03dZ", static_cast<int>(unix_ms % 1000));
  return buf;
}

}  // namespace voxcast

#endif  // VOXCAST_COMMON_BASE_ISO_TIME_H_
