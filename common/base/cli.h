// Strict command-line parsing for both binaries: each command declares its options (valued,
// switches, repeatable; numbers, integers and fixed lists checked as they are read; output
// files checked for their extension), its positional arguments and its usage text, and
// parsing refuses anything else with a message naming the closest valid option of that
// command. A CommandLine holds a binary's commands and answers help, --help, version and
// --version itself.
//
// Exit statuses (README "Command line"): 0 done, 1 a failure found while running (input
// missing or unreadable, a value the data rules out, the server unreachable or refusing),
// 2 a usage error (found before any input is read).
#ifndef VOXCAST_COMMON_BASE_CLI_H_
#define VOXCAST_COMMON_BASE_CLI_H_

#include <iosfwd>
#include <set>
#include <string>
#include <vector>

#include "absl/status/status.h"
#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "common/base/cli_args.h"

namespace voxcast {

inline constexpr int kExitFailure = 1;
inline constexpr int kExitUsage = 2;

enum class OptionKind { kText, kNumber, kInteger, kSwitch };

struct OptionSpec {
  std::string name;  // without the leading "--"
  OptionKind kind = OptionKind::kText;
  bool repeatable = false;               // every value kept (CliArgs::GetAll); else the last wins
  std::vector<std::string> choices;      // non-empty: the value must be one of these
  std::vector<std::string> extensions;   // non-empty: an output file, its name ends in one of these
  std::string required;                  // non-empty: the option must be given; what to say if not
};

class CommandSpec {
 public:
  static constexpr int kAny = -1;

  // `name` is one word ("render") or two ("bench codec"); `usage` its synopsis and notes,
  // as printed by `COMMAND --help` and, indented, in the overview.
  CommandSpec(std::string name, std::string usage);

  // Positional arguments after the command's words: `what` names them in messages
  // ("INPUT...", "STUDY", "INPUT OUTPUT").
  CommandSpec& Positionals(std::string what, int min, int max);
  CommandSpec& Text(const std::set<std::string>& names);
  CommandSpec& Numbers(const std::set<std::string>& names);
  CommandSpec& Integers(const std::set<std::string>& names);
  CommandSpec& Switches(const std::set<std::string>& names);
  CommandSpec& Repeatable(const std::string& name);  // a text option given any number of times
  CommandSpec& Choices(const std::string& name, std::vector<std::string> choices);
  CommandSpec& Extensions(const std::string& name, std::vector<std::string> extensions);  // e.g. {".png", ".jpg"}
  CommandSpec& Required(const std::string& name, std::string what);  // what: "--out FILE.png"

  // Parses the arguments after the command's words. InvalidArgument for an unknown option
  // (naming the closest one of this command), a missing value, a switch given a value, a
  // value that is not a number or not in its list, an output of the wrong type, a missing
  // required option, or too many or too few positionals.
  absl::StatusOr<CliArgs> Parse(const std::vector<std::string>& args) const;

  const std::string& name() const { return name_; }
  const std::string& usage() const { return usage_; }
  const OptionSpec* Find(absl::string_view option) const;
  // The option of this command nearest to `option` by edit distance, or "" if none is near.
  std::string Closest(absl::string_view option) const;

 private:
  OptionSpec& Add(const std::string& name, OptionKind kind);
  absl::Status CheckValue(const OptionSpec& o, const std::string& value) const;

  std::string name_, usage_, positional_what_;
  int min_positionals_ = 0, max_positionals_ = 0;
  std::vector<OptionSpec> options_;
};

// Levenshtein distance (insertions, deletions, substitutions, each 1).
int EditDistance(absl::string_view a, absl::string_view b);

// True when `path` ends in one of `extensions`, ignoring case.
bool HasExtension(absl::string_view path, const std::vector<std::string>& extensions);

// "PROGRAM: MESSAGE" and "see: PROGRAM COMMAND --help" on stderr; returns kExitUsage.
int ReportUsageError(absl::string_view program, absl::string_view command, const absl::Status& status);

class CommandLine {
 public:
  // `header`: the overview's first lines; `footer`: its last (global options).
  CommandLine(std::string program, std::string header, std::string footer = "");

  CommandLine& Add(CommandSpec spec);
  // Options that may come before the command (the client's --server ADDR); they are handed
  // to the command's parser with the rest, so the command must declare them too.
  CommandLine& Global(const std::set<std::string>& valued);

  struct Parsed {
    const CommandSpec* command = nullptr;  // null: nothing to run, exit with `exit_code`
    CliArgs args;                          // positional[0..] are the command's words
    int exit_code = 0;
  };
  // Reads argv (without the program name): `help [COMMAND]`, `--help`, `COMMAND --help`,
  // `version` and `--version` print to `out` and return exit 0; usage errors print to
  // `err` and return exit 2; otherwise the command and its parsed arguments.
  Parsed Parse(const std::vector<std::string>& argv, std::ostream& out, std::ostream& err) const;

  std::string Overview() const;
  const CommandSpec* Find(absl::string_view name) const;
  const std::string& program() const { return program_; }

 private:
  std::string GroupUsage(absl::string_view word) const;  // every command whose first word this is

  std::string program_, header_, footer_;
  std::vector<CommandSpec> commands_;
  std::set<std::string> globals_;
};

}  // namespace voxcast

#endif  // VOXCAST_COMMON_BASE_CLI_H_
