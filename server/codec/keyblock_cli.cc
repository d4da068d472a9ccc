#include "server/codec/keyblock_cli.h"

#include <vector>

#include "absl/strings/numbers.h"
#include "absl/strings/str_split.h"
#include "common/base/codec_option_names.h"

namespace voxcast {

const std::set<std::string>& KeyBlockValuedOptions() { return KeyBlockValuedOptionNames(); }

absl::StatusOr<keyblock::KeyBlockOptions> ParseKeyBlockOptions(const CliArgs& args) {
  keyblock::KeyBlockOptions o;
  if (args.Has("block")) {
    std::vector<std::string> p = absl::StrSplit(args.Get("block"), 'x');
    bool ok = p.size() == 3;
    for (size_t i = 0; ok && i < 3; ++i) ok = absl::SimpleAtoi(p[i], &o.block[i]) && o.block[i] >= 1 && o.block[i] <= 256;
    if (!ok) return absl::InvalidArgumentError("--block must be XxYxZ with edges 1..256, e.g. 16x16x17");
  }
  if (args.Has("dthres") && (!absl::SimpleAtod(args.Get("dthres"), &o.dthres) || !(o.dthres >= 0) || o.dthres > 1e6)) {
    return absl::InvalidArgumentError("--dthres must be a number >= 0");
  }
  if (args.Has("branching") && (!absl::SimpleAtoi(args.Get("branching"), &o.branching) || o.branching < 2)) {
    return absl::InvalidArgumentError("--branching must be an integer >= 2");
  }
  if (args.Has("gof") && (!absl::SimpleAtoi(args.Get("gof"), &o.gof) || o.gof < 0)) {
    return absl::InvalidArgumentError("--gof must be an integer >= 0");
  }
  if (args.Has("max-keyblocks") && (!absl::SimpleAtoi(args.Get("max-keyblocks"), &o.max_keyblocks) || o.max_keyblocks < 0)) {
    return absl::InvalidArgumentError("--max-keyblocks must be an integer >= 0");
  }
  return o;
}

}  // namespace voxcast
