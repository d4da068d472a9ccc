// GL ray caster shared by the EGL and OSMesa plugins: the same rays, samples, transfer
// table and compositing as the CPU reference, as a GLSL 3.30 fragment shader over a
// full-screen triangle into a float framebuffer.
//
// Volume: one 3-D texture per (study, frame), 16-bit normalised for integer data (stored -
// minimum), 32-bit float otherwise; only the bricks a request needs are uploaded (each with
// the two-voxel apron its samples and gradients read), and uploaded bricks are remembered,
// so a new transfer function uploads just the bricks it newly needs. A brick occupancy
// texture lets rays jump over bricks that are not needed, and per-brick min/max textures
// let MIP/MinIP rays jump over bricks that cannot change their result.
#ifndef VOXCAST_SERVER_RENDER_GL_GL_RAYCASTER_H_
#define VOXCAST_SERVER_RENDER_GL_GL_RAYCASTER_H_

#include <algorithm>
#include <memory>
#include <string>

#include "server/render/render_backend.h"

namespace voxcast {

// Makes a GL 3.3 core context current on the calling thread.
class GlContext {
 public:
  virtual ~GlContext() = default;
  virtual std::string name() const = 0;  // "egl" or "osmesa"
  virtual std::string renderer() const = 0;  // GL_RENDERER, for logs and benchmarks
  virtual bool MakeCurrent() = 0;
};

// Creates the backend over `context` (compiles shaders); null with `error` set on failure.
RenderBackend* CreateGlRayCaster(std::unique_ptr<GlContext> context, std::string* error);

// The body of each plugin's voxcast_create_gl_backend: initialises a `Context` (which has
// `bool Init(std::string*)`) and the ray caster over it, or copies the reason into `error`.
template <typename Context>
RenderBackend* CreatePluginBackend(char* error, int error_size) {
  std::string why;
  auto context = std::make_unique<Context>();
  RenderBackend* backend = nullptr;
  if (context->Init(&why)) backend = CreateGlRayCaster(std::move(context), &why);
  if (!backend && error && error_size > 0) {
    const size_t n = std::min(why.size(), static_cast<size_t>(error_size) - 1);
    why.copy(error, n);
    error[n] = '\0';
  }
  return backend;
}

}  // namespace voxcast

#endif  // VOXCAST_SERVER_RENDER_GL_GL_RAYCASTER_H_
