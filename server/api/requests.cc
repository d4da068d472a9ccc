#include "server/api/requests.h"

#include <algorithm>
#include <cctype>
#include <cmath>

#include "absl/strings/escaping.h"
#include "absl/strings/str_cat.h"
#include "absl/strings/str_join.h"
#include "common/base/cli_args.h"
#include "common/base/status_macros.h"
#include "common/mpr/window.h"
#include "server/codec/esw_cli.h"
#include "server/codec/keyblock_cli.h"

namespace voxcast {

// ---- Shared pieces --------------------------------------------------------------------------

absl::StatusOr<EncodingChoice> EncodingChoiceFromProto(int codec) {
  switch (codec) {
    case v1::CODEC_UNSPECIFIED: return EncodingChoice::kNewest;
    case v1::CODEC_ORIGINAL: return EncodingChoice::kOriginal;
    case v1::CODEC_ESW: return EncodingChoice::kEsw;
    case v1::CODEC_KEYBLOCK: return EncodingChoice::kKeyBlock;
    default: return absl::InvalidArgumentError(absl::StrCat("unknown codec ", codec));
  }
}

v1::Codec ToProto(EncodingChoice c) {
  switch (c) {
    case EncodingChoice::kOriginal: return v1::CODEC_ORIGINAL;
    case EncodingChoice::kEsw: return v1::CODEC_ESW;
    case EncodingChoice::kKeyBlock: return v1::CODEC_KEYBLOCK;
    case EncodingChoice::kNewest: break;
  }
  return v1::CODEC_UNSPECIFIED;
}

const char* EncodingChoiceName(EncodingChoice c) {
  switch (c) {
    case EncodingChoice::kOriginal: return "original";
    case EncodingChoice::kEsw: return "esw";
    case EncodingChoice::kKeyBlock: return "keyblock";
    case EncodingChoice::kNewest: break;
  }
  return "newest";
}

namespace {

absl::Status CheckFrame(int64_t frame, const StudyFacts& study, absl::string_view field) {
  if (frame < 0 || frame >= study.frames) {
    return absl::OutOfRangeError(absl::StrCat(field, " ", frame, " outside 0..", study.frames - 1));
  }
  return absl::OkStatus();
}

// A transfer function named by a request: a preset's name or a JSON document (a server path
// never: TfSources::kPresetOrJson), without quoting what is neither.
absl::StatusOr<TransferFunction> ResolveTf(const std::string& tf, const std::string& modality, TfSources sources) {
  if (tf.empty()) return TransferFunction::Preset(modality == "CT" ? "ct-bone" : "mr-default");
  if (tf.front() == '{') return TransferFunction::FromJson(tf);
  if (sources == TfSources::kPresetJsonOrFile) return TransferFunction::Load(tf);
  if (tf.size() <= 64 && std::all_of(tf.begin(), tf.end(), [](char c) {
        return std::isalnum(static_cast<unsigned char>(c)) || c == '-' || c == '_';
      })) {
    return TransferFunction::Preset(tf);
  }
  return absl::InvalidArgumentError(
      absl::StrCat("tf: neither a preset name nor a JSON transfer function (", tf.size(), " bytes)"));
}

absl::Status ValidateClusterTf(const ClusterTfSpec& c, RenderMode mode) {
  if (mode != RenderMode::kDvr) return absl::InvalidArgumentError("cluster_tf: cluster transfer functions are for DVR");
  if (c.clusters < 0) return absl::InvalidArgumentError("cluster_tf.clusters is negative");
  if (c.bandwidth_lh_percent != 0 && !(c.bandwidth_lh_percent > 0 && c.bandwidth_lh_percent <= 100)) {
    return absl::InvalidArgumentError("cluster_tf.bandwidth_lh_percent outside (0, 100]");
  }
  if (c.bandwidth_xyz_mm != 0 && !(c.bandwidth_xyz_mm > 0 && c.bandwidth_xyz_mm < 1e4)) {
    return absl::InvalidArgumentError("cluster_tf.bandwidth_xyz_mm must be a positive length");
  }
  for (const ClusterEditSpec& e : c.edits) {
    // Ids are checked against the cut when it is made (server/engine/tf_sessions.cc).
    if (e.opacity && !(*e.opacity >= 0 && *e.opacity <= 1)) {
      return absl::InvalidArgumentError(absl::StrCat("cluster_tf.edits: cluster ", e.id, ": opacity outside 0..1"));
    }
    if (e.colour) {
      for (float v : *e.colour) {
        if (!(v >= 0 && v <= 1)) {
          return absl::InvalidArgumentError(absl::StrCat("cluster_tf.edits: cluster ", e.id, ": colour outside 0..1"));
        }
      }
    }
  }
  return absl::OkStatus();
}

absl::Status ValidateFlow(const FlowSpec& f, RenderMode mode) {
  if (mode != RenderMode::kMip) {
    return absl::InvalidArgumentError("flow: trails are drawn over a MIP (mode MIP or unspecified)");
  }
  if (f.steps < 1 || f.steps > 100000) return absl::InvalidArgumentError("flow.steps outside 1..100000");
  if (f.step < 0 || f.step >= f.steps) {
    return absl::OutOfRangeError(absl::StrCat("flow.step ", f.step, " outside 0..", f.steps - 1));
  }
  if (!(f.wash_steps >= 0) || !(f.opacity >= 0 && f.opacity <= 1)) {
    return absl::InvalidArgumentError("flow: wash_steps >= 0 and opacity in 0..1");
  }
  return absl::OkStatus();
}

}  // namespace

// ---- Render ---------------------------------------------------------------------------------

absl::StatusOr<FrameFormat> ParseFrameFormat(absl::string_view name) {
  if (name == "jpeg" || name == "jpg") return FrameFormat::kJpeg;
  if (name == "png") return FrameFormat::kPng;
  if (name == "webp") return FrameFormat::kWebp;
  if (name == "exr") return FrameFormat::kExr;
  return absl::InvalidArgumentError(
      absl::StrCat("format '", absl::CEscape(name.substr(0, 32)), "': use jpeg, png, webp or exr"));
}

namespace {

// Three coordinates, or none.
absl::StatusOr<std::optional<mpr::Vec3>> Vec3FromProto(const google::protobuf::RepeatedField<double>& v,
                                                       absl::string_view what) {
  if (v.empty()) return std::nullopt;
  if (v.size() != 3) return absl::InvalidArgumentError(absl::StrCat("slice ", what, " needs x, y, z"));
  const mpr::Vec3 out = {v[0], v[1], v[2]};
  for (double x : out)
    if (!std::isfinite(x)) return absl::InvalidArgumentError(absl::StrCat("slice ", what, " must be finite"));
  return out;
}

// The slice of `p`; sets `v.mode` to how its slab combines (unspecified: average).
absl::StatusOr<mpr::PlaneSpec> SliceFromProto(const v1::RenderParams& p, RenderRequest& v) {
  const v1::SliceParams& q = p.slice();
  mpr::PlaneSpec s;
  if (!q.plane().empty()) {
    VOXCAST_ASSIGN_OR_RETURN(mpr::NamedPlane named, mpr::ParseNamedPlane(q.plane()));
    s.named = named;
    s.index = q.index();
  }
  VOXCAST_ASSIGN_OR_RETURN(s.centre, Vec3FromProto(q.centre(), "centre"));
  VOXCAST_ASSIGN_OR_RETURN(std::optional<mpr::Vec3> normal, Vec3FromProto(q.normal(), "normal"));
  VOXCAST_ASSIGN_OR_RETURN(std::optional<mpr::Vec3> up, Vec3FromProto(q.up(), "up"));
  if (!s.named) {
    if (!normal || !up) {
      return absl::InvalidArgumentError("slice needs a plane (axial, coronal, sagittal) or a normal and an up vector");
    }
    s.normal = *normal;
    s.up = *up;
  } else if (normal || up) {
    return absl::InvalidArgumentError("slice: a named plane takes no normal or up vector");
  }
  s.pixel_mm = q.pixel_mm();
  s.slab_mm = q.slab_mm();
  s.width = p.width();
  s.height = p.height();
  switch (p.mode()) {
    case v1::RENDER_MODE_UNSPECIFIED:
    case v1::RENDER_AVERAGE: s.mode = mpr::SlabMode::kAverage, v.mode = RenderMode::kAverage; break;
    case v1::RENDER_MIP: s.mode = mpr::SlabMode::kMip; break;
    case v1::RENDER_MINIP: s.mode = mpr::SlabMode::kMinIp; break;
    default: return absl::InvalidArgumentError("slice: a slab combines by MIP, MINIP or AVERAGE, not DVR");
  }
  return s;
}

}  // namespace

absl::StatusOr<RenderCall> RenderCallFromProto(const v1::RenderParams& p) {
  RenderCall c;
  c.study_id = p.study_id();
  VOXCAST_ASSIGN_OR_RETURN(c.codec, EncodingChoiceFromProto(p.codec()));
  RenderRequest& v = c.view;
  switch (p.mode()) {
    case v1::RENDER_MODE_UNSPECIFIED:
    case v1::RENDER_DVR: v.mode = RenderMode::kDvr; break;
    case v1::RENDER_MIP: v.mode = RenderMode::kMip; break;
    case v1::RENDER_MINIP: v.mode = RenderMode::kMinIp; break;
    case v1::RENDER_AVERAGE: v.mode = RenderMode::kAverage; break;
    default: return absl::InvalidArgumentError(absl::StrCat("unknown render mode ", static_cast<int>(p.mode())));
  }
  v.frame = p.frame();
  v.width = p.width() != 0 ? p.width() : 512;
  v.height = p.height() != 0 ? p.height() : 512;
  v.camera.azimuth_deg = p.azimuth_deg();
  v.camera.elevation_deg = p.elevation_deg();
  v.camera.zoom = p.zoom() != 0 ? p.zoom() : 1;
  v.camera.perspective = p.perspective();
  v.camera.fov_deg = p.fov_deg() != 0 ? p.fov_deg() : 30;
  if (!p.view().empty()) {
    VOXCAST_ASSIGN_OR_RETURN(v.camera.view, ParseNamedView(p.view()));
  }
  if (!p.fit().empty()) {
    VOXCAST_ASSIGN_OR_RETURN(v.camera.fit, ParseCameraFit(p.fit()));
  }
  if (p.window() != 0 || p.level() != 0) {
    v.window = p.window();
    v.level = p.level();
  }
  if (p.crop_lo_size() || p.crop_hi_size()) {
    if (p.crop_lo_size() != 3 || p.crop_hi_size() != 3) return absl::InvalidArgumentError("crop needs 3 lo and 3 hi values");
    CropBox box;
    for (int a = 0; a < 3; ++a) box.lo[a] = p.crop_lo(a), box.hi[a] = p.crop_hi(a);
    v.crop = box;
  }
  v.step = p.step() != 0 ? p.step() : 0.5;
  v.shading = !p.no_shading();
  v.jitter = !p.no_jitter();
  c.tf = p.tf();
  switch (p.format()) {
    case v1::IMAGE_FORMAT_UNSPECIFIED: c.format = FrameFormat::kAuto; break;
    case v1::IMAGE_JPEG: c.format = FrameFormat::kJpeg; break;
    case v1::IMAGE_PNG: c.format = FrameFormat::kPng; break;
    case v1::IMAGE_WEBP: c.format = FrameFormat::kWebp; break;
    case v1::IMAGE_EXR: c.format = FrameFormat::kExr; break;
    default:
      return absl::InvalidArgumentError(absl::StrCat(
          "format ", static_cast<int>(p.format()), ": unknown image format (IMAGE_JPEG, IMAGE_PNG, IMAGE_WEBP or IMAGE_EXR)"));
  }
  c.jpeg_quality = p.jpeg_quality() != 0 ? p.jpeg_quality() : 85;
  c.lossless = p.lossless();
  VOXCAST_ASSIGN_OR_RETURN(c.background, ParseFrameBackground(p.background()));
  c.burn_in.lossy_label = !p.burn_in().no_lossy_label();
  c.burn_in.orientation = p.burn_in().orientation();
  c.burn_in.scale_bar = p.burn_in().scale_bar();
  c.burn_in.source_label = p.burn_in().source_label();
  c.keyimages = !p.no_keyimage();
  c.backend = p.backend();
  if (p.has_cluster_tf() && !p.cluster_tf().tf_id().empty()) {
    const v1::ClusterTfParams& t = p.cluster_tf();
    ClusterTfSpec s;
    s.tf_id = t.tf_id();
    s.clusters = t.clusters();
    s.bandwidth_lh_percent = t.bandwidth_lh_percent();
    s.three_step = t.three_step();
    s.bandwidth_xyz_mm = t.bandwidth_xyz_mm();
    for (const v1::ClusterEdit& e : t.edits()) {
      ClusterEditSpec edit;
      edit.id = e.id();
      if (e.set_opacity()) edit.opacity = e.opacity();
      if (e.colour_size() != 0) {
        if (e.colour_size() != 3) {
          return absl::InvalidArgumentError(absl::StrCat("cluster_tf.edits: cluster ", e.id(), ": colour needs r, g, b"));
        }
        edit.colour = std::array<float, 3>{e.colour(0), e.colour(1), e.colour(2)};
      }
      s.edits.push_back(edit);
    }
    c.cluster_tf = std::move(s);
  }
  if (p.has_slice()) {
    VOXCAST_ASSIGN_OR_RETURN(c.slice, SliceFromProto(p, v));
  }
  c.window_preset = p.window_preset();
  if (p.has_flow() && !p.flow().tree_id().empty()) {
    const v1::FlowParams& f = p.flow();
    FlowSpec s;
    s.tree_id = f.tree_id();
    s.q0_ml_per_s = f.q0_ml_per_s();
    s.v0_ml = f.v0_ml();
    s.steps = f.steps() != 0 ? f.steps() : 32;
    s.step = f.step();
    s.wash_steps = f.wash_steps() != 0 ? f.wash_steps() : 8;
    s.opacity = f.opacity() != 0 ? f.opacity() : 0.85f;
    c.flow = std::move(s);
    // Trails are drawn over a MIP: "unspecified" means MIP here.
    if (p.mode() == v1::RENDER_MODE_UNSPECIFIED) v.mode = RenderMode::kMip;
  }
  return c;
}

v1::RenderParams ToProto(const RenderCall& c) {
  v1::RenderParams p;
  const RenderRequest& v = c.view;
  p.set_study_id(c.study_id);
  p.set_codec(ToProto(c.codec));
  switch (v.mode) {
    case RenderMode::kDvr: p.set_mode(v1::RENDER_DVR); break;
    case RenderMode::kMip: p.set_mode(v1::RENDER_MIP); break;
    case RenderMode::kMinIp: p.set_mode(v1::RENDER_MINIP); break;
    case RenderMode::kAverage: p.set_mode(v1::RENDER_AVERAGE); break;
  }
  p.set_frame(v.frame);
  p.set_width(v.width);
  p.set_height(v.height);
  p.set_azimuth_deg(v.camera.azimuth_deg);
  p.set_elevation_deg(v.camera.elevation_deg);
  p.set_zoom(v.camera.zoom);
  p.set_perspective(v.camera.perspective);
  p.set_fov_deg(v.camera.fov_deg);
  p.set_view(std::string(NamedViewName(v.camera.view)));
  p.set_fit(std::string(CameraFitName(v.camera.fit)));
  p.set_tf(c.tf);
  if (v.window) p.set_window(*v.window);
  if (v.level) p.set_level(*v.level);
  if (v.crop) {
    for (int a = 0; a < 3; ++a) p.add_crop_lo(v.crop->lo[a]);
    for (int a = 0; a < 3; ++a) p.add_crop_hi(v.crop->hi[a]);
  }
  p.set_step(v.step);
  p.set_no_shading(!v.shading);
  p.set_no_jitter(!v.jitter);
  switch (c.format) {
    case FrameFormat::kAuto: p.set_format(v1::IMAGE_FORMAT_UNSPECIFIED); break;
    case FrameFormat::kJpeg: p.set_format(v1::IMAGE_JPEG); break;
    case FrameFormat::kPng: p.set_format(v1::IMAGE_PNG); break;
    case FrameFormat::kWebp: p.set_format(v1::IMAGE_WEBP); break;
    case FrameFormat::kExr: p.set_format(v1::IMAGE_EXR); break;
  }
  p.set_jpeg_quality(c.jpeg_quality);
  p.set_lossless(c.lossless);
  p.set_background(FrameBackgroundName(c.background));
  if (c.burn_in != BurnIn{}) {  // unset stays unset: proto -> struct -> proto keeps the message
    v1::BurnInParams& b = *p.mutable_burn_in();
    b.set_no_lossy_label(!c.burn_in.lossy_label);
    b.set_orientation(c.burn_in.orientation);
    b.set_scale_bar(c.burn_in.scale_bar);
    b.set_source_label(c.burn_in.source_label);
  }
  p.set_no_keyimage(!c.keyimages);
  p.set_backend(c.backend);
  if (c.cluster_tf) {
    const ClusterTfSpec& s = *c.cluster_tf;
    v1::ClusterTfParams* t = p.mutable_cluster_tf();
    t->set_tf_id(s.tf_id);
    t->set_clusters(s.clusters);
    t->set_bandwidth_lh_percent(s.bandwidth_lh_percent);
    t->set_three_step(s.three_step);
    t->set_bandwidth_xyz_mm(s.bandwidth_xyz_mm);
    for (const ClusterEditSpec& e : s.edits) {
      v1::ClusterEdit* x = t->add_edits();
      x->set_id(e.id);
      if (e.opacity) x->set_set_opacity(true), x->set_opacity(*e.opacity);
      if (e.colour) {
        for (float k : *e.colour) x->add_colour(k);
      }
    }
  }
  if (c.slice) {
    const mpr::PlaneSpec& s = *c.slice;
    v1::SliceParams* q = p.mutable_slice();
    if (s.named) {
      q->set_plane(std::string(mpr::NamedPlaneName(*s.named)));
      q->set_index(s.index);
    } else {
      for (double x : s.normal) q->add_normal(x);
      for (double x : s.up) q->add_up(x);
    }
    if (s.centre) {
      for (double x : *s.centre) q->add_centre(x);
    }
    q->set_pixel_mm(s.pixel_mm);
    q->set_slab_mm(s.slab_mm);
    p.set_width(s.width);
    p.set_height(s.height);
  }
  p.set_window_preset(c.window_preset);
  if (c.flow) {
    const FlowSpec& s = *c.flow;
    v1::FlowParams* f = p.mutable_flow();
    f->set_tree_id(s.tree_id);
    f->set_q0_ml_per_s(s.q0_ml_per_s);
    f->set_v0_ml(s.v0_ml);
    f->set_steps(s.steps);
    f->set_step(s.step);
    f->set_wash_steps(s.wash_steps);
    f->set_opacity(s.opacity);
  }
  return p;
}

absl::Status ValidateRenderView(const RenderCall& call) {
  const RenderRequest& r = call.view;
  // Checked before any work: a huge image would be allocated before MakeView runs.
  if (r.width < 1 || r.height < 1 || r.width > kMaxImageEdge || r.height > kMaxImageEdge) {
    return absl::InvalidArgumentError(absl::StrCat("size ", r.width, "x", r.height, ": each side 1..", kMaxImageEdge));
  }
  if (!(r.camera.zoom > 0)) return absl::InvalidArgumentError(absl::StrCat("zoom ", r.camera.zoom, " must be positive"));
  if (!(r.camera.zoom >= kMinZoom && r.camera.zoom <= kMaxZoom)) {
    return absl::InvalidArgumentError(absl::StrCat("zoom ", r.camera.zoom, " outside ", kMinZoom, "..", kMaxZoom));
  }
  for (auto [name, v] : {std::pair<const char*, double>{"azimuth", r.camera.azimuth_deg}, {"elevation", r.camera.elevation_deg}}) {
    if (!(std::abs(v) <= kMaxCameraAngleDeg)) {
      return absl::InvalidArgumentError(
          absl::StrCat(name, " ", v, " outside -", kMaxCameraAngleDeg, "..", kMaxCameraAngleDeg, " degrees"));
    }
  }
  if (!(r.step >= kMinRenderStep && r.step <= kMaxRenderStep)) {
    return absl::InvalidArgumentError(
        absl::StrCat("step ", r.step, " outside ", kMinRenderStep, "..", kMaxRenderStep, " (smallest spacings)"));
  }
  if (!(r.early_termination > 0) || r.early_termination > 1) {
    return absl::InvalidArgumentError(absl::StrCat("ert ", r.early_termination, " outside (0, 1]"));
  }
  if (!(r.camera.fov_deg > 0) || r.camera.fov_deg >= 180) {
    return absl::InvalidArgumentError(absl::StrCat("fov ", r.camera.fov_deg, " outside (0, 180)"));
  }
  if (r.frame < 0) return absl::OutOfRangeError(absl::StrCat("frame ", r.frame, " is negative"));
  if (r.crop) {
    for (int a = 0; a < 3; ++a) {
      if (r.crop->lo[a] > r.crop->hi[a]) {
        return absl::InvalidArgumentError(
            absl::StrCat("crop: corner ", r.crop->lo[a], " above ", r.crop->hi[a], " on axis ", a));
      }
    }
  }
  if (call.slice && r.mode == RenderMode::kDvr) {
    return absl::InvalidArgumentError("slice: a slab combines by MIP, MinIP or average, not DVR");
  }
  if (call.slice && (call.flow || call.cluster_tf)) {
    return absl::InvalidArgumentError("slice: no flow or cluster transfer function on a slice");
  }
  if (!call.window_preset.empty()) {
    // The name only (every preset applies to CT); the modality is ValidateRenderCall's.
    VOXCAST_RETURN_IF_ERROR(mpr::FindWindowPreset(call.window_preset, "CT").status());
  }
  if (r.window.has_value() != r.level.has_value()) return absl::InvalidArgumentError("window and level go together");
  if (r.window && !(*r.window > 0 && std::isfinite(*r.window))) return absl::InvalidArgumentError("window must be positive");
  if (r.level && !std::isfinite(*r.level)) return absl::InvalidArgumentError("level must be finite");
  if (call.jpeg_quality < 1 || call.jpeg_quality > 100) {
    return absl::InvalidArgumentError(absl::StrCat("jpeg_quality ", call.jpeg_quality, " outside 1..100"));
  }
  if (call.lossless && call.format != FrameFormat::kWebp) {
    return absl::InvalidArgumentError("lossless: only the WebP format has a lossless option (PNG is lossless)");
  }
  if (call.cluster_tf) VOXCAST_RETURN_IF_ERROR(ValidateClusterTf(*call.cluster_tf, r.mode));
  if (call.flow) VOXCAST_RETURN_IF_ERROR(ValidateFlow(*call.flow, r.mode));
  return absl::OkStatus();
}

absl::Status ValidateRenderCall(RenderCall& call, const StudyFacts& study, TfSources sources) {
  VOXCAST_RETURN_IF_ERROR(ValidateRenderView(call));
  VOXCAST_RETURN_IF_ERROR(CheckFrame(call.view.frame, study, "frame"));
  VOXCAST_ASSIGN_OR_RETURN(call.view.tf, ResolveTf(call.tf, study.modality, sources));
  if (!call.window_preset.empty()) {
    // A CT preset is in Hounsfield units: refused on a study of another modality.
    VOXCAST_RETURN_IF_ERROR(mpr::FindWindowPreset(call.window_preset, study.modality).status());
  }
  return absl::OkStatus();
}

// ---- Measurement --------------------------------------------------------------------------

absl::StatusOr<MeasureCall> MeasureCallFromProto(const v1::MeasureRequest& r) {
  MeasureCall c;
  c.study_id = r.study_id();
  VOXCAST_ASSIGN_OR_RETURN(c.codec, EncodingChoiceFromProto(r.codec()));
  c.frame = r.frame();
  c.polygon = r.polygon();
  if (r.pixels_size() % 2 != 0) return absl::InvalidArgumentError("pixels: x, y pairs");
  if (r.patient_points_size() % 3 != 0) return absl::InvalidArgumentError("patient_points: x, y, z triples");
  if (r.pixels_size() / 2 > kMaxMeasurePoints || r.patient_points_size() / 3 > kMaxMeasurePoints) {
    return absl::InvalidArgumentError(absl::StrCat("at most ", kMaxMeasurePoints, " points"));
  }
  for (int i = 0; i + 1 < r.pixels_size(); i += 2) c.pixels.push_back({r.pixels(i), r.pixels(i + 1)});
  for (int i = 0; i + 2 < r.patient_points_size(); i += 3) {
    c.patient_points.push_back({r.patient_points(i), r.patient_points(i + 1), r.patient_points(i + 2)});
  }
  if (r.has_on()) {
    v1::RenderParams on = r.on();
    on.set_study_id(r.study_id());
    on.set_codec(r.codec());
    on.set_frame(r.frame());
    VOXCAST_ASSIGN_OR_RETURN(c.on, RenderCallFromProto(on));
  }
  return c;
}

absl::Status ValidateMeasureCall(const MeasureCall& c) {
  if (!c.pixels.empty() && !c.patient_points.empty()) {
    return absl::InvalidArgumentError("measure: pixels or patient_points, not both");
  }
  const size_t n = c.pixels.size() + c.patient_points.size();
  if (n == 0) return absl::InvalidArgumentError("measure: no points");
  if (c.polygon && n < 3) return absl::InvalidArgumentError("measure: a polygon needs at least three points");
  if (!c.pixels.empty() && !(c.on && c.on->slice)) {
    return absl::InvalidArgumentError("measure: pixels need the slice they lie on (`on` with a slice)");
  }
  for (const auto& p : c.pixels)
    if (!std::isfinite(p[0]) || !std::isfinite(p[1])) return absl::InvalidArgumentError("measure: pixels must be finite");
  for (const auto& p : c.patient_points)
    for (double x : p)
      if (!std::isfinite(x)) return absl::InvalidArgumentError("measure: patient_points must be finite");
  if (c.frame < 0) return absl::OutOfRangeError(absl::StrCat("frame ", c.frame, " is negative"));
  return absl::OkStatus();
}

// ---- Transfer-function design ---------------------------------------------------------------

absl::StatusOr<DesignTfCall> DesignTfCallFromProto(const v1::DesignTfRequest& r) {
  DesignTfCall c;
  c.study_id = r.study_id();
  VOXCAST_ASSIGN_OR_RETURN(c.codec, EncodingChoiceFromProto(r.codec()));
  c.frame = r.frame();
  if (r.clusters() != 0) c.clusters = r.clusters();
  if (r.bandwidth_lh_percent() != 0) c.bandwidth_lh_percent = r.bandwidth_lh_percent();
  c.three_step = r.three_step();
  if (r.bandwidth_xyz_mm() != 0) c.bandwidth_xyz_mm = r.bandwidth_xyz_mm();
  c.want_histogram = r.want_histogram();
  return c;
}

v1::DesignTfRequest ToProto(const DesignTfCall& c) {
  v1::DesignTfRequest r;
  r.set_study_id(c.study_id);
  r.set_codec(ToProto(c.codec));
  r.set_frame(c.frame);
  r.set_clusters(c.clusters);
  r.set_bandwidth_lh_percent(c.bandwidth_lh_percent);
  r.set_three_step(c.three_step);
  r.set_bandwidth_xyz_mm(c.bandwidth_xyz_mm);
  r.set_want_histogram(c.want_histogram);
  return r;
}

AutoTfOptions DesignTfCall::Options() const {
  AutoTfOptions o;
  o.clusters = clusters;
  o.bandwidth_lh = bandwidth_lh_percent / 100;
  o.three_step = three_step;
  o.bandwidth_xyz_mm = bandwidth_xyz_mm;
  return o;
}

absl::Status ValidateAutoTfOptions(const AutoTfOptions& o) {
  if (o.clusters < 1 || o.clusters > 65535) {
    return absl::InvalidArgumentError(absl::StrCat("clusters ", o.clusters, ": a count from 1 to 65535"));
  }
  if (!(o.bandwidth_lh > 0 && o.bandwidth_lh <= 1)) {
    return absl::InvalidArgumentError(
        absl::StrCat("bandwidth_lh ", o.bandwidth_lh * 100, "%: a percentage of max_LH in (0, 100]"));
  }
  if (!(o.bandwidth_xyz_mm > 0 && o.bandwidth_xyz_mm < 1e4)) {
    return absl::InvalidArgumentError(absl::StrCat("bandwidth_xyz ", o.bandwidth_xyz_mm, ": a spatial bandwidth in mm"));
  }
  if (o.bins < 8 || o.bins > 4096) return absl::InvalidArgumentError(absl::StrCat("bins ", o.bins, ": a histogram size from 8 to 4096"));
  if (!(o.lh.gradient_fraction >= 0 && o.lh.gradient_fraction < 1)) {
    return absl::InvalidArgumentError(absl::StrCat("gradient_fraction ", o.lh.gradient_fraction, ": a fraction in [0, 1)"));
  }
  return absl::OkStatus();
}

absl::Status ValidateDesignTfCall(const DesignTfCall& c, const StudyFacts& study) {
  VOXCAST_RETURN_IF_ERROR(CheckFrame(c.frame, study, "frame"));
  return ValidateAutoTfOptions(c.Options());
}

// ---- Vessel modelling -----------------------------------------------------------------------

absl::StatusOr<ModelVesselsCall> ModelVesselsCallFromProto(const v1::ModelVesselsRequest& r) {
  ModelVesselsCall c;
  c.study_id = r.study_id();
  VOXCAST_ASSIGN_OR_RETURN(c.codec, EncodingChoiceFromProto(r.codec()));
  c.frame = r.frame();
  vessel::RegionGrowOptions& g = c.options.grow;
  g.seed_lo = r.seed_lo();
  g.seed_hi = r.seed_hi();
  g.allowed_lo = r.allowed_lo();
  g.allowed_hi = r.allowed_hi();
  g.max_difference = r.max_difference() != 0 ? r.max_difference() : g.allowed_hi - g.allowed_lo;
  g.min_voxels = r.min_voxels() != 0 ? r.min_voxels() : 100;
  if (r.crop_size() != 0) {
    if (r.crop_size() != 6) return absl::InvalidArgumentError("crop needs x0, y0, z0, x1, y1, z1");
    std::array<int64_t, 6> box;
    for (int k = 0; k < 6; ++k) box[k] = r.crop(k);
    g.box = box;
  }
  if (r.root_size() != 0) {
    if (r.root_size() != 3) return absl::InvalidArgumentError("root needs x, y, z");
    c.options.root = vessel::Point3{r.root(0), r.root(1), r.root(2)};
  }
  if (r.closing() < -1 || r.closing() > 8) return absl::InvalidArgumentError("closing outside -1..8");
  c.options.closing_radius = r.closing() == -1 ? 0 : r.closing() == 0 ? 1 : r.closing();
  return c;
}

v1::ModelVesselsRequest ToProto(const ModelVesselsCall& c) {
  v1::ModelVesselsRequest r;
  const vessel::RegionGrowOptions& g = c.options.grow;
  r.set_study_id(c.study_id);
  r.set_codec(ToProto(c.codec));
  r.set_frame(c.frame);
  r.set_seed_lo(g.seed_lo);
  r.set_seed_hi(g.seed_hi);
  r.set_allowed_lo(g.allowed_lo);
  r.set_allowed_hi(g.allowed_hi);
  r.set_max_difference(g.max_difference);
  r.set_min_voxels(g.min_voxels);
  if (g.box) {
    for (int64_t v : *g.box) r.add_crop(v);
  }
  if (c.options.root) {
    r.add_root((*c.options.root)[0]);
    r.add_root((*c.options.root)[1]);
    r.add_root((*c.options.root)[2]);
  }
  r.set_closing(c.options.closing_radius == 0 ? -1 : c.options.closing_radius);
  return r;
}

absl::Status ValidateVesselModelOptions(const vessel::VesselModelOptions& o) {
  const vessel::RegionGrowOptions& g = o.grow;
  for (auto [name, v] : {std::pair<const char*, double>{"seed_range", g.seed_lo}, {"seed_range", g.seed_hi},
                         {"allowed", g.allowed_lo}, {"allowed", g.allowed_hi}, {"max_diff", g.max_difference}}) {
    if (!std::isfinite(v)) return absl::InvalidArgumentError(absl::StrCat(name, ": not a finite number"));
  }
  if (g.min_voxels < 1 || g.min_voxels > int64_t{1000000000000}) {
    return absl::InvalidArgumentError(absl::StrCat("min_voxels ", g.min_voxels, ": 1 or more"));
  }
  if (g.connectivity != 6 && g.connectivity != 18 && g.connectivity != 26) {
    return absl::InvalidArgumentError(absl::StrCat("connectivity ", g.connectivity, ": 6, 18 or 26"));
  }
  if (o.closing_radius < 0 || o.closing_radius > 8) {
    return absl::InvalidArgumentError(absl::StrCat("closing ", o.closing_radius, ": 0..8 voxels"));
  }
  if (o.tree.control_spacing < 1 || o.tree.control_spacing > 1000) {
    return absl::InvalidArgumentError(absl::StrCat("control_spacing ", o.tree.control_spacing, ": 1..1000 skeleton voxels"));
  }
  if (!(o.tree.samples_per_voxel > 0) || o.tree.samples_per_voxel > 100) {
    return absl::InvalidArgumentError(absl::StrCat("density ", o.tree.samples_per_voxel, ": samples per voxel in (0, 100]"));
  }
  if (o.root) {
    for (double v : *o.root) {
      if (!std::isfinite(v)) return absl::InvalidArgumentError("root: not a finite point");
    }
  }
  return absl::OkStatus();
}

absl::Status ValidateModelVesselsCall(const ModelVesselsCall& c, const StudyFacts& study) {
  VOXCAST_RETURN_IF_ERROR(CheckFrame(c.frame, study, "frame"));
  return ValidateVesselModelOptions(c.options);
}

// ---- Listing studies ------------------------------------------------------------------------

namespace {

// A client's value in a message: quoted when short and printable, else only its size.
std::string Shown(absl::string_view v) {
  const bool printable = std::all_of(v.begin(), v.end(), [](char c) { return c >= 0x20 && c < 0x7F; });
  if (printable && v.size() <= 64) return absl::StrCat("'", v, "'");
  return absl::StrCat("(", v.size(), " bytes)");
}

// Whether every character of `v` is in `allowed` or a digit.
bool DigitsOr(absl::string_view v, absl::string_view allowed, bool upper_case_letters) {
  return std::all_of(v.begin(), v.end(), [&](char c) {
    return (c >= '0' && c <= '9') || (upper_case_letters && c >= 'A' && c <= 'Z') ||
           allowed.find(c) != absl::string_view::npos;
  });
}

}  // namespace

absl::StatusOr<StudyFilter> StudyFilterFromProto(const v1::ListStudiesRequest& r) {
  StudyFilter f;
  f.patient_id = r.patient_id();
  f.study_uid = r.study_uid();
  f.modality = r.modality();
  f.study_date_from = r.study_date_from();
  f.study_date_to = r.study_date_to();
  auto bad = [](absl::string_view field, absl::string_view value, absl::string_view why) {
    return absl::InvalidArgumentError(absl::StrCat("ListStudies: ", field, " ", Shown(value), " ", why));
  };
  // Stored text is cleaned (CleanIdentityText): a value it would change matches nothing.
  if (CleanIdentityText(f.patient_id) != f.patient_id) {
    return bad("patient_id", f.patient_id,
               absl::StrCat("holds control characters or outer spaces, or passes ", kMaxIdentityBytes, " bytes"));
  }
  if (f.study_uid.size() > 64 || !DigitsOr(f.study_uid, ".", false)) {
    return bad("study_uid", f.study_uid, "is not a DICOM UID (digits and dots, at most 64)");
  }
  if (f.modality.size() > 16 || !DigitsOr(f.modality, " _", true)) {
    return bad("modality", f.modality, "is not a DICOM modality (A-Z, 0-9, space and _, at most 16)");
  }
  for (const auto& [field, value] : {std::pair<const char*, const std::string&>{"study_date_from", f.study_date_from},
                                     {"study_date_to", f.study_date_to}}) {
    if (!value.empty() && !IsDicomDate(value)) return bad(field, value, "is not a DICOM date (YYYYMMDD)");
  }
  if (!f.study_date_from.empty() && !f.study_date_to.empty() && f.study_date_from > f.study_date_to) {
    return absl::InvalidArgumentError(absl::StrCat("ListStudies: study_date_from ", f.study_date_from,
                                                   " is after study_date_to ", f.study_date_to));
  }
  return f;
}

// ---- Encode jobs ----------------------------------------------------------------------------

namespace {

// The params map as the command line `voxcast-server encode --codec CODEC` would have
// parsed it: names without dashes, switches with the value "".
absl::StatusOr<CliArgs> ParamsAsFlags(const std::map<std::string, std::string>& params,
                                      const std::set<std::string>& valued, const std::set<std::string>& flags,
                                      const char* codec) {
  CliArgs args;
  for (const auto& [k, v] : params) {
    if (valued.count(k)) {
      args.options[k] = v;
    } else if (flags.count(k)) {
      if (!v.empty()) {
        return absl::InvalidArgumentError(
            absl::StrCat("parameter '", k, "' of ", codec, " is a switch: give it the value \"\", not '", v, "'"));
      }
      args.switches.insert(k);
    } else {
      std::vector<std::string> known(valued.begin(), valued.end());
      known.insert(known.end(), flags.begin(), flags.end());
      std::sort(known.begin(), known.end());
      return absl::InvalidArgumentError(absl::StrCat("unknown parameter '", k, "' for codec ", codec, " (known: ",
                                                     absl::StrJoin(known, ", "), ")"));
    }
  }
  return args;
}

}  // namespace

absl::StatusOr<EncodeCall> EncodeCallFromProto(const v1::SubmitEncodeRequest& r) {
  EncodeCall c;
  c.study_id = r.study_id();
  if (c.study_id.empty()) return absl::InvalidArgumentError("SubmitEncode: study_id is empty");
  for (const auto& [k, v] : r.params()) c.params[k] = v;
  // The same flags and parsers as `voxcast-server encode --codec esw|keyblock`, so a job
  // accepts exactly what the command line accepts and encodes exactly as it does.
  if (r.codec() == v1::CODEC_ESW) {
    c.codec = EncodingChoice::kEsw;
    VOXCAST_ASSIGN_OR_RETURN(CliArgs args, ParamsAsFlags(c.params, EswValuedOptions(), EswFlagOptions(), "esw"));
    absl::StatusOr<esw::EswOptions> o = ParseEswOptions(args);
    if (!o.ok()) return absl::InvalidArgumentError(absl::StrCat("esw params: ", o.status().message()));
    c.esw = *std::move(o);
  } else if (r.codec() == v1::CODEC_KEYBLOCK) {
    c.codec = EncodingChoice::kKeyBlock;
    static const std::set<std::string> kNoFlags;
    VOXCAST_ASSIGN_OR_RETURN(CliArgs args, ParamsAsFlags(c.params, KeyBlockValuedOptions(), kNoFlags, "keyblock"));
    absl::StatusOr<keyblock::KeyBlockOptions> o = ParseKeyBlockOptions(args);
    if (!o.ok()) return absl::InvalidArgumentError(absl::StrCat("keyblock params: ", o.status().message()));
    c.keyblock = *std::move(o);
  } else {
    const std::string name = v1::Codec_Name(r.codec());
    return absl::InvalidArgumentError(absl::StrCat("SubmitEncode: codec must be CODEC_ESW or CODEC_KEYBLOCK, not ",
                                                   name.empty() ? absl::StrCat(r.codec()) : name));
  }
  return c;
}

v1::SubmitEncodeRequest ToProto(const EncodeCall& c) {
  v1::SubmitEncodeRequest r;
  r.set_study_id(c.study_id);
  r.set_codec(ToProto(c.codec));
  for (const auto& [k, v] : c.params) (*r.mutable_params())[k] = v;
  return r;
}

// ---- Fetch ----------------------------------------------------------------------------------

absl::StatusOr<FetchCall> FetchCallFromProto(const v1::GetBricksRequest& r) {
  FetchCall c;
  c.study_id = r.study_id();
  VOXCAST_ASSIGN_OR_RETURN(c.codec, EncodingChoiceFromProto(r.codec()));
  c.frame = r.frame();
  if (r.region_lo_size() == 0 && r.region_hi_size() == 0) return c;
  if (r.region_lo_size() != 3 || r.region_hi_size() != 3) {
    return absl::InvalidArgumentError(absl::StrCat("a region needs 3 lower and 3 upper bounds (x, y, z), got ",
                                                   r.region_lo_size(), " and ", r.region_hi_size()));
  }
  std::array<int64_t, 6> box;
  for (int a = 0; a < 3; ++a) box[a] = r.region_lo(a), box[3 + a] = r.region_hi(a);
  c.region = box;
  return c;
}

v1::GetBricksRequest ToProto(const FetchCall& c) {
  v1::GetBricksRequest r;
  r.set_study_id(c.study_id);
  r.set_codec(ToProto(c.codec));
  r.set_frame(c.frame);
  if (c.region) {
    for (int a = 0; a < 3; ++a) r.add_region_lo((*c.region)[a]);
    for (int a = 0; a < 3; ++a) r.add_region_hi((*c.region)[3 + a]);
  }
  return r;
}

absl::Status ValidateFetchCall(const FetchCall& c, const Dims& d) {
  if (c.frame < 0 || c.frame >= d.t) return absl::OutOfRangeError(absl::StrCat("frame ", c.frame, " outside 0..", d.t - 1));
  if (!c.region) return absl::OkStatus();
  const int64_t n[3] = {d.x, d.y, d.z};
  constexpr absl::string_view kAxis[3] = {"x", "y", "z"};
  const std::array<int64_t, 6>& b = *c.region;
  for (int a = 0; a < 3; ++a) {
    if (b[a] >= b[3 + a]) {
      return absl::InvalidArgumentError(absl::StrCat("region [", b[a], ", ", b[3 + a], ") along axis ", kAxis[a], " is empty"));
    }
  }
  for (int a = 0; a < 3; ++a) {
    if (b[a] < 0 || b[3 + a] > n[a]) {
      return absl::OutOfRangeError(
          absl::StrCat("region [", b[a], ", ", b[3 + a], ") along axis ", kAxis[a], " lies outside 0..", n[a]));
    }
  }
  return absl::OkStatus();
}

}  // namespace voxcast
