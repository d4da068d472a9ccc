// voxcast: the thin client and local tools.
#include <exception>
#include <iostream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "absl/strings/str_cat.h"
#include "client/lib/client.h"
#include "common/base/cli_args.h"
#include "common/volume/study_json.h"
#include "common/volume/volume_io.h"

namespace voxcast {
namespace {

constexpr char kUsage[] =
    "usage: voxcast [--server ADDR] <command> [options]\n"
    "  info PATH... [--series UID] [--geometry acquired|resample|refuse]\n"
    "        JSON summary of a DICOM folder/files, NIfTI, NRRD or MetaImage study\n"
    "  --server ADDR server-info      version and capabilities of a running server\n";

int Fail(const absl::Status& s) {
  std::cerr << "voxcast: " << s.message() << "\n";
  return 1;
}

int Info(const CliArgs& args) {
  if (args.positional.size() < 2) return Fail(absl::InvalidArgumentError("info needs a PATH"));
  LoadOptions o;
  o.dicom.series_uid = args.Get("series");
  // info describes the study as acquired; `acquisition` says whether it is regular.
  o.dicom.irregular = IrregularGeometry::kAcquired;
  if (args.Has("geometry")) {
    auto g = ParseIrregularGeometry(args.Get("geometry"));
    if (!g.ok()) return Fail(g.status());
    o.dicom.irregular = *g;
  }
  std::vector<std::string> inputs(args.positional.begin() + 1, args.positional.end());
  auto study = LoadStudy(inputs, o);
  if (!study.ok()) return Fail(study.status());
  std::cout << StudySummaryJson(*study, inputs[0]) << std::endl;
  return 0;
}

int ServerInfo(const CliArgs& args) {
  if (!args.Has("server")) return Fail(absl::InvalidArgumentError("server-info needs --server ADDR"));
  VoxcastClient client(args.Get("server"));
  auto info = client.GetServerInfo();
  if (!info.ok()) return Fail(info.status());
  nlohmann::json j = {{"version", info->version()}, {"uptime_s", info->uptime_s()}};
  j["input_formats"] = std::vector<std::string>(info->input_formats().begin(), info->input_formats().end());
  std::cout << j.dump() << std::endl;
  return 0;
}

int Main(int argc, char** argv) {
  std::vector<std::string> raw(argv + 1, argv + argc);
  auto args = ParseCliArgs(raw, {"server", "series", "geometry"}, {"help"});
  if (!args.ok()) {
    std::cerr << "voxcast: " << args.status().message() << "\n" << kUsage;
    return 2;
  }
  if (args->positional.empty() || args->Has("help")) {
    std::cerr << kUsage;
    return args->Has("help") ? 0 : 2;
  }
  const std::string& cmd = args->positional[0];
  if (cmd == "info") return Info(*args);
  if (cmd == "server-info") return ServerInfo(*args);
  std::cerr << "voxcast: unknown command '" << cmd << "'\n" << kUsage;
  return 2;
}

}  // namespace
}  // namespace voxcast

int main(int argc, char** argv) {
  try {
    return voxcast::Main(argc, argv);
  } catch (const std::exception& e) {
    std::cerr << "voxcast: internal error: " << e.what() << "\n";
    return 1;
  }
}
