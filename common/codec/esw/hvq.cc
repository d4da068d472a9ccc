#include "common/codec/esw/hvq.h"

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
  size_t next = 0;
  int64_t i = 0;
  for (int64_t cz = 0; cz < grid.nz; ++cz)
    for (int64_t cy = 0; cy < grid.ny; ++cy)
      for (int64_t cx = 0; cx < grid.nx; ++cx, ++i) {
        Cube c;
        if (!f.type2[i]) {
          c.fill(f.means[i]);
        } else {
          if (next >= f.index1.size() || f.index1[next] >= static_cast<uint32_t>(f.level1.size()) ||
              f.index2[next] >= static_cast<uint32_t>(f.level2.size())) {
            return absl::DataLossError(absl::StrCat("HVQ frame: cube ", i, " has an index outside its codebook"));
          }
          // Decoding is a sum of table lookups per cube (§3.3).
          const float* r1 = f.level1[static_cast<int>(f.index1[next])];
          const float* r2 = f.level2[static_cast<int>(f.index2[next])];
          for (int v = 0; v < kCubeVoxels; ++v) c[v] = f.means[i] + r2[OctantOf(v)] + r1[v];
          ++next;
        }
        StoreCube(c, cx, cy, cz, t, out);
      }
  if (next != f.index1.size()) return absl::DataLossError("HVQ frame: more indices than Type 2 cubes");
  return absl::OkStatus();
}

}  // namespace voxcast::esw
