// `voxcast --server ADDR <command>`: the thin client's commands (studies, study, ingest,
// delete, encode, render, play, fetch). Each prints JSON lines on stdout; progress goes to
// stderr; a failure prints the server's message and exits 1.
#include "client/remote.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <optional>
#include <set>
#include <sstream>
#include <thread>

#include <nlohmann/json.hpp>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_format.h"
#include "absl/strings/str_split.h"
#include "client/lib/client.h"
#include "client/lib/fetch.h"
#include "common/base/cli_args.h"
#include "common/base/codec_option_names.h"
#include "common/volume/box.h"
#include "server/api/render_flags.h"
#include "server/api/requests.h"
#include "common/volume/nrrd.h"

namespace voxcast {
namespace {

using Clock = std::chrono::steady_clock;

int Fail(const absl::Status& s) {
  std::cerr << "voxcast: " << s.message() << "\n";
  return kExitFailure;
}

// Each remote command's options are declared in RemoteCommands() below and parsed strictly
// (common/base/cli.h); encoder parameters are passed through for the server to validate
// with the same parser as `voxcast-server encode`, but their names are checked here.
using Args = CliArgs;

// A bad argument found before anything is sent: exit 2 and the hint to the command's usage.
int Usage(const Args& a, const absl::Status& s) { return ReportUsageError("voxcast", a.positional[0], s); }

// ParamsFrom's InvalidArgument is a malformed flag (exit 2); anything else (a --tf file that
// is not one) is the input's fault (exit 1).
int ParamsFail(const Args& a, const absl::Status& s) {
  return s.code() == absl::StatusCode::kInvalidArgument ? Usage(a, s) : Fail(s);
}

absl::StatusOr<v1::Codec> CodecFlag(const Args& a, const std::string& fallback) {
  const std::string c = a.Get("codec", fallback);
  if (c.empty() || c == "auto") return v1::CODEC_UNSPECIFIED;
  if (c == "esw") return v1::CODEC_ESW;
  if (c == "keyblock") return v1::CODEC_KEYBLOCK;
  if (c == "original") return v1::CODEC_ORIGINAL;
  return absl::InvalidArgumentError(absl::StrCat("--codec '", c, "': use esw, keyblock or original"));
}

const char* CodecName(v1::Codec c) {
  switch (c) {
    case v1::CODEC_ORIGINAL: return "original";
    case v1::CODEC_ESW: return "esw";
    case v1::CODEC_KEYBLOCK: return "keyblock";
    default: return "unspecified";
  }
}

nlohmann::json StudyJson(const v1::StudyInfo& s) {
  nlohmann::json j = {{"study_id", s.study_id()},
                      {"name", s.name()},
                      {"dims", std::vector<int64_t>(s.dims().begin(), s.dims().end())},
                      {"spacing", std::vector<double>(s.spacing().begin(), s.spacing().end())},
                      {"dtype", s.dtype()},
                      {"bits_stored", s.bits_stored()},
                      {"modality", s.modality()},
                      {"min", s.min()},
                      {"max", s.max()},
                      {"original_bytes", s.original_bytes()},
                      {"patient_id", s.patient_id()},
                      {"patient_name", s.patient_name()},
                      {"study_uid", s.study_uid()},
                      {"series_uid", s.series_uid()},
                      {"study_date", s.study_date()},
                      {"study_time", s.study_time()},
                      {"study_description", s.study_description()},
                      {"series_description", s.series_description()},
                      {"body_part_examined", s.body_part_examined()},
                      {"accession_number", s.accession_number()}};
  j["encodings"] = nlohmann::json::array();
  for (const auto& e : s.encodings()) {
    nlohmann::json p = nlohmann::json::object();
    for (const auto& [k, v] : e.params()) p[k] = v;
    j["encodings"].push_back({{"codec", CodecName(e.codec())},
                              {"bytes", e.bytes()},
                              {"compression_ratio", e.compression_ratio()},
                              {"psnr_range_db", e.psnr_range_db()},
                              {"max_abs_err", e.max_abs_err()},
                              {"params", p}});
  }
  return j;
}

// studies [--patient ID] [--study-uid UID] [--modality M] [--date-from D] [--date-to D]
// [--thumbnails DIR]: the filters are checked here as the server checks them.
int Studies(VoxcastClient& c, const Args& a) {
  v1::ListStudiesRequest filter;
  filter.set_patient_id(a.Get("patient"));
  filter.set_study_uid(a.Get("study-uid"));
  filter.set_modality(a.Get("modality"));
  filter.set_study_date_from(a.Get("date-from"));
  filter.set_study_date_to(a.Get("date-to"));
  if (absl::Status s = StudyFilterFromProto(filter).status(); !s.ok()) return Usage(a, s);
  const std::string dir = a.Get("thumbnails");
  if (!dir.empty()) {
    std::error_code ec;
    std::filesystem::create_directories(dir, ec);
    if (ec) return Fail(absl::PermissionDeniedError(absl::StrCat("--thumbnails ", dir, ": ", ec.message())));
  }
  auto list = c.ListStudies(filter);
  if (!list.ok()) return Fail(list.status());
  for (const auto& s : *list) {
    nlohmann::json j = StudyJson(s);
    if (!dir.empty()) {
      absl::StatusOr<v1::StudyInfo> t = c.GetStudyWithThumbnail(s.study_id());
      if (!t.ok()) return Fail(t.status());
      const std::string path = (std::filesystem::path(dir) / (s.study_id() + ".png")).string();
      std::ofstream f(path, std::ios::binary | std::ios::trunc);
      f.write(t->thumbnail_png().data(), static_cast<std::streamsize>(t->thumbnail_png().size()));
      if (!f) return Fail(absl::PermissionDeniedError(absl::StrCat(path, ": cannot write")));
      j["thumbnail"] = path;
    }
    std::cout << j.dump() << "\n";
  }
  std::cout.flush();
  return 0;
}

// An ingest's answer: the study, and whether it was stored already.
void PrintIngested(const v1::StudyInfo& s) {
  nlohmann::json j = StudyJson(s);
  j["existing"] = s.existing();
  std::cout << j.dump() << std::endl;
}

int StudyCmd(VoxcastClient& c, const Args& a) {
  auto s = c.GetStudy(a.positional[1]);
  if (!s.ok()) return Fail(s.status());
  std::cout << StudyJson(*s).dump() << std::endl;
  return 0;
}

int Ingest(VoxcastClient& c, const Args& a) {
  // ingest --pacs URL --study UID [--series UID]: the server retrieves it from the PACS.
  if (a.Has("pacs")) {
    if (a.Get("pacs").empty() || a.Get("study").empty()) {
      return Usage(a, absl::InvalidArgumentError("ingest --pacs URL needs --study UID"));
    }
    if (a.positional.size() > 1 || a.Has("upload")) {
      return Usage(a, absl::InvalidArgumentError("ingest --pacs takes no PATH and no --upload"));
    }
    absl::StatusOr<v1::StudyInfo> s = c.IngestFromPacs(a.Get("pacs"), a.Get("study"), a.Get("series"));
    if (!s.ok()) return Fail(s.status());
    PrintIngested(*s);
    return 0;
  }
  if (a.positional.size() < 2) return Usage(a, absl::InvalidArgumentError("ingest needs a PATH (or --pacs URL --study UID)"));
  if (a.Has("study")) return Usage(a, absl::InvalidArgumentError("--study UID goes with --pacs URL"));
  std::string path = a.positional[1];
  absl::StatusOr<v1::StudyInfo> s;
  if (a.Has("upload")) {
    s = c.Upload(path, a.Get("series"));
  } else {
    // A path on the server's file system; relative paths are taken from here, which is
    // where a server on this machine finds them too.
    std::error_code ec;
    const auto abs = std::filesystem::absolute(path, ec);
    if (!ec) path = abs.string();
    s = c.Ingest(path, a.Get("series"));
  }
  if (!s.ok()) return Fail(s.status());
  PrintIngested(*s);
  return 0;
}

int Delete(VoxcastClient& c, const Args& a) {
  if (auto s = c.DeleteStudy(a.positional[1]); !s.ok()) return Fail(s);
  std::cout << nlohmann::json{{"deleted", a.positional[1]}}.dump() << std::endl;
  return 0;
}

const char* StateName(v1::JobState s) {
  switch (s) {
    case v1::JOB_QUEUED: return "queued";
    case v1::JOB_RUNNING: return "running";
    case v1::JOB_SUCCEEDED: return "succeeded";
    case v1::JOB_FAILED: return "failed";
    case v1::JOB_CANCELLED: return "cancelled";
    default: return "unknown";
  }
}

int Encode(VoxcastClient& c, const Args& a) {
  auto codec = CodecFlag(a, "");
  if (!codec.ok()) return Usage(a, codec.status());
  if (*codec != v1::CODEC_ESW && *codec != v1::CODEC_KEYBLOCK) {
    return Usage(a, absl::InvalidArgumentError("encode needs --codec esw or --codec keyblock"));
  }
  // The other codec's options are refused here rather than sent.
  std::set<std::string> other = *codec == v1::CODEC_ESW ? KeyBlockValuedOptionNames() : EswValuedOptionNames();
  if (*codec == v1::CODEC_KEYBLOCK) other.insert(EswFlagOptionNames().begin(), EswFlagOptionNames().end());
  for (const std::string& name : other) {
    if (a.Has(name)) {
      return Usage(a, absl::InvalidArgumentError(absl::StrCat("--", name, " is an option of --codec ",
                                                              *codec == v1::CODEC_ESW ? "keyblock" : "esw", ", not of --codec ",
                                                              a.Get("codec"))));
    }
  }
  std::map<std::string, std::string> params;
  for (const auto& [k, v] : a.options)
    if (k != "codec" && k != "server" && k != "tls-ca" && k != "token") params[k] = v;
  for (const auto& k : a.switches)
    if (k != "quiet") params[k] = "";
  auto job = c.SubmitEncode(a.positional[1], *codec, params);
  if (!job.ok()) return Fail(job.status());
  const bool bar = !a.Has("quiet");
  const auto t0 = Clock::now();
  auto last = c.WatchJob(job->job_id(), [&](const v1::Job& j) {
    if (!bar) return;
    const int width = 30, filled = static_cast<int>(std::lround(j.percent() / 100 * width));
    std::fprintf(stderr, "\r%-9s [%s%s] %5.1f%%  in %.1f MB  out %.2f MB", StateName(j.state()),
                 std::string(std::clamp(filled, 0, width), '#').c_str(),
                 std::string(width - std::clamp(filled, 0, width), '.').c_str(), j.percent(), j.bytes_in() / 1e6,
                 j.bytes_out() / 1e6);
    if (j.psnr_range_db() > 0) std::fprintf(stderr, "  PSNR %.2f dB", j.psnr_range_db());
    std::fflush(stderr);
  });
  if (bar) std::fprintf(stderr, "\n");
  if (!last.ok()) return Fail(last.status());
  nlohmann::json j = {{"job_id", last->job_id()},
                      {"study_id", last->study_id()},
                      {"codec", CodecName(last->codec())},
                      {"state", StateName(last->state())},
                      {"wall_s", std::chrono::duration<double>(Clock::now() - t0).count()}};
  if (last->state() == v1::JOB_SUCCEEDED) {
    j["bytes"] = last->result().bytes();
    j["compression_ratio"] = last->result().compression_ratio();
    j["psnr_range_db"] = last->result().psnr_range_db();
    j["max_abs_err"] = last->result().max_abs_err();
  } else {
    j["error"] = last->error();
  }
  std::cout << j.dump() << std::endl;
  return last->state() == v1::JOB_SUCCEEDED ? 0 : 1;
}

// RenderParams from the flags of `voxcast-server render`: parsed into the typed RenderCall
// by the same code as that command (server/api/render_flags.h), so both command lines
// share names, defaults and checks, and every number travels at full precision. What needs
// the study (the frame's upper bound, a preset's existence) the server checks.
absl::StatusOr<v1::RenderParams> ParamsFrom(const Args& a, const std::string& study_id) {
  CliArgs flags;
  flags.options = a.options;
  flags.switches = a.switches;
  absl::StatusOr<RenderCall> parsed = RenderCallFromFlags(flags);
  if (!parsed.ok()) return parsed.status();
  RenderCall& call = *parsed;
  call.study_id = study_id;
  auto codec = CodecFlag(a, "");
  if (!codec.ok()) return codec.status();
  auto choice = EncodingChoiceFromProto(*codec);
  if (!choice.ok()) return choice.status();
  call.codec = *choice;
  if (a.options.count("tf")) {
    // A preset name goes as it is; a local JSON file goes as its contents.
    const std::string tf = a.Get("tf");
    std::error_code ec;
    if (std::filesystem::is_regular_file(tf, ec)) {
      std::ifstream in(tf);
      std::stringstream ss;
      ss << in.rdbuf();
      // A transfer-function file is a JSON object; anything else is named, not quoted.
      const std::string text = ss.str();
      const size_t first = text.find_first_not_of(" \t\r\n");
      if (first == std::string::npos || text[first] != '{') {
        return absl::DataLossError(absl::StrCat("--tf ", tf, ": not a transfer-function file (a JSON object with ",
                                                       "\"points\"; this one holds ", text.size(), " bytes of something else)"));
      }
      call.tf = text.substr(first);
    }
  }
  if (a.options.count("cluster-tf")) {
    // An automatic transfer function the server designed (`voxcast --server ... tf`), cut to
    // --clusters N, with --cluster-opacity ID=A,ID=A edits.
    ClusterTfSpec ct;
    ct.tf_id = a.Get("cluster-tf");
    if (a.options.count("clusters") && (!absl::SimpleAtoi(a.Get("clusters"), &ct.clusters) || ct.clusters < 1)) {
      return absl::InvalidArgumentError("--clusters takes a count");
    }
    if (a.options.count("bandwidth-lh") && !absl::SimpleAtod(a.Get("bandwidth-lh"), &ct.bandwidth_lh_percent)) {
      return absl::InvalidArgumentError("--bandwidth-lh takes a percentage");
    }
    for (absl::string_view edit : absl::StrSplit(a.Get("cluster-opacity"), ',', absl::SkipEmpty())) {
      const size_t eq = edit.find('=');
      ClusterEditSpec e;
      float op = 0;
      if (eq == absl::string_view::npos || !absl::SimpleAtoi(edit.substr(0, eq), &e.id) ||
          !absl::SimpleAtof(edit.substr(eq + 1), &op)) {
        return absl::InvalidArgumentError(absl::StrCat("--cluster-opacity entry '", edit, "': use ID=OPACITY"));
      }
      e.opacity = op;
      ct.edits.push_back(e);
    }
    call.cluster_tf = std::move(ct);
  }
  // What can be refused before anything is sent, named by its flag.
  if (absl::Status s = AsFlagError(ValidateRenderView(call)); !s.ok()) return s;
  return ToProto(call);
}

// The file type of a frame's format, for the files --out-dir keeps.
const char* FrameExtension(v1::ImageFormat format) {
  switch (format) {
    case v1::IMAGE_JPEG: return "jpg";
    case v1::IMAGE_WEBP: return "webp";
    case v1::IMAGE_EXR: return "exr";
    default: return "png";
  }
}

// What a frame or a fetched unit stream was read from (docs/design.md): `source` ("original",
// "esw", "keyblock"), `lossy`, and for a lossy source the encoding's measured `max_abs_err`
// (stored units) and `psnr_range_db`; its parameters and label where there are any.
void AddSource(const v1::SourceInfo& s, nlohmann::json& j) {
  j["source"] = CodecName(s.codec());
  j["lossy"] = s.lossy();
  if (s.lossy()) {
    j["max_abs_err"] = s.max_abs_err();
    j["psnr_range_db"] = s.psnr_range_db();
  }
  if (!s.params().empty()) j["source_params"] = std::map<std::string, std::string>(s.params().begin(), s.params().end());
  if (!s.label().empty()) j["source_label"] = s.label();
}

nlohmann::json FrameJson(const v1::RenderedFrame& f) {
  nlohmann::json j = {{"frame", f.frame()},       {"width", f.width()},           {"height", f.height()},
                      {"bytes", f.image().size()}, {"render_ms", f.render_ms()},   {"encode_ms", f.encode_ms()},
                      {"backend", f.backend()},    {"bricks_total", f.bricks_total()},
                      {"bricks_skipped", f.bricks_skipped()}, {"cache_hits", f.cache_hits()},
                      {"cache_misses", f.cache_misses()}, {"coarse", f.coarse()}};
  if (!f.method().empty()) j["method"] = f.method();
  if (!f.note().empty()) j["note"] = f.note();
  if (!f.server().empty()) j["server"] = f.server();
  if (!f.renderer().empty()) j["renderer"] = f.renderer();
  AddSource(f.source(), j);
  const v1::EdgeLabels& e = f.edges();
  j["edges"] = {{"left", e.left()}, {"right", e.right()}, {"top", e.top()}, {"bottom", e.bottom()}};
  j["mm_per_pixel"] = f.mm_per_pixel();
  return j;
}

int RenderCmd(VoxcastClient& c, const Args& a) {
  auto p = ParamsFrom(a, a.positional[1]);
  if (!p.ok()) return ParamsFail(a, p.status());
  const auto t0 = Clock::now();
  auto f = c.Render(*p);
  if (!f.ok()) return Fail(f.status());
  const double wall = std::chrono::duration<double, std::milli>(Clock::now() - t0).count();
  const std::string out = a.Get("out");
  std::ofstream file(out, std::ios::binary | std::ios::trunc);
  file.write(f->image().data(), static_cast<std::streamsize>(f->image().size()));
  if (!file) return Fail(absl::PermissionDeniedError(absl::StrCat(out, ": cannot write")));
  nlohmann::json j = FrameJson(*f);
  j["out"] = out;
  j["latency_ms"] = wall;
  std::cout << j.dump() << std::endl;
  return 0;
}

// `tf STUDY`: the server designs an automatic transfer function for a frame (thesis ch. 4);
// prints its id for `render --cluster-tf ID`, writes --out tf.json and --histogram lh.png.
int TfCmd(VoxcastClient& c, const Args& a) {
  v1::DesignTfRequest q;
  q.set_study_id(a.positional[1]);
  auto codec = CodecFlag(a, "");
  if (!codec.ok()) return Usage(a, codec.status());
  q.set_codec(*codec);
  int64_t frame = 0;
  int clusters = 0;
  double bw = 0, bxyz = 0;
  if ((a.options.count("frame") && !absl::SimpleAtoi(a.Get("frame"), &frame)) ||
      (a.options.count("clusters") && !absl::SimpleAtoi(a.Get("clusters"), &clusters)) ||
      (a.options.count("bandwidth-lh") && !absl::SimpleAtod(a.Get("bandwidth-lh"), &bw)) ||
      (a.options.count("bandwidth-xyz") && !absl::SimpleAtod(a.Get("bandwidth-xyz"), &bxyz))) {
    return Usage(a, absl::InvalidArgumentError("--frame, --clusters, --bandwidth-lh and --bandwidth-xyz take numbers"));
  }
  q.set_frame(frame);
  q.set_clusters(clusters);
  q.set_bandwidth_lh_percent(bw);
  q.set_three_step(a.Has("three-step"));
  q.set_bandwidth_xyz_mm(bxyz);
  q.set_want_histogram(a.options.count("histogram") > 0);
  grpc::ClientContext ctx;
  c.PrepareContext(ctx);
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::minutes(10));
  v1::DesignedTf tf;
  if (grpc::Status st = c.renderer().DesignTransferFunction(&ctx, q, &tf); !st.ok()) return Fail(FromGrpc(st));
  for (const auto& [flag, bytes] : {std::make_pair(std::string("out"), tf.tf_json()),
                                    std::make_pair(std::string("histogram"), tf.histogram_png())}) {
    if (!a.options.count(flag)) continue;
    std::ofstream file(a.Get(flag), std::ios::binary | std::ios::trunc);
    file << bytes;
    if (!file) return Fail(absl::PermissionDeniedError(absl::StrCat(a.Get(flag), ": cannot write")));
  }
  std::cout << nlohmann::json{{"tf_id", tf.tf_id()},
                              {"study_id", tf.study_id()},
                              {"frame", tf.frame()},
                              {"clusters", tf.clusters()},
                              {"initial_clusters", tf.initial_clusters()},
                              {"boundary_voxels", tf.boundary_voxels()},
                              {"design_ms", tf.design_ms()}}
                   .dump()
            << std::endl;
  return 0;
}

// `vessels STUDY --seed-range LO,HI --allowed LO,HI [--crop ...] [--root X,Y,Z] [--out tree.json]`:
// a vessel tree modelled by the server (thesis §5.1), kept there for `flow`.
int VesselsCmd(VoxcastClient& c, const Args& a) {
  v1::ModelVesselsRequest q;
  q.set_study_id(a.positional[1]);
  auto codec = CodecFlag(a, "");
  if (!codec.ok()) return Usage(a, codec.status());
  q.set_codec(*codec);
  auto list = [&](const char* flag, size_t n, std::vector<double>& out) -> absl::Status {
    out.clear();
    for (absl::string_view part : absl::StrSplit(a.Get(flag), ',')) {
      double v;
      if (!absl::SimpleAtod(part, &v)) return absl::InvalidArgumentError(absl::StrCat("--", flag, ": not numbers"));
      out.push_back(v);
    }
    if (out.size() != n) return absl::InvalidArgumentError(absl::StrCat("--", flag, " needs ", n, " numbers"));
    return absl::OkStatus();
  };
  std::vector<double> v;
  if (!a.options.count("seed-range") || !a.options.count("allowed")) {
    return Usage(a, absl::InvalidArgumentError("vessels needs --seed-range LO,HI and --allowed LO,HI"));
  }
  if (auto s = list("seed-range", 2, v); !s.ok()) return Usage(a, s);
  q.set_seed_lo(v[0]);
  q.set_seed_hi(v[1]);
  if (auto s = list("allowed", 2, v); !s.ok()) return Usage(a, s);
  q.set_allowed_lo(v[0]);
  q.set_allowed_hi(v[1]);
  if (a.options.count("crop")) {
    if (auto s = list("crop", 6, v); !s.ok()) return Usage(a, s);
    for (double x : v) q.add_crop(static_cast<int64_t>(x));
  }
  if (a.options.count("root")) {
    if (auto s = list("root", 3, v); !s.ok()) return Usage(a, s);
    for (double x : v) q.add_root(x);
  }
  double max_diff = 0;
  int64_t min_voxels = 0, frame = 0;
  if ((a.options.count("max-diff") && !absl::SimpleAtod(a.Get("max-diff"), &max_diff)) ||
      (a.options.count("min-voxels") && !absl::SimpleAtoi(a.Get("min-voxels"), &min_voxels)) ||
      (a.options.count("frame") && !absl::SimpleAtoi(a.Get("frame"), &frame))) {
    return Usage(a, absl::InvalidArgumentError("--max-diff, --min-voxels and --frame take numbers"));
  }
  q.set_max_difference(max_diff);
  q.set_min_voxels(min_voxels);
  q.set_frame(frame);
  grpc::ClientContext ctx;
  c.PrepareContext(ctx);
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::minutes(10));
  v1::VesselTree tree;
  if (grpc::Status st = c.renderer().ModelVessels(&ctx, q, &tree); !st.ok()) return Fail(FromGrpc(st));
  if (a.options.count("out")) {
    std::ofstream file(a.Get("out"), std::ios::binary | std::ios::trunc);
    file << tree.tree_json();
    if (!file) return Fail(absl::PermissionDeniedError(absl::StrCat(a.Get("out"), ": cannot write")));
  }
  std::cout << nlohmann::json{{"tree_id", tree.tree_id()},          {"study_id", tree.study_id()},
                              {"frame", tree.frame()},              {"branches", tree.branches()},
                              {"segments", tree.segments()},        {"volume_ml", tree.volume_ml()},
                              {"region_voxels", tree.region_voxels()}, {"skeleton_voxels", tree.skeleton_voxels()},
                              {"model_ms", tree.model_ms()}}
                   .dump()
            << std::endl;
  return 0;
}

// `flow STUDY --tree ID --q0 ML_PER_S --v0 ML --frames N [--out-dir DIR] [view flags]`: a
// simulation session (thesis §5.3): the injection starts at step 0 and each control advances
// time by one step over the same view, the server drawing the trails over a MIP it renders
// once. --turn DEG turns the view by DEG per step (the view changes while the fluid flows).
int FlowCmd(VoxcastClient& c, const Args& a) {
  Args view = a;
  view.options["mode"] = "mip";
  auto p = ParamsFrom(view, a.positional[1]);
  if (!p.ok()) return ParamsFail(a, p.status());
  double q0 = 0, v0 = 0, turn = 0;
  int frames = 0;
  if (!absl::SimpleAtod(a.Get("q0"), &q0) || !absl::SimpleAtod(a.Get("v0"), &v0) ||
      !absl::SimpleAtoi(a.Get("frames"), &frames) ||
      (a.options.count("turn") && !absl::SimpleAtod(a.Get("turn"), &turn))) {
    return Usage(a, absl::InvalidArgumentError("flow needs --q0 ML_PER_S --v0 ML --frames N (numbers)"));
  }
  if (frames < 1 || frames > 100000) return Usage(a, absl::InvalidArgumentError("--frames must be 1..100000"));
  v1::FlowParams* f = p->mutable_flow();
  f->set_tree_id(a.Get("tree"));
  f->set_q0_ml_per_s(q0);
  f->set_v0_ml(v0);
  f->set_steps(frames);
  if (!a.options.count("format") && (!a.options.count("out-dir") || a.Has("png"))) p->set_format(v1::IMAGE_PNG);
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + std::chrono::minutes(30));
  c.PrepareContext(ctx);
  auto stream = c.renderer().Session(&ctx);
  const std::string out_dir = a.Get("out-dir");
  const auto t0 = Clock::now();
  double trails_ms = 0;
  int reused = 0;
  for (int k = 0; k < frames; ++k) {
    v1::RenderControl control;
    control.set_control_id(static_cast<uint64_t>(k + 1));
    *control.mutable_params() = *p;
    control.mutable_params()->mutable_flow()->set_step(k);
    control.mutable_params()->set_azimuth_deg(p->azimuth_deg() + turn * k);
    v1::RenderedFrame fr;
    if (!stream->Write(control) || !stream->Read(&fr)) {
      return Fail(absl::Status(FromGrpc(stream->Finish()).code(), "flow: the session broke"));
    }
    if (fr.error_code() != 0) {
      stream->WritesDone();
      (void)stream->Finish();
      return Fail(absl::Status(static_cast<absl::StatusCode>(fr.error_code()), absl::StrCat("flow: ", fr.error())));
    }
    trails_ms += fr.render_ms();
    reused += fr.note().rfind("MIP reused", 0) == 0;
    if (!out_dir.empty()) {
      std::filesystem::create_directories(out_dir);
      const char* ext = FrameExtension(fr.format());
      std::ofstream(absl::StrFormat("%s/frame_%04d.%s", out_dir, k, ext), std::ios::binary)
          .write(fr.image().data(), static_cast<std::streamsize>(fr.image().size()));
    }
    if (!a.Has("quiet")) std::cout << FrameJson(fr).dump() << std::endl;
  }
  stream->WritesDone();
  if (absl::Status s = FromGrpc(stream->Finish()); !s.ok()) return Fail(s);
  std::cout << nlohmann::json{{"study_id", a.positional[1]},
                              {"tree_id", a.Get("tree")},
                              {"frames", frames},
                              {"mip_reused", reused},
                              {"render_ms_mean", trails_ms / frames},
                              {"wall_s", std::chrono::duration<double>(Clock::now() - t0).count()}}
                   .dump()
            << std::endl;
  return 0;
}

// 4-D playback through a render session: one control per frame, the next sent when the
// previous frame has arrived (paced by the server), so every frame is shown.
int Play(VoxcastClient& c, const Args& a) {
  auto p = ParamsFrom(a, a.positional[1]);
  if (!p.ok()) return ParamsFail(a, p.status());
  if (!a.options.count("out") && !a.options.count("format")) p->set_format(a.Has("png") ? v1::IMAGE_PNG : v1::IMAGE_JPEG);
  double loops = 1;
  if (a.options.count("loops") && (!absl::SimpleAtod(a.Get("loops"), &loops) || loops < 1 || loops > 1000)) {
    return Usage(a, absl::InvalidArgumentError("--loops must be 1..1000"));
  }
  auto study = c.GetStudy(a.positional[1]);
  if (!study.ok()) return Fail(study.status());
  const int64_t frames = study->dims_size() == 4 ? study->dims(3) : 1;
  const std::string out_dir = a.Get("out-dir");
  // A session that breaks (its replica went away) is opened again - the channel balances
  // over every address it was given - and resumes at the frame that was not shown.
  constexpr int kMaxReconnects = 5;
  int reconnects = 0;
  std::unique_ptr<grpc::ClientContext> ctx;
  std::unique_ptr<grpc::ClientReaderWriter<v1::RenderControl, v1::RenderedFrame>> stream;
  auto open = [&] {
    ctx = std::make_unique<grpc::ClientContext>();
    ctx->set_deadline(std::chrono::system_clock::now() + std::chrono::minutes(30));
    c.PrepareContext(*ctx);
    stream = c.renderer().Session(ctx.get());
  };
  open();
  const auto t0 = Clock::now();
  double latency_sum = 0, latency_max = 0;
  uint64_t bytes = 0, shown = 0;
  const int64_t total = frames * static_cast<int64_t>(loops);
  for (int64_t i = 0; i < total;) {
    v1::RenderControl control;
    control.set_control_id(static_cast<uint64_t>(i + 1));
    *control.mutable_params() = *p;
    control.mutable_params()->set_frame(i % frames);
    const auto sent = Clock::now();
    v1::RenderedFrame f;
    if (!stream->Write(control) || !stream->Read(&f)) {
      const absl::Status s = FromGrpc(stream->Finish());
      if (reconnects >= kMaxReconnects || (s.code() != absl::StatusCode::kUnavailable && s.code() != absl::StatusCode::kCancelled &&
                                           s.code() != absl::StatusCode::kUnknown && s.code() != absl::StatusCode::kInternal)) {
        return Fail(absl::Status(s.code(), absl::StrCat("play: ", s.message())));
      }
      ++reconnects;
      std::cerr << nlohmann::json{{"event", "reconnect"}, {"at_frame", i}, {"attempt", reconnects},
                                  {"error", std::string(s.message())}}
                       .dump()
                << std::endl;
      std::this_thread::sleep_for(std::chrono::milliseconds(100 * reconnects));
      open();
      continue;  // the same frame again
    }
    if (f.error_code() != 0) {
      stream->WritesDone();
      (void)stream->Finish();
      return Fail(absl::Status(static_cast<absl::StatusCode>(f.error_code()), absl::StrCat("play: ", f.error())));
    }
    const double latency = std::chrono::duration<double, std::milli>(Clock::now() - sent).count();
    latency_sum += latency;
    latency_max = std::max(latency_max, latency);
    bytes += f.image().size();
    ++shown;
    if (!out_dir.empty()) {
      std::filesystem::create_directories(out_dir);
      const char* ext = FrameExtension(f.format());
      std::ofstream(absl::StrCat(out_dir, "/frame_", i, ".", ext), std::ios::binary)
          .write(f.image().data(), static_cast<std::streamsize>(f.image().size()));
    }
    nlohmann::json j = FrameJson(f);
    j["latency_ms"] = latency;
    j["index"] = i;
    if (!a.Has("quiet")) std::cout << j.dump() << std::endl;
    ++i;
  }
  stream->WritesDone();
  absl::Status s = FromGrpc(stream->Finish());
  if (!s.ok()) return Fail(absl::Status(s.code(), absl::StrCat("play: ", s.message())));
  const double wall = std::chrono::duration<double>(Clock::now() - t0).count();
  nlohmann::json summary = {{"study_id", a.positional[1]},
                            {"frames", shown},
                            {"fps", shown / std::max(wall, 1e-9)},
                            {"latency_ms_mean", shown ? latency_sum / shown : 0.0},
                            {"latency_ms_max", latency_max},
                            {"bytes_per_frame", shown ? static_cast<double>(bytes) / shown : 0.0},
                            {"reconnects", reconnects},
                            {"wall_s", wall}};
  std::cout << summary.dump() << std::endl;
  return shown == static_cast<uint64_t>(total) ? 0 : 1;
}

int Fetch(VoxcastClient& c, const Args& a) {
  auto codec = CodecFlag(a, "");
  if (!codec.ok()) return Usage(a, codec.status());
  int64_t frame = 0;
  if (a.options.count("frame") && !absl::SimpleAtoi(a.Get("frame"), &frame)) {
    return Usage(a, absl::InvalidArgumentError("--frame must be an integer"));
  }
  std::optional<Box> region;
  if (a.options.count("region")) {
    std::vector<std::string> v = absl::StrSplit(a.Get("region"), ',');
    int64_t x[6];
    bool ok = v.size() == 6;
    for (size_t i = 0; ok && i < 6; ++i) ok = absl::SimpleAtoi(v[i], &x[i]);
    if (!ok) return Usage(a, absl::InvalidArgumentError("--region must be x0,y0,z0,x1,y1,z1 (voxels [x0,x1) ...)"));
    region = Box{{x[0], x[1], x[2]}, {x[3], x[4], x[5]}};
  }
  FetchStats st;
  auto study = FetchFrame(c.blocks(), a.positional[1], *codec, frame, region, std::chrono::minutes(5), &st,
                          [&c](grpc::ClientContext& ctx) { c.PrepareContext(ctx); });
  if (!study.ok()) return Fail(study.status());
  const std::string out = a.Get("out");
  if (auto s = WriteNrrd(*study, out, {.gzip = out.ends_with(".gz")}); !s.ok()) return Fail(s);
  nlohmann::json j = {{"study_id", a.positional[1]},
                     {"codec", CodecName(st.codec)},
                     {"frame", frame},
                     {"dims", {study->dims().x, study->dims().y, study->dims().z}},
                     {"bytes_received", st.bytes_received},
                     {"file_bytes", st.file_bytes},
                     {"units", st.units},
                     {"wall_s", st.wall_s},
                     {"out", out}};
  AddSource(st.source, j);
  std::cout << j.dump() << std::endl;
  return 0;
}

const std::vector<std::string> kImages = {".png", ".jpg", ".jpeg", ".webp", ".exr"};  // the formats a frame comes in

// --server ADDR (required: every command here asks a server), --tls-ca and --token.
CommandSpec Remote(std::string name, std::string usage) {
  CommandSpec c(std::move(name), std::move(usage));
  c.Text({"tls-ca", "token"}).Required("server", "--server ADDR (the server to ask)");
  return c;
}

// The flags ParamsFrom reads; `mode`: whether --mode is the caller's (flow draws over a MIP).
CommandSpec& WithViewOptions(CommandSpec& c, bool mode) {
  c.Text({"size", "crop", "tf", "cluster-tf", "cluster-opacity", "background-colour", "window-preset"})
      .Choices("view", {"anterior", "posterior", "left", "right", "superior", "inferior"})
      .Choices("fit", {"visible", "tight", "box"})
      .Numbers({"azimuth", "elevation", "zoom", "fov", "window", "level", "step", "bandwidth-lh"})
      .Integers({"frame", "clusters", "quality"})
      .Switches({"perspective", "no-shading", "no-keyimage", "no-jitter", "lossless", "no-lossy-label",
                 "burn-orientation", "burn-scale", "burn-source"})
      .Choices("format", {"jpeg", "png", "webp", "exr"})
      .Choices("backend", {"cpu", "egl", "osmesa", "auto"})
      .Choices("codec", {"esw", "keyblock", "original", "auto"});
  if (mode) c.Choices("mode", {"dvr", "mip", "minip", "avg"});
  return c;
}

}  // namespace

std::vector<CommandSpec> RemoteCommands() {
  std::vector<CommandSpec> out;
  out.push_back(Remote("health", "--server ADDR health                      grpc.health.v1 check: {\"serving\": true}\n")
                    .Positionals("no arguments", 0, 0));
  out.push_back(Remote("studies",
                       "--server ADDR studies [--patient ID] [--study-uid UID] [--modality M] [--date-from YYYYMMDD]\n"
                       "      [--date-to YYYYMMDD] [--thumbnails DIR]\n"
                       "      the server's studies (those matching every filter given; dates inclusive), one JSON\n"
                       "      line each; --thumbnails writes each one's thumbnail as DIR/STUDY_ID.png\n")
                    .Positionals("no arguments", 0, 0)
                    .Text({"patient", "study-uid", "modality", "date-from", "date-to", "thumbnails"}));
  out.push_back(Remote("study", "--server ADDR study STUDY                 one study's JSON line\n").Positionals("a STUDY id", 1, 1));
  out.push_back(Remote("delete", "--server ADDR delete STUDY                remove a study and its encodings\n")
                    .Positionals("a STUDY id", 1, 1));
  out.push_back(Remote("ingest",
                       "--server ADDR ingest PATH [--upload] [--series UID]\n"
                       "      PATH on the server (default) or streamed from here (--upload); prints study_id, and\n"
                       "      \"existing\": true when the series was stored already (that study; nothing new stored)\n"
                       "--server ADDR ingest --pacs http://HOST:PORT/dicom-web|dicom://AET@HOST:PORT --study UID [--series UID]\n"
                       "      from a PACS over DICOMweb (QIDO-RS, WADO-RS) or DIMSE C-GET\n")
                    .Positionals("a PATH", 0, 1)
                    .Text({"series", "pacs", "study"})
                    .Switches({"upload"}));
  {
    CommandSpec c = Remote("encode",
                           "--server ADDR encode STUDY --codec esw|keyblock [encoder flags of voxcast-server encode] [--quiet]\n"
                           "      runs an encode job on the server with a progress bar; exits when it ends\n");
    c.Positionals("a STUDY id", 1, 1)
        .Choices("codec", {"esw", "keyblock"})
        .Required("codec", "--codec esw|keyblock")
        .Text(EswValuedOptionNames())
        .Switches(EswFlagOptionNames())
        .Text(KeyBlockValuedOptionNames())
        .Switches({"quiet"});
    out.push_back(std::move(c));
  }
  {
    CommandSpec c = Remote("render",
                           "--server ADDR render STUDY --out FILE.png|.jpg|.jpeg|.webp|.exr [--mode dvr|mip|minip|avg] [--size WxH]\n"
                           "      [--view anterior|posterior|left|right|superior|inferior] [--azimuth DEG --elevation DEG]\n"
                           "      [--zoom Z] [--fit visible|tight|box] [--perspective [--fov DEG]] [--tf PRESET|FILE.json]\n"
                           "      [--backend cpu|egl|osmesa] [--frame T] [--crop x0,y0,z0,x1,y1,z1] [--window W --level L]\n"
                           "      [--window-preset lung|mediastinum|bone|brain|abdomen|liver|auto (MIP default: auto)]\n"
                           "      [--step S] [--no-shading] [--no-jitter] [--no-keyimage] [--codec esw|keyblock|original]\n"
                           "      [--format jpeg|png|webp|exr (default: --out's type)] [--quality 1..100 (JPEG, WebP; 85)]\n"
                           "      [--lossless (WebP)] [--background-colour #RRGGBB|transparent (default #000000)]\n"
                           "      [--cluster-tf ID [--clusters N] [--bandwidth-lh PERCENT] [--cluster-opacity ID=A,...]]\n"
                           "      [--no-lossy-label] [--burn-orientation] [--burn-scale] [--burn-source]\n"
                           "      one frame rendered by the server; --cluster-tf: an automatic TF (tf), re-cut,\n"
                           "      re-clustered or edited; a frame from a lossy encoding carries an amber LOSSY label\n"
                           "      unless --no-lossy-label; the --burn-* flags burn in edge letters, a scale bar, the source\n");
    WithViewOptions(c.Positionals("a STUDY id", 1, 1), true).Extensions("out", kImages).Required("out", "--out FILE.png|.jpg|.jpeg|.webp|.exr");
    out.push_back(std::move(c));
  }
  {
    CommandSpec c = Remote("tf",
                           "--server ADDR tf STUDY [--frame T] [--clusters N] [--bandwidth-lh PERCENT] [--three-step\n"
                           "      [--bandwidth-xyz MM]] [--codec esw|keyblock|original] [--out tf.json] [--histogram lh.png]\n"
                           "      the server designs an automatic transfer function (thesis ch. 4); prints its tf_id\n");
    c.Positionals("a STUDY id", 1, 1)
        .Integers({"frame", "clusters"})
        .Numbers({"bandwidth-lh", "bandwidth-xyz"})
        .Switches({"three-step"})
        .Choices("codec", {"esw", "keyblock", "original", "auto"})
        .Extensions("out", {".json"})
        .Extensions("histogram", {".png"});
    out.push_back(std::move(c));
  }
  {
    CommandSpec c = Remote("vessels",
                           "--server ADDR vessels STUDY --seed-range LO,HI --allowed LO,HI [--crop x0,y0,z0,x1,y1,z1]\n"
                           "      [--root X,Y,Z] [--max-diff D] [--min-voxels N] [--frame T] [--codec esw|keyblock|original]\n"
                           "      [--out tree.json]   the server models a vessel tree (thesis §5.1); prints its tree_id\n");
    c.Positionals("a STUDY id", 1, 1)
        .Text({"seed-range", "allowed", "crop", "root"})
        .Numbers({"max-diff"})
        .Integers({"min-voxels", "frame"})
        .Choices("codec", {"esw", "keyblock", "original", "auto"})
        .Required("seed-range", "--seed-range LO,HI")
        .Required("allowed", "--allowed LO,HI")
        .Extensions("out", {".json"});
    out.push_back(std::move(c));
  }
  {
    CommandSpec c = Remote("flow",
                           "--server ADDR flow STUDY --tree ID --q0 ML_PER_S --v0 ML --frames N [--out-dir DIR] [--png]\n"
                           "      [--turn DEG] [view flags of render but --mode and --out] [--quiet]\n"
                           "      a contrast-flow simulation session (§5.2-5.3): trails over a MIP, one step per\n"
                           "      control, the view turning DEG per step\n");
    WithViewOptions(c.Positionals("a STUDY id", 1, 1), false)
        .Text({"tree", "out-dir"})
        .Numbers({"q0", "v0", "turn"})
        .Integers({"frames"})
        .Switches({"quiet", "png"})
        .Required("tree", "--tree ID (from vessels)")
        .Required("q0", "--q0 ML_PER_S")
        .Required("v0", "--v0 ML")
        .Required("frames", "--frames N");
    out.push_back(std::move(c));
  }
  {
    CommandSpec c = Remote("play",
                           "--server ADDR play STUDY [view flags of render] [--format jpeg|png|webp|exr | --out FORMAT.png|.jpg|.webp|.exr | --png]\n"
                           "      [--loops N] [--out-dir DIR] [--quiet]\n"
                           "      4-D playback through a render session: frames per second, latency, bytes per frame;\n"
                           "      frames are JPEG unless --format, --png or --out names another type; --out-dir DIR keeps them\n");
    WithViewOptions(c.Positionals("a STUDY id", 1, 1), true)
        .Extensions("out", kImages)
        .Numbers({"loops"})
        .Text({"out-dir"})
        .Switches({"quiet", "png"});
    out.push_back(std::move(c));
  }
  {
    CommandSpec c = Remote("fetch",
                           "--server ADDR fetch STUDY [--frame T] [--region x0,y0,z0,x1,y1,z1] --out OUT.nrrd|OUT.nrrd.gz\n"
                           "      [--codec esw|keyblock]   fetch the compressed units of one frame and decode them here\n");
    c.Positionals("a STUDY id", 1, 1)
        .Integers({"frame"})
        .Text({"region"})
        .Choices("codec", {"esw", "keyblock", "original", "auto"})
        .Extensions("out", {".nrrd", ".nrrd.gz"})
        .Required("out", "--out OUT.nrrd");
    out.push_back(std::move(c));
  }
  return out;
}

int RunRemote(const CliArgs& a) {
  // --tls-ca PEM: TLS, trusting that CA; --token T (else $VOXCAST_TOKEN): the bearer token.
  VoxcastClient c(a.Get("server"), ClientOptions{a.Get("tls-ca"), TokenFromFlagOrEnvironment(a.Get("token"))});
  if (!c.status().ok()) return Fail(c.status());
  const std::string& cmd = a.positional[0];
  if (cmd == "studies") return Studies(c, a);
  if (cmd == "health") {
    auto serving = c.Serving();
    if (!serving.ok()) return Fail(serving.status());
    std::cout << nlohmann::json{{"serving", *serving}}.dump() << std::endl;
    return *serving ? 0 : 1;
  }
  if (cmd == "study") return StudyCmd(c, a);
  if (cmd == "ingest") return Ingest(c, a);
  if (cmd == "delete") return Delete(c, a);
  if (cmd == "encode") return Encode(c, a);
  if (cmd == "render") return RenderCmd(c, a);
  if (cmd == "tf") return TfCmd(c, a);
  if (cmd == "vessels") return VesselsCmd(c, a);
  if (cmd == "flow") return FlowCmd(c, a);
  if (cmd == "play") return Play(c, a);
  if (cmd == "fetch") return Fetch(c, a);
  return -1;  // not a remote command
}

}  // namespace voxcast
