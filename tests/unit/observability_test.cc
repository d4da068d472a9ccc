// Metrics and structured logs of the service, on an in-process server on 127.0.0.1.
#include "server/service/observability.h"

#include <arpa/inet.h>
#include <sys/socket.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <sstream>

#include <grpcpp/grpcpp.h>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <prometheus/exposer.h>

#include "absl/strings/match.h"
#include "client/lib/client.h"
#include "server/service/server_info_service.h"
#include "tests/testing/test_data.h"

namespace voxcast {
namespace {

// An HTTP/1.0 GET on 127.0.0.1:port, the whole response.
std::string HttpGet(int port, const std::string& path) {
  const int fd = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_port = htons(static_cast<uint16_t>(port));
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  timeval tv{5, 0};
  setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof(tv));
  if (connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof(a)) != 0) {
    close(fd);
    return "";
  }
  const std::string req = "GET " + path + " HTTP/1.0\r\nHost: 127.0.0.1\r\n\r\n";
  (void)!write(fd, req.data(), req.size());
  std::string out;
  char buf[4096];
  for (ssize_t n; (n = read(fd, buf, sizeof(buf))) > 0;) out.append(buf, static_cast<size_t>(n));
  close(fd);
  return out;
}

TEST(Observability, EveryRpcIsTimedCountedAndLogged) {
  const std::string dir = testing::MakeTempDir("observability");
  auto log = StructuredLog::Open(dir + "/access.log").value();
  ServiceMetrics metrics(log.get());
  metrics.AddCollector([] {
    return std::vector<prometheus::MetricFamily>{
        CounterFamily("voxcast_test_collected_total", "a collector read at scrape time", 7)};
  });
  ServerInfoServiceImpl info;
  grpc::ServerBuilder b;
  int port = 0;
  b.AddListeningPort("127.0.0.1:0", grpc::InsecureServerCredentials(), &port);
  b.RegisterService(&info);
  std::vector<std::unique_ptr<grpc::experimental::ServerInterceptorFactoryInterface>> creators;
  creators.push_back(metrics.InterceptorFactory());
  b.experimental().SetInterceptorCreators(std::move(creators));
  auto server = b.BuildAndStart();
  ASSERT_GT(port, 0);
  {
    VoxcastClient client("127.0.0.1:" + std::to_string(port));
    for (int i = 0; i < 3; ++i) ASSERT_TRUE(client.GetServerInfo().ok());
  }
  server->Shutdown(std::chrono::system_clock::now() + std::chrono::seconds(1));
  server.reset();  // interceptors report when their calls are torn down

  const std::string text = metrics.Text();
  const std::string method = "method=\"/voxcast.v1.ServerInfoService/GetServerInfo\"";
  EXPECT_TRUE(absl::StrContains(text, "voxcast_rpc_duration_seconds_count{code=\"OK\"," + method + "} 3")) << text;
  EXPECT_TRUE(absl::StrContains(text, "voxcast_rpc_messages_sent_total{" + method + "} 3")) << text;
  EXPECT_TRUE(absl::StrContains(text, "voxcast_rpc_messages_received_total{" + method + "} 3")) << text;
  EXPECT_TRUE(absl::StrContains(text, "voxcast_test_collected_total 7")) << text;
  // The response carries a version string: bytes were counted.
  EXPECT_FALSE(absl::StrContains(text, "voxcast_rpc_bytes_sent_total{" + method + "} 0\n")) << text;

  // One JSON line per call, with the structured fields.
  std::ifstream in(dir + "/access.log");
  std::string line;
  int lines = 0;
  while (std::getline(in, line)) {
    auto j = nlohmann::json::parse(line);
    EXPECT_EQ(j["event"], "rpc");
    EXPECT_EQ(j["level"], "info");
    EXPECT_EQ(j["method"], "/voxcast.v1.ServerInfoService/GetServerInfo");
    EXPECT_EQ(j["code"], "OK");
    EXPECT_TRUE(absl::StrContains(j["peer"].get<std::string>(), "127.0.0.1"));
    EXPECT_EQ(j["ts"].get<std::string>().size(), std::string("2026-01-01T00:00:00.000Z").size());
    ++lines;
  }
  EXPECT_EQ(lines, 3);
  std::filesystem::remove_all(dir);
}

TEST(Observability, MetricsAreServedOverHttpOnLoopback) {
  ServiceMetrics metrics(nullptr);
  metrics.AddCollector([] {
    return std::vector<prometheus::MetricFamily>{GaugeFamily(
        "voxcast_test_jobs", "jobs by state", {{{{"state", "running"}}, 2}, {{{"state", "queued"}}, 5}})};
  });
  metrics.ObserveRpc("/x.Y/Z", "NOT_FOUND", 0.002, 1, 10, 1, "ipv4:127.0.0.1:1");
  prometheus::Exposer exposer("127.0.0.1:0");
  metrics.RegisterWith(exposer);
  const auto ports = exposer.GetListeningPorts();
  ASSERT_EQ(ports.size(), 1u);
  const std::string body = HttpGet(ports[0], "/metrics");
  EXPECT_TRUE(absl::StrContains(body, "200 OK")) << body;
  EXPECT_TRUE(absl::StrContains(body, "voxcast_test_jobs{state=\"queued\"} 5")) << body;
  EXPECT_TRUE(absl::StrContains(body, "voxcast_rpc_duration_seconds_count{code=\"NOT_FOUND\",method=\"/x.Y/Z\"} 1"))
      << body;
}

}  // namespace
}  // namespace voxcast
