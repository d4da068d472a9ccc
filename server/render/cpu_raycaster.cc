#include "server/render/cpu_raycaster.h"

#include <algorithm>
#include <array>
#include <atomic>
#include <chrono>
#include <cmath>
#include <functional>
#include <limits>
#include <memory>
#include <mutex>
#include <thread>

#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "server/render/ray_box.h"
#include "server/render/ray_jitter.h"
#include "server/render/view.h"

namespace voxcast {
namespace {

// A decoded brick as the rays read it: its samples (apron included) and its cells' ranges.
struct LoadedBrick {
  const float* samples = nullptr;
  const BrickRange* cells = nullptr;  // kCellsPerBrick3
};

// The bricks of one frame as the rays see them. A brick is decoded the first time anything
// asks for it (Get): before the rays for DVR and for skipping off (every needed brick, in
// parallel), during them for MIP and MinIP with skipping on, where most bricks are never
// asked for. Get is thread-safe; what it returns stays valid for the render.
struct BrickStore {
  const BrickLayout* layout;
  std::vector<uint8_t> needed;           // the plan's: inside the crop box, visible, in view
  std::vector<BrickRange> ranges;
  std::vector<uint8_t> cell_needed;      // DVR: per brick * kCellsPerBrick3, 0 = transparent
  int64_t nb[3];
  // Decodes brick i (or finds it cached) into `out`; called once per brick, under its lock.
  std::function<absl::Status(int64_t, LoadedBrick&)> load;

  void Init(int64_t count) {
    slots = std::make_unique<std::atomic<const LoadedBrick*>[]>(count);
    for (int64_t i = 0; i < count; ++i) slots[i].store(nullptr, std::memory_order_relaxed);
    storage.assign(count, LoadedBrick{});
  }

  // Brick i, decoding it on first use; null after a failed load (error() says why).
  const LoadedBrick* Get(int64_t i) {
    const LoadedBrick* p = slots[i].load(std::memory_order_acquire);
    return p ? p : LoadSlow(i);
  }
  // Whether brick i was asked for in this render (only after the rays are done).
  bool used(int64_t i) const { return slots[i].load(std::memory_order_relaxed) != nullptr; }
  absl::Status error() {
    std::lock_guard<std::mutex> lock(error_mu);
    return first_error;
  }

 private:
  static constexpr int kStripes = 64;
  std::unique_ptr<std::atomic<const LoadedBrick*>[]> slots;
  std::vector<LoadedBrick> storage;  // slots point here: sized once, never moves
  std::array<std::mutex, kStripes> mu;
  std::atomic<bool> failed{false};
  std::mutex error_mu;
  absl::Status first_error;

  const LoadedBrick* LoadSlow(int64_t i) {
    std::lock_guard<std::mutex> lock(mu[i % kStripes]);
    if (const LoadedBrick* p = slots[i].load(std::memory_order_relaxed)) return p;
    if (failed.load(std::memory_order_relaxed)) return nullptr;
    if (absl::Status s = load(i, storage[i]); !s.ok()) {
      std::lock_guard<std::mutex> e(error_mu);
      if (first_error.ok()) first_error = s;
      failed = true;
      return nullptr;
    }
    slots[i].store(&storage[i], std::memory_order_release);
    return &storage[i];
  }

 public:
  int64_t BrickOf(const double p[3], int64_t b[3]) const {
    // Samples lie in [-0.5, n - 0.5]: truncation equals floor after the clamp.
    for (int a = 0; a < 3; ++a) {
      b[a] = std::clamp<int64_t>(static_cast<int64_t>(p[a] * (1.0 / kBrickSize)), 0, nb[a] - 1);
    }
    return (b[2] * nb[1] + b[1]) * nb[0] + b[0];
  }

  // Trilinear sample at index-space point `p` (plus `off` along one axis) inside brick `b`.
  static float Trilinear(const float* brick, const int64_t b[3], double x, double y, double z) {
    const double lx = x - b[0] * kBrickSize + kApron, ly = y - b[1] * kBrickSize + kApron,
                 lz = z - b[2] * kBrickSize + kApron;
    const int ix = std::clamp(static_cast<int>(lx), 0, kBrickStride - 2);
    const int iy = std::clamp(static_cast<int>(ly), 0, kBrickStride - 2);
    const int iz = std::clamp(static_cast<int>(lz), 0, kBrickStride - 2);
    const float fx = static_cast<float>(lx - ix), fy = static_cast<float>(ly - iy), fz = static_cast<float>(lz - iz);
    const float* c = brick + (static_cast<size_t>(iz) * kBrickStride + iy) * kBrickStride + ix;
    constexpr size_t sy = kBrickStride, sz = static_cast<size_t>(kBrickStride) * kBrickStride;
    const float c00 = c[0] + fx * (c[1] - c[0]);
    const float c10 = c[sy] + fx * (c[sy + 1] - c[sy]);
    const float c01 = c[sz] + fx * (c[sz + 1] - c[sz]);
    const float c11 = c[sz + sy] + fx * (c[sz + sy + 1] - c[sz + sy]);
    const float c0 = c00 + fy * (c10 - c00);
    const float c1 = c01 + fy * (c11 - c01);
    return c0 + fz * (c1 - c0);
  }
};

// Parameter (mm along the ray) where the ray leaves the axis-aligned cube of edge `size`
// whose lower corner is `c` * size. `inv_d` = 1 / d (infinite for d = 0: that axis never
// bounds the exit).
double CubeExit(const double o[3], const double d[3], const double inv_d[3], const int64_t c[3], int size) {
  double t = std::numeric_limits<double>::infinity();
  for (int a = 0; a < 3; ++a) {
    if (d[a] > 1e-300) t = std::min(t, ((c[a] + 1) * size - o[a]) * inv_d[a]);
    else if (d[a] < -1e-300) t = std::min(t, (c[a] * size - o[a]) * inv_d[a]);
  }
  return t;
}

struct Caster {
  const ViewSetup& view;
  const RenderRequest& req;
  BrickStore& store;
  const TransferLut& lut;
  double wlo, whi;  // window in stored units
  int width, height;
  RenderImage& out;
  std::atomic<int64_t> samples{0};
  const VoxelClassification* cls = req.classification.get();

  // A per-voxel classification's colour at index-space (x, y, z): premultiplied RGBA
  // interpolated trilinearly, back to straight colour, opacity corrected for the step.
  Rgba Classified(double x, double y, double z) const {
    const Dims& d = cls->dims;
    x = std::clamp(x, 0.0, static_cast<double>(d.x - 1));
    y = std::clamp(y, 0.0, static_cast<double>(d.y - 1));
    z = std::clamp(z, 0.0, static_cast<double>(d.z - 1));
    const int64_t x0 = std::min<int64_t>(static_cast<int64_t>(x), d.x - 1), x1 = std::min(x0 + 1, d.x - 1);
    const int64_t y0 = std::min<int64_t>(static_cast<int64_t>(y), d.y - 1), y1 = std::min(y0 + 1, d.y - 1);
    const int64_t z0 = std::min<int64_t>(static_cast<int64_t>(z), d.z - 1), z1 = std::min(z0 + 1, d.z - 1);
    const float fx = static_cast<float>(x - x0), fy = static_cast<float>(y - y0), fz = static_cast<float>(z - z0);
    float acc[4] = {0, 0, 0, 0};
    for (int k = 0; k < 8; ++k) {
      const int64_t xi = k & 1 ? x1 : x0, yi = k & 2 ? y1 : y0, zi = k & 4 ? z1 : z0;
      const float w = (k & 1 ? fx : 1 - fx) * (k & 2 ? fy : 1 - fy) * (k & 4 ? fz : 1 - fz);
      if (w == 0) continue;
      const auto& c = cls->rgba[(zi * d.y + yi) * d.x + xi];
      for (int ch = 0; ch < 4; ++ch) acc[ch] += w * c[ch];
    }
    Rgba out;
    if (!(acc[3] > 0)) return out;
    out.r = acc[0] / acc[3];
    out.g = acc[1] / acc[3];
    out.b = acc[2] / acc[3];
    const float a = acc[3] / 255.0f;
    // Per step, as TransferLut does: 1 - (1 - a)^step; the default half-voxel step is a square
    // root, far cheaper than pow and as exact.
    const float keep = 1 - std::min(a, 1.0f);
    const double e = req.OpacityStep();
    out.a = e == 0.5 ? 1 - std::sqrt(keep) : e == 1 ? 1 - keep : static_cast<float>(1 - std::pow(keep, e));
    return out;
  }

  // One brick a ray crosses: its samples [k0, k1) and the value that decides its order.
  struct Segment {
    int64_t k0, k1, brick;
    int64_t b[3];
    float key;  // MIP: the brick's maximum; MinIP: its minimum
  };

  // One cell of a visited brick along the ray: samples [k0, k1) and the cell's bound.
  struct Run {
    int64_t k0, k1;
    float key;
  };
  // Per-row scratch space of the value-ordered traversal: a ray's bricks, a brick's cells.
  struct Scratch {
    std::vector<Segment> segments;
    std::vector<Run> cell_runs;
  };

  void Row(int py) {
    int64_t row_samples = 0;
    Scratch scratch;
    for (int px = 0; px < width; ++px) row_samples += Pixel(px, py, scratch);
    samples += row_samples;
  }

  // Returns the number of samples taken.
  int64_t Pixel(int px, int py, Scratch& scratch) {
    std::vector<Segment>& segments = scratch.segments;
    std::vector<Run>& cell_runs = scratch.cell_runs;
    Vec3d o3, d3, light;
    view.Ray(px, py, width, height, o3, d3, &light);
    float* rgba = &out.rgba[(static_cast<size_t>(py) * width + px) * 4];
    double t0, t1;
    if (!IntersectBox(o3, d3, view.box_lo, view.box_hi, t0, t1) || t1 < 0) return 0;
    t0 = std::max(t0, 0.0);
    const double o[3] = {o3[0], o3[1], o3[2]}, d[3] = {d3[0], d3[1], d3[2]};
    const double inv_d[3] = {1 / d[0], 1 / d[1], 1 / d[2]};
    const double step = view.step_mm;
    const bool dvr = req.mode == RenderMode::kDvr;
    // Ray-start jitter (ray_jitter.h): DVR samples from a per-pixel fraction of a step past
    // the entry, so slab sampling leaves noise, not rings. Everything below counts samples
    // from this t0, so skipping still changes no sample.
    if (dvr && req.jitter) t0 += RayJitter(static_cast<uint32_t>(px), static_cast<uint32_t>(py), req.jitter_seed) * step;
    // Samples t0 + k * step before the exit t1: the segment is [t0, t1) (ray_box.h).
    const int64_t count = SampleAtOrAfter(t0, t1, step);
    const bool mip = req.mode == RenderMode::kMip, minip = req.mode == RenderMode::kMinIp;
    float acc_r = 0, acc_g = 0, acc_b = 0, acc_a = 0;
    double extreme = minip ? std::numeric_limits<double>::infinity() : -std::numeric_limits<double>::infinity();
    double sum = 0;
    int64_t taken = 0, hits = 0;
    float depth = std::numeric_limits<float>::infinity();
    // Light from the eye (headlight): L = V = -ray direction, in world space (two-sided
    // shading makes the sign irrelevant).
    // First sample index at or beyond parameter `exit`, and always past k: skipped
    // regions jump there, sampled regions run up to it. The same formula either way, so
    // skipping changes no sample.
    auto next_k = [&](int64_t k, double exit) {
      return std::min(count, std::max(k + 1, SampleAtOrAfter(t0, exit, step)));
    };
    bool done = false;
    // The cell of brick `b` holding sample k (its index in the brick, `ci`) and the first
    // sample past it, at most k_brick.
    auto cell_of = [&](int64_t k, int64_t k_brick, const int64_t b[3], int64_t& ci) {
      const double tc = t0 + k * step;
      int64_t c[3];
      for (int a = 0; a < 3; ++a) {
        const double q = o[a] + tc * d[a];
        c[a] = std::clamp<int64_t>(static_cast<int64_t>(q * (1.0 / kCellSize)), b[a] * kCellsPerBrick,
                                   b[a] * kCellsPerBrick + kCellsPerBrick - 1);
      }
      ci = ((c[2] - b[2] * kCellsPerBrick) * kCellsPerBrick + (c[1] - b[1] * kCellsPerBrick)) * kCellsPerBrick +
           (c[0] - b[0] * kCellsPerBrick);
      return std::min(k_brick, next_k(k, CubeExit(o, d, inv_d, c, kCellSize)));
    };
    // Samples k .. k_brick - 1, all in brick `b`: cell by cell, skipping the cells that
    // cannot change the pixel.
    auto walk_brick = [&](int64_t k, int64_t k_brick, const int64_t b[3], const LoadedBrick& lb,
                          const uint8_t* cell_needed) {
      const float* brick = lb.samples;
      const BrickRange* cells = lb.cells;
      while (k < k_brick && !done) {
        // Cells: the same skipping, at a finer grain, inside a brick.
        int64_t ci;
        const int64_t k_cell = cell_of(k, k_brick, b, ci);
        bool skip_cell = false;
        if (req.skip_bricks) {
          if (cell_needed) skip_cell = cell_needed[ci] == 0;
          else if (mip) skip_cell = cells[ci].max <= extreme;
          else if (minip) skip_cell = cells[ci].min >= extreme;
        }
        if (skip_cell) {
          k = k_cell;
          continue;
        }
        for (; k < k_cell; ++k) {
          const double ts = t0 + k * step;
          const double x = o[0] + ts * d[0], y = o[1] + ts * d[1], z = o[2] + ts * d[2];
          ++taken;
          const float v = BrickStore::Trilinear(brick, b, x, y, z);
          if (!dvr) {
            ++hits;
            if (mip) extreme = std::max<double>(extreme, v);
            else if (minip) extreme = std::min<double>(extreme, v);
            else sum += v;
            continue;
          }
          const Rgba col = cls ? Classified(x, y, z) : lut.Lookup(v);
          if (!(col.a > 0)) continue;
          float r = col.r, g = col.g, bl = col.b;
          if (req.shading) {
            // Central differences in index space, then to world space (inv_axes^T).
            const float gx = (BrickStore::Trilinear(brick, b, x + 1, y, z) - BrickStore::Trilinear(brick, b, x - 1, y, z)) * 0.5f;
            const float gy = (BrickStore::Trilinear(brick, b, x, y + 1, z) - BrickStore::Trilinear(brick, b, x, y - 1, z)) * 0.5f;
            const float gz = (BrickStore::Trilinear(brick, b, x, y, z + 1) - BrickStore::Trilinear(brick, b, x, y, z - 1)) * 0.5f;
            ShadeSample(view.inv_axes, gx, gy, gz, light, r, g, bl);
          }
          const float w = (1 - acc_a) * col.a;
          acc_r += w * r;
          acc_g += w * g;
          acc_b += w * bl;
          acc_a += w;
          if (req.want_depth && acc_a >= 0.5f && !std::isfinite(depth)) depth = static_cast<float>(ts);
          if (acc_a >= req.early_termination) {
            done = true;
            break;
          }
        }
      }
    };
    if (req.skip_bricks && (mip || minip)) {
      // Value-ordered traversal (issue 19 item 5; an engine optimisation, not the thesis's):
      // the ray's bricks, cut exactly where the front-to-back walk below cuts them, are
      // visited by descending maximum (MIP; ascending minimum for MinIP), so the running
      // maximum rises at once and every later brick whose maximum does not exceed it - a
      // bound on every trilinear sample inside it (BrickRange's footprint) - is passed over
      // unread, most of them never decoded. The samples taken lie on the same grid, and a
      // maximum does not depend on the order it is taken in, so the image is bit-identical.
      segments.clear();
      for (int64_t k = 0; k < count;) {
        const double t = t0 + k * step;
        const double p[3] = {o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]};
        Segment s;
        s.brick = store.BrickOf(p, s.b);
        s.k0 = k;
        s.k1 = next_k(k, CubeExit(o, d, inv_d, s.b, kBrickSize));
        s.key = mip ? store.ranges[s.brick].max : store.ranges[s.brick].min;
        if (store.needed[s.brick]) segments.push_back(s);
        k = s.k1;
      }
      if (mip) {
        std::sort(segments.begin(), segments.end(), [](const Segment& a, const Segment& b) { return a.key > b.key; });
      } else {
        std::sort(segments.begin(), segments.end(), [](const Segment& a, const Segment& b) { return a.key < b.key; });
      }
      for (const Segment& s : segments) {
        // Sorted: once one brick cannot change the extreme, none after it can.
        if (mip ? s.key <= extreme : s.key >= extreme) break;
        const LoadedBrick* lb = store.Get(s.brick);
        if (!lb) return taken;  // a failed load: Render reports it
        // The brick's cells along the ray, by value too (their ranges came with the brick).
        // On the chest CT's MIP at 512² this takes 3.77 M samples where bricks alone, cells
        // front to back, take 4.55 M (docs/results/render.md).
        cell_runs.clear();
        for (int64_t k = s.k0; k < s.k1;) {
          int64_t ci;
          const int64_t k_cell = cell_of(k, s.k1, s.b, ci);
          cell_runs.push_back({k, k_cell, mip ? lb->cells[ci].max : lb->cells[ci].min});
          k = k_cell;
        }
        if (mip) {
          std::sort(cell_runs.begin(), cell_runs.end(), [](const Run& a, const Run& b) { return a.key > b.key; });
        } else {
          std::sort(cell_runs.begin(), cell_runs.end(), [](const Run& a, const Run& b) { return a.key < b.key; });
        }
        for (const Run& c : cell_runs) {
          if (mip ? c.key <= extreme : c.key >= extreme) break;
          for (int64_t k = c.k0; k < c.k1; ++k) {
            const double ts = t0 + k * step;
            const float v = BrickStore::Trilinear(lb->samples, s.b, o[0] + ts * d[0], o[1] + ts * d[1], o[2] + ts * d[2]);
            extreme = mip ? std::max<double>(extreme, v) : std::min<double>(extreme, v);
          }
          taken += c.k1 - c.k0;
          hits += c.k1 - c.k0;
        }
      }
    } else {
      for (int64_t k = 0; k < count && !done;) {
        const double t = t0 + k * step;
        const double p[3] = {o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]};
        int64_t b[3];
        const int64_t bi = store.BrickOf(p, b);
        const int64_t k_brick = next_k(k, CubeExit(o, d, inv_d, b, kBrickSize));
        // Every needed brick was loaded before the rays (Render), so Get only reads.
        const LoadedBrick* lb = store.needed[bi] ? store.Get(bi) : nullptr;
        if (lb) {
          const uint8_t* cell_needed = dvr && req.skip_bricks ? &store.cell_needed[bi * kCellsPerBrick3] : nullptr;
          walk_brick(k, k_brick, b, *lb, cell_needed);
        }
        k = k_brick;
      }
    }
    if (dvr) {
      rgba[0] = acc_r;
      rgba[1] = acc_g;
      rgba[2] = acc_b;
      rgba[3] = acc_a;
    } else if (hits > 0 || req.mode != RenderMode::kAverage) {
      double value = extreme;
      if (req.mode == RenderMode::kAverage) value = sum / static_cast<double>(hits);
      if (!std::isfinite(value)) return taken;  // every sample skipped: nothing to show
      const double gray = whi > wlo ? std::clamp((value - wlo) / (whi - wlo), 0.0, 1.0) : (value >= whi ? 1.0 : 0.0);
      rgba[0] = rgba[1] = rgba[2] = static_cast<float>(gray);
      rgba[3] = 1;
    }
    if (req.want_depth) out.depth[static_cast<size_t>(py) * width + px] = depth;
    return taken;
  }
};

}  // namespace

uint64_t CpuRayCaster::resident_bytes() const {
  uint64_t b = 0;
  for (const auto& c : cache_) {
    if (c && c->samples.use_count() == 1) b += c->samples->size() * sizeof(float) + sizeof(CachedBrick);
  }
  return b;
}

absl::StatusOr<RenderImage> CpuRayCaster::Render(const Study& study, BrickSource& source, const RenderRequest& req) {
  const auto start = std::chrono::steady_clock::now();
  VOXCAST_ASSIGN_OR_RETURN(RenderPlan plan, PlanRender(study, source, req));
  const auto planned = std::chrono::steady_clock::now();
  const ViewSetup& view = plan.view;
  const TransferLut& lut = plan.lut;
  const BrickLayout& layout = source.layout();

  BrickStore store;
  store.layout = &layout;
  store.ranges = std::move(plan.ranges);
  store.needed = std::move(plan.needed);
  for (int a = 0; a < 3; ++a) store.nb[a] = layout.bricks[a];
  store.Init(layout.count());
  if (cached_source_ != source.id() || cached_frame_ != req.frame ||
      static_cast<int64_t>(cache_.size()) != layout.count()) {
    cache_.clear();
    cache_.resize(layout.count());
    cached_source_ = source.id();
    cached_frame_ = req.frame;
  }
  const bool dvr = req.mode == RenderMode::kDvr;
  if (dvr) store.cell_needed.assign(layout.count() * kCellsPerBrick3, 0);
  // Called once per brick under the store's lock for it, so cache_[i] is touched by one
  // thread at a time.
  store.load = [&](int64_t i, LoadedBrick& out) -> absl::Status {
    if (!cache_[i]) {
      auto brick = source.Load(req.frame, i);
      if (!brick.ok()) return brick.status();
      auto entry = std::make_unique<CachedBrick>();
      entry->cells = CellRanges(**brick, layout, i);
      entry->samples = *std::move(brick);
      cache_[i] = std::move(entry);
    }
    out.samples = cache_[i]->samples->data();
    out.cells = cache_[i]->cells.data();
    if (dvr) {  // DVR loads before the rays (not lazily), so no ray reads this meanwhile
      for (int c = 0; c < kCellsPerBrick3; ++c) {
        const BrickRange& r = cache_[i]->cells[c];
        store.cell_needed[i * kCellsPerBrick3 + c] =
            req.classification ? req.classification->cell_visible[i * kCellsPerBrick3 + c] != 0
                               : lut.MaxOpacity(r.min, r.max) > 0.0f;
      }
    }
    return absl::OkStatus();
  };
  const int threads = threads_ > 0 ? threads_ : std::max(1u, std::thread::hardware_concurrency());
  // MIP and MinIP with skipping load a brick when a ray first needs it (most never are);
  // everything else decodes the needed bricks up front, in parallel.
  const bool lazy = req.skip_bricks && (req.mode == RenderMode::kMip || req.mode == RenderMode::kMinIp);
  if (!lazy) {
    std::atomic<int64_t> next{0};
    std::vector<std::thread> pool;
    for (int w = 0; w < threads; ++w) {
      pool.emplace_back([&] {
        for (int64_t i = next++; i < layout.count(); i = next++) {
          if (store.needed[i] && !store.Get(i)) return;
        }
      });
    }
    for (auto& t : pool) t.join();
    VOXCAST_RETURN_IF_ERROR(store.error());
  }

  const auto loaded_at = std::chrono::steady_clock::now();
  RenderImage out;
  out.width = req.width;
  out.height = req.height;
  out.rgba.assign(static_cast<size_t>(req.width) * req.height * 4, 0.0f);
  if (req.want_depth) out.depth.assign(static_cast<size_t>(req.width) * req.height, std::numeric_limits<float>::infinity());
  Caster caster{view, req, store, lut, plan.window_lo, plan.window_hi, req.width, req.height, out};
  {
    std::atomic<int> next_row{0};
    std::vector<std::thread> pool;
    for (int w = 0; w < threads; ++w) {
      pool.emplace_back([&] {
        for (int y = next_row++; y < req.height; y = next_row++) caster.Row(y);
      });
    }
    for (auto& t : pool) t.join();
  }
  VOXCAST_RETURN_IF_ERROR(store.error());
  int64_t used = 0;  // bricks decoded or sampled (or found cached) in this render
  for (int64_t i = 0; i < layout.count(); ++i) used += store.used(i);
  out.placement = PlacementOf(view, req.width, req.height);
  out.stats.backend = name();
  out.stats.bricks_total = layout.count();
  out.stats.bricks_skipped = layout.count() - used;
  out.stats.samples = caster.samples;
  const auto end = std::chrono::steady_clock::now();
  using Ms = std::chrono::duration<double, std::milli>;
  out.stats.plan_ms = Ms(planned - start).count();
  out.stats.bricks_ms = Ms(loaded_at - planned).count();
  out.stats.cast_ms = Ms(end - loaded_at).count();
  out.stats.ms = Ms(end - start).count();
  return out;
}

}  // namespace voxcast
