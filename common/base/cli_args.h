// Minimal command-line parsing shared by the two binaries: positional arguments and
// `--name value` / `--name=value` options, with unknown options reported, not ignored.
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

// `valued` lists options that take a value, `flags` those that do not. Anything else that
// starts with "--" is an InvalidArgument error.
inline absl::StatusOr<CliArgs> ParseCliArgs(const std::vector<std::string>& args,
                                            const std::set<std::string>& valued,
                                            const std::set<std::string>& flags) {
  CliArgs out;
  for (size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    if (a.size() > 2 && a.rfind("--", 0) == 0) {
      std::string name = a.substr(2), value;
      const size_t eq = name.find('=');
      const bool inline_value = eq != std::string::npos;
      if (inline_value) {
        value = name.substr(eq + 1);
        name = name.substr(0, eq);
      }
      if (flags.count(name) && !inline_value) {
        out.switches.insert(name);
      } else if (valued.count(name)) {
        if (!inline_value) {
          if (i + 1 >= args.size()) return absl::InvalidArgumentError(absl::StrCat("--", name, " needs a value"));
          value = args[++i];
        }
        out.options[name] = value;
        out.repeated[name].push_back(value);
      } else {
        return absl::InvalidArgumentError(absl::StrCat("unknown option --", name));
      }
    } else {
      out.positional.push_back(a);
    }
  }
  return out;
}

}  // namespace voxcast

#endif  // VOXCAST_COMMON_BASE_CLI_ARGS_H_
