// Regenerates tests/fuzz/corpus/volume: small valid files of every format LoadStudy reads,
// each prefixed with the extension byte volume_fuzzer.cc expects, plus truncated and
// byte-flipped variants of each (the corrupt inputs every decoder must refuse cleanly).
//   build/make_volume_seeds tests/fuzz/corpus/volume
#include <cstdio>
#include <cstring>
#include <fstream>
#include <iterator>
#include <random>
#include <string>
#include <vector>

#include <zlib.h>

#include "absl/strings/str_cat.h"
#include "common/volume/nrrd.h"
#include "tests/testing/dicom_writer.h"

namespace {

std::string Slurp(const std::string& p) {
  std::ifstream f(p, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(f), {});
}

void Emit(const std::string& dir, const std::string& name, char ext_index, const std::string& body) {
  std::ofstream(dir + "/" + name, std::ios::binary) << ext_index << body;
}

// The seed plus corrupt variants: truncated at 1/4, 1/2, 3/4 and one byte short; single
// bytes flipped in the header region and in the data region.
void EmitFamily(const std::string& dir, const std::string& name, char ext_index, const std::string& body) {
  Emit(dir, name + "_seed", ext_index, body);
  for (int q = 1; q <= 3; ++q) Emit(dir, absl::StrCat(name, "_trunc", q, "of4"), ext_index, body.substr(0, body.size() * q / 4));
  Emit(dir, name + "_trunc_last", ext_index, body.substr(0, body.size() - 1));
  std::mt19937 rng(static_cast<unsigned>(std::hash<std::string>()(name)));
  for (int k = 0; k < 4; ++k) {
    std::string b = body;
    const size_t at = k < 2 ? rng() % std::min<size_t>(b.size(), 400) : rng() % b.size();
    b[at] = static_cast<char>(b[at] ^ (1 << (rng() % 8)) ^ 0x80);
    Emit(dir, absl::StrCat(name, "_flip", k), ext_index, b);
  }
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 2) {
    std::fprintf(stderr, "usage: make_volume_seeds DIR\n");
    return 2;
  }
  const std::string dir = argv[1];
  const std::string tmp = dir + "/.tmp_seed";
  // Extension indices follow kExtensions in volume_fuzzer.cc.
  enum : char { kNrrd = 0, kNii = 1, kNiiGz = 2, kMha = 3, kDcm = 4, kNpy = 5 };

  auto study = voxcast::Study::Create(voxcast::Dims{5, 3, 2, 2}, voxcast::VoxelType::kI16);
  for (int t = 0; t < 2; ++t) {
    auto f = study->Frame<int16_t>(t);
    for (size_t i = 0; i < f.size(); ++i) f[i] = static_cast<int16_t>(i * 97 - 800 + t);
  }
  study->frame_times_s = {0, 2};
  (void)voxcast::WriteNrrd(*study, tmp);
  EmitFamily(dir, "nrrd_raw", kNrrd, Slurp(tmp));
  (void)voxcast::WriteNrrd(*study, tmp, {.gzip = true});
  EmitFamily(dir, "nrrd_gzip", kNrrd, Slurp(tmp));

  // MetaImage, single file.
  std::string mha = "ObjectType = Image\nNDims = 3\nDimSize = 4 2 2\nElementType = MET_USHORT\n"
                    "ElementSpacing = 0.5 0.5 2\nOffset = 1 2 3\nElementDataFile = LOCAL\n";
  for (int i = 0; i < 16; ++i) mha += std::string{static_cast<char>(i * 13), static_cast<char>(i)};
  EmitFamily(dir, "mha", kMha, mha);

  // NIfTI-1 single file: 348-byte header, 4 bytes extension flag, int16 data.
  {
    std::string h(352, '\0');
    auto put32 = [&](size_t at, int32_t v) { std::memcpy(&h[at], &v, 4); };
    auto put16 = [&](size_t at, int16_t v) { std::memcpy(&h[at], &v, 2); };
    auto putf = [&](size_t at, float v) { std::memcpy(&h[at], &v, 4); };
    put32(0, 348);
    const int16_t dim[8] = {3, 4, 3, 2, 1, 1, 1, 1};
    for (int i = 0; i < 8; ++i) put16(40 + 2 * i, dim[i]);
    put16(70, 4);   // datatype int16
    put16(72, 16);  // bitpix
    const float pixdim[8] = {1, 0.8f, 0.8f, 2.5f, 1, 1, 1, 1};
    for (int i = 0; i < 8; ++i) putf(76 + 4 * i, pixdim[i]);
    putf(108, 352);  // vox_offset
    putf(112, 1);    // scl_slope
    put16(254, 1);   // sform_code
    const float srow[12] = {-0.8f, 0, 0, 10, 0, 0.8f, 0, -20, 0, 0, 2.5f, 5};
    for (int i = 0; i < 12; ++i) putf(280 + 4 * i, srow[i]);
    std::memcpy(&h[344], "n+1\0", 4);
    std::string nii = h;
    for (int i = 0; i < 24; ++i) nii += std::string{static_cast<char>(i * 7), static_cast<char>(-(i % 3))};
    EmitFamily(dir, "nii", kNii, nii);
    // Gzip the same file for the .nii.gz path.
    z_stream zs{};
    deflateInit2(&zs, 6, Z_DEFLATED, 15 + 16, 8, Z_DEFAULT_STRATEGY);
    std::string gz(compressBound(nii.size()) + 64, '\0');
    zs.next_in = reinterpret_cast<Bytef*>(nii.data());
    zs.avail_in = nii.size();
    zs.next_out = reinterpret_cast<Bytef*>(gz.data());
    zs.avail_out = gz.size();
    deflate(&zs, Z_FINISH);
    gz.resize(zs.total_out);
    deflateEnd(&zs);
    EmitFamily(dir, "niigz", kNiiGz, gz);
  }

  // NumPy.
  {
    std::string header = "{'descr': '<u2', 'fortran_order': False, 'shape': (2, 3, 4), }";
    while ((10 + header.size() + 1) % 64) header += ' ';
    header += '\n';
    std::string npy = "\x93NUMPY\x01";
    npy += '\0';
    npy += static_cast<char>(header.size() & 0xff);
    npy += static_cast<char>(header.size() >> 8);
    npy += header;
    for (int i = 0; i < 24; ++i) npy += std::string{static_cast<char>(i * 11), static_cast<char>(i / 5)};
    EmitFamily(dir, "npy", kNpy, npy);
  }

  // DICOM: uncompressed, JPEG-LS, RLE, JPEG lossless, JPEG 2000.
  using voxcast::testing::TransferSyntax;
  const std::pair<const char*, TransferSyntax> syntaxes[] = {
      {"dcm_explicit", TransferSyntax::kExplicitLE}, {"dcm_implicit", TransferSyntax::kImplicitLE},
      {"dcm_jpegls", TransferSyntax::kJpegLsLossless}, {"dcm_rle", TransferSyntax::kRle},
      {"dcm_jpeg", TransferSyntax::kJpegLossless}, {"dcm_j2k", TransferSyntax::kJpeg2000Lossless}};
  for (const auto& [name, syntax] : syntaxes) {
    voxcast::testing::SyntheticSlice s;
    s.rows = 8;
    s.cols = 8;
    s.bits_stored = 12;
    s.syntax = syntax;
    s.pixels.resize(64);
    for (int i = 0; i < 64; ++i) s.pixels[i] = (i * 37) % 4096;
    if (!voxcast::testing::WriteDicomSlice(s, tmp).ok()) return 1;
    EmitFamily(dir, name, kDcm, Slurp(tmp));
  }
  std::remove(tmp.c_str());
  return 0;
}
