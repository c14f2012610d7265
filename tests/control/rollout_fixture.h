// Shared set-up for rollout tests: synthetic cameras, a RolloutConfig with short watchdog bounds, a rollout thread.
#pragma once

#include <gtest/gtest.h>

#include <atomic>
#include <cstdio>
#include <functional>
#include <memory>
#include <thread>

#include "fake_policy.h"
#include "lewam/control/camera.h"
#include "lewam/control/rollout.h"

namespace lewam::test {

inline std::unique_ptr<control::CameraRig> synthetic_cameras() {
  std::array<control::CameraSpec, 3> specs;
  auto rig = control::CameraRig::open(specs);
  EXPECT_TRUE(rig.is_ok()) << rig.message();
  if (!rig) return nullptr;
  auto r = std::move(rig.value());
  Status s = r->start();
  EXPECT_TRUE(s.is_ok()) << s.message();
  return r;
}

inline control::RolloutConfig short_config(double duration_s) {
  control::RolloutConfig c;
  c.watchdog.duration_ns = static_cast<int64_t>(duration_s * 1e9);
  c.watchdog.rollout_cap_ns = 60'000'000'000;
  c.watchdog.inference_stop_after_ns = 500'000'000;
  // Generous here: on a loaded shared machine a SCHED_OTHER feedback thread can pause > 150 ms; the feedback
  // tests set the real bound themselves.
  c.watchdog.feedback_stale_ns = 1'000'000'000;
  c.watchdog.camera_stale_ns = 300'000'000;
  c.watchdog.first_chunk_timeout_ns = 5'000'000'000;
  c.loop.rt.fifo_priority = 0;  // unit tests: no real-time scheduling needed
  c.loop.rt.lock_memory = false;
  c.quiet = true;
  return c;
}

// Runs the rollout on a thread; `during` runs on the caller's thread meanwhile (fault injection).
inline Result<control::RolloutReport> run_with(control::Rollout& r, const std::function<void()>& during = {}) {
  Result<control::RolloutReport> out = Status::error("not run");
  std::thread t([&] { out = r.run(); });
  if (during) during();
  t.join();
  return out;
}

inline const control::WatchdogEvent* find_event(const control::Summary& s, control::WatchdogEventKind k) {
  for (const auto& e : s.events) {
    if (e.kind == k) return &e;
  }
  return nullptr;
}

}  // namespace lewam::test
