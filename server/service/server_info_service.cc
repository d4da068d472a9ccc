#include "server/service/server_info_service.h"

#include "common/base/version.h"

namespace voxcast {

ServerInfoServiceImpl::ServerInfoServiceImpl() : started_(std::chrono::steady_clock::now()) {}

grpc::Status ServerInfoServiceImpl::GetServerInfo(grpc::ServerContext*, const v1::GetServerInfoRequest*,
                                                  v1::ServerInfo* response) {
  response->set_version(kVoxcastVersion);
  for (const char* f : {"dicom", "nifti", "nrrd", "metaimage", "numpy", "esw"}) response->add_input_formats(f);
  response->set_uptime_s(std::chrono::duration<double>(std::chrono::steady_clock::now() - started_).count());
  return grpc::Status::OK;
}

}  // namespace voxcast
