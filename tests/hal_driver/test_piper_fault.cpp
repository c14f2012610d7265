// Every injected fault -> the documented reaction (FaultCause), streaming stopped (no new 0x155-0x157 frames after
// the fault), within the documented time. Reaction time = fault latch time (ArmFault::since_ns) - injection time,
// measured on CLOCK_MONOTONIC, printed as "[measured]" lines for docs/hal.md and the closing note.
#include <gtest/gtest.h>

#include <cstdio>
#include <ostream>
#include <string>

#include "sim_fixture.h"

namespace lewam::hal::test {
namespace {

struct FaultCase {
  const char* name;
  const char* inject;        // fake-piper text command
  FaultCause cause;
  uint32_t detail;           // expected detail (UINT32_MAX = do not check)
  double min_ms;             // reaction must not be earlier (threshold-based signals)
  double bound_ms;           // documented bound (threshold + receive-poll period + slack)
  const char* inject2 = nullptr;  // optional second command, sent 20 ms after the first
};

void PrintTo(const FaultCase& c, std::ostream* os) { *os << c.name; }

// Bounds: threshold + 2 x rx_poll (5 ms) is the design bound; the asserted bound adds 140 ms for scheduling on a
// loaded 2-core CI machine and sanitizer builds.
constexpr double kSlack = 150.0;

class PiperFault : public ::testing::TestWithParam<FaultCase> {};

TEST_P(PiperFault, LatchesHoldsAndReactsInTime) {
  const FaultCase& fc = GetParam();
  // Precondition: a healthy, streaming arm. On a heavily loaded shared machine the simulator thread can be starved
  // past a 200 ms threshold before anything is injected; that is a failed precondition, not the reaction under
  // test, so the set-up is retried (at most 3 times, each retry printed).
  std::unique_ptr<SimArm> sp;
  ArmVector target{};
  for (int attempt = 1; attempt <= 3 && !sp; ++attempt) {
    sp = std::make_unique<SimArm>();
    Status st = sp->arm->start();
    ASSERT_TRUE(st) << st.message();
    target = measured(*sp->arm);
    // Stream for a few cycles so the system is in its normal running state.
    for (int k = 0; k < 5 && sp; ++k) {
      if (sp->arm->command(target) != CommandResult::sent) {
        const ArmFault f = sp->arm->fault();
        std::printf("[retry] attempt %d: fault %s detail 0x%X before any injection (machine overloaded?)\n", attempt,
                    to_string(f.cause), f.detail);
        ASSERT_LT(attempt, 3) << "fault before injection in 3 attempts: " << to_string(f.cause);
        sp.reset();
        break;
      }
      sleep_ms(33);
    }
  }
  SimArm& s = *sp;
  const int64_t t_inj = monotonic_ns();
  ASSERT_EQ(s.cmd(fc.inject), "ok") << fc.inject;
  if (fc.inject2) {
    sleep_ms(20);
    ASSERT_EQ(s.cmd(fc.inject2), "ok") << fc.inject2;
  }
  const ArmFault f = wait_fault(*s.arm, fc.bound_ms + 500.0, &target);
  ASSERT_EQ(f.cause, fc.cause) << fc.name << ": got " << to_string(f.cause) << " detail 0x" << std::hex << f.detail;
  if (fc.detail != UINT32_MAX) {
    EXPECT_EQ(f.detail, fc.detail) << fc.name;
  }
  const double react_ms = (f.since_ns - t_inj) / 1e6;
  std::printf("[measured] fault %-22s -> %-18s detail 0x%-8X reaction %7.1f ms (bound %.0f ms)\n", fc.name,
              to_string(f.cause), f.detail, react_ms, fc.bound_ms);
  EXPECT_GE(react_ms, fc.min_ms) << fc.name << " fired before its threshold";
  EXPECT_LE(react_ms, fc.bound_ms) << fc.name;

  // Streaming stopped: command() refuses, and no new frame leaves the driver after the fault; the simulated arm
  // receives exactly the frames sent before it (it may still be reading them when the fault latches).
  const uint64_t sent_at_fault = s.driver_end->stats().frames_sent;
  for (int k = 0; k < 4; ++k) {
    EXPECT_EQ(s.arm->command(target), CommandResult::holding);
    sleep_ms(33);
  }
  EXPECT_EQ(s.driver_end->stats().frames_sent, sent_at_fault);
  for (int k = 0; k < 500 && s.tap->frames().size() < sent_at_fault; ++k) sleep_ms(1);
  EXPECT_EQ(s.tap->frames().size(), sent_at_fault);
  const size_t joint_rx = s.tap->count_ids(0x155, 0x157);
  sleep_ms(30);
  EXPECT_EQ(s.tap->count_ids(0x155, 0x157), joint_rx);
  ArmState a;
  s.arm->read_state(a);
  EXPECT_FALSE(a.streaming);
  EXPECT_EQ(a.fault.cause, fc.cause);
  // Never auto-reset: clearing the injected fault does not clear the latch.
  ASSERT_EQ(s.cmd("clear"), "ok");
  sleep_ms(60);
  EXPECT_EQ(s.arm->fault().cause, fc.cause);
  EXPECT_EQ(s.arm->command(target), CommandResult::holding);
}

const WatchdogConfig kWd{};
const double kJointStale = kWd.joint_feedback_fault_ns / 1e6;
const double kDriverStale = kWd.driver_fault_ns / 1e6;
const double kGripperStale = kWd.gripper_fault_ns / 1e6;
const double kPassive = kWd.error_passive_ns / 1e6;

INSTANTIATE_TEST_SUITE_P(
    AllFaults, PiperFault,
    ::testing::Values(
        FaultCase{"silence_all", "silence all", FaultCause::feedback_stale, UINT32_MAX, kJointStale - 10,
                  kJointStale + kSlack},
        FaultCase{"silence_0x2A6", "silence 0x2A6", FaultCause::feedback_stale, 0x2A6, kJointStale - 10,
                  kJointStale + kSlack},
        FaultCase{"silence_0x2A1", "silence 0x2A1", FaultCause::feedback_stale, 0x2A1, kJointStale - 10,
                  kJointStale + kSlack},
        FaultCase{"silence_0x264", "silence 0x264", FaultCause::feedback_stale, 0x264, kDriverStale - 30,
                  kDriverStale + kSlack},
        FaultCase{"silence_0x2A8", "silence 0x2A8", FaultCause::feedback_stale, 0x2A8, kGripperStale - 10,
                  kGripperStale + kSlack},
        FaultCase{"leader_on", "leader on", FaultCause::foreign_commander, UINT32_MAX, 0, kSlack},
        FaultCase{"status_collision", "status 0x07", FaultCause::arm_status, 0x02000007, 0, kSlack},
        FaultCase{"error_bits_j1_limit", "error_bits 0x0100", FaultCause::arm_status, 0x03000100, 0, kSlack},
        FaultCase{"error_bits_j2_comm", "error_bits 0x0002", FaultCause::arm_status, 0x03000002, 0, kSlack},
        FaultCase{"enable_loss_j3", "enable_loss 3", FaultCause::enable_lost, 3, 0, 25 + kSlack},
        FaultCase{"bus_off", "bus_off", FaultCause::bus_off, UINT32_MAX, 0, kSlack},
        FaultCase{"error_passive", "error_passive", FaultCause::error_passive, UINT32_MAX, kPassive - 5,
                  kPassive + kSlack},
        FaultCase{"rx_overflow_repeated", "rx_overflow", FaultCause::rx_overflow, UINT32_MAX, 15, 20 + kSlack,
                  "rx_overflow"},
        FaultCase{"send_fail_enobufs", "send_fail 5 enobufs", FaultCause::write_failed, 105 /*ENOBUFS*/, 0,
                  33 + kSlack},
        FaultCase{"send_fail_enetdown", "send_fail 5 enetdown", FaultCause::write_failed, 100 /*ENETDOWN*/, 0,
                  33 + kSlack}),
    [](const ::testing::TestParamInfo<FaultCase>& i) { return std::string(i.param.name); });

TEST(PiperFaultExtra, ErrorPassiveRecoveredBeforeThresholdIsNotAFault) {
  SimArm s;
  ASSERT_TRUE(s.arm->start());
  ASSERT_EQ(s.cmd("error_passive"), "ok");
  sleep_ms(30);
  ASSERT_EQ(s.cmd("error_active"), "ok");
  const ArmFault f = wait_fault(*s.arm, 250);
  EXPECT_EQ(f.cause, FaultCause::none) << to_string(f.cause);
  EXPECT_TRUE(s.arm->running());
}

TEST(PiperFaultExtra, SingleRxOverflowIsNotAFault) {
  SimArm s;
  ASSERT_TRUE(s.arm->start());
  ASSERT_EQ(s.cmd("rx_overflow"), "ok");
  EXPECT_EQ(wait_fault(*s.arm, 150).cause, FaultCause::none);
}

TEST(PiperFaultExtra, NonFiniteTargetIsRejectedAndLatches) {
  SimArm s;
  ASSERT_TRUE(s.arm->start());
  ArmVector t = measured(*s.arm);
  ASSERT_EQ(s.arm->command(t), CommandResult::sent);
  sleep_ms(20);
  const uint64_t sent = s.driver_end->stats().frames_sent;
  t[4] = std::nan("");
  const int64_t t0 = monotonic_ns();
  EXPECT_EQ(s.arm->command(t), CommandResult::rejected_non_finite);
  const ArmFault f = s.arm->fault();
  EXPECT_EQ(f.cause, FaultCause::invalid_target);
  EXPECT_EQ(f.detail, 4u);
  std::printf("[measured] fault %-22s -> %-18s reaction %7.3f ms (same call)\n", "nan_target",
              to_string(f.cause), (f.since_ns - t0) / 1e6);
  EXPECT_EQ(s.driver_end->stats().frames_sent, sent);
  EXPECT_EQ(s.arm->diagnostics().rejected_non_finite, 1u);
}

TEST(PiperFaultExtra, OperatorStopLatches) {
  SimArm s;
  ASSERT_TRUE(s.arm->start());
  s.arm->latch_fault(FaultCause::operator_stop);
  s.arm->latch_fault(FaultCause::bus_off);  // first cause wins
  EXPECT_EQ(s.arm->fault().cause, FaultCause::operator_stop);
  EXPECT_EQ(s.arm->command(measured(*s.arm)), CommandResult::holding);
}

TEST(PiperFaultExtra, TornJointFramesGoStale) {
  // 0x2A5 keeps arriving but 0x2A6/0x2A7 stop: each of the three frames has its own age.
  SimArm s;
  ASSERT_TRUE(s.arm->start());
  const int64_t t0 = monotonic_ns();
  ASSERT_EQ(s.cmd("torn on"), "ok");
  const ArmFault f = wait_fault(*s.arm, 800);
  ASSERT_EQ(f.cause, FaultCause::feedback_stale);
  EXPECT_TRUE(f.detail == 0x2A6 || f.detail == 0x2A7) << std::hex << f.detail;
  std::printf("[measured] fault %-22s -> %-18s detail 0x%-8X reaction %7.1f ms\n", "torn_joint_frames",
              to_string(f.cause), f.detail, (f.since_ns - t0) / 1e6);
}

}  // namespace
}  // namespace lewam::hal::test
