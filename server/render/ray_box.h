// The one ray/box rule of every backend: the CPU ray caster, the KeyImage CPU path, and -
// from the same text - the GLSL of the GL ray caster and the GL KeyImage path.
//
// Convention: a box is half-open, [lo, hi) on every axis, so boxes that share a face
// (bricks, KeyBlocks, a crop box and its outside) partition space: no ray and no sample is
// counted twice or missed where they meet. For a ray o + t d:
//   - on an axis it runs parallel to (|d[a]| below kRayParallel: exactly 0, or the 6e-17 a
//     rotation by 90 degrees leaves) it is inside iff lo[a] <= o[a] < hi[a], both faces moved
//     down by kRayFaceSlack: a ray running along the face lo[a] belongs to the box, one along
//     hi[a] to the box beyond it (it misses this one), however its position was rounded (a
//     KeyBlock's local coordinates and its neighbour's round differently);
//   - on every other axis it crosses the slab between t = (lo - o) / d and (hi - o) / d;
//   - its segment is [t_near, t_far): t_near the last entry, t_far the first exit; it hits
//     iff t_near < t_far (a ray that only touches an edge or a corner, with no length
//     inside, misses);
//   - samples t0 + k * step, k = 0, 1, ..., are taken while they lie before t_far (within
//     kRaySampleSlack of a step): SampleAtOrAfter(t0, t_far, step) of them. A sample on the
//     face where a ray leaves one box and enters the next belongs to the next only.
//
// The C++ and the GLSL functions are one text: the bodies below are macros, compiled here
// as C++ and stringified into kRayBoxGlsl for the shaders (double precision; the shaders
// enable GL_ARB_gpu_shader_fp64), so the backends cannot drift apart.
#ifndef VOXCAST_SERVER_RENDER_RAY_BOX_H_
#define VOXCAST_SERVER_RENDER_RAY_BOX_H_

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>

namespace voxcast {

// Beyond any ray parameter (mm); GLSL has no infinity literal.
inline constexpr double kRayFar = 1e300;
// Samples within this fraction of a step before an exit count as at it (rounding).
inline constexpr double kRaySampleSlack = 1e-9;
// Direction components (index units per mm) below this are parallel to their slab.
inline constexpr double kRayParallel = 1e-12;
// Faces of a slab a ray runs parallel to are decided this far (index units) below the face.
inline constexpr double kRayFaceSlack = 1e-6;

// The shared bodies: valid C++ (std::abs/min/max, std::array) and GLSL (dvec3, built-ins).
#define VOXCAST_RAY_BOX_BODY                                  \
  t_near = -kRayFar;                                          \
  t_far = kRayFar;                                            \
  for (int a = 0; a < 3; ++a) {                               \
    if (abs(d[a]) < kRayParallel) {                           \
      if (!(lo[a] - kRayFaceSlack <= o[a] && o[a] < hi[a] - kRayFaceSlack)) return false; \
      continue;                                               \
    }                                                         \
    double u = (lo[a] - o[a]) / d[a], v = (hi[a] - o[a]) / d[a]; \
    t_near = max(t_near, min(u, v));                          \
    t_far = min(t_far, max(u, v));                            \
  }                                                           \
  return t_near < t_far;
#define VOXCAST_SAMPLE_AT_OR_AFTER_BODY return ceil((t - t0) / step - kRaySampleSlack);

#define VOXCAST_RAY_BOX_STR2(...) #__VA_ARGS__
#define VOXCAST_RAY_BOX_STR(...) VOXCAST_RAY_BOX_STR2(__VA_ARGS__)

// Ray o + t d against the half-open box [lo, hi) (the convention above); false when it
// misses. t_near may be negative (the ray starts inside) - callers clamp it to 0.
inline bool IntersectBox(const std::array<double, 3>& o, const std::array<double, 3>& d,
                         const std::array<double, 3>& lo, const std::array<double, 3>& hi, double& t_near,
                         double& t_far) {
  using std::abs;
  using std::max;
  using std::min;
  VOXCAST_RAY_BOX_BODY
}

// The first k with t0 + k * step at or after t (so the number of samples from t0 before an
// exit at t), within kRaySampleSlack of a step; may be negative when t < t0.
inline double SampleAtOrAfterF(double t0, double t, double step) {
  using std::ceil;
  VOXCAST_SAMPLE_AT_OR_AFTER_BODY
}
inline int64_t SampleAtOrAfter(double t0, double t, double step) {
  return static_cast<int64_t>(SampleAtOrAfterF(t0, t, step));
}

// The same functions in GLSL, for the shaders to paste in (IntersectBox and
// SampleAtOrAfter, the latter returning a double to convert with int()).
inline constexpr char kRayBoxGlsl[] =
    "const double kRayFar = 1e300lf;\n"
    "const double kRaySampleSlack = 1e-9lf;\n"
    "const double kRayParallel = 1e-12lf;\n"
    "const double kRayFaceSlack = 1e-6lf;\n"
    "bool IntersectBox(dvec3 o, dvec3 d, dvec3 lo, dvec3 hi, out double t_near, out double t_far) {\n" VOXCAST_RAY_BOX_STR(
        VOXCAST_RAY_BOX_BODY) "\n}\n"
    "double SampleAtOrAfter(double t0, double t, double step) {\n" VOXCAST_RAY_BOX_STR(
        VOXCAST_SAMPLE_AT_OR_AFTER_BODY) "\n}\n";

#undef VOXCAST_RAY_BOX_STR
#undef VOXCAST_RAY_BOX_STR2
#undef VOXCAST_SAMPLE_AT_OR_AFTER_BODY
#undef VOXCAST_RAY_BOX_BODY

}  // namespace voxcast

#endif  // VOXCAST_SERVER_RENDER_RAY_BOX_H_
