// Vessels and contrast flow from the command line and for the service (thesis ch. 5):
// `voxcast-server vessels` models a vessel tree from a study (common/vessel/model.h) and
// writes tree.json (and an OBJ mesh); `voxcast-server flow` fills a tree.json with contrast
// (common/flow/network.h) and renders each time step as particle trails, over a MIP of a
// study when one is given (server/render/trails.h).
//
// tree.json: {"kind": "voxcast-vessel-tree", "dims": [x, y, z], "spacing": [mm x3],
//   "direction": [9], "origin": [3], "branches": [{"id", "parent" (-1: root), "points":
//   [[x, y, z] voxel coordinates...], "radii": [voxels...]}...]}
#ifndef VOXCAST_SERVER_VESSEL_VESSEL_CLI_H_
#define VOXCAST_SERVER_VESSEL_VESSEL_CLI_H_

#include <array>
#include <set>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "common/base/cli_args.h"
#include "common/flow/network.h"
#include "common/vessel/model.h"
#include "common/volume/study.h"
#include "server/render/render_backend.h"
#include "server/render/trails.h"
#include "server/render/view.h"

namespace voxcast {

const std::set<std::string>& VesselValuedOptions();  // --seed-range --allowed --max-diff ...

struct VesselTreeFile {
  VolumeGeometry geometry;  // of the study the tree came from
  std::vector<vessel::TreeBranch> branches;  // id = index; points in voxels, radii in voxels
};

std::string TreeJson(const VesselTreeFile& tree);
// InvalidArgument naming `name` and the branch for anything malformed: ids not 0..n-1 in
// order, a parent that is not an earlier branch, points and radii that differ in count or
// are not finite, radii that are not positive, geometry that is degenerate. (The fuzzed
// parser: tests/fuzz/tree_json_fuzzer.cc.)
absl::StatusOr<VesselTreeFile> ParseTreeJson(const std::string& text, const std::string& name);

// Modelling options from --seed-range LO,HI --allowed LO,HI [--max-diff D] [--min-voxels N]
// [--connectivity 6|18|26] [--root X,Y,Z] [--control-spacing K] [--density S]. Ranges are
// in the study's real values (HU for CT); --max-diff defaults to the allowed range's width.
absl::StatusOr<vessel::VesselModelOptions> VesselOptionsFromArgs(const CliArgs& args);

// A tree from a model (its geometry and branches).
VesselTreeFile TreeFileOf(const vessel::VesselModel& model);

// `vessels INPUT ... --out tree.json [--mesh vessels.obj]`: models frame --frame of `study`,
// writes the files, returns the one-line JSON summary (branches, voxels, timings).
absl::StatusOr<std::string> RunVessels(const Study& study, const CliArgs& args);

// The tree as a flow network in millimetres: centreline samples scaled by the spacing,
// radii converted with the root mean square spacing across each sample's tangent, a zero
// radius (a sample outside the region) replaced by its branch's smallest positive one.
absl::StatusOr<flow::FlowNetwork> FlowNetworkOf(const VesselTreeFile& tree);

// A vessel tree filled with contrast: the tree in millimetres (radii converted with the
// spacing across each sample's tangent), simulated for V0 (mL) at Q0 (mL/s) over `steps`
// time steps, with the step each segment first received fluid. InvalidArgument for a bad
// tree, Q0 or V0, or more steps x segments than 5e7.
class FlowScene {
 public:
  static absl::StatusOr<FlowScene> Create(const VesselTreeFile& tree, double q0_ml_per_s, double v0_ml, int steps);

  int steps() const { return static_cast<int>(frames_.size()); }
  const flow::FlowNetwork& network() const { return network_; }
  const flow::FlowFrame& frame(int step) const { return frames_[step]; }
  const VolumeGeometry& geometry() const { return geometry_; }
  // The filled stretch of every segment with fluid at `step` (0..steps-1), in voxel
  // coordinates, aged in steps since the fluid reached the segment.
  std::vector<TrailSegment> Trails(int step) const;

 private:
  VolumeGeometry geometry_;
  flow::FlowNetwork network_;
  std::vector<flow::FlowFrame> frames_;
  std::vector<int> arrival_;  // per segment: the first step with fluid in it; steps() if none
};

// Draws step `step` of `scene` over `image` (a MIP of the same view, or a cleared image of
// the view's size) with `backend`. `view` must be the view of the image.
absl::Status DrawFlowStep(RenderBackend& backend, const FlowScene& scene, int step, const ViewSetup& view,
                          const TrailStyle& style, RenderImage& image);

const std::set<std::string>& FlowValuedOptions();  // --q0 --v0 --frames --background ...

// `flow tree.json --q0 Q --v0 V --frames N --out DIR [--background INPUT]` with the study
// already loaded when --background was given (null otherwise): writes DIR/frame_NNNN.png
// and DIR/flow.json (per frame: time, injected, outflow, filled segments, milliseconds).
// Returns the one-line JSON summary.
absl::StatusOr<std::string> RunFlow(const CliArgs& args, const Study* background);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_VESSEL_VESSEL_CLI_H_
