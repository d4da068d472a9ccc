#include "server/service/block_service.h"

#include <sys/stat.h>

#include <algorithm>
#include <utility>
#include <vector>

#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "common/codec/container/byte_source.h"
#include "common/codec/container/unit.h"
#include "common/codec/esw/decoder.h"
#include "common/codec/esw/unit_plan.h"
#include "common/codec/keyblock/decoder.h"
#include "common/codec/keyblock/unit_plan.h"
#include "common/volume/box.h"
#include "server/service/auth.h"
#include "server/service/grpc_status.h"

namespace voxcast {

// What the service keeps of one open encoding: the reader's checked index (the reader
// itself is dropped after Open: the service decodes nothing), the layout units, and the
// object to read units from.
struct BlockServiceImpl::OpenFile {
  std::string key;
  int64_t created_unix_ms = 0;
  dev_t dev = 0;  // dev, ino, mtime_ns: 0 for a remote object
  ino_t ino = 0;
  off_t size = 0;
  int64_t mtime_ns = 0;
  v1::Codec codec = v1::CODEC_UNSPECIFIED;
  Dims dims;
  std::unique_ptr<container::ByteSource> source;
  esw::EswIndex esw;            // codec ESW
  keyblock::KeyBlockIndex kbk;  // codec KEYBLOCK
  std::vector<container::PlannedUnit> layout;
};

namespace {

// A non-owning view of a source, for a reader that only parses the index during Open (and
// is dropped before the source): one open object, one HEAD on S3, not two.
class BorrowedSource final : public container::ByteSource {
 public:
  explicit BorrowedSource(const container::ByteSource& source) : source_(source) {}
  uint64_t size() const override { return source_.size(); }
  absl::Status Read(uint64_t offset, size_t n, void* dst) const override { return source_.Read(offset, n, dst); }
  std::string name() const override { return source_.name(); }

 private:
  const container::ByteSource& source_;
};

absl::Status WithStudy(const std::string& id, const absl::Status& s) {
  if (s.ok()) return s;
  return absl::Status(s.code(), absl::StrCat("study ", id, ": ", s.message()));
}

absl::StatusOr<const StoredEncoding*> SelectEncoding(const StoredStudy& s, v1::Codec codec) {
  switch (codec) {
    case v1::CODEC_ORIGINAL:
      return absl::FailedPreconditionError("the original has no units; fetch needs a compressed encoding");
    case v1::CODEC_UNSPECIFIED:
      if (const StoredEncoding* e = s.Newest(/*compressed_only=*/true)) return e;
      return absl::FailedPreconditionError("no compressed encoding (encode the study with esw or keyblock first)");
    case v1::CODEC_ESW:
    case v1::CODEC_KEYBLOCK: {
      const StoredCodec c = codec == v1::CODEC_ESW ? StoredCodec::kEsw : StoredCodec::kKeyBlock;
      if (const StoredEncoding* e = s.Find(c)) {
        if (!e->unavailable.empty()) {
          return absl::FailedPreconditionError(
              absl::StrCat("its ", StoredCodecName(c), " encoding is unavailable (", e->unavailable, ")"));
        }
        return e;
      }
      return absl::FailedPreconditionError(absl::StrCat("no ", StoredCodecName(c), " encoding"));
    }
    default:
      return absl::InvalidArgumentError(absl::StrCat("unknown codec ", static_cast<int>(codec)));
  }
}

int64_t MtimeNs(const struct stat& st) {
  return static_cast<int64_t>(st.st_mtim.tv_sec) * 1000000000 + st.st_mtim.tv_nsec;
}

// The request's box: empty bounds are the whole frame.
absl::StatusOr<Box> RequestBox(const v1::GetBricksRequest& r, const Dims& d) {
  if (r.region_lo_size() == 0 && r.region_hi_size() == 0) return WholeFrame(d);
  if (r.region_lo_size() != 3 || r.region_hi_size() != 3) {
    return absl::InvalidArgumentError(absl::StrCat("a region needs 3 lower and 3 upper bounds (x, y, z), got ",
                                                   r.region_lo_size(), " and ", r.region_hi_size()));
  }
  Box box;
  const int64_t n[3] = {d.x, d.y, d.z};
  constexpr absl::string_view kAxis[3] = {"x", "y", "z"};
  for (int a = 0; a < 3; ++a) {
    box.lo[a] = r.region_lo(a);
    box.hi[a] = r.region_hi(a);
    if (box.lo[a] >= box.hi[a]) {
      return absl::InvalidArgumentError(
          absl::StrCat("region [", box.lo[a], ", ", box.hi[a], ") along axis ", kAxis[a], " is empty"));
    }
  }
  for (int a = 0; a < 3; ++a) {
    if (box.lo[a] < 0 || box.hi[a] > n[a]) {
      return absl::OutOfRangeError(
          absl::StrCat("region [", box.lo[a], ", ", box.hi[a], ") along axis ", kAxis[a], " lies outside 0..", n[a]));
    }
  }
  return box;
}

void FillUnit(const container::PlannedUnit& p, std::string data, v1::Unit* u) {
  u->set_offset(p.offset);
  u->set_data(std::move(data));
  u->set_crc32c(p.crc32c);
  u->set_what(p.what);
}

absl::StatusOr<std::string> ReadBytes(const container::ByteSource& source, uint64_t offset, size_t n) {
  std::string b(n, '\0');
  VOXCAST_RETURN_IF_ERROR(source.Read(offset, n, b.data()));
  return b;
}

absl::Status AddUnits(const container::ByteSource& source, const std::vector<container::PlannedUnit>& plan,
                      google::protobuf::RepeatedPtrField<v1::Unit>* out) {
  for (const container::PlannedUnit& p : plan) {
    VOXCAST_ASSIGN_OR_RETURN(std::string b, ReadBytes(source, p.offset, p.bytes));
    FillUnit(p, std::move(b), out->Add());
  }
  return absl::OkStatus();
}

}  // namespace

BlockServiceImpl::BlockServiceImpl(StudyStore& store, BlockServiceOptions options, const Authorizer* auth)
    : store_(store), options_(options), auth_(auth) {
  options_.open_files = std::max<size_t>(options_.open_files, 1);
  options_.message_bytes = std::max<size_t>(options_.message_bytes, 1024);
}

BlockServiceImpl::~BlockServiceImpl() = default;

absl::StatusOr<std::shared_ptr<const BlockServiceImpl::OpenFile>> BlockServiceImpl::Open(const std::string& study_id,
                                                                                         v1::Codec codec) {
  VOXCAST_ASSIGN_OR_RETURN(StoredStudy study, store_.Get(study_id));
  VOXCAST_ASSIGN_OR_RETURN(const StoredEncoding* e, SelectEncoding(study, codec));
  // An entry is the encoding of one encode (key and creation time) and, for a file, the
  // file now at its path (so a file replaced behind the catalog's back is reopened too).
  auto f = std::make_shared<OpenFile>();
  f->key = e->key;
  f->created_unix_ms = e->created_unix_ms;
  f->size = static_cast<off_t>(e->bytes);
  if (!e->path.empty()) {
    struct stat st;
    if (::stat(e->path.c_str(), &st) != 0) {
      return absl::InternalError(absl::StrCat(StoredCodecName(e->codec), " encoding file ", e->path, " is missing"));
    }
    f->dev = st.st_dev;
    f->ino = st.st_ino;
    f->size = st.st_size;
    f->mtime_ns = MtimeNs(st);
  }
  {
    std::lock_guard<std::mutex> lock(mu_);
    for (auto it = files_.begin(); it != files_.end(); ++it) {
      const OpenFile& o = **it;
      if (o.key == f->key) {
        if (o.created_unix_ms == f->created_unix_ms && o.dev == f->dev && o.ino == f->ino && o.size == f->size &&
            o.mtime_ns == f->mtime_ns) {
          files_.splice(files_.begin(), files_, it);
          return files_.front();
        }
        files_.erase(it);  // replaced by a new encode
        break;
      }
    }
  }
  ObjectStore& objects = store_.objects();
  VOXCAST_ASSIGN_OR_RETURN(f->source, objects.Open(e->key));
  // The reader's Open checks everything a client's Open will check (magic, version, footer,
  // index, metadata); the service keeps the index it parsed.
  if (e->codec == StoredCodec::kEsw) {
    VOXCAST_ASSIGN_OR_RETURN(auto reader, esw::EswReader::Open(std::make_unique<BorrowedSource>(*f->source)));
    f->codec = v1::CODEC_ESW;
    f->esw = reader->index();
    f->dims = f->esw.dims;
    VOXCAST_ASSIGN_OR_RETURN(f->layout, esw::PlanEswLayout(*f->source));
  } else {
    VOXCAST_ASSIGN_OR_RETURN(auto reader, keyblock::KeyBlockReader::Open(std::make_unique<BorrowedSource>(*f->source)));
    f->codec = v1::CODEC_KEYBLOCK;
    f->kbk = reader->index();
    f->dims = f->kbk.dims;
    VOXCAST_ASSIGN_OR_RETURN(f->layout, keyblock::PlanKeyBlockLayout(*f->source));
  }
  std::lock_guard<std::mutex> lock(mu_);
  files_.push_front(f);
  while (files_.size() > options_.open_files) files_.pop_back();
  return std::shared_ptr<const OpenFile>(std::move(f));
}

grpc::Status BlockServiceImpl::GetLayout(grpc::ServerContext* context, const v1::GetLayoutRequest* request,
                                         v1::Layout* response) {
  const std::string& id = request->study_id();
  return Guarded(auth_, context, "voxcast.v1.BlockService/GetLayout", Action::kReadStudy, id,
                 [&](RpcCall&) -> grpc::Status {
    auto f = Open(id, request->codec());
    if (!f.ok()) return ToGrpc(WithStudy(id, f.status()));
    if (context->IsCancelled()) return grpc::Status(grpc::StatusCode::CANCELLED, "cancelled");
    response->set_codec((*f)->codec);
    response->set_file_bytes((*f)->source->size());
    return ToGrpc(WithStudy(id, AddUnits(*(*f)->source, (*f)->layout, response->mutable_units())));
  });
}

grpc::Status BlockServiceImpl::GetCodebooks(grpc::ServerContext* context, const v1::GetBricksRequest* request,
                                            v1::Units* response) {
  const std::string& id = request->study_id();
  auto run = [&]() -> absl::Status {
    VOXCAST_ASSIGN_OR_RETURN(auto f, Open(id, request->codec()));
    VOXCAST_RETURN_IF_ERROR(CheckFrame(f->dims, request->frame()));
    VOXCAST_RETURN_IF_ERROR(RequestBox(*request, f->dims).status());
    std::vector<container::PlannedUnit> plan;
    if (f->codec == v1::CODEC_ESW) {
      VOXCAST_ASSIGN_OR_RETURN(plan, esw::PlanEswCodebooks(f->esw, request->frame()));
    } else {
      VOXCAST_ASSIGN_OR_RETURN(plan, keyblock::PlanKeyBlockTable(f->kbk, request->frame()));
    }
    if (context->IsCancelled()) return absl::CancelledError("cancelled");
    return AddUnits(*f->source, plan, response->mutable_units());
  };
  return Guarded(auth_, context, "voxcast.v1.BlockService/GetCodebooks", Action::kReadStudy, id,
                 [&](RpcCall&) { return ToGrpc(WithStudy(id, run())); });
}

grpc::Status BlockServiceImpl::GetBricks(grpc::ServerContext* context, const v1::GetBricksRequest* request,
                                         grpc::ServerWriter<v1::Units>* writer) {
  return Guarded(auth_, context, "voxcast.v1.BlockService/GetBricks", Action::kReadStudy, request->study_id(),
                 [&](RpcCall&) { return DoGetBricks(context, request, writer); });
}

grpc::Status BlockServiceImpl::DoGetBricks(grpc::ServerContext* context, const v1::GetBricksRequest* request,
                                           grpc::ServerWriter<v1::Units>* writer) {
  const std::string& id = request->study_id();
  auto run = [&]() -> absl::Status {
    VOXCAST_ASSIGN_OR_RETURN(auto f, Open(id, request->codec()));
    const int64_t t = request->frame();
    VOXCAST_RETURN_IF_ERROR(CheckFrame(f->dims, t));
    VOXCAST_ASSIGN_OR_RETURN(const Box box, RequestBox(*request, f->dims));
    std::vector<container::PlannedUnit> plan;
    if (f->codec == v1::CODEC_ESW) {
      VOXCAST_ASSIGN_OR_RETURN(plan, esw::PlanEswBricks(f->esw, t, box));
    } else {
      VOXCAST_ASSIGN_OR_RETURN(const std::vector<uint32_t> table, keyblock::ReadKeyBlockTable(f->kbk, t, *f->source));
      VOXCAST_ASSIGN_OR_RETURN(plan, keyblock::PlanKeyBlockChunks(f->kbk, t, box, table));
    }
    const size_t budget = options_.message_bytes;
    v1::Units message;
    size_t message_bytes = 0;
    auto flush = [&]() -> absl::Status {
      if (message.units_size() == 0) return absl::OkStatus();
      if (context->IsCancelled()) return absl::CancelledError("cancelled");
      if (!writer->Write(message)) return absl::CancelledError("the client went away");
      message.Clear();
      message_bytes = 0;
      return absl::OkStatus();
    };
    for (const container::PlannedUnit& p : plan) {
      if (context->IsCancelled()) return absl::CancelledError("cancelled");
      if (p.bytes <= budget) {
        if (message_bytes + p.bytes > budget) VOXCAST_RETURN_IF_ERROR(flush());
        VOXCAST_ASSIGN_OR_RETURN(std::string b, ReadBytes(*f->source, p.offset, p.bytes));
        FillUnit(p, std::move(b), message.add_units());
        message_bytes += p.bytes;
        continue;
      }
      // A unit larger than a message: pieces, one per message, nothing between them.
      VOXCAST_RETURN_IF_ERROR(flush());
      for (uint64_t done = 0; done < p.bytes;) {
        const size_t n = static_cast<size_t>(std::min<uint64_t>(budget, p.bytes - done));
        VOXCAST_ASSIGN_OR_RETURN(std::string b, ReadBytes(*f->source, p.offset + done, n));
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
  };
  return ToGrpc(WithStudy(id, run()));
}

}  // namespace voxcast
