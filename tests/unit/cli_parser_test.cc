// The strict command-line parser (common/base/cli.h) both binaries use.
#include "common/base/cli.h"

#include <sstream>

#include <gtest/gtest.h>

#include "absl/strings/match.h"
#include "common/base/version.h"

namespace voxcast {
namespace {

CommandSpec Render() {
  CommandSpec c("render", "render INPUT --out FILE.png\n");
  c.Positionals("an INPUT", 1, 2)
      .Text({"tf", "size"})
      .Numbers({"azimuth", "elevation"})
      .Integers({"frame"})
      .Switches({"perspective", "no-shading"})
      .Repeatable("ingest-root")
      .Choices("mode", {"dvr", "mip"})
      .Extensions("out", {".png", ".jpg"})
      .Required("out", "--out FILE.png");
  return c;
}

std::string Error(const absl::StatusOr<CliArgs>& r) { return r.ok() ? "(parsed)" : std::string(r.status().message()); }

TEST(CliEditDistance, CountsInsertionsDeletionsAndSubstitutions) {
  EXPECT_EQ(EditDistance("azimuth", "azimuth"), 0);
  EXPECT_EQ(EditDistance("azimth", "azimuth"), 1);
  EXPECT_EQ(EditDistance("elevaton", "elevation"), 1);
  EXPECT_EQ(EditDistance("kitten", "sitting"), 3);
  EXPECT_EQ(EditDistance("", "abc"), 3);
}

TEST(CliParser, UnknownOptionNamesTheClosestOfThisCommand) {
  const CommandSpec c = Render();
  EXPECT_EQ(Error(c.Parse({"in", "--out", "x.png", "--azimth", "30"})),
            "unknown option --azimth for 'render' (did you mean --azimuth?)");
  EXPECT_EQ(Error(c.Parse({"in", "--out", "x.png", "--persp"})),
            "unknown option --persp for 'render' (did you mean --perspective?)");
  // Nothing near: no guess.
  EXPECT_EQ(Error(c.Parse({"in", "--out", "x.png", "--codebook-bits", "8"})), "unknown option --codebook-bits for 'render'");
}

TEST(CliParser, InlineAndSeparateValues) {
  auto r = Render().Parse({"in", "--out=x.png", "--azimuth", "-30", "--tf=a=b", "--size="});
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->Get("out"), "x.png");
  EXPECT_EQ(r->Get("azimuth"), "-30");  // a negative number is a value, not an option
  EXPECT_EQ(r->Get("tf"), "a=b");       // only the first '=' splits
  EXPECT_TRUE(r->options.count("size"));
  EXPECT_EQ(r->Get("size"), "");
  EXPECT_EQ(r->positional, std::vector<std::string>{"in"});
}

TEST(CliParser, RepeatedOptionsKeepEveryValueAndTheLastWins) {
  auto r = Render().Parse({"in", "--out", "a.png", "--ingest-root", "/a", "--ingest-root=/b", "--out", "b.png"});
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->GetAll("ingest-root"), (std::vector<std::string>{"/a", "/b"}));
  EXPECT_EQ(r->Get("out"), "b.png");
}

TEST(CliParser, SwitchesTakeNoValue) {
  auto r = Render().Parse({"in", "--perspective", "--out", "x.png"});
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_TRUE(r->Has("perspective"));
  EXPECT_FALSE(r->Has("no-shading"));
  EXPECT_EQ(Error(Render().Parse({"in", "--out", "x.png", "--perspective=1"})),
            "--perspective is a switch and takes no value (got '1')");
}

TEST(CliParser, MissingValue) {
  EXPECT_EQ(Error(Render().Parse({"in", "--out"})), "--out needs a value");
  EXPECT_EQ(Error(Render().Parse({"in", "--tf", "--out", "x.png"})), "--tf needs a value");
}

TEST(CliParser, ValuesAreChecked) {
  EXPECT_EQ(Error(Render().Parse({"in", "--out", "x.png", "--azimuth", "left"})), "--azimuth 'left' is not a number");
  EXPECT_EQ(Error(Render().Parse({"in", "--out", "x.png", "--frame", "1.5"})), "--frame '1.5' is not an integer");
  EXPECT_EQ(Error(Render().Parse({"in", "--out", "x.png", "--mode", "dvrr"})), "--mode 'dvrr': use dvr or mip");
  EXPECT_EQ(Error(Render().Parse({"in", "--out", "x.gif"})), "--out 'x.gif': 'render' writes .png or .jpg files here");
  EXPECT_TRUE(Render().Parse({"in", "--out", "X.PNG"}).ok()) << "extensions ignore case";
  EXPECT_FALSE(Render().Parse({"in", "--out", ".png"}).ok()) << "an extension alone is no file name";
  EXPECT_EQ(Error(Render().Parse({"in"})), "'render' needs --out FILE.png");
}

TEST(CliParser, PositionalCounts) {
  EXPECT_EQ(Error(Render().Parse({"--out", "x.png"})), "'render' needs an INPUT");
  EXPECT_TRUE(Render().Parse({"a", "b", "--out", "x.png"}).ok());
  EXPECT_EQ(Error(Render().Parse({"a", "b", "c", "--out", "x.png"})), "'render' takes an INPUT; 'c' is one argument too many");
  CommandSpec none("studies", "studies\n");
  none.Positionals("no arguments", 0, 0);
  EXPECT_EQ(Error(none.Parse({"x"})), "'studies' takes no arguments (got 'x')");
  // After "--" everything is positional, even what looks like an option.
  auto r = Render().Parse({"--out", "x.png", "--", "--odd-name"});
  ASSERT_TRUE(r.ok()) << r.status();
  EXPECT_EQ(r->positional, std::vector<std::string>{"--odd-name"});
}

CommandLine Program() {
  CommandLine cl("prog", " <command>\n");
  cl.Global({"server"});
  cl.Add(Render());
  CommandSpec studies("studies", "studies   list\n");
  studies.Positionals("no arguments", 0, 0).Required("server", "--server ADDR");
  cl.Add(std::move(studies));
  CommandSpec bench("bench codec", "bench codec [--json]\n");
  bench.Positionals("no arguments", 0, 0).Switches({"json"});
  cl.Add(std::move(bench));
  return cl;
}

struct Outcome {
  CommandLine::Parsed parsed;
  std::string out, err;
};

Outcome ParseArgv(const std::vector<std::string>& argv) {
  static const CommandLine* cl = new CommandLine(Program());
  std::ostringstream out, err;
  Outcome o{cl->Parse(argv, out, err), "", ""};
  o.out = out.str();
  o.err = err.str();
  return o;
}

TEST(CliCommandLine, FindsTheCommandAndKeepsItsWordsFirst) {
  Outcome o = ParseArgv({"bench", "codec", "--json"});
  ASSERT_NE(o.parsed.command, nullptr) << o.err;
  EXPECT_EQ(o.parsed.command->name(), "bench codec");
  EXPECT_EQ(o.parsed.args.positional, (std::vector<std::string>{"bench", "codec"}));
  EXPECT_TRUE(o.parsed.args.Has("json"));
}

TEST(CliCommandLine, GlobalsBeforeOrAfterTheCommand) {
  for (const auto& argv : {std::vector<std::string>{"--server", "h:1", "studies"}, {"studies", "--server", "h:1"},
                           {"--server=h:1", "studies"}}) {
    Outcome o = ParseArgv(argv);
    ASSERT_NE(o.parsed.command, nullptr) << o.err;
    EXPECT_EQ(o.parsed.args.Get("server"), "h:1");
  }
  Outcome o = ParseArgv({"studies"});
  EXPECT_EQ(o.parsed.command, nullptr);
  EXPECT_EQ(o.parsed.exit_code, kExitUsage);
  EXPECT_EQ(o.err, "prog: 'studies' needs --server ADDR\nsee: prog studies --help\n");
  // A global the command does not take is refused by the command.
  o = ParseArgv({"--server", "h:1", "render", "in", "--out", "x.png"});
  EXPECT_EQ(o.parsed.exit_code, kExitUsage);
  EXPECT_TRUE(absl::StrContains(o.err, "unknown option --server for 'render'")) << o.err;
}

TEST(CliCommandLine, HelpAndVersion) {
  for (const auto& argv : {std::vector<std::string>{"render", "--help"}, {"help", "render"}, {"render", "in", "-h"}}) {
    Outcome o = ParseArgv(argv);
    EXPECT_EQ(o.parsed.command, nullptr);
    EXPECT_EQ(o.parsed.exit_code, 0);
    EXPECT_EQ(o.out, "usage: prog render INPUT --out FILE.png\n");
    EXPECT_EQ(o.err, "");
  }
  Outcome o = ParseArgv({"help", "bench", "codec"});
  EXPECT_EQ(o.out, "usage: prog bench codec [--json]\n");
  for (const auto& argv : {std::vector<std::string>{"help"}, {"--help"}}) {
    o = ParseArgv(argv);
    EXPECT_EQ(o.parsed.exit_code, 0);
    EXPECT_TRUE(absl::StartsWith(o.out, "usage: prog <command>\n  render INPUT")) << o.out;
    EXPECT_TRUE(absl::StrContains(o.out, "  studies   list\n")) << o.out;
  }
  for (const auto& argv : {std::vector<std::string>{"version"}, {"--version"}}) {
    o = ParseArgv(argv);
    EXPECT_EQ(o.parsed.exit_code, 0);
    EXPECT_EQ(o.out, std::string(kVoxcastVersion) + "\n");
  }
  o = ParseArgv({});
  EXPECT_EQ(o.parsed.exit_code, kExitUsage);
  EXPECT_TRUE(absl::StartsWith(o.err, "usage: prog")) << "no command: the overview, on stderr";
}

TEST(CliCommandLine, UnknownCommandsAndGroups) {
  Outcome o = ParseArgv({"rendr"});
  EXPECT_EQ(o.parsed.exit_code, kExitUsage);
  EXPECT_EQ(o.err, "prog: unknown command 'rendr' (did you mean render?)\nsee: prog --help\n");
  o = ParseArgv({"bench"});
  EXPECT_EQ(o.err, "prog: 'bench' takes one of codec\nsee: prog bench --help\n");
  o = ParseArgv({"bench", "--help"});
  EXPECT_EQ(o.parsed.exit_code, 0);
  EXPECT_EQ(o.out, "usage: prog\n  bench codec [--json]\n");
  o = ParseArgv({"--bogus", "render"});
  EXPECT_EQ(o.parsed.exit_code, kExitUsage);
  EXPECT_TRUE(absl::StrContains(o.err, "unknown option --bogus before the command")) << o.err;
}

}  // namespace
}  // namespace voxcast
