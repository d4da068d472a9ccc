#include "server/engine/render_session.h"

#include <utility>

#include "absl/strings/str_cat.h"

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
    const double queue_ms = std::chrono::duration<double, std::milli>(Clock::now() - arrived).count();
    std::vector<View> views = std::move(control.views);
    if (views.empty()) views.push_back(View{"", control.frame, std::move(control.call), "", false});
    const bool several = views.size() > 1 || !views.front().id.empty();
    for (size_t v = 0; v < views.size(); ++v) {
      View& view = views[v];
      if (v > 0) {
        std::lock_guard<std::mutex> lock(mu_);
        if (have_) break;  // a newer control supersedes the rest of this one
      }
      if (view.call.ok() && control.crosshair) {
        view.call->crosshair = control.crosshair;
        if (view.follow_crosshair && view.call->slice && view.call->slice->named) view.call->slice->centre = control.crosshair;
      }
      // What this frame would answer: unchanged since the view's last frame, it is not drawn.
      if (several) {
        std::string key = absl::StrCat(view.key, "|", control.moving);
        if (view.call.ok() && view.call->slice && control.crosshair) {
          absl::StrAppend(&key, "|", (*control.crosshair)[0], ",", (*control.crosshair)[1], ",", (*control.crosshair)[2]);
        }
        auto it = drawn_.find(view.id);
        if (it != drawn_.end() && it->second == key) continue;
        drawn_[view.id] = key;
      }
      Answer answer;
      answer.queue_ms = queue_ms;
      answer.control_id = control.id;
      answer.frame = view.frame;
      answer.dropped = dropped;
      answer.view_id = view.id;
      answer.frame_id = ++frame_id;
      if (!view.call.ok()) {
        answer.result = view.call.status();
      } else if (absl::Status s = authorize(view.call->study_id); !s.ok()) {
        answer.result = s;
      } else {
        // A cold frame at rest first gets a preview from the codec's coarse level, sent
        // before the fine bricks decode (more_follows).
        if (!control.moving && control.accept_preview) {
          absl::StatusOr<std::optional<FrameResult>> preview = engine_.Preview(*view.call);
          if (preview.ok() && preview->has_value()) {
            Answer first = answer;
            first.result = std::move(**preview);
            first.result->view_id = view.id;
            if (!send_timed(first)) return false;
            answer.frame_id = ++frame_id;
          }
        }
        // Sessions prefetch the next frame's bricks (4-D playback); a view that stays on one
        // frame pays for that once, as the prefetch skips bricks already cached.
        answer.result = engine_.Render(*std::move(view.call), control.moving, /*prefetch_next=*/true);
        if (answer.result.ok()) {
          answer.result->view_id = view.id;
          ++rendered_;
        }
      }
      if (!send_timed(answer)) return false;
    }
  }
}

}  // namespace voxcast
