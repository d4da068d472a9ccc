// Typed answers of the engine (server/engine/), converted to their protos here and nowhere
// else; see requests.h for the requests.
#ifndef VOXCAST_SERVER_API_RESULTS_H_
#define VOXCAST_SERVER_API_RESULTS_H_

#include <array>
#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "common/mpr/orientation.h"

#include "server/api/requests.h"
#include "server/store/study_store.h"
#include "voxcast/v1/study.pb.h"
#include "voxcast/v1/render.pb.h"

namespace voxcast {

// One rendered frame, encoded as an image file.
// Where a frame's time went (RenderedFrame.timings), milliseconds of wall time.
struct FrameTimings {
  double open_ms = 0, wait_ms = 0, plan_ms = 0, bricks_ms = 0, cast_ms = 0, encode_ms = 0, total_ms = 0;
  double previous_send_ms = 0;
};

// Where a frame's (or a fetched unit stream's) voxels came from, and how far they may be
// from the original: the encoding's own measurements from the catalog.
struct SourceFacts {
  StoredCodec codec = StoredCodec::kOriginal;
  std::map<std::string, std::string> params;
  bool lossy = false;
  double max_abs_err = 0;  // stored units
  double psnr_range_db = 0;
  std::string label;  // what a burned-in label says
};

// A slice frame's plane: pixel (i, j)'s centre is centre + (i - (w-1)/2) * column_mm * right
// + (j - (h-1)/2) * row_mm * down (patient mm, LPS).
struct SliceFrameGeometry {
  std::array<double, 3> centre = {0, 0, 0}, right = {1, 0, 0}, down = {0, 1, 0}, normal = {0, 0, 1};
  double column_mm = 1, row_mm = 1, slab_mm = 0;
};

struct FrameResult {
  int64_t frame = 0;  // time step
  int width = 0, height = 0;
  FrameFormat format = FrameFormat::kPng;  // never kAuto
  std::string image;                       // the file's bytes
  bool coarse = false;                     // a quick half-size frame; the full one follows
  double render_ms = 0, encode_ms = 0;
  std::string backend, renderer, method, note, server;  // renderer: GL_RENDERER or the CPU ray caster
  int64_t bricks_total = 0, bricks_skipped = 0;
  uint64_t cache_hits = 0, cache_misses = 0;
  FrameTimings timings;
  bool more_follows = false;  // a preview: another frame for the same control follows
  SourceFacts source;
  mpr::EdgeLabels edges;       // patient directions of the image's edges
  double mm_per_pixel = 0;     // at the focal plane (slices: along a row)
  std::optional<SliceFrameGeometry> slice;
  std::string view_id;         // sessions with several views
  std::optional<std::array<double, 2>> crosshair_px;
  std::optional<std::array<double, 2>> window;  // width, centre applied (slices, projections)
};
// Fills the frame's fields of `out` (the session's ids, queue time and drop count are the
// session's to set).
void ToProto(FrameResult result, v1::RenderedFrame& out);
void ToProto(const SourceFacts& s, v1::SourceInfo& out);

// Values at points on a slice and lengths between them.
struct MeasureResult {
  std::vector<std::array<double, 3>> patient_points;  // mm, LPS
  std::vector<double> stored_values, values;          // trilinear; real = stored * slope + intercept
  std::string unit;                                   // "HU" for CT
  double distance_mm = 0;                             // along the points
  std::optional<double> area_mm2;                     // polygons
  SourceFacts source;
};
void ToProto(const MeasureResult& r, v1::MeasureResult& out);

// A transfer function designed for one frame (thesis ch. 4).
struct DesignedTfResult {
  std::string tf_id, study_id;
  int64_t frame = 0;
  std::string tf_json;
  int clusters = 0, initial_clusters = 0;
  int64_t boundary_voxels = 0;
  double design_ms = 0;
  std::string histogram_png;  // when asked for
};
void ToProto(DesignedTfResult result, v1::DesignedTf& out);

// A modelled vessel tree (thesis §5.1).
struct VesselTreeResult {
  std::string tree_id, study_id;
  int64_t frame = 0;
  std::string tree_json;
  int branches = 0, segments = 0;
  int64_t region_voxels = 0, skeleton_voxels = 0;
  double model_ms = 0, volume_ml = 0;
};
void ToProto(VesselTreeResult result, v1::VesselTree& out);

// The catalog's records of a study and its encodings.
v1::Codec ToProtoCodec(StoredCodec c);
// "uint8", "int16", "uint16", "float32" (StudyInfo.dtype).
const char* ProtoDtype(VoxelType t);
void ToProto(const StoredEncoding& e, v1::Encoding* out);
void ToProto(const StoredStudy& s, v1::StudyInfo* out);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_API_RESULTS_H_
