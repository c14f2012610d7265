// HIL timing tests: the control runtime against two simulated Piper arms in separate processes (real CAN protocol
// over socketpairs), synthetic cameras and a FakePolicy. Each test prints its measured numbers.
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cstdio>
#include <cstdlib>
#include <string>

#include "../control/fake_policy.h"
#include "../control/rollout_fixture.h"
#include "hil_support.h"

using namespace lewam;
using namespace lewam::control;
using namespace lewam::test;

namespace {
constexpr int64_t MS = 1'000'000;
constexpr int64_t kTick = 33'333'333;

RolloutConfig hil_config(double duration_s) {
  RolloutConfig c = short_config(duration_s);
  c.loop.rt = RtRequest{.fifo_priority = 80, .cpu = -1, .lock_memory = true, .nice = 0};  // as lewam-run
  if (const char* dir = std::getenv("LEWAM_HIL_TELEMETRY")) {  // keep the CSVs / plot of a run for inspection
    c.telemetry_dir = std::string(dir) + "/" + ::testing::UnitTest::GetInstance()->current_test_info()->name();
  }
  return c;
}

// After the loop stopped: both arms report not streaming, and no new target set reaches either simulator.
struct HoldCheck {
  hal::DualArm* arm = nullptr;
  bool streaming[2] = {true, true};
  long long sets_before[2] = {-1, -1}, sets_after[2] = {-2, -2};
  void operator()(const LoopResult&) {
    hal::DualArmState st{};
    arm->read_state(st);
    for (int s = 0; s < 2; ++s) streaming[s] = st.arm[static_cast<size_t>(s)].streaming;
    for (int pass = 0; pass < 2; ++pass) {
      if (pass) sleep_until_ns(mono_ns() + 150 * MS);
      for (int s = 0; s < 2; ++s) {
        std::string reply;
        if (arm->sim_command(static_cast<hal::Side>(s), "snapshot", &reply).is_ok()) {
          (pass ? sets_after : sets_before)[s] = snapshot_value(reply, "rx_sets");
        }
      }
    }
  }
  void expect_holding() const {
    for (int s = 0; s < 2; ++s) {
      EXPECT_FALSE(streaming[s]) << "arm " << s << " still streaming after the stop";
      EXPECT_GT(sets_before[s], 0) << "arm " << s;
      EXPECT_EQ(sets_before[s], sets_after[s]) << "arm " << s << " received target sets after the stop";
    }
  }
};

// The bounds a noisy 2-core VM meets: zero missed ticks, p99 < 5 ms, max < 20 ms. A stall of the platform that
// also hit the canaries (SCHED_FIFO threads, one per CPU, doing nothing but waking every 1 ms) is not the loop's
// doing: the bounds then widen to what the canaries saw + 5 ms, and missed ticks are only asserted when the
// canaries saw no stall longer than a tick. The numbers are printed either way.
void expect_timing(const Summary& s, const Canary& c) {
  std::printf("[hil] platform canary (SCHED_FIFO 81, 1 kHz, one per CPU): max wake-up lateness %.3f ms\n", c.max_ms());
  const double noise = c.max_ms() + 5.0;
  EXPECT_LT(s.lateness_ms.p99, c.max_ms() > 5.0 ? noise : 5.0);
  EXPECT_LT(s.lateness_ms.max, std::max(20.0, noise));
  if (noise < 33.3) {
    EXPECT_EQ(s.missed_ticks, 0u);
  } else {
    std::printf("[hil] the platform stalled for %.1f ms (> 1 tick): missed ticks (%llu) not asserted\n", c.max_ms(),
                static_cast<unsigned long long>(s.missed_ticks));
  }
}

void print_timing(const char* what, const Summary& s) {
  std::printf("[hil] %s: %llu ticks, missed %llu, lateness p50 %.3f ms p99 %.3f ms max %.3f ms; inference p50 %.1f ms "
              "p99 %.1f ms (%zu calls); chunks used %llu skipped %llu; hold ticks %llu\n",
              what, static_cast<unsigned long long>(s.ticks), static_cast<unsigned long long>(s.missed_ticks),
              s.lateness_ms.p50, s.lateness_ms.p99, s.lateness_ms.max, s.inference_ms.p50, s.inference_ms.p99,
              s.inference_ms.n, static_cast<unsigned long long>(s.chunks_used),
              static_cast<unsigned long long>(s.chunks_skipped), static_cast<unsigned long long>(s.hold_ticks));
}
}  // namespace

TEST(HilTiming, NoLoadBaseline) {
  auto arm = start_sim_arms();
  ASSERT_TRUE(arm);
  FakePolicy policy(FakePolicyConfig{.latency_ns = 100 * MS});
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  Rollout r(policy, *arm, *cams, hil_config(4.0));
  Canary canary;
  auto rep = run_with(r);
  canary.stop();
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  print_timing("no inference load (sleeping policy)", rep->summary);
  std::printf("%s", rep->summary.rt_report.c_str());
  EXPECT_EQ(rep->loop.reason, StopReason::duration_elapsed);
  expect_timing(rep->summary, canary);
}

TEST(HilTiming, ZeroMissedTicksWhileInferenceKeepsBothCoresBusy) {
  auto arm = start_sim_arms();
  ASSERT_TRUE(arm);
  // 350 ms of spinning on two threads per chunk: the lead time (p90 + 50 ms) exceeds what is left of a chunk when
  // it lands (24 − 11 actions), so the next inference starts as soon as the previous one ends and both cores are
  // busy for the whole rollout.
  FakePolicy policy(FakePolicyConfig{.latency_ns = 350 * MS, .burn_threads = 2});
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  RolloutConfig cfg = hil_config(6.0);
  // Async on purpose: 350 ms sits just under the auto schedule's 358 ms budget, and a slower sample would switch it
  // to sync (inference only between chunks), which is not the back-to-back load this test is about.
  cfg.loop.schedule = ScheduleMode::async;
  Rollout r(policy, *arm, *cams, cfg);
  Canary canary;
  auto rep = run_with(r);
  canary.stop();
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  print_timing("inference keeping both cores busy", rep->summary);
  EXPECT_EQ(rep->loop.reason, StopReason::duration_elapsed);
  EXPECT_GE(rep->summary.inference_ms.n, 15u);  // back to back: 6 s / 350 ms ≈ 17
  EXPECT_GE(rep->summary.chunks_used, 14u);
  expect_timing(rep->summary, canary);
}

// The full model's condition on this class of machine, reproduced in seconds: an inference of ~0.8 s of spinning on
// both cores (sync schedule, as auto runs the full model here), and a competing process at nice 10 spinning the
// whole time, as a controller's camera drivers or loggers would. No canary runs during it: a 1 kHz SCHED_FIFO
// sampler changes how the CPUs sleep and wake, which is the kind of effect this test must not hide. 0 missed ticks.
TEST(HilTiming, ZeroMissedTicksWithALongInferenceAndACompetingProcess) {
  const pid_t hog = ::fork();  // before any thread of the test starts
  ASSERT_GE(hog, 0);
  if (hog == 0) {
    ::prctl(PR_SET_PDEATHSIG, SIGKILL);
    (void)::nice(10);
    for (;;) asm volatile("" ::: "memory");
  }
  auto arm = start_sim_arms();
  ASSERT_TRUE(arm);
  FakePolicy policy(FakePolicyConfig{.latency_ns = 800 * MS, .burn_threads = 2});
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  RolloutConfig cfg = hil_config(6.0);
  cfg.loop.schedule = ScheduleMode::sync;
  Rollout r(policy, *arm, *cams, cfg);
  auto rep = run_with(r);
  ::kill(hog, SIGKILL);
  ::waitpid(hog, nullptr, 0);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  print_timing("0.8 s inference on both cores + a nice 10 competitor", rep->summary);
  EXPECT_EQ(rep->loop.reason, StopReason::duration_elapsed);
  EXPECT_GE(rep->summary.inference_ms.n, 3u);
  EXPECT_GE(rep->summary.inference_ms.p50, 790.0);  // the load really ran
  EXPECT_EQ(rep->summary.missed_ticks, 0u);
  EXPECT_LT(rep->summary.lateness_ms.max, 20.0);
}

TEST(HilWatchdog, RolloutCapEndsWithinOneTickWithBothArmsHolding) {
  auto arm = start_sim_arms();
  ASSERT_TRUE(arm);
  FakePolicy policy(FakePolicyConfig{.latency_ns = 100 * MS});
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  RolloutConfig cfg = hil_config(0);
  cfg.watchdog.rollout_cap_ns = 3000 * MS;
  HoldCheck hold{arm.get()};
  cfg.on_stopped = std::ref(hold);
  Rollout r(policy, *arm, *cams, cfg);
  auto rep = run_with(r);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  const WatchdogEvent& e = rep->loop.stop_event;
  ASSERT_EQ(e.reason, StopReason::rollout_cap);
  const double late_ms = static_cast<double>(e.t_ns - e.reference_ns) * 1e-6;
  std::printf("[hil] rollout cap 3 s: stop %.3f ms after the cap (bound: one tick, 33.3 ms), at %.4f s\n", late_ms,
              rep->summary.stop_after_start_s);
  EXPECT_GE(e.t_ns, e.reference_ns);
  EXPECT_LT(e.t_ns - e.reference_ns, kTick);
  hold.expect_holding();
  EXPECT_TRUE(rep->shutdown_status.is_ok()) << rep->shutdown_status.message();
}

TEST(HilWatchdog, FeedbackSilenceHoldsBothArmsAndStops) {
  auto arm = start_sim_arms();
  ASSERT_TRUE(arm);
  FakePolicy policy(FakePolicyConfig{.latency_ns = 100 * MS});
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  RolloutConfig cfg = hil_config(10);
  cfg.watchdog.feedback_stale_ns = 150 * MS;  // lewam-run's default
  HoldCheck hold{arm.get()};
  cfg.on_stopped = std::ref(hold);
  Rollout r(policy, *arm, *cams, cfg);
  int64_t t_inj = 0;
  Canary canary;
  auto rep = run_with(r, [&] {
    sleep_until_ns(mono_ns() + 1500 * MS);
    t_inj = mono_ns();
    ASSERT_TRUE(arm->sim_command(hal::Side::left, "silence all").is_ok());
  });
  canary.stop();
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  const WatchdogEvent& e = rep->loop.stop_event;
  // The loop's 150 ms bound fires before the HAL's own staleness fault (200 ms); either holds both arms.
  EXPECT_TRUE(e.reason == StopReason::feedback_stale || e.reason == StopReason::arm_fault) << to_string(e.reason);
  const double react = static_cast<double>(e.t_ns - t_inj) * 1e-6;
  std::printf("[hil] feedback silence (left): %s, hold+stop %.1f ms after injection (bound 150 ms + 1 tick + 1 feedback "
              "period = 188 ms)\n", to_string(e.reason), react);
  EXPECT_LT(e.t_ns - t_inj, 150 * MS + kTick + 5 * MS + canary.max_ns());
  EXPECT_EQ(rep->shutdown_mode, hal::StopMode::hold);
  hold.expect_holding();
}

TEST(HilWatchdog, ArmFaultHoldsBothArmsWithinATick) {
  auto arm = start_sim_arms();
  ASSERT_TRUE(arm);
  FakePolicy policy(FakePolicyConfig{.latency_ns = 100 * MS});
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  RolloutConfig cfg = hil_config(10);
  cfg.stop_mode = hal::StopMode::rest;  // arm stops override it with hold
  HoldCheck hold{arm.get()};
  cfg.on_stopped = std::ref(hold);
  Rollout r(policy, *arm, *cams, cfg);
  int64_t t_inj = 0;
  Canary canary;
  auto rep = run_with(r, [&] {
    sleep_until_ns(mono_ns() + 1500 * MS);
    t_inj = mono_ns();
    ASSERT_TRUE(arm->sim_command(hal::Side::right, "status 0x02").is_ok());
  });
  canary.stop();
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  const WatchdogEvent& e = rep->loop.stop_event;
  EXPECT_EQ(e.reason, StopReason::arm_fault);
  const double react = static_cast<double>(e.t_ns - t_inj) * 1e-6;
  std::printf("[hil] arm fault (right, status 0x02): fault %s on arm %d, hold+stop %.1f ms after injection (bound 1 tick "
              "+ 1 status period = 38 ms; HAL latch %.1f ms)\n", e.fault == hal::FaultCause::arm_status ? "arm_status" : "other",
              e.arm, react, static_cast<double>(e.reference_ns - t_inj) * 1e-6);
  std::printf("[hil] platform canary max wake-up lateness %.1f ms\n", canary.max_ms());
  EXPECT_LT(e.t_ns - t_inj, kTick + 10 * MS + canary.max_ns());
  EXPECT_EQ(rep->shutdown_mode, hal::StopMode::hold);
  hold.expect_holding();
}

TEST(HilWatchdog, StalledInferenceHoldsThenStops) {
  auto arm = start_sim_arms();
  ASSERT_TRUE(arm);
  FakePolicy policy(FakePolicyConfig{.latency_ns = 100 * MS});
  policy.stall_after(4);  // warm-up + 3 chunks, then infer() blocks
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  RolloutConfig cfg = hil_config(20);
  cfg.worker_join_timeout_ns = 100 * MS;
  HoldCheck hold{arm.get()};
  cfg.on_stopped = std::ref(hold);
  auto r = std::make_unique<Rollout>(policy, *arm, *cams, cfg);
  auto rep = run_with(*r);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  const WatchdogEvent& e = rep->loop.stop_event;
  EXPECT_EQ(e.reason, StopReason::inference_overdue);
  const WatchdogEvent* h = find_event(rep->summary, WatchdogEventKind::inference_hold);
  ASSERT_NE(h, nullptr);
  std::printf("[hil] stalled inference: hold at %.3f s (queue empty), stop %.1f ms later (bound 500 ms + 1 tick + jitter)\n",
              static_cast<double>(h->t_ns - rep->summary.start_ns) * 1e-9, static_cast<double>(e.t_ns - e.reference_ns) * 1e-6);
  EXPECT_GE(e.t_ns - e.reference_ns, 500 * MS);
  EXPECT_LT(e.t_ns - e.reference_ns, 500 * MS + kTick + 5 * MS);  // + wake-up jitter of the two ticks
  hold.expect_holding();
  policy.release();
  r.reset();
}

TEST(HilWatchdog, DeadCameraStopsInferenceAndHoldsWhenTheQueueDrains) {
  auto arm = start_sim_arms();
  ASSERT_TRUE(arm);
  FakePolicy policy(FakePolicyConfig{.latency_ns = 100 * MS});
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  RolloutConfig cfg = hil_config(20);
  HoldCheck hold{arm.get()};
  cfg.on_stopped = std::ref(hold);
  Rollout r(policy, *arm, *cams, cfg);
  int64_t t_inj = 0;
  uint64_t calls_at_injection = 0;
  auto rep = run_with(r, [&] {
    sleep_until_ns(mono_ns() + 1500 * MS);
    t_inj = mono_ns();
    calls_at_injection = policy.calls();
    cams->inject_stall(0, true);  // head camera stops delivering
  });
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  const WatchdogEvent* stale = find_event(rep->summary, WatchdogEventKind::camera_stale);
  const WatchdogEvent* h = find_event(rep->summary, WatchdogEventKind::inference_hold);
  ASSERT_NE(stale, nullptr);
  ASSERT_NE(h, nullptr);
  const WatchdogEvent& e = rep->loop.stop_event;
  EXPECT_EQ(e.reason, StopReason::camera_stale);
  std::printf("[hil] dead camera: stale flagged %.1f ms after injection (bound 300 ms + 1 frame + 1 tick = 367 ms), "
              "queue drained -> hold %.1f ms after injection, stop %.1f ms after injection\n",
              static_cast<double>(stale->t_ns - t_inj) * 1e-6, static_cast<double>(h->t_ns - t_inj) * 1e-6,
              static_cast<double>(e.t_ns - t_inj) * 1e-6);
  EXPECT_LT(stale->t_ns - t_inj, 300 * MS + 2 * kTick + 5 * MS);
  // No new inference once the camera is stale: at most the one in flight at the injection and one requested
  // before the flag (while the dead camera's last frame was still younger than the bound).
  EXPECT_LE(policy.calls() - calls_at_injection, 2u);
  // (The hold may come before the flag: a chunk computed from the dead camera's last frame is stamped with that
  // frame's time, so delay compensation leaves it fewer actions.)
  EXPECT_LT(h->t_ns - t_inj, 300 * MS + 24 * kTick + 2 * kTick);  // at most one chunk's worth after the stale flag
  hold.expect_holding();
}
