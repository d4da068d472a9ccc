#include "common/codec/esw/decoder.h"

#include <algorithm>

#include <nlohmann/json.hpp>

#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "common/codec/container/container.h"
#include "common/codec/container/metadata.h"

namespace voxcast::esw {
namespace {

// The part `box` of a (larger) decoded region.
Region CropRegion(const Region& r, const Box& box) {
  Region out;
  out.box = box;
  out.voxels.resize(static_cast<size_t>(box.voxels()));
  size_t i = 0;
  for (int64_t z = box.lo[2]; z < box.hi[2]; ++z)
    for (int64_t y = box.lo[1]; y < box.hi[1]; ++y)
      for (int64_t x = box.lo[0]; x < box.hi[0]; ++x) out.voxels[i++] = r.at(x, y, z);
  return out;
}

}  // namespace

absl::StatusOr<std::unique_ptr<EswReader>> EswReader::OpenFile(const std::string& path, EswReaderOptions options) {
  VOXCAST_ASSIGN_OR_RETURN(auto source, OpenFileSource(path));
  return Open(std::move(source), options);
}

absl::StatusOr<std::unique_ptr<EswReader>> EswReader::Open(std::unique_ptr<ByteSource> source,
                                                           EswReaderOptions options) {
  std::unique_ptr<EswReader> r(new EswReader());
  r->name_ = source->name();
  r->options_ = options;
  VOXCAST_ASSIGN_OR_RETURN(container::OpenedContainer opened, container::OpenContainer(*source, kEswFormat));
  r->stats_.bytes_read += opened.bytes_read();
  VOXCAST_ASSIGN_OR_RETURN(r->index_, container::ParseIndexOf(opened, *source, ParseIndex));
  if (r->index_.flags != opened.flags) {
    return absl::DataLossError(absl::StrCat(r->name_, ": header and index flags disagree"));
  }
  r->source_ = std::move(source);
  r->units_ = container::UnitReader((r->index_.flags & kFlagZstd) != 0, kPayloadSlack);
  VOXCAST_ASSIGN_OR_RETURN(std::string meta, r->ReadUnit(r->index_.metadata, "metadata"));
  VOXCAST_ASSIGN_OR_RETURN(r->meta_, Study::Create({1, 1, 1, 1}, r->index_.type));
  VOXCAST_RETURN_IF_ERROR(ApplyMetadataJson(meta, r->meta_, r->name_));
  r->meta_.bits_stored = r->index_.bits_stored;
  r->codebooks_.resize(r->index_.dims.t);
  return r;
}

absl::StatusOr<std::string> EswReader::ReadUnit(const UnitRef& ref, absl::string_view what) {
  stats_.bytes_read += ref.stored_bytes;
  ++stats_.units_read;
  return units_.Read(*source_, ref, what);
}

std::string EswReader::Where(int64_t t, int64_t b) const {
  const BrickGrid g(index_.dims);
  return absl::StrCat("frame ", t, " brick ", b, " (", b % g.nx, ",", (b / g.nx) % g.ny, ",", b / (g.nx * g.ny), ")");
}

absl::StatusOr<const FrameCodebooks*> EswReader::Codebooks(int64_t t) {
  if (!codebooks_[t]) {
    const FrameCoding& f = index_.frames[t];
    for (int64_t k = 0; k < index_.dims.t; ++k) {  // a unit another frame already parsed
      const FrameCoding& g = index_.frames[k];
      if (k != t && codebooks_[k] && g.codebooks.offset == f.codebooks.offset &&
          g.codebooks.stored_bytes == f.codebooks.stored_bytes && g.level2_size == f.level2_size &&
          g.level1_size == f.level1_size && g.stages == f.stages && g.frac_bits == f.frac_bits) {
        codebooks_[t] = codebooks_[k];
        return codebooks_[t].get();
      }
    }
    const std::string what = absl::StrCat("frame ", t, " codebooks");
    VOXCAST_ASSIGN_OR_RETURN(std::string raw, ReadUnit(index_.frames[t].codebooks, what));
    auto cb = ParseCodebooks(index_.frames[t], raw, what);
    if (!cb.ok()) return absl::DataLossError(absl::StrCat(name_, ": ", cb.status().message()));
    codebooks_[t] = std::make_shared<const FrameCodebooks>(std::move(*cb));
  }
  return codebooks_[t].get();
}

absl::StatusOr<std::shared_ptr<const ParsedBrick>> EswReader::Brick(int64_t t, int64_t b) {
  const uint64_t key = static_cast<uint64_t>(t) << 32 | static_cast<uint64_t>(b);
  if (auto it = brick_map_.find(key); it != brick_map_.end()) {
    ++stats_.brick_cache_hits;
    if (it->second != bricks_.begin()) bricks_.splice(bricks_.begin(), bricks_, it->second);
    return bricks_.front().second;
  }
  const std::string what = Where(t, b);
  VOXCAST_ASSIGN_OR_RETURN(std::string raw, ReadUnit(index_.frames[t].bricks[b], what));
  const BrickGrid g(index_.dims);
  auto parsed = ParseBrick(index_.frames[t], index_.dims, b % g.nx, (b / g.nx) % g.ny, b / (g.nx * g.ny),
                           std::move(raw), what);
  if (!parsed.ok()) return absl::DataLossError(absl::StrCat(name_, ": ", parsed.status().message()));
  ++stats_.bricks_parsed;
  auto ptr = std::make_shared<const ParsedBrick>(std::move(*parsed));
  const size_t bytes = ptr->payload.size() + ptr->kinds.size() * 8;
  if (bytes <= options_.brick_cache_bytes) {
    bricks_.emplace_front(key, ptr);
    brick_map_[key] = bricks_.begin();
    brick_bytes_ += bytes;
    while (brick_bytes_ > options_.brick_cache_bytes && !bricks_.empty()) {
      brick_bytes_ -= bricks_.back().second->payload.size() + bricks_.back().second->kinds.size() * 8;
      brick_map_.erase(bricks_.back().first);
      bricks_.pop_back();
    }
  }
  return ptr;
}

DecodeContext EswReader::Context(int64_t t, const Region* reference) {
  DecodeContext c;
  c.coding = &index_.frames[t];
  c.codebooks = codebooks_[t].get();
  c.reference = reference;
  c.dims = index_.dims;
  c.lo = index_.clamp_lo;
  c.hi = index_.clamp_hi;
  return c;
}

namespace {
// Bricks overlapping `box`.
void BricksOf(const Box& box, const BrickGrid& g, std::vector<std::array<int64_t, 3>>& out) {
  out.clear();
  for (int64_t bz = box.lo[2] / kBrickEdge; bz <= (box.hi[2] - 1) / kBrickEdge; ++bz)
    for (int64_t by = box.lo[1] / kBrickEdge; by <= (box.hi[1] - 1) / kBrickEdge; ++by)
      for (int64_t bx = box.lo[0] / kBrickEdge; bx <= (box.hi[0] - 1) / kBrickEdge; ++bx) out.push_back({bx, by, bz});
}
}  // namespace

template <typename T>
absl::Status EswReader::DecodeKeyInto(int64_t t, const Box& box, T* dst) {
  VOXCAST_RETURN_IF_ERROR(Codebooks(t).status());
  const BrickGrid g(index_.dims);
  std::vector<std::array<int64_t, 3>> bricks;
  BricksOf(box, g, bricks);
  const DecodeContext ctx = Context(t, nullptr);
  for (const auto& b : bricks) {
    VOXCAST_ASSIGN_OR_RETURN(auto brick, Brick(t, (b[2] * g.ny + b[1]) * g.nx + b[0]));
    stats_.cubes_decoded += DecodeBrickInto<T>(ctx, *brick, box, dst, box);
  }
  return absl::OkStatus();
}

absl::StatusOr<std::shared_ptr<const Region>> EswReader::Values(int64_t t, const Box& box) {
  for (auto it = regions_.begin(); it != regions_.end(); ++it) {
    if (it->first == t && it->second->box.Contains(box)) {
      ++stats_.region_cache_hits;
      regions_.splice(regions_.begin(), regions_, it);
      return regions_.front().second;
    }
  }
  auto region = std::make_shared<Region>();
  region->box = box;
  region->voxels.assign(static_cast<size_t>(box.voxels()), 0);
  const FrameCoding& f = index_.frames[t];
  if (f.kind == FrameKind::kKey) {
    VOXCAST_RETURN_IF_ERROR(DecodeKeyInto<int32_t>(t, box, region->voxels.data()));
  } else {
    // The cubes covering the box, then the part of frame t - 1 their vectors can reach.
    Box cubes = box;
    for (int a = 0; a < 3; ++a) {
      cubes.lo[a] = box.lo[a] / kCubeEdge * kCubeEdge;
      cubes.hi[a] = (box.hi[a] + kCubeEdge - 1) / kCubeEdge * kCubeEdge;
    }
    VOXCAST_ASSIGN_OR_RETURN(auto ref, Values(f.reference, ReferenceBox(cubes, index_.dims, f.window)));
    VOXCAST_RETURN_IF_ERROR(Codebooks(t).status());
    const BrickGrid g(index_.dims);
    std::vector<std::array<int64_t, 3>> bricks;
    BricksOf(box, g, bricks);
    const DecodeContext ctx = Context(t, ref.get());
    for (const auto& b : bricks) {
      VOXCAST_ASSIGN_OR_RETURN(auto brick, Brick(t, (b[2] * g.ny + b[1]) * g.nx + b[0]));
      stats_.cubes_decoded += DecodeBrickInto<int32_t>(ctx, *brick, box, region->voxels.data(), box);
    }
  }
  const size_t bytes = region->voxels.size() * sizeof(int32_t);
  if (bytes <= options_.region_cache_bytes) {
    regions_.emplace_front(t, region);
    region_bytes_ += bytes;
    while (region_bytes_ > options_.region_cache_bytes && !regions_.empty()) {
      region_bytes_ -= regions_.back().second->voxels.size() * sizeof(int32_t);
      regions_.pop_back();
    }
  }
  return std::shared_ptr<const Region>(std::move(region));
}

absl::StatusOr<Study> EswReader::DecodeRegion(int64_t t, const Box& box) {
  // Checked before allocating: a box outside the frame must not size the output.
  VOXCAST_RETURN_IF_ERROR(CheckBoxInFrame(box, index_.dims, name_));
  VOXCAST_ASSIGN_OR_RETURN(Study out, Study::Create({box.size(0), box.size(1), box.size(2), 1}, index_.type));
  CopyStudyMetadata(meta_, box.lo, t, 1, out);
  VOXCAST_RETURN_IF_ERROR(DecodeInto(t, box, out, 0));
  return out;
}

absl::Status EswReader::DecodeInto(int64_t t, const Box& box, Study& out, int64_t t_out) {
  std::lock_guard<std::mutex> lock(mu_);
  const Dims& d = index_.dims;
  VOXCAST_RETURN_IF_ERROR(CheckFrame(d, t, name_));
  VOXCAST_RETURN_IF_ERROR(CheckBoxInFrame(box, d, name_));
  if (out.type() != index_.type || out.dims().x != box.size(0) || out.dims().y != box.size(1) ||
      out.dims().z != box.size(2) || t_out < 0 || t_out >= out.dims().t) {
    return absl::InvalidArgumentError(absl::StrCat(name_, ": output does not match the requested region"));
  }
  if (index_.frames[t].kind == FrameKind::kKey) {
    switch (index_.type) {
      case VoxelType::kU8: return DecodeKeyInto(t, box, out.Frame<uint8_t>(t_out).data());
      case VoxelType::kI16: return DecodeKeyInto(t, box, out.Frame<int16_t>(t_out).data());
      case VoxelType::kU16: return DecodeKeyInto(t, box, out.Frame<uint16_t>(t_out).data());
      case VoxelType::kF32: return absl::InternalError("ESW holds no float data");
    }
  }
  VOXCAST_ASSIGN_OR_RETURN(auto region, Values(t, box));
  Region view;  // the cached region may be larger than the request
  const Region* src = region.get();
  if (!(region->box == box)) {
    view = CropRegion(*region, box);
    src = &view;
  }
  auto copy = [&](auto* dst) {
    for (size_t i = 0; i < src->voxels.size(); ++i) dst[i] = static_cast<std::remove_pointer_t<decltype(dst)>>(src->voxels[i]);
  };
  switch (index_.type) {
    case VoxelType::kU8: copy(out.Frame<uint8_t>(t_out).data()); break;
    case VoxelType::kI16: copy(out.Frame<int16_t>(t_out).data()); break;
    case VoxelType::kU16: copy(out.Frame<uint16_t>(t_out).data()); break;
    case VoxelType::kF32: return absl::InternalError("ESW holds no float data");
  }
  return absl::OkStatus();
}

absl::StatusOr<Study> EswReader::DecodeFrame(int64_t t) { return DecodeRegion(t, WholeFrame(index_.dims)); }

absl::StatusOr<Study> EswReader::DecodeAll() {
  VOXCAST_ASSIGN_OR_RETURN(Study out, Study::Create(index_.dims, index_.type));
  CopyStudyMetadata(meta_, {0, 0, 0}, 0, index_.dims.t, out);
  for (int64_t t = 0; t < index_.dims.t; ++t) VOXCAST_RETURN_IF_ERROR(DecodeInto(t, WholeFrame(index_.dims), out, t));
  return out;
}

absl::StatusOr<Region> EswReader::DecodeRegionValues(int64_t t, const Box& box) {
  std::lock_guard<std::mutex> lock(mu_);
  const Dims& d = index_.dims;
  if (t < 0 || t >= d.t || box.empty() || !WholeFrame(d).Contains(box)) {
    return absl::OutOfRangeError(absl::StrCat(name_, ": frame ", t, " region outside the study"));
  }
  if (index_.frames[t].kind == FrameKind::kKey) {
    Region r;
    r.box = box;
    r.voxels.assign(static_cast<size_t>(box.voxels()), 0);
    VOXCAST_RETURN_IF_ERROR(DecodeKeyInto<int32_t>(t, box, r.voxels.data()));
    return r;
  }
  VOXCAST_ASSIGN_OR_RETURN(auto region, Values(t, box));
  if (region->box == box) return *region;
  return CropRegion(*region, box);
}

absl::StatusOr<Region> EswReader::DecodeBrick(int64_t t, int64_t bx, int64_t by, int64_t bz) {
  const BrickGrid g(index_.dims);
  if (bx < 0 || by < 0 || bz < 0 || bx >= g.nx || by >= g.ny || bz >= g.nz) {
    return absl::OutOfRangeError(absl::StrCat(name_, ": brick (", bx, ",", by, ",", bz, ") outside the ", g.nx, "x",
                                              g.ny, "x", g.nz, " brick grid"));
  }
  const Dims& d = index_.dims;
  const Box box{{bx * kBrickEdge, by * kBrickEdge, bz * kBrickEdge},
                {std::min(d.x, (bx + 1) * kBrickEdge), std::min(d.y, (by + 1) * kBrickEdge),
                 std::min(d.z, (bz + 1) * kBrickEdge)}};
  return DecodeRegionValues(t, box);
}

absl::StatusOr<Region> EswReader::DecodeCubeMeans(int64_t t) {
  std::lock_guard<std::mutex> lock(mu_);
  const Dims& d = index_.dims;
  if (t < 0 || t >= d.t) return absl::OutOfRangeError(absl::StrCat(name_, ": frame ", t, " outside 0..", d.t - 1));
  const CubeGrid cg(d);
  const BrickGrid g(d);
  const FrameCoding& f = index_.frames[t];
  const DecodeContext ctx = Context(t, nullptr);
  Region out;
  out.box = Box{{0, 0, 0}, {cg.nx, cg.ny, cg.nz}};
  out.voxels.assign(static_cast<size_t>(cg.nx * cg.ny * cg.nz), 0);
  for (int64_t b = 0; b < g.nx * g.ny * g.nz; ++b) {
    VOXCAST_ASSIGN_OR_RETURN(std::shared_ptr<const ParsedBrick> brick, Brick(t, b));
    const BrickCubes& c = brick->cubes;
    for (int i = 0; i < c.count(); ++i) {
      const int64_t x = c.cx0 + i % c.nx, y = c.cy0 + (i / c.nx) % c.ny, z = c.cz0 + i / (c.nx * c.ny);
      out.voxels[static_cast<size_t>((z * cg.ny + y) * cg.nx + x)] = CubeMean(f, *brick, i, ctx.lo, ctx.hi);
    }
  }
  return out;
}

absl::Status EswReader::DecodeCubeValues(int64_t t, int64_t cx, int64_t cy, int64_t cz, int32_t out[kCubeVoxels]) {
  std::lock_guard<std::mutex> lock(mu_);
  const Dims& d = index_.dims;
  const CubeGrid cg(d);
  if (t < 0 || t >= d.t || cx < 0 || cy < 0 || cz < 0 || cx >= cg.nx || cy >= cg.ny || cz >= cg.nz) {
    return absl::OutOfRangeError(absl::StrCat(name_, ": cube (", cx, ",", cy, ",", cz, ") of frame ", t,
                                              " outside the study"));
  }
  const FrameCoding& f = index_.frames[t];
  std::shared_ptr<const Region> ref;
  if (f.kind == FrameKind::kPredicted) {
    const Box cube{{cx * kCubeEdge, cy * kCubeEdge, cz * kCubeEdge},
                   {(cx + 1) * kCubeEdge, (cy + 1) * kCubeEdge, (cz + 1) * kCubeEdge}};
    VOXCAST_ASSIGN_OR_RETURN(ref, Values(f.reference, ReferenceBox(cube, d, f.window)));
  }
  VOXCAST_RETURN_IF_ERROR(Codebooks(t).status());
  const BrickGrid g(d);
  const int64_t bx = cx / kBrickCubes, by = cy / kBrickCubes, bz = cz / kBrickCubes;
  VOXCAST_ASSIGN_OR_RETURN(auto brick, Brick(t, (bz * g.ny + by) * g.nx + bx));
  const int i = static_cast<int>(((cz - brick->cubes.cz0) * brick->cubes.ny + (cy - brick->cubes.cy0)) * brick->cubes.nx +
                                 (cx - brick->cubes.cx0));
  DecodeCube(Context(t, ref.get()), *brick, i, out);
  ++stats_.cubes_decoded;
  return absl::OkStatus();
}

EswReaderStats EswReader::stats() const { return stats_; }

void EswReader::DropCaches() {
  std::lock_guard<std::mutex> lock(mu_);
  bricks_.clear();
  brick_map_.clear();
  brick_bytes_ = 0;
  regions_.clear();
  region_bytes_ = 0;
}

std::string EswSummaryJson(const EswReader& r, const std::string& path) {
  const Study& m = r.metadata();
  const EswIndex& x = r.index();
  const Dims& d = x.dims;
  nlohmann::json j = container::SummaryJsonHead(path, "esw", kVersionMajor, kVersionMinor, m, d, x.type, x.bits_stored);
  j["source_format"] = m.source_format;
  j["min"] = x.clamp_lo;
  j["max"] = x.clamp_hi;
  j["rescale_slope"] = m.rescale_slope;
  j["rescale_intercept"] = m.rescale_intercept;
  j["origin"] = {m.origin[0], m.origin[1], m.origin[2]};
  j["direction"] = m.direction;
  const uint64_t raw = static_cast<uint64_t>(d.VoxelsPerFrame()) * d.t * VoxelSize(x.type);
  j["bytes"] = raw;
  j["file_bytes"] = r.file_bytes();
  j["cr"] = static_cast<double>(raw) / static_cast<double>(r.file_bytes());
  j["entropy"] = (x.flags & kFlagZstd) ? "zstd" : "none";
  const BrickGrid g(d);
  j["bricks_per_frame"] = g.count();
  nlohmann::json frames = nlohmann::json::array();
  for (const FrameCoding& f : x.frames) {
    uint64_t bytes = f.codebooks.stored_bytes;
    for (const UnitRef& u : f.bricks) bytes += u.stored_bytes;
    frames.push_back({{"kind", f.kind == FrameKind::kKey ? "key" : "predicted"},
                      {"reference", f.reference},
                      {"level1_size", f.level1_size[0]},
                      {"level2_size", f.level2_size},
                      {"stages", f.stages},
                      {"index_bits", f.index_bits},
                      {"mean_bits", f.mean_bits},
                      {"theta", f.theta},
                      {"frac_bits", f.frac_bits},
                      // Non-zero where cubes carry residual corrections (an error bound).
                      {"correction_step", f.correction_step},
                      {"bytes", bytes}});
  }
  j["frames"] = frames;
  if (!m.patient_id.empty()) j["patient_id"] = m.patient_id;
  if (!m.study_uid.empty()) j["study_uid"] = m.study_uid;
  if (!m.series_uid.empty()) j["series_uid"] = m.series_uid;
  return j.dump(-1, ' ', false, nlohmann::json::error_handler_t::replace);
}

bool IsEswFile(const std::string& path) { return FileStartsWith(path, kMagic); }

}  // namespace voxcast::esw
