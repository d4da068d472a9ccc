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
#include "common/codec/esw/decoder.h"
#include "common/codec/keyblock/decoder.h"
#include "common/base/cli_args.h"
#include "common/base/heap.h"
#include "common/metrics/metrics.h"
#include "common/volume/box.h"
#include "common/volume/nrrd.h"
#include "common/volume/study_json.h"
#include "common/volume/volume_io.h"

namespace voxcast {
namespace {

constexpr char kUsage[] =
    "usage: voxcast [--server ADDR [--tls-ca CA.pem] [--token T]] <command> [options]\n"
    "  info PATH... [--series UID] [--geometry acquired|resample|refuse]\n"
    "        JSON summary of a DICOM folder/files, NIfTI, NRRD, MetaImage or NumPy study, or an\n"
    "        .esw file (its coding too)\n"
    "  decode FILE.esw|FILE.kbk OUT.nrrd [--frame T] [--region x0,y0,z0,x1,y1,z1]\n"
    "        decode locally: every frame, one frame, or a box [x0,x1) x [y0,y1) x [z0,z1) of one\n"
    "  compare ORIGINAL RECONSTRUCTION   error of a reconstruction (any input format or .esw):\n"
    "        psnr_range_db, psnr_bits_db, max_abs_err, mse, per frame and in total\n"
    "  --server ADDR server-info      version and capabilities of a running server\n"
    "  --server ADDR health                          grpc.health.v1 check: {\"serving\": true}\n"
    "  --server ADDR studies                         the server's studies, one JSON line each\n"
    "  --server ADDR study STUDY | delete STUDY\n"
    "  --server ADDR ingest PATH [--upload] [--series UID]\n"
    "  --server ADDR ingest --pacs http://HOST:PORT/dicom-web|dicom://AET@HOST:PORT --study UID [--series UID]\n"
    "        from a PACS over DICOMweb (QIDO-RS, WADO-RS) or DIMSE C-GET\n"
    "        PATH on the server (default) or streamed from here (--upload); prints study_id\n"
    "  --server ADDR encode STUDY --codec esw|keyblock [encoder flags of voxcast-server encode]\n"
    "        runs an encode job on the server with a progress bar; exits when it ends\n"
    "  --server ADDR render STUDY --out FILE.png|.jpg|.exr [render flags of voxcast-server render]\n"
    "        [--codec esw|keyblock|original] [--quality Q]\n"
    "        [--cluster-tf ID [--clusters N] [--bandwidth-lh PERCENT] [--cluster-opacity ID=A,...]]\n"
    "        an automatic TF (tf), re-cut, re-clustered or edited\n"
    "  --server ADDR tf STUDY [--frame T] [--clusters N] [--bandwidth-lh PERCENT] [--three-step\n"
    "        [--bandwidth-xyz MM]] [--out tf.json] [--histogram lh.png]\n"
    "        the server designs an automatic transfer function (thesis ch. 4); prints its tf_id\n"
    "  --server ADDR vessels STUDY --seed-range LO,HI --allowed LO,HI [--crop x0,y0,z0,x1,y1,z1]\n"
    "        [--root X,Y,Z] [--max-diff D] [--min-voxels N] [--frame T] [--out tree.json]\n"
    "        the server models a vessel tree (thesis §5.1); prints its tree_id\n"
    "  --server ADDR flow STUDY --tree ID --q0 ML_PER_S --v0 ML --frames N [--out-dir DIR]\n"
    "        [--turn DEG] [view flags] [--quiet]   a contrast-flow simulation session (§5.2-5.3):\n"
    "        trails over a MIP, one step per control, the view turning DEG per step\n"
    "  --server ADDR play STUDY [render flags] [--loops N] [--out-dir DIR] [--quiet]\n"
    "        4-D playback through a render session: frames per second, latency, bytes per frame\n"
    "  --server ADDR fetch STUDY --frame T [--region x0,y0,z0,x1,y1,z1] --out OUT.nrrd [--codec esw|keyblock]\n"
    "        fetch the compressed units of one frame and decode them here\n"
    "  --tls-ca CA.pem   talk TLS to the server, trusting the CA certificates in CA.pem\n"
    "  --token T         bearer token for a server with --auth-tokens (else $VOXCAST_TOKEN, which\n"
    "                    keeps it out of process listings)\n";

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
  if (args.positional.size() != 3) return Fail(absl::InvalidArgumentError("decode needs FILE.esw|FILE.kbk OUT.nrrd"));
  const std::string& in = args.positional[1];
  const std::string& out = args.positional[2];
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
  if (args.positional.size() != 3) return Fail(absl::InvalidArgumentError("compare needs ORIGINAL RECONSTRUCTION"));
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
  if (!args.Has("server")) return Fail(absl::InvalidArgumentError("server-info needs --server ADDR"));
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
  std::cout << j.dump() << std::endl;
  return 0;
}

int Main(int argc, char** argv) {
  std::vector<std::string> raw(argv + 1, argv + argc);
  // --server ADDR <remote command>: the thin client.
  for (size_t i = 0; i + 1 < raw.size(); ++i) {
    if (raw[i] != "--server") continue;
    std::vector<std::string> rest(raw.begin(), raw.begin() + i);
    rest.insert(rest.end(), raw.begin() + i + 2, raw.end());
    const int rc = rest.empty() ? -1 : RunRemote(raw[i + 1], rest);
    if (rc >= 0) return rc;
    break;
  }
  auto args = ParseCliArgs(raw, {"server", "series", "geometry", "frame", "region", "tls-ca", "token"}, {"help"});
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
  if (cmd == "decode") return Decode(*args);
  if (cmd == "compare") return Compare(*args);
  if (cmd == "server-info") return ServerInfo(*args);
  std::cerr << "voxcast: unknown command '" << cmd << "'\n" << kUsage;
  return 2;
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
