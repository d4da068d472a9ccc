// Prometheus metrics (prometheus-cpp) and structured logs for the service.
//
// Every RPC passes through one server interceptor: it times the call, counts the messages
// and bytes it sends and receives, and at the call's end records
//   voxcast_rpc_duration_seconds{method, code}   histogram
//   voxcast_rpc_messages_sent_total{method}      frames of render sessions, unit batches, ...
//   voxcast_rpc_bytes_sent_total{method}
//   voxcast_rpc_messages_received_total{method}
// and writes one JSON line to the access log. Collectors added with AddCollector are read
// at scrape time (the brick cache's hits, misses, decodes and bytes; encode jobs by state
// and the progress of running ones). `voxcast-server serve --metrics-listen ADDR` serves
// them at http://ADDR/metrics.
#ifndef VOXCAST_SERVER_SERVICE_OBSERVABILITY_H_
#define VOXCAST_SERVER_SERVICE_OBSERVABILITY_H_

#include <cstdio>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include <grpcpp/support/server_interceptor.h>
#include <prometheus/collectable.h>
#include <prometheus/exposer.h>
#include <prometheus/counter.h>
#include <prometheus/family.h>
#include <prometheus/histogram.h>
#include <prometheus/registry.h>

#include "absl/status/statusor.h"

namespace voxcast {

// Structured logs: one JSON object per line, with "ts" (UTC, ISO 8601 with milliseconds),
// "level" and "event" first. Thread-safe; a line is one write.
class StructuredLog {
 public:
  // To stderr.
  StructuredLog();
  // Appends to `path`. Unavailable naming the path when it cannot be opened.
  static absl::StatusOr<std::unique_ptr<StructuredLog>> Open(const std::string& path);
  ~StructuredLog();
  // `fields`: a JSON object's members without braces (e.g. "\"method\":\"x\",\"ms\":3").
  void Write(const char* level, const char* event, const std::string& fields);
  // Opens the file again by its path (logrotate; `serve` does it on SIGHUP). No-op for stderr.
  absl::Status Reopen();

 private:
  StructuredLog(int fd, bool owned, std::string path = "") : fd_(fd), owned_(owned), path_(std::move(path)) {}
  std::mutex mu_;
  int fd_;
  bool owned_;
  std::string path_;
};

// A scrape-time collector: returns the families it has now.
using MetricsCollector = std::function<std::vector<prometheus::MetricFamily>()>;

class ServiceMetrics {
 public:
  // `log` (may be null): where each RPC's access line goes.
  explicit ServiceMetrics(StructuredLog* log);
  ~ServiceMetrics();

  std::shared_ptr<prometheus::Registry> registry() const { return registry_; }
  // For ServerBuilder::experimental().SetInterceptorCreators.
  std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface> InterceptorFactory();
  void AddCollector(MetricsCollector collector);
  // Serves the metrics and the collectors through `exposer` (/metrics).
  void RegisterWith(prometheus::Exposer& exposer);
  // The text exposition format of everything (what /metrics serves).
  std::string Text() const;

  // Called by the interceptor at the end of each RPC.
  void ObserveRpc(const std::string& method, const std::string& code, double seconds, uint64_t sent, uint64_t bytes_sent,
                  uint64_t received, const std::string& peer);

 private:
  class Collectors;
  StructuredLog* log_;
  std::shared_ptr<prometheus::Registry> registry_;
  std::shared_ptr<Collectors> collectors_;
  prometheus::Family<prometheus::Histogram>& duration_;
  prometheus::Family<prometheus::Counter>& sent_;
  prometheus::Family<prometheus::Counter>& bytes_;
  prometheus::Family<prometheus::Counter>& received_;
};

// Helpers for collectors: one family with unlabelled or labelled samples.
prometheus::MetricFamily CounterFamily(const std::string& name, const std::string& help, double value);
prometheus::MetricFamily GaugeFamily(const std::string& name, const std::string& help,
                                     const std::vector<std::pair<std::vector<prometheus::ClientMetric::Label>, double>>& values);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_SERVICE_OBSERVABILITY_H_
