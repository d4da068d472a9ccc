// The EGL plugin (libvoxcast_gl_egl.so): a GL 3.3 core context without any window system.
// A GPU exposed through EGL_EXT_platform_device is preferred; otherwise Mesa's surfaceless
// platform (llvmpipe here), which needs neither an X server nor environment variables.
#include <EGL/egl.h>
#include <EGL/eglext.h>

#define GL_GLEXT_PROTOTYPES 1
#include <GL/glcorearb.h>

#include <cstring>
#include <memory>
#include <string>

#include "server/render/gl/gl_raycaster.h"
#include "server/render/gl_backend_loader.h"

namespace voxcast {
namespace {

bool HasExtension(const char* list, const char* name) {
  if (!list) return false;
  const size_t n = std::strlen(name);
  for (const char* p = list; (p = std::strstr(p, name)) != nullptr; p += n) {
    if ((p == list || p[-1] == ' ') && (p[n] == ' ' || p[n] == '\0')) return true;
  }
  return false;
}

class EglContext final : public GlContext {
 public:
  ~EglContext() override {
    if (display_ != EGL_NO_DISPLAY) {
      eglMakeCurrent(display_, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT);
      if (context_ != EGL_NO_CONTEXT) eglDestroyContext(display_, context_);
      eglTerminate(display_);
    }
  }

  bool Init(std::string* error) {
    const char* client = eglQueryString(EGL_NO_DISPLAY, EGL_EXTENSIONS);
    auto get_display = reinterpret_cast<PFNEGLGETPLATFORMDISPLAYEXTPROC>(eglGetProcAddress("eglGetPlatformDisplayEXT"));
    // 1. A hardware device (NVIDIA's EGL, or Mesa on a DRM GPU).
    if (get_display && HasExtension(client, "EGL_EXT_platform_device")) {
      auto query = reinterpret_cast<PFNEGLQUERYDEVICESEXTPROC>(eglGetProcAddress("eglQueryDevicesEXT"));
      auto query_string = reinterpret_cast<PFNEGLQUERYDEVICESTRINGEXTPROC>(eglGetProcAddress("eglQueryDeviceStringEXT"));
      EGLDeviceEXT devices[16];
      EGLint n = 0;
      if (query && query(16, devices, &n)) {
        for (EGLint i = 0; i < n && display_ == EGL_NO_DISPLAY; ++i) {
          const char* ext = query_string ? query_string(devices[i], EGL_EXTENSIONS) : nullptr;
          if (HasExtension(ext, "EGL_MESA_device_software")) continue;  // llvmpipe: use surfaceless below
          EGLDisplay d = get_display(EGL_PLATFORM_DEVICE_EXT, devices[i], nullptr);
          if (d != EGL_NO_DISPLAY && TryDisplay(d)) display_ = d;
        }
      }
    }
    // 2. Mesa's surfaceless platform.
    if (display_ == EGL_NO_DISPLAY) {
      EGLDisplay d = eglGetPlatformDisplay(EGL_PLATFORM_SURFACELESS_MESA, EGL_DEFAULT_DISPLAY, nullptr);
      if (d != EGL_NO_DISPLAY && TryDisplay(d)) display_ = d;
    }
    if (display_ == EGL_NO_DISPLAY) {
      *error = "no EGL display offers a GL 3.3 core context (tried devices and EGL_PLATFORM_SURFACELESS_MESA)";
      return false;
    }
    return true;
  }

  std::string name() const override { return "egl"; }
  std::string renderer() const override { return renderer_; }
  bool MakeCurrent() override {
    return eglMakeCurrent(display_, EGL_NO_SURFACE, EGL_NO_SURFACE, context_) == EGL_TRUE;
  }

 private:
  bool TryDisplay(EGLDisplay d) {
    EGLint major = 0, minor = 0;
    if (!eglInitialize(d, &major, &minor)) return false;
    if (!eglBindAPI(EGL_OPENGL_API)) {
      eglTerminate(d);
      return false;
    }
    const EGLint config_attribs[] = {EGL_RENDERABLE_TYPE, EGL_OPENGL_BIT, EGL_NONE};
    EGLConfig config;
    EGLint count = 0;
    const bool configless = HasExtension(eglQueryString(d, EGL_EXTENSIONS), "EGL_KHR_no_config_context");
    if (!eglChooseConfig(d, config_attribs, &config, 1, &count) || count < 1) {
      if (!configless) {
        eglTerminate(d);
        return false;
      }
      config = nullptr;  // EGL_NO_CONFIG_KHR
    }
    const EGLint ctx_attribs[] = {EGL_CONTEXT_MAJOR_VERSION, 3, EGL_CONTEXT_MINOR_VERSION, 3,
                                  EGL_CONTEXT_OPENGL_PROFILE_MASK, EGL_CONTEXT_OPENGL_CORE_PROFILE_BIT, EGL_NONE};
    EGLContext c = eglCreateContext(d, config, EGL_NO_CONTEXT, ctx_attribs);
    if (c == EGL_NO_CONTEXT) {
      eglTerminate(d);
      return false;
    }
    if (!eglMakeCurrent(d, EGL_NO_SURFACE, EGL_NO_SURFACE, c)) {
      eglDestroyContext(d, c);
      eglTerminate(d);
      return false;
    }
    context_ = c;
    const char* r = reinterpret_cast<const char*>(glGetString(GL_RENDERER));
    renderer_ = r ? r : "?";
    return true;
  }

  EGLDisplay display_ = EGL_NO_DISPLAY;
  EGLContext context_ = EGL_NO_CONTEXT;
  std::string renderer_;
};

}  // namespace
}  // namespace voxcast

extern "C" __attribute__((visibility("default"))) voxcast::RenderBackend* voxcast_create_gl_backend(char* error,
                                                                                                   int error_size) {
  return voxcast::CreatePluginBackend<voxcast::EglContext>(error, error_size);
}
