// GL backends are plugins: libvoxcast_gl_egl.so links libEGL + libOpenGL, and
// libvoxcast_gl_osmesa.so links libOSMesa, which must never share a process image with
// libGL/libOpenGL. The server dlopen()s the one it needs, so one binary serves both.
#ifndef VOXCAST_SERVER_RENDER_GL_BACKEND_LOADER_H_
#define VOXCAST_SERVER_RENDER_GL_BACKEND_LOADER_H_

#include <memory>
#include <string>

#include "absl/status/statusor.h"
#include "server/render/render_backend.h"

namespace voxcast {

// "egl" or "osmesa". Unavailable when the plugin or its GL provider cannot be loaded or
// no context can be created; the message says why.
absl::StatusOr<std::unique_ptr<RenderBackend>> LoadGlBackend(const std::string& which);

// The C entry point each plugin exports: creates a backend (context included), or returns
// null and writes a reason into `error` (at most `error_size` bytes, NUL-terminated).
using CreateGlBackendFn = RenderBackend* (*)(char* error, int error_size);
inline constexpr char kCreateGlBackendSymbol[] = "voxcast_create_gl_backend";

}  // namespace voxcast

#endif  // VOXCAST_SERVER_RENDER_GL_BACKEND_LOADER_H_
