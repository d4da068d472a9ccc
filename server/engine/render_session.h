// One viewer's render session, independent of the transport (a gRPC stream, a WebSocket):
// controls come from a reader thread, frames go back through a callback.
//
// The latest control wins: a control not yet rendered when a newer one arrives is dropped
// (and counted). While a control says the view is moving, frames come at half width and
// height as JPEG (a quarter of the pixels); the control that ends the motion gets the full
// frame in the requested format. In 4-D playback the next frame's bricks are decoded ahead
// while the current frame is sent.
//
// A control may carry several views (a reading layout: three slice planes and a 3-D view
// linked by one crosshair). Each is answered by its own frame, in order; a view whose params,
// motion and crosshair are what its last frame answered is not drawn again; and when a newer
// control arrives between two views, the rest of the older control is given up for it.
#ifndef VOXCAST_SERVER_ENGINE_RENDER_SESSION_H_
#define VOXCAST_SERVER_ENGINE_RENDER_SESSION_H_

#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <mutex>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include "absl/status/statusor.h"
#include "server/api/requests.h"
#include "server/api/results.h"
#include "server/engine/render_engine.h"

namespace voxcast {

class RenderSession {
 public:
  // One view of a reading layout (a slice plane, the 3-D view).
  struct View {
    std::string id;                   // "" for a control's main params
    int64_t frame = 0;                // what an error frame names
    absl::StatusOr<RenderCall> call;  // a view that did not convert is answered with its error
    std::string key;                  // the view's params as sent: unchanged ones are not drawn again
    bool follow_crosshair = false;    // slices of a named plane cut through the crosshair
  };
  struct Control {
    uint64_t id = 0;
    bool moving = false;
    bool accept_preview = false;      // a cold study may get a preview first (RenderEngine::Preview)
    int64_t frame = 0;                // what an error frame names (the main view's)
    absl::StatusOr<RenderCall> call;  // the main view; ignored when `views` is not empty
    // Several views answered in order, each frame carrying its id; empty: `call` alone.
    std::vector<View> views;
    std::optional<std::array<double, 3>> crosshair;  // patient mm
  };
  struct Answer {
    uint64_t control_id = 0;
    uint64_t frame_id = 0;  // the session's sequence number
    int64_t frame = 0;
    double queue_ms = 0;    // from the control's arrival to the start of rendering
    uint64_t dropped = 0;   // controls superseded before they were rendered, so far
    std::string view_id;    // which view of the control
    absl::StatusOr<FrameResult> result;
  };

  explicit RenderSession(RenderEngine& engine) : engine_(engine) {}

  // From the reader: the newest control (an unrendered older one is dropped).
  void Offer(Control control);
  // From the reader: no more controls will come.
  void Close();
  bool closed();

  // Renders controls as they come until the reader closed and every control is answered,
  // `cancelled()` turns true (checked at least every 100 ms while idle), or `send` returns
  // false (the viewer went away). `authorize` checks each control's study first; a refused
  // or bad control is answered with its error and the session goes on. Returns whether it
  // ended by cancellation.
  bool Run(const std::function<absl::Status(const std::string& study_id)>& authorize,
           const std::function<bool(Answer&)>& send, const std::function<bool()>& cancelled);

  int64_t frames_rendered() const { return rendered_; }

 private:
  using Clock = std::chrono::steady_clock;
  RenderEngine& engine_;
  std::mutex mu_;
  std::condition_variable cv_;
  bool have_ = false, closed_ = false;
  std::optional<Control> control_;
  Clock::time_point arrived_;
  // Per view id, what its last frame answered (View::key, the motion, the crosshair).
  std::map<std::string, std::string> drawn_;
  uint64_t dropped_ = 0;
  int64_t rendered_ = 0;
};

}  // namespace voxcast

#endif  // VOXCAST_SERVER_ENGINE_RENDER_SESSION_H_
