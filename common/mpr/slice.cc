#include "common/mpr/slice.h"

#include <algorithm>
#include <cmath>
#include <limits>

#include "absl/strings/str_cat.h"
#include "common/base/parallel.h"
#include "common/base/status_macros.h"

namespace voxcast::mpr {
namespace {

constexpr float kOutside = std::numeric_limits<float>::quiet_NaN();
// A sample this close to a voxel centre (in voxels) reads that voxel alone.
constexpr double kSnap = 1e-6;

double Dot(const Vec3& a, const Vec3& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }
Vec3 Cross(const Vec3& a, const Vec3& b) {
  return {a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]};
}
Vec3 Scale(const Vec3& a, double s) { return {a[0] * s, a[1] * s, a[2] * s}; }
Vec3 Add(const Vec3& a, const Vec3& b) { return {a[0] + b[0], a[1] + b[1], a[2] + b[2]}; }
double Norm(const Vec3& a) { return std::sqrt(Dot(a, a)); }
bool Finite(const Vec3& a) { return std::isfinite(a[0]) && std::isfinite(a[1]) && std::isfinite(a[2]); }

// Direction cosines of index axis a (a column of Study::direction).
Vec3 Axis(const Study& s, int a) { return {s.direction[a], s.direction[3 + a], s.direction[6 + a]}; }

// index = M * (p - origin) for the linear part M = diag(1/spacing) * D^-1.
std::array<double, 9> PatientToIndexMatrix(const Study& s) {
  // A = D * diag(spacing), A[r][c] = direction[3r + c] * spacing[c].
  double a[3][3];
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) a[r][c] = s.direction[3 * r + c] * s.spacing[c];
  const double det = a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1]) - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0]) +
                     a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0]);
  std::array<double, 9> m;
  m[0] = (a[1][1] * a[2][2] - a[1][2] * a[2][1]) / det;
  m[1] = (a[0][2] * a[2][1] - a[0][1] * a[2][2]) / det;
  m[2] = (a[0][1] * a[1][2] - a[0][2] * a[1][1]) / det;
  m[3] = (a[1][2] * a[2][0] - a[1][0] * a[2][2]) / det;
  m[4] = (a[0][0] * a[2][2] - a[0][2] * a[2][0]) / det;
  m[5] = (a[0][2] * a[1][0] - a[0][0] * a[1][2]) / det;
  m[6] = (a[1][0] * a[2][1] - a[1][1] * a[2][0]) / det;
  m[7] = (a[0][1] * a[2][0] - a[0][0] * a[2][1]) / det;
  m[8] = (a[0][0] * a[1][1] - a[0][1] * a[1][0]) / det;
  return m;
}

Vec3 Apply(const std::array<double, 9>& m, const Vec3& v) {
  return {m[0] * v[0] + m[1] * v[1] + m[2] * v[2], m[3] * v[0] + m[4] * v[1] + m[5] * v[2],
          m[6] * v[0] + m[7] * v[1] + m[8] * v[2]};
}

double SnapToVoxel(double x) {
  const double r = std::round(x);
  return std::abs(x - r) < kSnap ? r : x;
}

// A sample position inside the volume (voxel extents), or false.
bool Inside(const Vec3& p, const Dims& d) {
  const double n[3] = {static_cast<double>(d.x), static_cast<double>(d.y), static_cast<double>(d.z)};
  for (int a = 0; a < 3; ++a)
    if (!(p[a] >= -0.5 - kSnap && p[a] <= n[a] - 0.5 + kSnap)) return false;
  return true;
}

// The lower trilinear corner and weights of an inside position, clamped to the outer voxel
// centres (the half voxel beyond them reads the edge, as a clamped texture does).
struct Corner {
  int64_t i[3];
  float f[3];
};
Corner CornerOf(const Vec3& p, const Dims& d) {
  const int64_t n[3] = {d.x, d.y, d.z};
  Corner c;
  for (int a = 0; a < 3; ++a) {
    const double x = std::clamp(SnapToVoxel(p[a]), 0.0, static_cast<double>(n[a] - 1));
    const int64_t i = std::min<int64_t>(static_cast<int64_t>(std::floor(x)), n[a] - 1);
    c.i[a] = i;
    c.f[a] = static_cast<float>(x - static_cast<double>(i));
  }
  return c;
}

// Trilinear from 8 values at (x0|x1, y0|y1, z0|z1); an exact voxel reads v000 only.
template <typename At>
float Trilinear(const Corner& c, At&& at) {
  const float fx = c.f[0], fy = c.f[1], fz = c.f[2];
  if (fx == 0 && fy == 0 && fz == 0) return at(0, 0, 0);
  const float c00 = at(0, 0, 0) * (1 - fx) + at(1, 0, 0) * fx;
  const float c10 = at(0, 1, 0) * (1 - fx) + at(1, 1, 0) * fx;
  const float c01 = at(0, 0, 1) * (1 - fx) + at(1, 0, 1) * fx;
  const float c11 = at(0, 1, 1) * (1 - fx) + at(1, 1, 1) * fx;
  const float c0 = c00 * (1 - fy) + c10 * fy;
  const float c1 = c01 * (1 - fy) + c11 * fy;
  return c0 * (1 - fz) + c1 * fz;
}

Vec3 SamplePosition(const SlicePlane& p, int c, int r, int s) {
  const double dc = c - (p.width - 1) / 2.0, dr = r - (p.height - 1) / 2.0, ds = s - (p.slab_samples - 1) / 2.0;
  Vec3 q;
  for (int a = 0; a < 3; ++a)
    q[a] = p.index_centre[a] + dc * p.index_column[a] + dr * p.index_row[a] + ds * p.index_slab[a];
  return q;
}

int64_t BrickOf(const Corner& c, const BrickLayout& layout) {
  return layout.Index(c.i[0] / kBrickSize, c.i[1] / kBrickSize, c.i[2] / kBrickSize);
}

// Combines a pixel's slab samples; NaN when every sample is outside.
struct SlabAccumulator {
  SlabMode mode;
  double sum = 0;
  float extreme = 0;
  int n = 0;
  void Add(float v) {
    if (std::isnan(v)) return;
    if (n == 0) extreme = v;
    else if (mode == SlabMode::kMip) extreme = std::max(extreme, v);
    else if (mode == SlabMode::kMinIp) extreme = std::min(extreme, v);
    sum += v;
    ++n;
  }
  float Value() const {
    if (n == 0) return kOutside;
    return mode == SlabMode::kAverage ? static_cast<float>(sum / n) : extreme;
  }
};

// Fills samples.stored for every pixel by `sample(position) -> float` (NaN outside).
template <typename SampleFn>
void SampleAll(const SlicePlane& plane, SliceSamples& out, int threads, SampleFn&& sample) {
  out.width = plane.width;
  out.height = plane.height;
  out.stored.assign(static_cast<size_t>(plane.width) * plane.height, kOutside);
  ParallelFor(0, plane.height, threads, 8, [&](int64_t r0, int64_t r1, int) {
    for (int64_t r = r0; r < r1; ++r) {
      for (int c = 0; c < plane.width; ++c) {
        SlabAccumulator acc{plane.mode};
        for (int s = 0; s < plane.slab_samples; ++s) acc.Add(sample(SamplePosition(plane, c, static_cast<int>(r), s)));
        out.stored[static_cast<size_t>(r) * plane.width + c] = acc.Value();
      }
    }
  });
}

absl::Status CheckVector(const Vec3& v, absl::string_view what) {
  if (!Finite(v) || !(Norm(v) > 0)) {
    return absl::InvalidArgumentError(absl::StrCat("slice ", what, " must be a finite, non-zero vector"));
  }
  return absl::OkStatus();
}

}  // namespace

absl::StatusOr<NamedPlane> ParseNamedPlane(absl::string_view name) {
  if (name == "axial") return NamedPlane::kAxial;
  if (name == "coronal") return NamedPlane::kCoronal;
  if (name == "sagittal") return NamedPlane::kSagittal;
  return absl::InvalidArgumentError(absl::StrCat("unknown plane '", name, "'; planes: axial, coronal, sagittal"));
}

absl::string_view NamedPlaneName(NamedPlane p) {
  switch (p) {
    case NamedPlane::kAxial: return "axial";
    case NamedPlane::kCoronal: return "coronal";
    case NamedPlane::kSagittal: return "sagittal";
  }
  return "?";
}

Vec3 IndexToPatient(const Study& s, const Vec3& index) {
  Vec3 p = {s.origin[0], s.origin[1], s.origin[2]};
  for (int r = 0; r < 3; ++r)
    for (int c = 0; c < 3; ++c) p[r] += s.direction[3 * r + c] * s.spacing[c] * index[c];
  return p;
}

Vec3 PatientToIndex(const Study& s, const Vec3& p) {
  return Apply(PatientToIndexMatrix(s), {p[0] - s.origin[0], p[1] - s.origin[1], p[2] - s.origin[2]});
}

Vec3 SlicePlane::PixelToPatient(double c, double r) const {
  const double dc = (c - (width - 1) / 2.0) * column_mm, dr = (r - (height - 1) / 2.0) * row_mm;
  return Add(centre, Add(Scale(right, dc), Scale(down, dr)));
}

std::array<double, 2> SlicePlane::PatientToPixel(const Vec3& p, double* off_plane_mm) const {
  const Vec3 d = {p[0] - centre[0], p[1] - centre[1], p[2] - centre[2]};
  if (off_plane_mm) *off_plane_mm = Dot(d, normal);
  return {Dot(d, right) / column_mm + (width - 1) / 2.0, Dot(d, down) / row_mm + (height - 1) / 2.0};
}

absl::StatusOr<SlicePlane> ResolvePlane(const Study& study, const PlaneSpec& spec) {
  const Dims& d = study.dims();
  const int64_t n[3] = {d.x, d.y, d.z};
  if (!(spec.pixel_mm >= 0) || !std::isfinite(spec.pixel_mm)) {
    return absl::InvalidArgumentError("slice pixel_mm must be 0 (native) or a positive length");
  }
  if (!(spec.slab_mm >= 0) || !std::isfinite(spec.slab_mm)) {
    return absl::InvalidArgumentError("slice slab_mm must be 0 (thin) or a positive thickness");
  }
  if (spec.width < 0 || spec.height < 0 || spec.width > kMaxSliceEdge || spec.height > kMaxSliceEdge) {
    return absl::InvalidArgumentError(absl::StrCat("slice size ", spec.width, "x", spec.height, " is outside 0..",
                                                   kMaxSliceEdge));
  }
  if (spec.centre && !Finite(*spec.centre)) return absl::InvalidArgumentError("slice centre must be finite");
  const std::array<double, 9> to_index = PatientToIndexMatrix(study);
  const double min_spacing = std::min({study.spacing[0], study.spacing[1], study.spacing[2]});
  SlicePlane p;
  p.mode = spec.mode;
  p.slab_mm = spec.slab_mm;
  const Vec3 volume_centre = {(d.x - 1) / 2.0, (d.y - 1) / 2.0, (d.z - 1) / 2.0};

  if (spec.named) {
    const int axis = *spec.named == NamedPlane::kAxial ? 2 : *spec.named == NamedPlane::kCoronal ? 1 : 0;
    // The display convention of each kind of plane (LPS): right and down.
    static constexpr Vec3 kL = {1, 0, 0}, kP = {0, 1, 0}, kI = {0, 0, -1};
    const Vec3 want_right = *spec.named == NamedPlane::kSagittal ? kP : kL;
    const Vec3 want_down = *spec.named == NamedPlane::kAxial ? kP : kI;
    const int a0 = axis == 0 ? 1 : 0, a1 = axis == 2 ? 1 : 2;  // the in-plane axes, in order
    const Vec3 e0 = Axis(study, a0), e1 = Axis(study, a1);
    // Which in-plane axis runs along the columns: the assignment whose axes agree best with
    // the convention (ties: the volume's order).
    const bool swap = std::abs(Dot(e1, want_right)) + std::abs(Dot(e0, want_down)) >
                      std::abs(Dot(e0, want_right)) + std::abs(Dot(e1, want_down)) + 1e-12;
    const int col = swap ? a1 : a0, row = swap ? a0 : a1;
    const double sc = Dot(Axis(study, col), want_right) < 0 ? -1 : 1;
    const double sr = Dot(Axis(study, row), want_down) < 0 ? -1 : 1;
    p.right = Scale(Axis(study, col), sc);
    p.down = Scale(Axis(study, row), sr);
    p.column_mm = spec.pixel_mm > 0 ? spec.pixel_mm : study.spacing[col];
    p.row_mm = spec.pixel_mm > 0 ? spec.pixel_mm : study.spacing[row];
    p.index_column = {0, 0, 0};
    p.index_row = {0, 0, 0};
    p.index_column[col] = sc * p.column_mm / study.spacing[col];
    p.index_row[row] = sr * p.row_mm / study.spacing[row];
    // The plane's position along its axis: `index`, or through the centre point given.
    Vec3 ic = volume_centre;
    if (spec.centre) {
      ic[axis] = SnapToVoxel(PatientToIndex(study, *spec.centre)[axis]);
      if (!(ic[axis] >= -0.5 && ic[axis] <= n[axis] - 0.5)) {
        return absl::InvalidArgumentError(absl::StrCat("slice centre lies outside the volume along its ",
                                                       NamedPlaneName(*spec.named), " axis"));
      }
    } else {
      if (spec.index < 0 || spec.index >= n[axis]) {
        return absl::InvalidArgumentError(absl::StrCat("slice index ", spec.index, " is outside 0..", n[axis] - 1,
                                                       " of the ", NamedPlaneName(*spec.named), " planes"));
      }
      ic[axis] = static_cast<double>(spec.index);
    }
    p.index_centre = ic;
    p.centre = IndexToPatient(study, ic);
    p.normal = Cross(p.right, p.down);
    const double nlen = Norm(p.normal);
    p.normal = Scale(p.normal, 1 / nlen);
    p.slab_step_mm = study.spacing[axis];
    p.index_slab = {0, 0, 0};
    p.index_slab[axis] = Dot(Axis(study, axis), p.normal) < 0 ? -1 : 1;
    p.width = spec.width > 0 ? spec.width
                             : static_cast<int>(std::max<double>(
                                   1, std::round(static_cast<double>(n[col]) * study.spacing[col] / p.column_mm)));
    p.height = spec.height > 0 ? spec.height
                               : static_cast<int>(std::max<double>(
                                     1, std::round(static_cast<double>(n[row]) * study.spacing[row] / p.row_mm)));
  } else {
    VOXCAST_RETURN_IF_ERROR(CheckVector(spec.normal, "normal"));
    VOXCAST_RETURN_IF_ERROR(CheckVector(spec.up, "up"));
    const Vec3 nn = Scale(spec.normal, 1 / Norm(spec.normal));
    const Vec3 u = Add(spec.up, Scale(nn, -Dot(spec.up, nn)));
    if (!(Norm(u) > 1e-6 * Norm(spec.up))) {
      return absl::InvalidArgumentError("slice up must not be parallel to the normal");
    }
    p.normal = nn;
    p.down = Scale(u, -1 / Norm(u));
    p.right = Cross(p.down, p.normal);
    p.column_mm = p.row_mm = spec.pixel_mm > 0 ? spec.pixel_mm : min_spacing;
    p.centre = spec.centre ? *spec.centre : IndexToPatient(study, volume_centre);
    p.index_centre = PatientToIndex(study, p.centre);
    p.index_column = Apply(to_index, Scale(p.right, p.column_mm));
    p.index_row = Apply(to_index, Scale(p.down, p.row_mm));
    p.slab_step_mm = min_spacing;
    p.index_slab = Apply(to_index, Scale(p.normal, p.slab_step_mm));
    // Cover: the volume's corners projected onto the plane, symmetric about the centre.
    double half_c = 0, half_r = 0;
    for (int corner = 0; corner < 8; ++corner) {
      const Vec3 idx = {corner & 1 ? d.x - 0.5 : -0.5, corner & 2 ? d.y - 0.5 : -0.5, corner & 4 ? d.z - 0.5 : -0.5};
      const Vec3 q = IndexToPatient(study, idx);
      const Vec3 dq = {q[0] - p.centre[0], q[1] - p.centre[1], q[2] - p.centre[2]};
      half_c = std::max(half_c, std::abs(Dot(dq, p.right)));
      half_r = std::max(half_r, std::abs(Dot(dq, p.down)));
    }
    p.width = spec.width > 0 ? spec.width : static_cast<int>(std::max(1.0, std::ceil(2 * half_c / p.column_mm)));
    p.height = spec.height > 0 ? spec.height : static_cast<int>(std::max(1.0, std::ceil(2 * half_r / p.row_mm)));
  }
  p.slab_samples = spec.slab_mm > 0 ? static_cast<int>(std::max(1.0, std::round(spec.slab_mm / p.slab_step_mm))) : 1;
  if (p.width > kMaxSliceEdge || p.height > kMaxSliceEdge) {
    return absl::InvalidArgumentError(absl::StrCat("slice of ", p.width, "x", p.height, " pixels at ", p.column_mm,
                                                   " mm passes ", kMaxSliceEdge, " pixels a side: ask for a larger pixel_mm"));
  }
  if (static_cast<int64_t>(p.width) * p.height * p.slab_samples > kMaxSliceSamples) {
    return absl::InvalidArgumentError(absl::StrCat("slice of ", p.width, "x", p.height, " pixels with a slab of ",
                                                   p.slab_samples, " samples passes ", kMaxSliceSamples, " samples"));
  }
  return p;
}

std::vector<uint8_t> BricksCrossed(const SlicePlane& plane, const BrickLayout& layout) {
  std::vector<uint8_t> flags(static_cast<size_t>(layout.count()), 0);
  // Rows in parallel, each marking into its own flags, merged after.
  const int threads = ThreadCount(0);
  std::vector<std::vector<uint8_t>> part(threads, std::vector<uint8_t>(flags.size(), 0));
  ParallelFor(0, plane.height, threads, 16, [&](int64_t r0, int64_t r1, int w) {
    for (int64_t r = r0; r < r1; ++r)
      for (int c = 0; c < plane.width; ++c)
        for (int s = 0; s < plane.slab_samples; ++s) {
          const Vec3 q = SamplePosition(plane, c, static_cast<int>(r), s);
          if (Inside(q, layout.dims)) part[w][BrickOf(CornerOf(q, layout.dims), layout)] = 1;
        }
  });
  for (const auto& pw : part)
    for (size_t i = 0; i < flags.size(); ++i) flags[i] |= pw[i];
  return flags;
}

Box VoxelsCrossed(const SlicePlane& plane, const Dims& d) {
  Box box{{std::numeric_limits<int64_t>::max(), std::numeric_limits<int64_t>::max(), std::numeric_limits<int64_t>::max()},
          {std::numeric_limits<int64_t>::min(), std::numeric_limits<int64_t>::min(), std::numeric_limits<int64_t>::min()}};
  const int64_t n[3] = {d.x, d.y, d.z};
  bool any = false;
  // Positions are affine in (c, r, s): clamped corners bound every sample's corner.
  for (int corner = 0; corner < 8; ++corner) {
    const Vec3 q = SamplePosition(plane, corner & 1 ? plane.width - 1 : 0, corner & 2 ? plane.height - 1 : 0,
                                  corner & 4 ? plane.slab_samples - 1 : 0);
    if (!Finite(q)) continue;
    for (int a = 0; a < 3; ++a) {
      const double x = std::clamp(SnapToVoxel(q[a]), 0.0, static_cast<double>(n[a] - 1));
      const int64_t lo = static_cast<int64_t>(std::floor(x));
      // The upper trilinear neighbour only where the largest position is not on a voxel
      // (any sample with a smaller floor reads at most this floor).
      box.lo[a] = std::min(box.lo[a], lo);
      box.hi[a] = std::max(box.hi[a], std::min(lo + (x > static_cast<double>(lo) ? 2 : 1), n[a]));
    }
    any = true;
  }
  if (!any) return Box{};
  return box;
}

absl::StatusOr<SliceSamples> SampleSlice(const SlicePlane& plane, BrickSource& source, int64_t t, int threads) {
  const BrickLayout& layout = source.layout();
  std::vector<uint8_t> needed = BricksCrossed(plane, layout);
  std::vector<int64_t> list;
  for (int64_t b = 0; b < layout.count(); ++b)
    if (needed[b]) list.push_back(b);
  std::vector<std::shared_ptr<const std::vector<float>>> bricks(static_cast<size_t>(layout.count()));
  std::vector<absl::Status> errors(list.size());
  ParallelForEach(0, static_cast<int64_t>(list.size()), threads, [&](int64_t i, int) {
    absl::StatusOr<std::shared_ptr<const std::vector<float>>> b = source.Load(t, list[i]);
    if (b.ok()) bricks[list[i]] = *std::move(b);
    else errors[i] = b.status();
  });
  for (const absl::Status& s : errors) VOXCAST_RETURN_IF_ERROR(s);
  SliceSamples out;
  out.bricks_needed = static_cast<int64_t>(list.size());
  out.bricks_total = layout.count();
  SampleAll(plane, out, threads, [&](const Vec3& q) -> float {
    if (!Inside(q, layout.dims)) return kOutside;
    const Corner c = CornerOf(q, layout.dims);
    const std::vector<float>& brick = *bricks[BrickOf(c, layout)];
    const int64_t lx = c.i[0] % kBrickSize + kApron, ly = c.i[1] % kBrickSize + kApron, lz = c.i[2] % kBrickSize + kApron;
    return Trilinear(c, [&](int dx, int dy, int dz) {
      return brick[((lz + dz) * kBrickStride + (ly + dy)) * kBrickStride + (lx + dx)];
    });
  });
  return out;
}

namespace {
// Stored value of voxel (x, y, z) of frame t of `voxels`, which holds `box`.
template <typename T>
float VoxelOf(const Study& voxels, int64_t t, const Box& box, int64_t x, int64_t y, int64_t z) {
  const std::span<const T> f = voxels.Frame<T>(t);
  return static_cast<float>(f[voxels.Index(x - box.lo[0], y - box.lo[1], z - box.lo[2])]);
}
}  // namespace

absl::StatusOr<SliceSamples> SampleSlice(const SlicePlane& plane, const Study& voxels, int64_t t, const Box& box,
                                         const Dims& dims) {
  if (!voxels.has_voxels() || voxels.dims().x != box.size(0) || voxels.dims().y != box.size(1) ||
      voxels.dims().z != box.size(2) || t < 0 || t >= voxels.dims().t) {
    return absl::InternalError("slice: the voxels given do not hold the box the plane needs");
  }
  const Box need = VoxelsCrossed(plane, dims);
  if (!need.empty() && !box.Contains(need)) {
    return absl::InternalError(absl::StrCat("slice: the voxels given hold ", box.lo[0], ",", box.lo[1], ",", box.lo[2],
                                            " - ", box.hi[0], ",", box.hi[1], ",", box.hi[2],
                                            ", not every voxel the plane reads"));
  }
  SliceSamples out;
  auto sample = [&]<typename T>(const Vec3& q) -> float {
    if (!Inside(q, dims)) return kOutside;
    const Corner c = CornerOf(q, dims);
    const int64_t n[3] = {dims.x, dims.y, dims.z};
    return Trilinear(c, [&](int dx, int dy, int dz) {
      return VoxelOf<T>(voxels, t, box, std::min(c.i[0] + dx, n[0] - 1), std::min(c.i[1] + dy, n[1] - 1),
                        std::min(c.i[2] + dz, n[2] - 1));
    });
  };
  switch (voxels.type()) {
    case VoxelType::kU8: SampleAll(plane, out, 0, [&](const Vec3& q) { return sample.operator()<uint8_t>(q); }); break;
    case VoxelType::kI16: SampleAll(plane, out, 0, [&](const Vec3& q) { return sample.operator()<int16_t>(q); }); break;
    case VoxelType::kU16: SampleAll(plane, out, 0, [&](const Vec3& q) { return sample.operator()<uint16_t>(q); }); break;
    case VoxelType::kF32: SampleAll(plane, out, 0, [&](const Vec3& q) { return sample.operator()<float>(q); }); break;
  }
  return out;
}

absl::StatusOr<double> SampleAt(BrickSource& source, int64_t t, const Vec3& index) {
  const BrickLayout& layout = source.layout();
  if (!Inside(index, layout.dims)) return std::numeric_limits<double>::quiet_NaN();
  const Corner c = CornerOf(index, layout.dims);
  VOXCAST_ASSIGN_OR_RETURN(std::shared_ptr<const std::vector<float>> brick, source.Load(t, BrickOf(c, layout)));
  const int64_t lx = c.i[0] % kBrickSize + kApron, ly = c.i[1] % kBrickSize + kApron, lz = c.i[2] % kBrickSize + kApron;
  return Trilinear(c, [&](int dx, int dy, int dz) {
    return (*brick)[((lz + dz) * kBrickStride + (ly + dy)) * kBrickStride + (lx + dx)];
  });
}

double SampleAt(const Study& voxels, int64_t t, const Vec3& index) {
  const Dims& d = voxels.dims();
  if (!Inside(index, d)) return std::numeric_limits<double>::quiet_NaN();
  const Corner c = CornerOf(index, d);
  const int64_t n[3] = {d.x, d.y, d.z};
  return Trilinear(c, [&](int dx, int dy, int dz) {
    return static_cast<float>(voxels.StoredValue(std::min(c.i[0] + dx, n[0] - 1), std::min(c.i[1] + dy, n[1] - 1),
                                                 std::min(c.i[2] + dz, n[2] - 1), t));
  });
}

double PathLengthMm(const std::vector<Vec3>& points) {
  double len = 0;
  for (size_t i = 1; i < points.size(); ++i) {
    len += Norm({points[i][0] - points[i - 1][0], points[i][1] - points[i - 1][1], points[i][2] - points[i - 1][2]});
  }
  return len;
}

absl::StatusOr<double> PolygonAreaMm2(const std::vector<Vec3>& points) {
  if (points.size() < 3) return absl::InvalidArgumentError("an area needs at least three points");
  // Relative to the first point, so large patient coordinates lose no precision.
  Vec3 sum = {0, 0, 0};
  const Vec3& o = points[0];
  for (size_t i = 1; i + 1 < points.size(); ++i) {
    const Vec3 a = {points[i][0] - o[0], points[i][1] - o[1], points[i][2] - o[2]};
    const Vec3 b = {points[i + 1][0] - o[0], points[i + 1][1] - o[1], points[i + 1][2] - o[2]};
    sum = Add(sum, Cross(a, b));
  }
  return Norm(sum) / 2;
}

}  // namespace voxcast::mpr
