// voxcast: the thin client and local tools.
#include <cmath>
#include <exception>
#include <iostream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "absl/strings/str_cat.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_split.h"
#include "client/lib/client.h"
#include "client/remote.h"
#include "client/slice.h"
#include "common/codec/esw/decoder.h"
#include "common/codec/keyblock/decoder.h"
#include "common/base/cli.h"
#include "common/base/cli_args.h"
#include "common/base/heap.h"
#include "common/metrics/metrics.h"
#include "common/volume/box.h"
#include "common/volume/nrrd.h"
#include "common/volume/study_json.h"
#include "common/volume/volume_io.h"

namespace voxcast {
namespace {

// The local commands; the remote ones are RemoteCommands() (client/remote.cc).
CommandLine ClientCommandLine() {
  CommandLine cl("voxcast", " [--server ADDR [--tls-ca CA.pem] [--token T]] <command> [options]\n",
                 "  --server ADDR     the server of a remote command, before or after the command\n"
                 "  --tls-ca CA.pem   talk TLS to the server, trusting the CA certificates in CA.pem\n"
                 "  --token T         bearer token for a server with --auth-tokens (else $VOXCAST_TOKEN, which\n"
                 "                    keeps it out of process listings)\n");
  cl.Global({"server", "tls-ca", "token"});
  const std::vector<std::string> geometry = {"acquired", "resample", "refuse"};
  cl.Add(CommandSpec("info",
                     "info PATH... [--series UID] [--geometry acquired|resample|refuse]\n"
                     "      JSON summary of a DICOM folder/files, NIfTI, NRRD, MetaImage or NumPy study, or an\n"
                     "      .esw or .kbk file (its coding too)\n")
             .Positionals("a PATH", 1, CommandSpec::kAny)
             .Text({"series"})
             .Choices("geometry", geometry));
  cl.Add(CommandSpec("decode",
                     "decode FILE.esw|FILE.kbk OUT.nrrd|OUT.nrrd.gz [--frame T] [--region x0,y0,z0,x1,y1,z1]\n"
                     "      decode locally: every frame, one frame, or a box [x0,x1) x [y0,y1) x [z0,z1) of one\n")
             .Positionals("FILE.esw|FILE.kbk and OUT.nrrd", 2, 2)
             .Integers({"frame"})
             .Text({"region"}));
  cl.Add(CommandSpec("compare",
                     "compare ORIGINAL RECONSTRUCTION   error of a reconstruction (any input format, .esw or .kbk):\n"
                     "      psnr_range_db, psnr_bits_db, max_abs_err, abs_err_p99, abs_err_p999, mse, per frame and in total\n")
             .Positionals("ORIGINAL and RECONSTRUCTION", 2, 2));
  cl.Add(CommandSpec("server-info", "--server ADDR server-info                 version and capabilities of a running server\n")
             .Positionals("no arguments", 0, 0)
             .Text({"tls-ca", "token"})
             .Required("server", "--server ADDR (the server to ask)"));
  for (CommandSpec& c : RemoteCommands()) cl.Add(std::move(c));
  for (CommandSpec& c : SliceCommands()) cl.Add(std::move(c));
  return cl;
}

int Fail(const absl::Status& s) {
  std::cerr << "voxcast: " << s.message() << "\n";
  return 1;
}

int Info(const CliArgs& args) {
  LoadOptions o;
  o.dicom.series_uid = args.Get("series");
  // info describes the study as acquired; `acquisition` says whether it is regular.
  o.dicom.irregular = IrregularGeometry::kAcquired;
  if (args.Has("geometry")) {
    auto g = ParseIrregularGeometry(args.Get("geometry"));
    if (!g.ok()) return ReportUsageError("voxcast", "info", g.status());
    o.dicom.irregular = *g;
  }
  std::vector<std::string> inputs(args.positional.begin() + 1, args.positional.end());
  if (inputs.size() == 1 && esw::IsEswFile(inputs[0])) {
    auto reader = esw::EswReader::OpenFile(inputs[0]);
    if (!reader.ok()) return Fail(reader.status());
    std::cout << esw::EswSummaryJson(**reader, inputs[0]) << std::endl;
    return 0;
  }
  if (inputs.size() == 1 && keyblock::IsKeyBlockFile(inputs[0])) {
    auto reader = keyblock::KeyBlockReader::OpenFile(inputs[0]);
    if (!reader.ok()) return Fail(reader.status());
    std::cout << keyblock::KeyBlockSummaryJson(**reader, inputs[0]) << std::endl;
    return 0;
  }
  auto study = LoadStudy(inputs, o);
  if (!study.ok()) return Fail(study.status());
  std::cout << StudySummaryJson(*study, inputs[0]) << std::endl;
  return 0;
}

// --frame T and --region x0,y0,z0,x1,y1,z1 against a study's dims; frame -1: every frame.
absl::Status FrameAndRegion(const CliArgs& args, const Dims& d, int64_t& frame, Box& box) {
  frame = -1;
  if (args.Has("frame") && (!absl::SimpleAtoi(args.Get("frame"), &frame) || frame < 0 || frame >= d.t)) {
    return absl::InvalidArgumentError(absl::StrCat("--frame must be 0..", d.t - 1));
  }
  box = WholeFrame(d);
  if (args.Has("region")) {
    std::vector<std::string> parts = absl::StrSplit(args.Get("region"), ',');
    int64_t v[6];
    bool ok = parts.size() == 6;
    for (size_t i = 0; ok && i < 6; ++i) ok = absl::SimpleAtoi(parts[i], &v[i]);
    if (!ok) return absl::InvalidArgumentError("--region must be x0,y0,z0,x1,y1,z1");
    box = Box{{v[0], v[1], v[2]}, {v[3], v[4], v[5]}};
    if (frame < 0) frame = 0;
  }
  return absl::OkStatus();
}

int Decode(const CliArgs& args) {
  const std::string& in = args.positional[1];
  const std::string& out = args.positional[2];
  // WriteNrrd writes an attached NRRD (gzip-encoded data for a name ending in .gz).
  if (!HasExtension(out, {".nrrd", ".nrrd.gz"})) {
    return ReportUsageError("voxcast", "decode",
                            absl::InvalidArgumentError(absl::StrCat("OUT '", out, "': decode writes a .nrrd or .nrrd.gz file")));
  }
  int64_t frame;
  Box box;
  nlohmann::json j;
  absl::StatusOr<Study> study;
  if (keyblock::IsKeyBlockFile(in)) {
    auto reader = keyblock::KeyBlockReader::OpenFile(in);
    if (!reader.ok()) return Fail(reader.status());
    if (auto s = FrameAndRegion(args, (*reader)->index().dims, frame, box); !s.ok()) return Fail(s);
    study = frame < 0 ? (*reader)->DecodeAll() : (*reader)->DecodeRegion(frame, box);
    j = {{"bytes_read", (*reader)->bytes_read()}, {"file_bytes", (*reader)->file_bytes()}};
  } else {
    auto reader = esw::EswReader::OpenFile(in);
    if (!reader.ok()) return Fail(reader.status());
    if (auto s = FrameAndRegion(args, (*reader)->dims(), frame, box); !s.ok()) return Fail(s);
    study = frame < 0 ? (*reader)->DecodeAll() : (*reader)->DecodeRegion(frame, box);
    const esw::EswReaderStats st = (*reader)->stats();
    j = {{"bytes_read", st.bytes_read},
         {"file_bytes", (*reader)->file_bytes()},
         {"units_read", st.units_read},
         {"cubes_decoded", st.cubes_decoded}};
  }
  if (!study.ok()) return Fail(study.status());
  if (auto s = WriteNrrd(*study, out, {.gzip = out.ends_with(".gz")}); !s.ok()) return Fail(s);
  j["out"] = out;
  j["dims"] = {study->dims().x, study->dims().y, study->dims().z, study->dims().t};
  j["frame"] = frame;
  std::cout << j.dump() << std::endl;
  return 0;
}

absl::StatusOr<Study> LoadAny(const std::string& path) {
  if (esw::IsEswFile(path)) {
    auto reader = esw::EswReader::OpenFile(path);
    if (!reader.ok()) return reader.status();
    return (*reader)->DecodeAll();
  }
  if (keyblock::IsKeyBlockFile(path)) {
    auto reader = keyblock::KeyBlockReader::OpenFile(path);
    if (!reader.ok()) return reader.status();
    return (*reader)->DecodeAll();
  }
  return LoadStudy(path);
}

int Compare(const CliArgs& args) {
  auto a = LoadAny(args.positional[1]);
  if (!a.ok()) return Fail(a.status());
  auto b = LoadAny(args.positional[2]);
  if (!b.ok()) return Fail(b.status());
  auto e = CompareStudies(*a, *b);
  if (!e.ok()) return Fail(e.status());
  // JSON has no infinities: +inf PSNR (identical) and +inf errors (non-finite voxels) are null,
  // with nonfinite_voxels saying which.
  auto number = [](double v) { return std::isfinite(v) ? nlohmann::json(v) : nlohmann::json(nullptr); };
  auto row = [&](const VolumeError& v) {
    return nlohmann::json{{"psnr_range_db", number(v.psnr_range_db)},
                          {"psnr_bits_db", number(v.psnr_bits_db)},
                          {"max_abs_err", number(v.max_abs_err)},
                          {"abs_err_p99", number(v.abs_err_p99)},
                          {"abs_err_p999", number(v.abs_err_p999)},
                          {"mse", number(v.mse)},
                          {"nonfinite_voxels", v.nonfinite}};
  };
  nlohmann::json j = row(e->total);
  j["lossless"] = e->total.mse == 0 && e->total.nonfinite == 0;
  j["units"] = "stored values of the original";
  j["frames"] = nlohmann::json::array();
  for (const auto& f : e->frames) j["frames"].push_back(row(f));
  std::cout << j.dump() << std::endl;
  return 0;
}

int ServerInfo(const CliArgs& args) {
  VoxcastClient client(args.Get("server"),
                       ClientOptions{args.Get("tls-ca"), TokenFromFlagOrEnvironment(args.Get("token"))});
  auto info = client.GetServerInfo();
  if (!info.ok()) return Fail(info.status());
  nlohmann::json j = {{"version", info->version()}, {"uptime_s", info->uptime_s()}};
  j["input_formats"] = std::vector<std::string>(info->input_formats().begin(), info->input_formats().end());
  j["render_workers"] = info->render_workers();
  j["cache_mb"] = (info->cache_bytes() + info->cache_external_bytes()) / 1048576.0;
  j["cache_budget_mb"] = info->cache_budget_bytes() / 1048576.0;
  j["resident_mb"] = info->resident_bytes() / 1048576.0;
  j["max_pixels"] = info->max_pixels();
  j["max_study_bytes"] = info->max_study_bytes();
  j["render_backend"] = info->render_backend();
  j["renderer"] = info->renderer();
  j["full_quality_source"] = info->full_quality_source();
  std::cout << j.dump() << std::endl;
  return 0;
}

int Main(int argc, char** argv) {
  static const CommandLine* command_line = new CommandLine(ClientCommandLine());
  const CommandLine::Parsed parsed = command_line->Parse({argv + 1, argv + argc}, std::cout, std::cerr);
  if (parsed.command == nullptr) return parsed.exit_code;
  const CliArgs& args = parsed.args;
  const std::string& cmd = parsed.command->name();
  if (cmd == "info") return Info(args);
  if (cmd == "decode") return Decode(args);
  if (cmd == "compare") return Compare(args);
  if (cmd == "server-info") return ServerInfo(args);
  if (int rc = RunSliceCommand(args); rc != -1) return rc;
  return RunRemote(args);
}

}  // namespace
}  // namespace voxcast

int main(int argc, char** argv) {
  voxcast::RetainFreedMemory();
  try {
    return voxcast::Main(argc, argv);
  } catch (const std::exception& e) {
    std::cerr << "voxcast: internal error: " << e.what() << "\n";
    return 1;
  }
}
