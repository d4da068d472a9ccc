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
#include "voxcast/v1/study.grpc.pb.h"

namespace voxcast {

class Authorizer;
class RpcCall;

// The proto forms of what the store holds (JobService and the other services use them too).
v1::Codec ToProtoCodec(StoredCodec c);
void ToProto(const StoredEncoding& e, v1::Encoding* out);
void ToProto(const StoredStudy& s, v1::StudyInfo* out);
// "uint8", "int16", "uint16", "float32" (StudyInfo.dtype).
const char* ProtoDtype(VoxelType t);

class StudyServiceImpl final : public v1::StudyService::Service {
 public:
  // Limits on one Upload (RESOURCE_EXHAUSTED beyond them) and on one data chunk
  // (INVALID_ARGUMENT). A server taking 4 MiB chunks needs a receive limit above 4 MiB
  // (grpc::ServerBuilder::SetMaxReceiveMessageSize): gRPC's default is exactly 4 MiB.
  static constexpr uint64_t kMaxUploadBytes = uint64_t{4} << 30;
  static constexpr int64_t kMaxUploadFiles = 100000;
  static constexpr size_t kMaxChunkBytes = size_t{4} << 20;

  // `store` and `auth` (may be null: no access control) must outlive the service.
  explicit StudyServiceImpl(StudyStore& store, const Authorizer* auth = nullptr);

  // PACS hosts Ingest may connect to: "HOST" or "HOST:PORT", HOST a glob (fnmatch, case
  // blind). Empty (the default): ingest from a PACS is refused, so a client cannot make the
  // server connect to hosts of its choosing. Set before the server starts.
  void set_pacs_allowlist(std::vector<std::string> allow) { pacs_allow_ = std::move(allow); }

  // Directories Ingest may read server paths from (serve --ingest-root), canonical
  // (CanonicalRoot). Empty (the default): an Ingest naming a path is refused, so a client
  // cannot make the server read its own files. Paths are resolved (symlinks, "..") and must
  // stay inside a root; a path outside gets the same "not allowed" whether or not it exists.
  // Detached data files named by headers obey the same roots; an upload's must be plain names
  // of files in the same upload. Set before the server starts.
  void set_ingest_roots(std::vector<std::string> roots) { ingest_roots_ = std::move(roots); }
  // The largest decoded study an ingest may allocate (serve --max-study-bytes); a header
  // declaring more is refused before anything is allocated. 0: the readers' own 2^40.
  void set_max_study_bytes(uint64_t bytes) { max_study_bytes_ = bytes; }
  uint64_t max_study_bytes() const { return max_study_bytes_; }
  // Studies loaded at once (path, upload and PACS ingests together); later ones wait for a
  // slot until their deadline. Each load may hold up to max_study_bytes, so this times that
  // bounds the memory ingest takes. Set before the server starts.
  void set_max_concurrent_loads(int n) { load_slots_ = std::max(1, n); }

  // Access (server/service/auth.h): Ingest and Upload need a writer token for every study
  // (glob `*`); ListStudies lists only the studies the token covers; GetStudy needs a reader
  // and DeleteStudy a writer token covering the study.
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
  grpc::Status DoIngest(grpc::ServerContext* context, const v1::IngestRequest* request, v1::StudyInfo* response,
                        const AddOptions& owner);
  grpc::Status DoUpload(grpc::ServerContext* context, grpc::ServerReader<v1::UploadChunk>* reader,
                        v1::StudyInfo* response, const AddOptions& owner);
  // The caller's ownership and quota (tokens file), for what it creates.
  static AddOptions OwnerOf(const RpcCall& call);
  // RESOURCE_EXHAUSTED when `owner` has no room left for another study.
  absl::Status CheckRoom(const AddOptions& owner) const;

  // Loads `what` with `load` once a load slot is free (waiting while the call lives).
  absl::StatusOr<Study> LoadInSlot(grpc::ServerContext* context, const std::function<absl::StatusOr<Study>()>& load);
  ReadPolicy Policy(std::vector<std::string> roots, bool plain_data_file_names) const;

  StudyStore& store_;
  const Authorizer* auth_;
  std::vector<std::string> pacs_allow_;
  std::vector<std::string> ingest_roots_;
  uint64_t max_study_bytes_ = 0;
  int load_slots_ = 2;
  std::mutex load_mu_;
  std::condition_variable load_cv_;
  int loads_running_ = 0;
};

}  // namespace voxcast

#endif  // VOXCAST_SERVER_SERVICE_STUDY_SERVICE_H_
