// Slices (MPR) and measurements of the render engine (render_engine.h): what a reading page
// shows most, drawn from the few bricks a plane crosses.
#include <chrono>
#include <cmath>

#include "absl/strings/match.h"
#include "absl/strings/str_cat.h"
#include "common/base/status_macros.h"
#include "common/mpr/slice.h"
#include "common/mpr/window.h"
#include "server/api/source_facts.h"
#include "server/engine/frame_encoding.h"
#include "server/engine/render_engine.h"

namespace voxcast {
namespace {

using Clock = std::chrono::steady_clock;
double MsSince(Clock::time_point t0) { return std::chrono::duration<double, std::milli>(Clock::now() - t0).count(); }

// The slice's samples, from the original's voxels in memory or from the volume's bricks.
absl::StatusOr<mpr::SliceSamples> Samples(Volume& vol, const mpr::SlicePlane& plane, int64_t t) {
  if (vol.original) return mpr::SampleSlice(plane, *vol.original, t, WholeFrame(vol.original->dims()), vol.original->dims());
  return mpr::SampleSlice(plane, *vol.source, t);
}

}  // namespace

absl::StatusOr<FrameResult> RenderEngine::RenderSlice(RenderCall call, bool coarse) {
  const auto t_call = Clock::now();
  VOXCAST_RETURN_IF_ERROR(ValidateRenderView(call));
  // At rest and naming no codec: the original where the policy says so (OriginalAtRest).
  VOXCAST_ASSIGN_OR_RETURN(std::shared_ptr<Volume> vol,
                           volumes_->Open(call.study_id, call.codec, OriginalAtRest(call, coarse)));
  const double open_ms = MsSince(t_call);
  VOXCAST_RETURN_IF_ERROR(ValidateRenderCall(call, vol->facts(), TfSources::kPresetOrJson));
  const auto t_plan = Clock::now();
  const Study& study = vol->study();
  VOXCAST_ASSIGN_OR_RETURN(const mpr::SlicePlane plane, mpr::ResolvePlane(study, *call.slice));
  if (static_cast<int64_t>(plane.width) * plane.height > options_.max_pixels) {
    return absl::ResourceExhaustedError(absl::StrCat("slice of ", plane.width, "x", plane.height,
                                                     " pixels; this server renders at most ", options_.max_pixels,
                                                     " (serve --max-pixels): ask for a larger pixel_mm"));
  }
  const double plan_ms = MsSince(t_plan);
  const BrickCacheStats before = cache_.stats();
  const auto t_bricks = Clock::now();
  VOXCAST_ASSIGN_OR_RETURN(const mpr::SliceSamples samples, Samples(*vol, plane, call.view.frame));
  const double bricks_ms = MsSince(t_bricks);
  const BrickCacheStats after = cache_.stats();

  const auto t_grey = Clock::now();
  const mpr::Window window = mpr::ChooseSliceWindow(NamedWindow(call), call.window_preset, study.modality,
                                                    samples.stored, study.rescale_slope, study.rescale_intercept);
  RenderImage image = GreyRenderImage(plane.width, plane.height,
                                      mpr::GreyPixels(samples.stored, window, study.rescale_slope, study.rescale_intercept));
  const double grey_ms = MsSince(t_grey);
  image.stats.ms = plan_ms + bricks_ms + grey_ms;
  image.stats.bricks_total = vol->original ? 0 : samples.bricks_total;
  image.stats.bricks_skipped = vol->original ? 0 : samples.bricks_total - samples.bricks_needed;
  image.placement = ImagePlacement{plane.right, {-plane.down[0], -plane.down[1], -plane.down[2]}, plane.column_mm};

  FrameResult out;
  // The frame's facts and the burn-in (the LOSSY label of a lossy source, and what the call asks).
  const std::string burn_note = FillFrame(image, call,
                                          SourceFactsOf(vol->encoding, study.rescale_slope, vol->info.modality),
                                          "cpu", "voxcast MPR sampler", out);
  const auto t_encode = Clock::now();
  VOXCAST_ASSIGN_OR_RETURN(out.image, EncodeFrame(image, call, coarse, out.format));
  out.encode_ms = MsSince(t_encode);
  out.frame = call.view.frame;
  out.note = burn_note;
  out.method = "slice";
  out.coarse = coarse;
  out.cache_hits = after.hits - before.hits;
  out.cache_misses = after.misses - before.misses;
  out.slice = SliceFrameGeometry{plane.centre, plane.right, plane.down, plane.normal, plane.column_mm, plane.row_mm,
                                 plane.slab_mm};
  out.window = {{window.width, window.centre}};
  if (call.crosshair) {
    double off = 0;
    const std::array<double, 2> px = plane.PatientToPixel(*call.crosshair, &off);
    // On this plane (within half a slab, or half a slice step for a thin slice) and inside.
    const double half = std::max(plane.slab_mm, plane.slab_step_mm) / 2;
    if (std::abs(off) <= half + 1e-9 && px[0] >= -0.5 && px[1] >= -0.5 && px[0] <= plane.width - 0.5 &&
        px[1] <= plane.height - 0.5) {
      out.crosshair_px = px;
    }
  }
  out.timings.open_ms = open_ms;
  out.timings.plan_ms = plan_ms;
  out.timings.bricks_ms = bricks_ms;
  out.timings.cast_ms = grey_ms;
  out.timings.encode_ms = out.encode_ms;
  out.timings.total_ms = MsSince(t_call);
  return out;
}

absl::StatusOr<MeasureResult> RenderEngine::Measure(const MeasureCall& call) {
  VOXCAST_RETURN_IF_ERROR(ValidateMeasureCall(call));
  // Values at rest, naming no codec: from the original where the policy says so.
  const bool original = call.codec == EncodingChoice::kNewest &&
                        options_.full_quality_source == FullQualitySource::kOriginal;
  VOXCAST_ASSIGN_OR_RETURN(std::shared_ptr<Volume> vol, volumes_->Open(call.study_id, call.codec, original));
  VOXCAST_RETURN_IF_ERROR(CheckFrame(vol->study().dims(), call.frame));
  const Study& study = vol->study();
  MeasureResult out;
  if (!call.pixels.empty()) {
    RenderCall on = *call.on;
    VOXCAST_RETURN_IF_ERROR(ValidateRenderCall(on, vol->facts(), TfSources::kPresetOrJson));
    VOXCAST_ASSIGN_OR_RETURN(const mpr::SlicePlane plane, mpr::ResolvePlane(study, *on.slice));
    for (const auto& p : call.pixels) out.patient_points.push_back(plane.PixelToPatient(p[0], p[1]));
  } else {
    out.patient_points = call.patient_points;
  }
  for (size_t i = 0; i < out.patient_points.size(); ++i) {
    const mpr::Vec3 index = mpr::PatientToIndex(study, out.patient_points[i]);
    double stored;
    if (vol->original) {
      stored = mpr::SampleAt(*vol->original, call.frame, index);
    } else {
      VOXCAST_ASSIGN_OR_RETURN(stored, mpr::SampleAt(*vol->source, call.frame, index));
    }
    if (std::isnan(stored)) {
      return absl::InvalidArgumentError(absl::StrCat("measure: point ", i, " (", out.patient_points[i][0], ", ",
                                                     out.patient_points[i][1], ", ", out.patient_points[i][2],
                                                     " mm) lies outside the volume"));
    }
    out.stored_values.push_back(stored);
    out.values.push_back(stored * study.rescale_slope + study.rescale_intercept);
  }
  out.unit = absl::EqualsIgnoreCase(study.modality, "CT") ? "HU" : "";
  out.source = SourceFactsOf(vol->encoding, study.rescale_slope, vol->info.modality);
  std::vector<mpr::Vec3> path = out.patient_points;
  if (call.polygon) {
    VOXCAST_ASSIGN_OR_RETURN(out.area_mm2, mpr::PolygonAreaMm2(path));
    path.push_back(path.front());  // the perimeter
  }
  out.distance_mm = mpr::PathLengthMm(path);
  return out;
}

}  // namespace voxcast
