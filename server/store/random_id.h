// Identifiers nobody can guess or collide with by accident: study ids, job ids, upload
// folders. Drawn from the kernel's random source (getrandom), not from a seeded PRNG, so two
// servers started at the same moment, or a restarted one, never repeat each other.
#ifndef VOXCAST_SERVER_STORE_RANDOM_ID_H_
#define VOXCAST_SERVER_STORE_RANDOM_ID_H_

#include <string>

namespace voxcast {

// 2 * `bytes` lower-case hex digits ([0-9a-f]); 16 for the default 8 bytes (64 bits).
std::string RandomHexId(int bytes = 8);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_STORE_RANDOM_ID_H_
