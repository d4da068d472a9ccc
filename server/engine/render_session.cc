#include "server/engine/render_session.h"

#include <utility>

namespace voxcast {

void RenderSession::Offer(Control control) {
  std::lock_guard<std::mutex> lock(mu_);
  if (have_) ++dropped_;
  control_ = std::move(control);
  have_ = true;
  arrived_ = Clock::now();
  cv_.notify_all();
}

void RenderSession::Close() {
  std::lock_guard<std::mutex> lock(mu_);
  closed_ = true;
  cv_.notify_all();
}

bool RenderSession::closed() {
  std::lock_guard<std::mutex> lock(mu_);
  return closed_;
}

bool RenderSession::Run(const std::function<absl::Status(const std::string&)>& authorize,
                        const std::function<bool(Answer&)>& send, const std::function<bool()>& cancelled) {
  uint64_t frame_id = 0;
  double previous_send_ms = 0;
  // Sends `a`, saying how long the frame before it took to write.
  auto send_timed = [&](Answer& a) {
    if (a.result.ok()) a.result->timings.previous_send_ms = previous_send_ms;
    const auto t_send = Clock::now();
    if (!send(a)) return false;
    previous_send_ms = std::chrono::duration<double, std::milli>(Clock::now() - t_send).count();
    return true;
  };
  for (;;) {
    Control control;
    Clock::time_point arrived;
    uint64_t dropped;
    {
      std::unique_lock<std::mutex> lock(mu_);
      // Wake up now and then to notice a cancelled call.
      while (!have_ && !closed_) {
        cv_.wait_for(lock, std::chrono::milliseconds(100));
        if (cancelled()) break;
      }
      if (cancelled()) return true;
      if (!have_) return false;  // the viewer closed its side and everything is answered
      control = std::move(*control_);
      control_.reset();
      arrived = arrived_;
      dropped = dropped_;
      have_ = false;
    }
    Answer answer;
    answer.queue_ms = std::chrono::duration<double, std::milli>(Clock::now() - arrived).count();
    answer.control_id = control.id;
    answer.frame = control.frame;
    answer.dropped = dropped;
    answer.frame_id = ++frame_id;
    if (!control.call.ok()) {
      answer.result = control.call.status();
    } else if (absl::Status s = authorize(control.call->study_id); !s.ok()) {
      answer.result = s;
    } else {
      // A cold frame at rest first gets a preview from the codec's coarse level, sent
      // before the fine bricks decode (more_follows).
      if (!control.moving && control.accept_preview) {
        absl::StatusOr<std::optional<FrameResult>> preview = engine_.Preview(*control.call);
        if (preview.ok() && preview->has_value()) {
          Answer first = answer;
          first.result = std::move(**preview);
          if (!send_timed(first)) return false;
          answer.frame_id = ++frame_id;
        }
      }
      // Sessions prefetch the next frame's bricks (4-D playback); a view that stays on one
      // frame pays for that once, as the prefetch skips bricks already cached.
      answer.result = engine_.Render(*std::move(control.call), control.moving, /*prefetch_next=*/true);
      if (answer.result.ok()) ++rendered_;
    }
    if (!send_timed(answer)) return false;
  }
}

}  // namespace voxcast
