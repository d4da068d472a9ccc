// KeyImage rendering and composition on GL (thesis §2.2.2): the rules of
// server/render/keyimage_ops.h on the GPU.
#ifndef VOXCAST_SERVER_RENDER_GL_GL_KEYIMAGE_H_
#define VOXCAST_SERVER_RENDER_GL_GL_KEYIMAGE_H_

#include <memory>

#include "server/render/keyimage_ops.h"

namespace voxcast {

class GlContext;

// KeyImageOps over `context` (which must outlive them); every call makes it current on the
// calling thread first. Null for a null context. Where the GL cannot provide what the ops
// need (a shader that does not compile, a missing feature) the ops returned say so, with the
// reason, from every call that returns a status.
std::unique_ptr<KeyImageOps> CreateGlKeyImageOps(GlContext* context);

// Whether the current context lists the extension `name` (both GL programs need
// GL_ARB_gpu_shader_fp64: the ray/box rule runs in double precision, ray_box.h).
bool HasGlExtension(const char* name);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_RENDER_GL_GL_KEYIMAGE_H_
