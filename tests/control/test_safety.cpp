// Safety layer against hostile actions: nothing outside the limits or above the step limit reaches the arm.
#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <random>

#include "lewam/control/fake_arm_system.h"
#include "lewam/control/safety.h"

using namespace lewam;
using namespace lewam::control;

namespace {
hal::DualVector mid(const hal::Limits& l) {
  hal::DualVector v{};
  for (size_t i = 0; i < 14; ++i) v[i] = 0.5 * (l.lower[i] + l.upper[i]);
  return v;
}
}  // namespace

TEST(Safety, HostileActionsNeverLeaveTheEnvelope) {
  FakeArmSystem arm;
  ASSERT_TRUE(arm.start().is_ok());
  SafetyLayer s(arm);
  const hal::Limits l = arm.limits();
  ASSERT_TRUE(s.init(mid(l)).is_ok());
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> wild(-1e6, 1e6);
  std::uniform_int_distribution<int> kind(0, 5);
  const double nan = std::numeric_limits<double>::quiet_NaN(), inf = std::numeric_limits<double>::infinity();
  hal::DualVector prev = s.last_target();
  uint64_t nonfinite = 0;
  for (int it = 0; it < 20000; ++it) {
    hal::DualVector a{};
    for (size_t i = 0; i < 14; ++i) {
      switch (kind(rng)) {
        case 0: a[i] = nan; break;
        case 1: a[i] = (it & 1) ? inf : -inf; break;
        case 2: a[i] = wild(rng); break;
        case 3: a[i] = l.upper[i] + 10; break;
        default: a[i] = prev[i] + 0.01 * wild(rng) * 1e-6; break;
      }
      if (kind(rng) < 4 && it % 3 == 0) a[i] = prev[i] + 0.001;  // mostly valid rows sometimes
    }
    bool finite = true;
    for (double v : a) finite = finite && std::isfinite(v);
    const uint16_t f = s.submit(a);
    const hal::DualVector& t = s.last_target();
    if (!finite) {
      ++nonfinite;
      EXPECT_TRUE(f & kSafetyNonFinite);
      EXPECT_EQ(t, prev);  // whole action rejected, last valid target held
    }
    for (size_t i = 0; i < 14; ++i) {
      ASSERT_GE(t[i], l.lower[i]);
      ASSERT_LE(t[i], l.upper[i]);
      ASSERT_LE(std::fabs(t[i] - prev[i]), l.max_step[i] * (1 + 1e-12));
    }
    prev = t;
  }
  EXPECT_EQ(s.counters().non_finite, nonfinite);
  EXPECT_GT(nonfinite, 0u);
  EXPECT_FALSE(arm.out_of_limits_seen());
  EXPECT_EQ(arm.rejected(), 0u);
  EXPECT_LE(arm.max_step_seen(), 0.1 + 1e-12);
}

TEST(Safety, ClampAndRateLimitFlags) {
  hal::Limits l = FakeArmConfig::default_limits();
  hal::DualVector prev = mid(l), out{};
  hal::DualVector p = prev;
  p[0] = prev[0] + 0.05;
  EXPECT_EQ(SafetyLayer::sanitize(p, prev, l, out), kSafetyNone);
  EXPECT_DOUBLE_EQ(out[0], p[0]);
  p[0] = prev[0] + 1.0;
  EXPECT_EQ(SafetyLayer::sanitize(p, prev, l, out), kSafetyRateLimited);
  EXPECT_DOUBLE_EQ(out[0], prev[0] + l.max_step[0]);
  p[0] = 100.0;
  EXPECT_EQ(SafetyLayer::sanitize(p, prev, l, out), kSafetyClamped | kSafetyRateLimited);
  p[0] = prev[0];
  p[7] = -std::numeric_limits<double>::infinity();
  EXPECT_EQ(SafetyLayer::sanitize(p, prev, l, out), kSafetyNonFinite);
  EXPECT_EQ(out, prev);
}

TEST(Safety, ConfigTightensLimitsAndRefusesDegenerate) {
  FakeArmSystem arm;
  ASSERT_TRUE(arm.start().is_ok());
  SafetyConfig cfg;
  hal::DualVector up = arm.limits().upper;
  up[0] = 0.5;
  cfg.upper = up;
  cfg.max_step_scale = 0.5;
  SafetyLayer s(arm, cfg);
  ASSERT_TRUE(s.init(mid(arm.limits())).is_ok());
  EXPECT_DOUBLE_EQ(s.limits().upper[0], 0.5);
  EXPECT_DOUBLE_EQ(s.limits().max_step[0], 0.05);

  SafetyConfig bad;
  hal::DualVector lo = arm.limits().lower;
  lo[9] = 10.0;  // above the upper limit of right.j3
  bad.lower = lo;
  SafetyLayer s2(arm, bad);
  Status st = s2.init(mid(arm.limits()));
  ASSERT_FALSE(st.is_ok());
  EXPECT_NE(st.message().find("right.j3"), std::string::npos) << st.message();
}

TEST(Safety, SeedIsTheMeasuredPoseAndHoldResendsIt) {
  FakeArmSystem arm;
  ASSERT_TRUE(arm.start().is_ok());
  SafetyLayer s(arm);
  hal::DualVector m = mid(arm.limits());
  m[1] = 1.234;
  ASSERT_TRUE(s.init(m).is_ok());
  EXPECT_EQ(s.last_target(), m);
  EXPECT_EQ(s.hold_last() & kSafetyHeld, kSafetyHeld);
  EXPECT_EQ(arm.last_command(), m);
  s.stop_streaming();
  EXPECT_FALSE(arm.streaming());
  EXPECT_TRUE(s.hold_last() & kSafetyHalRefused);
}
