#include "server/service/block_service.h"

#include <algorithm>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "server/service/auth.h"
#include "server/service/grpc_status.h"

namespace voxcast {
namespace {

absl::Status WithStudy(const std::string& id, const absl::Status& s) {
  if (s.ok()) return s;
  return absl::Status(s.code(), absl::StrCat("study ", id, ": ", s.message()));
}

void FillUnit(const container::PlannedUnit& p, std::string data, v1::Unit* u) {
  u->set_offset(p.offset);
  u->set_data(std::move(data));
  u->set_crc32c(p.crc32c);
  u->set_what(p.what);
}

absl::Status AddUnits(const OpenEncoding& e, const std::vector<container::PlannedUnit>& plan,
                      google::protobuf::RepeatedPtrField<v1::Unit>* out) {
  for (const container::PlannedUnit& p : plan) {
    VOXCAST_ASSIGN_OR_RETURN(std::string b, UnitFetch::ReadBytes(e, p.offset, p.bytes));
    FillUnit(p, std::move(b), out->Add());
  }
  return absl::OkStatus();
}

}  // namespace

BlockServiceImpl::BlockServiceImpl(StudyStore& store, BlockServiceOptions options, const Authorizer* auth)
    : options_(options), auth_(auth), fetch_(store, options.open_files) {
  options_.message_bytes = std::max<size_t>(options_.message_bytes, 1024);
}

BlockServiceImpl::~BlockServiceImpl() = default;

grpc::Status BlockServiceImpl::GetLayout(grpc::ServerContext* context, const v1::GetLayoutRequest* request,
                                         v1::Layout* response) {
  const std::string& id = request->study_id();
  auto run = [&]() -> absl::Status {
    VOXCAST_ASSIGN_OR_RETURN(const EncodingChoice codec, EncodingChoiceFromProto(request->codec()));
    VOXCAST_ASSIGN_OR_RETURN(auto f, fetch_.Open(id, codec));
    if (context->IsCancelled()) return absl::CancelledError("cancelled");
    response->set_codec(ToProto(f->codec));
    response->set_file_bytes(f->source->size());
    ToProto(f->source_facts, *response->mutable_source());
    return AddUnits(*f, f->layout, response->mutable_units());
  };
  return Guarded(auth_, context, "voxcast.v1.BlockService/GetLayout", Action::kReadStudy, id,
                 [&](RpcCall&) { return ToGrpc(WithStudy(id, run())); });
}

grpc::Status BlockServiceImpl::GetCodebooks(grpc::ServerContext* context, const v1::GetBricksRequest* request,
                                            v1::Units* response) {
  const std::string& id = request->study_id();
  auto run = [&]() -> absl::Status {
    VOXCAST_ASSIGN_OR_RETURN(const FetchCall call, FetchCallFromProto(*request));
    VOXCAST_ASSIGN_OR_RETURN(auto f, fetch_.Open(id, call.codec));
    VOXCAST_ASSIGN_OR_RETURN(const std::vector<container::PlannedUnit> plan, UnitFetch::CodebookPlan(*f, call));
    if (context->IsCancelled()) return absl::CancelledError("cancelled");
    ToProto(f->source_facts, *response->mutable_source());
    return AddUnits(*f, plan, response->mutable_units());
  };
  return Guarded(auth_, context, "voxcast.v1.BlockService/GetCodebooks", Action::kReadStudy, id,
                 [&](RpcCall&) { return ToGrpc(WithStudy(id, run())); });
}

grpc::Status BlockServiceImpl::GetBricks(grpc::ServerContext* context, const v1::GetBricksRequest* request,
                                         grpc::ServerWriter<v1::Units>* writer) {
  const std::string& id = request->study_id();
  return Guarded(auth_, context, "voxcast.v1.BlockService/GetBricks", Action::kReadStudy, id,
                 [&](RpcCall&) { return ToGrpc(WithStudy(id, DoGetBricks(context, request, writer))); });
}

absl::Status BlockServiceImpl::DoGetBricks(grpc::ServerContext* context, const v1::GetBricksRequest* request,
                                           grpc::ServerWriter<v1::Units>* writer) {
  VOXCAST_ASSIGN_OR_RETURN(const FetchCall call, FetchCallFromProto(*request));
  VOXCAST_ASSIGN_OR_RETURN(auto f, fetch_.Open(call.study_id, call.codec));
  VOXCAST_ASSIGN_OR_RETURN(const std::vector<container::PlannedUnit> plan, UnitFetch::BrickPlan(*f, call));
  const size_t budget = options_.message_bytes;
  v1::Units message;
  size_t message_bytes = 0;
  auto flush = [&]() -> absl::Status {
    if (message.units_size() == 0) return absl::OkStatus();
    if (context->IsCancelled()) return absl::CancelledError("cancelled");
    ToProto(f->source_facts, *message.mutable_source());
    if (!writer->Write(message)) return absl::CancelledError("the client went away");
    message.Clear();
    message_bytes = 0;
    return absl::OkStatus();
  };
  for (const container::PlannedUnit& p : plan) {
    if (context->IsCancelled()) return absl::CancelledError("cancelled");
    if (p.bytes <= budget) {
      if (message_bytes + p.bytes > budget) VOXCAST_RETURN_IF_ERROR(flush());
      VOXCAST_ASSIGN_OR_RETURN(std::string b, UnitFetch::ReadBytes(*f, p.offset, p.bytes));
      FillUnit(p, std::move(b), message.add_units());
      message_bytes += p.bytes;
      continue;
    }
    // A unit larger than a message: pieces, one per message, nothing between them.
    VOXCAST_RETURN_IF_ERROR(flush());
    for (uint64_t done = 0; done < p.bytes;) {
      const size_t n = static_cast<size_t>(std::min<uint64_t>(budget, p.bytes - done));
      VOXCAST_ASSIGN_OR_RETURN(std::string b, UnitFetch::ReadBytes(*f, p.offset + done, n));
      v1::Unit* u = message.add_units();
      FillUnit(p, std::move(b), u);
      u->set_offset(p.offset + done);
      u->set_unit_bytes(p.bytes);
      done += n;
      message_bytes = n;
      VOXCAST_RETURN_IF_ERROR(flush());
    }
  }
  return flush();
}

}  // namespace voxcast
