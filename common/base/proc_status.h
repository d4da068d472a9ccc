// A field of /proc/PID/status in KiB ("VmRSS": resident now, "VmHWM": its peak): what the
// server reports of itself and what benchmarks and tests read of a server they started.
#ifndef VOXCAST_COMMON_BASE_PROC_STATUS_H_
#define VOXCAST_COMMON_BASE_PROC_STATUS_H_

#include <cstdint>
#include <fstream>
#include <sstream>
#include <string>

namespace voxcast {

// `pid` 0: this process. -1 when the process or the field is not there.
inline int64_t ProcStatusKb(int pid, const std::string& field) {
  std::ifstream f(pid == 0 ? std::string("/proc/self/status") : "/proc/" + std::to_string(pid) + "/status");
  std::string line;
  while (std::getline(f, line)) {
    if (line.rfind(field + ":", 0) != 0) continue;
    std::istringstream in(line.substr(field.size() + 1));
    int64_t kb = -1;
    in >> kb;
    return kb;
  }
  return -1;
}

}  // namespace voxcast

#endif  // VOXCAST_COMMON_BASE_PROC_STATUS_H_
