// voxcast.v1.ServerInfoService: version and capabilities of a running server.
#ifndef VOXCAST_SERVER_SERVICE_SERVER_INFO_SERVICE_H_
#define VOXCAST_SERVER_SERVICE_SERVER_INFO_SERVICE_H_

#include <chrono>

#include "voxcast/v1/server.grpc.pb.h"

namespace voxcast {

class ServerInfoServiceImpl final : public v1::ServerInfoService::Service {
 public:
  ServerInfoServiceImpl();
  grpc::Status GetServerInfo(grpc::ServerContext* context, const v1::GetServerInfoRequest* request,
                             v1::ServerInfo* response) override;

 private:
  std::chrono::steady_clock::time_point started_;
};

}  // namespace voxcast

#endif  // VOXCAST_SERVER_SERVICE_SERVER_INFO_SERVICE_H_
