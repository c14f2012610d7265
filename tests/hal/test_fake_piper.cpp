// FakePiperArm: state machine, motion, feedback rates and every fault injection, stepped deterministically over a
// MemoryTransport with a manual clock (plus one threaded run over a socketpair). The host side decodes the arm's
// frames with the codec, like the driver does.
#include <gtest/gtest.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cmath>
#include <map>
#include <thread>
#include <vector>

#include "lewam/hal/fake_piper.h"
#include "lewam/hal/memory_transport.h"
#include "lewam/hal/seqpacket_transport.h"

using namespace lewam::hal;
using namespace lewam::hal::piper;

namespace {
constexpr int64_t kMs = 1'000'000;

struct Rig {
  int64_t clock = 1'000 * kMs;
  std::unique_ptr<MemoryTransport> host, arm_end;
  std::unique_ptr<FakePiperArm> arm;
  std::map<uint32_t, CanFrame> latest;
  std::map<uint32_t, int> count;
  std::vector<LinkEvent> events;
  std::vector<CanFrame> replies;  // 0x473 / 0x47C / 0x4AF in arrival order

  explicit Rig(FakePiperConfig cfg = {}) {
    auto p = MemoryTransport::create_pair("rig", 1 << 16, [this] { return clock; });
    host = std::move(p.first);
    arm_end = std::move(p.second);
    arm = std::make_unique<FakePiperArm>(*arm_end, std::move(cfg));
    arm->step(clock);
    drain();
  }
  void send(const CanFrame& f) { ASSERT_TRUE(host->send(f).ok()); }
  void drain() {
    for (;;) {
      const RecvResult r = host->receive(0);
      if (r.kind == RecvKind::frame) {
        latest[r.frame.std_id()] = r.frame;
        ++count[r.frame.std_id()];
        const uint32_t id = r.frame.std_id();
        if (id == 0x473 || id == 0x47C || id == 0x4AF) replies.push_back(r.frame);
      } else if (r.kind == RecvKind::event) {
        events.push_back(r.event);
      } else {
        break;
      }
    }
  }
  // Advance the clock in 1 ms steps, stepping the arm and draining the host side.
  void advance(int64_t ns) {
    for (int64_t t = 0; t < ns; t += kMs) {
      clock += kMs;
      arm->step(clock);
      drain();
    }
  }
  void reset_counts() {
    count.clear();
    events.clear();
  }
  template <class T>
  T last(uint32_t id) {
    EXPECT_TRUE(latest.count(id)) << std::hex << id << " never received";
    const DecodeResult d = decode(latest[id]);
    EXPECT_TRUE(d.ok());
    const T* p = std::get_if<T>(&d.msg);
    return p ? *p : T{};
  }
  // Enable bits as the host sees them in 0x261..0x266.
  uint8_t host_enabled_mask() {
    uint8_t m = 0;
    for (uint8_t j = 1; j <= 6; ++j)
      if (latest.count(0x260 + j) && last<DriverLowSpeed>(0x260 + j).enabled()) m |= static_cast<uint8_t>(1 << (j - 1));
    return m;
  }
  std::array<double, 6> host_q() {
    std::array<double, 6> q{};
    for (uint8_t p = 0; p < 3; ++p) {
      const auto jf = last<JointFeedback>(0x2A5 + p);
      q[p * 2] = jf.rad[0];
      q[p * 2 + 1] = jf.rad[1];
    }
    return q;
  }
  void enable_and_mode(uint8_t speed_pct) {
    send(encode(MotorEnable::enable_all()));
    MotionCtrl2 m;
    m.speed_pct = speed_pct;
    send(encode(m));
    advance(30 * kMs);
  }
  void target(const std::array<double, 6>& q) {
    for (uint8_t p = 0; p < 3; ++p) send(encode(JointCtrl{p, {q[p * 2], q[p * 2 + 1]}}));
  }
};

}  // namespace

TEST(FakePiper, PowerOnStateAndFeedbackRates) {
  Rig r;
  r.reset_counts();
  r.advance(1000 * kMs);
  for (uint32_t id : {0x2A1u, 0x2A5u, 0x2A6u, 0x2A7u, 0x2A8u, 0x251u, 0x252u, 0x253u, 0x254u, 0x255u, 0x256u})
    EXPECT_NEAR(r.count[id], 200, 2) << std::hex << id;
  for (uint32_t id = 0x261; id <= 0x266; ++id) EXPECT_NEAR(r.count[id], 40, 1) << std::hex << id;
  EXPECT_EQ(r.count.count(0x2A2), 0u);  // end pose not emitted
  EXPECT_EQ(r.host_enabled_mask(), 0);
  const auto st = r.last<ArmStatus>(0x2A1);
  EXPECT_EQ(st.control_mode, ControlMode::standby);
  EXPECT_EQ(st.status, ArmStatusCode::normal);
  EXPECT_EQ(st.error_bits, 0);
}

TEST(FakePiper, EnableAfterConfiguredDelayAndRepeatsDoNotRestartIt) {
  FakePiperConfig cfg;
  cfg.enable_delay_ns = 300 * kMs;
  Rig r(cfg);
  r.send(encode(MotorEnable::enable_all()));
  r.advance(150 * kMs);
  r.send(encode(MotorEnable::enable_all()));  // the driver re-sends every 100 ms
  r.advance(100 * kMs);
  EXPECT_EQ(r.host_enabled_mask(), 0);
  EXPECT_EQ(r.arm->snapshot().enabled_mask, 0);
  r.advance(80 * kMs);  // 330 ms after the first request (+ one 25 ms low-speed period for the report)
  EXPECT_EQ(r.arm->snapshot().enabled_mask, 0x3F);
  EXPECT_EQ(r.host_enabled_mask(), 0x3F);
  EXPECT_EQ(r.arm->snapshot().rx_enable, 2u);
}

TEST(FakePiper, EnableOneByOne) {
  FakePiperConfig cfg;
  cfg.enable_delay_ns = 600 * kMs;
  cfg.enable_one_by_one = true;
  Rig r(cfg);
  r.send(encode(MotorEnable::enable_all()));
  r.advance(105 * kMs);
  EXPECT_EQ(r.arm->snapshot().enabled_mask, 0x01);
  r.advance(300 * kMs);
  EXPECT_EQ(r.arm->snapshot().enabled_mask, 0x0F);
  r.advance(300 * kMs);
  EXPECT_EQ(r.arm->snapshot().enabled_mask, 0x3F);
}

TEST(FakePiper, NeverEnableAndSingleJointEnable) {
  FakePiperConfig cfg;
  cfg.never_enable = true;
  Rig r(cfg);
  r.send(encode(MotorEnable::enable_all()));
  r.advance(500 * kMs);
  EXPECT_EQ(r.host_enabled_mask(), 0);
  r.arm->set_never_enable(false);
  r.send(encode(MotorEnable{3, EnableAction::enable, 2}));
  r.advance(30 * kMs);
  EXPECT_EQ(r.host_enabled_mask(), 0x04);
  r.send(encode(MotorEnable{3, EnableAction::disable, 1}));
  r.advance(30 * kMs);
  EXPECT_EQ(r.host_enabled_mask(), 0);
}

TEST(FakePiper, ModeEchoAndMotionAtSpeedPercentage) {
  FakePiperConfig cfg;
  cfg.max_joint_speed_rad_s = 2.0;
  Rig r(cfg);
  r.enable_and_mode(50);  // 1.0 rad/s
  const auto st = r.last<ArmStatus>(0x2A1);
  EXPECT_EQ(st.control_mode, ControlMode::can_command);
  EXPECT_EQ(st.move_mode, MoveMode::j);
  EXPECT_EQ(r.arm->snapshot().speed_pct, 50);
  r.target({0.4, 0.5, -0.2, 0.0, 0.0, -0.1});
  r.advance(100 * kMs);
  auto q = r.host_q();
  // 100 ms at 1 rad/s = 0.1 rad (feedback is up to one 5 ms period old; wire resolution 0.001 deg)
  EXPECT_NEAR(q[0], 0.1, 0.006);
  EXPECT_NEAR(q[1], 0.1, 0.006);
  EXPECT_NEAR(q[2], -0.1, 0.006);
  EXPECT_NEAR(q[5], -0.1, 0.006);  // reached (0.1 rad away)
  EXPECT_EQ(r.last<ArmStatus>(0x2A1).motion, MotionStatus::not_reached);
  r.advance(500 * kMs);
  q = r.host_q();
  EXPECT_NEAR(q[0], 0.4, 1e-4);
  EXPECT_NEAR(q[1], 0.5, 1e-4);
  EXPECT_NEAR(q[2], -0.2, 1e-4);
  EXPECT_EQ(r.last<ArmStatus>(0x2A1).motion, MotionStatus::reached);
  // velocity feedback while moving
  r.target({0.0, 0.5, -0.2, 0.0, 0.0, -0.1});
  r.advance(50 * kMs);
  EXPECT_NEAR(r.last<DriverHighSpeed>(0x251).speed_rad_s, -1.0, 0.01);
  EXPECT_EQ(r.arm->snapshot().rx_target_sets, 2u);
}

TEST(FakePiper, TargetsIgnoredUnlessEnabledCanModeMoveJ) {
  Rig r;
  r.target({0.3, 0.3, -0.3, 0, 0, 0});
  r.advance(200 * kMs);
  EXPECT_NEAR(r.host_q()[0], 0.0, 1e-9);  // disabled
  EXPECT_NEAR(r.arm->snapshot().last_cmd[0], 0.3, 1e-4);  // but recorded
  r.send(encode(MotorEnable::enable_all()));
  r.advance(30 * kMs);
  r.target({0.3, 0.3, -0.3, 0, 0, 0});
  r.advance(200 * kMs);
  EXPECT_NEAR(r.host_q()[0], 0.0, 1e-9);  // enabled but standby mode
  MotionCtrl2 m;
  m.move_mode = MoveMode::p;
  m.speed_pct = 100;
  r.send(encode(m));
  r.target({0.3, 0.3, -0.3, 0, 0, 0});
  r.advance(200 * kMs);
  EXPECT_NEAR(r.host_q()[0], 0.0, 1e-9);  // MOVE P: not a joint move
}

TEST(FakePiper, TargetOverLimitReportsStatus04AndHolds) {
  Rig r;
  r.enable_and_mode(100);
  r.target({0.1, 0.1, -3.5, 0, 0, 0});  // J3 beyond -170 deg
  r.advance(100 * kMs);
  EXPECT_EQ(r.last<ArmStatus>(0x2A1).status, ArmStatusCode::target_over_limit);
  EXPECT_NEAR(r.host_q()[2], 0.0, 1e-9);
  EXPECT_NEAR(r.host_q()[0], 0.1, 1e-4);  // the J1,J2 frame was inside
  r.target({0.1, 0.1, -0.5, 0, 0, 0});
  r.advance(500 * kMs);
  EXPECT_EQ(r.last<ArmStatus>(0x2A1).status, ArmStatusCode::normal);
  EXPECT_NEAR(r.host_q()[2], -0.5, 1e-4);
}

TEST(FakePiper, EstopDampsAndResetCutsPower) {
  FakePiperConfig cfg;
  cfg.estop_sink_rad_s = 0.1;
  cfg.fall_speed_rad_s = 1.0;
  Rig r(cfg);
  r.enable_and_mode(100);
  r.target({0.5, 1.0, -1.0, 0, 0, 0});
  r.advance(600 * kMs);
  ASSERT_NEAR(r.host_q()[1], 1.0, 1e-4);
  r.send(encode(MotionCtrl1::estop()));
  r.advance(100 * kMs);
  EXPECT_EQ(r.last<ArmStatus>(0x2A1).status, ArmStatusCode::estop);
  EXPECT_TRUE(r.arm->snapshot().estop);
  r.target({0.0, 0.0, 0.0, 0, 0, 0});
  r.advance(400 * kMs);
  auto q = r.host_q();
  EXPECT_NEAR(q[0], 0.5, 1e-4);             // targets ignored
  EXPECT_NEAR(q[1], 1.0 - 0.05, 0.01);      // sinks slowly (0.1 rad/s for ~0.5 s)
  EXPECT_EQ(r.host_enabled_mask(), 0x3F);   // still powered (damping)
  r.send(encode(MotionCtrl1::reset()));
  r.advance(100 * kMs);
  EXPECT_EQ(r.host_enabled_mask(), 0);
  const auto st = r.last<ArmStatus>(0x2A1);
  EXPECT_EQ(st.status, ArmStatusCode::normal);
  EXPECT_EQ(st.control_mode, ControlMode::standby);
  EXPECT_LT(r.host_q()[1], 0.95 - 0.05);  // falling at 1 rad/s
  r.advance(1000 * kMs);
  EXPECT_NEAR(r.host_q()[1], 0.0, 1e-4);
}

TEST(FakePiper, DisableCutsPower) {
  Rig r;
  r.enable_and_mode(100);
  ASSERT_EQ(r.host_enabled_mask(), 0x3F);
  r.send(encode(MotorEnable::disable_all()));
  r.advance(30 * kMs);
  EXPECT_EQ(r.host_enabled_mask(), 0);
}

TEST(FakePiper, GripperEnableMoveAndZero) {
  FakePiperConfig cfg;
  cfg.gripper_speed_m_s = 0.1;
  cfg.gripper_homed = false;
  Rig r(cfg);
  r.advance(10 * kMs);
  EXPECT_FALSE(r.last<GripperFeedback>(0x2A8).enabled());
  EXPECT_FALSE(r.last<GripperFeedback>(0x2A8).homed());
  GripperCtrl g;
  g.stroke_m = 0.05;
  g.effort_nm = 1.0;
  g.enable = true;
  r.send(encode(g));
  r.advance(200 * kMs);
  auto fb = r.last<GripperFeedback>(0x2A8);
  EXPECT_TRUE(fb.enabled());
  EXPECT_NEAR(fb.stroke_m, 0.02, 0.001);  // 0.1 m/s for ~0.2 s
  r.advance(500 * kMs);
  EXPECT_NEAR(r.last<GripperFeedback>(0x2A8).stroke_m, 0.05, 1e-6);
  g.stroke_m = 0.5;  // beyond the 70 mm range: clamped
  r.send(encode(g));
  r.advance(500 * kMs);
  EXPECT_NEAR(r.last<GripperFeedback>(0x2A8).stroke_m, 0.07, 1e-6);
  GripperCtrl z;  // disabled + set zero
  z.set_zero = true;
  r.send(encode(z));
  r.advance(10 * kMs);
  fb = r.last<GripperFeedback>(0x2A8);
  EXPECT_FALSE(fb.enabled());
  EXPECT_TRUE(fb.homed());
  EXPECT_NEAR(fb.stroke_m, 0.0, 1e-6);
}

TEST(FakePiper, AnswersLimitQueriesIncludingDegenerateLimits) {
  FakePiperConfig cfg;
  cfg.limits[3].min_rad = cfg.limits[3].max_rad = -0.1 * kPi / 180.0;  // pyAgxArm #55
  Rig r(cfg);
  for (uint8_t j = 1; j <= 6; ++j) {
    r.send(encode(LimitQuery{j, LimitQueryKind::angle_and_speed, 0}));
    r.send(encode(LimitQuery{j, LimitQueryKind::max_acceleration, 0}));
  }
  r.advance(2 * kMs);
  ASSERT_EQ(r.replies.size(), 12u);
  const auto j1 = std::get<JointLimitReply>(decode(r.replies[0]).msg);
  EXPECT_EQ(j1.joint, 1);
  EXPECT_NEAR(j1.max_rad, 150.0 * kPi / 180, 1e-9);
  EXPECT_NEAR(j1.min_rad, -150.0 * kPi / 180, 1e-9);
  EXPECT_NEAR(j1.max_speed_rad_s, 3.0, 1e-9);
  const auto a1 = std::get<JointAccelReply>(decode(r.replies[1]).msg);
  EXPECT_NEAR(a1.max_accel_rad_s2, 5.0, 1e-9);
  const auto j4 = std::get<JointLimitReply>(decode(r.replies[6]).msg);
  EXPECT_EQ(j4.joint, 4);
  EXPECT_NEAR(j4.min_rad, j4.max_rad, 1e-12);
  EXPECT_NEAR(j4.min_rad, -0.1 * kPi / 180, 1e-9);
}

TEST(FakePiper, AnswersFirmwareQuery) {
  FakePiperConfig cfg;
  cfg.firmware = "S-V1.6-3 right";
  Rig r(cfg);
  r.send(encode(FirmwareFrame::query()));
  r.advance(2 * kMs);
  FirmwareAssembler a;
  for (const auto& f : r.replies) a.add(std::get<FirmwareFrame>(decode(f).msg));
  char v[16];
  ASSERT_TRUE(a.version(v, sizeof v));
  EXPECT_STREQ(v, "S-V1.6-3");
}

// ------------------------------------------------------------------------------------------ fault injection --
TEST(FakePiperFaults, SilenceAllAndSilenceOneId) {
  Rig r;
  r.arm->silence_all(true);
  r.reset_counts();
  r.advance(100 * kMs);
  EXPECT_TRUE(r.count.empty());
  r.send(encode(MotorEnable::enable_all()));  // commands still processed
  r.advance(10 * kMs);
  EXPECT_EQ(r.arm->snapshot().enabled_mask, 0x3F);
  EXPECT_EQ(r.arm->handle_command("unsilence"), "ok");
  EXPECT_EQ(r.arm->handle_command("silence 0x2A5"), "ok");
  r.reset_counts();
  r.advance(100 * kMs);
  EXPECT_EQ(r.count[0x2A5], 0);
  EXPECT_NEAR(r.count[0x2A6], 20, 1);
  EXPECT_NEAR(r.count[0x2A1], 20, 1);
}

TEST(FakePiperFaults, LeaderModeEmitsOnlyCommanderFrames) {
  Rig r;
  EXPECT_EQ(r.arm->handle_command("leader on"), "ok");
  r.reset_counts();
  r.advance(100 * kMs);
  for (const auto& [id, n] : r.count) EXPECT_TRUE(id::is_commander(id)) << std::hex << id;
  EXPECT_NEAR(r.count[0x151], 20, 1);
  EXPECT_NEAR(r.count[0x155], 20, 1);
  EXPECT_NEAR(r.count[0x157], 20, 1);
  EXPECT_NEAR(r.count[0x159], 20, 1);
  EXPECT_EQ(r.last<MotionCtrl2>(0x151).mit, MitMode::mit);
  r.send(encode(MotorEnable::enable_all()));  // ignored
  r.advance(30 * kMs);
  EXPECT_EQ(r.arm->snapshot().enabled_mask, 0);
  EXPECT_EQ(r.arm->handle_command("leader off"), "ok");
  r.reset_counts();
  r.advance(30 * kMs);
  EXPECT_GT(r.count[0x2A1], 0);
}

TEST(FakePiperFaults, StatusAndErrorBitsOverride) {
  Rig r;
  EXPECT_EQ(r.arm->handle_command("status 0x02"), "ok");
  EXPECT_EQ(r.arm->handle_command("error_bits 0x0040"), "ok");
  r.advance(10 * kMs);
  auto st = r.last<ArmStatus>(0x2A1);
  EXPECT_EQ(st.status, ArmStatusCode::no_ik_solution);
  EXPECT_EQ(st.error_bits, 0x0040);
  EXPECT_FALSE(st.comm_error(6));
  EXPECT_TRUE(st.error_bits & 0x40);
  r.arm->handle_command("status 0x42");  // unknown code on the wire
  r.advance(10 * kMs);
  EXPECT_EQ(r.last<ArmStatus>(0x2A1).status, ArmStatusCode::unknown);
  r.arm->handle_command("clear");
  r.advance(10 * kMs);
  st = r.last<ArmStatus>(0x2A1);
  EXPECT_EQ(st.status, ArmStatusCode::normal);
  EXPECT_EQ(st.error_bits, 0);
}

TEST(FakePiperFaults, EnableLossOnOneJoint) {
  Rig r;
  r.enable_and_mode(100);
  r.target({0.2, 0.2, -0.2, 0.2, 0.2, 0.2});
  r.advance(30 * kMs);
  EXPECT_EQ(r.arm->handle_command("enable_loss 3"), "ok");
  r.advance(30 * kMs);
  EXPECT_EQ(r.host_enabled_mask(), 0x3F & ~0x04);
  const double q3 = r.host_q()[2];
  r.advance(100 * kMs);
  EXPECT_NEAR(r.host_q()[2], q3, 1e-9);  // holds while the others move on
  r.send(encode(MotorEnable::enable_all()));
  r.advance(30 * kMs);
  EXPECT_EQ(r.host_enabled_mask(), 0x3F);
}

TEST(FakePiperFaults, BusOffDeliversErrorFrameThenSilence) {
  Rig r;
  EXPECT_EQ(r.arm->handle_command("bus_off"), "ok");
  r.reset_counts();
  r.advance(100 * kMs);
  ASSERT_EQ(r.events.size(), 1u);
  EXPECT_TRUE(r.events[0].has(kEvBusOff));
  EXPECT_TRUE(r.count.empty());
  EXPECT_TRUE(r.arm->snapshot().bus_off);
  r.arm->handle_command("clear");
  r.advance(20 * kMs);
  EXPECT_GT(r.count[0x2A1], 0);
}

TEST(FakePiperFaults, ErrorPassiveActiveAckOverflowEvents) {
  Rig r;
  for (const char* c : {"error_passive", "error_active", "ack_error", "rx_overflow"})
    EXPECT_EQ(r.arm->handle_command(c), "ok");
  r.reset_counts();
  r.advance(2 * kMs);
  ASSERT_EQ(r.events.size(), 4u);
  EXPECT_TRUE(r.events[0].has(kEvErrorPassive));
  EXPECT_GE(r.events[0].tx_errors, 128);
  EXPECT_TRUE(r.events[1].has(kEvErrorActive));
  EXPECT_TRUE(r.events[2].has(kEvAckError));
  EXPECT_TRUE(r.events[3].has(kEvRxOverflow));
}

TEST(FakePiperFaults, PeerSendFailuresByCountAndDuration) {
  Rig r;
  EXPECT_EQ(r.arm->handle_command("send_fail 3"), "ok");
  r.drain();  // the host's receiver applies the control record
  for (int i = 0; i < 3; ++i) EXPECT_EQ(r.host->send(encode(MotionCtrl2{})).status, SendStatus::no_buffer_space);
  EXPECT_TRUE(r.host->send(encode(MotionCtrl2{})).ok());
  EXPECT_EQ(r.arm->handle_command("send_fail_ms 50 enetdown"), "ok");
  r.drain();
  EXPECT_EQ(r.host->send(encode(MotionCtrl2{})).status, SendStatus::link_down);
  r.advance(40 * kMs);
  EXPECT_EQ(r.host->send(encode(MotionCtrl2{})).status, SendStatus::link_down);
  r.advance(15 * kMs);
  EXPECT_TRUE(r.host->send(encode(MotionCtrl2{})).ok());
  EXPECT_EQ(r.arm->handle_command("send_fail 1 eagain"), "ok");
  r.drain();
  EXPECT_EQ(r.host->send(encode(MotionCtrl2{})).status, SendStatus::would_block);
}

TEST(FakePiperFaults, DropWithProbability) {
  FakePiperConfig cfg;
  cfg.seed = 42;
  Rig r(cfg);
  EXPECT_EQ(r.arm->handle_command("drop 0x2A6 0.5"), "ok");
  r.reset_counts();
  r.advance(1000 * kMs);
  EXPECT_NEAR(r.count[0x2A6], 100, 30);  // binomial(200, 0.5): sd ~7
  EXPECT_NEAR(r.count[0x2A5], 200, 2);
  EXPECT_EQ(r.arm->handle_command("drop 0x2A6 1"), "ok");
  r.reset_counts();
  r.advance(100 * kMs);
  EXPECT_EQ(r.count[0x2A6], 0);
  EXPECT_EQ(r.arm->handle_command("drop 0x2A6 0"), "ok");
  r.reset_counts();
  r.advance(100 * kMs);
  EXPECT_NEAR(r.count[0x2A6], 20, 1);
}

TEST(FakePiperFaults, TornJointVectors) {
  Rig r;
  EXPECT_EQ(r.arm->handle_command("torn on"), "ok");
  r.reset_counts();
  r.advance(100 * kMs);
  EXPECT_NEAR(r.count[0x2A5], 20, 1);
  EXPECT_EQ(r.count[0x2A6], 0);
  EXPECT_EQ(r.count[0x2A7], 0);
  EXPECT_EQ(r.arm->handle_command("torn 0.5"), "ok");
  r.reset_counts();
  r.advance(1000 * kMs);
  EXPECT_NEAR(r.count[0x2A6], 100, 30);
  EXPECT_EQ(r.count[0x2A6], r.count[0x2A7]);
  EXPECT_EQ(r.arm->handle_command("torn off"), "ok");
  r.reset_counts();
  r.advance(100 * kMs);
  EXPECT_NEAR(r.count[0x2A7], 20, 1);
}

TEST(FakePiperFaults, OutOfRangeFeedback) {
  Rig r;
  EXPECT_EQ(r.arm->handle_command("out_of_range on"), "ok");
  r.advance(10 * kMs);
  EXPECT_GT(std::abs(r.last<JointFeedback>(0x2A5).raw[0]), kJointFeedbackAbsurdRaw);
  EXPECT_GT(r.last<GripperFeedback>(0x2A8).stroke_m, kGripperAbsurdStrokeM);
  EXPECT_EQ(r.arm->handle_command("out_of_range off"), "ok");
  r.advance(10 * kMs);
  EXPECT_LT(std::abs(r.last<JointFeedback>(0x2A5).raw[0]), kJointFeedbackAbsurdRaw);
}

TEST(FakePiperFaults, EnableDelayAndNeverEnableCommands) {
  Rig r;
  EXPECT_EQ(r.arm->handle_command("enable_delay_ms 800"), "ok");
  r.send(encode(MotorEnable::enable_all()));
  r.advance(700 * kMs);
  EXPECT_EQ(r.arm->snapshot().enabled_mask, 0);
  r.advance(150 * kMs);
  EXPECT_EQ(r.arm->snapshot().enabled_mask, 0x3F);
  r.send(encode(MotorEnable::disable_all()));
  EXPECT_EQ(r.arm->handle_command("never_enable on"), "ok");
  r.send(encode(MotorEnable::enable_all()));
  r.advance(1000 * kMs);
  EXPECT_EQ(r.arm->snapshot().enabled_mask, 0);
}

TEST(FakePiperText, ProtocolAnswers) {
  Rig r;
  for (const char* ok : {"silence all", "silence 0x2A5", "unsilence", "leader on", "leader off", "status 0x02",
                         "error_bits 0x0040", "enable_loss 3", "enable_loss 0", "bus_off", "error_passive",
                         "drop 0x2A6 0.5", "torn on", "torn off", "out_of_range on", "out_of_range off",
                         "never_enable on", "never_enable off", "enable_delay_ms 800", "send_fail 2",
                         "send_fail_ms 10 enetdown", "clear", "", "# comment", "  clear  "})
    EXPECT_EQ(r.arm->handle_command(ok), "ok") << ok;
  for (const char* bad : {"silence", "silence 0x800", "leader maybe", "status 256", "error_bits -1", "enable_loss 7",
                          "drop 0x2A6 1.5", "drop 0x2A6", "torn 2", "send_fail x", "send_fail 1 efoo",
                          "enable_delay_ms", "frobnicate", "clear now"}) {
    const std::string a = r.arm->handle_command(bad);
    EXPECT_EQ(a.rfind("error: ", 0), 0u) << bad << " -> " << a;
  }
  const std::string snap = r.arm->handle_command("snapshot");
  EXPECT_EQ(snap.rfind("ok name=left ", 0), 0u) << snap;
  EXPECT_NE(snap.find(" enabled=0x00"), std::string::npos) << snap;
  EXPECT_NE(snap.find(" q="), std::string::npos) << snap;
  EXPECT_EQ(snap.find('\n'), std::string::npos);
  bool quit = false;
  EXPECT_EQ(r.arm->handle_command("quit", &quit), "ok");
  EXPECT_TRUE(quit);
}

// ------------------------------------------------------------------------------------------------ threaded --
TEST(FakePiperThreaded, RealTimeOverSocketpair) {
  auto p = SeqpacketTransport::create_pair("thr");
  ASSERT_TRUE(p.is_ok());
  auto& host = *p->first;
  FakePiperConfig cfg;
  cfg.enable_delay_ns = 50 * kMs;
  FakePiperArm arm(*p->second, cfg);
  arm.start();
  ASSERT_TRUE(host.send(encode(MotorEnable::enable_all())).ok());
  MotionCtrl2 m;
  m.speed_pct = 100;
  ASSERT_TRUE(host.send(encode(m)).ok());
  const int64_t t0 = monotonic_ns();
  uint8_t mask = 0;
  int n2a1 = 0;
  int64_t enabled_at = 0;
  while (monotonic_ns() - t0 < 400 * kMs) {
    const RecvResult r = host.receive(10 * kMs);
    if (r.kind != RecvKind::frame) continue;
    const DecodeResult d = decode(r.frame);
    if (const auto* ls = std::get_if<DriverLowSpeed>(&d.msg)) {
      if (ls->enabled())
        mask |= static_cast<uint8_t>(1 << (ls->joint - 1));
      if (mask == 0x3F && !enabled_at) enabled_at = r.stamp_ns - t0;
    }
    if (std::holds_alternative<ArmStatus>(d.msg)) ++n2a1;
    arm.handle_command("snapshot");  // concurrent use of the text API
  }
  EXPECT_EQ(mask, 0x3F);
  EXPECT_GE(enabled_at, 45 * kMs);
  EXPECT_LE(enabled_at, 350 * kMs);
  EXPECT_GE(n2a1, 20);  // 200 Hz over 0.4 s = 80 nominal; real scheduling on a loaded box
  EXPECT_LE(n2a1, 90);
  arm.stop();
  // Peer close makes a running arm notice.
  arm.start();
  p->first->shutdown();
  const int64_t t1 = monotonic_ns();
  while (!arm.peer_closed() && monotonic_ns() - t1 < 1000 * kMs) std::this_thread::sleep_for(std::chrono::milliseconds(1));
  EXPECT_TRUE(arm.peer_closed());
  arm.stop();
}

// A non-finite start pose would stay in q forever (q = nan in every report): an in-process caller's non-finite
// value starts at 0.
TEST(FakePiper, NonFiniteStartPoseStartsAtZero) {
  FakePiperConfig cfg;
  cfg.initial_q = {0.1, std::nan(""), 0.0, INFINITY, 0.0, -0.2};
  Rig r(cfg);
  r.advance(20 * kMs);
  const auto q = r.arm->snapshot().q;
  for (double v : q) EXPECT_TRUE(std::isfinite(v));
  EXPECT_EQ(q[1], 0.0);
  EXPECT_EQ(q[3], 0.0);
  EXPECT_DOUBLE_EQ(q[0], 0.1);
  for (double v : r.host_q()) EXPECT_TRUE(std::isfinite(v));
}

// A zero-length SEQPACKET record from the driver is malformed traffic: it must not end the simulator as if the peer
// had closed.
TEST(FakePiper, ZeroLengthRecordDoesNotEndTheSimulator) {
  auto fds = SeqpacketTransport::make_socketpair();
  ASSERT_TRUE(fds.is_ok());
  auto link = SeqpacketTransport::adopt(fds->first, "sim");
  ASSERT_TRUE(link.is_ok());
  FakePiperArm arm(**link, {});
  arm.start();
  for (int i = 0; i < 3; ++i) ASSERT_EQ(::send(fds->second, "", 0, 0), 0);
  std::this_thread::sleep_for(std::chrono::milliseconds(100));
  EXPECT_FALSE(arm.peer_closed());
  ::close(fds->second);
  for (int i = 0; i < 200 && !arm.peer_closed(); ++i) std::this_thread::sleep_for(std::chrono::milliseconds(5));
  EXPECT_TRUE(arm.peer_closed());
  arm.stop();
}
