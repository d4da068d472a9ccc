// voxcast.v1.ServerInfoService: version and capabilities of a running server; and
// grpc.health.v1.Health/Check under the same access control.
#ifndef VOXCAST_SERVER_SERVICE_SERVER_INFO_SERVICE_H_
#define VOXCAST_SERVER_SERVICE_SERVER_INFO_SERVICE_H_

#include <chrono>
#include <functional>

#include <grpcpp/grpcpp.h>

#include "voxcast/v1/server.grpc.pb.h"

namespace voxcast {

class Authorizer;

class ServerInfoServiceImpl final : public v1::ServerInfoService::Service {
 public:
  // `auth` (may be null: no access control) must outlive the service.
  explicit ServerInfoServiceImpl(const Authorizer* auth = nullptr);
  grpc::Status GetServerInfo(grpc::ServerContext* context, const v1::GetServerInfoRequest* request,
                             v1::ServerInfo* response) override;
  // Fills the running figures (cache, workers, limits) of every answer. Set before the
  // server starts.
  void set_details(std::function<void(v1::ServerInfo&)> details) { details_ = std::move(details); }

 private:
  const Authorizer* auth_;
  std::function<void(v1::ServerInfo&)> details_;
  std::chrono::steady_clock::time_point started_;
};

// grpc.health.v1.Health/Check and Watch, in place of gRPC's default health service (which answers
// anyone): SERVING for the whole server ("") and for the voxcast.v1 services, NOT_FOUND for
// other names. Needs a token like GetServerInfo. Watch is not offered (UNIMPLEMENTED). The
// messages are read and written as bytes (this project does not generate the health
// protos): the request's field 1 is the service name, the response's field 1 the status.
// Register it instead of calling grpc::EnableDefaultHealthCheckService(true).
class HealthServiceImpl final : public grpc::Service {
 public:
  explicit HealthServiceImpl(const Authorizer* auth = nullptr);

  grpc::Status Check(grpc::ServerContext* context, const grpc::ByteBuffer* request, grpc::ByteBuffer* response);
  grpc::Status Watch(grpc::ServerContext* context, const grpc::ByteBuffer* request,
                     grpc::ServerWriter<grpc::ByteBuffer>* writer);

 private:
  const Authorizer* auth_;
};

}  // namespace voxcast

#endif  // VOXCAST_SERVER_SERVICE_SERVER_INFO_SERVICE_H_
