// Deterministic unit tests: limit validation / intersection / clamping, the watchdog on a synthetic clock, the
// write-failure tracker, the seqlock, and the shared FaultCause names.
#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <thread>

#include "lewam/hal/arm_limits.h"
#include "lewam/hal/seqlock.h"
#include "lewam/hal/watchdog.h"

namespace lewam::hal {
namespace {

constexpr int64_t ms = 1'000'000;

TEST(ArmLimits, DefaultsAreTheSdkColumn) {
  ArmLimits l;
  EXPECT_TRUE(l.validate("defaults"));
  EXPECT_NEAR(l.upper[0] * 180 / M_PI, 150.0, 1e-9);
  EXPECT_NEAR(l.lower[2] * 180 / M_PI, -170.0, 1e-9);
  EXPECT_NEAR(l.upper[5] * 180 / M_PI, 120.0, 1e-9);
  EXPECT_NEAR(l.upper[4] * 180 / M_PI, 70.0, 1e-9);
}

TEST(ArmLimits, DegenerateIsRefused) {
  ArmLimits l;
  l.lower[2] = l.upper[2];
  Status s = l.validate("cfg");
  ASSERT_FALSE(s);
  EXPECT_NE(s.message().find("j3"), std::string::npos) << s.message();
  ArmLimits m;
  m.max_step[6] = 0.0;
  EXPECT_FALSE(m.validate("cfg"));
  ArmLimits n;
  n.upper[0] = NAN;
  EXPECT_FALSE(n.validate("cfg"));
}

TEST(ArmLimits, IntersectNarrowsAndKeepsDegenerateReports) {
  ArmLimits c;
  std::array<ReportedJointLimit, 6> rep{};
  rep[0] = {true, -3.0, 1.0, 3.0};
  rep[1] = {true, 0.2, 0.2, 3.0};
  ArmLimits r = intersect(c, rep);
  EXPECT_DOUBLE_EQ(r.lower[0], c.lower[0]);
  EXPECT_DOUBLE_EQ(r.upper[0], 1.0);
  EXPECT_FALSE(r.validate("x"));
  EXPECT_DOUBLE_EQ(r.upper[3], c.upper[3]);  // not reported: configured value
}

TEST(ArmLimits, ClampRangeThenStep) {
  ArmLimits l;
  ArmVector prev{0, 0.5, -0.5, 0, 0, 0, 0.01}, out{};
  ArmVector t{5.0, 0.52, -0.5, -0.3, 0, 0, 0.5};
  ClampResult c = clamp_target(l, prev, t, out);
  EXPECT_TRUE(c.finite);
  EXPECT_TRUE(c.range_clamped);
  EXPECT_TRUE(c.step_clamped);
  EXPECT_DOUBLE_EQ(out[0], 0.1);
  EXPECT_DOUBLE_EQ(out[1], 0.52);
  EXPECT_DOUBLE_EQ(out[3], -0.1);
  EXPECT_NEAR(out[6], 0.01 + l.max_step[6], 1e-15);
  t[2] = -INFINITY;
  c = clamp_target(l, prev, t, out);
  EXPECT_FALSE(c.finite);
  EXPECT_EQ(c.first_bad, 2);
}

TEST(Watchdog, FrameAgesUseSpecThresholds) {
  Watchdog w;
  w.arm(1000 * ms, true);
  EXPECT_EQ(w.check(1100 * ms).cause, FaultCause::none);
  EXPECT_TRUE(w.check(1100 * ms).degraded);  // > 50 ms
  for (int s = 0; s < kWatchSlots; ++s) w.on_frame(static_cast<WatchSlot>(s), 1150 * ms);
  EXPECT_EQ(w.check(1350 * ms).cause, FaultCause::none);  // exactly 200 ms: not yet
  WatchdogVerdict v = w.check(1351 * ms);
  EXPECT_EQ(v.cause, FaultCause::feedback_stale);
  EXPECT_EQ(v.detail, 0x2A5u);
  // Driver feedback: 500 ms.
  Watchdog d;
  d.arm(0, false);
  for (int t = 0; t <= 600; t += 5)
    for (int s = 0; s <= static_cast<int>(WatchSlot::status); ++s) d.on_frame(static_cast<WatchSlot>(s), t * ms);
  EXPECT_EQ(d.check(500 * ms).cause, FaultCause::none);
  v = d.check(501 * ms);
  EXPECT_EQ(v.cause, FaultCause::feedback_stale);
  EXPECT_EQ(v.detail, 0x261u);
}

TEST(Watchdog, GripperOnlyWhenFitted) {
  Watchdog w;
  w.arm(0, false);
  for (int s = 0; s < static_cast<int>(WatchSlot::gripper); ++s) w.on_frame(static_cast<WatchSlot>(s), 900 * ms);
  EXPECT_EQ(w.check(1000 * ms).cause, FaultCause::none);
  w.arm(0, true);
  for (int s = 0; s < static_cast<int>(WatchSlot::gripper); ++s) w.on_frame(static_cast<WatchSlot>(s), 900 * ms);
  EXPECT_EQ(w.check(1000 * ms).detail, 0x2A8u);
}

TEST(Watchdog, BusOffImmediateEvenUnarmed) {
  Watchdog w;
  w.on_bus_off(5 * ms);
  EXPECT_EQ(w.check(5 * ms).cause, FaultCause::bus_off);
}

TEST(Watchdog, ErrorPassivePersistsOver100ms) {
  Watchdog w;
  w.on_error_passive(true, 0);
  EXPECT_EQ(w.check(100 * ms).cause, FaultCause::none);
  EXPECT_EQ(w.check(101 * ms).cause, FaultCause::error_passive);
  w.on_error_passive(false, 102 * ms);
  EXPECT_EQ(w.check(500 * ms).cause, FaultCause::none);
}

TEST(Watchdog, AckErrorsWithoutAnyFrameFault) {
  Watchdog w;
  w.on_ack_error(0);
  EXPECT_EQ(w.check(50 * ms).cause, FaultCause::none);
  w.on_data_frame();  // the arm is talking: somebody ACKs
  EXPECT_EQ(w.check(200 * ms).cause, FaultCause::none);
  w.on_ack_error(300 * ms);
  WatchdogVerdict v = w.check(401 * ms);
  EXPECT_EQ(v.cause, FaultCause::error_passive);
  EXPECT_EQ(v.detail, 0xACCu);
}

TEST(Watchdog, RxOverflowRepeatedWithinWindow) {
  Watchdog w;
  w.on_rx_overflow(0);
  EXPECT_EQ(w.check(1 * ms).cause, FaultCause::none);
  w.on_rx_overflow(1500 * ms);  // outside the 1 s window
  EXPECT_EQ(w.check(1500 * ms).cause, FaultCause::none);
  w.on_rx_overflow(1600 * ms);
  EXPECT_EQ(w.check(1600 * ms).cause, FaultCause::rx_overflow);
}

TEST(WriteFailTracker, ThreeInARowOrLongerThan100ms) {
  WatchdogConfig c;
  WriteFailTracker t;
  EXPECT_FALSE(t.on_result(false, 105, 0, c));
  EXPECT_FALSE(t.on_result(false, 105, 1 * ms, c));
  EXPECT_TRUE(t.on_result(false, 105, 2 * ms, c));
  WriteFailTracker u;
  EXPECT_FALSE(u.on_result(false, 105, 0, c));
  EXPECT_FALSE(u.on_result(true, 0, 10 * ms, c));  // a success resets the run
  EXPECT_FALSE(u.on_result(false, 105, 20 * ms, c));
  EXPECT_FALSE(u.run_expired(120 * ms, c));
  EXPECT_TRUE(u.run_expired(121 * ms, c));
  EXPECT_TRUE(u.on_result(false, 105, 121 * ms, c));
  EXPECT_EQ(u.last_errno(), 105);
}

TEST(Seqlock, ConcurrentReadersSeeConsistentSnapshots) {
  struct P {
    uint64_t a, b, c, d;
  };
  Seqlock<P> s;
  std::atomic<bool> stop{false};
  std::thread w([&] {
    // Far faster than the receive thread's ~1 kHz publication rate, but not a store-only spin that would starve
    // every reader (a seqlock reader retries while a write is in progress).
    for (uint64_t i = 1; !stop.load(); ++i) {
      s.store(P{i, i * 3, i * 5, i * 7});
      if (i % 4 == 0) std::this_thread::yield();
    }
  });
  int bad = 0, reads = 0;
  for (int k = 0; k < 20000; ++k) {
    P p;
    if (!s.load(p)) continue;
    ++reads;
    if (p.b != p.a * 3 || p.c != p.a * 5 || p.d != p.a * 7) ++bad;
  }
  stop.store(true);
  w.join();
  EXPECT_EQ(bad, 0);
  EXPECT_GT(reads, 0);
}

// A writer that loses its core half-way through a store must not make readers fail or wait: they keep copying the
// last published snapshot. (A one-slot seqlock fails every load here, after max_tries.)
TEST(Seqlock, AHalfDoneWriteLeavesReadersTheLastPublishedSnapshot) {
  struct P {
    uint64_t a, b;
  };
  Seqlock<P> s;
  s.store(P{1, 2});
  const uint64_t v = s.version();
  s.stage(P{3, 4});  // the writer stops here
  P p{};
  ASSERT_TRUE(s.load(p, 1));
  EXPECT_EQ(p.a, 1u);
  EXPECT_EQ(p.b, 2u);
  EXPECT_EQ(s.version(), v);
  s.publish();
  ASSERT_TRUE(s.load(p, 1));
  EXPECT_EQ(p.a, 3u);
  EXPECT_EQ(p.b, 4u);
  EXPECT_EQ(s.version(), v + 1);
  // And the slot written next is the other one: the snapshot just published stays readable while it is staged.
  s.stage(P{5, 6});
  ASSERT_TRUE(s.load(p, 1));
  EXPECT_EQ(p.a, 3u);
}

TEST(FaultCause, NamesAreDistinct) {
  EXPECT_STREQ(to_string(FaultCause::other_arm), "other_arm");
  EXPECT_STREQ(to_string(FaultCause::feedback_stale), "feedback_stale");
  DualArmState s;
  s.arm[1].q[2] = 0.5;
  s.arm[1].gripper_m = 0.03;
  s.arm[0].gripper_m = 0.01;
  DualVector v = s.measured();
  EXPECT_DOUBLE_EQ(v[9], 0.5);
  EXPECT_DOUBLE_EQ(v[13], 0.03);
  EXPECT_DOUBLE_EQ(v[6], 0.01);
}

}  // namespace
}  // namespace lewam::hal
