#include "common/codec/esw/hvq.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>

#include "absl/strings/str_cat.h"

namespace voxcast::esw {

absl::StatusOr<HvqFrame> EncodeHvqFrame(const Study& study, int64_t t, const HvqOptions& o) {
  if (t < 0 || t >= study.dims().t) {
    return absl::OutOfRangeError(absl::StrCat("frame ", t, " outside 0..", study.dims().t - 1));
  }
  if (!(o.theta >= 0)) return absl::InvalidArgumentError("theta must be non-negative");
  HvqFrame f;
  f.dims = study.dims();
  f.dims.t = 1;
  const CubeGrid grid(f.dims);
  f.type2.assign(grid.count(), 0);
  f.means.resize(grid.count());
  std::vector<float> l1, l2;  // training vectors of Type 2 cubes
  int64_t i = 0;
  for (int64_t cz = 0; cz < grid.nz; ++cz)
    for (int64_t cy = 0; cy < grid.ny; ++cy)
      for (int64_t cx = 0; cx < grid.nx; ++cx, ++i) {
        const Cube c = ExtractCube(study, t, cx, cy, cz);
        const MeanPyramid p = Decompose(c);
        f.means[i] = p.mean;
        // §3.3: Type 1 when the variance is below the threshold (mean alone).
        if (Variance(c) < o.theta) {
          ++f.type1_cubes;
          continue;
        }
        f.type2[i] = 1;
        ++f.type2_cubes;
        l1.insert(l1.end(), p.level1.begin(), p.level1.end());
        l2.insert(l2.end(), p.level2.begin(), p.level2.end());
      }
  if (f.type2_cubes > 0) {
    auto t1 = TrainCodebook(l1, kCubeVoxels, {.size = o.level1_size, .lbg_iterations = o.lbg_iterations});
    if (!t1.ok()) return t1.status();
    auto t2 = TrainCodebook(l2, kLevel2Size, {.size = o.level2_size, .lbg_iterations = o.lbg_iterations});
    if (!t2.ok()) return t2.status();
    f.level1 = std::move(t1->codebook);
    f.level2 = std::move(t2->codebook);
    f.index1 = std::move(t1->assignment);
    f.index2 = std::move(t2->assignment);
  }
  return f;
}

namespace {

constexpr std::array<uint8_t, kCubeVoxels> kOctant = [] {
  std::array<uint8_t, kCubeVoxels> o{};
  for (int v = 0; v < kCubeVoxels; ++v) o[v] = static_cast<uint8_t>(OctantOf(v));
  return o;
}();

// Writes cube (cx, cy, cz) = mean + level2[octant] + level1 (level1/level2 null: Type 1)
// straight into the frame, cropped at the volume's edge.
template <typename T>
void WriteCube(T* frame, const Dims& d, int64_t cx, int64_t cy, int64_t cz, float mean, const float* r1,
               const float* r2) {
  const int nx = static_cast<int>(std::min<int64_t>(kCubeEdge, d.x - cx * kCubeEdge));
  const int ny = static_cast<int>(std::min<int64_t>(kCubeEdge, d.y - cy * kCubeEdge));
  const int nz = static_cast<int>(std::min<int64_t>(kCubeEdge, d.z - cz * kCubeEdge));
  auto quantize = [](float v) -> T {
    if constexpr (std::is_floating_point_v<T>) {
      return v;
    } else {
      // Clamp first (NaN to the low end), then round to nearest.
      constexpr float kLo = static_cast<float>(std::numeric_limits<T>::lowest());
      constexpr float kHi = static_cast<float>(std::numeric_limits<T>::max());
      if (!(v > kLo)) return std::numeric_limits<T>::lowest();
      if (v >= kHi) return std::numeric_limits<T>::max();
      return static_cast<T>(std::lrint(v));
    }
  };
  T values[kCubeVoxels];
  if (r1) {
    for (int v = 0; v < kCubeVoxels; ++v) values[v] = quantize(mean + r2[kOctant[v]] + r1[v]);
  } else {
    std::fill(values, values + kCubeVoxels, quantize(mean));
  }
  for (int k = 0; k < nz; ++k)
    for (int j = 0; j < ny; ++j) {
      T* row = frame + ((cz * kCubeEdge + k) * d.y + cy * kCubeEdge + j) * d.x + cx * kCubeEdge;
      std::copy(values + (k * kCubeEdge + j) * kCubeEdge, values + (k * kCubeEdge + j) * kCubeEdge + nx, row);
    }
}

template <typename T>
absl::Status DecodeInto(const HvqFrame& f, T* frame) {
  const CubeGrid grid(f.dims);
  size_t next = 0;
  int64_t i = 0;
  for (int64_t cz = 0; cz < grid.nz; ++cz)
    for (int64_t cy = 0; cy < grid.ny; ++cy)
      for (int64_t cx = 0; cx < grid.nx; ++cx, ++i) {
        if (!f.type2[i]) {
          WriteCube<T>(frame, f.dims, cx, cy, cz, f.means[i], nullptr, nullptr);
          continue;
        }
        if (next >= f.index1.size() || f.index1[next] >= static_cast<uint32_t>(f.level1.size()) ||
            f.index2[next] >= static_cast<uint32_t>(f.level2.size())) {
          return absl::DataLossError(absl::StrCat("HVQ frame: cube ", i, " has an index outside its codebook"));
        }
        // Decoding is a sum of table lookups per cube (§3.3).
        WriteCube<T>(frame, f.dims, cx, cy, cz, f.means[i], f.level1[static_cast<int>(f.index1[next])],
                     f.level2[static_cast<int>(f.index2[next])]);
        ++next;
      }
  if (next != f.index1.size()) return absl::DataLossError("HVQ frame: more indices than Type 2 cubes");
  return absl::OkStatus();
}

}  // namespace

absl::Status DecodeHvqFrame(const HvqFrame& f, Study& out, int64_t t) {
  const CubeGrid grid(f.dims);
  if (out.dims().x != f.dims.x || out.dims().y != f.dims.y || out.dims().z != f.dims.z || t < 0 ||
      t >= out.dims().t) {
    return absl::InvalidArgumentError("output study does not match the encoded frame");
  }
  if (static_cast<int64_t>(f.type2.size()) != grid.count() || static_cast<int64_t>(f.means.size()) != grid.count() ||
      f.index1.size() != f.index2.size()) {
    return absl::DataLossError("HVQ frame: cube tables do not match the frame size");
  }
  switch (out.type()) {
    case VoxelType::kU8: return DecodeInto(f, out.Frame<uint8_t>(t).data());
    case VoxelType::kI16: return DecodeInto(f, out.Frame<int16_t>(t).data());
    case VoxelType::kU16: return DecodeInto(f, out.Frame<uint16_t>(t).data());
    case VoxelType::kF32: return DecodeInto(f, out.Frame<float>(t).data());
  }
  return absl::InternalError("unknown voxel type");
}

}  // namespace voxcast::esw
