#include "server/api/results.h"

#include <utility>

namespace voxcast {

void ToProto(FrameResult r, v1::RenderedFrame& out) {
  out.set_frame(r.frame);
  out.set_width(r.width);
  out.set_height(r.height);
  switch (r.format) {
    case FrameFormat::kJpeg: out.set_format(v1::IMAGE_JPEG); break;
    case FrameFormat::kWebp: out.set_format(v1::IMAGE_WEBP); break;
    case FrameFormat::kExr: out.set_format(v1::IMAGE_EXR); break;
    default: out.set_format(v1::IMAGE_PNG); break;
  }
  out.set_image(std::move(r.image));
  out.set_coarse(r.coarse);
  out.set_render_ms(r.render_ms);
  out.set_encode_ms(r.encode_ms);
  out.set_backend(r.backend);
  out.set_renderer(r.renderer);
  out.set_method(r.method);
  out.set_note(r.note);
  out.set_server(r.server);
  out.set_bricks_total(r.bricks_total);
  out.set_bricks_skipped(r.bricks_skipped);
  out.set_cache_hits(r.cache_hits);
  out.set_cache_misses(r.cache_misses);
  v1::FrameTimings& t = *out.mutable_timings();
  t.set_open_ms(r.timings.open_ms);
  t.set_wait_ms(r.timings.wait_ms);
  t.set_plan_ms(r.timings.plan_ms);
  t.set_bricks_ms(r.timings.bricks_ms);
  t.set_cast_ms(r.timings.cast_ms);
  t.set_encode_ms(r.timings.encode_ms);
  t.set_total_ms(r.timings.total_ms);
  t.set_previous_send_ms(r.timings.previous_send_ms);
  out.set_more_follows(r.more_follows);
  ToProto(r.source, *out.mutable_source());
  v1::EdgeLabels& e = *out.mutable_edges();
  e.set_left(r.edges.left);
  e.set_right(r.edges.right);
  e.set_top(r.edges.top);
  e.set_bottom(r.edges.bottom);
  out.set_mm_per_pixel(r.mm_per_pixel);
  if (r.slice) {
    v1::SliceGeometry& g = *out.mutable_slice();
    for (int a = 0; a < 3; ++a) {
      g.add_centre(r.slice->centre[a]);
      g.add_right(r.slice->right[a]);
      g.add_down(r.slice->down[a]);
      g.add_normal(r.slice->normal[a]);
    }
    g.set_column_mm(r.slice->column_mm);
    g.set_row_mm(r.slice->row_mm);
    g.set_slab_mm(r.slice->slab_mm);
  }
  out.set_view_id(std::move(r.view_id));
  if (r.crosshair_px) {
    out.add_crosshair_px((*r.crosshair_px)[0]);
    out.add_crosshair_px((*r.crosshair_px)[1]);
  }
  if (r.window) {
    out.set_window((*r.window)[0]);
    out.set_level((*r.window)[1]);
  }
}

void ToProto(const MeasureResult& r, v1::MeasureResult& out) {
  for (const auto& p : r.patient_points)
    for (double x : p) out.add_patient_points(x);
  for (double v : r.stored_values) out.add_stored_values(v);
  for (double v : r.values) out.add_values(v);
  out.set_unit(r.unit);
  out.set_distance_mm(r.distance_mm);
  if (r.area_mm2) out.set_area_mm2(*r.area_mm2);
  ToProto(r.source, *out.mutable_source());
}

void ToProto(const SourceFacts& s, v1::SourceInfo& out) {
  out.set_codec(ToProtoCodec(s.codec));
  for (const auto& [k, v] : s.params) (*out.mutable_params())[k] = v;
  out.set_lossy(s.lossy);
  out.set_max_abs_err(s.max_abs_err);
  out.set_psnr_range_db(s.psnr_range_db);
  out.set_label(s.label);
}

void ToProto(DesignedTfResult r, v1::DesignedTf& out) {
  out.set_tf_id(r.tf_id);
  out.set_study_id(r.study_id);
  out.set_frame(r.frame);
  out.set_tf_json(std::move(r.tf_json));
  out.set_clusters(r.clusters);
  out.set_initial_clusters(r.initial_clusters);
  out.set_boundary_voxels(r.boundary_voxels);
  out.set_design_ms(r.design_ms);
  out.set_histogram_png(std::move(r.histogram_png));
}

void ToProto(VesselTreeResult r, v1::VesselTree& out) {
  out.set_tree_id(r.tree_id);
  out.set_study_id(r.study_id);
  out.set_frame(r.frame);
  out.set_tree_json(std::move(r.tree_json));
  out.set_branches(r.branches);
  out.set_region_voxels(r.region_voxels);
  out.set_skeleton_voxels(r.skeleton_voxels);
  out.set_model_ms(r.model_ms);
  out.set_volume_ml(r.volume_ml);
  out.set_segments(r.segments);
}

v1::Codec ToProtoCodec(StoredCodec c) {
  switch (c) {
    case StoredCodec::kOriginal: return v1::CODEC_ORIGINAL;
    case StoredCodec::kEsw: return v1::CODEC_ESW;
    case StoredCodec::kKeyBlock: return v1::CODEC_KEYBLOCK;
  }
  return v1::CODEC_UNSPECIFIED;
}

const char* ProtoDtype(VoxelType t) {
  switch (t) {
    case VoxelType::kU8: return "uint8";
    case VoxelType::kI16: return "int16";
    case VoxelType::kU16: return "uint16";
    case VoxelType::kF32: return "float32";
  }
  return "";
}

void ToProto(const StoredEncoding& e, v1::Encoding* out) {
  out->set_codec(ToProtoCodec(e.codec));
  for (const auto& [k, v] : e.params) (*out->mutable_params())[k] = v;
  out->set_bytes(e.bytes);
  out->set_compression_ratio(e.compression_ratio);
  out->set_psnr_range_db(e.psnr_range_db);
  out->set_max_abs_err(e.max_abs_err);
  out->set_created_unix_ms(e.created_unix_ms);
  out->set_unavailable(e.unavailable);
}

void ToProto(const StoredStudy& s, v1::StudyInfo* out) {
  out->set_study_id(s.id);
  out->set_name(s.name);
  for (int64_t d : {s.dims.x, s.dims.y, s.dims.z, s.dims.t}) out->add_dims(d);
  for (double v : s.spacing) out->add_spacing(v);
  out->set_dtype(ProtoDtype(s.type));
  out->set_bits_stored(s.bits_stored);
  out->set_modality(s.modality);
  out->set_min(s.min);
  out->set_max(s.max);
  out->set_original_bytes(s.original_bytes);
  out->set_created_unix_ms(s.created_unix_ms);
  for (const StoredEncoding& e : s.encodings) ToProto(e, out->add_encodings());
  out->set_patient_id(s.patient_id);
  out->set_patient_name(s.patient_name);
  out->set_study_uid(s.study_uid);
  out->set_series_uid(s.series_uid);
  out->set_study_date(s.study_date);
  out->set_study_time(s.study_time);
  out->set_study_description(s.study_description);
  out->set_series_description(s.series_description);
  out->set_body_part_examined(s.body_part_examined);
  out->set_accession_number(s.accession_number);
  out->set_existing(s.existing);
}

}  // namespace voxcast
