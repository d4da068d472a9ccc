// Per-pixel ray-start jitter (issue 19 item 9): each DVR ray starts its samples a fraction
// u in [0, 1) of a step past where it enters the box, u a hash of the pixel and a seed.
//
// Why: with every ray's samples on slabs a fixed distance from the entry face, a smooth
// surface crossed at a slowly changing depth is sampled at a slowly changing phase, and the
// error (a thin opacity ramp hit early or late) shows as concentric "wood-grain" rings.
// Offsetting each ray's start by its own fraction of a step turns that structured error into
// fine noise the eye does not read as shape - standard practice in direct volume rendering
// (interleaved sampling; Engel et al., Real-Time Volume Graphics, 2006, §9.1 "stochastic
// jittering"). It is not in the thesis. The hash is deterministic, so a frame is
// reproducible and a still view does not flicker. MIP and MinIP do not jitter (the
// projection of a ray's maximum has no slab artefact worth the noise; see RenderRequest).
//
// As ray_box.h does for the ray/box rule, the body is one macro compiled here as C++ and
// stringified into kRayJitterGlsl, so the CPU ray caster and the GL shader share one hash.
#ifndef VOXCAST_SERVER_RENDER_RAY_JITTER_H_
#define VOXCAST_SERVER_RENDER_RAY_JITTER_H_

#include <cstdint>

namespace voxcast {

// lowbias32 (C. Wellons' integer hash prospector): full avalanche in 32 bits; the pixel
// (px, py: column and row from the top-left) and the seed are chained through it. The
// result keeps the top 24 bits, which a float holds exactly, so GLSL and C++ agree.
#define VOXCAST_RAY_JITTER_MIX_BODY \
  v ^= v >> 16u;                    \
  v *= 0x7feb352du;                 \
  v ^= v >> 15u;                    \
  v *= 0x846ca68bu;                 \
  v ^= v >> 16u;                    \
  return v;
#define VOXCAST_RAY_JITTER_BODY \
  return float(RayJitterMix(px ^ RayJitterMix(py ^ RayJitterMix(seed))) >> 8u) * (1.0 / 16777216.0);

#define VOXCAST_RAY_JITTER_STR2(...) #__VA_ARGS__
#define VOXCAST_RAY_JITTER_STR(...) VOXCAST_RAY_JITTER_STR2(__VA_ARGS__)

inline uint32_t RayJitterMix(uint32_t v) { VOXCAST_RAY_JITTER_MIX_BODY }

// The fraction of a step, in [0, 1), by which pixel (px, py)'s samples start late.
inline float RayJitter(uint32_t px, uint32_t py, uint32_t seed) {
  VOXCAST_RAY_JITTER_BODY
}

// The same functions in GLSL (uint RayJitterMix(uint), float RayJitter(uint, uint, uint)).
inline constexpr char kRayJitterGlsl[] =
    "uint RayJitterMix(uint v) {\n" VOXCAST_RAY_JITTER_STR(VOXCAST_RAY_JITTER_MIX_BODY) "\n}\n"
    "float RayJitter(uint px, uint py, uint seed) {\n" VOXCAST_RAY_JITTER_STR(VOXCAST_RAY_JITTER_BODY) "\n}\n";

#undef VOXCAST_RAY_JITTER_STR
#undef VOXCAST_RAY_JITTER_STR2
#undef VOXCAST_RAY_JITTER_BODY
#undef VOXCAST_RAY_JITTER_MIX_BODY

}  // namespace voxcast

#endif  // VOXCAST_SERVER_RENDER_RAY_JITTER_H_
