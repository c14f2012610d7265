// HIL helpers: two simulated Pipers in separate lewam-fake-piper processes over socketpairs (DualArm sim_process),
// started the way lewam-run starts them (HAL threads and simulator processes inherit SCHED_FIFO when permitted).
#pragma once

#include <gtest/gtest.h>
#include <pthread.h>
#include <sched.h>

#include <atomic>
#include <cstdio>
#include <thread>
#include <vector>
#include <algorithm>
#include <memory>
#include <string>

#include "lewam/control/realtime.h"
#include "lewam/hal/sim_dual_arm.h"

namespace lewam::test {

inline std::unique_ptr<hal::DualArm> start_sim_arms(int hal_priority = 70) {
  hal::SimDualArmConfig dc;
  dc.backend = hal::DualBackend::sim_process;
  dc.fake_piper_path = LEWAM_FAKE_PIPER_PATH;
  dc.sim_left_args = {"--initial-q", "0,0.5,-0.5,0,0,0"};
  dc.sim_right_args = {"--initial-q", "0,0.5,-0.5,0,0,0"};
  sched_param keep{};
  int policy = SCHED_OTHER;
  pthread_getschedparam(pthread_self(), &policy, &keep);
  control::RtReport r = control::apply_realtime(control::RtRequest{.fifo_priority = hal_priority, .cpu = -1, .lock_memory = false, .nice = 0});
  auto d = hal::create_dual_arm(dc);
  std::unique_ptr<hal::DualArm> arm;
  if (d) {
    arm = std::move(d.value());
    Status s = arm->start();
    EXPECT_TRUE(s.is_ok()) << s.message();
    if (!s) arm.reset();
  } else {
    ADD_FAILURE() << d.message();
  }
  pthread_setschedparam(pthread_self(), policy, &keep);
  if (!r.fifo) std::printf("note: HAL threads run SCHED_OTHER here: %s", r.warnings.c_str());
  return arm;
}

// Platform-noise canary (cyclictest-style): a SCHED_FIFO thread that wakes every 1 ms on absolute time and records
// its own wake-up lateness. On a shared VM every thread, real-time or not, is sometimes stopped for tens of ms
// (vCPU preemption); the canary measures that noise during a test, so a timing bound can be stated as
// "the control loop adds nothing beyond what the platform imposes on any real-time thread".
// One canary thread per CPU (pinned), since a stalled vCPU only stops the threads that run on it.
class Canary {
 public:
  explicit Canary(int priority = 81) : priority_(priority) {
    const unsigned n = std::max(1u, std::min(8u, std::thread::hardware_concurrency()));
    for (unsigned cpu = 0; cpu < n; ++cpu) threads_.emplace_back([this, cpu] { run(static_cast<int>(cpu)); });
  }
  ~Canary() { stop(); }
  void stop() {
    quit_.store(true);
    for (auto& t : threads_) {
      if (t.joinable()) t.join();
    }
  }
  double max_ms() const { return static_cast<double>(max_.load()) * 1e-6; }
  int64_t max_ns() const { return max_.load(); }

 private:
  void run(int cpu) {
      control::apply_realtime(control::RtRequest{.fifo_priority = priority_, .cpu = cpu, .lock_memory = false, .nice = 0});
      int64_t t = control::mono_ns();
      while (!quit_.load(std::memory_order_relaxed)) {
        t += 1'000'000;
        control::sleep_until_ns(t);
        const int64_t late = control::mono_ns() - t;
        int64_t m = max_.load(std::memory_order_relaxed);
        while (late > m && !max_.compare_exchange_weak(m, late, std::memory_order_relaxed)) {
        }
        if (late > 1'000'000) t = control::mono_ns();  // re-anchor after a stall
      }
  }
  int priority_;
  std::atomic<bool> quit_{false};
  std::atomic<int64_t> max_{0};
  std::vector<std::thread> threads_;
};

// Value of key=N in a fake-piper snapshot line (-1 if absent).
inline long long snapshot_value(const std::string& line, const std::string& key) {
  const std::string k = " " + key + "=";
  const size_t p = line.find(k);
  if (p == std::string::npos) return -1;
  return std::strtoll(line.c_str() + p + k.size(), nullptr, 0);
}

}  // namespace lewam::test
