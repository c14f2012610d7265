// Rollouts with the FakePolicy, the in-process FakeArmSystem and synthetic cameras: chunk switching, delay
// compensation, action modes, and every watchdog's reaction (measured from the injection on this thread).
#include <gtest/gtest.h>

#include <cmath>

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

void expect_held(const FakeArmSystem& arm) {
  EXPECT_FALSE(arm.streaming());
  EXPECT_GT(arm.hold_ns(), 0);
}
}  // namespace

TEST(Rollout, RunsChunksBackToBackAndEndsAtTheDuration) {
  FakePolicy policy(FakePolicyConfig{.latency_ns = 150 * MS});
  FakeArmSystem arm(arm_at_base());
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  RolloutConfig cfg = short_config(2.5);
  cfg.stop_mode = hal::StopMode::rest;
  Rollout r(policy, arm, *cams, cfg);
  auto rep = run_with(r);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  const Summary& s = rep->summary;
  std::printf("%s", s.to_text().c_str());
  EXPECT_EQ(s.stop_reason, StopReason::duration_elapsed);
  EXPECT_GE(s.chunks_used, 3u);
  // 150 ms latency = 4.5 ticks: each chunk's first ~4-5 actions are in the past when it lands.
  EXPECT_GE(s.actions_skipped, 3u * s.chunks_used - 3);
  EXPECT_GT(s.actions_executed, 50u);
  // Once the first chunk is there the queue never runs dry (requests are made lead-time early).
  EXPECT_LE(s.hold_ticks, 12u);
  EXPECT_EQ(s.safety_non_finite, 0u);
  EXPECT_FALSE(arm.out_of_limits_seen());
  EXPECT_EQ(arm.shutdown_mode(), static_cast<int>(hal::StopMode::rest));
  expect_held(arm);
  EXPECT_NEAR(s.stop_after_start_s, 2.5, 0.034);
}

TEST(Rollout, DeltaActionsAreRelativeToTheObservedState) {
  FakePolicyConfig pc;
  pc.mode = ActionMode::delta_joints;
  pc.latency_ns = 60 * MS;
  pc.amplitude = 0.0;  // zero deltas: the target must stay at the measured pose
  FakePolicy policy(pc);
  FakeArmConfig ac = arm_at_base();
  ac.initial[0] = 0.7;
  FakeArmSystem arm(ac);
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  Rollout r(policy, arm, *cams, short_config(1.2));
  auto rep = run_with(r);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  EXPECT_GE(rep->summary.chunks_used, 2u);
  hal::DualVector last = arm.last_command();
  EXPECT_NEAR(last[0], 0.7, 1e-6);
  EXPECT_NEAR(last[1], 1.0, 1e-6);
}

TEST(Rollout, NonFiniteChunksAreRejectedAndTheArmHolds) {
  FakePolicy policy(FakePolicyConfig{.latency_ns = 60 * MS});
  policy.nan_after(0);
  FakeArmSystem arm(arm_at_base());
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  RolloutConfig cfg = short_config(1.0);
  cfg.screen_chunks = false;  // the tick-level rejection behind the screening (test_monitor.cpp has the screening)
  Rollout r(policy, arm, *cams, cfg);
  auto rep = run_with(r);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  EXPECT_GT(rep->summary.safety_non_finite, 10u);
  EXPECT_EQ(arm.rejected(), 0u);  // nothing non-finite reached the arm
  EXPECT_NEAR(arm.last_command()[1], 1.0, 1e-9);
}

TEST(Rollout, RolloutCapEndsWithinOneTickWithBothArmsHolding) {
  FakePolicy policy(FakePolicyConfig{.latency_ns = 80 * MS});
  FakeArmSystem arm(arm_at_base());
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  RolloutConfig cfg = short_config(0);
  cfg.watchdog.rollout_cap_ns = 1500 * MS;
  Rollout r(policy, arm, *cams, cfg);
  auto rep = run_with(r);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  const WatchdogEvent& e = rep->loop.stop_event;
  EXPECT_EQ(e.reason, StopReason::rollout_cap);
  const double over_ms = static_cast<double>(e.t_ns - e.reference_ns) * 1e-6;
  std::printf("rollout cap: stop %.3f ms after the cap\n", over_ms);
  EXPECT_GE(over_ms, 0.0);
  EXPECT_LT(e.t_ns - e.reference_ns, kTick);
  expect_held(arm);
  EXPECT_LT(arm.hold_ns() - e.reference_ns, kTick + 5 * MS);
}

TEST(Rollout, FeedbackSilenceHoldsAndStops) {
  FakePolicy policy(FakePolicyConfig{.latency_ns = 80 * MS});
  FakeArmSystem arm(arm_at_base());
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  RolloutConfig cfg = short_config(5);
  cfg.watchdog.feedback_stale_ns = 150 * MS;
  Rollout r(policy, arm, *cams, cfg);
  int64_t t_inj = 0;
  auto rep = run_with(r, [&] {
    sleep_until_ns(mono_ns() + 800 * MS);
    t_inj = mono_ns();
    arm.inject_silence(true);
  });
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  EXPECT_EQ(rep->loop.reason, StopReason::feedback_stale);
  const double react_ms = static_cast<double>(arm.hold_ns() - t_inj) * 1e-6;
  std::printf("feedback silence: hold %.1f ms after injection (bound 150 ms + 1 tick)\n", react_ms);
  EXPECT_LT(arm.hold_ns() - t_inj, 150 * MS + kTick + 10 * MS);
  EXPECT_EQ(arm.shutdown_mode(), static_cast<int>(hal::StopMode::hold));
  expect_held(arm);
}

TEST(Rollout, ArmFaultHoldsAndStopsWithinATick) {
  FakePolicy policy(FakePolicyConfig{.latency_ns = 80 * MS});
  FakeArmSystem arm(arm_at_base());
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  RolloutConfig cfg = short_config(5);
  cfg.stop_mode = hal::StopMode::rest;  // an arm stop overrides it with hold
  Rollout r(policy, arm, *cams, cfg);
  int64_t t_inj = 0;
  auto rep = run_with(r, [&] {
    sleep_until_ns(mono_ns() + 800 * MS);
    t_inj = mono_ns();
    arm.inject_fault(hal::Side::right, hal::FaultCause::arm_status);
  });
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  EXPECT_EQ(rep->loop.reason, StopReason::arm_fault);
  EXPECT_EQ(rep->loop.stop_event.arm, 1);
  std::printf("arm fault: hold %.1f ms after injection (bound 1 tick)\n", static_cast<double>(arm.hold_ns() - t_inj) * 1e-6);
  EXPECT_LT(arm.hold_ns() - t_inj, kTick + 10 * MS);
  EXPECT_EQ(arm.shutdown_mode(), static_cast<int>(hal::StopMode::hold));
}

TEST(Rollout, StalledInferenceHoldsWhenTheQueueDrainsThenStops) {
  FakePolicy policy(FakePolicyConfig{.latency_ns = 80 * MS});
  policy.stall_after(3);
  FakeArmSystem arm(arm_at_base());
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  RolloutConfig cfg = short_config(10);
  cfg.worker_join_timeout_ns = 100 * MS;
  auto r = std::make_unique<Rollout>(policy, arm, *cams, cfg);
  auto rep = run_with(*r);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  EXPECT_EQ(rep->loop.reason, StopReason::inference_overdue);
  EXPECT_TRUE(rep->inference_thread_stuck);
  const WatchdogEvent* hold = find_event(rep->summary, WatchdogEventKind::inference_hold);
  ASSERT_NE(hold, nullptr);
  const WatchdogEvent& stop = rep->loop.stop_event;
  const double hold_to_stop = static_cast<double>(stop.t_ns - stop.reference_ns) * 1e-6;
  std::printf("stalled inference: queue empty -> stop %.1f ms (bound 500 ms + 1 tick)\n", hold_to_stop);
  EXPECT_GE(stop.t_ns - stop.reference_ns, 500 * MS);
  EXPECT_LT(stop.t_ns - stop.reference_ns, 500 * MS + kTick + 5 * MS);
  expect_held(arm);
  policy.release();
  r.reset();  // joins the inference thread
}

TEST(Rollout, DeadCameraStopsInferenceThenHolds) {
  FakePolicy policy(FakePolicyConfig{.latency_ns = 80 * MS});
  FakeArmSystem arm(arm_at_base());
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  Rollout r(policy, arm, *cams, short_config(10));
  int64_t t_inj = 0;
  auto rep = run_with(r, [&] {
    sleep_until_ns(mono_ns() + 800 * MS);
    t_inj = mono_ns();
    cams->inject_stall(1, true);
  });
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  EXPECT_EQ(rep->loop.reason, StopReason::camera_stale) << rep->summary.to_text();
  const WatchdogEvent* ev = find_event(rep->summary, WatchdogEventKind::camera_stale);
  ASSERT_NE(ev, nullptr);
  const double react = static_cast<double>(ev->t_ns - t_inj) * 1e-6;
  std::printf("dead camera: stale detected %.1f ms after injection (bound 300 ms + 1 frame + 1 tick)\n", react);
  EXPECT_LT(ev->t_ns - t_inj, 300 * MS + 2 * kTick + 10 * MS);
  expect_held(arm);
}

TEST(Rollout, OperatorStopFlagStopsWithinATick) {
  FakePolicy policy(FakePolicyConfig{.latency_ns = 80 * MS});
  FakeArmSystem arm(arm_at_base());
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  std::atomic<bool> flag{false};
  std::atomic<int64_t> flag_ns{0};
  RolloutConfig cfg = short_config(10);
  cfg.loop.operator_stop = &flag;
  cfg.loop.operator_stop_ns = &flag_ns;
  cfg.stop_mode = hal::StopMode::rest;
  Rollout r(policy, arm, *cams, cfg);
  auto rep = run_with(r, [&] {
    sleep_until_ns(mono_ns() + 700 * MS);
    flag_ns.store(mono_ns());
    flag.store(true);
  });
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  EXPECT_EQ(rep->loop.reason, StopReason::operator_stop);
  EXPECT_LT(arm.hold_ns() - flag_ns.load(), kTick + 10 * MS);
  EXPECT_EQ(arm.shutdown_mode(), static_cast<int>(hal::StopMode::rest));
}

TEST(Rollout, StartUpErrorsNameTheProblem) {
  FakePolicy policy(FakePolicyConfig{.horizon = 32});
  FakeArmSystem arm(arm_at_base());
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  RolloutConfig cfg = short_config(1);
  cfg.execute_steps = 40;
  Rollout r(policy, arm, *cams, cfg);
  auto rep = r.run();
  ASSERT_FALSE(rep.is_ok());
  EXPECT_NE(rep.message().find("execute_steps 40"), std::string::npos) << rep.message();
  cfg.execute_steps = 0;
  cfg.task_id = 77;
  Rollout r2(policy, arm, *cams, cfg);
  auto rep2 = r2.run();
  ASSERT_FALSE(rep2.is_ok());
  EXPECT_NE(rep2.message().find("task 77"), std::string::npos) << rep2.message();
}

TEST(Cameras, GeometryMismatchIsAStartUpError) {
  std::array<CameraSpec, 3> specs;
  specs[2].width = 640;
  specs[2].height = 480;
  auto rig = CameraRig::open(specs);
  ASSERT_FALSE(rig.is_ok());
  EXPECT_NE(rig.message().find("camera right"), std::string::npos) << rig.message();
  std::array<CameraSpec, 3> sq;
  for (auto& s : sq) s.width = s.height = 256;
  auto rig2 = CameraRig::open(sq);
  ASSERT_FALSE(rig2.is_ok());
  EXPECT_NE(rig2.message().find("4:3"), std::string::npos) << rig2.message();
  std::array<CameraSpec, 3> missing;
  missing[0].source = "/nonexistent/video.mp4";
  auto rig3 = CameraRig::open(missing);
  ASSERT_FALSE(rig3.is_ok());
  EXPECT_NE(rig3.message().find("camera head"), std::string::npos) << rig3.message();
}

TEST(InferenceWorker, ARequestRightAfterStartIsNotLost) {
  // Regression: the worker once sampled the request counter on its own thread, so a request made while the
  // thread was still starting was taken for one already handled and never answered.
  FakePolicy policy(FakePolicyConfig{.latency_ns = 1 * MS});
  FakeArmSystem arm(arm_at_base());
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  for (int i = 0; i < 20; ++i) {
    ChunkChannel ch;
    InferenceWorker w(policy, arm, *cams, ch, nullptr, InferenceConfig{});
    ASSERT_TRUE(w.start().is_ok());
    const uint32_t req = ch.request(mono_ns());
    const int64_t deadline = mono_ns() + 2'000'000'000;
    bool got = false;
    while (!got && mono_ns() < deadline) {
      if (ch.mailbox.update()) got = ch.mailbox.read_buffer().request == req;
      sleep_until_ns(mono_ns() + 200'000);
    }
    EXPECT_TRUE(got) << "iteration " << i;
    EXPECT_TRUE(w.stop());
  }
}

TEST(Rollout, HalRefusingCommandsWithoutAFaultStops) {
  FakePolicy policy(FakePolicyConfig{.latency_ns = 60 * MS});
  FakeArmSystem arm(arm_at_base());
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  Rollout r(policy, arm, *cams, short_config(10));
  int64_t t_inj = 0;
  auto rep = run_with(r, [&] {
    sleep_until_ns(mono_ns() + 700 * MS);
    t_inj = mono_ns();
    arm.inject_refuse(true);  // command() returns `holding`, no fault reported
  });
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  EXPECT_EQ(rep->loop.reason, StopReason::arm_not_running);
  EXPECT_EQ(rep->shutdown_mode, hal::StopMode::hold);
  const int64_t react = rep->loop.stop_event.t_ns - t_inj;
  std::printf("HAL refusing: stop %.1f ms after the first refusal (bound 3 ticks + 1)\n", static_cast<double>(react) * 1e-6);
  EXPECT_LT(react, 4 * kTick + 10 * MS);
}
