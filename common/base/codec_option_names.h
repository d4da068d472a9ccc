// The names of the encoders' command-line options, in one place for both sides:
// `voxcast-server encode` parses their values (server/codec/esw_cli.cc, keyblock_cli.cc), and
// the client's `voxcast --server ADDR encode` knows the names and passes the values through
// for the server to validate, so the thin client links no encoder.
#ifndef VOXCAST_COMMON_BASE_CODEC_OPTION_NAMES_H_
#define VOXCAST_COMMON_BASE_CODEC_OPTION_NAMES_H_

#include <set>
#include <string>

namespace voxcast {

inline const std::set<std::string>& EswValuedOptionNames() {
  static const auto* s = new std::set<std::string>{"codebook-bits", "theta1", "theta2", "search", "measure", "gop",
                                                   "refine", "entropy", "stages", "max-error", "window", "zstd-level"};
  return *s;
}

inline const std::set<std::string>& EswFlagOptionNames() {
  static const auto* s = new std::set<std::string>{"compact", "no-motion", "share-codebooks"};
  return *s;
}

inline const std::set<std::string>& KeyBlockValuedOptionNames() {
  static const auto* s = new std::set<std::string>{"block", "dthres", "branching", "gof", "max-keyblocks"};
  return *s;
}

}  // namespace voxcast

#endif  // VOXCAST_COMMON_BASE_CODEC_OPTION_NAMES_H_
