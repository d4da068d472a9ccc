// voxcast.v1.BlockService (proto/voxcast/v1/block.proto): an encoding's units byte for byte,
// so a thin client decodes frames itself (client/lib/fetch.h). A thin adaptor over the
// engine's UnitFetch (server/engine/unit_fetch.h), which plans and reads the units: the
// service authorizes, converts the request (FetchCall, server/api/requests.h) and packs the
// units into messages.
#ifndef VOXCAST_SERVER_SERVICE_BLOCK_SERVICE_H_
#define VOXCAST_SERVER_SERVICE_BLOCK_SERVICE_H_

#include <cstddef>
#include <list>
#include <memory>
#include <mutex>
#include <string>

#include "absl/status/statusor.h"
#include "server/engine/unit_fetch.h"
#include "server/store/study_store.h"
#include "voxcast/v1/block.grpc.pb.h"

namespace voxcast {

class Authorizer;

struct BlockServiceOptions {
  size_t open_files = 16;               // entries of the open-file cache
  size_t message_bytes = size_t{1} << 20;  // unit bytes per streamed Units message
};

class BlockServiceImpl final : public v1::BlockService::Service {
 public:
  // `store` and `auth` (may be null: no access control) must outlive the service. Every
  // method needs a reader token covering the study (server/service/auth.h).
  explicit BlockServiceImpl(StudyStore& store, BlockServiceOptions options = {}, const Authorizer* auth = nullptr);
  ~BlockServiceImpl() override;

  grpc::Status GetLayout(grpc::ServerContext* context, const v1::GetLayoutRequest* request,
                         v1::Layout* response) override;
  grpc::Status GetCodebooks(grpc::ServerContext* context, const v1::GetBricksRequest* request,
                            v1::Units* response) override;
  grpc::Status GetBricks(grpc::ServerContext* context, const v1::GetBricksRequest* request,
                         grpc::ServerWriter<v1::Units>* writer) override;


 private:
  absl::Status DoGetBricks(grpc::ServerContext* context, const v1::GetBricksRequest* request,
                           grpc::ServerWriter<v1::Units>* writer);

  BlockServiceOptions options_;
  const Authorizer* auth_;
  UnitFetch fetch_;
};

}  // namespace voxcast

#endif  // VOXCAST_SERVER_SERVICE_BLOCK_SERVICE_H_
