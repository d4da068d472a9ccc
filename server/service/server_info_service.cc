#include "server/service/server_info_service.h"

#include <algorithm>
#include <chrono>
#include <fstream>
#include <sstream>
#include <thread>

#include <string>
#include <vector>

#include <google/protobuf/io/coded_stream.h>
#include <google/protobuf/wire_format_lite.h>
#include <grpcpp/impl/rpc_service_method.h>
#include <grpcpp/support/method_handler.h>

#include "common/base/proc_status.h"
#include "common/base/version.h"
#include "server/service/auth.h"

namespace voxcast {

ServerInfoServiceImpl::ServerInfoServiceImpl(const Authorizer* auth)
    : auth_(auth), started_(std::chrono::steady_clock::now()) {}

grpc::Status ServerInfoServiceImpl::GetServerInfo(grpc::ServerContext* context, const v1::GetServerInfoRequest*,
                                                  v1::ServerInfo* response) {
  return Guarded(auth_, context, "voxcast.v1.ServerInfoService/GetServerInfo", Action::kServerInfo, std::nullopt,
                 [&](RpcCall&) -> grpc::Status {
                   response->set_version(kVoxcastVersion);
                   for (const char* f : {"dicom", "nifti", "nrrd", "metaimage", "numpy", "esw"}) {
                     response->add_input_formats(f);
                   }
                   response->set_uptime_s(
                       std::chrono::duration<double>(std::chrono::steady_clock::now() - started_).count());
                   if (details_) details_(*response);
                   response->set_resident_bytes(static_cast<uint64_t>(std::max<int64_t>(0, ProcStatusKb(0, "VmRSS"))) << 10);
                   response->set_peak_resident_bytes(static_cast<uint64_t>(std::max<int64_t>(0, ProcStatusKb(0, "VmHWM"))) << 10);
                   return grpc::Status::OK;
                 });
}

namespace {

// HealthCheckRequest.service (field 1), or an error for bytes that are not the message.
bool ParseHealthRequest(const grpc::ByteBuffer& b, std::string* service) {
  std::vector<grpc::Slice> slices;
  if (!b.Dump(&slices).ok()) return false;
  std::string bytes;
  for (const grpc::Slice& s : slices) bytes.append(reinterpret_cast<const char*>(s.begin()), s.size());
  google::protobuf::io::CodedInputStream in(reinterpret_cast<const uint8_t*>(bytes.data()),
                                            static_cast<int>(bytes.size()));
  using google::protobuf::internal::WireFormatLite;
  for (uint32_t tag; (tag = in.ReadTag()) != 0;) {
    if (WireFormatLite::GetTagFieldNumber(tag) == 1 &&
        WireFormatLite::GetTagWireType(tag) == WireFormatLite::WIRETYPE_LENGTH_DELIMITED) {
      if (!WireFormatLite::ReadString(&in, service)) return false;
    } else if (!WireFormatLite::SkipField(&in, tag)) {
      return false;
    }
  }
  return in.ConsumedEntireMessage();
}

}  // namespace

namespace {
bool KnownService(const std::string& service) {
  static const char* const kServices[] = {"",
                                          "voxcast.v1.ServerInfoService",
                                          "voxcast.v1.StudyService",
                                          "voxcast.v1.JobService",
                                          "voxcast.v1.BlockService",
                                          "voxcast.v1.RenderService"};
  for (const char* s : kServices)
    if (service == s) return true;
  return false;
}
}  // namespace

HealthServiceImpl::HealthServiceImpl(const Authorizer* auth) : auth_(auth) {
  AddMethod(new grpc::internal::RpcServiceMethod(
      "/grpc.health.v1.Health/Check", grpc::internal::RpcMethod::NORMAL_RPC,
      new grpc::internal::RpcMethodHandler<HealthServiceImpl, grpc::ByteBuffer, grpc::ByteBuffer>(
          [](HealthServiceImpl* s, grpc::ServerContext* ctx, const grpc::ByteBuffer* req, grpc::ByteBuffer* resp) {
            return s->Check(ctx, req, resp);
          },
          this)));
  AddMethod(new grpc::internal::RpcServiceMethod(
      "/grpc.health.v1.Health/Watch", grpc::internal::RpcMethod::SERVER_STREAMING,
      new grpc::internal::ServerStreamingHandler<HealthServiceImpl, grpc::ByteBuffer, grpc::ByteBuffer>(
          [](HealthServiceImpl* s, grpc::ServerContext* ctx, const grpc::ByteBuffer* req,
             grpc::ServerWriter<grpc::ByteBuffer>* writer) { return s->Watch(ctx, req, writer); },
          this)));
}

grpc::Status HealthServiceImpl::Watch(grpc::ServerContext* context, const grpc::ByteBuffer* request,
                                      grpc::ServerWriter<grpc::ByteBuffer>* writer) {
  return Guarded(auth_, context, "grpc.health.v1.Health/Watch", Action::kServerInfo, std::nullopt,
                 [&](RpcCall&) -> grpc::Status {
                   std::string service;
                   if (!ParseHealthRequest(*request, &service)) {
                     return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT, "not a HealthCheckRequest");
                   }
                   // The status now (SERVING = 1, or SERVICE_UNKNOWN = 3 for a service this
                   // server does not have, as the protocol says Watch must answer), then
                   // nothing until the watcher leaves or the server stops: a serving
                   // server's status does not change.
                   const char status = KnownService(service) ? 0x01 : 0x03;
                   const char bytes[] = {0x08, status};
                   grpc::Slice slice(bytes, sizeof bytes);
                   if (!writer->Write(grpc::ByteBuffer(&slice, 1))) return grpc::Status::OK;
                   while (!context->IsCancelled()) std::this_thread::sleep_for(std::chrono::milliseconds(100));
                   return grpc::Status::OK;
                 });
}

grpc::Status HealthServiceImpl::Check(grpc::ServerContext* context, const grpc::ByteBuffer* request,
                                      grpc::ByteBuffer* response) {
  return Guarded(auth_, context, "grpc.health.v1.Health/Check", Action::kServerInfo, std::nullopt,
                 [&](RpcCall&) -> grpc::Status {
                   std::string service;
                   if (!ParseHealthRequest(*request, &service)) {
                     return grpc::Status(grpc::StatusCode::INVALID_ARGUMENT, "not a HealthCheckRequest");
                   }
                   if (!KnownService(service)) return grpc::Status(grpc::StatusCode::NOT_FOUND, "unknown service");
                   // HealthCheckResponse{status: SERVING}: field 1, varint 1.
                   static const char kServing[] = {0x08, 0x01};
                   grpc::Slice slice(kServing, sizeof kServing);
                   *response = grpc::ByteBuffer(&slice, 1);
                   return grpc::Status::OK;
                 });
}

}  // namespace voxcast
