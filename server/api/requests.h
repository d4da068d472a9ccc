// Typed requests: one struct per request kind, the only form a request takes between the
// front end that parsed it (a gRPC service, the command line, later the web gateway) and the
// engine (server/engine/). Each converts from and to its proto here and nowhere else, with
// every double kept at full precision, and is checked by one Validate function that every
// front end calls.
//
// Proto convention: a zero field means "the default" (width 0: 512, zoom 0: 1, ...). The
// conversion from a proto resolves those zeros; the conversion to a proto writes the
// resolved value, so proto -> struct -> proto keeps every field that was set.
#ifndef VOXCAST_SERVER_API_REQUESTS_H_
#define VOXCAST_SERVER_API_REQUESTS_H_

#include <array>
#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/codec/esw/encoder.h"
#include "common/codec/keyblock/encoder.h"
#include "common/mpr/slice.h"
#include "common/tf/auto_tf.h"
#include "common/vessel/model.h"
#include "server/render/image_io.h"
#include "server/render/overlay.h"
#include "server/render/render_types.h"
#include "server/store/study_store.h"
#include "voxcast/v1/block.pb.h"
#include "voxcast/v1/job.pb.h"
#include "voxcast/v1/render.pb.h"
#include "voxcast/v1/study.pb.h"

namespace voxcast {

// Which stored encoding of a study a request reads.
enum class EncodingChoice { kNewest, kOriginal, kEsw, kKeyBlock };
absl::StatusOr<EncodingChoice> EncodingChoiceFromProto(int codec);
v1::Codec ToProto(EncodingChoice c);
const char* EncodingChoiceName(EncodingChoice c);  // "newest", "original", "esw", "keyblock"

// The image file a frame travels as. kAuto: JPEG while the view moves, PNG when it rests;
// kWebp: lossy WebP while it moves.
enum class FrameFormat { kAuto, kJpeg, kPng, kWebp, kExr };
// "jpeg", "png", "webp", "exr" (the --format flag's values); InvalidArgument naming `format`
// for anything else.
absl::StatusOr<FrameFormat> ParseFrameFormat(absl::string_view name);

// ---- Render -------------------------------------------------------------------------------

// An edit of one cluster of a designed transfer function (thesis §4.3.5).
struct ClusterEditSpec {
  int id = 0;  // 1..N_C of the cut in use
  std::optional<float> opacity;
  std::optional<std::array<float, 3>> colour;
  bool operator==(const ClusterEditSpec&) const = default;
};

// DVR by the cluster classification of a designed transfer function (ch. 4).
struct ClusterTfSpec {
  std::string tf_id;
  int clusters = 0;                 // N_C: a re-cut of the hierarchy; 0: as designed
  std::vector<ClusterEditSpec> edits;
  double bandwidth_lh_percent = 0;  // 0: as designed
  bool three_step = false;          // with bandwidth_xyz_mm; both unset: as designed
  double bandwidth_xyz_mm = 0;
  bool operator==(const ClusterTfSpec&) const = default;
};

// Contrast-filling trails of a modelled vessel tree over a MIP (thesis §5.2-5.3).
struct FlowSpec {
  std::string tree_id;
  double q0_ml_per_s = 0;  // injection rate, > 0
  double v0_ml = 0;        // injected volume, > 0
  int steps = 32;          // time steps spanning the injection
  int step = 0;            // 0 .. steps - 1
  double wash_steps = 8;   // steps over which the trails' grey falls
  float opacity = 0.85f;
  bool operator==(const FlowSpec&) const = default;
};

struct RenderCall {
  std::string study_id;
  EncodingChoice codec = EncodingChoice::kNewest;
  // Mode, size, camera, frame, crop, window/level, step, shading. `view.tf` is set by
  // ValidateRenderCall from `tf`.
  RenderRequest view;
  // "": the modality's default preset; a preset name; a transfer function as JSON text; on
  // the command line only (TfSources::kPresetJsonOrFile), a file.
  std::string tf;
  FrameFormat format = FrameFormat::kAuto;
  int jpeg_quality = 85;  // JPEG and lossy WebP, 1..100
  bool lossless = false;  // kWebp only: lossless WebP
  // What JPEG, PNG and WebP frames are composited over; one for every format of a session.
  FrameBackground background;
  BurnIn burn_in;  // burned into the image (server/render/overlay.h): the LOSSY label by default
  bool keyimages = true;  // KeyBlock studies: render by KeyImages (§2.2.2)
  std::string backend;    // "cpu", "egl", "osmesa"; "": the default
  std::optional<ClusterTfSpec> cluster_tf;
  std::optional<FlowSpec> flow;
  // A multiplanar slice instead of a volume rendering; `view.mode` says how a slab's
  // samples combine (kAverage, kMip, kMinIp), `view.frame` which time step, `view.window`
  // and `view.level` (or `window_preset`) the grey.
  std::optional<mpr::PlaneSpec> slice;
  // A named grey window (common/mpr/window.h) for slices and projections; "" none.
  std::string window_preset;
  // Sessions: the crosshair (patient mm); frames say where it falls.
  std::optional<std::array<double, 3>> crosshair;
};

absl::StatusOr<RenderCall> RenderCallFromProto(const v1::RenderParams& p);
v1::RenderParams ToProto(const RenderCall& c);

// What validating a request needs to know of its study.
struct StudyFacts {
  int64_t frames = 1;
  std::string modality;
};

// Where a render's `tf` may come from: a service never reads a server path.
enum class TfSources { kPresetOrJson, kPresetJsonOrFile };

// The one check of a render request (the CLI, the gRPC service and any later front end):
// bounds of the size, camera, step, crop, window, quality (and lossless only with WebP) and
// frame; the flow and cluster
// transfer-function parameters; and `tf` resolved into `view.tf`. InvalidArgument (or
// OutOfRange for a frame) naming the field.
absl::Status ValidateRenderCall(RenderCall& call, const StudyFacts& study, TfSources sources);
// The checks that need no study (all but the frame's upper bound and `tf`): what a client
// can refuse before it sends anything.
absl::Status ValidateRenderView(const RenderCall& call);

// ---- Measurement on a slice -----------------------------------------------------------------

// Values at points and lengths between them: points in the pixels of the slice `on` asks
// for (`on` a slice call), or in patient mm.
struct MeasureCall {
  std::string study_id;
  EncodingChoice codec = EncodingChoice::kNewest;
  int64_t frame = 0;
  std::optional<RenderCall> on;                 // with `slice` set, when `pixels` are given
  std::vector<std::array<double, 2>> pixels;    // x, y in the slice's pixels
  std::vector<std::array<double, 3>> patient_points;
  bool polygon = false;                         // the points close a polygon: its area
};
// At most this many points a measurement.
inline constexpr int kMaxMeasurePoints = 4096;
absl::StatusOr<MeasureCall> MeasureCallFromProto(const v1::MeasureRequest& r);
// Either pixels on a slice or patient points (finite, at most kMaxMeasurePoints), at least
// one; a polygon at least three. InvalidArgument naming the field.
absl::Status ValidateMeasureCall(const MeasureCall& c);

// ---- Transfer-function design (ch. 4) and vessel modelling (ch. 5) -------------------------

struct DesignTfCall {
  std::string study_id;
  EncodingChoice codec = EncodingChoice::kNewest;
  int64_t frame = 0;
  int clusters = 8;                 // N_C (§4.3.4)
  double bandwidth_lh_percent = 8;  // B_LH in % of max_LH (§4.3.2)
  bool three_step = false;          // spatial mean shift per LH cluster (§4.3.3)
  double bandwidth_xyz_mm = 20;     // B_XYZ
  bool want_histogram = false;

  AutoTfOptions Options() const;  // the design's options (B_LH as a fraction)
};
// The bounds of a design's options, for every front end (`tf auto`'s flags, the service's
// DesignTfCall): N_C 1..65535, B_LH in (0, 1], B_XYZ a positive length, 8..4096 bins, a
// gradient fraction in [0, 1). InvalidArgument naming the field (clusters, bandwidth_lh,
// bandwidth_xyz, bins, gradient_fraction).
absl::Status ValidateAutoTfOptions(const AutoTfOptions& o);

absl::StatusOr<DesignTfCall> DesignTfCallFromProto(const v1::DesignTfRequest& r);
v1::DesignTfRequest ToProto(const DesignTfCall& c);
absl::Status ValidateDesignTfCall(const DesignTfCall& c, const StudyFacts& study);

struct ModelVesselsCall {
  std::string study_id;
  EncodingChoice codec = EncodingChoice::kNewest;
  int64_t frame = 0;
  vessel::VesselModelOptions options;
};
// The bounds of a vessel model's options, for every front end (`vessels`' flags, the
// service's ModelVesselsCall): finite ranges, min_voxels >= 1, connectivity 6, 18 or 26,
// closing 0..8 voxels, control spacing 1..1000, density in (0, 100]. InvalidArgument naming
// the field (min_voxels, connectivity, closing, control_spacing, density, ...).
absl::Status ValidateVesselModelOptions(const vessel::VesselModelOptions& o);

absl::StatusOr<ModelVesselsCall> ModelVesselsCallFromProto(const v1::ModelVesselsRequest& r);
v1::ModelVesselsRequest ToProto(const ModelVesselsCall& c);
absl::Status ValidateModelVesselsCall(const ModelVesselsCall& c, const StudyFacts& study);

// ---- Listing studies ------------------------------------------------------------------------

// The filters of a ListStudies request (its paging stays with the service), each checked:
// patient_id as identity text is stored (no control characters or outer spaces, at most
// kMaxIdentityBytes), study_uid as a DICOM UID (digits and dots, at most 64), modality as
// a DICOM code string (A-Z, 0-9, space, _, at most 16), the dates as DICOM DA (YYYYMMDD,
// a calendar date) with from <= to. INVALID_ARGUMENT naming the field otherwise. The
// command line calls it too, so a bad flag is refused before anything is sent.
absl::StatusOr<StudyFilter> StudyFilterFromProto(const v1::ListStudiesRequest& r);

// ---- Encode jobs (chs. 2 and 3) ------------------------------------------------------------

struct EncodeCall {
  std::string study_id;
  EncodingChoice codec = EncodingChoice::kEsw;  // kEsw or kKeyBlock
  esw::EswOptions esw;                          // codec kEsw
  keyblock::KeyBlockOptions keyblock;           // codec kKeyBlock
  // The parameters as submitted (the names and values of `voxcast-server encode`'s flags,
  // switches with ""), echoed in the job; `esw` / `keyblock` are what they parse to.
  std::map<std::string, std::string> params;
};
// Parses the params with the flags' own parsers (server/codec/*_cli.h); unknown names are
// refused, naming the known ones.
absl::StatusOr<EncodeCall> EncodeCallFromProto(const v1::SubmitEncodeRequest& r);
v1::SubmitEncodeRequest ToProto(const EncodeCall& c);

// ---- Fetching compressed units (the block service) -----------------------------------------

struct FetchCall {
  std::string study_id;
  EncodingChoice codec = EncodingChoice::kNewest;
  int64_t frame = 0;
  std::optional<std::array<int64_t, 6>> region;  // x0, y0, z0, x1, y1, z1 half-open; unset: the frame
};
absl::StatusOr<FetchCall> FetchCallFromProto(const v1::GetBricksRequest& r);
v1::GetBricksRequest ToProto(const FetchCall& c);
absl::Status ValidateFetchCall(const FetchCall& c, const Dims& dims);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_API_REQUESTS_H_
