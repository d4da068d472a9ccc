// voxcast-server: the service and its offline tools. Thin: each command lives in a library.
#include <sys/resource.h>
#include <sys/stat.h>

#include <atomic>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <exception>
#include <fstream>
#include <iostream>
#include <memory>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <grpcpp/grpcpp.h>
#include <nlohmann/json.hpp>
#include <prometheus/exposer.h>

#include "absl/strings/match.h"
#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "common/base/cli.h"
#include "common/base/cli_args.h"
#include "common/base/heap.h"
#include "common/base/version.h"
#include "common/volume/nrrd.h"
#include "common/volume/study_json.h"
#include "common/volume/volume_io.h"
#include "common/codec/esw/decoder.h"
#include "common/codec/esw/encoder.h"
#include "common/codec/keyblock/decoder.h"
#include "common/codec/keyblock/encoder.h"
#include "absl/strings/str_split.h"
#include "server/bench/codec_bench.h"
#include "server/bench/frame_codec_bench.h"
#include "server/bench/keyblock_bench.h"
#include "server/bench/render_bench.h"
#include "server/bench/service_bench.h"
#include "server/codec/esw_cli.h"
#include "server/codec/keyblock_cli.h"
#include "common/volume/bricks.h"
#include "server/commands.h"
#include "server/render/image_io.h"
#include "server/render/keyimage.h"
#include "server/api/render_flags.h"
#include "server/api/source_facts.h"
#include "server/render/overlay.h"
#include "server/render/render_cli.h"
#include "server/serve_config.h"
#include "server/service/auth.h"
#include "server/service/block_service.h"
#include "server/service/job_service.h"
#include "server/service/observability.h"
#include "server/engine/render_scheduler.h"
#include "server/service/render_service.h"
#include "server/service/server_info_service.h"
#include "server/service/study_service.h"
#include "server/store/study_store.h"
#include "server/bench/tf_bench.h"
#include "server/bench/vessel_bench.h"
#include "server/tf/tf_cli.h"
#include "server/vessel/vessel_cli.h"

namespace voxcast {
namespace {

int Fail(const absl::Status& s) {
  std::cerr << "voxcast-server: " << s.message() << "\n";
  return kExitFailure;
}

// A bad value found by a command's own checks before it reads any input: exit 2 with the
// hint to the command's usage, like the errors ServerCommandLine() finds.
int Usage(const CliArgs& args, const absl::Status& s) {
  return ReportUsageError("voxcast-server", absl::StrJoin(args.positional.begin(),
                                                          args.positional.begin() + (args.positional[0] == "tf" ||
                                                                                     args.positional[0] == "bench" ? 2 : 1),
                                                          " "),
                          s);
}

absl::StatusOr<LoadOptions> LoadOptionsFrom(const CliArgs& args) {
  LoadOptions o;
  o.dicom.series_uid = args.Get("series");
  if (args.Has("geometry")) {
    auto g = ParseIrregularGeometry(args.Get("geometry"));
    if (!g.ok()) return g.status();
    o.dicom.irregular = *g;
  }
  return o;
}

// Any input LoadStudy reads, or an .esw file (decoded whole).
absl::StatusOr<Study> LoadInput(const std::vector<std::string>& inputs, const LoadOptions& options) {
  if (inputs.size() == 1 && esw::IsEswFile(inputs[0])) {
    auto reader = esw::EswReader::OpenFile(inputs[0]);
    if (!reader.ok()) return reader.status();
    return (*reader)->DecodeAll();
  }
  if (inputs.size() == 1 && keyblock::IsKeyBlockFile(inputs[0])) {
    auto reader = keyblock::KeyBlockReader::OpenFile(inputs[0]);
    if (!reader.ok()) return reader.status();
    return (*reader)->DecodeAll();
  }
  return LoadStudy(inputs, options);
}

absl::StatusOr<std::string> ReadPemFile(const std::string& flag, const std::string& path, absl::string_view marker) {
  std::ifstream in(path, std::ios::binary);
  if (!in) return absl::NotFoundError(absl::StrCat("--", flag, " ", path, ": cannot read"));
  std::stringstream ss;
  ss << in.rdbuf();
  std::string pem = ss.str();
  if (!absl::StrContains(pem, "-----BEGIN") || !absl::StrContains(pem, marker)) {
    return absl::InvalidArgumentError(absl::StrCat("--", flag, " ", path, ": not a PEM file holding a ", marker));
  }
  return pem;
}

// --tls-cert and --tls-key (both or neither): TLS credentials; else plaintext.
absl::StatusOr<std::shared_ptr<grpc::ServerCredentials>> ServerCredentialsFrom(const CliArgs& args) {
  if (!args.Has("tls-cert") && !args.Has("tls-key")) return grpc::InsecureServerCredentials();
  if (!args.Has("tls-cert") || !args.Has("tls-key")) {
    return absl::InvalidArgumentError("--tls-cert and --tls-key go together (a PEM certificate chain and its key)");
  }
  auto cert = ReadPemFile("tls-cert", args.Get("tls-cert"), "CERTIFICATE");
  if (!cert.ok()) return cert.status();
  auto key = ReadPemFile("tls-key", args.Get("tls-key"), "PRIVATE KEY");
  if (!key.ok()) return key.status();
  grpc::SslServerCredentialsOptions o;
  o.pem_key_cert_pairs.push_back({*key, *cert});
  return grpc::SslServerCredentials(o);
}

// --auth-tokens FILE and --audit-log FILE: null without either (no access control, no
// audit); an allow-all authorizer that audits with only --audit-log; with tokens, audit to
// the file or else to stderr.
absl::StatusOr<std::unique_ptr<Authorizer>> AuthorizerFrom(const CliArgs& args) {
  std::unique_ptr<Authorizer> auth;
  if (args.Has("auth-tokens")) {
    auto loaded = Authorizer::FromFile(args.Get("auth-tokens"));
    if (!loaded.ok()) return loaded.status();
    auth = *std::move(loaded);
  } else if (args.Has("audit-log")) {
    auth = Authorizer::AllowAll();
  } else {
    return auth;
  }
  if (args.Has("audit-log")) {
    auto log = AuditLog::OpenFile(args.Get("audit-log"));
    if (!log.ok()) return log.status();
    auth->set_audit_log(*std::move(log));
  } else {
    auth->set_audit_log(AuditLog::Stderr());
  }
  return auth;
}

volatile std::sig_atomic_t g_stop = 0;
void OnSignal(int) { g_stop = 1; }
std::atomic<bool> g_reopen{false};  // lock-free, so a signal handler may set it
void OnHangup(int) { g_reopen = true; }

// Scrape-time metrics of the brick cache and the encode jobs.
std::vector<prometheus::MetricFamily> ServiceCollectors(const BrickCacheStats& c, const std::vector<v1::Job>& jobs) {
  const double brick_bytes = static_cast<double>(kBrickStride) * kBrickStride * kBrickStride * sizeof(float);
  std::vector<prometheus::MetricFamily> out = {
      CounterFamily("voxcast_brick_cache_hits_total", "Decoded-brick cache hits", static_cast<double>(c.hits)),
      CounterFamily("voxcast_brick_cache_misses_total", "Decoded-brick cache misses (a decode on the request's path)",
                    static_cast<double>(c.misses)),
      CounterFamily("voxcast_brick_cache_decodes_total", "Bricks decoded from compressed encodings (misses and prefetches)",
                    static_cast<double>(c.decodes)),
      CounterFamily("voxcast_brick_cache_prefetched_total", "Bricks decoded ahead of playback", static_cast<double>(c.prefetched)),
      CounterFamily("voxcast_brick_cache_evictions_total", "Bricks evicted under the byte budget", static_cast<double>(c.evictions)),
      CounterFamily("voxcast_bytes_decoded_total", "Decoded brick samples produced, in bytes",
                    static_cast<double>(c.decodes) * brick_bytes),
      GaugeFamily("voxcast_brick_cache_bytes", "Bytes the decoded-brick cache holds", {{{}, static_cast<double>(c.bytes)}}),
      GaugeFamily("voxcast_brick_cache_budget_bytes", "The decoded-brick cache's byte budget", {{{}, static_cast<double>(c.budget)}}),
      GaugeFamily("voxcast_brick_cache_external_bytes",
                  "Bytes held beside the cache and counted in its budget (GL textures, open originals)",
                  {{{}, static_cast<double>(c.external)}}),
  };
  std::map<std::string, double> by_state = {{"queued", 0}, {"running", 0}, {"succeeded", 0}, {"failed", 0}, {"cancelled", 0}};
  std::vector<std::pair<std::vector<prometheus::ClientMetric::Label>, double>> progress;
  for (const v1::Job& j : jobs) {
    const char* state = j.state() == v1::JOB_QUEUED      ? "queued"
                        : j.state() == v1::JOB_RUNNING   ? "running"
                        : j.state() == v1::JOB_SUCCEEDED ? "succeeded"
                        : j.state() == v1::JOB_FAILED    ? "failed"
                                                         : "cancelled";
    by_state[state] += 1;
    // Job ids only: a study id in a metric would reach whoever reads the dashboards.
    if (j.state() == v1::JOB_RUNNING) progress.push_back({{{"job_id", j.job_id()}}, j.percent()});
  }
  std::vector<std::pair<std::vector<prometheus::ClientMetric::Label>, double>> states;
  for (const auto& [k, v] : by_state) states.push_back({{{"state", k}}, v});
  out.push_back(GaugeFamily("voxcast_jobs", "Encode jobs the server knows, by state", states));
  out.push_back(GaugeFamily("voxcast_job_percent", "Progress of running encode jobs", progress));
  return out;
}

// What the store's check at open asks of a local encoding file: its codec's reader opens it
// (header, index and their CRC-32Cs).
absl::Status VerifyEncodingObject(StoredCodec codec, std::unique_ptr<esw::ByteSource> source) {
  if (codec == StoredCodec::kEsw) return esw::EswReader::Open(std::move(source)).status();
  if (codec == StoredCodec::kKeyBlock) return keyblock::KeyBlockReader::Open(std::move(source)).status();
  return absl::OkStatus();
}

// The serve flags that size the server, checked before anything is opened (each error is a
// usage error).
struct ServeLimits {
  int64_t cache_mb = 1024, jobs = 1, workers = 0;
  int64_t max_pixels = 0;
  uint64_t max_study_bytes = 0;
  int64_t ingest_slots = 0;
  FullQualitySource full_quality_source = FullQualitySource::kOriginal;
};

absl::StatusOr<ServeLimits> ParseServeLimits(const CliArgs& args) {
  ServeLimits l;
  l.workers = AvailableCores();
  if ((args.Has("cache-mb") && (!absl::SimpleAtoi(args.Get("cache-mb"), &l.cache_mb) || l.cache_mb < 1)) ||
      (args.Has("jobs") && (!absl::SimpleAtoi(args.Get("jobs"), &l.jobs) || l.jobs < 1 || l.jobs > 64)) ||
      (args.Has("render-workers") && (!absl::SimpleAtoi(args.Get("render-workers"), &l.workers) || l.workers < 1 || l.workers > 64))) {
    return absl::InvalidArgumentError("--cache-mb, --jobs and --render-workers take positive integers (--jobs and --render-workers up to 64)");
  }
  l.max_pixels = RenderServiceOptions().max_pixels;
  if (args.Has("max-pixels") && (!absl::SimpleAtoi(args.Get("max-pixels"), &l.max_pixels) || l.max_pixels < 64 * 64 ||
                                 l.max_pixels > int64_t{8192} * 8192)) {
    return absl::InvalidArgumentError("--max-pixels takes a pixel count 4096..67108864 (8192x8192)");
  }
  l.max_study_bytes = DefaultMaxStudyBytes();
  if (args.Has("max-study-bytes")) {
    auto v = ParseByteSize(args.Get("max-study-bytes"), "--max-study-bytes");
    if (!v.ok()) return v.status();
    l.max_study_bytes = *v;
  }
  l.ingest_slots = kDefaultIngestSlots;
  if (args.Has("ingest-slots") && (!absl::SimpleAtoi(args.Get("ingest-slots"), &l.ingest_slots) || l.ingest_slots < 1 ||
                                   l.ingest_slots > 64)) {
    return absl::InvalidArgumentError("--ingest-slots takes an integer 1..64");
  }
  if (args.Has("full-quality-source")) {
    auto s = ParseFullQualitySource(args.Get("full-quality-source"));
    if (!s.ok()) return absl::InvalidArgumentError(absl::StrCat("--", s.status().message()));
    l.full_quality_source = *s;
  }
  return l;
}

// Beyond loopback, a server without tokens gives every host on the network full access,
// server-path ingest and deletes included: only on request.
absl::Status CheckExposure(const CliArgs& args, const std::string& listen) {
  if (args.Has("metrics-listen") && !IsLoopbackListen(args.Get("metrics-listen")) && !args.Has("auth-tokens") &&
      !args.Has("insecure")) {
    return absl::FailedPreconditionError(
        absl::StrCat("--metrics-listen ", args.Get("metrics-listen"),
                     " reaches beyond this machine: give --auth-tokens FILE (a metrics token scrapes), or --insecure"));
  }
  if (!IsLoopbackListen(listen) && !args.Has("auth-tokens") && !args.Has("insecure")) {
    return absl::FailedPreconditionError(
        absl::StrCat("--listen ", listen, " reaches beyond this machine: give --auth-tokens FILE (and --tls-cert/--tls-key), "
                     "or --insecure to serve every client with full access"));
  }
  return absl::OkStatus();
}

// --log: JSON lines to stdout ("-") or a file; null without the flag.
absl::StatusOr<std::unique_ptr<StructuredLog>> OpenStructuredLog(const CliArgs& args) {
  if (!args.Has("log")) return nullptr;
  if (args.Get("log") == "-") return std::make_unique<StructuredLog>();
  return StructuredLog::Open(args.Get("log"));
}

// --metrics-listen: Prometheus /metrics; null without the flag. With tokens, /metrics answers
// only a metrics or admin token, given as the password of HTTP basic auth (Prometheus:
// basic_auth with password_file); anyone else gets 401.
absl::StatusOr<std::unique_ptr<prometheus::Exposer>> OpenMetricsPort(const CliArgs& args, const Authorizer* a,
                                                                     ServiceMetrics& metrics) {
  std::unique_ptr<prometheus::Exposer> exposer;
  if (!args.Has("metrics-listen")) return exposer;
  try {
    exposer = std::make_unique<prometheus::Exposer>(args.Get("metrics-listen"));
  } catch (const std::exception& e) {
    return absl::UnavailableError(absl::StrCat("--metrics-listen ", args.Get("metrics-listen"), ": ", e.what()));
  }
  if (a && a->enforcing()) {
    exposer->RegisterAuth([a](const std::string&, const std::string& password) { return a->MayScrapeMetrics(password); },
                          "voxcast metrics");
  }
  metrics.RegisterWith(*exposer);
  return exposer;
}

// The gRPC server on `listen`, every RPC through the metrics interceptor; null (or port 0)
// when it cannot listen.
std::unique_ptr<grpc::Server> StartGrpcServer(const std::string& listen,
                                              const std::shared_ptr<grpc::ServerCredentials>& credentials,
                                              ServiceMetrics& metrics, std::initializer_list<grpc::Service*> services,
                                              int* port) {
  grpc::ServerBuilder builder;
  builder.AddListeningPort(listen, credentials, port);
  {
    std::vector<std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface>> creators;
    creators.push_back(metrics.InterceptorFactory());
    builder.experimental().SetInterceptorCreators(std::move(creators));
  }
  for (grpc::Service* s : services) builder.RegisterService(s);
  // Frames and brick streams exceed gRPC's 4 MB default; 256 MiB bounds one message.
  builder.SetMaxReceiveMessageSize(256 << 20);
  builder.SetMaxSendMessageSize(256 << 20);
  return builder.BuildAndStart();
}

// Until SIGINT or SIGTERM; a SIGHUP (logrotate moved the logs) reopens them.
void ServeUntilStopped(StructuredLog* log, const Authorizer* a) {
  while (!g_stop) {
    std::this_thread::sleep_for(std::chrono::milliseconds(50));
    if (g_reopen.exchange(false)) {  // logrotate moved the logs: write to new files
      if (log) (void)log->Reopen();
      if (a && a->audit_log()) (void)a->audit_log()->Reopen();
      if (log) log->Write("info", "logs_reopened", "");
    }
  }
}

// serve: flag checks, the store and catalog, the services, listening, then shutdown.
int Serve(const CliArgs& args) {
  // Everything the server writes (the store's objects and directories, the catalog, scratch,
  // logs) is its own: files 0600, directories 0700.
  ::umask(077);
  const std::string listen = args.Get("listen", "127.0.0.1:0");
  const std::string store_dir = args.Get("store", "voxcast-store");
  StoreOptions store_options;
  store_options.catalog_url = args.Get("catalog");  // "": ROOT/catalog.sqlite
  store_options.objects_url = args.Get("objects");  // "": files under ROOT/studies
  store_options.verify_encoding = VerifyEncodingObject;
  const absl::StatusOr<ServeLimits> limits = ParseServeLimits(args);
  if (!limits.ok()) return Usage(args, limits.status());
  const uint64_t max_study_bytes = limits->max_study_bytes;
  if (absl::Status s = CheckExposure(args, listen); !s.ok()) return Fail(s);
  auto credentials = ServerCredentialsFrom(args);
  if (!credentials.ok()) return Fail(credentials.status());
  auto auth = AuthorizerFrom(args);
  if (!auth.ok()) return Fail(auth.status());
  const Authorizer* a = auth->get();  // null: no access control
  // The store is opened (and created) once the flags are known to be good.
  auto store = StudyStore::Open(store_dir, store_options);
  if (!store.ok()) return Fail(store.status());
  auto ingest_roots = IngestRoots(args.GetAll("ingest-root"), (*store)->root(),
                                  {args.Get("auth-tokens"), args.Get("tls-key"), args.Get("audit-log")});
  if (!ingest_roots.ok()) return Fail(ingest_roots.status());
  if (!args.Has("auth-tokens")) {
    std::cerr << "voxcast-server: no --auth-tokens: every client has full access\n";
  }
  ServerInfoServiceImpl info(a);
  HealthServiceImpl health(a);  // in place of gRPC's default one, which answers anyone
  StudyServiceImpl studies(**store, a);
  if (args.Has("pacs-allow")) studies.set_pacs_allowlist(absl::StrSplit(args.Get("pacs-allow"), ',', absl::SkipEmpty()));
  studies.set_ingest_roots(*ingest_roots);
  studies.set_max_study_bytes(max_study_bytes);
  studies.set_max_concurrent_loads(static_cast<int>(limits->ingest_slots));
  JobServiceImpl job_service(**store, static_cast<int>(limits->jobs), a);
  BlockServiceImpl blocks(**store, {}, a);
  RenderServiceOptions ro;
  ro.cache_bytes = static_cast<uint64_t>(limits->cache_mb) << 20;
  ro.backend = args.Get("backend");
  ro.workers = static_cast<int>(limits->workers);
  ro.max_pixels = limits->max_pixels;
  ro.full_quality_source = limits->full_quality_source;
  RenderServiceImpl render(**store, ro, a);
  render.engine().WarmUp();  // the backends, before the first frame asks for one
  info.set_details([&render, &ro, max_study_bytes](v1::ServerInfo& out) {
    const BrickCacheStats c = render.cache_stats();
    out.set_render_workers(render.workers());
    out.set_cache_bytes(c.bytes);
    out.set_cache_external_bytes(c.external);
    out.set_cache_budget_bytes(c.budget);
    out.set_max_pixels(ro.max_pixels);
    out.set_max_study_bytes(max_study_bytes);
    out.set_full_quality_source(FullQualitySourceName(ro.full_quality_source));
    if (auto b = render.engine().DefaultBackend(); b.ok()) {
      out.set_render_backend(b->first);
      out.set_renderer(b->second);
    }
  });
  // Metrics and structured logs: every RPC through one interceptor; the brick cache and the
  // encode jobs read at scrape time.
  absl::StatusOr<std::unique_ptr<StructuredLog>> log = OpenStructuredLog(args);
  if (!log.ok()) return Fail(log.status());
  ServiceMetrics metrics(log->get());
  metrics.AddCollector([&render, &job_service] { return ServiceCollectors(render.cache_stats(), job_service.Snapshot()); });
  absl::StatusOr<std::unique_ptr<prometheus::Exposer>> exposer = OpenMetricsPort(args, a, metrics);
  if (!exposer.ok()) return Fail(exposer.status());
  int port = 0;
  std::unique_ptr<grpc::Server> server =
      StartGrpcServer(listen, *credentials, metrics, {&info, &health, &studies, &job_service, &blocks, &render}, &port);
  if (!server || port == 0) {
    return Fail(absl::UnavailableError(
        absl::StrCat("cannot listen on ", listen,
                     args.Has("tls-cert") ? " with TLS (are --tls-cert and --tls-key a certificate and its key?)" : "")));
  }
  // Handlers before the line that tells a supervisor (or a test) the server is up: a SIGHUP
  // or SIGTERM right after it must not meet the default action.
  std::signal(SIGINT, OnSignal);
  std::signal(SIGTERM, OnSignal);
  std::signal(SIGHUP, OnHangup);
  const std::string host = listen.substr(0, listen.rfind(':'));
  const std::unique_ptr<prometheus::Exposer>& metrics_port = *exposer;
  std::cout << nlohmann::json{{"listening", absl::StrCat(host, ":", port)},
                              {"port", port},
                              {"store", store_dir},
                              {"objects", (*store)->objects().Describe()},
                              {"tls", args.Has("tls-cert")},
                              {"access_control", args.Has("auth-tokens")},
                              {"ingest_roots", *ingest_roots},
                              {"max_study_bytes", max_study_bytes},
                              {"render_workers", limits->workers},
                              {"full_quality_source", FullQualitySourceName(limits->full_quality_source)},
                              {"metrics_port", metrics_port && !metrics_port->GetListeningPorts().empty()
                                                   ? nlohmann::json(metrics_port->GetListeningPorts().front())
                                                   : nlohmann::json(nullptr)}}
                   .dump()
            << std::endl;
  ServeUntilStopped(log->get(), a);
  job_service.Shutdown();  // cancels running jobs and ends their watch streams first
  server->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(2));
  return 0;
}

int Ingest(const CliArgs& args) {
  auto options = LoadOptionsFrom(args);
  if (!options.ok()) return Usage(args, options.status());
  std::vector<std::string> inputs(args.positional.begin() + 1, args.positional.end());
  auto study = LoadInput(inputs, *options);
  if (!study.ok()) return Fail(study.status());
  std::cout << StudySummaryJson(*study, inputs[0]) << std::endl;
  if (args.Has("out")) {
    if (auto s = WriteNrrd(*study, args.Get("out"), {.gzip = args.Get("out").ends_with(".gz")}); !s.ok()) return Fail(s);
  }
  return 0;
}

// What a local render's INPUT is (FileSourceFacts): an .esw file (lossy but where its coding
// bounds the error at 0), a .kbk file (lossy), or an original.
SourceFacts InputSource(const std::vector<std::string>& inputs, const Study& metadata) {
  if (inputs.size() == 1 && esw::IsEswFile(inputs[0])) {
    auto reader = esw::EswReader::OpenFile(inputs[0]);  // the index again; LoadInput read it
    const std::optional<double> bound = reader.ok() ? esw::MaxErrorBound((*reader)->index()) : std::nullopt;
    return FileSourceFacts(StoredCodec::kEsw, bound, metadata.rescale_slope, metadata.modality);
  }
  const StoredCodec codec =
      inputs.size() == 1 && keyblock::IsKeyBlockFile(inputs[0]) ? StoredCodec::kKeyBlock : StoredCodec::kOriginal;
  return FileSourceFacts(codec, std::nullopt, metadata.rescale_slope, metadata.modality);
}

// The burn-in the flags ask for (the LOSSY label of an .esw or .kbk INPUT unless
// --no-lossy-label), in `image` before it is written. A burn-in that cannot be drawn leaves
// the image as rendered: the note it returns says so.
std::string BurnInFlags(const CliArgs& args, const SourceFacts& source, RenderImage& image) {
  absl::StatusOr<RenderCall> call = RenderCallFromFlags(args);  // checked before the render
  const absl::Status s =
      call.ok() ? BurnInAnnotations(image, AnnotationsOf(source, image.placement), call->burn_in) : call.status();
  return s.ok() ? std::string() : absl::StrCat("written without its burn-in: ", s.message());
}

void PrintRenderStats(const RenderImage& image, const RenderRequest& request, const std::string& out,
                      const SourceFacts& source, const std::string& burn_note) {
  const RenderStats& st = image.stats;
  nlohmann::json j = {{"backend", st.backend},
                      {"mode", std::string(RenderModeName(request.mode))},
                      {"width", image.width},
                      {"height", image.height},
                      {"ms", st.ms},
                      {"bricks_total", st.bricks_total},
                      {"bricks_skipped", st.bricks_skipped},
                      {"samples", st.samples >= 0 ? nlohmann::json(st.samples) : nlohmann::json(nullptr)},
                      {"out", out}};
  if (!st.method.empty()) j["method"] = st.method;
  if (!st.note.empty() || !burn_note.empty()) {
    j["note"] = st.note.empty() ? burn_note : burn_note.empty() ? st.note : absl::StrCat(st.note, "; ", burn_note);
  }
  // What was read (docs/design.md): the source, whether it is lossy, and what bounds its
  // error where the file says (ESW's --max-error); a local file has no measured error.
  j["source"] = StoredCodecName(source.codec);
  j["lossy"] = source.lossy;
  if (source.lossy && source.max_abs_err > 0) j["max_abs_err_bound"] = source.max_abs_err;
  j["source_label"] = source.label;
  const FrameAnnotations a = AnnotationsOf(source, image.placement);
  j["edges"] = {{"left", a.edges.left}, {"right", a.edges.right}, {"top", a.edges.top}, {"bottom", a.edges.bottom}};
  j["mm_per_pixel"] = a.mm_per_pixel;
  if (st.keyimages_rendered >= 0) {
    j["keyimages_rendered"] = st.keyimages_rendered;
    j["keyimages_reused"] = st.keyimages_reused;
    j["blocks_composed"] = st.blocks_composed;
  }
  std::cout << j.dump() << std::endl;
}

// `render` on a KeyBlock file: KeyImages straight from the file (no frame is decoded unless
// the request needs regular rendering; the output's "note" says so).
int RenderKeyImages(const CliArgs& args, const std::string& path) {
  auto reader = keyblock::KeyBlockReader::OpenFile(path);
  if (!reader.ok()) return Fail(reader.status());
  auto request = RenderRequestFromArgs(args, (*reader)->index().dims.t, (*reader)->metadata().modality);
  if (!request.ok()) return Fail(request.status());
  std::string why;
  auto backend = MakeRenderBackend(args.Get("backend"), &why);
  if (!backend.ok()) return Fail(backend.status());
  KeyImageRenderer renderer(**reader, **backend);
  auto image = renderer.Render(*request);
  if (!image.ok()) return Fail(image.status());
  auto encoding = ImageEncodingFromFlags(args);
  if (!encoding.ok()) return Usage(args, encoding.status());
  const SourceFacts source = InputSource({path}, (*reader)->metadata());
  const std::string burn_note = BurnInFlags(args, source, *image);
  if (auto s = WriteImage(*image, args.Get("out"), *encoding); !s.ok()) return Fail(s);
  std::cerr << "voxcast-server: render backend " << (*backend)->name()
            << (why.empty() ? std::string() : " (" + why + ")") << "\n";
  if (!image->stats.note.empty()) std::cerr << "voxcast-server: " << image->stats.note << "\n";
  if (!burn_note.empty()) std::cerr << "voxcast-server: " << burn_note << "\n";
  PrintRenderStats(*image, *request, args.Get("out"), source, burn_note);
  return 0;
}

int Render(const CliArgs& args) {
  // The view's flags are checked before any input is read (a malformed --size or an
  // absurd --step is a usage error); what needs the study (frame, crop, tf) comes after.
  {
    auto call = RenderCallFromFlags(args);
    if (!call.ok()) return Usage(args, call.status());
    if (absl::Status s = AsFlagError(ValidateRenderView(*call)); !s.ok()) return Usage(args, s);
  }
  // A cluster transfer function (tf auto's tf.json): a per-voxel classification.
  const bool cluster_tf = args.Has("tf") && IsClusterTfFile(args.Get("tf"));
  if (args.positional.size() == 2 && !args.Has("no-keyimage") && !cluster_tf &&
      keyblock::IsKeyBlockFile(args.positional[1])) {
    return RenderKeyImages(args, args.positional[1]);
  }
  auto options = LoadOptionsFrom(args);
  if (!options.ok()) return Usage(args, options.status());
  std::vector<std::string> inputs(args.positional.begin() + 1, args.positional.end());
  auto study = LoadInput(inputs, *options);
  if (!study.ok()) return Fail(study.status());
  CliArgs request_args = args;
  if (cluster_tf) request_args.options.erase("tf");
  auto request = RenderRequestFromArgs(request_args, *study);
  if (!request.ok()) return Fail(request.status());
  if (cluster_tf) {
    auto rgba = ApplyClusterTf(args.Get("tf"), *study, request->frame);
    if (!rgba.ok()) return Fail(rgba.status());
    auto classification = MakeVoxelClassification(study->dims(), *std::move(rgba));
    if (!classification.ok()) return Fail(classification.status());
    request->classification = *std::move(classification);
  }
  std::string why;
  auto backend = MakeRenderBackend(args.Get("backend"), &why);
  if (!backend.ok()) return Fail(backend.status());
  StudyBrickSource bricks(*study);
  auto image = (*backend)->Render(*study, bricks, *request);
  if (!image.ok()) return Fail(image.status());
  auto encoding = ImageEncodingFromFlags(args);
  if (!encoding.ok()) return Usage(args, encoding.status());
  const SourceFacts source = InputSource(inputs, *study);
  const std::string burn_note = BurnInFlags(args, source, *image);
  if (auto s = WriteImage(*image, args.Get("out"), *encoding); !s.ok()) return Fail(s);
  // Which backend drew the image, and why any before it in the EGL -> OSMesa -> CPU order
  // were passed over (after success, so an error stays one line).
  std::cerr << "voxcast-server: render backend " << (*backend)->name()
            << (why.empty() ? std::string() : " (" + why + ")") << "\n";
  if (!burn_note.empty()) std::cerr << "voxcast-server: " << burn_note << "\n";
  PrintRenderStats(*image, *request, args.Get("out"), source, burn_note);
  return 0;
}

// `tf auto INPUT --out tf.json ...`: automatic transfer-function design (thesis ch. 4).
int TfAuto(const CliArgs& args) {
  auto options = LoadOptionsFrom(args);
  if (!options.ok()) return Usage(args, options.status());
  std::vector<std::string> inputs(args.positional.begin() + 2, args.positional.end());
  auto study = LoadInput(inputs, *options);
  if (!study.ok()) return Fail(study.status());
  auto summary = RunTfAuto(*study, args);
  if (!summary.ok()) return Fail(summary.status());
  std::cout << *summary << std::endl;
  return 0;
}

// `vessels INPUT --seed-range LO,HI --allowed LO,HI --out tree.json [--mesh vessels.obj]`.
int Vessels(const CliArgs& args) {
  auto options = LoadOptionsFrom(args);
  if (!options.ok()) return Usage(args, options.status());
  std::vector<std::string> inputs(args.positional.begin() + 1, args.positional.end());
  auto study = LoadInput(inputs, *options);
  if (!study.ok()) return Fail(study.status());
  auto summary = RunVessels(*study, args);
  if (!summary.ok()) return Fail(summary.status());
  std::cout << *summary << std::endl;
  return 0;
}

// `flow tree.json --q0 Q --v0 V --frames N --out DIR [--background INPUT]`.
int Flow(const CliArgs& args) {
  std::optional<Study> background;
  if (args.Has("background")) {
    auto options = LoadOptionsFrom(args);
    if (!options.ok()) return Usage(args, options.status());
    auto study = LoadInput({args.Get("background")}, *options);
    if (!study.ok()) return Fail(study.status());
    background = *std::move(study);
  }
  auto summary = RunFlow(args, background ? &*background : nullptr);
  if (!summary.ok()) return Fail(summary.status());
  std::cout << *summary << std::endl;
  return 0;
}

long MaxRssBytes() {
  rusage r{};
  getrusage(RUSAGE_SELF, &r);
  return r.ru_maxrss * 1024L;
}

int BenchIngest(const CliArgs& args) {
  const std::string input = args.Get("input", "../shared/data/ct_chest_lidc0314/dicom");
  const long baseline = MaxRssBytes();
  const auto t0 = std::chrono::steady_clock::now();
  auto study = LoadStudy(input);
  const double load_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  if (!study.ok()) return Fail(study.status());
  const long peak = MaxRssBytes();
  nlohmann::json j = {{"kind", "ingest"},
                      {"dataset", input},
                      {"format", study->source_format},
                      {"dims", {study->dims().x, study->dims().y, study->dims().z, study->dims().t}},
                      {"decoded_bytes", study->TotalBytes()},
                      {"load_s", load_s},
                      {"mb_per_s", study->TotalBytes() / 1e6 / load_s},
                      {"baseline_rss_bytes", baseline},
                      {"peak_rss_bytes", peak},
                      {"peak_over_decoded", static_cast<double>(peak) / study->TotalBytes()},
                      {"added_rss_over_decoded", static_cast<double>(peak - baseline) / study->TotalBytes()}};
  std::cout << j.dump() << std::endl;
  return 0;
}

// `encode --codec keyblock --block XxYxZ --dthres D [--branching F] [--gof N]`.
int EncodeKeyBlockCommand(const CliArgs& args) {
  auto parsed = ParseKeyBlockOptions(args);
  if (!parsed.ok()) return Usage(args, parsed.status());
  const keyblock::KeyBlockOptions& o = *parsed;
  auto options = LoadOptionsFrom(args);
  if (!options.ok()) return Usage(args, options.status());
  auto study = LoadInput({args.positional[1]}, *options);
  if (!study.ok()) return Fail(study.status());
  auto st = keyblock::EncodeKeyBlockFile(*study, o, args.positional[2]);
  if (!st.ok()) return Fail(st.status());
  std::cout << nlohmann::json{{"codec", "keyblock"},
                              {"input", args.positional[1]},
                              {"output", args.positional[2]},
                              {"block", o.block},
                              {"dthres", o.dthres},
                              {"branching", o.branching},
                              {"gof", o.gof},
                              {"bytes_in", study->TotalBytes()},
                              {"bytes_out", st->bytes},
                              {"blocks", st->blocks},
                              {"keyblocks", st->keyblocks},
                              {"space_savings", st->space_savings},
                              {"final_dthres", st->final_dthres},
                              {"threshold_growths", st->rebuilds},
                              {"encode_s", st->encode_s}}
                   .dump()
            << std::endl;
  return 0;
}

// The other codec's options are refused, and OUTPUT is named for what the codec writes.
absl::Status CheckEncodeArgs(const CliArgs& args, const std::string& codec) {
  const bool esw = codec == "esw";
  std::set<std::string> other = esw ? KeyBlockValuedOptions() : EswValuedOptions();
  if (!esw) other.insert(EswFlagOptions().begin(), EswFlagOptions().end());
  for (const std::string& name : other) {
    if (args.Has(name)) {
      return absl::InvalidArgumentError(
          absl::StrCat("--", name, " is an option of --codec ", esw ? "keyblock" : "esw", ", not of --codec ", codec));
    }
  }
  const std::string ext = esw ? ".esw" : ".kbk";
  if (!HasExtension(args.positional[2], {ext})) {
    return absl::InvalidArgumentError(
        absl::StrCat("OUTPUT '", args.positional[2], "': --codec ", codec, " writes a ", ext, " file"));
  }
  return absl::OkStatus();
}

int Encode(const CliArgs& args) {
  const std::string codec = args.Get("codec", "esw");
  if (auto s = CheckEncodeArgs(args, codec); !s.ok()) return Usage(args, s);
  if (codec == "keyblock") return EncodeKeyBlockCommand(args);
  auto options = LoadOptionsFrom(args);
  if (!options.ok()) return Usage(args, options.status());
  auto esw_options = ParseEswOptions(args);
  if (!esw_options.ok()) return Usage(args, esw_options.status());
  auto study = LoadInput({args.positional[1]}, *options);
  if (!study.ok()) return Fail(study.status());
  auto stats = esw::EncodeEswFile(*study, *esw_options, args.positional[2]);
  if (!stats.ok()) return Fail(stats.status());
  nlohmann::json frames = nlohmann::json::array();
  for (const auto& f : stats->frames) {
    frames.push_back({{"kind", f.kind == esw::FrameKind::kKey ? "key" : "predicted"},
                      {"type1", f.type1},
                      {"type2", f.type2},
                      {"raw", f.raw},
                      {"recoded", f.recoded},
                      {"corrected", f.corrected},
                      {"search_points_per_block", f.search_points},
                      {"level1_size", f.level1_size},
                      {"bytes", f.bytes},
                      {"seconds", f.total_s}});
  }
  std::cout << nlohmann::json{{"codec", "esw"},
                              {"input", args.positional[1]},
                              {"output", args.positional[2]},
                              {"params", nlohmann::json::parse(EswOptionsJson(*esw_options))},
                              {"max_error_bound", stats->max_error >= 0 ? nlohmann::json(stats->max_error)
                                                                        : nlohmann::json(nullptr)},
                              {"bytes_in", study->TotalBytes()},
                              {"bytes_out", stats->bytes},
                              {"cr", static_cast<double>(study->TotalBytes()) / stats->bytes},
                              {"bytes_no_entropy", stats->raw_bytes},
                              {"encode_s", stats->encode_s},
                              {"frames", frames}}
                   .dump()
            << std::endl;
  return 0;
}

int Main(int argc, char** argv) {
  const CommandLine::Parsed parsed = ServerCommandLine().Parse({argv + 1, argv + argc}, std::cout, std::cerr);
  if (parsed.command == nullptr) return parsed.exit_code;
  const CliArgs& args = parsed.args;
  const std::string& cmd = parsed.command->name();
  if (cmd == "serve") return Serve(args);
  if (cmd == "ingest") return Ingest(args);
  if (cmd == "render") return Render(args);
  if (cmd == "tf auto") return TfAuto(args);
  if (cmd == "vessels") return Vessels(args);
  if (cmd == "flow") return Flow(args);
  if (cmd == "encode") return Encode(args);
  if (cmd == "bench ingest") return BenchIngest(args);
  if (cmd == "bench codec") return RunCodecBench(args);
  if (cmd == "bench keyblock") return RunKeyBlockBench(args);
  if (cmd == "bench tf") return RunTfBench(args);
  if (cmd == "bench vessels") return RunVesselBench(args);
  if (cmd == "bench service") return RunServiceBench(args);
  if (cmd == "bench render") return RunRenderBench(args);
  if (cmd == "bench frame-codec") return RunFrameCodecBench(args);
  std::cerr << "voxcast-server: '" << cmd << "' has no handler\n";  // a spec without a branch here
  return kExitFailure;
}

}  // namespace
}  // namespace voxcast

int main(int argc, char** argv) {
  voxcast::RetainFreedMemory();
  try {
    return voxcast::Main(argc, argv);
  } catch (const std::exception& e) {
    std::cerr << "voxcast-server: internal error: " << e.what() << "\n";
    return 1;
  }
}
