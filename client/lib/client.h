// Client library for a voxcast server: one channel, typed calls, absl::Status errors.
#ifndef VOXCAST_CLIENT_LIB_CLIENT_H_
#define VOXCAST_CLIENT_LIB_CLIENT_H_

#include <chrono>
#include <memory>
#include <string>

#include <grpcpp/grpcpp.h>

#include "absl/status/statusor.h"
#include "voxcast/v1/server.grpc.pb.h"

namespace voxcast {

// gRPC status -> absl::Status, the one place the two meet on the client side.
absl::Status FromGrpc(const grpc::Status& s);

class VoxcastClient {
 public:
  explicit VoxcastClient(const std::string& address);
  absl::StatusOr<v1::ServerInfo> GetServerInfo(std::chrono::milliseconds deadline = std::chrono::seconds(5));

 private:
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<v1::ServerInfoService::Stub> info_;
};

}  // namespace voxcast

#endif  // VOXCAST_CLIENT_LIB_CLIENT_H_
