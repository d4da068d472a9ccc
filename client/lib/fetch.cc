#include "client/lib/fetch.h"

#include <memory>
#include <utility>

#include "absl/strings/str_cat.h"
#include "client/lib/client.h"
#include "common/base/status_macros.h"
#include "common/codec/container/container.h"
#include "common/codec/container/crc32c.h"
#include "common/codec/container/sparse_source.h"
#include "common/codec/esw/decoder.h"
#include "common/codec/keyblock/decoder.h"
#include "common/volume/box.h"

namespace voxcast {
namespace {

// Takes the units of the three calls into the sparse copy of the file: reassembles a unit
// sent in pieces, checks every unit's CRC-32C before placing it.
class UnitSink {
 public:
  UnitSink(container::SparseSource& source, FetchStats& stats) : source_(source), stats_(stats) {}

  absl::Status Take(const v1::Unit& u) {
    stats_.bytes_received += u.data().size();
    const bool piece = u.unit_bytes() != 0 && u.unit_bytes() != u.data().size();
    if (!piece) {
      if (pending_) return Broken(absl::StrCat("'", u.what(), "' came between the pieces of '", what_, "'"));
      return Place(u.offset(), u.data(), u.crc32c(), u.what());
    }
    if (!pending_) {
      if (u.unit_bytes() > source_.size()) return Broken(absl::StrCat("'", u.what(), "' is larger than the file"));
      pending_ = true;
      offset_ = u.offset();
      total_ = u.unit_bytes();
      crc_ = u.crc32c();
      what_ = u.what();
      data_.clear();
    } else if (u.offset() != offset_ + data_.size() || u.unit_bytes() != total_ || u.crc32c() != crc_ ||
               u.what() != what_) {
      return Broken(absl::StrCat("a piece of '", u.what(), "' at ", u.offset(), " does not continue '", what_, "'"));
    }
    if (data_.size() + u.data().size() > total_) return Broken(absl::StrCat("pieces of '", what_, "' overrun it"));
    data_.append(u.data());
    if (data_.size() < total_) return absl::OkStatus();
    pending_ = false;
    return Place(offset_, data_, crc_, what_);
  }

  // At the end of a call: no unit left in pieces.
  absl::Status Finish() {
    if (pending_) return Broken(absl::StrCat("'", what_, "' ended after ", data_.size(), " of ", total_, " bytes"));
    return absl::OkStatus();
  }

 private:
  absl::Status Broken(const std::string& why) const {
    return absl::DataLossError(absl::StrCat(source_.name(), ": ", why));
  }

  absl::Status Place(uint64_t offset, const std::string& data, uint32_t crc, const std::string& what) {
    const uint32_t got = container::Crc32c(data.data(), data.size());
    // block.proto: crc32c is 0 only for the header and the footer (they carry their magic).
    const bool header = offset == 0 && data.size() == container::kHeaderBytes;
    const bool footer = source_.size() >= container::kFooterBytes &&
                        offset == source_.size() - container::kFooterBytes && data.size() == container::kFooterBytes;
    if (got != crc && !(crc == 0 && (header || footer))) {
      return absl::DataLossError(absl::StrCat(source_.name(), ": ", what, " (", data.size(), " bytes at ", offset,
                                              "): CRC32C mismatch (sent ", crc, ", computed ", got, ")"));
    }
    VOXCAST_RETURN_IF_ERROR(source_.Add(offset, data));
    ++stats_.units;
    return absl::OkStatus();
  }

  container::SparseSource& source_;
  FetchStats& stats_;
  bool pending_ = false;
  uint64_t offset_ = 0, total_ = 0;
  uint32_t crc_ = 0;
  std::string what_, data_;
};

absl::Status Call(const char* what, const grpc::Status& s) {
  if (s.ok()) return absl::OkStatus();
  const absl::Status a = FromGrpc(s);
  return absl::Status(a.code(), absl::StrCat(what, ": ", a.message()));
}

absl::StatusOr<Study> Fetch(v1::BlockService::StubInterface& stub, const std::string& study_id, v1::Codec codec,
                            int64_t frame, const std::optional<Box>& region,
                            std::chrono::system_clock::time_point until, FetchStats& stats,
                            const std::function<void(grpc::ClientContext&)>& prepare) {
  v1::Layout layout;
  {
    grpc::ClientContext ctx;
    ctx.set_deadline(until);
    if (prepare) prepare(ctx);
    v1::GetLayoutRequest req;
    req.set_study_id(study_id);
    req.set_codec(codec);
    VOXCAST_RETURN_IF_ERROR(Call("GetLayout", stub.GetLayout(&ctx, req, &layout)));
  }
  stats.codec = layout.codec();
  stats.source = layout.source();
  stats.file_bytes = layout.file_bytes();
  if (layout.codec() != v1::CODEC_ESW && layout.codec() != v1::CODEC_KEYBLOCK) {
    return absl::DataLossError(absl::StrCat("study ", study_id, ": the server's layout names codec ",
                                            v1::Codec_Name(layout.codec()), ", which has no units"));
  }
  auto source = std::make_unique<container::SparseSource>(
      layout.file_bytes(),
      absl::StrCat("study ", study_id, " (", layout.codec() == v1::CODEC_ESW ? "esw" : "keyblock", ", fetched)"));
  UnitSink sink(*source, stats);
  for (const v1::Unit& u : layout.units()) VOXCAST_RETURN_IF_ERROR(sink.Take(u));
  VOXCAST_RETURN_IF_ERROR(sink.Finish());

  v1::GetBricksRequest req;
  req.set_study_id(study_id);
  req.set_codec(layout.codec());  // the encoding the layout is of, also when `codec` was unspecified
  req.set_frame(frame);
  if (region) {
    for (int a = 0; a < 3; ++a) {
      req.add_region_lo(region->lo[a]);
      req.add_region_hi(region->hi[a]);
    }
  }
  {
    grpc::ClientContext ctx;
    ctx.set_deadline(until);
    if (prepare) prepare(ctx);
    v1::Units units;
    VOXCAST_RETURN_IF_ERROR(Call("GetCodebooks", stub.GetCodebooks(&ctx, req, &units)));
    for (const v1::Unit& u : units.units()) VOXCAST_RETURN_IF_ERROR(sink.Take(u));
    VOXCAST_RETURN_IF_ERROR(sink.Finish());
  }
  {
    grpc::ClientContext ctx;
    ctx.set_deadline(until);
    if (prepare) prepare(ctx);
    auto reader = stub.GetBricks(&ctx, req);
    v1::Units units;
    absl::Status taken;
    while (reader->Read(&units)) {
      ++stats.messages;
      for (const v1::Unit& u : units.units()) {
        taken = sink.Take(u);
        if (!taken.ok()) break;
      }
      if (!taken.ok()) {
        ctx.TryCancel();  // stop the stream; its status is ours
        while (reader->Read(&units)) {
        }
        reader->Finish();
        return taken;
      }
    }
    VOXCAST_RETURN_IF_ERROR(Call("GetBricks", reader->Finish()));
    VOXCAST_RETURN_IF_ERROR(sink.Finish());
  }

  if (layout.codec() == v1::CODEC_ESW) {
    VOXCAST_ASSIGN_OR_RETURN(auto r, esw::EswReader::Open(std::move(source)));
    return region ? r->DecodeRegion(frame, *region) : r->DecodeFrame(frame);
  }
  VOXCAST_ASSIGN_OR_RETURN(auto r, keyblock::KeyBlockReader::Open(std::move(source)));
  return region ? r->DecodeRegion(frame, *region) : r->DecodeFrame(frame);
}

}  // namespace

absl::StatusOr<Study> FetchFrame(v1::BlockService::StubInterface& stub, const std::string& study_id, v1::Codec codec,
                                 int64_t frame, std::optional<Box> region, std::chrono::milliseconds deadline,
                                 FetchStats* stats, const std::function<void(grpc::ClientContext&)>& prepare) {
  const auto start = std::chrono::steady_clock::now();
  FetchStats local;
  FetchStats& s = stats ? *stats : local;
  s = FetchStats{};
  auto out = Fetch(stub, study_id, codec, frame, region, std::chrono::system_clock::now() + deadline, s, prepare);
  s.wall_s = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return out;
}

}  // namespace voxcast
