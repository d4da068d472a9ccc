#include "common/codec/container/container.h"

#include <algorithm>
#include <cstring>

#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "common/codec/container/crc32c.h"
#include "common/codec/container/little_endian.h"

namespace voxcast::container {

std::string SerializeHeader(const ContainerFormat& format, uint32_t flags) {
  LeWriter w;
  w.PutBytes(format.magic.data(), format.magic.size());
  w.Put<uint16_t>(format.version_major);
  w.Put<uint16_t>(format.version_minor);
  w.Put<uint32_t>(flags);
  return std::move(w.str());
}

std::string SerializeFooter(const ContainerFormat& format, uint64_t index_offset, uint32_t index_bytes,
                            uint32_t index_crc) {
  LeWriter w;
  w.Put<uint64_t>(index_offset);
  w.Put<uint32_t>(index_bytes);
  w.Put<uint32_t>(index_crc);
  w.PutBytes(format.footer_magic.data(), format.footer_magic.size());
  return std::move(w.str());
}

void AppendIndexAndFooter(const ContainerFormat& format, const std::string& index, std::string& out) {
  const uint64_t index_offset = out.size();
  out += index;
  out += SerializeFooter(format, index_offset, static_cast<uint32_t>(index.size()), Crc32c(index.data(), index.size()));
}

absl::StatusOr<OpenedContainer> OpenContainer(const ByteSource& source, const ContainerFormat& format) {
  const std::string name = source.name();
  const uint64_t size = source.size();
  if (size < kHeaderBytes + kFooterBytes) {
    return absl::DataLossError(
        absl::StrCat(name, ": ", size, " bytes is too short for ", format.article, " ", format.name, " file"));
  }
  uint8_t header[kHeaderBytes];
  VOXCAST_RETURN_IF_ERROR(source.Read(0, kHeaderBytes, header));
  if (!std::equal(format.magic.begin(), format.magic.end(), header)) {
    return absl::DataLossError(absl::StrCat(name, ": not ", format.article, " ", format.name, " file (bad magic)"));
  }
  OpenedContainer c;
  std::memcpy(&c.version_major, header + 8, 2);
  std::memcpy(&c.version_minor, header + 10, 2);
  std::memcpy(&c.flags, header + 12, 4);
  if (c.version_major != format.version_major) {
    return absl::UnimplementedError(absl::StrCat(name, ": ", format.name, " format version ", c.version_major, ".",
                                                 c.version_minor, " (this decoder reads version ", format.version_major,
                                                 ")"));
  }
  if ((c.flags & ~format.known_flags) != 0) {
    return absl::DataLossError(absl::StrCat(name, ": unknown header flags ", c.flags));
  }
  uint8_t footer[kFooterBytes];
  VOXCAST_RETURN_IF_ERROR(source.Read(size - kFooterBytes, kFooterBytes, footer));
  if (!std::equal(format.footer_magic.begin(), format.footer_magic.end(), footer + 16)) {
    return absl::DataLossError(absl::StrCat(name, ": footer missing (file truncated?)"));
  }
  std::memcpy(&c.index_offset, footer, 8);
  std::memcpy(&c.index_bytes, footer + 8, 4);
  std::memcpy(&c.index_crc, footer + 12, 4);
  if (c.index_offset < kHeaderBytes || c.index_offset > size - kFooterBytes ||
      c.index_bytes != size - kFooterBytes - c.index_offset) {
    return absl::DataLossError(absl::StrCat(name, ": footer points at an index outside the file"));
  }
  c.index.resize(c.index_bytes);
  VOXCAST_RETURN_IF_ERROR(source.Read(c.index_offset, c.index_bytes, c.index.data()));
  if (Crc32c(c.index.data(), c.index.size()) != c.index_crc) {
    return absl::DataLossError(absl::StrCat(name, ": index CRC32C mismatch"));
  }
  return c;
}

void SortByOffset(std::vector<PlannedUnit>& units) {
  std::stable_sort(units.begin(), units.end(),
                   [](const PlannedUnit& a, const PlannedUnit& b) { return a.offset < b.offset; });
  units.erase(std::unique(units.begin(), units.end(),
                          [](const PlannedUnit& a, const PlannedUnit& b) {
                            return a.offset == b.offset && a.bytes == b.bytes;
                          }),
              units.end());
}

std::vector<PlannedUnit> LayoutUnits(uint64_t file_bytes, const OpenedContainer& opened, const UnitRef& metadata) {
  std::vector<PlannedUnit> units = {
      {0, static_cast<uint32_t>(kHeaderBytes), 0, "header"},
      PlanUnit(metadata, "metadata"),
      {opened.index_offset, opened.index_bytes, opened.index_crc, "index"},
      {file_bytes - kFooterBytes, static_cast<uint32_t>(kFooterBytes), 0, "footer"},
  };
  SortByOffset(units);
  return units;
}

}  // namespace voxcast::container
