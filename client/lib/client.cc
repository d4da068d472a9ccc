#include "client/lib/client.h"

#include "absl/strings/str_cat.h"

namespace voxcast {

absl::Status FromGrpc(const grpc::Status& s) {
  if (s.ok()) return absl::OkStatus();
  return absl::Status(static_cast<absl::StatusCode>(s.error_code()), s.error_message());
}

VoxcastClient::VoxcastClient(const std::string& address) {
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(256 << 20);
  channel_ = grpc::CreateCustomChannel(address, grpc::InsecureChannelCredentials(), args);
  info_ = v1::ServerInfoService::NewStub(channel_);
}

absl::StatusOr<v1::ServerInfo> VoxcastClient::GetServerInfo(std::chrono::milliseconds deadline) {
  grpc::ClientContext ctx;
  ctx.set_deadline(std::chrono::system_clock::now() + deadline);
  v1::GetServerInfoRequest req;
  v1::ServerInfo resp;
  absl::Status s = FromGrpc(info_->GetServerInfo(&ctx, req, &resp));
  if (!s.ok()) return absl::Status(s.code(), absl::StrCat("server-info: ", s.message()));
  return resp;
}

}  // namespace voxcast
