// Typed answers of the engine (server/engine/), converted to their protos here and nowhere
// else; see requests.h for the requests.
#ifndef VOXCAST_SERVER_API_RESULTS_H_
#define VOXCAST_SERVER_API_RESULTS_H_

#include <cstdint>
#include <string>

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
};
// Fills the frame's fields of `out` (the session's ids, queue time and drop count are the
// session's to set).
void ToProto(FrameResult result, v1::RenderedFrame& out);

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
