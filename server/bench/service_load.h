// Render sessions as clients drive them, for the service benchmark and the load test: N
// sessions at once, each on its own channel, each turning the view a few degrees per control
// and sending the next control as soon as a frame comes back, for a fixed time. It counts
// frames and errors per session and the latency of each frame (control sent to frame read).
#ifndef VOXCAST_SERVER_BENCH_SERVICE_LOAD_H_
#define VOXCAST_SERVER_BENCH_SERVICE_LOAD_H_

#include <chrono>
#include <cstdint>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "voxcast/v1/render.pb.h"

namespace voxcast {

struct SessionLoadOptions {
  std::string address;  // 127.0.0.1:PORT
  std::string token;    // "" without access control
  int sessions = 1;
  double seconds = 10;
  // The view every control asks for; each session starts at its own azimuth and turns by
  // `degrees_per_control`. `moving`: the controls say the view is moving (coarse JPEG frames).
  v1::RenderParams params;
  double degrees_per_control = 3;
  bool moving = true;
};

struct SessionLoadResult {
  int sessions = 0;
  double seconds = 0;              // wall time the sessions ran
  int64_t frames = 0;              // frames without an error, all sessions
  int64_t errors = 0;              // frames with an error, and sessions that broke
  std::vector<int64_t> session_frames;
  std::vector<double> latency_ms;  // every good frame's, in arrival order per session
  uint64_t image_bytes = 0;
  double first_frame_ms = -1;      // session 0's first frame (of any quality) after its stream opened
  double first_full_frame_ms = -1; // session 0's first frame that is not a preview or coarse
  // Means over every good frame of the server's stage timings (RenderedFrame.timings) and
  // of render_ms; previews (more_follows) count apart.
  v1::FrameTimings mean_timings;
  double mean_render_ms = 0;
  int64_t previews = 0;
  std::vector<std::string> first_errors;  // a few, for messages

  double fps() const { return seconds > 0 ? static_cast<double>(frames) / seconds : 0; }
  double session_fps(size_t i) const { return seconds > 0 ? static_cast<double>(session_frames[i]) / seconds : 0; }
  // Percentile `q` (0..1) of latency_ms; 0 without frames.
  double latency_percentile(double q) const;
  double slowest_over_fastest() const;  // the slowest session's frames over the fastest's
};

// Runs the sessions. An error of setup (no such server) is the status; errors of frames are
// counted in the result.
absl::StatusOr<SessionLoadResult> RunSessionLoad(const SessionLoadOptions& options);

}  // namespace voxcast

#endif  // VOXCAST_SERVER_BENCH_SERVICE_LOAD_H_
