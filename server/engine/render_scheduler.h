// Render workers and the order they take work in (RenderService).
//
// N worker threads (serve --render-workers; by default the cores this process may use) take
// tasks from one queue:
//   - by priority: coarse frames of moving sessions first (kCoarse), then interactive full
//     frames (kInteractive), then large frames (kLarge); a task that has waited kAgeStep is
//     promoted one class, so nothing waits forever behind a stream of interactive work;
//   - within a priority, in arrival order: a session has at most one task queued (the
//     latest control wins upstream), so this is round robin over sessions, and a slow or
//     huge request delays the others by at most one task on one worker;
//   - a worker prefers, among the first N tasks of the best priority, one showing the
//     volume it rendered last (its GL textures still hold that volume): affinity never lets
//     a task jump more than N places;
//   - large frames run on at most N - 1 workers at once, so one worker always takes
//     interactive work (with one worker, large frames simply wait their turn);
//   - a task may be pinned to one worker (KeyImages live on the worker that made them).
// Thread-safe.
#ifndef VOXCAST_SERVER_ENGINE_RENDER_SCHEDULER_H_
#define VOXCAST_SERVER_ENGINE_RENDER_SCHEDULER_H_

#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "absl/status/status.h"

namespace voxcast {

class RenderScheduler {
 public:
  enum Priority { kCoarse = 0, kInteractive = 1, kLarge = 2 };
  static constexpr std::chrono::milliseconds kAgeStep{1000};

  struct Task {
    Priority priority = kInteractive;
    std::string affinity;   // what it renders (a volume's key); "" for none
    int pinned_worker = -1;  // >= 0: only this worker may run it
    std::function<absl::Status(int worker)> run;
  };

  // Starts `workers` threads (at least 1). `on_exit(worker)` runs on each worker's thread as
  // it stops (GL contexts go on the thread that made them). `age_step`: kAgeStep (tests
  // shorten it).
  RenderScheduler(int workers, std::function<void(int worker)> on_exit = nullptr,
                  std::chrono::milliseconds age_step = kAgeStep);
  // Stops: the running tasks finish, queued ones get UNAVAILABLE, the threads are joined.
  ~RenderScheduler();
  RenderScheduler(const RenderScheduler&) = delete;
  RenderScheduler& operator=(const RenderScheduler&) = delete;

  int workers() const { return static_cast<int>(threads_.size()); }
  // Queues `task` and waits for its result (UNAVAILABLE once the scheduler stops).
  absl::Status Run(Task task);
  // Tasks waiting now (tests, metrics).
  size_t queued() const;

 private:
  struct Entry;
  void Loop(int worker);
  // The queue index `worker` should run next, or -1. Requires mu_.
  int PickLocked(int worker, std::chrono::steady_clock::time_point now) const;

  mutable std::mutex mu_;
  std::condition_variable cv_;
  bool stop_ = false;
  std::deque<std::shared_ptr<Entry>> queue_;
  std::vector<std::string> last_affinity_;  // per worker
  int large_running_ = 0;
  std::function<void(int)> on_exit_;
  std::chrono::milliseconds age_step_;
  std::vector<std::thread> threads_;
};

// Cores this process may run on (its CPU affinity set, and a container's cgroup CPU quota),
// at least 1: the default number of render workers.
int AvailableCores();

}  // namespace voxcast

#endif  // VOXCAST_SERVER_ENGINE_RENDER_SCHEDULER_H_
