#include "server/service/render_service.h"

#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <chrono>
#include <future>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "common/base/cli_args.h"
#include "common/base/heap.h"
#include "common/base/status_macros.h"
#include "common/codec/esw/decoder.h"
#include "common/codec/keyblock/decoder.h"
#include "common/tf/auto_tf.h"
#include "common/tf/transfer_function.h"
#include "server/render/image_io.h"
#include "server/render/keyimage.h"
#include "server/render/render_backend.h"
#include "server/render/render_cli.h"
#include "server/service/auth.h"
#include "server/service/grpc_status.h"
#include "server/service/render_params.h"
#include "server/store/random_id.h"
#include "server/tf/tf_cli.h"
#include "server/vessel/vessel_cli.h"

namespace voxcast {
namespace {

using Clock = std::chrono::steady_clock;

// Frames above this many pixels return their memory when done (common/base/heap.h).
constexpr int64_t kLargeFramePixels = int64_t{2048} * 2048;

double MsSince(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }

StoredCodec CodecOf(int codec) {
  switch (codec) {
    case v1::CODEC_ESW: return StoredCodec::kEsw;
    case v1::CODEC_KEYBLOCK: return StoredCodec::kKeyBlock;
    default: return StoredCodec::kOriginal;
  }
}

}  // namespace

// What one render worker keeps: its backends (GL contexts live on the thread that made them;
// only that worker's thread touches them).
struct RenderServiceImpl::Worker {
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

// An opened encoding of a study.
struct RenderServiceImpl::Volume {
  std::string study_id;
  StoredStudy info;
  StoredEncoding encoding;
  Study shell;                       // geometry for the backends (no voxels) ...
  std::unique_ptr<Study> original;   // ... or the original voxels
  std::unique_ptr<esw::EswReader> esw;
  std::unique_ptr<keyblock::KeyBlockReader> kbk;
  std::mutex reader_mu;              // the KeyBlock reader serves one caller at a time
  std::unique_ptr<BrickSource> source;
  DecodingBrickSource* decoding = nullptr;  // `source` when it decodes on demand
  std::map<std::string, std::unique_ptr<KeyImageRenderer>> keyimages;  // per backend name, on `worker`
  size_t worker = 0;  // where its KeyImages live (KeyBlock renders by KeyImages run there)
  BrickCache* cache = nullptr;  // counts `original`'s voxels in the budget while it lives
  std::string holder;

  const Study& study() const { return original ? *original : shell; }
  ~Volume() {
    if (cache && !holder.empty()) cache->SetExternal(holder, 0);
  }
};

// An automatic transfer function designed for one frame of one encoding (thesis ch. 4),
// with its last classification (the cut and edits it was made for).
struct RenderServiceImpl::DesignedTfState {
  std::string id, study_id;
  int64_t frame = 0;
  Dims dims;
  int designed_clusters = 0;
  AutoTfOptions designed;  // the options it was designed with
  std::mutex mu;
  std::unique_ptr<AutoTf> tf;
  std::string cached_key;
  std::shared_ptr<const VoxelClassification> cached;
};

namespace {
std::string InstanceName() {
  char host[256] = {0};
  if (gethostname(host, sizeof(host) - 1) != 0) host[0] = 0;
  return absl::StrCat(host, "/", getpid());
}
}  // namespace

RenderServiceImpl::RenderServiceImpl(StudyStore& store, RenderServiceOptions options, const Authorizer* auth)
    : store_(store), options_(std::move(options)), auth_(auth), cache_(options_.cache_bytes), instance_(InstanceName()) {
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
}

RenderServiceImpl::~RenderServiceImpl() {
  {
    std::lock_guard<std::mutex> lock(volumes_mu_);
    volumes_.clear();
  }
  scheduler_.reset();  // finishes running renders, joins the workers
}

void RenderServiceImpl::Forget(const std::string& study_id) {
  std::lock_guard<std::mutex> lock(volumes_mu_);
  volumes_.erase(std::remove_if(volumes_.begin(), volumes_.end(),
                                [&](const std::shared_ptr<Volume>& v) { return v->study_id == study_id; }),
                 volumes_.end());
}

absl::StatusOr<std::shared_ptr<RenderServiceImpl::Volume>> RenderServiceImpl::Open(const std::string& study_id,
                                                                                 int codec) {
  if (study_id.empty()) return absl::InvalidArgumentError("study_id is empty");
  VOXCAST_ASSIGN_OR_RETURN(StoredStudy info, store_.Get(study_id));
  const StoredEncoding* e = codec == v1::CODEC_UNSPECIFIED ? info.Newest(false) : info.Find(CodecOf(codec));
  if (!e) {
    return absl::FailedPreconditionError(absl::StrCat("study ", study_id, " has no ", StoredCodecName(CodecOf(codec)),
                                                      " encoding (submit an encode job first)"));
  }
  VOXCAST_RETURN_IF_ERROR(CheckAvailable(study_id, *e));
  {
    std::lock_guard<std::mutex> lock(volumes_mu_);
    for (auto it = volumes_.begin(); it != volumes_.end(); ++it) {
      if ((*it)->study_id == study_id && (*it)->encoding.key == e->key &&
          (*it)->encoding.created_unix_ms == e->created_unix_ms) {
        auto v = *it;
        volumes_.erase(it);
        volumes_.push_front(v);
        return v;
      }
    }
  }
  auto v = std::make_shared<Volume>();
  v->study_id = study_id;
  v->info = info;
  v->encoding = *e;
  v->worker = std::hash<std::string>()(study_id) % workers_.size();
  v->cache = &cache_;
  const std::pair<double, double> range = {info.min, info.max};
  const std::string name = absl::StrCat("study ", study_id, " (", StoredCodecName(e->codec), ")");
  // Keyed by the encoding's creation time: a re-encode of the same codec gets a new table
  // (one computed for the old file would skip bricks the new one needs); older ones go.
  ObjectStore& objects = store_.objects();
  const std::string ranges_key = BrickRangesKey(study_id, *e);
  if (e->codec != StoredCodec::kOriginal) (void)RemoveStaleBrickRanges(objects, study_id, *e);  // derived data
  switch (e->codec) {
    case StoredCodec::kOriginal: {
      VOXCAST_ASSIGN_OR_RETURN(Study s, store_.LoadOriginal(study_id));
      v->original = std::make_unique<Study>(std::move(s));
      // The original's voxels are held here, outside the cache: they count in its budget.
      // Named by this object: a volume reopened while an evicted one is still in use holds
      // its own bytes.
      v->holder = absl::StrCat("volume/", reinterpret_cast<uintptr_t>(v.get()));
      cache_.SetExternal(v->holder, v->original->TotalBytes());
      v->source = std::make_unique<StudyBrickSource>(*v->original, range);
      break;
    }
    case StoredCodec::kEsw: {
      VOXCAST_ASSIGN_OR_RETURN(auto bytes, objects.Open(e->key));
      VOXCAST_ASSIGN_OR_RETURN(v->esw, esw::EswReader::Open(std::move(bytes)));
      v->shell = Study::Shell(v->esw->metadata(), v->esw->dims(), v->esw->type());
      esw::EswReader* r = v->esw.get();
      auto source = std::make_unique<DecodingBrickSource>(
          v->esw->dims(), range, [r](int64_t t, const esw::Box& box) { return r->DecodeRegion(t, box); }, cache_,
          &objects, ranges_key, name);
      v->decoding = source.get();
      v->source = std::move(source);
      break;
    }
    case StoredCodec::kKeyBlock: {
      VOXCAST_ASSIGN_OR_RETURN(auto bytes, objects.Open(e->key));
      VOXCAST_ASSIGN_OR_RETURN(v->kbk, keyblock::KeyBlockReader::Open(std::move(bytes)));
      v->shell = Study::Shell(v->kbk->metadata(), v->kbk->index().dims, v->kbk->index().type);
      keyblock::KeyBlockReader* r = v->kbk.get();
      Volume* raw = v.get();
      auto source = std::make_unique<DecodingBrickSource>(
          v->kbk->index().dims, range,
          [r, raw](int64_t t, const esw::Box& box) {
            std::lock_guard<std::mutex> lock(raw->reader_mu);
            return r->DecodeRegion(t, box);
          },
          cache_, &objects, ranges_key, name);
      v->decoding = source.get();
      v->source = std::move(source);
      break;
    }
  }
  std::lock_guard<std::mutex> lock(volumes_mu_);
  volumes_.push_front(v);
  // Fewer open volumes while what they hold passes the budget (the newest always stays; a
  // volume still in use goes when its last request does).
  while (volumes_.size() > static_cast<size_t>(std::max(1, options_.max_open_volumes)) ||
         (volumes_.size() > 1 && cache_.ExternalOver(1.0))) {
    volumes_.pop_back();
  }
  return v;
}

// A modelled vessel tree (ModelVessels), its flow scenes and the MIP it was last drawn over.
struct RenderServiceImpl::VesselTreeState {
  std::string id, study_id;
  int64_t frame = 0;
  VesselTreeFile tree;
  std::mutex mu;
  std::string scene_key;  // q0, v0, steps of `scene`
  std::shared_ptr<const FlowScene> scene;
  std::string background_key;  // the view and backend of `background`
  std::shared_ptr<const RenderImage> background;
};

absl::Status RenderServiceImpl::RenderFrame(const v1::RenderParams& params, bool coarse, v1::RenderedFrame& out,
                                            std::vector<uint8_t>* prefetch_next) {
  VOXCAST_ASSIGN_OR_RETURN(std::shared_ptr<Volume> vol, Open(params.study_id(), params.codec()));
  const bool flow = params.has_flow() && !params.flow().tree_id().empty();
  std::shared_ptr<VesselTreeState> tree;
  std::shared_ptr<const FlowScene> scene;
  int flow_step = 0;
  TrailStyle style;
  if (flow) {
    VOXCAST_ASSIGN_OR_RETURN(tree, FlowTree(params));
    const v1::FlowParams& f = params.flow();
    const int steps = f.steps() == 0 ? 32 : f.steps();
    if (steps < 1 || steps > 100000) return absl::InvalidArgumentError("flow.steps outside 1..100000");
    if (f.step() < 0 || f.step() >= steps) {
      return absl::OutOfRangeError(absl::StrCat("flow.step ", f.step(), " outside 0..", steps - 1));
    }
    if (f.wash_steps() < 0 || f.opacity() < 0 || f.opacity() > 1) {
      return absl::InvalidArgumentError("flow: wash_steps >= 0 and opacity in 0..1");
    }
    flow_step = f.step();
    if (f.wash_steps() > 0) style.wash_steps = f.wash_steps();
    if (f.opacity() > 0) style.opacity = f.opacity();
    const std::string key = absl::StrCat(f.q0_ml_per_s(), "/", f.v0_ml(), "/", steps);
    std::lock_guard<std::mutex> lock(tree->mu);
    if (tree->scene_key != key || !tree->scene) {
      VOXCAST_ASSIGN_OR_RETURN(FlowScene made, FlowScene::Create(tree->tree, f.q0_ml_per_s(), f.v0_ml(), steps));
      tree->scene = std::make_shared<const FlowScene>(std::move(made));
      tree->scene_key = key;
    }
    scene = tree->scene;
  }
  v1::RenderParams view_params = params;
  if (flow) {
    view_params.clear_flow();
    view_params.set_mode(v1::RENDER_MIP);
  }
  {
    const int64_t w = params.width() > 0 ? params.width() : 512, h = params.height() > 0 ? params.height() : 512;
    if (w * h > options_.max_pixels) {
      return absl::ResourceExhaustedError(absl::StrCat("size ", w, "x", h, " is ", w * h, " pixels; this server renders at most ",
                                                       options_.max_pixels, " (serve --max-pixels)"));
    }
  }
  VOXCAST_ASSIGN_OR_RETURN(RenderRequest req,
                           RenderRequestFromParams(view_params, vol->info.dims.t, vol->info.modality, coarse));
  if (flow && req.frame != tree->frame) {
    return absl::InvalidArgumentError(absl::StrCat("flow: vessel tree ", tree->id, " was modelled on frame ", tree->frame));
  }
  const bool cluster_tf = params.has_cluster_tf() && !params.cluster_tf().tf_id().empty();
  if (cluster_tf) {
    VOXCAST_ASSIGN_OR_RETURN(req.classification, ClusterClassification(params));
  }
  const BrickCacheStats before = cache_.stats();
  RenderImage image;
  std::string backend_name;
  const bool keyimages = vol->kbk && !params.no_keyimage() && !cluster_tf;
  const bool prefetch = prefetch_next != nullptr && vol->decoding && !keyimages && req.frame + 1 < vol->info.dims.t;
  RenderScheduler::Task task;
  task.priority = coarse ? RenderScheduler::kCoarse
                  : static_cast<int64_t>(req.width) * req.height > kLargeFramePixels ? RenderScheduler::kLarge
                                                                                     : RenderScheduler::kInteractive;
  task.affinity = absl::StrCat(vol->encoding.key, "/", vol->encoding.created_unix_ms);
  if (keyimages) task.pinned_worker = static_cast<int>(vol->worker);
  task.run = [&](int worker) -> absl::Status {
    Worker& w = *workers_[worker];
    absl::Status s = [&]() -> absl::Status {
      VOXCAST_ASSIGN_OR_RETURN(RenderBackend * backend, w.Backend(params.backend()));
      backend_name = backend->name();
      if (flow) {
        // Hybrid rendering (§5.3): the MIP once per view, the trails of this step over it.
        const std::string key = absl::StrCat(backend->name(), "/", coarse, "/", view_params.SerializeAsString());
        std::shared_ptr<const RenderImage> background;
        {
          std::lock_guard<std::mutex> lock(tree->mu);
          if (tree->background_key == key) background = tree->background;
        }
        const bool reused = background != nullptr;
        if (!background) {
          VOXCAST_ASSIGN_OR_RETURN(RenderImage mip, backend->Render(vol->study(), *vol->source, req));
          background = std::make_shared<const RenderImage>(std::move(mip));
          std::lock_guard<std::mutex> lock(tree->mu);
          tree->background_key = key;
          tree->background = background;
        }
        const auto t_trails = Clock::now();
        image = *background;
        VOXCAST_ASSIGN_OR_RETURN(const ViewSetup view, MakeView(vol->study(), req));
        VOXCAST_RETURN_IF_ERROR(DrawFlowStep(*backend, *scene, flow_step, view, style, image));
        image.stats.method = "flow";
        image.stats.note = reused ? "MIP reused; trails drawn" : "MIP rendered; trails drawn";
        image.stats.ms = (reused ? 0 : background->stats.ms) + MsSince(t_trails);
        if (reused) image.stats.bricks_skipped = image.stats.bricks_total;
        return absl::OkStatus();
      }
      if (keyimages) {
        auto& kir = vol->keyimages[backend->name()];
        if (!kir) kir = std::make_unique<KeyImageRenderer>(*vol->kbk, *backend, KeyImageOptions{std::make_pair(vol->info.min, vol->info.max)});
        std::lock_guard<std::mutex> lock(vol->reader_mu);
        VOXCAST_ASSIGN_OR_RETURN(image, kir->Render(req));
      } else {
        VOXCAST_ASSIGN_OR_RETURN(image, backend->Render(vol->study(), *vol->source, req));
      }
      if (prefetch) {
        // 4-D playback: the bricks the same view needs in the next frame, decoded while this
        // frame travels.
        RenderRequest next = req;
        next.frame = req.frame + 1;
        auto plan = PlanRender(vol->study(), *vol->source, next);
        if (plan.ok()) vol->decoding->Prefetch(next.frame, plan->needed);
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
  };
  VOXCAST_RETURN_IF_ERROR(scheduler_->Run(std::move(task)));
  const BrickCacheStats after = cache_.stats();
  const auto t_encode = Clock::now();
  std::string bytes;
  v1::ImageFormat format = params.format();
  if (coarse) format = v1::IMAGE_JPEG;
  if (format == v1::IMAGE_FORMAT_UNSPECIFIED) format = v1::IMAGE_PNG;
  switch (format) {
    case v1::IMAGE_JPEG: {
      const int q = params.jpeg_quality() > 0 ? params.jpeg_quality() : 85;
      if (q > 100) return absl::InvalidArgumentError(absl::StrCat("jpeg_quality ", q, " above 100"));
      VOXCAST_ASSIGN_OR_RETURN(bytes, EncodeJpeg(image, q));
      break;
    }
    case v1::IMAGE_EXR: {
      VOXCAST_ASSIGN_OR_RETURN(bytes, EncodeExr(image));
      break;
    }
    default: {
      VOXCAST_ASSIGN_OR_RETURN(bytes, EncodePng(image));
      break;
    }
  }
  out.set_encode_ms(MsSince(t_encode));
  out.set_frame(req.frame);
  out.set_width(image.width);
  out.set_height(image.height);
  out.set_format(format);
  out.set_image(std::move(bytes));
  out.set_coarse(coarse);
  out.set_render_ms(image.stats.ms);
  out.set_backend(backend_name);
  out.set_server(instance_);
  out.set_method(image.stats.method);
  out.set_note(image.stats.note);
  out.set_bricks_total(image.stats.bricks_total);
  out.set_bricks_skipped(image.stats.bricks_skipped);
  out.set_cache_hits(after.hits - before.hits);
  out.set_cache_misses(after.misses - before.misses);
  // A frame far above interactive sizes leaves its buffers' pages to the kernel.
  if (static_cast<int64_t>(image.width) * image.height > kLargeFramePixels) {
    image = RenderImage();
    ReturnFreedMemory();
  }
  return absl::OkStatus();
}

grpc::Status RenderServiceImpl::Render(grpc::ServerContext* context, const v1::RenderParams* params,
                                       v1::RenderedFrame* frame) {
  return Guarded(auth_, context, "voxcast.v1.RenderService/Render", Action::kReadStudy, params->study_id(),
                 [&](RpcCall&) -> grpc::Status {
    if (context->IsCancelled()) return grpc::Status(grpc::StatusCode::CANCELLED, "cancelled");
    frame->set_frame_id(1);
    return ToGrpc(RenderFrame(*params, /*coarse=*/false, *frame, nullptr));
  });
}

absl::StatusOr<Study> RenderServiceImpl::DecodeWholeFrame(Volume& vol, int64_t t) {
  Study frame;
  if (vol.original) {
    const Study& s = *vol.original;
    VOXCAST_ASSIGN_OR_RETURN(frame, Study::Create({s.dims().x, s.dims().y, s.dims().z, 1}, s.type()));
    std::copy(s.FrameBytesView(t).begin(), s.FrameBytesView(t).end(), frame.FrameBytesMutable(0).begin());
  } else if (vol.esw) {
    VOXCAST_ASSIGN_OR_RETURN(frame, vol.esw->DecodeFrame(t));
  } else {
    std::lock_guard<std::mutex> lock(vol.reader_mu);
    VOXCAST_ASSIGN_OR_RETURN(frame, vol.kbk->DecodeFrame(t));
  }
  const Study& s = vol.study();
  frame.spacing = s.spacing;
  frame.direction = s.direction;
  frame.origin = s.origin;
  frame.rescale_slope = s.rescale_slope;
  frame.rescale_intercept = s.rescale_intercept;
  frame.modality = s.modality;
  return frame;
}

absl::Status RenderServiceImpl::Design(const v1::DesignTfRequest& request, v1::DesignedTf& out) {
  VOXCAST_ASSIGN_OR_RETURN(std::shared_ptr<Volume> vol, Open(request.study_id(), request.codec()));
  const int64_t t = request.frame();
  if (t < 0 || t >= vol->info.dims.t) {
    return absl::OutOfRangeError(absl::StrCat("frame ", t, " outside 0..", vol->info.dims.t - 1));
  }
  AutoTfOptions o;
  if (request.clusters() < 0 || request.clusters() > 65535) return absl::InvalidArgumentError("clusters outside 0..65535");
  if (request.clusters() > 0) o.clusters = request.clusters();
  if (request.bandwidth_lh_percent() != 0) {
    if (!(request.bandwidth_lh_percent() > 0 && request.bandwidth_lh_percent() <= 100)) {
      return absl::InvalidArgumentError("bandwidth_lh_percent outside (0, 100]");
    }
    o.bandwidth_lh = request.bandwidth_lh_percent() / 100;
  }
  o.three_step = request.three_step();
  if (request.bandwidth_xyz_mm() != 0) {
    if (!(request.bandwidth_xyz_mm() > 0 && request.bandwidth_xyz_mm() < 1e4)) {
      return absl::InvalidArgumentError("bandwidth_xyz_mm must be a positive length");
    }
    o.bandwidth_xyz_mm = request.bandwidth_xyz_mm();
  }
  // The frame's voxels, decoded whole (the pre-processing reads every voxel).
  VOXCAST_ASSIGN_OR_RETURN(Study frame, DecodeWholeFrame(*vol, t));
  const auto t0 = Clock::now();
  VOXCAST_ASSIGN_OR_RETURN(std::unique_ptr<AutoTf> tf, AutoTf::Design(frame, 0, o));
  out.set_design_ms(MsSince(t0));
  if (request.want_histogram()) {
    VOXCAST_ASSIGN_OR_RETURN(*out.mutable_histogram_png(), LhHistogramPng(tf->histogram()));
  }
  tf->ReleaseVolumeFields();
  auto state = std::make_shared<DesignedTfState>();
  state->id = RandomHexId();
  state->study_id = request.study_id();
  state->frame = t;
  state->dims = frame.dims();
  state->designed_clusters = o.clusters;
  state->designed = o;
  out.set_tf_id(state->id);
  out.set_study_id(state->study_id);
  out.set_frame(t);
  out.set_tf_json(tf->ToJson());
  out.set_clusters(static_cast<int32_t>(tf->clusters().size()));
  out.set_initial_clusters(tf->initial_clusters());
  out.set_boundary_voxels(static_cast<int64_t>(tf->field().voxel.size()));
  state->tf = std::move(tf);
  std::lock_guard<std::mutex> lock(tfs_mu_);
  tfs_.push_front(std::move(state));
  while (tfs_.size() > static_cast<size_t>(std::max(1, options_.max_designed_tfs))) tfs_.pop_back();
  return absl::OkStatus();
}

absl::StatusOr<std::shared_ptr<const VoxelClassification>> RenderServiceImpl::ClusterClassification(
    const v1::RenderParams& params) {
  const v1::ClusterTfParams& p = params.cluster_tf();
  std::shared_ptr<DesignedTfState> state;
  {
    std::lock_guard<std::mutex> lock(tfs_mu_);
    for (auto it = tfs_.begin(); it != tfs_.end(); ++it) {
      if ((*it)->id == p.tf_id()) {
        state = *it;
        tfs_.erase(it);
        tfs_.push_front(state);
        break;
      }
    }
  }
  if (!state) {
    return absl::NotFoundError(absl::StrCat("cluster_tf: transfer function '", p.tf_id(), "' not found (the server keeps the ",
                                            options_.max_designed_tfs, " most recently used)"));
  }
  if (state->study_id != params.study_id()) {
    return absl::InvalidArgumentError(absl::StrCat("cluster_tf: transfer function ", p.tf_id(), " is of another study"));
  }
  if (state->frame != params.frame()) {
    return absl::InvalidArgumentError(
        absl::StrCat("cluster_tf: transfer function ", p.tf_id(), " was designed for frame ", state->frame));
  }
  if (params.mode() != v1::RENDER_MODE_UNSPECIFIED && params.mode() != v1::RENDER_DVR) {
    return absl::InvalidArgumentError("cluster_tf: cluster transfer functions are for DVR");
  }
  const std::string key = p.SerializeAsString();
  std::lock_guard<std::mutex> lock(state->mu);
  if (state->cached && state->cached_key == key) return state->cached;  // the TF did not change
  if (p.clusters() < 0) return absl::InvalidArgumentError("cluster_tf.clusters is negative");
  const int n = p.clusters() > 0 ? p.clusters() : state->designed_clusters;
  // Bandwidths: as asked, else as designed; a change re-clusters (§4.2.3).
  const double bw = p.bandwidth_lh_percent() != 0 ? p.bandwidth_lh_percent() / 100 : state->designed.bandwidth_lh;
  const bool three = p.three_step() || (p.bandwidth_xyz_mm() == 0 && state->designed.three_step);
  const double bxyz = p.bandwidth_xyz_mm() != 0 ? p.bandwidth_xyz_mm() : state->designed.bandwidth_xyz_mm;
  const AutoTfOptions& now = state->tf->options();
  if (bw != now.bandwidth_lh || three != now.three_step || (three && bxyz != now.bandwidth_xyz_mm)) {
    if (!(bw > 0 && bw <= 1)) return absl::InvalidArgumentError("cluster_tf.bandwidth_lh_percent outside (0, 100]");
    if (three && !(bxyz > 0 && bxyz < 1e4)) return absl::InvalidArgumentError("cluster_tf.bandwidth_xyz_mm must be a positive length");
    VOXCAST_RETURN_IF_ERROR(state->tf->SetBandwidths(bw, three, bxyz));
  }
  VOXCAST_RETURN_IF_ERROR(state->tf->SetClusterCount(n));
  std::vector<TfCluster> clusters = state->tf->clusters();
  for (const v1::ClusterEdit& e : p.edits()) {
    if (e.id() < 1 || e.id() > static_cast<int>(clusters.size())) {
      return absl::InvalidArgumentError(absl::StrCat("cluster_tf.edits: no cluster ", e.id(), " in a cut of ", clusters.size()));
    }
    TfCluster& c = clusters[e.id() - 1];
    if (e.set_opacity()) {
      if (!(e.opacity() >= 0 && e.opacity() <= 1)) {
        return absl::InvalidArgumentError(absl::StrCat("cluster_tf.edits: cluster ", e.id(), ": opacity outside 0..1"));
      }
      c.opacity = e.opacity();
    }
    if (e.colour_size() != 0) {
      if (e.colour_size() != 3) return absl::InvalidArgumentError(absl::StrCat("cluster_tf.edits: cluster ", e.id(), ": colour needs r, g, b"));
      for (int k = 0; k < 3; ++k) {
        if (!(e.colour(k) >= 0 && e.colour(k) <= 1)) {
          return absl::InvalidArgumentError(absl::StrCat("cluster_tf.edits: cluster ", e.id(), ": colour outside 0..1"));
        }
        c.colour[k] = e.colour(k);
      }
    }
  }
  VOXCAST_ASSIGN_OR_RETURN(state->cached, MakeVoxelClassification(state->dims, state->tf->VoxelColours(clusters)));
  state->cached_key = key;
  return state->cached;
}

absl::Status RenderServiceImpl::Model(const v1::ModelVesselsRequest& request, v1::VesselTree& out) {
  VOXCAST_ASSIGN_OR_RETURN(std::shared_ptr<Volume> vol, Open(request.study_id(), request.codec()));
  const int64_t t = request.frame();
  if (t < 0 || t >= vol->info.dims.t) {
    return absl::OutOfRangeError(absl::StrCat("frame ", t, " outside 0..", vol->info.dims.t - 1));
  }
  vessel::VesselModelOptions o;
  o.grow.seed_lo = request.seed_lo();
  o.grow.seed_hi = request.seed_hi();
  o.grow.allowed_lo = request.allowed_lo();
  o.grow.allowed_hi = request.allowed_hi();
  o.grow.max_difference = request.max_difference() != 0 ? request.max_difference() : o.grow.allowed_hi - o.grow.allowed_lo;
  if (request.min_voxels() < 0) return absl::InvalidArgumentError("min_voxels is negative");
  o.grow.min_voxels = request.min_voxels() > 0 ? request.min_voxels() : 100;
  if (request.crop_size() != 0) {
    if (request.crop_size() != 6) return absl::InvalidArgumentError("crop needs x0, y0, z0, x1, y1, z1");
    std::array<int64_t, 6> box;
    for (int k = 0; k < 6; ++k) box[k] = request.crop(k);
    o.grow.box = box;
  }
  if (request.root_size() != 0) {
    if (request.root_size() != 3) return absl::InvalidArgumentError("root needs x, y, z");
    o.root = vessel::Point3{request.root(0), request.root(1), request.root(2)};
  }
  if (request.closing() < -1 || request.closing() > 8) return absl::InvalidArgumentError("closing outside -1..8");
  o.closing_radius = request.closing() == -1 ? 0 : request.closing() == 0 ? 1 : request.closing();
  VOXCAST_ASSIGN_OR_RETURN(Study frame, DecodeWholeFrame(*vol, t));
  VOXCAST_ASSIGN_OR_RETURN(const vessel::VesselModel model, vessel::ModelVessels(frame, 0, o));
  auto state = std::make_shared<VesselTreeState>();
  state->id = RandomHexId();
  state->study_id = request.study_id();
  state->frame = t;
  state->tree = TreeFileOf(model);
  VOXCAST_ASSIGN_OR_RETURN(const flow::FlowNetwork network, FlowNetworkOf(state->tree));
  out.set_tree_id(state->id);
  out.set_study_id(state->study_id);
  out.set_frame(t);
  out.set_tree_json(TreeJson(state->tree));
  out.set_branches(static_cast<int32_t>(model.branches.size()));
  out.set_region_voxels(model.region_voxels);
  out.set_skeleton_voxels(model.skeleton_voxels);
  out.set_model_ms(model.total_ms);
  out.set_volume_ml(network.TotalVolume() / 1000);
  out.set_segments(static_cast<int32_t>(network.segments().size()));
  std::lock_guard<std::mutex> lock(trees_mu_);
  trees_.push_front(std::move(state));
  while (trees_.size() > static_cast<size_t>(std::max(1, options_.max_vessel_trees))) trees_.pop_back();
  return absl::OkStatus();
}

absl::StatusOr<std::shared_ptr<RenderServiceImpl::VesselTreeState>> RenderServiceImpl::FlowTree(
    const v1::RenderParams& params) {
  const v1::FlowParams& f = params.flow();
  std::shared_ptr<VesselTreeState> state;
  {
    std::lock_guard<std::mutex> lock(trees_mu_);
    for (auto it = trees_.begin(); it != trees_.end(); ++it) {
      if ((*it)->id == f.tree_id()) {
        state = *it;
        trees_.erase(it);
        trees_.push_front(state);
        break;
      }
    }
  }
  if (!state) {
    return absl::NotFoundError(absl::StrCat("flow: vessel tree '", f.tree_id(), "' not found (the server keeps the ",
                                            options_.max_vessel_trees, " most recent)"));
  }
  if (state->study_id != params.study_id()) {
    return absl::InvalidArgumentError(absl::StrCat("flow: vessel tree ", f.tree_id(), " is of another study"));
  }
  if (params.mode() != v1::RENDER_MODE_UNSPECIFIED && params.mode() != v1::RENDER_MIP) {
    return absl::InvalidArgumentError("flow: trails are drawn over a MIP (mode MIP or unspecified)");
  }
  return state;
}

grpc::Status RenderServiceImpl::ModelVessels(grpc::ServerContext* context, const v1::ModelVesselsRequest* request,
                                             v1::VesselTree* response) {
  return Guarded(auth_, context, "voxcast.v1.RenderService/ModelVessels", Action::kReadStudy, request->study_id(),
                 [&](RpcCall&) -> grpc::Status { return ToGrpc(Model(*request, *response)); });
}

grpc::Status RenderServiceImpl::DesignTransferFunction(grpc::ServerContext* context, const v1::DesignTfRequest* request,
                                                       v1::DesignedTf* response) {
  return Guarded(auth_, context, "voxcast.v1.RenderService/DesignTransferFunction", Action::kReadStudy,
                 request->study_id(), [&](RpcCall&) -> grpc::Status { return ToGrpc(Design(*request, *response)); });
}

grpc::Status RenderServiceImpl::Session(grpc::ServerContext* context,
                                        grpc::ServerReaderWriter<v1::RenderedFrame, v1::RenderControl>* stream) {
  // The token is checked before any control is read; each control's study when it comes.
  return Guarded(auth_, context, "voxcast.v1.RenderService/Session", Action::kReadStudy, std::nullopt,
                 [&](RpcCall& call) { return DoSession(context, stream, call); });
}

grpc::Status RenderServiceImpl::DoSession(grpc::ServerContext* context,
                                          grpc::ServerReaderWriter<v1::RenderedFrame, v1::RenderControl>* stream,
                                          RpcCall& call) {
  // The newest control not yet rendered; older ones are dropped (the latest wins).
  struct Inbox {
    std::mutex mu;
    std::condition_variable cv;
    bool have = false, closed = false;
    v1::RenderControl control;
    Clock::time_point arrived;
    uint64_t dropped = 0;
  } inbox;
  std::thread reader([&] {
    v1::RenderControl c;
    while (stream->Read(&c)) {
      std::lock_guard<std::mutex> lock(inbox.mu);
      if (inbox.have) ++inbox.dropped;
      inbox.control = c;
      inbox.have = true;
      inbox.arrived = Clock::now();
      inbox.cv.notify_all();
    }
    std::lock_guard<std::mutex> lock(inbox.mu);
    inbox.closed = true;
    inbox.cv.notify_all();
  });
  grpc::Status status = grpc::Status::OK;
  uint64_t frame_id = 0;
  int64_t rendered = 0;
  for (;;) {
    v1::RenderControl control;
    Clock::time_point arrived;
    uint64_t dropped;
    {
      std::unique_lock<std::mutex> lock(inbox.mu);
      // Wake up now and then to notice a cancelled call.
      while (!inbox.have && !inbox.closed) {
        inbox.cv.wait_for(lock, std::chrono::milliseconds(100));
        if (context->IsCancelled()) break;
      }
      if (context->IsCancelled()) {
        status = grpc::Status(grpc::StatusCode::CANCELLED, "session cancelled");
        break;
      }
      if (!inbox.have) break;  // the client closed its side and everything is answered
      control = inbox.control;
      arrived = inbox.arrived;
      dropped = inbox.dropped;
      inbox.have = false;
    }
    const double queue_ms = MsSince(arrived);
    v1::RenderedFrame frame;
    // Sessions prefetch the next frame's bricks (4-D playback); a view that stays on one
    // frame pays for that once, as the prefetch skips bricks already cached.
    std::vector<uint8_t> playback;
    absl::Status s = call.Authorize(Action::kReadStudy, control.params().study_id());
    if (s.ok()) s = RenderFrame(control.params(), control.moving(), frame, &playback);
    if (s.ok()) ++rendered;
    if (!s.ok()) {
      // A bad control (a typo in a transfer function, a frame past the end) must not end an
      // interactive session: the viewer shows the error and sends the next control.
      frame = v1::RenderedFrame();
      frame.set_frame(control.params().frame());
      frame.set_error_code(static_cast<int32_t>(s.code()));
      frame.set_error(std::string(s.message()));
    }
    frame.set_frame_id(++frame_id);
    frame.set_control_id(control.control_id());
    frame.set_queue_ms(queue_ms);
    frame.set_dropped_controls(dropped);
    if (!stream->Write(frame)) break;  // the client went away
  }
  // The reader ends when the client half-closes or the call ends (a cancelled call, or a
  // client that stopped reading: then cancel it so the reader's Read returns).
  {
    std::lock_guard<std::mutex> lock(inbox.mu);
    if (!inbox.closed) context->TryCancel();
  }
  reader.join();
  call.set_frames(rendered);
  return status;
}

}  // namespace voxcast
