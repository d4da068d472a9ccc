// Regenerates tests/fuzz/corpus/esw: small ESW files from EncodeEsw (12-bit uint16 with
// dimensions that are no multiple of 4, int16 with negative values, uint8, 4-D series with
// motion and a key frame every 2 or 4 frames, zstd on and off, residual stages with compact
// means, a max-error bound of 0) and corrupt variants: truncated (one byte short, and cut in
// the middle with the index and footer moved up), a header bit flipped, and single bits
// flipped in the index, a codebook unit and a brick unit with the CRC32C fixed up afterwards,
// so that the parsers behind the checksums are reached. A few index edits (zstd flag toggled,
// frac_bits, mean_offset, clamp range, window, reference frame) go through SerializeIndex too.
//   build/make_esw_seeds tests/fuzz/corpus/esw
// Inputs the fuzzer found (crash-*, ...) live in the same directory; this tool leaves them.
#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <functional>
#include <limits>
#include <random>
#include <string>

#include "absl/strings/str_cat.h"
#include "common/codec/container/byte_source.h"
#include "common/codec/container/container.h"
#include "common/codec/container/crc32c.h"
#include "common/codec/container/unit.h"
#include "common/codec/esw/decoder.h"
#include "common/codec/esw/encoder.h"
#include "common/codec/esw/format.h"

namespace {

using voxcast::Dims;
using voxcast::Study;
using voxcast::VoxelType;
namespace esw = voxcast::esw;
namespace container = voxcast::container;

// Smooth blob plus a ripple plus seeded noise in [lo, hi]; frame t is shifted by t * step.
template <typename T>
Study Phantom(Dims d, VoxelType type, int bits, double lo, double hi, uint32_t seed,
              std::array<int, 3> step = {0, 0, 0}) {
  Study s = Study::Create(d, type).value();
  s.bits_stored = bits;
  s.frame_times_s.clear();
  for (int64_t t = 0; t < d.t; ++t) s.frame_times_s.push_back(0.5 * static_cast<double>(t));
  std::mt19937 rng(seed);
  std::normal_distribution<double> noise(0, (hi - lo) / 200);
  for (int64_t t = 0; t < d.t; ++t) {
    auto f = s.Frame<T>(t);
    for (int64_t z = 0; z < d.z; ++z)
      for (int64_t y = 0; y < d.y; ++y)
        for (int64_t x = 0; x < d.x; ++x) {
          const double px = x - step[0] * t, py = y - step[1] * t, pz = z - step[2] * t;
          const double r2 = (px - d.x * 0.4) * (px - d.x * 0.4) +
                            (py - d.y * 0.5) * (py - d.y * 0.5) +
                            (pz - d.z * 0.5) * (pz - d.z * 0.5);
          const double blob = std::exp(-r2 / (0.05 * d.x * d.x));
          const double ripple = 0.5 + 0.5 * std::sin(px * 0.35) * std::cos(py * 0.27 + pz * 0.2);
          const double v = lo + (hi - lo) * (0.7 * blob + 0.3 * ripple) + noise(rng);
          f[s.Index(x, y, z)] = static_cast<T>(std::clamp(std::round(v), lo, hi));
        }
  }
  return s;
}

class Corpus {
 public:
  explicit Corpus(std::string dir) : dir_(std::move(dir)) {}
  int files() const { return files_; }

  void Emit(const std::string& name, const std::string& bytes) {
    if (bytes.size() >= 20000) {
      std::fprintf(stderr, "%s: %zu bytes, over the corpus's 20 KB per file\n", name.c_str(),
                   bytes.size());
      std::exit(1);
    }
    std::ofstream(dir_ + "/" + name, std::ios::binary) << bytes;
    ++files_;
  }

 private:
  std::string dir_;
  int files_ = 0;
};

// A good file taken apart: everything before the index, and the index itself.
struct Parts {
  std::string body;  // header, metadata and every unit
  esw::EswIndex index;
};

Parts Split(const std::string& file) {
  uint64_t index_offset;
  std::memcpy(&index_offset, file.data() + file.size() - container::kFooterBytes, 8);
  auto r = esw::EswReader::Open(container::MemorySource(file, "seed.esw"));
  if (!r.ok()) {
    std::fprintf(stderr, "a freshly encoded file does not open: %s\n",
                 r.status().ToString().c_str());
    std::exit(1);
  }
  return {file.substr(0, index_offset), (*r)->index()};
}

// `body` followed by `index` and a footer that points at it, with the index's CRC.
std::string Join(const std::string& body, const esw::EswIndex& index) {
  const std::string ix = esw::SerializeIndex(index);
  return body + ix +
         container::SerializeFooter(esw::kEswFormat, body.size(), static_cast<uint32_t>(ix.size()),
                                    container::Crc32c(ix.data(), ix.size()));
}

// Flips one bit of the unit `unit` picks and fixes its CRC32C in the index.
std::string FlipUnit(const Parts& good, const std::function<container::UnitRef&(esw::EswIndex&)>& unit,
                     std::mt19937& rng) {
  Parts p = good;
  container::UnitRef& ref = unit(p.index);
  const size_t at = ref.offset + rng() % ref.stored_bytes;
  p.body[at] = static_cast<char>(p.body[at] ^ (1 << (rng() % 8)));
  ref.crc32c = container::Crc32c(p.body.data() + ref.offset, ref.stored_bytes);
  return Join(p.body, p.index);
}

// The seed and its corrupt variants; `all` false: only the unit flips.
void EmitFamily(Corpus& c, const std::string& name, const std::string& file, bool all = true) {
  const Parts good = Split(file);
  if (Join(good.body, good.index) != file) {
    std::fprintf(stderr, "%s: SerializeIndex(ParseIndex(x)) != x\n", name.c_str());
    std::exit(1);
  }
  std::mt19937 rng(static_cast<unsigned>(std::hash<std::string>()(name)));
  c.Emit(name + "_seed", file);
  if (all) {
    c.Emit(name + "_trunc_last", file.substr(0, file.size() - 1));
    // Units cut off in the middle; the index (now pointing past the end) and footer moved up.
    c.Emit(name + "_cut_body", Join(good.body.substr(0, good.body.size() / 2), good.index));
    {
      std::string b = file;
      const size_t at = 8 + rng() % (container::kHeaderBytes - 8);  // version and flags
      b[at] = static_cast<char>(b[at] ^ (1 << (rng() % 8)));
      c.Emit(name + "_flip_header", b);
    }
    {
      // One bit of the index (its first 128 bytes: the study fields and the first frame's
      // coding), the index CRC in the footer fixed up.
      std::string ix = esw::SerializeIndex(good.index);
      const size_t at = rng() % std::min<size_t>(ix.size(), 128);
      ix[at] = static_cast<char>(ix[at] ^ (1 << (rng() % 8)));
      c.Emit(name + "_flip_index",
             good.body + ix +
                 container::SerializeFooter(esw::kEswFormat, good.body.size(), static_cast<uint32_t>(ix.size()),
                                            container::Crc32c(ix.data(), ix.size())));
    }
  }
  const int64_t last = static_cast<int64_t>(good.index.frames.size()) - 1;
  c.Emit(
      name + "_flip_codebooks",
      FlipUnit(
          good, [&](esw::EswIndex& x) -> container::UnitRef& { return x.frames[last].codebooks; }, rng));
  c.Emit(name + "_flip_brick",
         FlipUnit(
             good,
             [&](esw::EswIndex& x) -> container::UnitRef& {
               return x.frames[last].bricks[rng() % x.frames[last].bricks.size()];
             },
             rng));
}

// Edits of the parsed index written back with a valid CRC: some the parser must refuse,
// some it accepts and the decoder must survive.
void EmitIndexEdits(Corpus& c, const std::string& name, const std::string& file) {
  const Parts good = Split(file);
  const int64_t last = static_cast<int64_t>(good.index.frames.size()) - 1;
  auto edit = [&](const std::string& what, const std::function<void(esw::EswIndex&)>& f) {
    esw::EswIndex ix = good.index;
    f(ix);
    std::string body = good.body;
    if ((ix.flags ^ good.index.flags) & esw::kFlagZstd)
      body[12] = static_cast<char>(body[12] ^ esw::kFlagZstd);
    c.Emit(absl::StrCat(name, "_edit_", what), Join(body, ix));
  };
  edit("toggle_zstd", [](esw::EswIndex& x) { x.flags ^= esw::kFlagZstd; });
  edit("frac_bits", [&](esw::EswIndex& x) { x.frames[last].frac_bits = 24; });
  edit("mean_offset", [&](esw::EswIndex& x) {
    x.frames[last].mean_offset = std::numeric_limits<int32_t>::max() - 100;
  });
  edit("clamp_inverted", [](esw::EswIndex& x) { std::swap(x.clamp_lo, x.clamp_hi); });
  edit("window0", [](esw::EswIndex& x) { x.frames[1].window = 0; });  // frame 1 is predicted
  edit("forward_reference",
       [&](esw::EswIndex& x) { x.frames[1].reference = static_cast<int32_t>(last); });
}

std::string Encode(const Study& s, const esw::EswOptions& o) {
  std::string out;
  auto st = esw::EncodeEsw(s, o, out);
  if (!st.ok()) {
    std::fprintf(stderr, "EncodeEsw: %s\n", st.status().ToString().c_str());
    std::exit(1);
  }
  return out;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: make_esw_seeds DIR\n");
    return 2;
  }
  Corpus c(argv[1]);
  esw::EswOptions small;
  small.codebook_bits = 8;
  small.theta1 = 50;
  // The thesis's scheme, as the corpus was written before the encoder's default error bound
  // (issue 20); the maxerr families below hold bounded files with corrected cubes.
  small.max_error_of_range = 0;

  const Study u16 = Phantom<uint16_t>({19, 13, 7, 1}, VoxelType::kU16, 12, 0, 4095, 1);
  EmitFamily(c, "u16_19x13x7_zstd", Encode(u16, small));
  esw::EswOptions raw = small;
  raw.zstd = false;
  EmitFamily(c, "u16_19x13x7_raw", Encode(u16, raw));

  const Study i16 = Phantom<int16_t>({17, 9, 6, 1}, VoxelType::kI16, 16, -1024, 1500, 2);
  EmitFamily(c, "i16_17x9x6_raw", Encode(i16, raw));

  const Study u8 = Phantom<uint8_t>({10, 11, 5, 1}, VoxelType::kU8, 8, 0, 255, 3);
  EmitFamily(c, "u8_10x11x5_zstd", Encode(u8, small));

  // 4-D: three frames moving one voxel in x and one in z per frame, key frame every 2.
  const Study series =
      Phantom<uint16_t>({14, 10, 9, 3}, VoxelType::kU16, 12, 0, 4095, 4, {1, 0, 1});
  esw::EswOptions motion = raw;
  motion.gop = 2;
  motion.theta2 = 100;
  const std::string series_raw = Encode(series, motion);
  EmitFamily(c, "u16_14x10x9x3_gop2_raw", series_raw);
  EmitIndexEdits(c, "u16_14x10x9x3_gop2_raw", series_raw);
  motion.zstd = true;
  c.Emit("u16_14x10x9x3_gop2_zstd_seed", Encode(series, motion));
  // Key frame then two predicted frames, so the last frame's reference is itself predicted.
  const Study i16_series =
      Phantom<int16_t>({13, 11, 10, 3}, VoxelType::kI16, 16, -1024, 1500, 5, {-1, 1, 0});
  motion.zstd = false;
  motion.gop = 4;
  EmitFamily(c, "i16_13x11x10x3_gop4_raw", Encode(i16_series, motion));
  const Study u8_series = Phantom<uint8_t>({9, 9, 9, 2}, VoxelType::kU8, 8, 0, 255, 6, {0, 1, 1});
  motion.zstd = true;
  c.Emit("u8_9x9x9x2_zstd_seed", Encode(u8_series, motion));

  esw::EswOptions stages = raw;
  stages.stages = 2;
  stages.compact = true;
  EmitFamily(c, "u16_19x13x7_stages2_compact_raw", Encode(u16, stages), /*all=*/false);

  esw::EswOptions exact = raw;
  exact.max_error = 0;
  EmitFamily(c, "i16_17x9x6_maxerr0_raw", Encode(i16, exact), /*all=*/false);

  // One codebook unit shared by a key frame and the frames it predicts; corrected cubes.
  esw::EswOptions shared = raw;
  shared.gop = 3;
  shared.share_codebooks = true;
  shared.theta2 = 100;
  EmitFamily(c, "u16_14x10x9x3_shared_raw", Encode(series, shared), /*all=*/false);
  esw::EswOptions bounded = raw;
  bounded.max_error = 20;
  EmitFamily(c, "u16_19x13x7_maxerr20_raw", Encode(u16, bounded), /*all=*/false);

  std::printf("%d files in %s\n", c.files(), argv[1]);
  return 0;
}
