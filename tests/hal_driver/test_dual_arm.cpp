// DualArm: both simulation back ends (in-process threads, two lewam-fake-piper child processes): start -> stream ->
// shutdown; one consistent 14-D state; a fault in one arm holds both (measured); children reaped.
#include <gtest/gtest.h>

#include <signal.h>
#include <sys/wait.h>

#include <cerrno>
#include <ostream>
#include <cmath>
#include <cstdlib>
#include <string>

#include "lewam/hal/dual_arm.h"
#include "lewam/hal/sim_dual_arm.h"
#include "sim_fixture.h"

#ifndef LEWAM_FAKE_PIPER_PATH
#define LEWAM_FAKE_PIPER_PATH ""
#endif

namespace lewam::hal {
inline void PrintTo(DualBackend b, std::ostream* os) { *os << to_string(b); }
}  // namespace lewam::hal

namespace lewam::hal::test {
namespace {

SimDualArmConfig sim_config(DualBackend b) {
  SimDualArmConfig c;
  c.backend = b;
  c.left = fast_config();
  c.right = fast_config();
  c.left.name = "left";
  c.right.name = "right";
  c.left.rest_joint_speed = c.right.rest_joint_speed = 2.0;
  c.left.rest_speed_percent = c.right.rest_speed_percent = 50;
  c.fake_piper_path = LEWAM_FAKE_PIPER_PATH;
  c.sim_left.name = "left";
  c.sim_right.name = "right";
  c.sim_left.initial_q = {0.1, 0.2, -0.2, 0.0, 0.0, 0.0};
  c.sim_right.initial_q = {-0.1, 0.3, -0.1, 0.1, 0.0, 0.0};
  c.sim_left_args = {"--initial-q", "0.1,0.2,-0.2,0,0,0"};
  c.sim_right_args = {"--initial-q", "-0.1,0.3,-0.1,0.1,0,0"};
  return c;
}

// "key=value" from a snapshot reply line.
double field(const std::string& line, const std::string& key) {
  const std::string k = " " + key + "=";
  const size_t p = line.find(k);
  if (p == std::string::npos) return std::nan("");
  return std::strtod(line.c_str() + p + k.size(), nullptr);
}

uint64_t rx_joint(DualArm& d, Side s) {
  std::string reply;
  Status st = d.sim_command(s, "snapshot", &reply);
  EXPECT_TRUE(st) << st.message();
  return static_cast<uint64_t>(field(reply, "rx_joint"));
}

// Every frame the simulator has received (all counters of its snapshot).
uint64_t rx_total(DualArm& d, Side s) {
  std::string reply;
  Status st = d.sim_command(s, "snapshot", &reply);
  EXPECT_TRUE(st) << st.message();
  double n = 0;
  for (const char* k : {"rx_joint", "rx_150", "rx_151", "rx_159", "rx_471", "rx_472", "rx_4af", "rx_other"})
    n += field(reply, k);
  return static_cast<uint64_t>(n);
}

void stream_wave(DualArm& d, const DualVector& base, double seconds) {
  const int n = static_cast<int>(seconds * 30);
  for (int k = 0; k < n; ++k) {
    DualVector t = base;
    const double a = 0.05 * std::sin(k * 0.2);
    t[0] += a;
    t[kDofPerArm + 0] -= a;
    t[3] += a;
    ASSERT_EQ(d.command(t), CommandResult::sent)
        << "cycle " << k << ": left " << to_string(d.arm(Side::left).fault().cause) << " 0x" << std::hex
        << d.arm(Side::left).fault().detail << ", right " << to_string(d.arm(Side::right).fault().cause) << " 0x"
        << d.arm(Side::right).fault().detail;
    sleep_ms(33.3);
  }
}

class DualArmBackends : public ::testing::TestWithParam<DualBackend> {};

TEST_P(DualArmBackends, StartStreamShutdown) {
  auto r = create_dual_arm(sim_config(GetParam()));
  ASSERT_TRUE(r) << r.message();
  DualArm& d = *r.value();
  const int64_t t0 = monotonic_ns();
  Status st = d.start();
  ASSERT_TRUE(st) << st.message();
  std::printf("[measured] DualArm(%s) parallel start-up: %.1f ms\n", to_string(GetParam()), (monotonic_ns() - t0) / 1e6);
  DualArmState s;
  ASSERT_TRUE(d.read_state(s));
  const DualVector m = s.measured();
  EXPECT_NEAR(m[0], 0.1, 1e-4);
  EXPECT_NEAR(m[kDofPerArm + 0], -0.1, 1e-4);
  EXPECT_NEAR(m[kDofPerArm + 3], 0.1, 1e-4);
  EXPECT_TRUE(s.arm[0].enabled && s.arm[1].enabled);
  const Limits L = d.limits();
  EXPECT_NEAR(L.upper[1], 3.14159, 1e-3);
  EXPECT_GT(L.max_step[kDofPerArm], 0.0);
  const uint64_t seq0 = s.seq;
  stream_wave(d, m, 0.5);
  ASSERT_TRUE(d.read_state(s));
  EXPECT_GT(s.seq, seq0);
  EXPECT_TRUE(s.arm[0].streaming && s.arm[1].streaming);
  EXPECT_GE(rx_joint(d, Side::left), 3u * 14);
  EXPECT_GE(rx_joint(d, Side::right), 3u * 14);
  const pid_t p0 = sim_pid(d, Side::left), p1 = sim_pid(d, Side::right);
  st = d.shutdown(StopMode::rest);
  ASSERT_TRUE(st) << st.message();
  if (GetParam() == DualBackend::sim_process) {
    ASSERT_GT(p0, 0);
    ASSERT_GT(p1, 0);
    // Reaped: no zombie left (waitpid says "not our child any more").
    EXPECT_EQ(::waitpid(p0, nullptr, WNOHANG), -1);
    EXPECT_EQ(errno, ECHILD);
    EXPECT_EQ(::waitpid(p1, nullptr, WNOHANG), -1);
  }
  EXPECT_EQ(d.command(m), CommandResult::not_running);
}

TEST_P(DualArmBackends, FaultInOneArmHoldsBoth) {
  auto r = create_dual_arm(sim_config(GetParam()));
  ASSERT_TRUE(r) << r.message();
  DualArm& d = *r.value();
  ASSERT_TRUE(d.start());
  DualArmState s;
  ASSERT_TRUE(d.read_state(s));
  const DualVector m = s.measured();
  stream_wave(d, m, 0.2);
  const int64_t t_inj = monotonic_ns();
  ASSERT_TRUE(d.sim_command(Side::left, "bus_off"));
  // Keep commanding at 30 Hz until both arms report the fault.
  const int64_t end = t_inj + 1'000'000'000;
  while (monotonic_ns() < end && (d.arm(Side::left).fault().cause == FaultCause::none ||
                                  d.arm(Side::right).fault().cause == FaultCause::none)) {
    (void)d.command(m);
    sleep_ms(1);
  }
  const ArmFault fl = d.arm(Side::left).fault(), fr = d.arm(Side::right).fault();
  ASSERT_EQ(fl.cause, FaultCause::bus_off);
  ASSERT_EQ(fr.cause, FaultCause::other_arm);
  EXPECT_EQ(fr.detail, 0u);  // held because of the left arm
  std::printf("[measured] DualArm(%s) bus_off on left -> left latched %.2f ms, right held (other_arm) %.3f ms after "
              "the left\n",
              to_string(GetParam()), (fl.since_ns - t_inj) / 1e6, (fr.since_ns - fl.since_ns) / 1e6);
  EXPECT_LE(fr.since_ns - fl.since_ns, 50'000'000);  // same call; 50 ms only for preemption under load
  // The healthy arm holds too: nothing leaves its driver after the fault, and its simulator receives exactly what
  // was sent before (it may still be reading it).
  const uint64_t right_sent = d.arm(Side::right).transport().stats().frames_sent;
  for (int k = 0; k < 5; ++k) {
    EXPECT_EQ(d.command(m), CommandResult::holding);
    sleep_ms(33);
  }
  EXPECT_EQ(d.arm(Side::right).transport().stats().frames_sent, right_sent);
  for (int k = 0; k < 100 && rx_total(d, Side::right) < right_sent; ++k) sleep_ms(5);
  EXPECT_EQ(rx_total(d, Side::right), right_sent);
  const uint64_t right_joint = rx_joint(d, Side::right);
  sleep_ms(30);
  EXPECT_EQ(rx_joint(d, Side::right), right_joint);
  ASSERT_TRUE(d.read_state(s));
  EXPECT_FALSE(s.arm[0].streaming);
  EXPECT_FALSE(s.arm[1].streaming);
  // rest is refused for both (own fault / other arm): they hold.
  Status st = d.shutdown(StopMode::rest);
  EXPECT_FALSE(st);
}

INSTANTIATE_TEST_SUITE_P(Sim, DualArmBackends, ::testing::Values(DualBackend::sim_thread, DualBackend::sim_process),
                         [](const ::testing::TestParamInfo<DualBackend>& i) { return std::string(to_string(i.param)); });

TEST(DualArm, IndependentPolicyKeepsOtherArmStreaming) {
  SimDualArmConfig c = sim_config(DualBackend::sim_thread);
  c.fault_policy = DualFaultPolicy::independent;
  auto r = create_dual_arm(c);
  ASSERT_TRUE(r) << r.message();
  DualArm& d = *r.value();
  ASSERT_TRUE(d.start());
  DualArmState s;
  ASSERT_TRUE(d.read_state(s));
  ASSERT_TRUE(d.sim_command(Side::right, "enable_loss 2"));
  ASSERT_EQ(wait_fault(d.arm(Side::right), 500).cause, FaultCause::enable_lost);
  const uint64_t before = sim_arm(d, Side::left)->snapshot().rx_joint_frames;
  EXPECT_EQ(d.command(s.measured()), CommandResult::holding);  // worst of the two
  for (int k = 0; k < 200 && sim_arm(d, Side::left)->snapshot().rx_joint_frames < before + 3; ++k) sleep_ms(1);
  EXPECT_EQ(sim_arm(d, Side::left)->snapshot().rx_joint_frames, before + 3);
  EXPECT_EQ(d.arm(Side::left).fault().cause, FaultCause::none);
}

TEST(DualArm, NonFiniteInOneHalfMovesNeither) {
  auto r = create_dual_arm(sim_config(DualBackend::sim_thread));
  ASSERT_TRUE(r) << r.message();
  DualArm& d = *r.value();
  ASSERT_TRUE(d.start());
  DualArmState s;
  ASSERT_TRUE(d.read_state(s));
  DualVector t = s.measured();
  t[kDofPerArm + 2] = INFINITY;
  EXPECT_EQ(d.command(t), CommandResult::rejected_non_finite);
  sleep_ms(20);
  EXPECT_EQ(sim_arm(d, Side::left)->snapshot().rx_joint_frames, 0u);
  EXPECT_EQ(sim_arm(d, Side::right)->snapshot().rx_joint_frames, 0u);
  EXPECT_EQ(d.arm(Side::right).fault().cause, FaultCause::invalid_target);
  EXPECT_EQ(d.arm(Side::left).fault().cause, FaultCause::other_arm);
}

TEST(DualArm, OperatorStopLatchesBoth) {
  auto r = create_dual_arm(sim_config(DualBackend::sim_thread));
  ASSERT_TRUE(r) << r.message();
  DualArm& d = *r.value();
  ASSERT_TRUE(d.start());
  d.latch_fault(FaultCause::operator_stop);
  EXPECT_EQ(d.arm(Side::left).fault().cause, FaultCause::operator_stop);
  EXPECT_EQ(d.arm(Side::right).fault().cause, FaultCause::operator_stop);
  DualArmState s;
  ASSERT_TRUE(d.read_state(s));
  EXPECT_EQ(d.command(s.measured()), CommandResult::holding);
  // operator_stop still allows the rest move (SIGTERM -> rest is the normal way out).
  Status st = d.shutdown(StopMode::rest);
  EXPECT_TRUE(st) << st.message();
}

TEST(DualArm, DestructionReapsChildren) {
  pid_t p0, p1;
  {
    auto r = create_dual_arm(sim_config(DualBackend::sim_process));
    ASSERT_TRUE(r) << r.message();
    p0 = sim_pid(*r.value(), Side::left);
    p1 = sim_pid(*r.value(), Side::right);
    ASSERT_GT(p0, 0);
    ASSERT_TRUE(r.value()->start());
  }  // no shutdown(): the destructor holds, stops and reaps
  EXPECT_EQ(::waitpid(p0, nullptr, WNOHANG), -1);
  EXPECT_EQ(::waitpid(p1, nullptr, WNOHANG), -1);
  EXPECT_NE(::kill(p0, 0), 0);
}

TEST(DualArm, MissingSimulatorExecutableIsAClearError) {
  SimDualArmConfig c = sim_config(DualBackend::sim_process);
  c.fake_piper_path = "/nonexistent/lewam-fake-piper";
  auto r = create_dual_arm(c);
  ASSERT_FALSE(r);
  EXPECT_NE(r.message().find("/nonexistent/lewam-fake-piper"), std::string::npos) << r.message();
}

TEST(DualArm, SocketCanBackendFailsCleanlyWithoutAfCan) {
  SimDualArmConfig c;
  c.backend = DualBackend::socketcan;
  c.left_interface = "lewam_nope0";
  auto r = create_dual_arm(c);
  ASSERT_FALSE(r);  // no AF_CAN here, or no such interface where AF_CAN exists
  EXPECT_NE(r.message().find("left"), std::string::npos) << r.message();
  std::printf("socketcan backend: %s\n", r.message().c_str());
}

}  // namespace
}  // namespace lewam::hal::test
