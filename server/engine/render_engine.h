// The rendering engine every front end calls (the gRPC RenderService, the command line's
// sessions, the web gateway): typed requests in (server/api/requests.h), typed results out
// (server/api/results.h), no transport in between.
//
// Rendering runs on render workers (by default one per core), each with its own backends (one
// GL context per worker thread: a hardware GL device through EGL or OSMesa, else the CPU ray
// caster, which on the CPU is faster than a software rasterizer), fed by one
// RenderScheduler (render_scheduler.h): coarse frames of moving sessions first, then
// interactive frames, then large ones, in arrival order within each, so sessions share the
// workers fairly and any worker renders any study. A study's encoding is opened once
// (volumes.h); its KeyImages (KeyBlock studies, thesis §2.2.2) live on one worker, where its
// KeyImage renders run. Compressed encodings are decoded on demand, brick by brick, through
// one byte-budgeted BrickCache (server/cache/brick_cache.h); bricks outside the crop box or
// transparent under the transfer function are neither decoded nor sampled. The budget
// counts what the workers' GL backends keep (textures) and the open originals' voxels too:
// decoded bricks are evicted for them, and past half the budget the backends let go.
#ifndef VOXCAST_SERVER_ENGINE_RENDER_ENGINE_H_
#define VOXCAST_SERVER_ENGINE_RENDER_ENGINE_H_

#include <chrono>
#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "absl/status/statusor.h"
#include "absl/strings/string_view.h"
#include "server/api/requests.h"
#include "server/api/results.h"
#include "server/cache/brick_cache.h"
#include "server/engine/analysis.h"
#include "server/engine/render_scheduler.h"
#include "server/engine/volumes.h"
#include "server/store/study_store.h"

namespace voxcast {

// What a full-quality frame at rest that names no encoding (EncodingChoice::kNewest) is drawn
// from (serve --full-quality-source).
enum class FullQualitySource {
  // The original where it is stored (lossless, what is read for a diagnosis); moving and
  // coarse frames and previews keep the newest encoding, whose bricks decode faster than an
  // original loads.
  kOriginal,
  // The newest encoding for every frame (what voxcast did before the policy existed).
  kBestEncoding,
};
// "original", "best-encoding"; InvalidArgument naming both otherwise.
absl::StatusOr<FullQualitySource> ParseFullQualitySource(absl::string_view name);
const char* FullQualitySourceName(FullQualitySource s);

struct RenderEngineOptions {
  uint64_t cache_bytes = uint64_t{1} << 30;  // decoded bricks, all studies together
  std::string backend;                        // default backend: "" = a hardware GL device, else CPU
  int workers = 0;                            // render workers (GL contexts); 0: the cores available
  int max_open_volumes = 8;                   // opened encodings kept (least recently used go)
  int max_designed_tfs = 4;                   // automatic transfer functions kept (LRU)
  int max_vessel_trees = 4;                   // modelled vessel trees kept (LRU)
  int64_t max_pixels = int64_t{4096} * 4096;  // largest frame (width x height) a request may ask for
  FullQualitySource full_quality_source = FullQualitySource::kOriginal;
};

class RenderEngine {
 public:
  // `store` must outlive the engine.
  explicit RenderEngine(StudyStore& store, RenderEngineOptions options = {});
  ~RenderEngine();
  RenderEngine(const RenderEngine&) = delete;
  RenderEngine& operator=(const RenderEngine&) = delete;

  // Validates `call` (ValidateRenderCall, and the server's --max-pixels) and renders it.
  // `coarse`: at half width and height as JPEG (a moving view); from the coarse level
  // (method "coarse level") where that has as many voxels across as the frame pixels.
  // A call naming no codec reads what options().full_quality_source says. The frame says
  // what it was drawn from (FrameResult::source), its edges' patient directions and its
  // pixel size, and has what `call.burn_in` asks for burned in (a burn-in that cannot be
  // drawn, for want of the font, leaves the frame as rendered and its note says so).
  // `prefetch_next`: in 4-D playback, decode the bricks the same view needs in the next
  // frame while this one travels.
  absl::StatusOr<FrameResult> Render(RenderCall call, bool coarse, bool prefetch_next);

  // A preview of `call` from the encoding's coarse level, for a study no frame has been
  // rendered from since it opened (a cold first frame; 4-D playback after it is kept warm by
  // prefetching and gets none): rendered at half width and
  // height from ESW's cube means (VolumeSet::Coarse), a quarter of the samples along each
  // ray with the opacity corrected to match the full frame's per millimetre; JPEG (WebP in
  // a WebP session). nullopt where there is
  // nothing to preview: a frame was rendered before, the encoding has no coarse level
  // (original, KeyBlock), or the call draws what a coarse level cannot (per-voxel cluster
  // classification, flow, KeyImages). The full frame is Render's.
  absl::StatusOr<std::optional<FrameResult>> Preview(RenderCall call);
  // Values at points of a study and the distance and area they span (MeasureCall): from the
  // bricks the points fall in only, trilinear, in real units (HU for CT).
  absl::StatusOr<MeasureResult> Measure(const MeasureCall& call);
  // Thesis ch. 4 on a frame decoded whole; the design is kept for ClusterTfSpec renders.
  absl::StatusOr<DesignedTfResult> DesignTf(const DesignTfCall& call);
  // Thesis §5.1 on a frame decoded whole; the tree is kept for FlowSpec renders.
  absl::StatusOr<VesselTreeResult> ModelVessels(const ModelVesselsCall& call);

  // The default backend's name and renderer ("cpu", "voxcast CPU ray caster"; "egl", a GPU's
  // GL_RENDERER), made on a worker as a render would make it (server-info reports it).
  absl::StatusOr<std::pair<std::string, std::string>> DefaultBackend();

  // Makes every worker's default backend now, in the background (an EGL display and
  // context take a few hundred milliseconds to make, which a first frame should not wait
  // for). A render that comes first waits for its worker's as it would have made it.
  void WarmUp();

  // Forgets an opened study (after it was deleted or re-encoded).
  void Forget(const std::string& study_id) { volumes_->Forget(study_id); }
  BrickCacheStats cache_stats() const { return cache_.stats(); }
  int workers() const { return scheduler_->workers(); }
  const RenderEngineOptions& options() const { return options_; }

  struct Worker;

 private:
  // What every frame says of its image, of what drew it and of its source (`source`);
  // the burn-in is applied to `image` before it is encoded. Returns what the note adds.
  std::string FillFrame(RenderImage& image, const RenderCall& call, SourceFacts source, const std::string& backend,
                        const std::string& renderer, FrameResult& out) const;
  // Whether a full frame of `call` at rest (not `coarse`) reads the original in place of the
  // newest encoding (FullQualitySource::kOriginal).
  bool OriginalAtRest(const RenderCall& call, bool coarse) const;
  // A slice (call.slice): from the original's voxels, or from the bricks the slab crosses
  // (decoded on demand through the cache); on the calling thread, the bricks in parallel.
  absl::StatusOr<FrameResult> RenderSlice(RenderCall call, bool coarse);
  absl::StatusOr<FrameResult> RenderFromCoarse(const RenderCall& call, Volume& vol,
                                               std::chrono::steady_clock::time_point t_call, double open_ms);
  // Renders the validated `call` on a worker into `image`.
  absl::Status RenderOnWorker(int worker, Volume& vol, const RenderCall& call, const RenderRequest& req, bool coarse,
                              bool prefetch, RenderImage& image, std::string& backend_name, std::string& renderer);
  absl::Status RenderFlow(RenderBackend& backend, Volume& vol, const RenderCall& call, const RenderRequest& req,
                          bool coarse, RenderImage& image);

  StudyStore& store_;
  RenderEngineOptions options_;
  BrickCache cache_;
  std::string instance_;  // "HOST/PID", in every frame
  std::vector<std::unique_ptr<Worker>> workers_;  // per worker of `scheduler_`
  std::unique_ptr<RenderScheduler> scheduler_;
  std::unique_ptr<VolumeSet> volumes_;
  TfDesigns tfs_;
  VesselTrees trees_;
  std::mutex default_mu_;
  std::optional<std::pair<std::string, std::string>> default_backend_;  // once known
  std::thread warm_up_;  // WarmUp's
};

}  // namespace voxcast

#endif  // VOXCAST_SERVER_ENGINE_RENDER_ENGINE_H_
