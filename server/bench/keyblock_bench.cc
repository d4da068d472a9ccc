#include "server/bench/keyblock_bench.h"

#include <chrono>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <iostream>
#include <vector>

#include <nlohmann/json.hpp>

#include "absl/strings/numbers.h"
#include "absl/strings/str_split.h"
#include "common/base/status_macros.h"
#include "common/codec/keyblock/decoder.h"
#include "common/codec/keyblock/encoder.h"
#include "common/metrics/metrics.h"
#include "common/volume/volume_io.h"

namespace voxcast {
namespace {

using Clock = std::chrono::steady_clock;
double Since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

// A 4-D series from a box of the chest CT: a breathing-like shift along y and z (1.5 and 3
// voxels, period 8 frames) and a contrast wash-in (+300 stored units reaching full strength
// by the last frame) inside a sphere of radius 20 voxels at the box's centre.
absl::StatusOr<Study> ChestSeries(const Study& s, int frames) {
  if (s.type() != VoxelType::kU16) return absl::InvalidArgumentError("the chest series expects u16 voxels");
  const std::array<int64_t, 3> lo = {128, 128, 24}, n = {256, 256, 64};
  VOXCAST_ASSIGN_OR_RETURN(Study out, Study::Create({n[0], n[1], n[2], frames}, s.type()));
  out.bits_stored = s.bits_stored;
  out.spacing = s.spacing;
  out.modality = s.modality;
  out.source_format = "synthetic";
  const auto [vmin, vmax] = s.StoredRange();
  for (int t = 0; t < frames; ++t) {
    out.frame_times_s.push_back(t);
    const double ph = 2 * M_PI * t / 8.0;
    const int64_t dy = std::lrint(1.5 * std::sin(ph)), dz = std::lrint(3 * std::sin(ph));
    const double wash = 300.0 * t / std::max(1, frames - 1);
    auto f = out.Frame<uint16_t>(t);
    for (int64_t z = 0; z < n[2]; ++z)
      for (int64_t y = 0; y < n[1]; ++y)
        for (int64_t x = 0; x < n[0]; ++x) {
          const double v = s.StoredValue(lo[0] + x, std::clamp<int64_t>(lo[1] + y - dy, 0, s.dims().y - 1),
                                         std::clamp<int64_t>(lo[2] + z - dz, 0, s.dims().z - 1), 0);
          const double r2 = (x - 128.0) * (x - 128.0) + (y - 128.0) * (y - 128.0) + (z - 32.0) * (z - 32.0) * 4;
          f[out.Index(x, y, z)] = static_cast<uint16_t>(std::clamp(v + (r2 < 400 ? wash : 0.0), vmin, vmax + 300));
        }
  }
  return out;
}

void Run(const std::string& name, const Study& s, std::array<int, 3> block, const std::vector<double>& dthres) {
  for (double d : dthres) {
    keyblock::KeyBlockOptions o;
    o.block = block;
    o.dthres = d;
    std::string bytes;
    auto st = keyblock::EncodeKeyBlock(s, o, bytes);
    if (!st.ok()) {
      std::cout << nlohmann::json{{"kind", "keyblock"}, {"dataset", name}, {"error", std::string(st.status().message())}}.dump()
                << std::endl;
      continue;
    }
    auto reader = keyblock::KeyBlockReader::Open(esw::MemorySource(bytes, name + ".kbk")).value();
    const auto t0 = Clock::now();
    keyblock::KeyBlockPlayer player(*reader);
    Study decoded = Study::Create(s.dims(), s.type()).value();
    bool ok = true;
    for (int64_t t = 0; t < s.dims().t && ok; ++t) {
      auto f = player.Next();
      if (!f.ok()) {
        ok = false;
        break;
      }
      const auto src = f->FrameBytesView(0);
      std::copy(src.begin(), src.end(), decoded.FrameBytesMutable(t).begin());
    }
    const double decode_s = Since(t0);
    decoded.bits_stored = s.bits_stored;
    nlohmann::json j = {{"kind", "keyblock"},
                        {"dataset", name},
                        {"dthres", d},
                        {"block", block},
                        {"branching", o.branching},
                        {"bytes_in", s.TotalBytes()},
                        {"bytes_out", st->bytes},
                        {"space_savings", st->space_savings},
                        {"blocks", st->blocks},
                        {"keyblocks", st->keyblocks},
                        {"encode_s", st->encode_s},
                        {"encode_mb_s", s.TotalBytes() / 1e6 / st->encode_s},
                        {"decode_s", decode_s},
                        {"peak_resident_keyblocks", player.peak_resident()},
                        {"peak_resident_bytes", player.peak_resident_bytes()},
                        {"render_speedup", nullptr},
                        {"e_a", nullptr},
                        {"e_t", nullptr},
                        {"inter_step_e_a", nullptr},
                        {"inter_step_e_t", nullptr}};
    if (ok) {
      auto e = CompareStudies(s, decoded);
      if (e.ok()) {
        j["psnr_range_db"] = e->total.psnr_range_db;
        j["max_abs_err"] = e->total.max_abs_err;
      }
    } else {
      j["error"] = "playback failed";
    }
    std::cout << j.dump() << std::endl;
  }
}

}  // namespace

int RunKeyBlockBench(const CliArgs& args) {
  std::vector<double> dthres = {0.10, 0.15, 0.20};
  if (args.Has("dthres")) {
    dthres.clear();
    for (absl::string_view p : absl::StrSplit(args.Get("dthres"), ',')) {
      double v;
      if (!absl::SimpleAtod(p, &v)) {
        std::cerr << "voxcast-server: --dthres must be numbers separated by commas\n";
        return 2;
      }
      dthres.push_back(v);
    }
  }
  std::array<int, 3> block = {8, 8, 8};
  if (args.Has("block")) {
    std::vector<std::string> p = absl::StrSplit(args.Get("block"), 'x');
    if (p.size() != 3 || !absl::SimpleAtoi(p[0], &block[0]) || !absl::SimpleAtoi(p[1], &block[1]) ||
        !absl::SimpleAtoi(p[2], &block[2])) {
      std::cerr << "voxcast-server: --block must be XxYxZ\n";
      return 2;
    }
  }
  if (args.Has("input")) {
    auto s = LoadStudy(args.Get("input"));
    if (!s.ok()) {
      std::cerr << "voxcast-server: " << s.status().message() << "\n";
      return 1;
    }
    Run(args.Get("input"), *s, block, dthres);
    return 0;
  }
  const std::string data = "../shared/data";
  if (!std::filesystem::exists(data)) {
    std::cerr << "voxcast-server: bench keyblock needs --input or ../shared/data\n";
    return 1;
  }
  for (const char* name : {"mr_asl4d_philips_3dpcasl", "mr_fmri4d_ge_epi", "mr_epi4d_ge_brain"}) {
    auto s = LoadStudy(data + "/" + name + "/dicom");
    if (s.ok()) Run(name, *s, args.Has("block") ? block : std::array<int, 3>{8, 8, 4}, dthres);
  }
  auto chest = LoadStudy(data + "/ct_chest_lidc0314/dicom");
  if (chest.ok()) {
    auto series = ChestSeries(*chest, 8);
    if (series.ok()) Run("ct_chest_breathing_contrast", *series, args.Has("block") ? block : std::array<int, 3>{16, 16, 16}, dthres);
  }
  return 0;
}

}  // namespace voxcast
