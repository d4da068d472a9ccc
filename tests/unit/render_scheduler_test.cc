// The render workers' order (server/engine/render_scheduler.h): coarse before interactive
// before large, arrival order within a class, waiting tasks promoted, large frames never on
// every worker, pinned tasks where they are pinned, and a clean stop.
#include "server/engine/render_scheduler.h"

#include <atomic>
#include <chrono>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

namespace voxcast {
namespace {

using std::chrono::milliseconds;
using Task = RenderScheduler::Task;

// A gate the first task waits at, so the queue fills behind it.
struct Gate {
  std::mutex mu;
  std::condition_variable cv;
  bool open = false;
  void Wait() {
    std::unique_lock<std::mutex> lock(mu);
    cv.wait(lock, [&] { return open; });
  }
  void Open() {
    {
      std::lock_guard<std::mutex> lock(mu);
      open = true;
    }
    cv.notify_all();
  }
};

// Runs a task that holds the (one) worker at `gate`; returns once it runs.
std::thread StartBlocker(RenderScheduler& s, Gate& gate) {
  auto started = std::make_shared<std::atomic<bool>>(false);
  std::thread t([&s, &gate, started] {
    Task task;
    task.run = [&gate, started](int) {
      *started = true;
      gate.Wait();
      return absl::OkStatus();
    };
    EXPECT_TRUE(s.Run(std::move(task)).ok());
  });
  while (!*started) std::this_thread::sleep_for(milliseconds(1));
  return t;
}

struct Log {
  std::mutex mu;
  std::vector<std::string> order;
  void Add(const std::string& s) {
    std::lock_guard<std::mutex> lock(mu);
    order.push_back(s);
  }
};

// Queues `name` at `priority` from a thread of its own; waits until the scheduler holds it.
std::thread Submit(RenderScheduler& s, Log& log, const std::string& name, RenderScheduler::Priority priority,
                   size_t queued_after, int pinned = -1, std::string affinity = "") {
  std::thread t([&s, &log, name, priority, pinned, affinity] {
    Task task;
    task.priority = priority;
    task.pinned_worker = pinned;
    task.affinity = affinity;
    task.run = [&log, name](int worker) {
      log.Add(name + "@" + std::to_string(worker));
      return absl::OkStatus();
    };
    EXPECT_TRUE(s.Run(std::move(task)).ok());
  });
  while (s.queued() < queued_after) std::this_thread::sleep_for(milliseconds(1));
  return t;
}

TEST(RenderScheduler, CoarseThenInteractiveThenLargeInArrivalOrder) {
  RenderScheduler s(1);
  Gate gate;
  std::thread blocker = StartBlocker(s, gate);
  Log log;
  std::vector<std::thread> ts;
  ts.push_back(Submit(s, log, "L1", RenderScheduler::kLarge, 1));
  ts.push_back(Submit(s, log, "I1", RenderScheduler::kInteractive, 2));
  ts.push_back(Submit(s, log, "C1", RenderScheduler::kCoarse, 3));
  ts.push_back(Submit(s, log, "I2", RenderScheduler::kInteractive, 4));
  ts.push_back(Submit(s, log, "C2", RenderScheduler::kCoarse, 5));
  gate.Open();
  blocker.join();
  for (auto& t : ts) t.join();
  EXPECT_EQ(log.order, (std::vector<std::string>{"C1@0", "C2@0", "I1@0", "I2@0", "L1@0"}));
}

TEST(RenderScheduler, WaitingPromotesSoNothingStarves) {
  RenderScheduler s(1, nullptr, milliseconds(30));
  Gate gate;
  std::thread blocker = StartBlocker(s, gate);
  Log log;
  std::vector<std::thread> ts;
  ts.push_back(Submit(s, log, "L", RenderScheduler::kLarge, 1));
  std::this_thread::sleep_for(milliseconds(100));  // over two age steps: L is as urgent as coarse work
  ts.push_back(Submit(s, log, "C", RenderScheduler::kCoarse, 2));
  gate.Open();
  blocker.join();
  for (auto& t : ts) t.join();
  EXPECT_EQ(log.order, (std::vector<std::string>{"L@0", "C@0"})) << "the older of two equals goes first";
}

TEST(RenderScheduler, LargeFramesLeaveOneWorkerForInteractiveWork) {
  RenderScheduler s(2);
  std::atomic<int> large_now{0}, large_peak{0};
  std::atomic<bool> interactive_ran_during_large{false};
  std::vector<std::thread> ts;
  for (int i = 0; i < 3; ++i) {
    ts.emplace_back([&] {
      Task t;
      t.priority = RenderScheduler::kLarge;
      t.run = [&](int) {
        const int now = ++large_now;
        large_peak = std::max(large_peak.load(), now);
        std::this_thread::sleep_for(milliseconds(60));
        --large_now;
        return absl::OkStatus();
      };
      EXPECT_TRUE(s.Run(std::move(t)).ok());
    });
  }
  std::this_thread::sleep_for(milliseconds(20));
  for (int i = 0; i < 3; ++i) {
    Task t;
    t.run = [&](int) {
      if (large_now > 0) interactive_ran_during_large = true;
      return absl::OkStatus();
    };
    EXPECT_TRUE(s.Run(std::move(t)).ok());
  }
  for (auto& t : ts) t.join();
  EXPECT_EQ(large_peak, 1) << "two workers: at most one large frame at a time";
  EXPECT_TRUE(interactive_ran_during_large);
}

TEST(RenderScheduler, PinnedTasksRunOnTheirWorker) {
  RenderScheduler s(3);
  Log log;
  for (int i = 0; i < 6; ++i) {
    Task t;
    t.pinned_worker = 2;
    t.run = [&](int w) {
      log.Add(std::to_string(w));
      return absl::OkStatus();
    };
    EXPECT_TRUE(s.Run(std::move(t)).ok());
  }
  EXPECT_EQ(log.order, std::vector<std::string>(6, "2"));
}

TEST(RenderScheduler, StopAnswersQueuedTasksAndRunsOnExitOnEachWorker) {
  std::atomic<int> exits{0};
  auto s = std::make_unique<RenderScheduler>(1, [&](int) { ++exits; });
  Gate gate;
  std::thread blocker = StartBlocker(*s, gate);
  absl::Status queued_result;
  std::thread waiter([&] {
    Task t;
    t.run = [](int) { return absl::OkStatus(); };
    queued_result = s->Run(std::move(t));
  });
  while (s->queued() == 0) std::this_thread::sleep_for(milliseconds(1));
  std::thread stopper([&] { s.reset(); });
  std::this_thread::sleep_for(milliseconds(20));
  gate.Open();
  stopper.join();
  blocker.join();
  waiter.join();
  EXPECT_EQ(queued_result.code(), absl::StatusCode::kUnavailable);
  EXPECT_EQ(exits, 1);
}

TEST(RenderScheduler, AvailableCoresIsWhatThisProcessMayUse) {
  const int n = AvailableCores();
  EXPECT_GE(n, 1);
  EXPECT_LE(n, static_cast<int>(std::max(1u, std::thread::hardware_concurrency())));
}

}  // namespace
}  // namespace voxcast
