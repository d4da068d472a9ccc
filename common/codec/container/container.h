// The container both file formats (ESW, docs/formats/esw.md; KeyBlock,
// docs/formats/keyblock.md) are written in (docs/formats/container.md):
//
//   header (16 B) | units ... | index | footer (24 B)
//
//   header: magic (8 B), u16 version major, u16 version minor, u32 flags
//   footer: u64 index offset, u32 index bytes, u32 CRC-32C of the index, footer magic (8 B)
//
// The footer's magic comes last, so a reader seeks to the end, finds the index, and from
// the index every unit (unit.h), each checked by its own CRC-32C. A format is its magics,
// its version and the flags it knows; everything in between is the format's own.
#ifndef VOXCAST_COMMON_CODEC_CONTAINER_CONTAINER_H_
#define VOXCAST_COMMON_CODEC_CONTAINER_CONTAINER_H_

#include <array>
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/string_view.h"
#include "common/base/status_macros.h"
#include "common/codec/container/byte_source.h"
#include "common/codec/container/unit.h"

namespace voxcast::container {

inline constexpr size_t kHeaderBytes = 16;
inline constexpr size_t kFooterBytes = 24;

// What tells one format's files from another's.
struct ContainerFormat {
  std::array<uint8_t, 8> magic;         // first 8 bytes of the file
  std::array<uint8_t, 8> footer_magic;  // last 8 bytes of the file
  uint16_t version_major = 1;           // a reader refuses another major version
  uint16_t version_minor = 0;           // written; readers ignore it
  uint32_t known_flags = 0;             // header flag bits the format defines
  const char* name = "";                // in messages: "ESW", "KeyBlock"
  const char* article = "a";            // "an ESW file", "a KeyBlock file"
};

std::string SerializeHeader(const ContainerFormat& format, uint32_t flags);
std::string SerializeFooter(const ContainerFormat& format, uint64_t index_offset, uint32_t index_bytes,
                            uint32_t index_crc);
// Appends `index` and the footer that points at it to `out` (how every file ends).
void AppendIndexAndFooter(const ContainerFormat& format, const std::string& index, std::string& out);

// What opening a file found: the header's fields and the index (CRC-checked, not parsed).
struct OpenedContainer {
  uint16_t version_major = 0, version_minor = 0;
  uint32_t flags = 0;  // the header's
  uint64_t index_offset = 0;
  uint32_t index_bytes = 0;
  uint32_t index_crc = 0;
  std::string index;  // its bytes
  // Header, footer and index: what opening read.
  uint64_t bytes_read() const { return kHeaderBytes + kFooterBytes + index_bytes; }
};

// Reads and checks the header (magic, major version, flags), the footer (magic, an index
// that lies between the header and the footer and ends at the footer) and the index's
// CRC-32C. Errors name the source: DataLoss for a short file, a bad magic, unknown flags, a
// missing footer, an index outside the file or a CRC mismatch; Unimplemented for another
// major version.
absl::StatusOr<OpenedContainer> OpenContainer(const ByteSource& source, const ContainerFormat& format);

// The index of `opened` parsed by `parse` (a format's ParseIndex: the index bytes and the
// size of a file that ends, footer included, where the units end, i.e. at the index), its
// error a DataLoss naming `source`.
template <typename Parse>
auto ParseIndexOf(const OpenedContainer& opened, const ByteSource& source, Parse parse)
    -> decltype(parse(absl::string_view(), uint64_t{})) {
  auto index = parse(opened.index, opened.index_offset + kFooterBytes);
  if (!index.ok()) return absl::DataLossError(absl::StrCat(source.name(), ": ", index.status().message()));
  return index;
}

// Header, metadata unit, index and footer of a file of `file_bytes` opened as `opened`:
// what a reader's Open reads, in file order.
std::vector<PlannedUnit> LayoutUnits(uint64_t file_bytes, const OpenedContainer& opened, const UnitRef& metadata);

// LayoutUnits of `source`, opened as `format` and its index parsed by `parse` (whose result
// has a `metadata` UnitRef): what a format's reader Open reads, found as Open finds it.
template <typename Parse>
absl::StatusOr<std::vector<PlannedUnit>> PlanLayout(const ByteSource& source, const ContainerFormat& format,
                                                    Parse parse) {
  VOXCAST_ASSIGN_OR_RETURN(OpenedContainer opened, OpenContainer(source, format));
  VOXCAST_ASSIGN_OR_RETURN(auto index, ParseIndexOf(opened, source, parse));
  return LayoutUnits(source.size(), opened, index.metadata);
}

}  // namespace voxcast::container

#endif  // VOXCAST_COMMON_CODEC_CONTAINER_CONTAINER_H_
