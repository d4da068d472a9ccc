#include "server/render/gl_backend_loader.h"

#include <dlfcn.h>
#include <unistd.h>

#include <climits>
#include <filesystem>

#include "absl/strings/str_cat.h"

namespace voxcast {
namespace {

// Plugins sit beside the executable (build/), or where VOXCAST_PLUGIN_DIR says.
std::string PluginDir() {
  if (const char* env = std::getenv("VOXCAST_PLUGIN_DIR"); env && *env) return env;
  char buf[PATH_MAX];
  const ssize_t n = readlink("/proc/self/exe", buf, sizeof(buf) - 1);
  if (n <= 0) return ".";
  buf[n] = '\0';
  return std::filesystem::path(buf).parent_path().string();
}

}  // namespace

absl::StatusOr<std::unique_ptr<RenderBackend>> LoadGlBackend(const std::string& which) {
  if (which != "egl" && which != "osmesa") {
    return absl::InvalidArgumentError(absl::StrCat("unknown GL backend '", which, "'"));
  }
  const std::string path = absl::StrCat(PluginDir(), "/libvoxcast_gl_", which, ".so");
  // RTLD_LOCAL: the plugin's GL symbols stay its own.
  void* handle = dlopen(path.c_str(), RTLD_NOW | RTLD_LOCAL);
  if (!handle) return absl::UnavailableError(absl::StrCat("cannot load ", path, ": ", dlerror()));
  auto create = reinterpret_cast<CreateGlBackendFn>(dlsym(handle, kCreateGlBackendSymbol));
  if (!create) return absl::UnavailableError(absl::StrCat(path, " has no ", kCreateGlBackendSymbol));
  char error[512] = {};
  RenderBackend* backend = create(error, sizeof(error));
  if (!backend) return absl::UnavailableError(absl::StrCat(which, " context: ", error));
  // The plugin stays loaded for the life of the process (its code runs the backend).
  return std::unique_ptr<RenderBackend>(backend);
}

}  // namespace voxcast
