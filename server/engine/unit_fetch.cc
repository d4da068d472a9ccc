#include "server/engine/unit_fetch.h"

#include <algorithm>
#include <utility>

#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "common/codec/esw/decoder.h"
#include "common/codec/keyblock/decoder.h"
#include "common/codec/keyblock/unit_plan.h"
#include "server/api/source_facts.h"

namespace voxcast {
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

absl::StatusOr<const StoredEncoding*> SelectEncoding(const StoredStudy& s, EncodingChoice codec) {
  switch (codec) {
    case EncodingChoice::kOriginal:
      return absl::FailedPreconditionError("the original has no units; fetch needs a compressed encoding");
    case EncodingChoice::kNewest:
      if (const StoredEncoding* e = s.Newest(/*compressed_only=*/true)) return e;
      return absl::FailedPreconditionError("no compressed encoding (encode the study with esw or keyblock first)");
    case EncodingChoice::kEsw:
    case EncodingChoice::kKeyBlock: {
      const StoredCodec c = codec == EncodingChoice::kEsw ? StoredCodec::kEsw : StoredCodec::kKeyBlock;
      if (const StoredEncoding* e = s.Find(c)) {
        if (!e->unavailable.empty()) {
          return absl::FailedPreconditionError(
              absl::StrCat("its ", StoredCodecName(c), " encoding is unavailable (", e->unavailable, ")"));
        }
        return e;
      }
      return absl::FailedPreconditionError(absl::StrCat("no ", StoredCodecName(c), " encoding"));
    }
  }
  return absl::InvalidArgumentError("unknown codec");
}

int64_t MtimeNs(const struct stat& st) {
  return static_cast<int64_t>(st.st_mtim.tv_sec) * 1000000000 + st.st_mtim.tv_nsec;
}

Box BoxOf(const FetchCall& c, const Dims& d) {
  if (!c.region) return WholeFrame(d);
  Box box;
  for (int a = 0; a < 3; ++a) box.lo[a] = (*c.region)[a], box.hi[a] = (*c.region)[3 + a];
  return box;
}

}  // namespace

absl::StatusOr<std::shared_ptr<const OpenEncoding>> UnitFetch::Open(const std::string& study_id, EncodingChoice codec) {
  VOXCAST_ASSIGN_OR_RETURN(StoredStudy study, store_.Get(study_id));
  VOXCAST_ASSIGN_OR_RETURN(const StoredEncoding* e, SelectEncoding(study, codec));
  // An entry is the encoding of one encode (key and creation time) and, for a file, the
  // file now at its path (so a file replaced behind the catalog's back is reopened too).
  auto f = std::make_shared<OpenEncoding>();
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
      const OpenEncoding& o = **it;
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
  double slope = 1;  // the study's rescale, which the source's errors are given in
  // The reader's Open checks everything a client's Open will check (magic, version, footer,
  // index, metadata); the service keeps the index it parsed.
  if (e->codec == StoredCodec::kEsw) {
    VOXCAST_ASSIGN_OR_RETURN(auto reader, esw::EswReader::Open(std::make_unique<BorrowedSource>(*f->source)));
    f->codec = EncodingChoice::kEsw;
    f->esw = reader->index();
    f->dims = f->esw.dims;
    slope = reader->metadata().rescale_slope;
    VOXCAST_ASSIGN_OR_RETURN(f->layout, esw::PlanEswLayout(*f->source));
  } else {
    VOXCAST_ASSIGN_OR_RETURN(auto reader, keyblock::KeyBlockReader::Open(std::make_unique<BorrowedSource>(*f->source)));
    f->codec = EncodingChoice::kKeyBlock;
    f->kbk = reader->index();
    f->dims = f->kbk.dims;
    slope = reader->metadata().rescale_slope;
    VOXCAST_ASSIGN_OR_RETURN(f->layout, keyblock::PlanKeyBlockLayout(*f->source));
  }
  f->source_facts = SourceFactsOf(*e, slope, study.modality);
  std::lock_guard<std::mutex> lock(mu_);
  files_.push_front(f);
  while (files_.size() > open_files_) files_.pop_back();
  return std::shared_ptr<const OpenEncoding>(std::move(f));
}

absl::StatusOr<std::vector<container::PlannedUnit>> UnitFetch::CodebookPlan(const OpenEncoding& f, const FetchCall& call) {
  VOXCAST_RETURN_IF_ERROR(ValidateFetchCall(call, f.dims));
  if (f.codec == EncodingChoice::kEsw) return esw::PlanEswCodebooks(f.esw, call.frame);
  return keyblock::PlanKeyBlockTable(f.kbk, call.frame);
}

absl::StatusOr<std::vector<container::PlannedUnit>> UnitFetch::BrickPlan(const OpenEncoding& f, const FetchCall& call) {
  VOXCAST_RETURN_IF_ERROR(ValidateFetchCall(call, f.dims));
  const Box box = BoxOf(call, f.dims);
  if (f.codec == EncodingChoice::kEsw) return esw::PlanEswBricks(f.esw, call.frame, box);
  VOXCAST_ASSIGN_OR_RETURN(const std::vector<uint32_t> table, keyblock::ReadKeyBlockTable(f.kbk, call.frame, *f.source));
  return keyblock::PlanKeyBlockChunks(f.kbk, call.frame, box, table);
}

absl::StatusOr<std::string> UnitFetch::ReadBytes(const OpenEncoding& e, uint64_t offset, size_t n) {
  std::string b(n, '\0');
  VOXCAST_RETURN_IF_ERROR(e.source->Read(offset, n, b.data()));
  return b;
}

}  // namespace voxcast
