// The KeyBlock encoder (thesis ch. 2, §2.2.1): the blocks of every frame of a group of
// frames go, in one scan, into a BIRCH CF tree (birch.h); each cluster's centroid is a
// KeyBlock, stored at the input's bit depth in order of first use with its last-volume
// number (LVN); each frame keeps a Volume-KeyBlock table (format.h).
//
// Distances are measured on intensities scaled to 0..255 (the thesis's datasets were 8-bit
// or are shown as such), so D_thres = 0.10-0.20 means what it means in Tables 2.2-2.4.
#ifndef VOXCAST_COMMON_CODEC_KEYBLOCK_ENCODER_H_
#define VOXCAST_COMMON_CODEC_KEYBLOCK_ENCODER_H_

#include <array>
#include <cstdint>
#include <functional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/volume/study.h"

namespace voxcast::keyblock {

// What the encoder reports during the BIRCH scan (every kProgressBlocks blocks) and once at
// the end (fraction 1). KeyBlocks are only final when a group's scan ends, so there is no
// running error; encode jobs measure it on the finished file.
struct EncodeProgress {
  double fraction = 0;     // blocks scanned / blocks of every frame, 0..1
  uint64_t bytes_in = 0;   // source voxel bytes of the blocks scanned so far
  uint64_t bytes_out = 0;  // file bytes written so far (KeyBlock chunks follow each group's scan)
  int64_t blocks_done = 0;
};
inline constexpr int64_t kProgressBlocks = 1024;

struct KeyBlockOptions {
  std::array<int, 3> block = {16, 16, 16};  // m_x, m_y, m_z (Table 2.2 uses 16x16x17)
  double dthres = 0.15;                     // D_thres on the 0..255 scale
  int branching = 8;                        // F
  int beam = 4;                             // nodes kept per level when descending the CF tree
  int gof = 0;                              // frames per group (0: all frames in one group)
  // KeyBlocks per group at most (0: no budget); D_thres grows by eqs. 2.6-2.7 to keep it.
  int64_t max_keyblocks = 0;
  // Called every kProgressBlocks blocks of the scan and at the end; returning false cancels
  // the encode (EncodeKeyBlock then returns CancelledError). Empty: no call; the file is the
  // same either way.
  std::function<bool(const EncodeProgress&)> progress = nullptr;
};

struct KeyBlockStats {
  uint64_t bytes = 0;
  int64_t blocks = 0;     // blocks of every frame
  int64_t keyblocks = 0;  // over all groups
  double space_savings = 0;  // eq. 2.8: 1 - bytes / raw bytes
  double final_dthres = 0;   // after threshold growth (the largest over the groups)
  int rebuilds = 0;          // threshold growths
  double encode_s = 0;
};

absl::StatusOr<KeyBlockStats> EncodeKeyBlock(const Study& study, const KeyBlockOptions& options, std::string& out);
absl::StatusOr<KeyBlockStats> EncodeKeyBlockFile(const Study& study, const KeyBlockOptions& options,
                                                 const std::string& path);

}  // namespace voxcast::keyblock

#endif  // VOXCAST_COMMON_CODEC_KEYBLOCK_ENCODER_H_
