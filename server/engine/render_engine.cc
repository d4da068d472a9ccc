#include "server/engine/render_engine.h"

#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <map>

#include "absl/strings/escaping.h"
#include "absl/strings/str_cat.h"
#include "common/base/heap.h"
#include "common/base/status_macros.h"
#include "server/api/source_facts.h"
#include "server/engine/frame_encoding.h"
#include "server/render/image_io.h"
#include "server/render/keyimage.h"
#include "server/render/overlay.h"
#include "server/render/render_backend.h"
#include "server/render/render_cli.h"
#include "server/render/trails.h"

namespace voxcast {
namespace {

using Clock = std::chrono::steady_clock;

// Frames above this many pixels return their memory when done (common/base/heap.h).
constexpr int64_t kLargeFramePixels = int64_t{2048} * 2048;

double MsSince(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }

std::string InstanceName() {
  char host[256] = {0};
  if (gethostname(host, sizeof(host) - 1) != 0) host[0] = 0;
  return absl::StrCat(host, "/", getpid());
}

// Whether the volume's coarse level (ESW cube means, KeyBlock means) has at least as many
// voxels along its longest axis as a `width` x `height` frame has pixels along its longest.
bool CoarseLevelCovers(const Volume& vol, int width, int height) {
  const Dims& d = vol.study().dims();
  std::array<int64_t, 3> f;
  if (vol.esw) f = {esw::kCubeEdge, esw::kCubeEdge, esw::kCubeEdge};
  else if (vol.kbk) f = {vol.kbk->index().block[0], vol.kbk->index().block[1], vol.kbk->index().block[2]};
  else return false;
  const int64_t longest = std::max({(d.x + f[0] - 1) / f[0], (d.y + f[1] - 1) / f[1], (d.z + f[2] - 1) / f[2]});
  return longest >= std::max(width, height);
}

// The facts of the encoding `vol` reads.
SourceFacts SourceOf(const Volume& vol) {
  return SourceFactsOf(vol.encoding, vol.study().rescale_slope, vol.info.modality);
}

// `note` with `more` after it.
std::string WithNote(std::string note, const std::string& more) {
  if (more.empty()) return note;
  return note.empty() ? more : absl::StrCat(note, "; ", more);
}

}  // namespace

absl::StatusOr<FullQualitySource> ParseFullQualitySource(absl::string_view name) {
  if (name == "original") return FullQualitySource::kOriginal;
  if (name == "best-encoding") return FullQualitySource::kBestEncoding;
  return absl::InvalidArgumentError(
      absl::StrCat("full-quality-source '", absl::CEscape(name.substr(0, 32)), "': use original or best-encoding"));
}

const char* FullQualitySourceName(FullQualitySource s) {
  return s == FullQualitySource::kOriginal ? "original" : "best-encoding";
}

// What one render worker keeps: its backends (GL contexts live on the thread that made them;
// only that worker's thread touches them).
struct RenderEngine::Worker {
  std::map<std::string, std::unique_ptr<RenderBackend>> backends;
  std::string default_backend;

  // The backend named `name` ("" = the default), made on first use on this thread.
  absl::StatusOr<RenderBackend*> Backend(const std::string& name) {
    const std::string key = name.empty() ? default_backend : name;
    if (auto it = backends.find(key); it != backends.end()) return it->second.get();
    std::string why;
    VOXCAST_ASSIGN_OR_RETURN(std::unique_ptr<RenderBackend> b, MakeRenderBackend(key, &why));
    RenderBackend* raw = b.get();
    backends[key] = std::move(b);
    return raw;
  }

  uint64_t ResidentBytes() const {
    uint64_t b = 0;
    for (const auto& [name, backend] : backends) b += backend->resident_bytes();
    return b;
  }
};

RenderEngine::RenderEngine(StudyStore& store, RenderEngineOptions options)
    : store_(store),
      options_(std::move(options)),
      cache_(options_.cache_bytes),
      instance_(InstanceName()),
      tfs_(options_.max_designed_tfs),
      trees_(options_.max_vessel_trees) {
  const int n = options_.workers > 0 ? options_.workers : AvailableCores();
  for (int i = 0; i < n; ++i) {
    auto w = std::make_unique<Worker>();
    w->default_backend = options_.backend;
    workers_.push_back(std::move(w));
  }
  scheduler_ = std::make_unique<RenderScheduler>(n, [this](int w) {
    workers_[w]->backends.clear();  // on the worker's own thread, where its GL contexts live
    cache_.SetExternal(absl::StrCat("worker/", w), 0);
  });
  volumes_ = std::make_unique<VolumeSet>(store_, cache_, n, options_.max_open_volumes);
}

RenderEngine::~RenderEngine() {
  if (warm_up_.joinable()) warm_up_.join();
  volumes_.reset();
  scheduler_.reset();  // finishes running renders, joins the workers
}

namespace {

// MIP, MinIP and average show values through a grey window (DVR and flow trails do not).
bool IsProjection(const RenderCall& call) { return call.view.mode != RenderMode::kDvr && !call.flow; }

// Projections: the window the call names goes into the request; without one, the image is
// windowed after it renders by its own percentiles (`auto_window`).
void ApplyNamedWindow(RenderCall& call, bool& auto_window) {
  auto_window = false;
  if (!IsProjection(call)) return;
  if (std::optional<mpr::Window> w = NamedWindow(call)) {
    call.view.window = w->width;
    call.view.level = w->centre;
  } else {
    auto_window = true;
  }
}

// The window a projection frame was drawn with, after AutoWindowProjection where it applies.
void WindowProjection(const RenderCall& call, bool auto_window, RenderImage& image, std::pair<double, double> range,
                      const Study& study, FrameResult& out) {
  if (!IsProjection(call)) return;
  if (auto_window) {
    if (std::optional<mpr::Window> w = AutoWindowProjection(image, range, study)) out.window = {{w->width, w->centre}};
  } else if (call.view.window && call.view.level) {
    out.window = {{*call.view.window, *call.view.level}};
  }
}

}  // namespace

absl::StatusOr<FrameResult> RenderEngine::Render(RenderCall call, bool coarse, bool prefetch_next) {
  if (call.slice) return RenderSlice(std::move(call), coarse);
  const auto t_call = Clock::now();
  RenderRequest& req = call.view;
  // What needs no study is refused before the store is asked or an encoding opened.
  VOXCAST_RETURN_IF_ERROR(ValidateRenderView(call));
  if (static_cast<int64_t>(req.width) * req.height > options_.max_pixels) {
    return absl::ResourceExhaustedError(absl::StrCat("size ", req.width, "x", req.height, " is ",
                                                     static_cast<int64_t>(req.width) * req.height,
                                                     " pixels; this server renders at most ", options_.max_pixels,
                                                     " (serve --max-pixels)"));
  }
  VOXCAST_ASSIGN_OR_RETURN(std::shared_ptr<Volume> vol,
                           volumes_->Open(call.study_id, call.codec, OriginalAtRest(call, coarse)));
  const double open_ms = MsSince(t_call);
  VOXCAST_RETURN_IF_ERROR(ValidateRenderCall(call, vol->facts(), TfSources::kPresetOrJson));
  bool auto_window = false;
  ApplyNamedWindow(call, auto_window);
  // Level of detail: a moving view of a study with more coarse-level voxels across than the
  // coarse frame has pixels is drawn from the coarse level; the full frame at rest from the
  // bricks. Cost then follows what the frame can show, not the study's size.
  if (coarse && !call.cluster_tf && !call.flow && CoarseLevelCovers(*vol, req.width / 2, req.height / 2)) {
    VOXCAST_ASSIGN_OR_RETURN(FrameResult out, RenderFromCoarse(call, *vol, t_call, open_ms));
    out.method = "coarse level";
    return out;
  }
  if (coarse) req.width = std::max(1, req.width / 2), req.height = std::max(1, req.height / 2);
  if (call.cluster_tf) {
    VOXCAST_ASSIGN_OR_RETURN(req.classification, tfs_.Classification(*call.cluster_tf, call.study_id, req.frame));
  }
  const BrickCacheStats before = cache_.stats();
  RenderImage image;
  std::string backend_name, renderer;
  const bool keyimages = vol->kbk && call.keyimages && !call.cluster_tf && !call.flow;
  const bool prefetch = prefetch_next && vol->decoding && !keyimages && req.frame + 1 < vol->info.dims.t;
  RenderScheduler::Task task;
  task.priority = coarse ? RenderScheduler::kCoarse
                  : static_cast<int64_t>(req.width) * req.height > kLargeFramePixels ? RenderScheduler::kLarge
                                                                                     : RenderScheduler::kInteractive;
  task.affinity = absl::StrCat(vol->encoding.key, "/", vol->encoding.created_unix_ms);
  if (keyimages) task.pinned_worker = static_cast<int>(vol->worker);
  Clock::time_point t_start;
  const auto t_queued = Clock::now();
  task.run = [&](int worker) {
    t_start = Clock::now();
    return RenderOnWorker(worker, *vol, call, req, coarse, prefetch, image, backend_name, renderer);
  };
  VOXCAST_RETURN_IF_ERROR(scheduler_->Run(std::move(task)));
  const BrickCacheStats after = cache_.stats();
  {
    std::lock_guard<std::mutex> lock(vol->coarse_mu);
    vol->drawn = true;
  }

  FrameResult out;
  WindowProjection(call, auto_window, image, vol->source->StudyRange(), vol->study(), out);
  const std::string burn_note = FillFrame(image, call, SourceOf(*vol), backend_name, renderer, out);
  const auto t_encode = Clock::now();
  absl::StatusOr<std::string> file = EncodeFrame(image, call, coarse, out.format);
  if (!file.ok()) return file.status();
  out.image = *std::move(file);
  out.encode_ms = MsSince(t_encode);
  out.frame = req.frame;
  out.coarse = coarse;
  out.method = image.stats.method;
  out.note = WithNote(image.stats.note, burn_note);
  out.cache_hits = after.hits - before.hits;
  out.cache_misses = after.misses - before.misses;
  out.timings.open_ms = open_ms;
  out.timings.wait_ms = std::chrono::duration<double, std::milli>(t_start - t_queued).count();
  if (image.stats.method == "keyimage") {
    // KeyImages (§2.2.2): visiting the table and gathering voxels is the plan and the
    // bricks; ray casting the new KeyImages and composing them, the cast.
    out.timings.bricks_ms = image.stats.prepare_ms;
    out.timings.cast_ms = image.stats.keyimage_ms + image.stats.compose_ms;
  } else {
    out.timings.plan_ms = image.stats.plan_ms;
    out.timings.bricks_ms = image.stats.bricks_ms;
    out.timings.cast_ms = image.stats.cast_ms;
  }
  out.timings.encode_ms = out.encode_ms;
  out.timings.total_ms = MsSince(t_call);
  // A frame far above interactive sizes leaves its buffers' pages to the kernel.
  if (static_cast<int64_t>(image.width) * image.height > kLargeFramePixels) {
    image = RenderImage();
    ReturnFreedMemory();
  }
  return out;
}

absl::StatusOr<std::optional<FrameResult>> RenderEngine::Preview(RenderCall call) {
  const auto t_call = Clock::now();
  if (call.cluster_tf || call.flow) return std::nullopt;
  VOXCAST_RETURN_IF_ERROR(ValidateRenderView(call));
  if (static_cast<int64_t>(call.view.width) * call.view.height > options_.max_pixels) return std::nullopt;  // Render says why
  // The preview's from the newest encoding's coarse level; the full frame after it may read
  // the original (OriginalAtRest).
  VOXCAST_ASSIGN_OR_RETURN(std::shared_ptr<Volume> vol, volumes_->Open(call.study_id, call.codec));
  const double open_ms = MsSince(t_call);
  if (!vol->esw && !vol->kbk) return std::nullopt;
  VOXCAST_RETURN_IF_ERROR(ValidateRenderCall(call, vol->facts(), TfSources::kPresetOrJson));
  if (call.slice) return std::nullopt;  // a slice reads few bricks: no preview needed
  // Not cold: what the full frame reads has drawn before (its bricks are (being) decoded, or
  // the original is loaded).
  VOXCAST_ASSIGN_OR_RETURN(const bool drawn,
                           volumes_->OpenAndDrawn(call.study_id, call.codec, OriginalAtRest(call, /*coarse=*/false)));
  if (drawn) return std::nullopt;
  VOXCAST_ASSIGN_OR_RETURN(FrameResult out, RenderFromCoarse(call, *vol, t_call, open_ms));
  out.more_follows = true;
  return out;
}

bool RenderEngine::OriginalAtRest(const RenderCall& call, bool coarse) const {
  return !coarse && call.codec == EncodingChoice::kNewest &&
         options_.full_quality_source == FullQualitySource::kOriginal;
}

std::string RenderEngine::FillFrame(RenderImage& image, const RenderCall& call, SourceFacts source,
                                    const std::string& backend, const std::string& renderer, FrameResult& out) const {
  out.width = image.width;
  out.height = image.height;
  out.render_ms = image.stats.ms;
  out.backend = backend;
  out.renderer = renderer;
  out.server = instance_;
  out.bricks_total = image.stats.bricks_total;
  out.bricks_skipped = image.stats.bricks_skipped;
  const FrameAnnotations a = AnnotationsOf(source, image.placement);
  out.source = std::move(source);
  out.edges = a.edges;
  out.mm_per_pixel = a.mm_per_pixel;
  const absl::Status burned = BurnInAnnotations(image, a, call.burn_in);
  return burned.ok() ? std::string() : absl::StrCat("served without its burn-in: ", burned.message());
}

// The frame `call` asks for, at half its width and height, from the volume's coarse level.
absl::StatusOr<FrameResult> RenderEngine::RenderFromCoarse(const RenderCall& call, Volume& volume,
                                                           Clock::time_point t_call, double open_ms) {
  Volume* vol = &volume;
  const auto t_level = Clock::now();
  VOXCAST_ASSIGN_OR_RETURN(std::shared_ptr<const CoarseLevel> level, VolumeSet::Coarse(*vol, call.view.frame));
  const double level_ms = MsSince(t_level);
  const std::array<int, 3>& f = level->factor;
  bool auto_window = false;
  RenderCall windowed = call;
  ApplyNamedWindow(windowed, auto_window);
  RenderRequest req = windowed.view;
  req.width = std::max(1, req.width / 2);
  req.height = std::max(1, req.height / 2);
  // Steps are in units of the smallest spacing, `f` times the frame's on the coarse grid:
  // the same step takes fewer samples along each ray, each one standing for as much more
  // of the frame's distance in the opacity correction.
  const Study& full = vol->study();
  const double full_min = std::min({full.spacing[0], full.spacing[1], full.spacing[2]});
  const double coarse_min =
      std::min({level->study.spacing[0], level->study.spacing[1], level->study.spacing[2]});
  req.opacity_step = req.step * coarse_min / full_min;
  if (req.crop) {
    for (int a = 0; a < 3; ++a) {
      req.crop->lo[a] /= f[a];
      req.crop->hi[a] /= f[a];
    }
  }
  req.frame = 0;  // the coarse level holds one frame
  // The camera frames what the full frame frames: the visible part of the study's own
  // bricks (over every frame, from the range tables), moved onto the coarse grid, whose
  // voxel i is the full grid's f i + (f - 1) / 2.
  {
    const TransferLut lut = BakeForRendering(call.view, full, vol->source->StudyRange());
    VOXCAST_ASSIGN_OR_RETURN(std::optional<IndexBox> visible, VisibleBox(call.view, *vol->source, lut));
    if (visible) {
      for (int a = 0; a < 3; ++a) {
        visible->lo[a] = (visible->lo[a] - (f[a] - 1) / 2.0) / f[a];
        visible->hi[a] = (visible->hi[a] - (f[a] - 1) / 2.0) / f[a];
      }
      req.camera.visible = visible;
    }
  }
  RenderImage image;
  std::string backend_name, renderer;
  RenderScheduler::Task task;
  task.priority = RenderScheduler::kCoarse;
  task.affinity = absl::StrCat(vol->encoding.key, "/", vol->encoding.created_unix_ms);
  Clock::time_point t_start;
  const auto t_queued = Clock::now();
  task.run = [&](int worker) -> absl::Status {
    t_start = Clock::now();
    VOXCAST_ASSIGN_OR_RETURN(RenderBackend * backend, workers_[worker]->Backend(call.backend));
    backend_name = backend->name();
    renderer = backend->renderer();
    VOXCAST_ASSIGN_OR_RETURN(image, backend->Render(level->study, *level->source, req));
    return absl::OkStatus();
  };
  VOXCAST_RETURN_IF_ERROR(scheduler_->Run(std::move(task)));
  FrameResult out;
  WindowProjection(windowed, auto_window, image, level->source->StudyRange(), full, out);
  // Lossy by construction, whatever the encoding's own error.
  const std::string burn_note =
      FillFrame(image, call, CoarseLevelFacts(SourceOf(*vol), level->what), backend_name, renderer, out);
  const auto t_encode = Clock::now();
  VOXCAST_ASSIGN_OR_RETURN(out.image, EncodeFrame(image, call, /*coarse=*/true, out.format));
  out.encode_ms = MsSince(t_encode);
  out.frame = call.view.frame;
  out.coarse = true;
  out.method = "preview";
  out.note = WithNote(level->what, burn_note);
  out.timings.open_ms = open_ms;
  out.timings.wait_ms = std::chrono::duration<double, std::milli>(t_start - t_queued).count();
  out.timings.plan_ms = image.stats.plan_ms;
  out.timings.bricks_ms = level_ms + image.stats.bricks_ms;  // the coarse level read (or found) and cut
  out.timings.cast_ms = image.stats.cast_ms;
  out.timings.encode_ms = out.encode_ms;
  out.timings.total_ms = MsSince(t_call);
  return out;
}

absl::Status RenderEngine::RenderOnWorker(int worker, Volume& vol, const RenderCall& call, const RenderRequest& req,
                                          bool coarse, bool prefetch, RenderImage& image, std::string& backend_name,
                                          std::string& renderer) {
  Worker& w = *workers_[worker];
  absl::Status s = [&]() -> absl::Status {
    VOXCAST_ASSIGN_OR_RETURN(RenderBackend * backend, w.Backend(call.backend));
    backend_name = backend->name();
    renderer = backend->renderer();
    if (call.flow) return RenderFlow(*backend, vol, call, req, coarse, image);
    if (vol.kbk && call.keyimages && !call.cluster_tf) {
      auto& kir = vol.keyimages[backend->name()];
      if (!kir) kir = std::make_unique<KeyImageRenderer>(*vol.kbk, *backend, KeyImageOptions{std::make_pair(vol.info.min, vol.info.max)});
      std::lock_guard<std::mutex> lock(vol.reader_mu);
      VOXCAST_ASSIGN_OR_RETURN(image, kir->Render(req));
    } else {
      VOXCAST_ASSIGN_OR_RETURN(image, backend->Render(vol.study(), *vol.source, req));
    }
    if (prefetch) {
      // 4-D playback: the bricks the same view needs in the next frame, decoded while this
      // frame travels.
      RenderRequest next = req;
      next.frame = req.frame + 1;
      auto plan = PlanRender(vol.study(), *vol.source, next);
      if (plan.ok()) vol.decoding->Prefetch(next.frame, plan->needed);
    }
    return absl::OkStatus();
  }();
  // What the worker's backends keep (GL textures) counts in the cache budget; past half
  // of it together with the other holders, they let it go.
  const std::string holder = absl::StrCat("worker/", worker);
  cache_.SetExternal(holder, w.ResidentBytes());
  if (cache_.ExternalOver(0.5)) {
    for (auto& [name, b] : w.backends) b->ReleaseResident();
    cache_.SetExternal(holder, w.ResidentBytes());
  }
  return s;
}

// Hybrid rendering (§5.3): the MIP once per view, the trails of this step over it.
absl::Status RenderEngine::RenderFlow(RenderBackend& backend, Volume& vol, const RenderCall& call,
                                      const RenderRequest& req, bool coarse, RenderImage& image) {
  const FlowSpec& f = *call.flow;
  VOXCAST_ASSIGN_OR_RETURN(std::shared_ptr<VesselTreeState> tree, trees_.Find(f, call.study_id, req.frame));
  VOXCAST_ASSIGN_OR_RETURN(std::shared_ptr<const FlowScene> scene, VesselTrees::Scene(*tree, f));
  // The background depends on the view alone, not on the flow step.
  RenderCall view_only = call;
  view_only.flow.reset();
  const std::string key = absl::StrCat(backend.name(), "/", coarse, "/", ToProto(view_only).SerializeAsString());
  std::shared_ptr<const RenderImage> background;
  {
    std::lock_guard<std::mutex> lock(tree->mu);
    if (tree->background_key == key) background = tree->background;
  }
  const bool reused = background != nullptr;
  if (!background) {
    VOXCAST_ASSIGN_OR_RETURN(RenderImage mip, backend.Render(vol.study(), *vol.source, req));
    background = std::make_shared<const RenderImage>(std::move(mip));
    std::lock_guard<std::mutex> lock(tree->mu);
    tree->background_key = key;
    tree->background = background;
  }
  const auto t_trails = Clock::now();
  image = *background;
  TrailStyle style;
  style.wash_steps = f.wash_steps;
  style.opacity = f.opacity;
  VOXCAST_ASSIGN_OR_RETURN(const ViewSetup view, MakeView(vol.study(), req));
  VOXCAST_RETURN_IF_ERROR(DrawFlowStep(backend, *scene, f.step, view, style, image));
  image.stats.method = "flow";
  image.stats.note = reused ? "MIP reused; trails drawn" : "MIP rendered; trails drawn";
  image.stats.ms = (reused ? 0 : background->stats.ms) + MsSince(t_trails);
  if (reused) image.stats.bricks_skipped = image.stats.bricks_total;
  return absl::OkStatus();
}

absl::StatusOr<std::pair<std::string, std::string>> RenderEngine::DefaultBackend() {
  {
    std::lock_guard<std::mutex> lock(default_mu_);
    if (default_backend_) return *default_backend_;
  }
  std::pair<std::string, std::string> found;
  RenderScheduler::Task task;
  task.run = [&](int worker) -> absl::Status {
    VOXCAST_ASSIGN_OR_RETURN(RenderBackend * backend, workers_[worker]->Backend(""));
    found = {backend->name(), backend->renderer()};
    return absl::OkStatus();
  };
  VOXCAST_RETURN_IF_ERROR(scheduler_->Run(std::move(task)));
  std::lock_guard<std::mutex> lock(default_mu_);
  default_backend_ = found;
  return found;
}

void RenderEngine::WarmUp() {
  std::lock_guard<std::mutex> lock(default_mu_);
  if (warm_up_.joinable()) return;
  warm_up_ = std::thread([this] {
    std::vector<std::thread> each;
    for (int w = 0; w < workers(); ++w) {
      each.emplace_back([this, w] {
        RenderScheduler::Task task;
        task.priority = RenderScheduler::kCoarse;
        task.pinned_worker = w;
        task.run = [this](int worker) { return workers_[worker]->Backend("").status(); };
        (void)scheduler_->Run(std::move(task));  // a failure is the first render's to report
      });
    }
    for (std::thread& t : each) t.join();
  });
}

absl::StatusOr<DesignedTfResult> RenderEngine::DesignTf(const DesignTfCall& call) {
  VOXCAST_ASSIGN_OR_RETURN(std::shared_ptr<Volume> vol, volumes_->Open(call.study_id, call.codec));
  VOXCAST_RETURN_IF_ERROR(ValidateDesignTfCall(call, vol->facts()));
  // The frame's voxels, decoded whole (the pre-processing reads every voxel).
  VOXCAST_ASSIGN_OR_RETURN(Study frame, VolumeSet::DecodeWholeFrame(*vol, call.frame));
  return tfs_.Design(call, frame);
}

absl::StatusOr<VesselTreeResult> RenderEngine::ModelVessels(const ModelVesselsCall& call) {
  VOXCAST_ASSIGN_OR_RETURN(std::shared_ptr<Volume> vol, volumes_->Open(call.study_id, call.codec));
  VOXCAST_RETURN_IF_ERROR(ValidateModelVesselsCall(call, vol->facts()));
  VOXCAST_ASSIGN_OR_RETURN(Study frame, VolumeSet::DecodeWholeFrame(*vol, call.frame));
  return trees_.Model(call, frame);
}

}  // namespace voxcast
