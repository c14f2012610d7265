// Scheduling modes end to end (FakePolicy with a latency knob, in-process FakeArmSystem, synthetic cameras): sync
// semantics, every watchdog during the settle / inference wait, the auto schedule's switching and hysteresis, and
// RTC-guided chunk switching (continuity across a switch).
#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <string>

#include "lewam/control/fake_arm_system.h"
#include "rollout_fixture.h"

using namespace lewam;
using namespace lewam::control;
using namespace lewam::test;

namespace {
constexpr int64_t MS = 1'000'000;
constexpr int64_t kTick = 33'333'333;

FakeArmConfig arm_at_base() {
  FakeArmConfig c;
  c.initial = FakePolicyConfig{}.base;
  return c;
}

RolloutConfig sync_config(double duration_s) {
  RolloutConfig c = short_config(duration_s);
  c.loop.schedule = ScheduleMode::sync;
  return c;
}

void expect_held(const FakeArmSystem& arm) {
  EXPECT_FALSE(arm.streaming());
  EXPECT_GT(arm.hold_ns(), 0);
}

size_t count_events(const Summary& s, WatchdogEventKind k) {
  size_t n = 0;
  for (const auto& e : s.events) n += e.kind == k;
  return n;
}

// Waits (bounded) until the policy is inside infer() for at least its `call`-th call (0 = warm-up).
bool wait_inferring(const FakePolicy& p, uint64_t call, int64_t timeout_ns = 10'000 * MS) {
  const int64_t deadline = mono_ns() + timeout_ns;
  while (mono_ns() < deadline) {
    if (p.calls() >= call + 1 && p.inferring()) return true;
    sleep_until_ns(mono_ns() + 1 * MS);
  }
  return false;
}
}  // namespace

TEST(Sync, ExecutesEachChunkFromActionZeroAfterTheArmsSettle) {
  FakePolicy policy(FakePolicyConfig{.latency_ns = 100 * MS});
  FakeArmSystem arm(arm_at_base());
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  Rollout r(policy, arm, *cams, sync_config(3.5));
  auto rep = run_with(r);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  const Summary& s = rep->summary;
  std::printf("%s", s.to_text().c_str());
  EXPECT_EQ(s.stop_reason, StopReason::duration_elapsed);
  EXPECT_GE(s.chunks_used, 3u);
  // Timed from the arrival: nothing is skipped, every chunk runs its 24 actions (the last may be cut by the end).
  EXPECT_EQ(s.actions_skipped, 0u);
  EXPECT_GE(s.actions_executed, 24u * (s.chunks_used - 1));
  // Between chunks: settling, then the wait for the inference requested after it; no queue-empty watchdog hold.
  EXPECT_GE(s.settle_ticks, s.chunks_used - 1);
  EXPECT_GE(s.sync_wait_ticks, 2u * (s.chunks_used - 1));  // 100 ms = 3 ticks per inference
  EXPECT_EQ(count_events(s, WatchdogEventKind::inference_hold), 0u);
  // Inference only while holding: one request per chunk (plus at most the one in flight at the end).
  EXPECT_LE(rep->loop.requests, s.chunks_used + 1);
  EXPECT_GT(s.duty_cycle_pct, 50.0);
  EXPECT_LT(s.duty_cycle_pct, 95.0);
  EXPECT_EQ(s.schedule, "sync");
  EXPECT_EQ(s.mode_switches, 0u);
  EXPECT_NEAR(s.sync_s, s.duration_s, 0.05);
  EXPECT_NE(s.to_text().find("duty cycle "), std::string::npos);
  EXPECT_NE(s.to_text().find("chunk boundaries: "), std::string::npos);
}

TEST(Sync, ASlowButHealthyInferenceIsNotAWatchdogStop) {
  // 700 ms per inference with a 500 ms inference timeout: the sync wait is bounded by max(0.5 s, 2 × p90) = 1.4 s.
  FakePolicy policy(FakePolicyConfig{.latency_ns = 700 * MS});
  FakeArmSystem arm(arm_at_base());
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  Rollout r(policy, arm, *cams, sync_config(4.0));
  auto rep = run_with(r);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  EXPECT_EQ(rep->summary.stop_reason, StopReason::duration_elapsed) << rep->summary.to_text();
  EXPECT_GE(rep->summary.chunks_used, 2u);
  EXPECT_EQ(rep->summary.missed_ticks, 0u);
}

TEST(Sync, AStalledInferenceStopsAtTheSyncWaitBound) {
  FakePolicy policy(FakePolicyConfig{.latency_ns = 100 * MS});
  policy.stall_after(2);  // warm-up, chunk 1, then the request made after settling never returns
  FakeArmSystem arm(arm_at_base());
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  RolloutConfig cfg = sync_config(10);
  cfg.worker_join_timeout_ns = 100 * MS;
  auto r = std::make_unique<Rollout>(policy, arm, *cams, cfg);
  auto rep = run_with(*r);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  const WatchdogEvent& e = rep->loop.stop_event;
  EXPECT_EQ(e.reason, StopReason::inference_overdue);
  // Bound: max(inference timeout 500 ms, 2 × p90 100 ms) from when the request became due.
  EXPECT_EQ(e.limit_ns, 500 * MS);
  std::printf("sync stalled inference: stop %.1f ms after the request was due (bound 500 ms + 1 tick)\n",
              static_cast<double>(e.t_ns - e.reference_ns) * 1e-6);
  EXPECT_GE(e.t_ns - e.reference_ns, 500 * MS);
  EXPECT_LT(e.t_ns - e.reference_ns, 500 * MS + kTick + 5 * MS);
  EXPECT_EQ(count_events(rep->summary, WatchdogEventKind::inference_hold), 0u);
  EXPECT_TRUE(rep->inference_thread_stuck);
  expect_held(arm);
  policy.release();
  r.reset();
}

TEST(Sync, AStaleCameraDuringTheWaitHoldsThenStops) {
  FakePolicy policy(FakePolicyConfig{.latency_ns = 400 * MS});
  FakeArmSystem arm(arm_at_base());
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  Rollout r(policy, arm, *cams, sync_config(20));
  uint64_t calls_at_injection = 0;
  int64_t t_inj = 0;
  auto rep = run_with(r, [&] {
    ASSERT_TRUE(wait_inferring(policy, 2));  // the loop holds, waiting for its 2nd chunk
    t_inj = mono_ns();
    calls_at_injection = policy.calls();
    cams->inject_stall(2, true);
  });
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  const Summary& s = rep->summary;
  EXPECT_EQ(s.stop_reason, StopReason::camera_stale) << s.to_text();
  // The inference in flight (fresh frames) still lands and executes; no new one starts on stale frames.
  EXPECT_EQ(policy.calls(), calls_at_injection);
  EXPECT_GT(rep->loop.stop_event.limit_ns, 0);  // stopped by the sync-wait bound
  EXPECT_NE(find_event(s, WatchdogEventKind::camera_stale), nullptr);
  std::printf("sync stale camera: stop %.1f ms after the injection\n",
              static_cast<double>(rep->loop.stop_event.t_ns - t_inj) * 1e-6);
  expect_held(arm);
}

TEST(Sync, AFailedInferenceIsRetriedWhileTheArmsHold) {
  FakePolicy policy(FakePolicyConfig{.latency_ns = 100 * MS});
  policy.fail_once(2);
  FakeArmSystem arm(arm_at_base());
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  Rollout r(policy, arm, *cams, sync_config(3.0));
  auto rep = run_with(r);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  EXPECT_EQ(rep->summary.stop_reason, StopReason::duration_elapsed) << rep->summary.to_text();
  EXPECT_EQ(rep->summary.policy_errors, 1u);
  EXPECT_GE(rep->summary.chunks_used, 2u);
  EXPECT_EQ(rep->summary.actions_skipped, 0u);
}

TEST(Sync, InferenceThatKeepsFailingStopsAtTheBound) {
  FakePolicy policy(FakePolicyConfig{.latency_ns = 100 * MS});
  policy.fail_after(2);
  FakeArmSystem arm(arm_at_base());
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  Rollout r(policy, arm, *cams, sync_config(10));
  auto rep = run_with(r);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  const WatchdogEvent& e = rep->loop.stop_event;
  EXPECT_EQ(e.reason, StopReason::inference_overdue);
  EXPECT_GE(e.t_ns - e.reference_ns, 500 * MS);
  EXPECT_LT(e.t_ns - e.reference_ns, 500 * MS + kTick + 5 * MS);
  EXPECT_GE(rep->summary.policy_errors, 2u);  // retried while holding
  expect_held(arm);
}

TEST(Sync, AnArmFaultDuringTheInferenceWaitStopsWithinATick) {
  FakePolicy policy(FakePolicyConfig{.latency_ns = 300 * MS});
  FakeArmSystem arm(arm_at_base());
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  RolloutConfig cfg = sync_config(20);
  cfg.stop_mode = hal::StopMode::rest;  // an arm stop overrides it with hold
  Rollout r(policy, arm, *cams, cfg);
  int64_t t_inj = 0;
  auto rep = run_with(r, [&] {
    ASSERT_TRUE(wait_inferring(policy, 2));
    t_inj = mono_ns();
    arm.inject_fault(hal::Side::left, hal::FaultCause::arm_status);
  });
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  EXPECT_EQ(rep->loop.reason, StopReason::arm_fault);
  EXPECT_LT(arm.hold_ns() - t_inj, kTick + 10 * MS);
  EXPECT_EQ(arm.shutdown_mode(), static_cast<int>(hal::StopMode::hold));
  expect_held(arm);
}

TEST(Sync, OperatorStopDuringTheInferenceWaitStopsWithinATick) {
  FakePolicy policy(FakePolicyConfig{.latency_ns = 300 * MS});
  FakeArmSystem arm(arm_at_base());
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  std::atomic<bool> flag{false};
  std::atomic<int64_t> flag_ns{0};
  RolloutConfig cfg = sync_config(20);
  cfg.loop.operator_stop = &flag;
  cfg.loop.operator_stop_ns = &flag_ns;
  cfg.stop_mode = hal::StopMode::rest;
  Rollout r(policy, arm, *cams, cfg);
  auto rep = run_with(r, [&] {
    ASSERT_TRUE(wait_inferring(policy, 2));
    flag_ns.store(mono_ns());
    flag.store(true);  // what lewam-run's SIGTERM handler does
  });
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  EXPECT_EQ(rep->loop.reason, StopReason::operator_stop);
  EXPECT_LT(arm.hold_ns() - flag_ns.load(), kTick + 10 * MS);
  EXPECT_EQ(arm.shutdown_mode(), static_cast<int>(hal::StopMode::rest));
  EXPECT_GE(rep->summary.sync_wait_ticks, 1u);
}

namespace {
// A long settle so that a stop lands in it: the arm follows at 0.01 rad/s (it still moves when the chunk ends), the
// threshold is 0.005 rad/s and the maximum settle time 2 s. Sync, 100 ms inference: chunk 1 executes ~0.2..1.0 s
// after the rollout starts, then the loop settles until ~3 s.
RolloutConfig long_settle_config() {
  RolloutConfig cfg = sync_config(20);
  cfg.loop.settle_speed_rad_s = 0.005;
  cfg.loop.settle_max_ns = 2000 * MS;
  return cfg;
}
FakeArmConfig slow_arm() {
  FakeArmConfig c = arm_at_base();
  c.joint_speed_rad_s = 0.01;
  return c;
}
}  // namespace

TEST(Sync, OperatorStopWhileSettlingStopsWithinATick) {
  FakePolicy policy(FakePolicyConfig{.latency_ns = 100 * MS});
  FakeArmSystem arm(slow_arm());
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  std::atomic<bool> flag{false};
  std::atomic<int64_t> flag_ns{0};
  RolloutConfig cfg = long_settle_config();
  cfg.loop.operator_stop = &flag;
  cfg.loop.operator_stop_ns = &flag_ns;
  Rollout r(policy, arm, *cams, cfg);
  auto rep = run_with(r, [&] {
    sleep_until_ns(mono_ns() + 2000 * MS);
    flag_ns.store(mono_ns());
    flag.store(true);
  });
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  EXPECT_EQ(rep->loop.reason, StopReason::operator_stop);
  EXPECT_LT(arm.hold_ns() - flag_ns.load(), kTick + 10 * MS);
  EXPECT_GE(rep->summary.settle_ticks, 15u) << "the stop did not land in the settle phase";
  EXPECT_EQ(rep->summary.sync_wait_ticks, 0u);
  EXPECT_EQ(policy.calls(), 2u);  // warm-up + chunk 1: nothing requested while settling
}

TEST(Sync, FeedbackSilenceWhileSettlingHoldsAndStops) {
  FakePolicy policy(FakePolicyConfig{.latency_ns = 100 * MS});
  FakeArmSystem arm(slow_arm());
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  RolloutConfig cfg = long_settle_config();
  cfg.watchdog.feedback_stale_ns = 150 * MS;
  Rollout r(policy, arm, *cams, cfg);
  int64_t t_inj = 0;
  auto rep = run_with(r, [&] {
    sleep_until_ns(mono_ns() + 2000 * MS);
    t_inj = mono_ns();
    arm.inject_silence(true);
  });
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  EXPECT_EQ(rep->loop.reason, StopReason::feedback_stale);
  EXPECT_LT(arm.hold_ns() - t_inj, 150 * MS + kTick + 10 * MS);
  EXPECT_GE(rep->summary.settle_ticks, 15u);
  expect_held(arm);
}

// ---- auto ----

TEST(Auto, StartsSyncWhenTheWarmUpLatencyIsAlreadyTooSlow) {
  // > the 358 ms budget of E = 24 and the 668 ms budget of the horizon's tail (H = 32: past it sync moves more)
  FakePolicy policy(FakePolicyConfig{.latency_ns = 800 * MS});
  FakeArmSystem arm(arm_at_base());
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  Rollout r(policy, arm, *cams, short_config(3.5));  // default schedule: auto
  auto rep = run_with(r);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  const Summary& s = rep->summary;
  std::printf("%s", s.to_text().c_str());
  EXPECT_EQ(s.stop_reason, StopReason::duration_elapsed);
  EXPECT_EQ(s.schedule, "auto");
  EXPECT_EQ(s.final_mode, "sync");
  EXPECT_EQ(s.mode_switches, 1u);
  const WatchdogEvent* e = find_event(s, WatchdogEventKind::schedule_sync);
  ASSERT_NE(e, nullptr);
  EXPECT_LT(e->t_ns - s.start_ns, kTick);  // decided at the first tick, from the warm-up
  EXPECT_GE(e->value_ns, 800 * MS);
  EXPECT_NEAR(static_cast<double>(e->limit_ns) * 1e-6, 667.8, 0.1);  // the tail's budget: past it, sync
  EXPECT_LT(s.async_s, 0.05);
  EXPECT_EQ(s.actions_skipped, 0u);
  EXPECT_GE(s.chunks_used, 2u);
  EXPECT_NE(s.to_text().find("schedule_sync  inference p90"), std::string::npos);
}

// Between the two budgets auto stays async and executes the horizon's tail: with E = 24 a 420 ms inference leaves
// the arms holding about a quarter of every cycle; with the 32 rows, about none.
TEST(Auto, ExecutesTheHorizonsTailWhenTheFilesStepsCannotSustainAsync) {
  FakePolicy policy(FakePolicyConfig{.latency_ns = 420 * MS});
  FakeArmSystem arm(arm_at_base());
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  Rollout r(policy, arm, *cams, short_config(6.0));  // default schedule: auto; E from the file (24 of 32)
  auto rep = run_with(r);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  const Summary& s = rep->summary;
  std::printf("%s", s.to_text().c_str());
  EXPECT_EQ(s.stop_reason, StopReason::duration_elapsed);
  EXPECT_EQ(s.final_mode, "async_tail");
  EXPECT_EQ(s.mode_switches, 1u);
  const WatchdogEvent* e = find_event(s, WatchdogEventKind::schedule_tail);
  ASSERT_NE(e, nullptr);
  EXPECT_LT(e->t_ns - s.start_ns, kTick);  // decided at the first tick, from the warm-up
  EXPECT_NEAR(static_cast<double>(e->limit_ns) * 1e-6, 358.3, 0.1);  // the plain async budget it exceeded
  EXPECT_EQ(find_event(s, WatchdogEventKind::schedule_sync), nullptr);
  EXPECT_NEAR(s.tail_s, s.async_s, 0.05);
  EXPECT_LT(s.sync_s, 0.05);
  EXPECT_EQ(s.chunks_skipped, 0u);
  EXPECT_GE(s.chunks_used, 8u);
  // Only the wait for the first chunk (13 ticks of 180) and at most a tick per cycle hold; E = 24 would hold ~23 %.
  EXPECT_GT(s.duty_cycle_pct, 85.0);
  EXPECT_NE(s.to_text().find("s of it with the horizon's tail"), std::string::npos);
  EXPECT_NE(s.to_text().find("schedule_tail  inference p90"), std::string::npos);
}

// An E the operator chose (--execute-steps) is kept: the same latency goes sync.
TEST(Auto, KeepsTheOperatorsExecuteStepsAndGoesSync) {
  FakePolicy policy(FakePolicyConfig{.latency_ns = 420 * MS});
  FakeArmSystem arm(arm_at_base());
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  RolloutConfig cfg = short_config(2.0);
  cfg.execute_steps = 24;
  Rollout r(policy, arm, *cams, cfg);
  auto rep = run_with(r);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  const Summary& s = rep->summary;
  EXPECT_EQ(s.final_mode, "sync");
  const WatchdogEvent* e = find_event(s, WatchdogEventKind::schedule_sync);
  ASSERT_NE(e, nullptr);
  EXPECT_NEAR(static_cast<double>(e->limit_ns) * 1e-6, 358.3, 0.1);
  EXPECT_EQ(find_event(s, WatchdogEventKind::schedule_tail), nullptr);
  EXPECT_EQ(s.tail_s, 0.0);
}

TEST(Auto, SwitchesToSyncAndBackWithHysteresis) {
  // E = 8 (0.27 s chunks): async budget (8·P − P − 50 ms)/2 = 91.7 ms, return threshold 0.8 × = 73.3 ms.
  FakePolicy policy(FakePolicyConfig{.latency_ns = 20 * MS});
  FakeArmSystem arm(arm_at_base());
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  RolloutConfig cfg = short_config(9.0);
  cfg.execute_steps = 8;
  cfg.inference.latency_window = 4;  // p90 of 4 = their maximum
  if (const char* dir = std::getenv("LEWAM_TEST_TELEMETRY")) cfg.telemetry_dir = std::string(dir) + "/auto_hysteresis";
  Rollout r(policy, arm, *cams, cfg);
  int64_t t_band = 0, t_fast = 0, t_start = mono_ns();
  uint64_t calls_band_start = 0, calls_band_end = 0;
  auto rep = run_with(r, [&] {
    sleep_until_ns(t_start + 1500 * MS);
    policy.set_latency(200 * MS);  // far above the budget: sync at its first sample
    sleep_until_ns(t_start + 3000 * MS);
    t_band = mono_ns();
    calls_band_start = policy.calls();
    policy.set_latency(82 * MS);   // inside the band: stays sync
    sleep_until_ns(t_start + 5500 * MS);
    calls_band_end = policy.calls();
    t_fast = mono_ns();
    policy.set_latency(20 * MS);   // below the return threshold: async again once the window has no slow sample
  });
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  const Summary& s = rep->summary;
  std::printf("%s", s.to_text().c_str());
  EXPECT_EQ(s.stop_reason, StopReason::duration_elapsed);
  ASSERT_EQ(s.mode_switches, 2u);
  const WatchdogEvent* to_sync = find_event(s, WatchdogEventKind::schedule_sync);
  const WatchdogEvent* to_async = find_event(s, WatchdogEventKind::schedule_async);
  ASSERT_NE(to_sync, nullptr);
  ASSERT_NE(to_async, nullptr);
  EXPECT_GT(to_sync->value_ns, to_sync->limit_ns);
  EXPECT_NEAR(static_cast<double>(to_sync->limit_ns) * 1e-6, 91.67, 0.05);
  EXPECT_LT(to_async->value_ns, to_async->limit_ns);
  EXPECT_NEAR(static_cast<double>(to_async->limit_ns) * 1e-6, 73.33, 0.05);
  // No switch back while the latency sat inside the band (several samples of it were measured).
  EXPECT_GT(to_async->t_ns, t_fast);
  EXPECT_LT(to_sync->t_ns, t_band);
  EXPECT_GE(calls_band_end - calls_band_start, 5u);  // > the 4-sample window: p90 was inside the band
  EXPECT_EQ(s.final_mode, "async");
  EXPECT_GT(s.sync_s, 2.0);
  EXPECT_GT(s.async_s, 2.0);
}

// ---- RTC ----

namespace {
struct JumpRun {
  double max_jump = 0, max_deviation = 0;
  uint64_t boundaries = 0, guided = 0;
};
JumpRun jump_run(ScheduleMode mode, bool rtc) {
  FakePolicyConfig pc;
  pc.latency_ns = 100 * MS;
  pc.amplitude = 0.02;
  pc.chunk_offset = 0.25;  // consecutive chunks disagree by 0.5 rad on every joint
  FakePolicy policy(pc);
  FakeArmSystem arm(arm_at_base());
  EXPECT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  RolloutConfig cfg = short_config(4.0);
  cfg.loop.schedule = mode;
  cfg.inference.rtc = rtc;
  if (const char* dir = std::getenv("LEWAM_TEST_TELEMETRY")) {  // keep the CSVs / plot for inspection
    cfg.telemetry_dir = std::string(dir) + "/" + to_string(mode) + (rtc ? "_rtc_on" : "_rtc_off");
  }
  Rollout r(policy, arm, *cams, cfg);
  auto rep = run_with(r);
  EXPECT_TRUE(rep.is_ok()) << rep.message();
  if (!rep) return {};
  std::printf("%s rtc %s: %s", to_string(mode), rtc ? "on" : "off", rep->summary.to_text().c_str());
  EXPECT_EQ(rep->summary.stop_reason, StopReason::duration_elapsed);
  EXPECT_EQ(policy.bad_guidance(), 0u);
  return {rep->summary.max_jump_rad, rep->summary.max_deviation_rad, rep->summary.boundaries,
          rep->summary.guided_chunks};
}
}  // namespace

TEST(Rtc, AsyncSwitchIsContinuousWithinTheRateLimitWithGuidance) {
  const JumpRun off = jump_run(ScheduleMode::async, false);
  const JumpRun on = jump_run(ScheduleMode::async, true);
  std::printf("async max jump: rtc off %.4f rad, rtc on %.4f rad\n", off.max_jump, on.max_jump);
  ASSERT_GE(off.boundaries, 5u);
  ASSERT_GE(on.boundaries, 5u);
  EXPECT_GT(off.max_jump, 0.4);
  EXPECT_LE(on.max_jump, 0.1);  // FakeArmSystem's per-tick step limit: the safety layer need not cut it
  EXPECT_GT(off.max_deviation, 0.4);
  EXPECT_LE(on.max_deviation, 0.1);
  EXPECT_GE(on.guided, on.boundaries);
  EXPECT_EQ(off.guided, 0u);
}

TEST(Rtc, SyncChunkStartsAtTheHeldPoseWithGuidance) {
  const JumpRun off = jump_run(ScheduleMode::sync, false);
  const JumpRun on = jump_run(ScheduleMode::sync, true);
  std::printf("sync max jump: rtc off %.4f rad, rtc on %.4f rad\n", off.max_jump, on.max_jump);
  ASSERT_GE(on.boundaries, 2u);
  EXPECT_GT(off.max_jump, 0.4);
  EXPECT_LE(on.max_jump, 0.01);
}
