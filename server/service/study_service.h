// voxcast.v1.StudyService (proto/voxcast/v1/study.proto) over a StudyStore: ingest from a
// server path or from uploaded files, list, get, delete.
#ifndef VOXCAST_SERVER_SERVICE_STUDY_SERVICE_H_
#define VOXCAST_SERVER_SERVICE_STUDY_SERVICE_H_

#include <algorithm>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <mutex>
#include <string>
#include <vector>

#include <grpcpp/grpcpp.h>

#include "common/volume/read_policy.h"
#include "common/volume/study.h"

#include "server/store/study_store.h"
#include "server/api/results.h"
#include "server/engine/ingest.h"
#include "voxcast/v1/study.grpc.pb.h"

namespace voxcast {

class Authorizer;
class RpcCall;

// The proto forms of what the store holds are in server/api/results.h.

class StudyServiceImpl final : public v1::StudyService::Service {
 public:
  // Limits on one Upload (RESOURCE_EXHAUSTED beyond them) and on one data chunk
  // (INVALID_ARGUMENT). A server taking 4 MiB chunks needs a receive limit above 4 MiB
  // (grpc::ServerBuilder::SetMaxReceiveMessageSize): gRPC's default is exactly 4 MiB.
  static constexpr uint64_t kMaxUploadBytes = StudyIngest::kMaxUploadBytes;
  static constexpr int64_t kMaxUploadFiles = StudyIngest::kMaxUploadFiles;
  static constexpr size_t kMaxChunkBytes = StudyIngest::kMaxChunkBytes;

  // `store` and `auth` (may be null: no access control) must outlive the service.
  explicit StudyServiceImpl(StudyStore& store, const Authorizer* auth = nullptr);

  // The engine's ingest settings (server/engine/ingest.h), set before the server starts:
  // the PACS hosts ingest may reach (none by default), the directories a path may be read
  // from (none by default: clients upload), the largest decoded study, and the loads at once.
  void set_pacs_allowlist(std::vector<std::string> allow) { ingest_.set_pacs_allowlist(std::move(allow)); }
  void set_ingest_roots(std::vector<std::string> roots) { ingest_.set_ingest_roots(std::move(roots)); }
  void set_max_study_bytes(uint64_t bytes) { ingest_.set_max_study_bytes(bytes); }
  uint64_t max_study_bytes() const { return ingest_.max_study_bytes(); }
  void set_max_concurrent_loads(int n) { ingest_.set_max_concurrent_loads(n); }

  // Access (server/service/auth.h): Ingest and Upload need a writer token for every study
  // (glob `*`); ListStudies lists only the studies the token covers (after its filters);
  // GetStudy needs a reader (also when it makes a missing thumbnail, which is kept as a
  // derived artefact) and DeleteStudy a writer token covering the study. A re-ingest is
  // answered with a study of the caller's own (its owner), never another token's.
  grpc::Status Ingest(grpc::ServerContext* context, const v1::IngestRequest* request,
                      v1::StudyInfo* response) override;
  grpc::Status Upload(grpc::ServerContext* context, grpc::ServerReader<v1::UploadChunk>* reader,
                      v1::StudyInfo* response) override;
  grpc::Status ListStudies(grpc::ServerContext* context, const v1::ListStudiesRequest* request,
                           v1::ListStudiesResponse* response) override;
  grpc::Status GetStudy(grpc::ServerContext* context, const v1::GetStudyRequest* request,
                        v1::StudyInfo* response) override;
  grpc::Status DeleteStudy(grpc::ServerContext* context, const v1::DeleteStudyRequest* request,
                           v1::DeleteStudyResponse* response) override;

 private:
  absl::StatusOr<StoredStudy> DoUpload(grpc::ServerContext* context, grpc::ServerReader<v1::UploadChunk>* reader,
                                       const AddOptions& owner);

  StudyStore& store_;
  const Authorizer* auth_;
  StudyIngest ingest_;
};

}  // namespace voxcast

#endif  // VOXCAST_SERVER_SERVICE_STUDY_SERVICE_H_
