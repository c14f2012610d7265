// SafetyLayer geometry check: random and adversarial joint commands never reach the arm when they
// violate the geometry (checked independently on every command the arm receives); a chunk that sweeps an arm into
// the table is held before contact and the rollout stops with StopReason::geometry; arm-to-arm approach is
// rejected; consecutive rejections stop; bad geometry configs are start-up errors naming the field.
#include <gtest/gtest.h>

#include <atomic>
#include <cmath>
#include <limits>
#include <random>

#include "fake_policy.h"
#include "lewam/control/fake_arm_system.h"
#include "lewam/control/safety.h"
#include "lewam/geometry/arm_geometry.h"
#include "rollout_fixture.h"

using namespace lewam;
using namespace lewam::control;
namespace geo = lewam::geometry;

namespace {

geo::JointVector arm_joints(const hal::DualVector& t, int arm) {
  geo::JointVector q;
  for (int j = 0; j < 6; ++j) q[j] = t[static_cast<size_t>(arm * hal::kDofPerArm + j)];
  return q;
}

geo::GeometryVerdict check(const geo::ArmGeometry& g, const hal::DualVector& t) {
  return g.check(arm_joints(t, 0), arm_joints(t, 1));
}

// Forwards to a FakeArmSystem and checks every received target against an independent ArmGeometry.
class CheckingArm final : public hal::ArmSystem {
 public:
  CheckingArm(const FakeArmConfig& fc, const geo::GeometryConfig& gc) : arm_(fc), geo_(gc) {}
  Status start() override { return arm_.start(); }
  bool read_state(hal::DualArmState& out) const noexcept override { return arm_.read_state(out); }
  hal::CommandResult command(const hal::DualVector& target) noexcept override {
    received_.fetch_add(1);
    const geo::GeometryVerdict v = check(geo_, target);
    if (!v.ok()) violations_.fetch_add(1);
    if (v.ok()) {
      // lowest point of any moving capsule above the table (m), over the whole run
      std::array<std::array<geo::Segment, geo::kNumLinks>, 2> w;
      geo_.world_segments(arm_joints(target, 0), arm_joints(target, 1), w);
      double low = min_height_.load();
      for (int a = 0; a < 2; ++a)
        for (int l = geo::kLinkUpperArm; l < geo::kNumLinks; ++l)
          low = std::min(low, std::min(w[a][l].p.z(), w[a][l].q.z()) - geo_.config().radius[l]);
      min_height_.store(low);
    }
    return arm_.command(target);
  }
  void hold() noexcept override { arm_.hold(); }
  Status shutdown(hal::StopMode mode) override { return arm_.shutdown(mode); }
  hal::Limits limits() const override { return arm_.limits(); }
  void latch_fault(hal::FaultCause cause) noexcept override { arm_.latch_fault(cause); }

  FakeArmSystem& fake() { return arm_; }
  uint64_t received() const { return received_.load(); }
  uint64_t violations() const { return violations_.load(); }
  double min_height() const { return min_height_.load(); }

 private:
  FakeArmSystem arm_;
  geo::ArmGeometry geo_;
  std::atomic<uint64_t> received_{0}, violations_{0};
  std::atomic<double> min_height_{std::numeric_limits<double>::infinity()};
};

hal::DualVector pose(const geo::JointVector& l, const geo::JointVector& r) {
  hal::DualVector v{};
  for (int j = 0; j < 6; ++j) {
    v[static_cast<size_t>(j)] = l[j];
    v[static_cast<size_t>(7 + j)] = r[j];
  }
  v[6] = v[13] = 0.03;
  return v;
}

geo::JointVector J(double a, double b, double c, double d, double e, double f) {
  geo::JointVector q;
  q << a, b, c, d, e, f;
  return q;
}

const hal::DualVector kStart = pose(J(0, 0.5, -0.5, 0, 0, 0), J(0, 0.5, -0.5, 0, 0, 0));

FakeArmConfig arm_at(const hal::DualVector& q) {
  FakeArmConfig c;
  c.initial = q;
  return c;
}

}  // namespace

TEST(SafetyGeometry, RandomAndAdversarialCommandsNeverSendAViolation) {
  const geo::GeometryConfig gc;  // platform defaults
  CheckingArm arm(arm_at(kStart), gc);
  ASSERT_TRUE(arm.start().is_ok());
  SafetyConfig sc;
  sc.geometry = gc;
  sc.geometry->max_consecutive_rejections = 1'000'000;  // keep going: this test is about what is sent
  SafetyLayer s(arm, sc);
  ASSERT_TRUE(s.init(kStart).is_ok());
  const hal::Limits lim = arm.limits();
  std::mt19937_64 rng(13);
  std::uniform_real_distribution<double> u01(0, 1);
  std::uniform_int_distribution<int> kind(0, 6);
  const double nan = std::numeric_limits<double>::quiet_NaN();
  // Adversarial goals: into the table (shoulder forward, elbow open, wrist down), arms turned toward each other,
  // out of the box backward and upward, limits, and random poses; the proposal walks toward the goal.
  const hal::DualVector goals[] = {
      pose(J(0, 2.6, -0.3, 0, 1.2, 0), J(0, 0.5, -0.5, 0, 0, 0)),
      pose(J(0, 0.5, -0.5, 0, 0, 0), J(0.3, 2.8, -0.2, 0, 1.2, 0)),
      pose(J(-1.57, 1.3, -0.4, 0, 0, 0), J(1.57, 1.3, -0.4, 0, 0, 0)),
      pose(J(-1.0, 1.8, -0.2, 0, 0.5, 0), J(1.0, 1.8, -0.2, 0, 0.5, 0)),
      pose(J(2.6, 0.0, -2.9, 1.7, 1.2, 2.0), J(-2.6, 0.0, -2.9, -1.7, -1.2, -2.0)),
      pose(J(0, 3.1, 0, 0, 1.2, 0), J(0, 3.1, 0, 0, -1.2, 0)),
  };
  hal::DualVector goal = goals[0];
  uint64_t rejected = 0, accepted = 0;
  for (int it = 0; it < 30000; ++it) {
    if (it % 150 == 0) {
      const int k = kind(rng);
      if (k < 6) {
        goal = goals[k];
      } else {
        for (size_t i = 0; i < 14; ++i) goal[i] = lim.lower[i] + u01(rng) * (lim.upper[i] - lim.lower[i]);
      }
    }
    hal::DualVector p = goal;
    if (it % 11 == 0) p[static_cast<size_t>(it % 14)] = nan;
    if (it % 7 == 0) {  // a wild jump now and then (rate-limited, then checked)
      for (size_t i = 0; i < 14; ++i) p[i] = (u01(rng) - 0.5) * 20;
    }
    const hal::DualVector before = s.last_target();
    const uint16_t f = s.submit(p);
    if (f & kSafetyGeometry) {
      ++rejected;
      EXPECT_TRUE(f & kSafetyHeld);
      ASSERT_EQ(s.last_target(), before);  // held: the last safe target
    } else if (!(f & kSafetyNonFinite)) {
      ++accepted;
    }
    ASSERT_TRUE(check(geo::ArmGeometry(gc), s.last_target()).ok());
  }
  EXPECT_EQ(arm.violations(), 0u);
  EXPECT_EQ(arm.received(), 30000u);
  EXPECT_GT(rejected, 500u);
  EXPECT_GT(accepted, 5000u);
  EXPECT_EQ(s.counters().geometry, rejected);
  EXPECT_GE(arm.min_height(), 0.0);
}

TEST(SafetyGeometry, ArmToArmApproachIsRejected) {
  geo::GeometryConfig gc;
  CheckingArm arm(arm_at(kStart), gc);
  ASSERT_TRUE(arm.start().is_ok());
  SafetyConfig sc;
  sc.geometry = gc;
  SafetyLayer s(arm, sc);
  ASSERT_TRUE(s.init(kStart).is_ok());
  // Both arms reach out and turn toward each other a little more every tick.
  bool rejected = false;
  for (int it = 0; it < 200 && !rejected; ++it) {
    const double yaw = std::min(1.57, 0.02 * it);
    const uint16_t f = s.submit(pose(J(-yaw, 1.3, -0.4, 0, 0, 0), J(yaw, 1.3, -0.4, 0, 0, 0)));
    rejected = f & kSafetyGeometry;
  }
  ASSERT_TRUE(rejected);
  const geo::GeometryVerdict& v = s.last_geometry_rejection();
  EXPECT_EQ(v.check, geo::GeometryCheck::clearance);
  EXPECT_LT(v.distance, gc.clearance);
  EXPECT_EQ(arm.violations(), 0u);
  // What was sent keeps the clearance.
  std::array<std::array<geo::Segment, geo::kNumLinks>, 2> w;
  geo::ArmGeometry(gc).world_segments(arm_joints(s.last_target(), 0), arm_joints(s.last_target(), 1), w);
  for (int i = 0; i < geo::kNumLinks; ++i)
    for (int j = 0; j < geo::kNumLinks; ++j)
      EXPECT_GE(geo::segment_distance(w[0][i], w[1][j]) - gc.radius[i] - gc.radius[j], gc.clearance);
}

TEST(SafetyGeometry, ConsecutiveRejectionsRequestTheStop) {
  geo::GeometryConfig gc;
  gc.max_consecutive_rejections = 3;
  FakeArmSystem arm(arm_at(kStart));
  ASSERT_TRUE(arm.start().is_ok());
  SafetyConfig sc;
  sc.geometry = gc;
  SafetyLayer s(arm, sc);
  ASSERT_TRUE(s.init(kStart).is_ok());
  // A tight box in front of the start pose: moving j2 forward by one step leaves it.
  geo::GeometryConfig tight = gc;
  const hal::DualVector bad = pose(J(0, 0.6, -0.5, 0, 0, 0), J(0, 0.5, -0.5, 0, 0, 0));
  ASSERT_TRUE(check(geo::ArmGeometry(gc), bad).ok());
  std::array<std::array<geo::Segment, geo::kNumLinks>, 2> w0, w1;
  geo::ArmGeometry(gc).world_segments(arm_joints(kStart, 0), arm_joints(kStart, 1), w0);
  geo::ArmGeometry(gc).world_segments(arm_joints(bad, 0), arm_joints(bad, 1), w1);
  // j2 forward moves the tool tip (the arm's foremost point) forward: a box face between the two rejects `bad`.
  const double r = gc.radius[geo::kLinkTool];
  const double x0 = std::max(w0[0][geo::kLinkTool].p.x(), w0[0][geo::kLinkTool].q.x()) + r;
  const double x1 = std::max(w1[0][geo::kLinkTool].p.x(), w1[0][geo::kLinkTool].q.x()) + r;
  ASSERT_LT(x0 + 1e-3, x1);
  tight.workspace[0].hi.x() = 0.5 * (x0 + x1);
  SafetyConfig tc;
  tc.geometry = tight;
  SafetyLayer t(arm, tc);
  ASSERT_TRUE(t.init(kStart).is_ok());
  EXPECT_TRUE(t.submit(bad) & kSafetyGeometry);
  EXPECT_TRUE(t.submit(bad) & kSafetyGeometry);
  EXPECT_FALSE(t.geometry_stop_requested());
  EXPECT_FALSE(t.submit(kStart) & kSafetyGeometry);  // an accepted target resets the run
  EXPECT_TRUE(t.submit(bad) & kSafetyGeometry);
  EXPECT_TRUE(t.submit(bad) & kSafetyGeometry);
  EXPECT_FALSE(t.geometry_stop_requested());
  EXPECT_TRUE(t.submit(bad) & kSafetyGeometry);
  EXPECT_TRUE(t.geometry_stop_requested());
  EXPECT_EQ(t.counters().geometry, 5u);
  EXPECT_EQ(t.last_geometry_rejection().check, geo::GeometryCheck::workspace);
  EXPECT_EQ(t.last_geometry_rejection().link, geo::kLinkTool);
  EXPECT_EQ(arm.last_command(), kStart);
}

TEST(SafetyGeometry, BadGeometryConfigIsAStartUpErrorNamingTheField) {
  FakeArmSystem arm(arm_at(kStart));
  ASSERT_TRUE(arm.start().is_ok());
  geo::GeometryConfig gc;
  gc.radius[geo::kLinkForearm] = -0.01;
  SafetyConfig sc;
  sc.geometry = gc;
  SafetyLayer s(arm, sc);
  const Status st = s.init(kStart);
  ASSERT_FALSE(st.is_ok());
  EXPECT_NE(st.message().find("link_radii.forearm"), std::string::npos) << st.message();
  gc = {};
  gc.workspace[1].lo.y() = 1.0;  // above hi
  sc.geometry = gc;
  SafetyLayer s2(arm, sc);
  const Status st2 = s2.init(kStart);
  ASSERT_FALSE(st2.is_ok());
  EXPECT_NE(st2.message().find("right_workspace"), std::string::npos) << st2.message();
}

// A policy whose chunks sweep the left arm down into the table: the safety layer holds it before contact,
// the rollout stops with StopReason::geometry (arms holding), and the summary counts the rejections.
TEST(SafetyGeometry, ChunkSweepingIntoTheTableIsHeldBeforeContact) {
  test::FakePolicyConfig pc;
  pc.latency_ns = 30'000'000;
  pc.amplitude = 0.02;
  pc.base = pose(J(0, 2.6, -0.3, 0, 1.2, 0), J(0, 0.5, -0.5, 0, 0, 0));
  const geo::GeometryConfig gc;
  ASSERT_EQ(check(geo::ArmGeometry(gc), pc.base).check, geo::GeometryCheck::table);
  test::FakePolicy policy(pc);
  CheckingArm arm(arm_at(kStart), gc);
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = test::synthetic_cameras();
  ASSERT_TRUE(cams);
  RolloutConfig cfg = test::short_config(5.0);
  cfg.safety.geometry = gc;
  cfg.screen_chunks = false;  // the per-tick check behind the chunk screening (which would refuse these whole)
  Rollout r(policy, arm, *cams, cfg);
  auto rep = test::run_with(r);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  const Summary& s = rep->summary;
  std::printf("%s", s.to_text().c_str());
  EXPECT_EQ(s.stop_reason, StopReason::geometry);
  EXPECT_GE(s.safety_geometry, static_cast<uint64_t>(gc.max_consecutive_rejections));
  EXPECT_LT(s.stop_after_start_s, 4.0);
  EXPECT_EQ(arm.violations(), 0u);
  EXPECT_GE(arm.min_height(), gc.table_height);
  EXPECT_GT(arm.received(), 10u);
  EXPECT_EQ(rep->shutdown_mode, hal::StopMode::hold);
  EXPECT_FALSE(arm.fake().streaming());
  const WatchdogEvent* e = test::find_event(s, WatchdogEventKind::geometry);
  ASSERT_NE(e, nullptr);
  EXPECT_EQ(e->geometry_check, static_cast<uint8_t>(geo::GeometryCheck::table));
  EXPECT_EQ(e->arm, 0);
  EXPECT_LT(e->distance_m, 0.0f);
  EXPECT_NE(s.to_text().find("geometry rejected"), std::string::npos);
}

TEST(SafetyGeometry, DefaultGeometryAcceptsTheFakePolicyRollout) {
  test::FakePolicyConfig pc;
  pc.latency_ns = 50'000'000;
  test::FakePolicy policy(pc);
  const geo::GeometryConfig gc;
  CheckingArm arm(arm_at(pc.base), gc);
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = test::synthetic_cameras();
  ASSERT_TRUE(cams);
  RolloutConfig cfg = test::short_config(1.5);
  cfg.safety.geometry = gc;
  Rollout r(policy, arm, *cams, cfg);
  auto rep = test::run_with(r);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  EXPECT_EQ(rep->summary.stop_reason, StopReason::duration_elapsed);
  EXPECT_EQ(rep->summary.safety_geometry, 0u);
  EXPECT_EQ(arm.violations(), 0u);
}
