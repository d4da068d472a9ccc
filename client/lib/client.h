// Client library for a voxcast server: one channel, typed calls to every service, deadlines
// on every call, absl::Status errors whose messages say which call failed. Local decoding
// of fetched units is in fetch.h.
#ifndef VOXCAST_CLIENT_LIB_CLIENT_H_
#define VOXCAST_CLIENT_LIB_CLIENT_H_

#include <chrono>
#include <functional>
#include <map>
#include <memory>
#include <string>
#include <vector>

#include <grpcpp/grpcpp.h>

#include "absl/status/statusor.h"
#include "voxcast/v1/block.grpc.pb.h"
#include "voxcast/v1/job.grpc.pb.h"
#include "voxcast/v1/render.grpc.pb.h"
#include "voxcast/v1/server.grpc.pb.h"
#include "voxcast/v1/study.grpc.pb.h"

namespace voxcast {

// gRPC status -> absl::Status, the one place the two meet on the client side.
absl::Status FromGrpc(const grpc::Status& s);

// Frames and brick streams exceed gRPC's 4 MB default; one message may hold up to this.
inline constexpr int kMaxMessageBytes = 256 << 20;

// How to reach a server that takes TLS and tokens (docs/service.md, "Security").
struct ClientOptions {
  // PEM file of the CA certificates to trust for the server's TLS certificate; "" talks
  // plaintext.
  std::string tls_ca_pem_path;
  // Bearer token sent with every call (metadata `authorization: Bearer TOKEN`); "" none.
  std::string token;
};

// The token to use: `flag` (--token) when given, else $VOXCAST_TOKEN (which keeps it out of
// process listings), else "".
std::string TokenFromFlagOrEnvironment(const std::string& flag);

class VoxcastClient {
 public:
  using Deadline = std::chrono::milliseconds;
  // Plaintext, no token.
  explicit VoxcastClient(const std::string& address);
  // With TLS when `options.tls_ca_pem_path` is set, and the token on every call. A CA file
  // that cannot be read makes status() and every call return the error.
  VoxcastClient(const std::string& address, const ClientOptions& options);

  // OK, or why the channel could not be set up (an unreadable CA file).
  const absl::Status& status() const { return setup_; }
  // Adds what every call carries (the token) to `ctx`: for calls made on the stubs below
  // directly (render sessions, FetchFrame's `prepare`).
  void PrepareContext(grpc::ClientContext& ctx) const;

  std::shared_ptr<grpc::Channel> channel() const { return channel_; }
  v1::BlockService::Stub& blocks() { return *blocks_; }
  v1::RenderService::Stub& renderer() { return *render_; }

  absl::StatusOr<v1::ServerInfo> GetServerInfo(Deadline deadline = std::chrono::seconds(5));
  // grpc.health.v1.Health/Check for the whole server: true when it answers SERVING.
  absl::StatusOr<bool> Serving(Deadline deadline = std::chrono::seconds(5));

  absl::StatusOr<std::vector<v1::StudyInfo>> ListStudies(Deadline deadline = std::chrono::seconds(30));
  // Every study `filter` matches (its filter fields; the pages are this call's), page after page.
  absl::StatusOr<std::vector<v1::StudyInfo>> ListStudies(v1::ListStudiesRequest filter,
                                                         Deadline deadline = std::chrono::seconds(30));
  absl::StatusOr<v1::StudyInfo> GetStudy(const std::string& study_id, Deadline deadline = std::chrono::seconds(30));
  // With its thumbnail (StudyInfo.thumbnail_png): a study stored before thumbnails were made
  // at ingest may need its original loaded on the server, hence the longer deadline.
  absl::StatusOr<v1::StudyInfo> GetStudyWithThumbnail(const std::string& study_id,
                                                      Deadline deadline = std::chrono::minutes(2));
  absl::Status DeleteStudy(const std::string& study_id, Deadline deadline = std::chrono::seconds(60));
  // Asks the server to load `server_path` (on the server's file system).
  absl::StatusOr<v1::StudyInfo> Ingest(const std::string& server_path, const std::string& series_uid = "",
                                       Deadline deadline = std::chrono::minutes(10));
  // Asks the server to retrieve `study_uid` from a PACS and store it: `pacs_url` is a
  // DICOMweb base URL (http://host:8042/dicom-web) or dicom://AET@host:port (C-GET).
  // `series_uid` picks the series of a study that holds several.
  absl::StatusOr<v1::StudyInfo> IngestFromPacs(const std::string& pacs_url, const std::string& study_uid,
                                               const std::string& series_uid = "",
                                               Deadline deadline = std::chrono::minutes(30));
  // Streams local files (a file, or every regular file under a folder) to the server.
  absl::StatusOr<v1::StudyInfo> Upload(const std::string& local_path, const std::string& series_uid = "",
                                       Deadline deadline = std::chrono::minutes(10));

  absl::StatusOr<v1::Job> SubmitEncode(const std::string& study_id, v1::Codec codec,
                                       const std::map<std::string, std::string>& params,
                                       Deadline deadline = std::chrono::seconds(30));
  // Follows a job until it ends, calling `on_update` for every state the server sends;
  // returns the last one.
  absl::StatusOr<v1::Job> WatchJob(const std::string& job_id, const std::function<void(const v1::Job&)>& on_update,
                                   Deadline deadline = std::chrono::hours(2));
  absl::StatusOr<v1::Job> CancelJob(const std::string& job_id, Deadline deadline = std::chrono::seconds(30));

  absl::StatusOr<v1::RenderedFrame> Render(const v1::RenderParams& params, Deadline deadline = std::chrono::minutes(2));

 private:
  // The deadline and PrepareContext; the setup error, if any.
  absl::Status Prepare(grpc::ClientContext& ctx, Deadline deadline) const;

  absl::Status setup_;
  std::string token_;
  std::shared_ptr<grpc::Channel> channel_;
  std::unique_ptr<v1::ServerInfoService::Stub> info_;
  std::unique_ptr<v1::StudyService::Stub> studies_;
  std::unique_ptr<v1::JobService::Stub> jobs_;
  std::unique_ptr<v1::BlockService::Stub> blocks_;
  std::unique_ptr<v1::RenderService::Stub> render_;
};

}  // namespace voxcast

#endif  // VOXCAST_CLIENT_LIB_CLIENT_H_
