#include "server/service/study_service.h"

#include <algorithm>
#include <string>
#include <vector>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "common/base/heap.h"
#include "common/base/status_macros.h"
#include "server/api/requests.h"
#include "server/service/auth.h"
#include "server/service/grpc_status.h"

namespace voxcast {
namespace {

// The caller's ownership and quota (tokens file), for what it creates.
AddOptions OwnerOf(const RpcCall& call) {
  AddOptions o;
  if (const std::optional<Principal>& p = call.principal()) {
    o.owner = p->owner;
    o.quota.max_studies = p->max_studies;
    o.quota.max_bytes = p->max_bytes;
  }
  return o;
}

CallLife LifeOf(grpc::ServerContext* context) {
  return CallLife{[context] { return context->IsCancelled(); }, context->deadline()};
}

// The stored study as the reply, or the error.
grpc::Status Reply(const absl::StatusOr<StoredStudy>& stored, RpcCall& call, v1::StudyInfo* response) {
  ReturnFreedMemory();  // the loaded study is gone; its pages go back
  if (!stored.ok()) return ToGrpc(stored.status());
  ToProto(*stored, response);
  call.set_study(response->study_id());
  return grpc::Status::OK;
}

}  // namespace

StudyServiceImpl::StudyServiceImpl(StudyStore& store, const Authorizer* auth)
    : store_(store), auth_(auth), ingest_(store) {}

grpc::Status StudyServiceImpl::Ingest(grpc::ServerContext* context, const v1::IngestRequest* request,
                                      v1::StudyInfo* response) {
  return Guarded(auth_, context, "voxcast.v1.StudyService/Ingest", Action::kCreateStudy, std::nullopt,
                 [&](RpcCall& call) {
    const IngestCall c{request->path(), request->pacs_url(), request->study_uid(), request->series_uid(),
                       request->name()};
    return Reply(ingest_.Ingest(c, OwnerOf(call), LifeOf(context)), call, response);
  });
}

grpc::Status StudyServiceImpl::Upload(grpc::ServerContext* context, grpc::ServerReader<v1::UploadChunk>* reader,
                                      v1::StudyInfo* response) {
  // Checked before a byte of the upload is read.
  return Guarded(auth_, context, "voxcast.v1.StudyService/Upload", Action::kCreateStudy, std::nullopt,
                 [&](RpcCall& call) { return Reply(DoUpload(context, reader, OwnerOf(call)), call, response); });
}

absl::StatusOr<StoredStudy> StudyServiceImpl::DoUpload(grpc::ServerContext* context,
                                                       grpc::ServerReader<v1::UploadChunk>* reader,
                                                       const AddOptions& owner) {
  VOXCAST_ASSIGN_OR_RETURN(std::unique_ptr<StudyIngest::Upload> upload, ingest_.BeginUpload(owner));
  std::string name, series_uid;
  v1::UploadChunk chunk;
  for (bool first = true; reader->Read(&chunk); first = false) {
    if (context->IsCancelled()) return absl::CancelledError("Upload cancelled by the client");
    if (first) {
      name = chunk.name();
      series_uid = chunk.series_uid();
    }
    switch (chunk.kind_case()) {
      case v1::UploadChunk::kFile:
        VOXCAST_RETURN_IF_ERROR(upload->File(chunk.file().relative_path(), chunk.file().size()));
        break;
      case v1::UploadChunk::kData:
        VOXCAST_RETURN_IF_ERROR(upload->Data(chunk.data()));
        break;
      case v1::UploadChunk::KIND_NOT_SET:
        if (!first) return absl::InvalidArgumentError("upload: a chunk after the first holds neither file nor data");
        break;
    }
  }
  if (context->IsCancelled()) return absl::CancelledError("Upload cancelled by the client");
  return upload->Finish(std::move(name), series_uid, owner, LifeOf(context));
}

// A page token is the created_unix_ms of the last study returned; the store makes those
// strictly increasing, so the next page starts at the first study created after it, whether
// or not that study still exists. The filters narrow the catalog's query, the page token
// included, so pages of a filtered list are as consistent as those of the whole.
grpc::Status StudyServiceImpl::ListStudies(grpc::ServerContext* context, const v1::ListStudiesRequest* request,
                                           v1::ListStudiesResponse* response) {
  return Guarded(auth_, context, "voxcast.v1.StudyService/ListStudies", Action::kListStudies, std::nullopt,
                 [&](RpcCall& call) -> grpc::Status {
    if (request->page_size() < 0) {
      return ToGrpc(absl::InvalidArgumentError(absl::StrCat("ListStudies: page_size ", request->page_size(), " < 0")));
    }
    absl::StatusOr<StudyFilter> filter = StudyFilterFromProto(*request);
    if (!filter.ok()) return ToGrpc(filter.status());
    if (!request->page_token().empty() &&
        (!absl::SimpleAtoi(request->page_token(), &filter->created_after_unix_ms) || filter->created_after_unix_ms < 0)) {
      return ToGrpc(absl::InvalidArgumentError(
          absl::StrCat("ListStudies: page_token '", request->page_token(), "' is not one this server gave")));
    }
    absl::StatusOr<std::vector<StoredStudy>> listed = store_.List(*filter);
    if (!listed.ok()) return ToGrpc(listed.status());
    // Only the studies the caller may see, before paging (a page token is a creation time,
    // so pages of the filtered list stay consistent).
    std::vector<StoredStudy> all;
    for (StoredStudy& s : *listed) {
      if (call.CanSee(s.id)) all.push_back(std::move(s));
    }
    const size_t n = all.size();
    const size_t end = request->page_size() == 0 ? n : std::min(n, static_cast<size_t>(request->page_size()));
    for (size_t i = 0; i < end; ++i) ToProto(all[i], response->add_studies());
    if (end < n && end > 0) {
      response->set_next_page_token(absl::StrCat(all[end - 1].created_unix_ms));
    }
    return grpc::Status::OK;
  });
}

grpc::Status StudyServiceImpl::GetStudy(grpc::ServerContext* context, const v1::GetStudyRequest* request,
                                        v1::StudyInfo* response) {
  return Guarded(auth_, context, "voxcast.v1.StudyService/GetStudy", Action::kReadStudy, request->study_id(),
                 [&](RpcCall&) -> grpc::Status {
    if (request->study_id().empty()) return ToGrpc(absl::InvalidArgumentError("GetStudy: study_id is empty"));
    absl::StatusOr<StoredStudy> s = store_.Get(request->study_id());
    if (!s.ok()) return ToGrpc(s.status());
    ToProto(*s, response);
    if (request->want_thumbnail()) {
      absl::StatusOr<std::string> png = ingest_.Thumbnail(*s, LifeOf(context));
      ReturnFreedMemory();  // an original loaded to make the thumbnail is gone
      if (!png.ok()) return ToGrpc(png.status());
      response->set_thumbnail_png(*std::move(png));
    }
    return grpc::Status::OK;
  });
}

grpc::Status StudyServiceImpl::DeleteStudy(grpc::ServerContext* context, const v1::DeleteStudyRequest* request,
                                           v1::DeleteStudyResponse*) {
  return Guarded(auth_, context, "voxcast.v1.StudyService/DeleteStudy", Action::kWriteStudy, request->study_id(),
                 [&](RpcCall&) -> grpc::Status {
    if (request->study_id().empty()) return ToGrpc(absl::InvalidArgumentError("DeleteStudy: study_id is empty"));
    return ToGrpc(store_.Delete(request->study_id()));
  });
}

}  // namespace voxcast
