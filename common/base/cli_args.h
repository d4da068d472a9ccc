// What a parsed command line holds: positional arguments, `--name value` options and
// switches. The one parser that fills it, strict and per command, is common/base/cli.h.
#ifndef VOXCAST_COMMON_BASE_CLI_ARGS_H_
#define VOXCAST_COMMON_BASE_CLI_ARGS_H_

#include <map>
#include <set>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"

namespace voxcast {

struct CliArgs {
  std::vector<std::string> positional;
  std::map<std::string, std::string> options;  // without the leading "--"; the last value wins
  std::set<std::string> switches;              // options given without a value
  std::map<std::string, std::vector<std::string>> repeated;  // every value of each option, in order

  bool Has(const std::string& name) const { return options.count(name) || switches.count(name); }
  std::string Get(const std::string& name, const std::string& fallback = "") const {
    auto it = options.find(name);
    return it == options.end() ? fallback : it->second;
  }
  // Every value given for a repeatable option (--ingest-root A --ingest-root B).
  std::vector<std::string> GetAll(const std::string& name) const {
    auto it = repeated.find(name);
    return it == repeated.end() ? std::vector<std::string>() : it->second;
  }
};

}  // namespace voxcast

#endif  // VOXCAST_COMMON_BASE_CLI_ARGS_H_
