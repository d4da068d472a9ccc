#include "client/lib/client.h"

#include <algorithm>
#include <filesystem>
#include <cstdlib>
#include <fstream>
#include <sstream>

#include <future>

#include <grpcpp/generic/generic_stub.h>

#include "absl/strings/str_cat.h"

namespace voxcast {
namespace {

absl::Status Named(const grpc::Status& s, const char* call) {
  absl::Status a = FromGrpc(s);
  if (a.ok()) return a;
  return absl::Status(a.code(), absl::StrCat(call, ": ", a.message()));
}

}  // namespace

absl::Status FromGrpc(const grpc::Status& s) {
  if (s.ok()) return absl::OkStatus();
  return absl::Status(static_cast<absl::StatusCode>(s.error_code()), s.error_message());
}

std::string TokenFromFlagOrEnvironment(const std::string& flag) {
  if (!flag.empty()) return flag;
  const char* env = std::getenv("VOXCAST_TOKEN");
  return env ? std::string(env) : std::string();
}

VoxcastClient::VoxcastClient(const std::string& address) : VoxcastClient(address, ClientOptions{}) {}

VoxcastClient::VoxcastClient(const std::string& address, const ClientOptions& options) : token_(options.token) {
  grpc::ChannelArguments args;
  args.SetMaxReceiveMessageSize(kMaxMessageBytes);
  args.SetMaxSendMessageSize(kMaxMessageBytes);
  // Several replicas behind one name (a headless Service's DNS records, or
  // "ipv4:HOST:PORT,HOST:PORT"): spread calls over all of them; one that goes away is
  // dropped from the rotation and its calls fail over on retry.
  args.SetLoadBalancingPolicyName("round_robin");
  std::shared_ptr<grpc::ChannelCredentials> credentials = grpc::InsecureChannelCredentials();
  if (!options.tls_ca_pem_path.empty()) {
    std::ifstream in(options.tls_ca_pem_path, std::ios::binary);
    std::stringstream pem;
    if (in) pem << in.rdbuf();
    if (!in || pem.str().find("-----BEGIN CERTIFICATE-----") == std::string::npos) {
      setup_ = absl::InvalidArgumentError(
          absl::StrCat("--tls-ca ", options.tls_ca_pem_path, ": cannot read a PEM certificate from it"));
    } else {
      grpc::SslCredentialsOptions o;
      o.pem_root_certs = pem.str();
      credentials = grpc::SslCredentials(o);
    }
  }
  channel_ = grpc::CreateCustomChannel(address, credentials, args);
  info_ = v1::ServerInfoService::NewStub(channel_);
  studies_ = v1::StudyService::NewStub(channel_);
  jobs_ = v1::JobService::NewStub(channel_);
  blocks_ = v1::BlockService::NewStub(channel_);
  render_ = v1::RenderService::NewStub(channel_);
}

void VoxcastClient::PrepareContext(grpc::ClientContext& ctx) const {
  if (!token_.empty()) ctx.AddMetadata("authorization", absl::StrCat("Bearer ", token_));
}

absl::Status VoxcastClient::Prepare(grpc::ClientContext& ctx, Deadline deadline) const {
  ctx.set_deadline(std::chrono::system_clock::now() + deadline);
  PrepareContext(ctx);
  return setup_;
}

absl::StatusOr<v1::ServerInfo> VoxcastClient::GetServerInfo(Deadline deadline) {
  grpc::ClientContext ctx;
  if (absl::Status p = Prepare(ctx, deadline); !p.ok()) return p;
  v1::ServerInfo resp;
  absl::Status s = Named(info_->GetServerInfo(&ctx, v1::GetServerInfoRequest(), &resp), "server-info");
  if (!s.ok()) return s;
  return resp;
}

absl::StatusOr<bool> VoxcastClient::Serving(Deadline deadline) {
  // grpc.health.v1 messages by hand (the protos are not generated here): the request for the
  // whole server is the empty HealthCheckRequest (zero bytes); the response's field 1
  // (status, varint) is 1 for SERVING.
  grpc::GenericStub stub(channel_);
  grpc::ClientContext ctx;
  if (absl::Status p = Prepare(ctx, deadline); !p.ok()) return p;
  grpc::ByteBuffer request, response;
  grpc::Slice empty("", 0);
  request = grpc::ByteBuffer(&empty, 1);
  std::promise<grpc::Status> done;
  stub.UnaryCall(&ctx, "/grpc.health.v1.Health/Check", grpc::StubOptions(), &request, &response,
                 [&](grpc::Status s) { done.set_value(std::move(s)); });
  absl::Status s = Named(done.get_future().get(), "health");
  if (!s.ok()) return s;
  std::vector<grpc::Slice> slices;
  if (!response.Dump(&slices).ok()) return absl::DataLossError("health: unreadable response");
  std::string bytes;
  for (const auto& sl : slices) bytes.append(reinterpret_cast<const char*>(sl.begin()), sl.size());
  return bytes == std::string("\x08\x01", 2);
}

absl::StatusOr<std::vector<v1::StudyInfo>> VoxcastClient::ListStudies(Deadline deadline) {
  return ListStudies(v1::ListStudiesRequest(), deadline);
}

absl::StatusOr<std::vector<v1::StudyInfo>> VoxcastClient::ListStudies(v1::ListStudiesRequest req, Deadline deadline) {
  std::vector<v1::StudyInfo> out;
  req.set_page_size(100);
  req.clear_page_token();
  for (;;) {
    grpc::ClientContext ctx;
    if (absl::Status p = Prepare(ctx, deadline); !p.ok()) return p;
    v1::ListStudiesResponse resp;
    absl::Status s = Named(studies_->ListStudies(&ctx, req, &resp), "list studies");
    if (!s.ok()) return s;
    for (auto& st : *resp.mutable_studies()) out.push_back(std::move(st));
    if (resp.next_page_token().empty()) break;
    req.set_page_token(resp.next_page_token());
  }
  return out;
}

namespace {
absl::StatusOr<v1::StudyInfo> CallGetStudy(v1::StudyService::Stub& stub, grpc::ClientContext& ctx,
                                           const v1::GetStudyRequest& req) {
  v1::StudyInfo resp;
  absl::Status s = Named(stub.GetStudy(&ctx, req, &resp), "get study");
  if (!s.ok()) return s;
  return resp;
}
}  // namespace

absl::StatusOr<v1::StudyInfo> VoxcastClient::GetStudy(const std::string& study_id, Deadline deadline) {
  grpc::ClientContext ctx;
  if (absl::Status p = Prepare(ctx, deadline); !p.ok()) return p;
  v1::GetStudyRequest req;
  req.set_study_id(study_id);
  return CallGetStudy(*studies_, ctx, req);
}

absl::StatusOr<v1::StudyInfo> VoxcastClient::GetStudyWithThumbnail(const std::string& study_id, Deadline deadline) {
  grpc::ClientContext ctx;
  if (absl::Status p = Prepare(ctx, deadline); !p.ok()) return p;
  v1::GetStudyRequest req;
  req.set_study_id(study_id);
  req.set_want_thumbnail(true);
  return CallGetStudy(*studies_, ctx, req);
}

absl::Status VoxcastClient::DeleteStudy(const std::string& study_id, Deadline deadline) {
  grpc::ClientContext ctx;
  if (absl::Status p = Prepare(ctx, deadline); !p.ok()) return p;
  v1::DeleteStudyRequest req;
  req.set_study_id(study_id);
  v1::DeleteStudyResponse resp;
  return Named(studies_->DeleteStudy(&ctx, req, &resp), "delete study");
}

absl::StatusOr<v1::StudyInfo> VoxcastClient::Ingest(const std::string& server_path, const std::string& series_uid,
                                                    Deadline deadline) {
  grpc::ClientContext ctx;
  if (absl::Status p = Prepare(ctx, deadline); !p.ok()) return p;
  v1::IngestRequest req;
  req.set_path(server_path);
  req.set_series_uid(series_uid);
  v1::StudyInfo resp;
  absl::Status s = Named(studies_->Ingest(&ctx, req, &resp), "ingest");
  if (!s.ok()) return s;
  return resp;
}

absl::StatusOr<v1::StudyInfo> VoxcastClient::IngestFromPacs(const std::string& pacs_url, const std::string& study_uid,
                                                            const std::string& series_uid, Deadline deadline) {
  grpc::ClientContext ctx;
  if (absl::Status p = Prepare(ctx, deadline); !p.ok()) return p;
  v1::IngestRequest req;
  req.set_pacs_url(pacs_url);
  req.set_study_uid(study_uid);
  req.set_series_uid(series_uid);
  v1::StudyInfo resp;
  absl::Status s = Named(studies_->Ingest(&ctx, req, &resp), "ingest from PACS");
  if (!s.ok()) return s;
  return resp;
}

absl::StatusOr<v1::StudyInfo> VoxcastClient::Upload(const std::string& local_path, const std::string& series_uid,
                                                    Deadline deadline) {
  namespace fs = std::filesystem;
  std::error_code ec;
  std::vector<std::pair<fs::path, std::string>> files;  // path, name within the upload
  const fs::path root(local_path);
  if (fs::is_directory(root, ec)) {
    for (auto it = fs::recursive_directory_iterator(root, ec); !ec && it != fs::recursive_directory_iterator();
         it.increment(ec)) {
      if (it->is_regular_file(ec)) files.emplace_back(it->path(), fs::relative(it->path(), root, ec).generic_string());
    }
    std::sort(files.begin(), files.end());
  } else if (fs::is_regular_file(root, ec)) {
    files.emplace_back(root, root.filename().string());
  }
  if (files.empty()) return absl::NotFoundError(absl::StrCat("upload: ", local_path, ": no such file or folder, or empty"));
  grpc::ClientContext ctx;
  if (absl::Status p = Prepare(ctx, deadline); !p.ok()) return p;
  v1::StudyInfo resp;
  auto writer = studies_->Upload(&ctx, &resp);
  std::vector<char> buf(1 << 20);
  bool first = true;
  for (const auto& [path, name] : files) {
    v1::UploadChunk header;
    header.mutable_file()->set_relative_path(name);
    header.mutable_file()->set_size(fs::file_size(path, ec));
    if (first) {
      header.set_name(local_path);
      header.set_series_uid(series_uid);
      first = false;
    }
    if (!writer->Write(header)) break;
    std::ifstream in(path, std::ios::binary);
    if (!in) return absl::PermissionDeniedError(absl::StrCat("upload: cannot read ", path.string()));
    while (in) {
      in.read(buf.data(), static_cast<std::streamsize>(buf.size()));
      const std::streamsize n = in.gcount();
      if (n <= 0) break;
      v1::UploadChunk data;
      data.set_data(buf.data(), static_cast<size_t>(n));
      if (!writer->Write(data)) break;
    }
  }
  writer->WritesDone();
  absl::Status s = Named(writer->Finish(), "upload");
  if (!s.ok()) return s;
  return resp;
}

absl::StatusOr<v1::Job> VoxcastClient::SubmitEncode(const std::string& study_id, v1::Codec codec,
                                                    const std::map<std::string, std::string>& params,
                                                    Deadline deadline) {
  grpc::ClientContext ctx;
  if (absl::Status p = Prepare(ctx, deadline); !p.ok()) return p;
  v1::SubmitEncodeRequest req;
  req.set_study_id(study_id);
  req.set_codec(codec);
  for (const auto& [k, v] : params) (*req.mutable_params())[k] = v;
  v1::Job resp;
  absl::Status s = Named(jobs_->SubmitEncode(&ctx, req, &resp), "submit encode");
  if (!s.ok()) return s;
  return resp;
}

absl::StatusOr<v1::Job> VoxcastClient::WatchJob(const std::string& job_id,
                                                const std::function<void(const v1::Job&)>& on_update, Deadline deadline) {
  grpc::ClientContext ctx;
  if (absl::Status p = Prepare(ctx, deadline); !p.ok()) return p;
  v1::WatchJobRequest req;
  req.set_job_id(job_id);
  auto reader = jobs_->WatchJob(&ctx, req);
  v1::Job job, last;
  bool any = false;
  while (reader->Read(&job)) {
    if (on_update) on_update(job);
    last = job;
    any = true;
  }
  absl::Status s = Named(reader->Finish(), "watch job");
  if (!s.ok()) return s;
  if (!any) return absl::UnavailableError(absl::StrCat("watch job ", job_id, ": the stream ended without a state"));
  return last;
}

absl::StatusOr<v1::Job> VoxcastClient::CancelJob(const std::string& job_id, Deadline deadline) {
  grpc::ClientContext ctx;
  if (absl::Status p = Prepare(ctx, deadline); !p.ok()) return p;
  v1::CancelJobRequest req;
  req.set_job_id(job_id);
  v1::Job resp;
  absl::Status s = Named(jobs_->CancelJob(&ctx, req, &resp), "cancel job");
  if (!s.ok()) return s;
  return resp;
}

absl::StatusOr<v1::RenderedFrame> VoxcastClient::Render(const v1::RenderParams& params, Deadline deadline) {
  grpc::ClientContext ctx;
  if (absl::Status p = Prepare(ctx, deadline); !p.ok()) return p;
  v1::RenderedFrame resp;
  absl::Status s = Named(render_->Render(&ctx, params, &resp), "render");
  if (!s.ok()) return s;
  return resp;
}

}  // namespace voxcast
