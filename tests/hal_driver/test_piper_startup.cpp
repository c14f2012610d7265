// Start-up (docs/hal.md §2.1) and shutdown (docs/hal.md §4) sequences of PiperArm against the simulated arm.
#include <gtest/gtest.h>

#include "sim_fixture.h"

namespace lewam::hal::test {
namespace {

TEST(PiperStartup, NormalStartSeedsMeasuredPoseAndStreams) {
  FakePiperConfig fc;
  fc.initial_q = {0.1, 0.5, -0.4, 0.2, -0.1, 0.3};
  fc.initial_gripper_m = 0.02;
  SimArm s(fast_config(), fc);
  const int64_t t0 = monotonic_ns();
  Status st = s.arm->start();
  const double ms = (monotonic_ns() - t0) / 1e6;
  ASSERT_TRUE(st) << st.message();
  std::printf("[measured] PiperArm start-up (listen, status, query, enable, gripper, mode): %.1f ms\n", ms);
  EXPECT_TRUE(s.arm->running());
  FakePiperSnapshot snap = s.fake->snapshot();
  EXPECT_EQ(snap.enabled_mask, 0x3F);
  EXPECT_TRUE(snap.gripper_enabled);
  EXPECT_EQ(snap.control_mode, piper::ControlMode::can_command);
  EXPECT_EQ(snap.move_mode, piper::MoveMode::j);
  // Nothing was commanded before command(): no joint targets sent yet.
  EXPECT_EQ(snap.rx_joint_frames, 0u);
  // The gripper was enabled at its measured stroke, not at 0.
  EXPECT_NEAR(snap.gripper_target_m, 0.02, 1e-5);
  ArmDiagnostics d = s.arm->diagnostics();
  EXPECT_EQ(d.firmware, "S-V1.8-2");
  EXPECT_TRUE(d.gripper_fitted);
  // First command = the measured pose: the arm does not move.
  ArmVector seed = measured(*s.arm);
  EXPECT_EQ(s.arm->command(seed), CommandResult::sent);
  EXPECT_TRUE(s.drain());
  snap = s.fake->snapshot();
  EXPECT_EQ(snap.rx_target_sets, 1u);
  for (int j = 0; j < 6; ++j) EXPECT_NEAR(snap.last_cmd[j], fc.initial_q[j], 2e-5) << "joint " << j + 1;
  ArmState a;
  ASSERT_TRUE(s.arm->read_state(a));
  EXPECT_TRUE(a.valid);
  EXPECT_TRUE(a.enabled);
  EXPECT_TRUE(a.streaming);
  EXPECT_EQ(a.fault.cause, FaultCause::none);
}

TEST(PiperStartup, SlowEnable800msSucceeds) {
  SimArm s;
  ASSERT_EQ(s.cmd("enable_delay_ms 800"), "ok");
  const int64_t t0 = monotonic_ns();
  Status st = s.arm->start();
  const double ms = (monotonic_ns() - t0) / 1e6;
  ASSERT_TRUE(st) << st.message();
  std::printf("[measured] start-up with an 800 ms enable delay: %.1f ms\n", ms);
  EXPECT_GE(ms, 800.0);
  EXPECT_LT(ms, 800.0 + 1000.0);
  EXPECT_TRUE(s.arm->running());
}

TEST(PiperStartup, NeverEnablesTimesOutWithinBound) {
  PiperArmConfig c = fast_config();
  SimArm s(c);
  ASSERT_EQ(s.cmd("never_enable on"), "ok");
  const int64_t t0 = monotonic_ns();
  Status st = s.arm->start();
  const double ms = (monotonic_ns() - t0) / 1e6;
  ASSERT_FALSE(st);
  std::printf("[measured] never-enables -> startup_timeout after %.1f ms (enable timeout %.0f ms): %s\n", ms,
              c.enable_timeout_ns / 1e6, st.message().c_str());
  EXPECT_NE(st.message().find("step 5"), std::string::npos) << st.message();
  EXPECT_EQ(s.arm->fault().cause, FaultCause::startup_timeout);
  // Documented bound: listen + query + enable timeout + 200 ms.
  EXPECT_GE(ms, c.enable_timeout_ns / 1e6);
  EXPECT_LT(ms, (c.enable_timeout_ns + c.query_timeout_ns + 200'000'000) / 1e6 + 100.0);
  EXPECT_FALSE(s.arm->running());
  EXPECT_EQ(s.arm->command(ArmVector{}), CommandResult::not_running);
}

TEST(PiperStartup, NoFeedbackReportsNoArm) {
  PiperArmConfig c = fast_config();
  c.listen_timeout_ns = 300'000'000;
  SimArm s(c);
  ASSERT_EQ(s.cmd("silence all"), "ok");
  Status st = s.arm->start();
  ASSERT_FALSE(st);
  EXPECT_NE(st.message().find("no feedback at all"), std::string::npos) << st.message();
  EXPECT_EQ(s.arm->fault().cause, FaultCause::startup_timeout);
}

TEST(PiperStartup, LeaderArmIsRefused) {
  SimArm s;
  ASSERT_EQ(s.cmd("leader on"), "ok");
  Status st = s.arm->start();
  ASSERT_FALSE(st);
  EXPECT_EQ(s.arm->fault().cause, FaultCause::foreign_commander);
  EXPECT_NE(st.message().find("leader"), std::string::npos) << st.message();
}

TEST(PiperStartup, BadStatusNeedsOperatorReset) {
  SimArm s;
  ASSERT_EQ(s.cmd("status 0x07"), "ok");  // collision
  Status st = s.arm->start();
  ASSERT_FALSE(st);
  EXPECT_NE(st.message().find("step 3"), std::string::npos) << st.message();
  EXPECT_EQ(s.arm->fault().cause, FaultCause::arm_status);
}

TEST(PiperStartup, DegenerateConfiguredLimitRefuses) {
  PiperArmConfig c = fast_config();
  c.limits.lower[3] = 0.5;
  c.limits.upper[3] = 0.5;
  SimArm s(c);
  Status st = s.arm->start();
  ASSERT_FALSE(st);
  EXPECT_NE(st.message().find("degenerate"), std::string::npos) << st.message();
  EXPECT_EQ(s.arm->fault().cause, FaultCause::limit_config);
  EXPECT_EQ(s.fake->snapshot().rx_enable, 0u);  // never tried to enable
}

TEST(PiperStartup, DegenerateFirmwareLimitRefuses) {
  FakePiperConfig fc;
  fc.limits[1].min_rad = -0.0017453292519943296;  // min = max = -0.1 deg (pyAgxArm #55)
  fc.limits[1].max_rad = -0.0017453292519943296;
  SimArm s(fast_config(), fc);
  Status st = s.arm->start();
  ASSERT_FALSE(st);
  EXPECT_NE(st.message().find("0x473"), std::string::npos) << st.message();
  EXPECT_EQ(s.arm->fault().cause, FaultCause::limit_config);
  EXPECT_EQ(s.fake->snapshot().rx_enable, 0u);
}

TEST(PiperStartup, FirmwareLimitsAreIntersected) {
  FakePiperConfig fc;
  fc.limits[0].min_rad = -1.0;
  fc.limits[0].max_rad = 1.2;
  SimArm s(fast_config(), fc);
  ASSERT_TRUE(s.arm->start());
  EXPECT_NEAR(s.arm->limits().lower[0], -1.0, 1e-3);
  EXPECT_NEAR(s.arm->limits().upper[0], 1.2, 1e-3);
  EXPECT_NEAR(s.arm->limits().upper[1], 3.14159, 1e-3);  // J2 from the configured SDK limits
}

TEST(PiperShutdown, RestMovesToRestPoseThenGripperOff) {
  FakePiperConfig fc;
  fc.initial_q = {0.3, 0.4, -0.3, 0.1, 0.1, -0.2};
  fc.initial_gripper_m = 0.03;
  PiperArmConfig c = fast_config();
  c.rest_joint_speed = 2.0;  // fast ramp to keep the test short
  c.rest_speed_percent = 50;
  SimArm s(c, fc);
  ASSERT_TRUE(s.arm->start());
  const int64_t t0 = monotonic_ns();
  Status st = s.arm->shutdown(StopMode::rest);
  const double ms = (monotonic_ns() - t0) / 1e6;
  ASSERT_TRUE(st) << st.message();
  std::printf("[measured] shutdown(rest) from a 0.4 rad offset: %.1f ms\n", ms);
  EXPECT_EQ(s.arm->fault().cause, FaultCause::none) << to_string(s.arm->fault().cause);
  EXPECT_TRUE(s.drain());  // the simulator thread picks up the last gripper-off frame
  FakePiperSnapshot snap = s.fake->snapshot();
  for (int j = 0; j < 6; ++j) EXPECT_NEAR(snap.q[j], 0.0, c.rest_tolerance_rad) << "joint " << j + 1;
  EXPECT_EQ(snap.enabled_mask, 0x3F);  // rest keeps the joints powered
  EXPECT_FALSE(snap.gripper_enabled);  // gripper-off frames
  // Gripper-off: the last three 0x159 frames are all-zero.
  auto frames = s.tap->frames();
  int zero159 = 0;
  for (auto it = frames.rbegin(); it != frames.rend() && zero159 < 3; ++it) {
    if (it->frame.std_id() != 0x159) continue;
    bool zero = true;
    for (int b = 0; b < 8; ++b) zero = zero && it->frame.data[b] == 0;
    if (!zero) break;
    ++zero159;
  }
  EXPECT_EQ(zero159, 3);
}

TEST(PiperShutdown, RestDisableConfirmsDisabled) {
  PiperArmConfig c = fast_config();
  c.rest_joint_speed = 2.0;
  SimArm s(c);
  ASSERT_TRUE(s.arm->start());
  Status st = s.arm->shutdown(StopMode::rest_disable);
  ASSERT_TRUE(st) << st.message();
  EXPECT_EQ(s.fake->snapshot().enabled_mask, 0u);
  EXPECT_EQ(s.arm->fault().cause, FaultCause::none) << to_string(s.arm->fault().cause);
}

TEST(PiperShutdown, HoldKeepsEnabledAndSendsNoTargets) {
  SimArm s;
  ASSERT_TRUE(s.arm->start());
  ArmVector seed = measured(*s.arm);
  ASSERT_EQ(s.arm->command(seed), CommandResult::sent);
  ASSERT_TRUE(s.arm->shutdown(StopMode::hold));
  const uint64_t sent = s.driver_end->stats().frames_sent;
  EXPECT_TRUE(s.drain());
  EXPECT_EQ(s.fake->snapshot().rx_joint_frames, 3u);
  EXPECT_EQ(s.arm->command(seed), CommandResult::not_running);
  EXPECT_EQ(s.driver_end->stats().frames_sent, sent);
  sleep_ms(20);
  EXPECT_EQ(s.fake->snapshot().rx_joint_frames, 3u);
  EXPECT_EQ(s.fake->snapshot().enabled_mask, 0x3F);
}

TEST(PiperShutdown, EstopSendsQuickStop) {
  SimArm s;
  ASSERT_TRUE(s.arm->start());
  ASSERT_TRUE(s.arm->shutdown(StopMode::estop));
  EXPECT_TRUE(eventually([&] { return s.fake->snapshot().estop; }));
}

TEST(PiperShutdown, RestRefusedAfterOwnFault) {
  SimArm s;
  ASSERT_TRUE(s.arm->start());
  ASSERT_EQ(s.cmd("enable_loss 2"), "ok");
  ASSERT_EQ(wait_fault(*s.arm, 500).cause, FaultCause::enable_lost);
  EXPECT_TRUE(s.drain());
  const size_t n = s.tap->count_ids(0x155, 0x157);
  Status st = s.arm->shutdown(StopMode::rest);
  EXPECT_FALSE(st);
  EXPECT_NE(st.message().find("not moving to rest"), std::string::npos) << st.message();
  EXPECT_TRUE(s.drain());
  EXPECT_EQ(s.tap->count_ids(0x155, 0x157), n);
}

}  // namespace
}  // namespace lewam::hal::test
