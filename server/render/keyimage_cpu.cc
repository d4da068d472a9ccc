// CPU KeyImage rendering and composition (thesis §2.2.2); the geometry and sampling rules
// are written down in keyimage_ops.h.
#include <algorithm>
#include <atomic>
#include <cmath>
#include <limits>
#include <thread>

#include "absl/strings/str_cat.h"
#include "server/render/keyimage_ops.h"
#include "server/render/ray_box.h"
#include "server/render/render_backend.h"

namespace voxcast {
namespace {

struct CpuKeyImage {
  int x0 = 0, y0 = 0, w = 0, h = 0;
  double phase_x = 0, phase_y = 0;
  std::array<double, 3> lo, hi;
  std::vector<float> rgba;   // w * h * 4, premultiplied
  std::vector<uint8_t> hit;  // w * h: the pixel's ray passes through the clip box
  bool empty = true;
};

// Trilinear reads of one KeyBlock with its apron, at local index coordinates (the
// KeyBlock's voxel (0, 0, 0) at 0), as the regular renderer reads a brick.
struct BlockSampler {
  const float* v;
  int n[3];  // padded edge lengths
  size_t sy, sz;

  float At(double x, double y, double z) const {
    const double p[3] = {x + kKeyImageApron, y + kKeyImageApron, z + kKeyImageApron};
    int i[3];
    float f[3];
    for (int a = 0; a < 3; ++a) {
      i[a] = std::clamp(static_cast<int>(std::floor(p[a])), 0, n[a] - 2);
      f[a] = static_cast<float>(std::clamp(p[a] - i[a], 0.0, 1.0));
    }
    const float* c = v + i[2] * sz + i[1] * sy + i[0];
    const float c00 = c[0] + f[0] * (c[1] - c[0]);
    const float c10 = c[sy] + f[0] * (c[sy + 1] - c[sy]);
    const float c01 = c[sz] + f[0] * (c[sz + 1] - c[sz]);
    const float c11 = c[sz + sy] + f[0] * (c[sz + sy + 1] - c[sz + sy]);
    const float c0 = c00 + f[1] * (c10 - c00), c1 = c01 + f[1] * (c11 - c01);
    return c0 + f[2] * (c1 - c0);
  }
};

class CpuKeyImageOps final : public KeyImageOps {
 public:
  explicit CpuKeyImageOps(int threads) : threads_(threads > 0 ? threads : std::max(1u, std::thread::hardware_concurrency())) {}

  absl::Status Reset(const KeyImageSetup& setup) override {
    if (!setup.lut) return absl::InvalidArgumentError("KeyImage setup without a transfer table");
    setup_ = setup;
    slots_.clear();
    bytes_ = 0;
    return absl::OkStatus();
  }

  absl::Status RenderKeyImages(const std::vector<KeyImageJob>& jobs) override {
    std::vector<int> seen;
    for (const KeyImageJob& j : jobs) {
      if (j.slot < 0 || j.w <= 0 || j.h <= 0 || !j.voxels || static_cast<int64_t>(j.w) * j.h > (1 << 24)) {
        return absl::InvalidArgumentError(absl::StrCat("KeyImage job for slot ", j.slot, " is malformed"));
      }
      seen.push_back(j.slot);
    }
    std::sort(seen.begin(), seen.end());
    if (std::adjacent_find(seen.begin(), seen.end()) != seen.end()) {
      return absl::InvalidArgumentError("two KeyImage jobs of one call name the same slot");
    }
    for (const KeyImageJob& j : jobs) {
      if (static_cast<size_t>(j.slot) >= slots_.size()) slots_.resize(j.slot + 1);
      if (slots_[j.slot]) bytes_ -= Bytes(*slots_[j.slot]);
      slots_[j.slot] = std::make_unique<CpuKeyImage>();
    }
    // Two passes over all threads: each job's cells and storage, then bands of rows of
    // every job (a few dense KeyBlocks must not leave the other threads idle).
    std::vector<Cells> cells(jobs.size());
    std::atomic<size_t> next{0};
    auto prepare = [&] {
      for (size_t i = next++; i < jobs.size(); i = next++) cells[i] = Prepare(jobs[i], *slots_[jobs[i].slot]);
    };
    RunThreads(std::min<size_t>(threads_, jobs.size()), prepare);
    struct Band {
      size_t job;
      int y0, y1;
    };
    std::vector<Band> bands;
    for (size_t i = 0; i < jobs.size(); ++i) {
      if (!cells[i].any) continue;
      for (int y = 0; y < jobs[i].h; y += kBandRows) bands.push_back({i, y, std::min(jobs[i].h, y + kBandRows)});
    }
    std::vector<uint8_t> any(jobs.size(), 0);
    next = 0;
    auto render = [&] {
      for (size_t i = next++; i < bands.size(); i = next++) {
        const Band& b = bands[i];
        if (RenderRows(jobs[b.job], cells[b.job], b.y0, b.y1, *slots_[jobs[b.job].slot])) any[b.job] = 1;  // racy-benign: only 0 -> 1
      }
    };
    RunThreads(std::min<size_t>(threads_, bands.size()), render);
    for (size_t i = 0; i < jobs.size(); ++i) {
      slots_[jobs[i].slot]->empty = !any[i];
      bytes_ += Bytes(*slots_[jobs[i].slot]);
    }
    return absl::OkStatus();
  }

  bool Empty(int slot) const override {
    return slot >= 0 && static_cast<size_t>(slot) < slots_.size() && slots_[slot] && slots_[slot]->empty;
  }

  void Release(int slot) override {
    if (slot < 0 || static_cast<size_t>(slot) >= slots_.size() || !slots_[slot]) return;
    bytes_ -= Bytes(*slots_[slot]);
    slots_[slot].reset();
  }

  absl::Status Compose(const std::vector<KeyImagePlacement>& placements, RenderImage& out) override {
    for (const KeyImagePlacement& p : placements) {
      if (p.slot < 0 || static_cast<size_t>(p.slot) >= slots_.size() || !slots_[p.slot]) {
        return absl::InvalidArgumentError(absl::StrCat("placement refers to KeyImage slot ", p.slot, ", not rendered"));
      }
    }
    const int height = out.height;
    const int bands = std::min(threads_, height);
    std::atomic<int> next{0};
    auto work = [&] {
      for (int band = next++; band < bands; band = next++) {
        const int y_lo = static_cast<int>(static_cast<int64_t>(height) * band / bands);
        const int y_hi = static_cast<int>(static_cast<int64_t>(height) * (band + 1) / bands);
        for (const KeyImagePlacement& p : placements) ComposeOne(p, *slots_[p.slot], y_lo, y_hi, out);
      }
    };
    RunThreads(bands, work);
    return absl::OkStatus();
  }

  uint64_t resident_bytes() const override { return bytes_; }

 private:
  static uint64_t Bytes(const CpuKeyImage& k) { return k.rgba.size() * sizeof(float) + k.hit.size(); }

  template <typename F>
  static void RunThreads(size_t n, F& work) {
    if (n <= 1) {
      work();
      return;
    }
    std::vector<std::thread> pool;
    for (size_t i = 0; i < n; ++i) pool.emplace_back(work);
    for (auto& t : pool) t.join();
  }

  // Cells of kCell^3 voxels of a KeyBlock with the largest opacity the transfer table gives
  // over every voxel a trilinear sample in the cell reads: a sample at local p reads voxels
  // floor(p) .. floor(p) + 1 per axis, and p in cell c lies in [c C - 0.5, (c + 1) C - 0.5),
  // so the cell's samples read voxels c C - 1 .. (c + 1) C (inside the apron). A sample in a
  // cell the table leaves transparent would be skipped anyway (alpha 0), so skipping the
  // whole cell changes no sample; the gradients of the samples that are taken read further
  // (one voxel more), but only after the sample's alpha has passed.
  static constexpr int kCell = 4;
  struct Cells {
    int n[3];
    std::vector<uint8_t> needed;  // x fastest
    bool any = false;
    // Projection (relative to the local origin's, as the rect) of the box around the needed
    // cells: a ray outside it meets none of them, so its pixel is a hit with nothing in it.
    double u0 = 0, u1 = 0, v0 = 0, v1 = 0;
  };

  Cells CellsOf(const KeyImageJob& j, const BlockSampler& bs) const {
    const KeyImageSetup& s = setup_;
    Cells c;
    for (int a = 0; a < 3; ++a) c.n[a] = (s.block[a] + kCell - 1) / kCell;
    c.needed.assign(static_cast<size_t>(c.n[0]) * c.n[1] * c.n[2], 0);
    const int A = kKeyImageApron;
    int need_lo[3] = {c.n[0], c.n[1], c.n[2]}, need_hi[3] = {-1, -1, -1};
    for (int cz = 0; cz < c.n[2]; ++cz)
      for (int cy = 0; cy < c.n[1]; ++cy)
        for (int cx = 0; cx < c.n[0]; ++cx) {
          const int cc[3] = {cx, cy, cz};
          int lo[3], hi[3];
          for (int a = 0; a < 3; ++a) {
            lo[a] = std::max(0, cc[a] * kCell - 1 + A);
            hi[a] = std::min(bs.n[a] - 1, (cc[a] + 1) * kCell + A);
          }
          float mn = std::numeric_limits<float>::infinity(), mx = -mn;
          for (int z = lo[2]; z <= hi[2]; ++z)
            for (int y = lo[1]; y <= hi[1]; ++y) {
              const float* row = bs.v + z * bs.sz + y * bs.sy;
              for (int x = lo[0]; x <= hi[0]; ++x) {
                mn = std::min(mn, row[x]);
                mx = std::max(mx, row[x]);
              }
            }
          const bool need = s.lut->MaxOpacity(mn, mx) > 0.0f;
          c.needed[(static_cast<size_t>(cz) * c.n[1] + cy) * c.n[0] + cx] = need;
          if (need) {
            for (int a = 0; a < 3; ++a) {
              need_lo[a] = std::min(need_lo[a], cc[a]);
              need_hi[a] = std::max(need_hi[a], cc[a]);
            }
          }
          c.any = c.any || need;
        }
    if (c.any) {
      std::array<double, 3> lo, hi;
      for (int a = 0; a < 3; ++a) {
        lo[a] = std::max(j.clip_lo[a], need_lo[a] * kCell - 0.5);
        hi[a] = std::min(j.clip_hi[a], (need_hi[a] + 1) * kCell - 0.5);
      }
      c.u0 = c.v0 = std::numeric_limits<double>::infinity();
      c.u1 = c.v1 = -c.u0;
      for (int corner = 0; corner < 8; ++corner) {
        const double p[3] = {corner & 1 ? hi[0] : lo[0], corner & 2 ? hi[1] : lo[1], corner & 4 ? hi[2] : lo[2]};
        const double u = s.proj_x[0] * p[0] + s.proj_x[1] * p[1] + s.proj_x[2] * p[2];
        const double v = s.proj_y[0] * p[0] + s.proj_y[1] * p[1] + s.proj_y[2] * p[2];
        c.u0 = std::min(c.u0, u), c.u1 = std::max(c.u1, u);
        c.v0 = std::min(c.v0, v), c.v1 = std::max(c.v1, v);
      }
      const double margin = 1e-6 * (1 + std::max({std::abs(c.u0), std::abs(c.u1), std::abs(c.v0), std::abs(c.v1)}));
      c.u0 -= margin, c.u1 += margin, c.v0 -= margin, c.v1 += margin;
    }
    return c;
  }

  static constexpr int kBandRows = 8;

  // The KeyImage's rect and clip box, its cells, and (unless every cell is transparent, when
  // it stays empty and holds nothing) its zeroed storage.
  Cells Prepare(const KeyImageJob& j, CpuKeyImage& k) const {
    const KeyImageSetup& s = setup_;
    k.x0 = j.x0;
    k.y0 = j.y0;
    k.w = j.w;
    k.h = j.h;
    k.phase_x = j.phase_x;
    k.phase_y = j.phase_y;
    k.lo = j.clip_lo;
    k.hi = j.clip_hi;
    k.empty = true;
    Cells cells = CellsOf(j, Sampler(j));
    if (cells.any) {
      k.rgba.assign(static_cast<size_t>(j.w) * j.h * 4, 0.0f);
      k.hit.assign(static_cast<size_t>(j.w) * j.h, 0);
    }
    return cells;
  }

  BlockSampler Sampler(const KeyImageJob& j) const {
    const int A2 = 2 * kKeyImageApron;
    const auto& b = setup_.block;
    return BlockSampler{j.voxels,
                        {b[0] + A2, b[1] + A2, b[2] + A2},
                        static_cast<size_t>(b[0] + A2),
                        static_cast<size_t>(b[0] + A2) * (b[1] + A2)};
  }

  // Rows y_lo .. y_hi - 1 of a prepared KeyImage; true if any pixel got opacity.
  bool RenderRows(const KeyImageJob& j, const Cells& cells, int y_lo, int y_hi, CpuKeyImage& k) const {
    const KeyImageSetup& s = setup_;
    const RenderRequest& req = s.request;
    const TransferLut& lut = *s.lut;
    const BlockSampler bs = Sampler(j);
    const double step = s.view.step_mm;
    const auto& m = s.view.inv_axes;
    const Vec3d& light = s.light_world;
    const double inv_cell = 1.0 / kCell;
    bool any = false;
    for (int jy = y_lo; jy < y_hi; ++jy)
      for (int ix = 0; ix < j.w; ++ix) {
        const double u = j.x0 + ix + j.phase_x, v = j.y0 + jy + j.phase_y;
        const Vec3d o = {u * s.pixel_x[0] + v * s.pixel_y[0], u * s.pixel_x[1] + v * s.pixel_y[1],
                         u * s.pixel_x[2] + v * s.pixel_y[2]};
        double t0, t1;
        if (!IntersectBox(o, s.dir, j.clip_lo, j.clip_hi, t0, t1)) continue;
        const size_t at = static_cast<size_t>(jy) * j.w + ix;
        k.hit[at] = 1;
        if (u < cells.u0 || u > cells.u1 || v < cells.v0 || v > cells.v1) continue;  // only transparent cells
        // The regular renderer's samples on this pixel's ray at the first place.
        Vec3d go, gd;
        s.view.Ray(j.px0 + ix, j.py0 + jy, req.width, req.height, go, gd);
        double g0, g1;
        if (!IntersectBox(go, gd, s.view.box_lo, s.view.box_hi, g0, g1) || g1 < 0) continue;
        g0 = std::max(g0, 0.0);
        const Vec3d lo_origin = {go[0] - j.origin[0], go[1] - j.origin[1], go[2] - j.origin[2]};
        // Local segment of that ray through the clip box, as sample indices.
        double l0, l1;
        if (!IntersectBox(lo_origin, gd, j.clip_lo, j.clip_hi, l0, l1)) continue;
        const int64_t k_first = std::max<int64_t>(0, SampleAtOrAfter(g0, std::max(l0, g0), step));
        const int64_t k_end = SampleAtOrAfter(g0, std::min(l1, g1), step);
        // Cells along the ray: a transparent one is jumped to its exit, the sample index
        // where the ray leaves it (the same formula the regular renderer uses for its cells).
        auto exit_k = [&](int64_t kk, const int c[3]) {
          double te = std::numeric_limits<double>::infinity();
          for (int a = 0; a < 3; ++a) {
            if (gd[a] > 1e-300) te = std::min(te, ((c[a] + 1) * kCell - 0.5 - lo_origin[a]) / gd[a]);
            else if (gd[a] < -1e-300) te = std::min(te, (c[a] * kCell - 0.5 - lo_origin[a]) / gd[a]);
          }
          return std::min(k_end, std::max(kk + 1, SampleAtOrAfter(g0, te, step)));
        };
        float ar = 0, ag = 0, ab = 0, aa = 0;
        for (int64_t kk = k_first; kk < k_end;) {
          double t = g0 + kk * step;
          int c[3];
          for (int a = 0; a < 3; ++a) {
            const double q = lo_origin[a] + t * gd[a];
            c[a] = std::clamp(static_cast<int>(std::floor((q + 0.5) * inv_cell)), 0, cells.n[a] - 1);
          }
          const int64_t k_cell = exit_k(kk, c);
          if (!cells.needed[(static_cast<size_t>(c[2]) * cells.n[1] + c[1]) * cells.n[0] + c[0]]) {
            kk = k_cell;
            continue;
          }
          bool done = false;
          for (; kk < k_cell; ++kk) {
            t = g0 + kk * step;
            const double p[3] = {lo_origin[0] + t * gd[0], lo_origin[1] + t * gd[1], lo_origin[2] + t * gd[2]};
            const float val = bs.At(p[0], p[1], p[2]);
            const Rgba col = lut.Lookup(val);
            if (!(col.a > 0)) continue;
            const float alpha = col.a;
            float r = col.r, g = col.g, b = col.b;
            if (req.shading) {
              const float gx = (bs.At(p[0] + 1, p[1], p[2]) - bs.At(p[0] - 1, p[1], p[2])) * 0.5f;
              const float gy = (bs.At(p[0], p[1] + 1, p[2]) - bs.At(p[0], p[1] - 1, p[2])) * 0.5f;
              const float gz = (bs.At(p[0], p[1], p[2] + 1) - bs.At(p[0], p[1], p[2] - 1)) * 0.5f;
              ShadeSample(m, gx, gy, gz, light, r, g, b);
            }
            const float wgt = (1 - aa) * alpha;
            ar += wgt * r;
            ag += wgt * g;
            ab += wgt * b;
            aa += wgt;
            if (aa >= req.early_termination) {
              done = true;
              break;
            }
          }
          if (done) break;
        }
        float* px = &k.rgba[at * 4];
        px[0] = ar;
        px[1] = ag;
        px[2] = ab;
        px[3] = aa;
        any = any || aa > 0;
      }
    return any;
  }

  void ComposeOne(const KeyImagePlacement& p, const CpuKeyImage& k, int y_lo, int y_hi, RenderImage& out) const {
    if (k.empty) return;
    const KeyImageSetup& s = setup_;
    const int width = out.width;
    const float ert = static_cast<float>(s.request.early_termination);
    // Final pixels whose local position falls inside the KeyImage's rect.
    const double ox = p.dx + k.x0 + k.phase_x, oy = p.dy + k.y0 + k.phase_y;  // KeyImage pixel (0, 0)
    const int px_lo = std::max(0, static_cast<int>(std::ceil(ox - 1e-9)));
    const int px_hi = std::min(width - 1, static_cast<int>(std::floor(ox + k.w - 1 + 1e-9)));
    const int py_lo = std::max(y_lo, static_cast<int>(std::ceil(oy - 1e-9)));
    const int py_hi = std::min(y_hi - 1, static_cast<int>(std::floor(oy + k.h - 1 + 1e-9)));
    if (px_lo > px_hi || py_lo > py_hi) return;
    // The sub-pixel offset is the same for every pixel of the placement; an offset within
    // 1e-6 pixel of the KeyImage's own rays reads them as they are.
    const double fx0 = px_lo - ox, fy0 = py_lo - oy;
    int i_base = static_cast<int>(std::floor(fx0)), j_base = static_cast<int>(std::floor(fy0));
    float a = static_cast<float>(fx0 - i_base), b = static_cast<float>(fy0 - j_base);
    if (a > 1 - 1e-6f) {
      a = 0;
      ++i_base;
    }
    if (b > 1 - 1e-6f) {
      b = 0;
      ++j_base;
    }
    if (a < 1e-6f) a = 0;
    if (b < 1e-6f) b = 0;
    const float w00 = (1 - a) * (1 - b), w10 = a * (1 - b), w01 = (1 - a) * b, w11 = a * b;
    for (int py = py_lo; py <= py_hi; ++py) {
      const int j = j_base + (py - py_lo);
      const double uy = py - p.dy;
      float* row = &out.rgba[static_cast<size_t>(py) * width * 4];
      for (int px = px_lo; px <= px_hi; ++px) {
        float* dst = row + static_cast<size_t>(px) * 4;
        if (dst[3] >= ert) continue;  // early ray termination during composition
        const int i = i_base + (px - px_lo);
        // Taps: (i, j), (i+1, j), (i, j+1), (i+1, j+1); those outside the rect count as misses.
        const bool in_i1 = i + 1 < k.w, in_j1 = j + 1 < k.h, in_i0 = i >= 0, in_j0 = j >= 0;
        const size_t at = static_cast<size_t>(j) * k.w + i;
        const float h00 = in_i0 && in_j0 && k.hit[at] ? w00 : 0.0f;
        const float h10 = in_i1 && in_j0 && k.hit[at + 1] ? w10 : 0.0f;
        const float h01 = in_i0 && in_j1 && k.hit[at + k.w] ? w01 : 0.0f;
        const float h11 = in_i1 && in_j1 && k.hit[at + k.w + 1] ? w11 : 0.0f;
        const float sum = h00 + h10 + h01 + h11;
        if (!(sum > 1e-6f)) continue;
        // Does this pixel's own ray pass through the block? Interior taps all hit, and then so
        // does the ray (the footprint is convex); test only at the outline.
        if (sum < 0.999999f || h00 == 0 || h10 == 0 || h01 == 0 || h11 == 0) {
          const double ux = px - p.dx;
          const Vec3d o = {ux * s.pixel_x[0] + uy * s.pixel_y[0], ux * s.pixel_x[1] + uy * s.pixel_y[1],
                           ux * s.pixel_x[2] + uy * s.pixel_y[2]};
          double t0, t1;
          if (!IntersectBox(o, s.dir, k.lo, k.hi, t0, t1)) continue;
        }
        const float inv = 1.0f / sum;
        float src[4];
        for (int c = 0; c < 4; ++c) {
          float v = 0;
          if (h00 > 0) v += h00 * k.rgba[at * 4 + c];
          if (h10 > 0) v += h10 * k.rgba[(at + 1) * 4 + c];
          if (h01 > 0) v += h01 * k.rgba[(at + k.w) * 4 + c];
          if (h11 > 0) v += h11 * k.rgba[(at + k.w + 1) * 4 + c];
          src[c] = v * inv;
        }
        const float t = 1 - dst[3];
        dst[0] += t * src[0];
        dst[1] += t * src[1];
        dst[2] += t * src[2];
        dst[3] += t * src[3];
      }
    }
  }

  int threads_;
  KeyImageSetup setup_;
  std::vector<std::unique_ptr<CpuKeyImage>> slots_;
  uint64_t bytes_ = 0;
};

}  // namespace

std::unique_ptr<KeyImageOps> CreateCpuKeyImageOps(int threads) { return std::make_unique<CpuKeyImageOps>(threads); }

}  // namespace voxcast
