// Property: for random and hostile targets (NaN, +-Inf, huge jumps, out of range, denormals), no frame ever leaves the
// driver with a joint outside its limits or a step above the rate limit. Checked on the simulated arm's side by
// decoding every 0x155-0x157 / 0x159 frame it received.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <random>

#include "sim_fixture.h"

namespace lewam::hal::test {
namespace {

double hostile(std::mt19937_64& rng, double lo, double hi, double prev) {
  std::uniform_int_distribution<int> kind(0, 11);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  switch (kind(rng)) {
    case 0: return std::numeric_limits<double>::quiet_NaN();
    case 1: return std::numeric_limits<double>::infinity();
    case 2: return -std::numeric_limits<double>::infinity();
    case 3: return 1e300;
    case 4: return -1e300;
    case 5: return hi + 10.0 * u(rng);                 // out of range above
    case 6: return lo - 10.0 * u(rng);                 // out of range below
    case 7: return prev + (u(rng) - 0.5) * 20.0;       // huge jump
    case 8: return std::numeric_limits<double>::denorm_min();
    case 9: return (u(rng) < 0.5 ? lo : hi);            // exactly at the limit
    default: return lo + (hi - lo) * u(rng);           // valid random
  }
}

TEST(PiperProperty, NoFrameOutsideLimitsOrAboveStep) {
  PiperArmConfig c = fast_config();
  c.non_finite_latches_fault = false;  // keep streaming through NaN/Inf so the property is exercised throughout
  // Tighter limits than the firmware's, to check that the configured ones are enforced.
  c.limits.lower[0] = -1.0;
  c.limits.upper[0] = 0.8;
  c.limits.upper[6] = 0.05;
  c.limits.max_step = {0.05, 0.04, 0.03, 0.08, 0.1, 0.02, 0.002};
  FakePiperConfig fc;
  fc.initial_q = {0.2, 0.3, -0.2, 0.0, 0.1, -0.1};
  fc.initial_gripper_m = 0.01;
  SimArm s(c, fc);
  ASSERT_TRUE(s.arm->start());
  const ArmLimits L = s.arm->limits();
  const ArmVector seed = measured(*s.arm);

  std::mt19937_64 rng(20261213);
  std::bernoulli_distribution whole_vector_bad(0.15);
  ArmVector prev_target = seed;
  int sent = 0, non_finite = 0;
  const int kCommands = 900;
  for (int k = 0; k < kCommands; ++k) {
    ArmVector t;
    for (int i = 0; i < kDofPerArm; ++i)
      t[i] = whole_vector_bad(rng) ? hostile(rng, L.lower[i], L.upper[i], prev_target[i])
                                   : std::clamp(prev_target[i] + std::normal_distribution<double>(0, 0.05)(rng),
                                                L.lower[i] - 0.2, L.upper[i] + 0.2);
    const CommandResult r = s.arm->command(t);
    if (r == CommandResult::sent) ++sent;
    else if (r == CommandResult::rejected_non_finite) ++non_finite;
    else FAIL() << "unexpected result " << static_cast<int>(r) << " at command " << k;
    for (int i = 0; i < kDofPerArm; ++i)
      if (std::isfinite(t[i])) prev_target[i] = t[i];
    if (k % 4 == 0) sleep_ms(1);  // let the simulator drain its socket (no write failures wanted here)
  }
  sleep_ms(100);
  ASSERT_EQ(s.arm->fault().cause, FaultCause::none);
  EXPECT_GT(sent, kCommands / 2);
  EXPECT_GT(non_finite, 10);

  // Decode every joint / gripper target frame the arm received, in order.
  const double half_unit_rad = 0.5e-3 * piper::kPi / 180.0 + 1e-12;  // wire quantisation (0.001 deg / 2)
  const double half_unit_m = 0.5e-6 + 1e-12;
  ArmVector last = seed;
  for (int i = 0; i < kJointsPerArm; ++i) last[i] = std::clamp(seed[i], L.lower[i], L.upper[i]);
  size_t joint_frames = 0, gripper_frames = 0;
  for (const auto& rx : s.tap->frames()) {
    const uint32_t id = rx.frame.std_id();
    if (id < 0x155 || id > 0x159 || id == 0x158) continue;
    piper::DecodeResult d = piper::decode(rx.frame);
    ASSERT_TRUE(d.ok()) << "undecodable frame 0x" << std::hex << id;
    if (auto* jc = std::get_if<piper::JointCtrl>(&d.msg)) {
      ++joint_frames;
      for (int k = 0; k < 2; ++k) {
        const int j = 2 * jc->pair + k;
        const double v = jc->rad[k];
        ASSERT_TRUE(std::isfinite(v));
        ASSERT_GE(v, L.lower[j] - half_unit_rad) << "joint " << j + 1 << " below its limit in frame " << joint_frames;
        ASSERT_LE(v, L.upper[j] + half_unit_rad) << "joint " << j + 1 << " above its limit";
        ASSERT_LE(std::abs(v - last[j]), L.max_step[j] + 2 * half_unit_rad) << "joint " << j + 1 << " step";
        last[j] = v;
      }
    } else if (auto* g = std::get_if<piper::GripperCtrl>(&d.msg)) {
      if (!g->enable) continue;  // start-up / shutdown gripper frames
      ++gripper_frames;
      const double v = g->stroke_m;
      ASSERT_GE(v, L.lower[6] - half_unit_m);
      ASSERT_LE(v, L.upper[6] + half_unit_m);
      // The start-up gripper-enable frame carries the measured stroke (= seed), so steps start from there.
      ASSERT_LE(std::abs(v - last[6]), L.max_step[6] + 2 * half_unit_m) << "gripper step";
      last[6] = v;
    }
  }
  EXPECT_EQ(joint_frames, static_cast<size_t>(3 * sent));
  EXPECT_GE(gripper_frames, static_cast<size_t>(sent));
  std::printf("[measured] property: %d commands (%d sent, %d non-finite rejected), %zu joint frames and %zu gripper "
              "frames decoded on the arm side, all inside limits and step bounds\n",
              kCommands, sent, non_finite, joint_frames, gripper_frames);
}

TEST(PiperProperty, RejectPolicySendsNothingOutOfRange) {
  PiperArmConfig c = fast_config();
  c.out_of_range = OutOfRangePolicy::reject;
  SimArm s(c);
  ASSERT_TRUE(s.arm->start());
  ArmVector t = measured(*s.arm);
  ASSERT_EQ(s.arm->command(t), CommandResult::sent);
  sleep_ms(20);
  const uint64_t n = s.driver_end->stats().frames_sent;
  t[0] = 10.0;
  EXPECT_EQ(s.arm->command(t), CommandResult::rejected_out_of_range);
  EXPECT_EQ(s.driver_end->stats().frames_sent, n);
  EXPECT_EQ(s.arm->fault().cause, FaultCause::none);  // a clamp-worthy target is not a fault
}

}  // namespace
}  // namespace lewam::hal::test
