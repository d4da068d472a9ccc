#include "common/base/cli.h"

#include <algorithm>
#include <iostream>

#include "absl/strings/ascii.h"
#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "absl/strings/str_split.h"
#include "common/base/version.h"

namespace voxcast {

int EditDistance(absl::string_view a, absl::string_view b) {
  std::vector<int> row(b.size() + 1);
  for (size_t j = 0; j <= b.size(); ++j) row[j] = static_cast<int>(j);
  for (size_t i = 1; i <= a.size(); ++i) {
    int diagonal = row[0];
    row[0] = static_cast<int>(i);
    for (size_t j = 1; j <= b.size(); ++j) {
      const int above = row[j];
      row[j] = std::min({row[j] + 1, row[j - 1] + 1, diagonal + (a[i - 1] == b[j - 1] ? 0 : 1)});
      diagonal = above;
    }
  }
  return row[b.size()];
}

bool HasExtension(absl::string_view path, const std::vector<std::string>& extensions) {
  for (const std::string& e : extensions) {
    if (path.size() > e.size() && absl::EndsWithIgnoreCase(path, e)) return true;
  }
  return false;
}

int ReportUsageError(absl::string_view program, absl::string_view command, const absl::Status& status) {
  std::cerr << program << ": " << status.message() << "\n"
            << "see: " << program << (command.empty() ? "" : " ") << command << " --help\n";
  return kExitUsage;
}

namespace {

// "a, b or c"
std::string OneOf(const std::vector<std::string>& items) {
  if (items.size() < 2) return absl::StrJoin(items, "");
  return absl::StrCat(absl::StrJoin(items.begin(), items.end() - 1, ", "), " or ", items.back());
}

bool LooksLikeOption(absl::string_view s) { return s.size() > 2 && absl::StartsWith(s, "--"); }

}  // namespace

CommandSpec::CommandSpec(std::string name, std::string usage) : name_(std::move(name)), usage_(std::move(usage)) {}

CommandSpec& CommandSpec::Positionals(std::string what, int min, int max) {
  positional_what_ = std::move(what);
  min_positionals_ = min;
  max_positionals_ = max;
  return *this;
}

OptionSpec& CommandSpec::Add(const std::string& name, OptionKind kind) {
  for (OptionSpec& o : options_) {
    if (o.name == name) {
      o.kind = kind;
      return o;
    }
  }
  options_.push_back({.name = name, .kind = kind});
  return options_.back();
}

CommandSpec& CommandSpec::Text(const std::set<std::string>& names) {
  for (const auto& n : names) Add(n, OptionKind::kText);
  return *this;
}
CommandSpec& CommandSpec::Numbers(const std::set<std::string>& names) {
  for (const auto& n : names) Add(n, OptionKind::kNumber);
  return *this;
}
CommandSpec& CommandSpec::Integers(const std::set<std::string>& names) {
  for (const auto& n : names) Add(n, OptionKind::kInteger);
  return *this;
}
CommandSpec& CommandSpec::Switches(const std::set<std::string>& names) {
  for (const auto& n : names) Add(n, OptionKind::kSwitch);
  return *this;
}
CommandSpec& CommandSpec::Repeatable(const std::string& name) {
  Add(name, OptionKind::kText).repeatable = true;
  return *this;
}
CommandSpec& CommandSpec::Choices(const std::string& name, std::vector<std::string> choices) {
  OptionSpec* o = const_cast<OptionSpec*>(Find(name));
  if (o == nullptr) o = &Add(name, OptionKind::kText);
  o->choices = std::move(choices);
  return *this;
}
CommandSpec& CommandSpec::Extensions(const std::string& name, std::vector<std::string> extensions) {
  OptionSpec* o = const_cast<OptionSpec*>(Find(name));
  if (o == nullptr) o = &Add(name, OptionKind::kText);
  o->extensions = std::move(extensions);
  return *this;
}
CommandSpec& CommandSpec::Required(const std::string& name, std::string what) {
  OptionSpec* o = const_cast<OptionSpec*>(Find(name));
  if (o == nullptr) o = &Add(name, OptionKind::kText);
  o->required = std::move(what);
  return *this;
}

const OptionSpec* CommandSpec::Find(absl::string_view option) const {
  for (const OptionSpec& o : options_) {
    if (o.name == option) return &o;
  }
  return nullptr;
}

std::string CommandSpec::Closest(absl::string_view option) const {
  std::string best;
  int best_distance = 1 << 30;
  for (const OptionSpec& o : options_) {
    int d = EditDistance(option, o.name);
    // A prefix of a longer name (--persp) is as good as one typo.
    if (option.size() >= 3 && absl::StartsWith(o.name, option)) d = std::min(d, 1);
    if (d < best_distance) {
      best_distance = d;
      best = o.name;
    }
  }
  // Near enough to be a typo: up to a third of the name's letters, at least 2.
  const int limit = std::max<int>(2, static_cast<int>(option.size()) / 3);
  return best_distance <= limit && best_distance < static_cast<int>(option.size()) ? best : "";
}

absl::Status CommandSpec::CheckValue(const OptionSpec& o, const std::string& value) const {
  if (o.kind == OptionKind::kNumber) {
    double v;
    if (!absl::SimpleAtod(value, &v)) return absl::InvalidArgumentError(absl::StrCat("--", o.name, " '", value, "' is not a number"));
  } else if (o.kind == OptionKind::kInteger) {
    int64_t v;
    if (!absl::SimpleAtoi(value, &v)) {
      return absl::InvalidArgumentError(absl::StrCat("--", o.name, " '", value, "' is not an integer"));
    }
  }
  if (!o.choices.empty() && std::find(o.choices.begin(), o.choices.end(), value) == o.choices.end()) {
    return absl::InvalidArgumentError(absl::StrCat("--", o.name, " '", value, "': use ", OneOf(o.choices)));
  }
  if (!o.extensions.empty() && !HasExtension(value, o.extensions)) {
    return absl::InvalidArgumentError(
        absl::StrCat("--", o.name, " '", value, "': '", name_, "' writes ", OneOf(o.extensions), " files here"));
  }
  return absl::OkStatus();
}

absl::StatusOr<CliArgs> CommandSpec::Parse(const std::vector<std::string>& args) const {
  CliArgs out;
  bool options_done = false;  // after "--", everything is positional
  for (size_t i = 0; i < args.size(); ++i) {
    const std::string& a = args[i];
    if (options_done || !LooksLikeOption(a)) {
      if (a == "--" && !options_done) {
        options_done = true;
        continue;
      }
      out.positional.push_back(a);
      continue;
    }
    std::string name = a.substr(2), value;
    const size_t eq = name.find('=');
    const bool inline_value = eq != std::string::npos;
    if (inline_value) {
      value = name.substr(eq + 1);
      name = name.substr(0, eq);
    }
    const OptionSpec* o = Find(name);
    if (o == nullptr) {
      const std::string near = Closest(name);
      return absl::InvalidArgumentError(absl::StrCat("unknown option --", name, " for '", name_, "'",
                                                     near.empty() ? "" : absl::StrCat(" (did you mean --", near, "?)")));
    }
    if (o->kind == OptionKind::kSwitch) {
      if (inline_value) {
        return absl::InvalidArgumentError(absl::StrCat("--", name, " is a switch and takes no value (got '", value, "')"));
      }
      out.switches.insert(name);
      continue;
    }
    if (!inline_value) {
      if (i + 1 >= args.size() || LooksLikeOption(args[i + 1])) {
        return absl::InvalidArgumentError(absl::StrCat("--", name, " needs a value"));
      }
      value = args[++i];
    }
    if (absl::Status s = CheckValue(*o, value); !s.ok()) return s;
    out.options[name] = value;
    out.repeated[name].push_back(value);
  }
  for (const OptionSpec& o : options_) {
    if (!o.required.empty() && !out.Has(o.name)) {
      return absl::InvalidArgumentError(absl::StrCat("'", name_, "' needs ", o.required));
    }
  }
  const int n = static_cast<int>(out.positional.size());
  if (n < min_positionals_) {
    return absl::InvalidArgumentError(absl::StrCat("'", name_, "' needs ", positional_what_));
  }
  if (max_positionals_ != kAny && n > max_positionals_) {
    return absl::InvalidArgumentError(
        max_positionals_ == 0
            ? absl::StrCat("'", name_, "' takes no arguments (got '", out.positional[0], "')")
            : absl::StrCat("'", name_, "' takes ", positional_what_, "; '", out.positional[max_positionals_],
                           "' is one argument too many"));
  }
  return out;
}

CommandLine::CommandLine(std::string program, std::string header, std::string footer)
    : program_(std::move(program)), header_(std::move(header)), footer_(std::move(footer)) {}

CommandLine& CommandLine::Add(CommandSpec spec) {
  commands_.push_back(std::move(spec));
  return *this;
}

CommandLine& CommandLine::Global(const std::set<std::string>& valued) {
  globals_.insert(valued.begin(), valued.end());
  return *this;
}

const CommandSpec* CommandLine::Find(absl::string_view name) const {
  for (const CommandSpec& c : commands_) {
    if (c.name() == name) return &c;
  }
  return nullptr;
}

namespace {

// Each line of `text` indented by `indent`.
std::string Indented(absl::string_view text, absl::string_view indent) {
  std::string out;
  for (absl::string_view line : absl::StrSplit(absl::StripSuffix(text, "\n"), '\n')) absl::StrAppend(&out, indent, line, "\n");
  return out;
}

}  // namespace

std::string CommandLine::Overview() const {
  std::string out = absl::StrCat("usage: ", program_, header_);
  for (const CommandSpec& c : commands_) absl::StrAppend(&out, Indented(c.usage(), "  "));
  absl::StrAppend(&out, "  help [COMMAND] | COMMAND --help | version | --version\n", footer_);
  return out;
}

std::string CommandLine::GroupUsage(absl::string_view word) const {
  std::string out;
  for (const CommandSpec& c : commands_) {
    if (absl::StartsWith(c.name(), absl::StrCat(word, " "))) absl::StrAppend(&out, Indented(c.usage(), "  "));
  }
  return out;
}

CommandLine::Parsed CommandLine::Parse(const std::vector<std::string>& argv, std::ostream& out, std::ostream& err) const {
  Parsed p;
  auto usage_error = [&](absl::string_view command, const std::string& message) {
    err << program_ << ": " << message << "\n"
        << "see: " << program_ << (command.empty() ? "" : " ") << command << " --help\n";
    p.exit_code = kExitUsage;
    return p;
  };
  auto done = [&](const std::string& text) {
    out << text;
    p.exit_code = 0;
    return p;
  };
  // Options before the command: --help, --version and the globals.
  std::vector<std::string> globals;
  size_t i = 0;
  for (; i < argv.size() && (LooksLikeOption(argv[i]) || argv[i] == "-h"); ++i) {
    const std::string& a = argv[i];
    if (a == "--help" || a == "-h") return done(Overview());
    if (a == "--version") return done(absl::StrCat(kVoxcastVersion, "\n"));
    const std::string name = a.substr(2, a.find('=') == std::string::npos ? std::string::npos : a.find('=') - 2);
    if (!globals_.count(name)) {
      return usage_error("", absl::StrCat("unknown option --", name, " before the command (", program_,
                                          " [options] COMMAND [its options])"));
    }
    globals.push_back(a);
    if (a.find('=') != std::string::npos) continue;
    if (i + 1 >= argv.size() || LooksLikeOption(argv[i + 1])) return usage_error("", absl::StrCat("--", name, " needs a value"));
    globals.push_back(argv[++i]);
  }
  if (i >= argv.size()) {
    if (!globals.empty()) return usage_error("", "no command");
    err << Overview();
    p.exit_code = kExitUsage;
    return p;
  }
  const std::string& word = argv[i];
  const bool group = !GroupUsage(word).empty();
  if (word == "version") return done(absl::StrCat(kVoxcastVersion, "\n"));
  if (word == "help") {
    if (i + 1 >= argv.size()) return done(Overview());
    std::string name = argv[i + 1];
    if (const CommandSpec* c = i + 2 < argv.size() ? Find(name + " " + argv[i + 2]) : nullptr) {
      return done(absl::StrCat("usage: ", program_, " ", c->usage()));
    }
    if (const CommandSpec* c = Find(name)) return done(absl::StrCat("usage: ", program_, " ", c->usage()));
    if (!GroupUsage(name).empty()) return done(absl::StrCat("usage: ", program_, "\n", GroupUsage(name)));
    return usage_error("", absl::StrCat("help: unknown command '", name, "'"));
  }
  const CommandSpec* command = Find(word);
  size_t words = 1;
  if (command == nullptr && group) {
    if (i + 1 < argv.size()) command = Find(word + " " + argv[i + 1]);
    words = 2;
    if (command == nullptr) {
      if (i + 1 < argv.size() && (argv[i + 1] == "--help" || argv[i + 1] == "-h")) {
        return done(absl::StrCat("usage: ", program_, "\n", GroupUsage(word)));
      }
      std::vector<std::string> subs;
      for (const CommandSpec& c : commands_) {
        if (absl::StartsWith(c.name(), word + " ")) subs.push_back(c.name().substr(word.size() + 1));
      }
      return usage_error(word, absl::StrCat(i + 1 < argv.size() ? absl::StrCat("unknown command '", word, " ", argv[i + 1], "'; '")
                                                                : "'",
                                            word, "' takes one of ", OneOf(subs)));
    }
  }
  if (command == nullptr) {
    std::string near;
    int best = 3;
    for (const CommandSpec& c : commands_) {
      const std::string first = c.name().substr(0, c.name().find(' '));
      if (const int d = EditDistance(word, first); d < best) best = d, near = first;
    }
    return usage_error("", absl::StrCat("unknown command '", word, "'", near.empty() ? "" : absl::StrCat(" (did you mean ", near, "?)")));
  }
  std::vector<std::string> rest(argv.begin() + static_cast<std::ptrdiff_t>(i + words), argv.end());
  for (const std::string& a : rest) {
    if (a == "--") break;
    if (a == "--help" || a == "-h") return done(absl::StrCat("usage: ", program_, " ", command->usage()));
  }
  globals.insert(globals.end(), rest.begin(), rest.end());
  absl::StatusOr<CliArgs> args = command->Parse(globals);
  if (!args.ok()) return usage_error(command->name(), std::string(args.status().message()));
  p.command = command;
  p.args = *std::move(args);
  std::vector<std::string> positional = absl::StrSplit(command->name(), ' ');
  positional.insert(positional.end(), p.args.positional.begin(), p.args.positional.end());
  p.args.positional = std::move(positional);
  return p;
}

}  // namespace voxcast
