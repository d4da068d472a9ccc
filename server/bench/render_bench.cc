#include "server/bench/render_bench.h"

#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <cstdio>
#include <iostream>
#include <map>

#include <nlohmann/json.hpp>

#include "absl/strings/numbers.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_split.h"
#include "common/base/status_macros.h"
#include "common/metrics/metrics.h"
#include "common/volume/bricks.h"
#include "common/volume/volume_io.h"
#include "server/render/cpu_raycaster.h"
#include "server/api/render_flags.h"
#include "server/render/render_cli.h"

namespace voxcast {
namespace {

struct Case {
  int size;
  RenderMode mode;
  std::vector<uint8_t> reference;  // CPU image, 8-bit RGBA
  // The same view by the CPU ray caster at a quarter of the step (ray-start jitter on, so
  // its own residual error is noise, correlated with neither a jittered nor a fixed-start
  // image): what "accurate" means for the psnr_vs_oversampled_db column. Empty when a
  // quarter step is below kMinRenderStep or the render failed (`oversampled_error` says).
  std::vector<uint8_t> oversampled;
  std::string oversampled_error;
};

// PSNR of `rgba` against `ref`, "inf" when identical, null when there is no reference.
nlohmann::json PsnrJson(int width, int height, const std::vector<uint8_t>& ref, const std::vector<uint8_t>& rgba) {
  if (ref.empty()) return nullptr;
  auto err = CompareImages({width, height, 4, ref}, {width, height, 4, rgba});
  if (!err.ok()) return nullptr;
  return std::isfinite(err->psnr_db) ? nlohmann::json(err->psnr_db) : nlohmann::json("inf");
}

absl::StatusOr<std::vector<int>> ParseInts(const std::string& text, const char* flag) {
  std::vector<int> out;
  for (absl::string_view part : absl::StrSplit(text, ',', absl::SkipEmpty())) {
    int v;
    if (!absl::SimpleAtoi(part, &v) || v < 1 || v > 8192) {
      return absl::InvalidArgumentError(absl::StrCat("--", flag, " entry '", part, "'"));
    }
    out.push_back(v);
  }
  return out;
}

// Renders `frames` timed frames (after one untimed warm-up that uploads the volume and
// compiles shaders) and prints one JSON line.
absl::Status BenchOne(RenderBackend& backend, const Study& study, const std::string& dataset,
                      const std::string& tf_name, RenderRequest req, const Case& c, int frames) {
  StudyBrickSource bricks(study);
  VOXCAST_ASSIGN_OR_RETURN(RenderImage warm, backend.Render(study, bricks, req));
  std::vector<double> ms;
  RenderImage last;
  for (int i = 0; i < frames; ++i) {
    VOXCAST_ASSIGN_OR_RETURN(last, backend.Render(study, bricks, req));
    ms.push_back(last.stats.ms);
  }
  std::sort(ms.begin(), ms.end());
  const std::vector<uint8_t> rgba = last.ToRgba8();
  ImageView ref{req.width, req.height, 4, c.reference};
  ImageView test{req.width, req.height, 4, rgba};
  VOXCAST_ASSIGN_OR_RETURN(ImageError err, CompareImages(ref, test));
  nlohmann::json j = {{"kind", "render"},
                      {"dataset", dataset},
                      {"backend", backend.name()},
                      {"mode", std::string(RenderModeName(req.mode))},
                      {"tf", req.mode == RenderMode::kDvr ? tf_name : ""},
                      {"width", req.width},
                      {"height", req.height},
                      {"skipping", req.skip_bricks},
                      {"frames", frames},
                      {"ms_median", ms[ms.size() / 2]},
                      {"ms_min", ms.front()},
                      {"first_frame_ms", warm.stats.ms},
                      {"bricks_total", last.stats.bricks_total},
                      {"bricks_skipped", last.stats.bricks_skipped},
                      {"samples", last.stats.samples >= 0 ? nlohmann::json(last.stats.samples) : nlohmann::json(nullptr)},
                      {"psnr_vs_reference_db", std::isfinite(err.psnr_db) ? nlohmann::json(err.psnr_db) : nlohmann::json("inf")},
                      {"e_a", err.e_a},
                      {"e_t", err.e_t},
                      {"step", req.step},
                      {"jitter", req.mode == RenderMode::kDvr && req.jitter},
                      {"psnr_vs_oversampled_db", PsnrJson(req.width, req.height, c.oversampled, rgba)},
                      {"oversampled_step", req.step / 4}};
  if (!c.oversampled_error.empty()) j["oversampled_error"] = c.oversampled_error;
  std::cout << j.dump() << std::endl;
  return absl::OkStatus();
}

}  // namespace

int RunRenderBench(const CliArgs& args) {
  const std::string input = args.Get("input", "../shared/data/ct_chest_lidc0314/dicom");
  auto fail = [](const absl::Status& s) {
    std::cerr << "voxcast-server: bench render: " << s.message() << "\n";
    return 1;
  };
  auto study = LoadStudy(input);
  if (!study.ok()) return fail(study.status());
  auto sizes = ParseInts(args.Get("sizes", "256,512,1024"), "sizes");
  if (!sizes.ok()) return fail(sizes.status());
  int frames = 5;
  if (args.options.count("frames") && (!absl::SimpleAtoi(args.Get("frames"), &frames) || frames < 1)) {
    return fail(absl::InvalidArgumentError("--frames must be a positive integer"));
  }
  std::vector<RenderMode> modes;
  for (absl::string_view m : absl::StrSplit(args.Get("modes", "dvr,mip"), ',', absl::SkipEmpty())) {
    auto mode = ParseRenderMode(m);
    if (!mode.ok()) return fail(mode.status());
    modes.push_back(*mode);
  }
  std::vector<std::string> backends = absl::StrSplit(args.Get("backends", "cpu,egl,osmesa"), ',', absl::SkipEmpty());
  auto base = RenderRequestFromArgs(args, *study);
  if (!base.ok()) return fail(base.status());
  // DVR ray-start jitter is on unless --no-jitter (the fixed-start images of before).
  base->jitter = !args.Has("no-jitter");

  // CPU references, skipping on (it changes no sample; the skip-off lines show that).
  std::vector<Case> cases;
  CpuRayCaster reference;
  for (int size : *sizes) {
    for (RenderMode mode : modes) {
      RenderRequest req = *base;
      req.mode = mode;
      req.width = req.height = size;
      StudyBrickSource bricks(*study);
      auto img = reference.Render(*study, bricks, req);
      if (!img.ok()) return fail(img.status());
      Case c{size, mode, img->ToRgba8(), {}, ""};
      RenderRequest fine = req;
      fine.step = req.step / 4;
      fine.jitter = true;
      if (fine.step < kMinRenderStep) {
        c.oversampled_error = absl::StrCat("a quarter step (", fine.step, ") is below the smallest, ", kMinRenderStep);
      } else if (auto ref = reference.Render(*study, bricks, fine); ref.ok()) {
        c.oversampled = ref->ToRgba8();
      } else {
        c.oversampled_error = std::string(ref.status().message());
      }
      cases.push_back(std::move(c));
    }
  }
  // Each backend in a child process: a GL provider's state must not meet another's.
  int status_all = 0;
  for (const std::string& name : backends) {
    std::cout.flush();
    const pid_t pid = fork();
    if (pid < 0) return fail(absl::InternalError("fork failed"));
    if (pid == 0) {
      std::string why;
      auto backend = MakeRenderBackend(name, &why);
      if (!backend.ok()) {
        std::cout << nlohmann::json{{"kind", "render"}, {"backend", name}, {"error", std::string(backend.status().message())}}.dump()
                  << std::endl;
        _exit(0);
      }
      for (const Case& c : cases) {
        for (bool skip : {true, false}) {
          RenderRequest req = *base;
          req.mode = c.mode;
          req.width = req.height = c.size;
          req.skip_bricks = skip;
          if (auto s = BenchOne(**backend, *study, input, args.Get("tf", study->modality == "CT" ? "ct-bone" : "mr-default"),
                                req, c, frames);
              !s.ok()) {
            std::cerr << "voxcast-server: bench render " << name << ": " << s.message() << "\n";
            _exit(1);
          }
        }
      }
      std::cout.flush();
      _exit(0);
    }
    int status = 0;
    waitpid(pid, &status, 0);
    if (!WIFEXITED(status) || WEXITSTATUS(status) != 0) status_all = 1;
  }
  return status_all;
}

}  // namespace voxcast
