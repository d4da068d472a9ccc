#include "server/store/random_id.h"

#include <sys/random.h>

#include <cerrno>
#include <random>
#include <vector>

namespace voxcast {

std::string RandomHexId(int bytes) {
  std::vector<unsigned char> b(static_cast<size_t>(bytes > 0 ? bytes : 8));
  size_t got = 0;
  while (got < b.size()) {
    const ssize_t n = getrandom(b.data() + got, b.size() - got, 0);
    if (n > 0) {
      got += static_cast<size_t>(n);
    } else if (n < 0 && errno != EINTR) {
      break;  // no getrandom (very old kernel): std::random_device below
    }
  }
  if (got < b.size()) {
    std::random_device rd;  // /dev/urandom on Linux
    for (; got < b.size(); ++got) b[got] = static_cast<unsigned char>(rd());
  }
  static constexpr char kHex[] = "0123456789abcdef";
  std::string out;
  out.reserve(2 * b.size());
  for (unsigned char c : b) {
    out += kHex[c >> 4];
    out += kHex[c & 15];
  }
  return out;
}

}  // namespace voxcast
