// Scheduling modes and RTC guidance targets (schedule.h), and the watchdog's sync-wait rule, without threads.
#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <cmath>

#include "lewam/control/schedule.h"
#include "lewam/control/watchdog.h"

using namespace lewam;
using namespace lewam::control;

namespace {
constexpr int64_t MS = 1'000'000;
constexpr int64_t P = 33'333'333;

Chunk ramp_chunk(ActionMode mode, int64_t t_obs, double step) {
  Chunk c;
  c.id = 7;
  c.horizon = 32;
  c.execute_steps = 24;
  c.mode = mode;
  c.t_obs_ns = t_obs;
  for (int i = 0; i < 14; ++i) c.obs_state[static_cast<size_t>(i)] = 0.1 * i;
  for (int k = 0; k < 32; ++k) {
    for (int i = 0; i < 14; ++i) c.actions[static_cast<size_t>(k * 14 + i)] = static_cast<float>(step * k + 0.01 * i);
  }
  return c;
}
}  // namespace

TEST(Schedule, AsyncBudgetIsDerivedFromTheChunkLength) {
  // (E·P − P − m) / 2: E = 24 at 30 Hz with the 50 ms lead margin → 358.3 ms.
  EXPECT_NEAR(static_cast<double>(async_latency_budget_ns(24, P, 50 * MS)) * 1e-6, 358.33, 0.01);
  EXPECT_NEAR(static_cast<double>(async_latency_budget_ns(32, P, 50 * MS)) * 1e-6, 491.67, 0.01);
  // The full-size model's ~1.33 s is far above it; the demo model's ~7 ms far below.
  EXPECT_GT(1330 * MS, async_latency_budget_ns(24, P, 50 * MS));
  EXPECT_LT(7 * MS, async_latency_budget_ns(24, P, 50 * MS));
  EXPECT_LE(async_latency_budget_ns(1, P, 50 * MS), 0);
}

TEST(Schedule, AutoSwitchesWithHysteresis) {
  using Sw = AutoSchedule::Switch;
  AutoSchedule a;
  a.hysteresis = 0.8;
  const int64_t budget = 100 * MS;
  EXPECT_EQ(a.update(0, budget), Sw::none);         // not measured: no decision
  EXPECT_EQ(a.update(90 * MS, budget), Sw::none);   // below the budget: async
  EXPECT_EQ(a.update(100 * MS, budget), Sw::none);  // at the budget: still async
  EXPECT_EQ(a.update(101 * MS, budget), Sw::to_sync);
  EXPECT_EQ(a.current, ScheduleMode::sync);
  // Inside the band (80..100 ms) nothing changes, in either direction.
  for (int64_t l : {99, 85, 81, 80, 95}) EXPECT_EQ(a.update(l * MS, budget), Sw::none) << l;
  EXPECT_EQ(a.current, ScheduleMode::sync);
  EXPECT_EQ(a.update(79 * MS, budget), Sw::to_async);
  EXPECT_EQ(a.current, ScheduleMode::async);
  for (int64_t l : {81, 99, 100}) EXPECT_EQ(a.update(l * MS, budget), Sw::none) << l;
  EXPECT_EQ(a.return_threshold_ns(budget), 80 * MS);
  EXPECT_FALSE(a.tail);  // no tail budget given: never
}

TEST(Schedule, TailBudgetIsWhereAsyncWithTheTailMovesAsMuchAsSync) {
  // H = 32, E = 24 at 30 Hz: x² + 17·P·x − 800·P² = 0 → x = 701.1 ms, L = x − P = 667.8 ms.
  const int64_t l = tail_latency_budget_ns(32, 24, P);
  EXPECT_NEAR(static_cast<double>(l) * 1e-6, 667.8, 0.1);
  // There the two motion shares are equal (52 %); below it the tail's is larger, above it sync's.
  auto tail_duty = [](double lat) { return (32.0 * P - lat - P) / (lat + P); };
  auto sync_duty = [](double lat) { return 24.0 * P / (24.0 * P + P + lat + P); };
  EXPECT_NEAR(tail_duty(static_cast<double>(l)), sync_duty(static_cast<double>(l)), 1e-6);
  EXPECT_NEAR(tail_duty(static_cast<double>(l)), 0.52, 0.01);
  EXPECT_GT(tail_duty(500e6), sync_duty(500e6));
  EXPECT_NEAR(tail_duty(500e6), 1.0, 0.01);   // (whole ticks per cycle make it 15 of 16 on the machine)
  EXPECT_NEAR(sync_duty(500e6), 0.586, 0.01);
  EXPECT_LT(tail_duty(800e6), sync_duty(800e6));
  EXPECT_GT(l, async_latency_budget_ns(24, P, 50 * MS));
  // No tail to use: E = H, or E > H, or no E.
  EXPECT_EQ(tail_latency_budget_ns(32, 32, P), 0);
  EXPECT_EQ(tail_latency_budget_ns(24, 32, P), 0);
  EXPECT_EQ(tail_latency_budget_ns(32, 0, P), 0);
}

TEST(Schedule, AutoUsesTheHorizonsTailBetweenTheTwoBudgets) {
  using Sw = AutoSchedule::Switch;
  AutoSchedule a;
  a.hysteresis = 0.8;
  const int64_t budget = 100 * MS, tail = 200 * MS;  // return thresholds 80 and 160 ms
  EXPECT_EQ(a.update(150 * MS, budget, tail), Sw::to_tail);
  EXPECT_TRUE(a.tail);
  EXPECT_EQ(a.current, ScheduleMode::async);
  for (int64_t l : {200, 110, 81}) EXPECT_EQ(a.update(l * MS, budget, tail), Sw::none) << l;
  EXPECT_EQ(a.update(201 * MS, budget, tail), Sw::to_sync);
  EXPECT_FALSE(a.tail);
  EXPECT_EQ(a.current, ScheduleMode::sync);
  for (int64_t l : {199, 160}) EXPECT_EQ(a.update(l * MS, budget, tail), Sw::none) << l;
  EXPECT_EQ(a.update(159 * MS, budget, tail), Sw::to_tail);  // below the tail's return threshold
  EXPECT_EQ(a.update(79 * MS, budget, tail), Sw::to_async);  // below the plain budget's
  EXPECT_FALSE(a.tail);
  // From async straight to sync when the latency is past the tail budget too.
  EXPECT_EQ(a.update(250 * MS, budget, tail), Sw::to_sync);
  // From sync straight to plain async when fast enough for it.
  EXPECT_EQ(a.update(50 * MS, budget, tail), Sw::to_async);
  // A tail budget not above the plain one (E = H, or the operator's E): plain async ⇄ sync.
  AutoSchedule b;
  EXPECT_EQ(b.update(150 * MS, budget, 90 * MS), Sw::to_sync);
  EXPECT_EQ(b.update(70 * MS, budget, 90 * MS), Sw::to_async);
}

TEST(Schedule, TicksStartMidwayInTheLargestGapBetweenCameraFrames) {
  const int64_t t = 1'000'000 * MS;  // a multiple of nothing in particular
  // Three cameras started together (phases 2.0, 2.3, 2.6 ms): the ticks go half a period away, at 2.3 + P/2.
  const int64_t near[3] = {t + 2'000'000 + 7 * P, t + 2'300'000 + 3 * P, t + 2'600'000};
  const int64_t earliest = t + 5 * P;
  const int64_t s = camera_aligned_start_ns(earliest, near, 3, P);
  EXPECT_GE(s, earliest);
  EXPECT_LT(s, earliest + P);
  int64_t best = P;  // the start's distance from the nearest camera phase, on the circle
  for (int64_t st : near) {
    const int64_t d = ((s - st) % P + P) % P;
    best = std::min({best, d, P - d});
  }
  EXPECT_GT(best, P / 2 - 400'000);  // 3 frames within 0.6 ms: every one ~P/2 from the tick
  // Two opposed cameras: the tick lands a quarter period from each.
  const int64_t opposed[2] = {t, t + P / 2};
  const int64_t s2 = camera_aligned_start_ns(earliest, opposed, 2, P);
  const int64_t d2 = ((s2 - t) % P + P) % P;
  EXPECT_NEAR(static_cast<double>(std::min(d2, P - d2)), P / 4.0, 2.0);
  // No stamp yet, or no period: the earliest time unchanged.
  const int64_t none[3] = {0, 0, 0};
  EXPECT_EQ(camera_aligned_start_ns(earliest, none, 3, P), earliest);
  EXPECT_EQ(camera_aligned_start_ns(earliest, near, 3, 0), earliest);
  EXPECT_EQ(camera_aligned_start_ns(earliest, nullptr, 3, P), earliest);
}

TEST(Schedule, ParseAndNames) {
  ScheduleMode m{};
  EXPECT_TRUE(parse_schedule("async", m));
  EXPECT_EQ(m, ScheduleMode::async);
  EXPECT_TRUE(parse_schedule("sync", m));
  EXPECT_EQ(m, ScheduleMode::sync);
  EXPECT_TRUE(parse_schedule("auto", m));
  EXPECT_EQ(m, ScheduleMode::automatic);
  EXPECT_FALSE(parse_schedule("Auto", m));
  EXPECT_FALSE(parse_schedule("", m));
  EXPECT_STREQ(to_string(ScheduleMode::automatic), "auto");
}

TEST(Rtc, TargetToActionInvertsActionToTarget) {
  for (ActionMode mode : {ActionMode::absolute_joints, ActionMode::delta_joints}) {
    Chunk c = ramp_chunk(mode, 0, 0.02);
    const hal::DualVector t = action_to_target(c, 5, 0.5);
    float a[14];
    target_to_action(t, c.obs_state, mode, 0.5, a);
    for (int i = 0; i < 14; ++i) EXPECT_NEAR(a[i], c.action(5)[i], 1e-6) << i;
  }
}

TEST(Rtc, AsyncTargetIsTheOldPlanShiftedIntoTheNewFrame) {
  const int64_t t0 = 10'000 * MS;
  Chunk old = ramp_chunk(ActionMode::absolute_joints, t0, 0.02);
  // New observation 5 periods after the old chunk's action 0: new row k = old action 5 + k.
  std::array<float, kMaxHorizon * 14> target{};
  hal::DualVector new_obs{};
  GuidanceRows g = build_async_guidance(old, t0, t0 + 5 * P, new_obs, ActionMode::absolute_joints, 1.0, P, 4, 32,
                                        target.data());
  EXPECT_EQ(g.rows, 32 - 5);  // the rest of the old chunk, its unexecuted tail (24..31) included
  EXPECT_EQ(g.delay, 4);
  for (int k = 0; k < g.rows; ++k) {
    for (int i = 0; i < 14; ++i) EXPECT_NEAR(target[static_cast<size_t>(k * 14 + i)], old.action(5 + k)[i], 1e-6);
  }
  // Sub-period offsets round to the nearest action (t_obs_new = t0 + 5.4 P → row 0 = action 5).
  g = build_async_guidance(old, t0, t0 + 5 * P + 4 * P / 10, new_obs, ActionMode::absolute_joints, 1.0, P, 4, 32,
                           target.data());
  EXPECT_NEAR(target[0], old.action(5)[0], 1e-6);
  // A sync chunk's time base is its arrival, not its t_obs: the caller passes it as old_t0.
  g = build_async_guidance(old, t0 + 2 * P, t0 + 5 * P, new_obs, ActionMode::absolute_joints, 1.0, P, 4, 32,
                           target.data());
  EXPECT_EQ(g.rows, 32 - 3);
  EXPECT_NEAR(target[0], old.action(3)[0], 1e-6);
  // Bounded by the new horizon.
  g = build_async_guidance(old, t0, t0, new_obs, ActionMode::absolute_joints, 1.0, P, 2, 16, target.data());
  EXPECT_EQ(g.rows, 16);
}

TEST(Rtc, DelayBeyondTheOldPlanHoldsItsLastAction) {
  const int64_t t0 = 10'000 * MS;
  Chunk old = ramp_chunk(ActionMode::absolute_joints, t0, 0.02);
  std::array<float, kMaxHorizon * 14> target{};
  // Observed 20 periods in, predicted delay 8 rows: rows 0..3 = old actions 20..23, rows 4..7 = the hold at 23.
  GuidanceRows g = build_async_guidance(old, t0, t0 + 20 * P, hal::DualVector{}, ActionMode::absolute_joints, 1.0, P,
                                        8, 32, target.data());
  EXPECT_EQ(g.rows, 8);
  EXPECT_EQ(g.delay, 8);
  for (int k = 0; k < 8; ++k) EXPECT_NEAR(target[static_cast<size_t>(k * 14)], old.action(std::min(20 + k, 23))[0], 1e-6);
  // Already run out at the new observation and no delay: the arms hold, nothing of the plan to guide toward.
  g = build_async_guidance(old, t0, t0 + 30 * P, hal::DualVector{}, ActionMode::absolute_joints, 1.0, P, 0, 32,
                           target.data());
  EXPECT_EQ(g.rows, 0);
  // Still executing when the new chunk takes over (row 3): rows past execute_steps follow the old chunk's tail.
  g = build_async_guidance(old, t0, t0 + 20 * P, hal::DualVector{}, ActionMode::absolute_joints, 1.0, P, 3, 32,
                           target.data());
  EXPECT_EQ(g.rows, 12);  // old actions 20..31
  EXPECT_EQ(g.delay, 3);
  EXPECT_NEAR(target[static_cast<size_t>(11 * 14)], old.action(31)[0], 1e-6);
}

TEST(Rtc, DeltaTargetsAreReBasedOnTheNewObservation) {
  const int64_t t0 = 10'000 * MS;
  const double gs = 0.5;
  Chunk old = ramp_chunk(ActionMode::delta_joints, t0, 0.02);
  hal::DualVector new_obs = old.obs_state;
  for (auto& v : new_obs) v += 0.3;  // the arms moved 0.3 (rad / m) since the old observation
  std::array<float, kMaxHorizon * 14> target{};
  GuidanceRows g = build_async_guidance(old, t0, t0 + 6 * P, new_obs, ActionMode::delta_joints, gs, P, 3, 32,
                                        target.data());
  ASSERT_GT(g.rows, 0);
  for (int k = 0; k < g.rows; ++k) {
    for (int i = 0; i < 14; ++i) {
      const bool grip = i % 7 == 6;
      // joints: old_delta + old_obs − new_obs; grippers: the same in metres, divided by the gripper scale.
      const double expect = old.action(6 + k)[i] + (grip ? -0.3 / gs : -0.3);
      EXPECT_NEAR(target[static_cast<size_t>(k * 14 + i)], expect, 1e-5) << k << "," << i;
    }
  }
  // The same SI target results from the new chunk's convention.
  Chunk probe = old;
  probe.obs_state = new_obs;
  std::copy(target.begin(), target.begin() + 14, probe.actions.begin());
  const hal::DualVector via_new = action_to_target(probe, 0, gs), via_old = action_to_target(old, 6, gs);
  for (int i = 0; i < 14; ++i) EXPECT_NEAR(via_new[static_cast<size_t>(i)], via_old[static_cast<size_t>(i)], 1e-5);
}

TEST(Rtc, SyncGuidesOnlyActionZeroTowardTheHeldPose) {
  hal::DualVector held{}, obs{};
  for (int i = 0; i < 14; ++i) {
    held[static_cast<size_t>(i)] = 0.2 + 0.01 * i;
    obs[static_cast<size_t>(i)] = 0.19 + 0.01 * i;
  }
  std::array<float, kMaxHorizon * 14> target{};
  GuidanceRows g = build_hold_guidance(held, obs, ActionMode::absolute_joints, 2.0, target.data());
  EXPECT_EQ(g.rows, 1);
  EXPECT_EQ(g.delay, 1);
  EXPECT_NEAR(target[0], 0.2, 1e-6);
  EXPECT_NEAR(target[6], (0.2 + 0.06) / 2.0, 1e-6);  // gripper in action units
  g = build_hold_guidance(held, obs, ActionMode::delta_joints, 2.0, target.data());
  EXPECT_NEAR(target[0], 0.01, 1e-6);
  EXPECT_NEAR(target[6], 0.01 / 2.0, 1e-6);
}

TEST(Rtc, PredictedDelayCoversTheP90Latency) {
  const int64_t t_obs = 1000 * MS;
  // Inference starts 10 ms after the observation, p90 100 ms: ready at +110 ms = 3.3 periods → row 3 is the last
  // one due before, the first executed one is at most row 4.
  EXPECT_EQ(predicted_delay_rows(t_obs, t_obs + 10 * MS, 100 * MS, P), 4);
  EXPECT_EQ(predicted_delay_rows(t_obs, t_obs, 0, P), 1);
  EXPECT_EQ(predicted_delay_rows(t_obs, t_obs, 100'000 * MS, P), kMaxHorizon);
  EXPECT_EQ(predicted_delay_rows(t_obs, t_obs + 10 * MS, 100 * MS, P, 1), 5);  // one row of margin
}

TEST(Rtc, JointJumpIgnoresGrippers) {
  hal::DualVector a{}, b{};
  b[6] = 0.05;   // left gripper (m)
  b[13] = 0.07;  // right gripper (m)
  EXPECT_EQ(joint_jump(a, b), 0.0);
  b[8] = -0.2;
  EXPECT_NEAR(joint_jump(a, b), 0.2, 1e-12);
}

// ---- the watchdog's sync-wait rule ----

namespace {
constexpr int64_t T0 = 1'000'000 * MS;
WatchdogInputs holding(int64_t now, int64_t since) {
  WatchdogInputs in;
  in.now_ns = now;
  in.have_action = false;
  in.any_chunk = true;
  in.state_read = true;
  in.feedback_stamp_ns = {now - 3 * MS, now - 2 * MS};
  in.camera_oldest_stamp_ns = now - 20 * MS;
  in.sync_wait = true;
  in.sync_wait_since_ns = since;
  return in;
}
WatchdogConfig wcfg() {
  WatchdogConfig c;
  c.rollout_cap_ns = 60'000 * MS;
  c.inference_stop_after_ns = 500 * MS;
  c.feedback_stale_ns = 100 * MS;
  c.camera_stale_ns = 300 * MS;
  c.sync_wait_p90_factor = 2.0;
  return c;
}
}  // namespace

TEST(WatchdogSync, ASlowButHealthyInferenceIsNoStop) {
  Watchdog w(wcfg());
  w.start(T0);
  EXPECT_EQ(w.sync_wait_limit_ns(800 * MS), 1600 * MS);  // 2 × p90 beyond the inference timeout
  EXPECT_EQ(w.sync_wait_limit_ns(100 * MS), 500 * MS);   // never below the inference timeout
  EXPECT_EQ(w.sync_wait_limit_ns(0), 500 * MS);
  // Settling (since = 0) for 300 ms, then waiting 1.5 s for an 800 ms-p90 inference: hold throughout, no event.
  int64_t t = T0;
  for (; t < T0 + 300 * MS; t += P) {
    WatchdogInputs in = holding(t, 0);
    in.latency_p90_ns = 800 * MS;
    WatchdogResult r = w.evaluate(in);
    ASSERT_EQ(r.verdict, Verdict::hold);
    ASSERT_EQ(r.num_events, 0);
  }
  const int64_t due = t;
  for (; t < due + 1590 * MS; t += P) {
    WatchdogInputs in = holding(t, due);
    in.latency_p90_ns = 800 * MS;
    WatchdogResult r = w.evaluate(in);
    ASSERT_EQ(r.verdict, Verdict::hold) << (t - due) / MS;
    ASSERT_EQ(r.num_events, 0);
  }
}

TEST(WatchdogSync, AStalledInferenceStopsAtTheBound) {
  Watchdog w(wcfg());
  w.start(T0);
  const int64_t due = T0 + 200 * MS;
  int64_t t = due;
  WatchdogResult r;
  for (; t < due + 5000 * MS; t += P) {
    WatchdogInputs in = holding(t, due);
    in.latency_p90_ns = 400 * MS;  // bound: max(500 ms, 800 ms)
    r = w.evaluate(in);
    if (r.verdict == Verdict::stop) break;
  }
  ASSERT_EQ(r.verdict, Verdict::stop);
  EXPECT_EQ(r.reason, StopReason::inference_overdue);
  EXPECT_GE(t - due, 800 * MS);
  EXPECT_LT(t - due, 800 * MS + P);
  EXPECT_EQ(r.reference_ns, due);
  ASSERT_EQ(r.num_events, 1);
  EXPECT_EQ(r.events[0].limit_ns, 800 * MS);
  EXPECT_GE(r.events[0].value_ns, 800 * MS);
}

TEST(WatchdogSync, StaleCamerasNameTheCause) {
  Watchdog w(wcfg());
  w.start(T0);
  const int64_t due = T0;
  WatchdogResult r;
  int64_t t = due;
  for (; t < due + 3000 * MS; t += P) {
    WatchdogInputs in = holding(t, due);
    in.camera_oldest_stamp_ns = T0 - 400 * MS;  // stale from the start
    r = w.evaluate(in);
    if (r.verdict == Verdict::stop) break;
  }
  EXPECT_EQ(r.reason, StopReason::camera_stale);
  EXPECT_GE(t - due, 500 * MS);
}

TEST(WatchdogSync, OtherWatchdogsActAsToday) {
  Watchdog w(wcfg());
  w.start(T0);
  WatchdogInputs in = holding(T0 + 100 * MS, T0);
  in.feedback_stamp_ns = {T0 - 200 * MS, T0};
  WatchdogResult r = w.evaluate(in);
  EXPECT_EQ(r.verdict, Verdict::stop);
  EXPECT_EQ(r.reason, StopReason::feedback_stale);
  Watchdog w2(wcfg());
  w2.start(T0);
  in = holding(T0 + 100 * MS, T0);
  in.operator_stop = true;
  EXPECT_EQ(w2.evaluate(in).reason, StopReason::operator_stop);
}

TEST(WatchdogSync, AnAsyncQueueEmptyHoldStillStopsAtTheInferenceTimeout) {
  Watchdog w(wcfg());
  w.start(T0);
  WatchdogResult r;
  int64_t t = T0;
  for (; t < T0 + 3000 * MS; t += P) {
    WatchdogInputs in = holding(t, 0);
    in.sync_wait = false;
    in.latency_p90_ns = 5000 * MS;  // no effect outside a sync wait
    r = w.evaluate(in);
    if (r.verdict == Verdict::stop) break;
  }
  EXPECT_EQ(r.reason, StopReason::inference_overdue);
  EXPECT_LT(t - T0, 500 * MS + P);
}
