#include "server/engine/render_scheduler.h"

#include <sched.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <fstream>
#include <future>
#include <string>

#include "absl/strings/str_cat.h"

namespace voxcast {

using Clock = std::chrono::steady_clock;

struct RenderScheduler::Entry {
  Task task;
  Clock::time_point queued;
  std::promise<absl::Status> done;
};

RenderScheduler::RenderScheduler(int workers, std::function<void(int)> on_exit, std::chrono::milliseconds age_step)
    : on_exit_(std::move(on_exit)), age_step_(std::max(std::chrono::milliseconds(1), age_step)) {
  const int n = std::max(1, workers);
  last_affinity_.assign(n, "");
  for (int w = 0; w < n; ++w) threads_.emplace_back([this, w] { Loop(w); });
}

RenderScheduler::~RenderScheduler() {
  std::deque<std::shared_ptr<Entry>> left;
  {
    std::lock_guard<std::mutex> lock(mu_);
    stop_ = true;
    left.swap(queue_);
  }
  cv_.notify_all();
  for (const auto& e : left) e->done.set_value(absl::UnavailableError("render service is shutting down"));
  for (std::thread& t : threads_) t.join();
}

size_t RenderScheduler::queued() const {
  std::lock_guard<std::mutex> lock(mu_);
  return queue_.size();
}

absl::Status RenderScheduler::Run(Task task) {
  auto e = std::make_shared<Entry>();
  e->task = std::move(task);
  if (e->task.pinned_worker >= workers()) e->task.pinned_worker = e->task.pinned_worker % workers();
  e->queued = Clock::now();
  std::future<absl::Status> result = e->done.get_future();
  {
    std::lock_guard<std::mutex> lock(mu_);
    if (stop_) return absl::UnavailableError("render service is shutting down");
    queue_.push_back(e);
  }
  cv_.notify_all();
  return result.get();
}

int RenderScheduler::PickLocked(int worker, Clock::time_point now) const {
  const int n = workers();
  const int max_large = std::max(1, n - 1);
  // The effective priority: lower is sooner; waiting promotes.
  auto effective = [&](const Entry& e) {
    const int promoted = static_cast<int>((now - e.queued) / age_step_);
    return std::max(0, static_cast<int>(e.task.priority) - promoted);
  };
  auto eligible = [&](const Entry& e) {
    if (e.task.pinned_worker >= 0 && e.task.pinned_worker != worker) return false;
    if (e.task.priority == kLarge && large_running_ >= max_large) return false;
    return true;
  };
  int best = -1, best_priority = 1 << 30;
  for (size_t i = 0; i < queue_.size(); ++i) {
    const Entry& e = *queue_[i];
    if (!eligible(e)) continue;
    const int p = effective(e);
    if (p < best_priority) {
      best_priority = p;
      best = static_cast<int>(i);
    }
  }
  if (best < 0 || last_affinity_[worker].empty()) return best;
  // Among the first n of that priority: one this worker rendered last, if any.
  int seen = 0;
  for (size_t i = static_cast<size_t>(best); i < queue_.size() && seen < n; ++i) {
    const Entry& e = *queue_[i];
    if (!eligible(e) || effective(e) != best_priority) continue;
    ++seen;
    if (e.task.affinity == last_affinity_[worker]) return static_cast<int>(i);
  }
  return best;
}

void RenderScheduler::Loop(int worker) {
  for (;;) {
    std::shared_ptr<Entry> e;
    {
      std::unique_lock<std::mutex> lock(mu_);
      for (;;) {
        if (stop_) break;
        const int i = PickLocked(worker, Clock::now());
        if (i >= 0) {
          e = queue_[i];
          queue_.erase(queue_.begin() + i);
          if (e->task.priority == kLarge) ++large_running_;
          if (!e->task.affinity.empty()) last_affinity_[worker] = e->task.affinity;
          break;
        }
        // Nothing runnable here: wait for new work, or for waiting work to age into it.
        cv_.wait_for(lock, queue_.empty() ? std::chrono::milliseconds(500) : std::chrono::milliseconds(50));
      }
    }
    if (!e) break;
    absl::Status s = e->task.run ? e->task.run(worker) : absl::OkStatus();
    {
      std::lock_guard<std::mutex> lock(mu_);
      if (e->task.priority == kLarge) --large_running_;
    }
    cv_.notify_all();  // a large-frame slot may have opened
    e->done.set_value(std::move(s));
  }
  if (on_exit_) on_exit_(worker);
}

int AvailableCores() {
  int cores = static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  cpu_set_t set;
  CPU_ZERO(&set);
  if (sched_getaffinity(0, sizeof(set), &set) == 0) cores = std::max(1, CPU_COUNT(&set));
  // A container's CPU quota (cgroup v2 cpu.max: "QUOTA PERIOD", or "max PERIOD").
  std::ifstream f("/sys/fs/cgroup/cpu.max");
  std::string quota;
  double period = 0;
  if (f >> quota >> period && quota != "max" && period > 0) {
    const double q = std::atof(quota.c_str());
    if (q > 0) cores = std::max(1, std::min(cores, static_cast<int>(std::ceil(q / period))));
  }
  return cores;
}

}  // namespace voxcast
