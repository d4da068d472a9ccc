// The OSMesa plugin (libvoxcast_gl_osmesa.so): Mesa's off-screen GL, for hosts without a
// usable EGL. It links libOSMesa, never libGL/libOpenGL (they must not share a process
// image), which is why it is a plugin of its own.
#include <GL/osmesa.h>

#define GL_GLEXT_PROTOTYPES 1
#include <GL/glcorearb.h>

#include <cstring>
#include <memory>
#include <string>
#include <vector>

#include "server/render/gl/gl_raycaster.h"
#include "server/render/gl_backend_loader.h"

namespace voxcast {
namespace {

class OsMesaContext final : public GlContext {
 public:
  ~OsMesaContext() override {
    if (context_) OSMesaDestroyContext(context_);
  }

  bool Init(std::string* error) {
    const int attribs[] = {OSMESA_FORMAT, OSMESA_RGBA, OSMESA_DEPTH_BITS, 0, OSMESA_PROFILE, OSMESA_CORE_PROFILE,
                           OSMESA_CONTEXT_MAJOR_VERSION, 3, OSMESA_CONTEXT_MINOR_VERSION, 3, 0};
    context_ = OSMesaCreateContextAttribs(attribs, nullptr);
    if (!context_) {
      *error = "OSMesaCreateContextAttribs failed for a GL 3.3 core context";
      return false;
    }
    if (!MakeCurrent()) {
      *error = "OSMesaMakeCurrent failed";
      return false;
    }
    const char* r = reinterpret_cast<const char*>(glGetString(GL_RENDERER));
    renderer_ = r ? r : "?";
    return true;
  }

  std::string name() const override { return "osmesa"; }
  std::string renderer() const override { return renderer_; }
  // Rendering goes to framebuffer objects; the default buffer is a 1x1 placeholder.
  bool MakeCurrent() override { return OSMesaMakeCurrent(context_, pixel_, GL_UNSIGNED_BYTE, 1, 1) == GL_TRUE; }

 private:
  OSMesaContext context_ = nullptr;
  unsigned char pixel_[4] = {};
  std::string renderer_;
};

}  // namespace
}  // namespace voxcast

extern "C" __attribute__((visibility("default"))) voxcast::RenderBackend* voxcast_create_gl_backend(char* error,
                                                                                                   int error_size) {
  return voxcast::CreatePluginBackend<voxcast::OsMesaContext>(error, error_size);
}
