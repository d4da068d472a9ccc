#include "server/render/gl/gl_keyimage.h"

namespace voxcast {

// Placeholder until the GL implementation lands: no GL KeyImage ops.
std::unique_ptr<KeyImageOps> CreateGlKeyImageOps(GlContext*) { return nullptr; }

}  // namespace voxcast
