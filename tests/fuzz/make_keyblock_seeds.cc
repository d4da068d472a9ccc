// Writes seed inputs for keyblock_fuzzer: small KeyBlock files (u16 4-D with repeated frames,
// i16 with negative values, u8, several groups of frames) and corrupt variants (truncated,
// bit flips in the header, index, a chunk and a table).
//   make_keyblock_seeds DIR
#include <cmath>
#include <cstdio>
#include <fstream>
#include <random>
#include <string>

#include "common/codec/keyblock/encoder.h"

namespace {

using namespace voxcast;

template <typename T>
Study Phantom(Dims d, VoxelType type, double lo, double hi, uint32_t seed) {
  Study s = Study::Create(d, type).value();
  s.bits_stored = static_cast<int>(8 * VoxelSize(type));
  std::mt19937 rng(seed);
  std::normal_distribution<double> n(0, (hi - lo) * 0.01);
  for (int64_t t = 0; t < d.t; ++t) {
    auto f = s.Frame<T>(t);
    for (int64_t z = 0; z < d.z; ++z)
      for (int64_t y = 0; y < d.y; ++y)
        for (int64_t x = 0; x < d.x; ++x) {
          const double v = lo + (hi - lo) * (0.5 + 0.5 * std::sin((x + (t % 2)) * 0.5) * std::cos(y * 0.4 + z * 0.3)) + n(rng);
          f[s.Index(x, y, z)] = static_cast<T>(std::clamp(std::round(v), lo, hi));
        }
  }
  return s;
}

void Write(const std::string& dir, const std::string& name, const std::string& bytes, int& count) {
  std::ofstream(dir + "/" + name, std::ios::binary).write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  ++count;
}

void Family(const std::string& dir, const std::string& name, const std::string& b, int& count) {
  Write(dir, name + "_seed", b, count);
  Write(dir, name + "_cut_half", b.substr(0, b.size() / 2), count);
  Write(dir, name + "_cut_last", b.substr(0, b.size() - 1), count);
  for (size_t at : {size_t{9}, size_t{20}, b.size() / 3, b.size() - 30}) {
    std::string x = b;
    x[at] ^= 0x24;
    Write(dir, name + "_flip_" + std::to_string(at), x, count);
  }
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: make_keyblock_seeds DIR\n");
    return 2;
  }
  const std::string dir = argv[1];
  int count = 0;
  std::string out;
  keyblock::EncodeKeyBlock(Phantom<uint16_t>({19, 13, 7, 3}, VoxelType::kU16, 0, 4095, 1), {.block = {8, 8, 4}}, out)
      .value();
  Family(dir, "u16_19x13x7x3", out, count);
  keyblock::EncodeKeyBlock(Phantom<int16_t>({17, 9, 6, 2}, VoxelType::kI16, -1024, 1500, 2),
                           {.block = {4, 4, 4}, .dthres = 0.1}, out)
      .value();
  Family(dir, "i16_17x9x6x2", out, count);
  keyblock::EncodeKeyBlock(Phantom<uint8_t>({10, 11, 5, 4}, VoxelType::kU8, 0, 255, 3),
                           {.block = {5, 5, 5}, .dthres = 0.2, .gof = 2}, out)
      .value();
  Family(dir, "u8_10x11x5x4_gof2", out, count);
  std::printf("%d files in %s\n", count, dir.c_str());
  return 0;
}
