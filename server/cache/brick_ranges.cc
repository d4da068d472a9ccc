#include "server/cache/brick_ranges.h"

#include <cstring>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "common/codec/container/crc32c.h"

namespace voxcast {
namespace {

constexpr char kRangeMagic[8] = {'V', 'X', 'R', 'A', 'N', 'G', 'E', '1'};

template <typename T>
void Put(std::string& out, T v) {
  out.append(reinterpret_cast<const char*>(&v), sizeof(T));
}

}  // namespace

std::string BrickRangeTable::Serialize() const {
  std::string out(kRangeMagic, sizeof(kRangeMagic));
  for (int64_t v : {dims.x, dims.y, dims.z, dims.t}) Put<uint64_t>(out, static_cast<uint64_t>(v));
  for (const auto& f : frames)
    for (const BrickRange& r : f) {
      Put<float>(out, r.min);
      Put<float>(out, r.max);
    }
  Put<uint32_t>(out, container::Crc32c(out.data(), out.size()));
  return out;
}

absl::StatusOr<BrickRangeTable> BrickRangeTable::Parse(const std::string& bytes, const std::string& name,
                                                       const Dims& expect) {
  const BrickLayout layout(expect);
  const size_t want = sizeof(kRangeMagic) + 4 * sizeof(uint64_t) +
                      static_cast<size_t>(expect.t) * layout.count() * 2 * sizeof(float) + sizeof(uint32_t);
  if (bytes.size() != want || std::memcmp(bytes.data(), kRangeMagic, sizeof(kRangeMagic)) != 0) {
    return absl::DataLossError(absl::StrCat(name, ": not a brick range table of this study (", bytes.size(),
                                            " bytes, want ", want, ")"));
  }
  uint32_t crc;
  std::memcpy(&crc, bytes.data() + bytes.size() - sizeof(crc), sizeof(crc));
  if (crc != container::Crc32c(bytes.data(), bytes.size() - sizeof(crc))) {
    return absl::DataLossError(absl::StrCat(name, ": brick range table fails its CRC-32C"));
  }
  BrickRangeTable t;
  size_t at = sizeof(kRangeMagic);
  uint64_t d[4];
  std::memcpy(d, bytes.data() + at, sizeof(d));
  at += sizeof(d);
  t.dims = {static_cast<int64_t>(d[0]), static_cast<int64_t>(d[1]), static_cast<int64_t>(d[2]),
            static_cast<int64_t>(d[3])};
  if (!(t.dims == expect)) return absl::DataLossError(absl::StrCat(name, ": brick range table is for other dims"));
  t.frames.resize(expect.t);
  for (auto& f : t.frames) {
    f.resize(layout.count());
    for (BrickRange& r : f) {
      std::memcpy(&r.min, bytes.data() + at, sizeof(float));
      std::memcpy(&r.max, bytes.data() + at + sizeof(float), sizeof(float));
      at += 2 * sizeof(float);
      if (!(r.min <= r.max)) return absl::DataLossError(absl::StrCat(name, ": brick range with min above max"));
    }
  }
  return t;
}

std::string BrickRangesKey(const std::string& study_id, const StoredEncoding& encoding) {
  // Named after the encoding's own file: a re-encode has another name, and the store removes
  // an encoding's derived artefacts with it.
  return DerivedKeyOf(study_id, encoding, ".ranges");
}

absl::Status WriteBrickRanges(const Study& decoded, ObjectStore& objects, const std::string& key) {
  BrickRangeTable table;
  table.dims = decoded.dims();
  StudyBrickSource source(decoded, {0, 0});  // ranges come from the voxels alone
  for (int64_t t = 0; t < table.dims.t; ++t) {
    VOXCAST_ASSIGN_OR_RETURN(auto r, source.Ranges(t));
    table.frames.push_back(std::move(r));
  }
  return objects.Put(key, table.Serialize());
}

absl::Status RemoveStaleBrickRanges(ObjectStore& objects, const std::string& study_id, const StoredEncoding& encoding) {
  const std::string keep = BrickRangesKey(study_id, encoding);
  const std::string stem = DerivedKey(study_id, absl::StrCat(StoredCodecName(encoding.codec), "-"));
  VOXCAST_ASSIGN_OR_RETURN(std::vector<ObjectInfo> objs, objects.List(stem));
  for (const ObjectInfo& o : objs) {
    if (o.key != keep && absl::EndsWith(o.key, ".ranges")) VOXCAST_RETURN_IF_ERROR(objects.Delete(o.key));
  }
  return absl::OkStatus();
}

}  // namespace voxcast
