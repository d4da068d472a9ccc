#include "server/service/observability.h"

#include <fcntl.h>
#include <unistd.h>

#include <chrono>
#include <ctime>
#include <sstream>

#include <grpcpp/grpcpp.h>
#include <nlohmann/json.hpp>
#include <prometheus/exposer.h>
#include <prometheus/text_serializer.h>

#include "absl/strings/str_cat.h"
#include "common/base/iso_time.h"
#include "server/service/grpc_status.h"

namespace voxcast {
namespace {



using Hook = grpc::experimental::InterceptionHookPoints;

// Times one RPC and counts what it sends and receives; reports when the call is torn down.
class RpcInterceptor final : public grpc::experimental::Interceptor {
 public:
  RpcInterceptor(ServiceMetrics& metrics, grpc::experimental::ServerRpcInfo* info)
      : metrics_(metrics), ctx_(info->server_context()), method_(info->method()), start_(std::chrono::steady_clock::now()) {}
  ~RpcInterceptor() override {
    const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - start_).count();
    metrics_.ObserveRpc(method_, have_status_ ? GrpcCodeName(code_) : "CANCELLED", s, sent_, bytes_sent_, received_, peer_);
  }
  void Intercept(grpc::experimental::InterceptorBatchMethods* m) override {
    if (m->QueryInterceptionHookPoint(Hook::PRE_SEND_MESSAGE)) {
      ++sent_;
      // The serialized form, whatever the handler's message type (generated or raw bytes):
      // gRPC serializes here what it would serialize for sending anyway.
      if (grpc::ByteBuffer* b = m->GetSerializedSendMessage()) bytes_sent_ += b->Length();
    }
    if (m->QueryInterceptionHookPoint(Hook::POST_RECV_MESSAGE)) ++received_;
    if (m->QueryInterceptionHookPoint(Hook::PRE_SEND_STATUS)) {
      code_ = m->GetSendStatus().error_code();
      have_status_ = true;
      if (ctx_) peer_ = ctx_->peer();  // known once the call is under way
    }
    m->Proceed();
  }

 private:
  ServiceMetrics& metrics_;
  grpc::ServerContextBase* ctx_;
  std::string method_, peer_;
  std::chrono::steady_clock::time_point start_;
  uint64_t sent_ = 0, bytes_sent_ = 0, received_ = 0;
  grpc::StatusCode code_ = grpc::StatusCode::OK;
  bool have_status_ = false;
};

class Factory final : public grpc::experimental::ServerInterceptorFactoryInterface {
 public:
  explicit Factory(ServiceMetrics& m) : m_(m) {}
  grpc::experimental::Interceptor* CreateServerInterceptor(grpc::experimental::ServerRpcInfo* info) override {
    return new RpcInterceptor(m_, info);
  }

 private:
  ServiceMetrics& m_;
};

}  // namespace

StructuredLog::StructuredLog() : fd_(STDERR_FILENO), owned_(false) {}

absl::StatusOr<std::unique_ptr<StructuredLog>> StructuredLog::Open(const std::string& path) {
  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0640);
  if (fd < 0) return absl::UnavailableError(absl::StrCat(path, ": cannot open the log for appending"));
  return std::unique_ptr<StructuredLog>(new StructuredLog(fd, true, path));
}

absl::Status StructuredLog::Reopen() {
  if (!owned_ || path_.empty()) return absl::OkStatus();
  const int fd = ::open(path_.c_str(), O_WRONLY | O_CREAT | O_APPEND | O_CLOEXEC, 0640);
  if (fd < 0) return absl::UnavailableError(absl::StrCat(path_, ": cannot reopen the log"));
  std::lock_guard<std::mutex> lock(mu_);
  ::close(fd_);
  fd_ = fd;
  return absl::OkStatus();
}

StructuredLog::~StructuredLog() {
  if (owned_) ::close(fd_);
}

void StructuredLog::Write(const char* level, const char* event, const std::string& fields) {
  const int64_t now_ms =
      std::chrono::duration_cast<std::chrono::milliseconds>(std::chrono::system_clock::now().time_since_epoch()).count();
  std::string line = absl::StrCat("{\"ts\":\"", IsoTimeUtc(now_ms), "\",\"level\":\"", level, "\",\"event\":\"", event, "\"",
                                  fields.empty() ? "" : ",", fields, "}\n");
  // One write per line (O_APPEND): lines from several threads never interleave.
  std::lock_guard<std::mutex> lock(mu_);
  const ssize_t n = ::write(fd_, line.data(), line.size());
  (void)n;
}

class ServiceMetrics::Collectors final : public prometheus::Collectable {
 public:
  std::vector<prometheus::MetricFamily> Collect() const override {
    std::lock_guard<std::mutex> lock(mu_);
    std::vector<prometheus::MetricFamily> out;
    for (const auto& c : collectors_) {
      auto f = c();
      out.insert(out.end(), std::make_move_iterator(f.begin()), std::make_move_iterator(f.end()));
    }
    return out;
  }
  void Add(MetricsCollector c) {
    std::lock_guard<std::mutex> lock(mu_);
    collectors_.push_back(std::move(c));
  }

 private:
  mutable std::mutex mu_;
  std::vector<MetricsCollector> collectors_;
};

ServiceMetrics::ServiceMetrics(StructuredLog* log)
    : log_(log),
      registry_(std::make_shared<prometheus::Registry>()),
      collectors_(std::make_shared<Collectors>()),
      duration_(prometheus::BuildHistogram()
                    .Name("voxcast_rpc_duration_seconds")
                    .Help("Wall time of each RPC, from its start to its status, by method and status code")
                    .Register(*registry_)),
      sent_(prometheus::BuildCounter()
                .Name("voxcast_rpc_messages_sent_total")
                .Help("Messages sent by each method (frames of render sessions, unit batches of GetBricks, ...)")
                .Register(*registry_)),
      bytes_(prometheus::BuildCounter()
                 .Name("voxcast_rpc_bytes_sent_total")
                 .Help("Serialized bytes of the messages sent by each method")
                 .Register(*registry_)),
      received_(prometheus::BuildCounter()
                    .Name("voxcast_rpc_messages_received_total")
                    .Help("Messages received by each method (render controls, upload chunks, ...)")
                    .Register(*registry_)) {}

ServiceMetrics::~ServiceMetrics() = default;

std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface> ServiceMetrics::InterceptorFactory() {
  return std::make_unique<Factory>(*this);
}

void ServiceMetrics::AddCollector(MetricsCollector collector) {
  collectors_->Add(std::move(collector));
}

void ServiceMetrics::RegisterWith(prometheus::Exposer& exposer) {
  exposer.RegisterCollectable(registry_);
  exposer.RegisterCollectable(collectors_);
}

std::string ServiceMetrics::Text() const {
  auto families = registry_->Collect();
  auto extra = collectors_->Collect();
  families.insert(families.end(), extra.begin(), extra.end());
  std::ostringstream out;
  prometheus::TextSerializer().Serialize(out, families);
  return out.str();
}

void ServiceMetrics::ObserveRpc(const std::string& method, const std::string& code, double seconds, uint64_t sent,
                                uint64_t bytes_sent, uint64_t received, const std::string& peer) {
  static const prometheus::Histogram::BucketBoundaries kBuckets = {0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1,
                                                                   0.25,  0.5,    1,     2.5,  5,     10,   30,  60,
                                                                   300,   1800};
  duration_.Add({{"method", method}, {"code", code}}, kBuckets).Observe(seconds);
  sent_.Add({{"method", method}}).Increment(static_cast<double>(sent));
  bytes_.Add({{"method", method}}).Increment(static_cast<double>(bytes_sent));
  received_.Add({{"method", method}}).Increment(static_cast<double>(received));
  if (log_) {
    const nlohmann::json j = {{"method", method}, {"code", code},   {"ms", seconds * 1e3},
                              {"sent", sent},     {"bytes", bytes_sent}, {"received", received},
                              {"peer", peer}};
    std::string fields = j.dump();
    log_->Write("info", "rpc", fields.substr(1, fields.size() - 2));
  }
}

prometheus::MetricFamily CounterFamily(const std::string& name, const std::string& help, double value) {
  prometheus::MetricFamily f;
  f.name = name;
  f.help = help;
  f.type = prometheus::MetricType::Counter;
  prometheus::ClientMetric m;
  m.counter.value = value;
  f.metric.push_back(m);
  return f;
}

prometheus::MetricFamily GaugeFamily(const std::string& name, const std::string& help,
                                     const std::vector<std::pair<std::vector<prometheus::ClientMetric::Label>, double>>& values) {
  prometheus::MetricFamily f;
  f.name = name;
  f.help = help;
  f.type = prometheus::MetricType::Gauge;
  for (const auto& [labels, v] : values) {
    prometheus::ClientMetric m;
    m.label = labels;
    m.gauge.value = v;
    f.metric.push_back(m);
  }
  return f;
}

}  // namespace voxcast
