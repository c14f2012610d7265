// lewam_geometry: hand-derived Piper poses, segment distances (parallel, degenerate, random vs brute force), the
// capsule checks with the platform defaults, and the config parser's errors.
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "lewam/geometry/arm_geometry.h"
#include "lewam/geometry/geometry_config.h"
#include "lewam/geometry/piper_kinematics.h"

namespace g = lewam::geometry;
using Eigen::Vector3d;

namespace {

g::JointVector J(double a, double b, double c, double d, double e, double f) {
  g::JointVector q;
  q << a, b, c, d, e, f;
  return q;
}

void expect_near(const Vector3d& got, const Vector3d& want, double tol = 1e-12) {
  EXPECT_NEAR(got.x(), want.x(), tol);
  EXPECT_NEAR(got.y(), want.y(), tol);
  EXPECT_NEAR(got.z(), want.z(), tol);
}

}  // namespace

// Zero pose, derived by hand from the DH table (modified DH, T = RotX(alpha) TransX(a) RotZ(theta) TransZ(d)):
//   th2 = -172.22 deg, th3 = -102.78 deg; RotX(-90 deg) maps (x, y, z) -> (x, z, -y).
//   O1 = (0, 0, d1) = (0, 0, 0.123); O2 = O1 (a1 = d2 = 0).
//   x2 = RotX(-90)(cos th2, sin th2, 0) = (cos th2, 0, -sin th2)          -> O3 = O2 + a2 x2
//   th2 + th3 = -275 deg == 85 deg: x3 = (cos 85, 0, -sin 85), z4 = R3 RotX(90) z = (sin 85, 0, cos 85)
//   O4 = O3 + a3 x3 + d4 z4; O5 = O4 (a4 = d5 = 0); z6 = z5' ... = z4 at q = 0, O6 = O4 + d6 z4
//   => O6 = (0.056113, 0, 0.213268) m: the SDK's init_pos (56.128, 0, 213.266) mm to 0.02 mm.
TEST(PiperFk, ZeroPoseByHand) {
  std::array<Eigen::Isometry3d, 6> f;
  g::piper_frames(J(0, 0, 0, 0, 0, 0), f);
  const double th2 = -172.22 * g::kDeg, s85 = std::sin(85 * g::kDeg), c85 = std::cos(85 * g::kDeg);
  const Vector3d o1(0, 0, 0.123);
  const Vector3d o3 = o1 + 0.28503 * Vector3d(std::cos(th2), 0, -std::sin(th2));
  const Vector3d z4(s85, 0, c85);
  const Vector3d o4 = o3 + -0.02198 * Vector3d(c85, 0, -s85) + 0.25075 * z4;
  const Vector3d o6 = o4 + 0.091 * z4;
  expect_near(f[0].translation(), o1);
  expect_near(f[1].translation(), o1);
  expect_near(f[2].translation(), o3);
  expect_near(f[3].translation(), o4);
  expect_near(f[4].translation(), o4);
  expect_near(f[5].translation(), o6);
  expect_near(f[5].linear().col(2), z4);
  expect_near(o6, Vector3d(0.056128, 0, 0.213266), 2e-5);  // the SDK's documented init_pos
  const Vector3d r = g::rpy(f[5].linear());                 // SDK init_pos rpy: (0, 85, 0) deg
  EXPECT_NEAR(r.x(), 0, 1e-12);
  EXPECT_NEAR(r.y(), 85 * g::kDeg, 1e-12);
  EXPECT_NEAR(r.z(), 0, 1e-12);
}

// q2 = 172.22 deg, q3 = 102.78 deg cancel the offsets: th2 = th3 = 0. Then R2 = R3 = RotX(-90): x2 = x3 = (1,0,0),
// z4 = RotX(-90)(0,-1,0) = (0,0,1). O3 = (a2, 0, d1), O4 = (a2 + a3, 0, d1 + d4), O6 = O4 + (0, 0, d6):
//   O6 = (0.28503 - 0.02198, 0, 0.123 + 0.25075 + 0.091) = (0.26305, 0, 0.46475); with q1 = 90 deg the whole arm
//   turns about z: (0, 0.26305, 0.46475).
TEST(PiperFk, OffsetsCancelledByHand) {
  std::array<Eigen::Isometry3d, 6> f;
  g::piper_frames(J(0, 172.22 * g::kDeg, 102.78 * g::kDeg, 0, 0, 0), f);
  expect_near(f[2].translation(), Vector3d(0.28503, 0, 0.123));
  expect_near(f[3].translation(), Vector3d(0.26305, 0, 0.37375));
  expect_near(f[5].translation(), Vector3d(0.26305, 0, 0.46475));
  expect_near(f[5].linear().col(2), Vector3d(0, 0, 1));
  expect_near(g::piper_fk(J(g::kPi / 2, 172.22 * g::kDeg, 102.78 * g::kDeg, 0, 0, 0)).translation(),
              Vector3d(0, 0.26305, 0.46475));
  // Joints 4 and 6 turn about the wrist axis z4 = z6 here: the flange position does not move.
  expect_near(g::piper_fk(J(0, 172.22 * g::kDeg, 102.78 * g::kDeg, 0.7, 0, -1.1)).translation(),
              Vector3d(0.26305, 0, 0.46475));
}

TEST(PiperFk, RpyRoundTrip) {
  std::mt19937_64 rng(3);
  std::uniform_real_distribution<double> u(-1.5, 1.5);
  for (int i = 0; i < 100; ++i) {
    const double r = u(rng) * 2, p = u(rng), y = u(rng) * 2;
    const Vector3d v = g::rpy(g::from_rpy(r, p, y));
    EXPECT_NEAR(v.x(), r, 1e-9);
    EXPECT_NEAR(v.y(), p, 1e-9);
    EXPECT_NEAR(v.z(), y, 1e-9);
  }
}

TEST(SegmentDistance, Cases) {
  using S = g::Segment;
  // Crossing at right angles, 1 apart.
  EXPECT_NEAR(g::segment_distance(S{{-1, 0, 0}, {1, 0, 0}}, S{{0, -1, 1}, {0, 1, 1}}), 1.0, 1e-15);
  // Parallel, overlapping.
  EXPECT_NEAR(g::segment_distance(S{{0, 0, 0}, {1, 0, 0}}, S{{0.5, 0.3, 0}, {2, 0.3, 0}}), 0.3, 1e-15);
  // Parallel, disjoint along the axis: end to end.
  EXPECT_NEAR(g::segment_distance(S{{0, 0, 0}, {1, 0, 0}}, S{{3, 0.4, 0}, {2, 0.4, 0}}), std::hypot(1.0, 0.4), 1e-15);
  // Collinear, disjoint.
  EXPECT_NEAR(g::segment_distance(S{{0, 0, 0}, {1, 0, 0}}, S{{2.5, 0, 0}, {4, 0, 0}}), 1.5, 1e-15);
  // Degenerate: point-point, point-segment, segment-point.
  EXPECT_NEAR(g::segment_distance(S{{1, 2, 3}, {1, 2, 3}}, S{{1, 2, 5}, {1, 2, 5}}), 2.0, 1e-15);
  EXPECT_NEAR(g::segment_distance(S{{0, 0, 1}, {0, 0, 1}}, S{{-1, 0, 0}, {1, 0, 0}}), 1.0, 1e-15);
  EXPECT_NEAR(g::segment_distance(S{{-1, 0, 0}, {1, 0, 0}}, S{{5, 0, 1}, {5, 0, 1}}), std::hypot(4.0, 1.0), 1e-15);
  // Touching, identical.
  EXPECT_NEAR(g::segment_distance(S{{0, 0, 0}, {1, 1, 1}}, S{{0, 0, 0}, {1, 1, 1}}), 0.0, 1e-15);
  EXPECT_NEAR(g::segment_distance(S{{0, 0, 0}, {1, 0, 0}}, S{{1, 0, 0}, {1, 1, 0}}), 0.0, 1e-15);
  // Nearly parallel (denominator ~ 0).
  EXPECT_NEAR(g::segment_distance(S{{0, 0, 0}, {1, 0, 0}}, S{{0, 0.2, 0}, {1, 0.2 + 1e-12, 0}}), 0.2, 1e-11);
}

TEST(SegmentDistance, RandomAgainstBruteForce) {
  std::mt19937_64 rng(11);
  std::uniform_real_distribution<double> u(-1, 1);
  auto rv = [&] { return Vector3d(u(rng), u(rng), u(rng)); };
  for (int it = 0; it < 300; ++it) {
    g::Segment a{rv(), rv()}, b{rv(), rv()};
    if (it % 5 == 0) b.q = b.p + 0.7 * (a.q - a.p);  // parallel
    if (it % 7 == 0) a.q = a.p;                        // degenerate
    const double d = g::segment_distance(a, b);
    // Brute force on a grid, then a local refinement: the true minimum is never above the grid's.
    double best = INFINITY;
    const int n = 200;
    for (int i = 0; i <= n; ++i) {
      const Vector3d pa = a.p + (a.q - a.p) * (double(i) / n);
      // exact distance of a point to segment b
      const Vector3d e = b.q - b.p;
      const double t = e.squaredNorm() > 0 ? std::clamp((pa - b.p).dot(e) / e.squaredNorm(), 0.0, 1.0) : 0.0;
      best = std::min(best, (pa - (b.p + t * e)).norm());
    }
    EXPECT_LE(d, best + 1e-12);
    EXPECT_GE(d, best - 0.02);  // the grid step on a is <= 2/200 * |a| ~ 0.017
  }
}

TEST(ArmGeometry, DefaultsAcceptStartAndRestPoses) {
  const g::ArmGeometry geo;
  ASSERT_EQ(geo.config().validate(), "");
  for (const auto& q : {J(0, 0.5, -0.5, 0, 0, 0), J(0, 0, 0, 0, 0, 0), J(0, 1.2, -0.8, 0, 0.6, 0)}) {
    const g::GeometryVerdict v = geo.check(q, q);
    EXPECT_TRUE(v.ok()) << g::to_string(v.check) << " arm " << int(v.arm) << " " << g::link_name(v.link) << " "
                        << v.distance;
  }
}

TEST(ArmGeometry, TableWorkspaceClearance) {
  const g::ArmGeometry geo;
  const auto start = J(0, 0.5, -0.5, 0, 0, 0);
  // Shoulder far forward and the elbow folded down: the gripper goes into the table.
  const g::GeometryVerdict t = geo.check(J(0, 2.2, -0.6, 0, 1.0, 0), start);
  EXPECT_EQ(t.check, g::GeometryCheck::table);
  EXPECT_EQ(t.arm, 0);
  EXPECT_LT(t.distance, 0);
  // Both arms turned toward each other (left j1 = -90 deg, right +90 deg) reaching out: they meet between the bases.
  const g::GeometryVerdict c = geo.check(J(-g::kPi / 2, 1.2, -0.5, 0, 0, 0), J(g::kPi / 2, 1.2, -0.5, 0, 0, 0));
  EXPECT_FALSE(c.ok());
  // A tight box rejects the start pose (workspace, the left arm first).
  g::GeometryConfig cfg;
  cfg.workspace[0].hi.x() = 0.05;
  const g::GeometryVerdict w = g::ArmGeometry(cfg).check(start, start);
  EXPECT_EQ(w.check, g::GeometryCheck::workspace);
  EXPECT_EQ(w.arm, 0);
  EXPECT_LT(w.distance, 0);
}

TEST(GeometryConfig, ParsesAndNamesBadFields) {
  auto ok = g::parse_geometry_config(R"({"workspace": [-0.3, 0.7, -0.5, 0.5, -0.05, 0.7], "clearance": 0.08,
      "link_radii": {"tool": 0.06}, "left_base": {"xyz": [0, 0.35, 0]}, "max_consecutive_rejections": 3})");
  ASSERT_TRUE(ok) << ok.message();
  EXPECT_DOUBLE_EQ(ok->clearance, 0.08);
  EXPECT_DOUBLE_EQ(ok->radius[g::kLinkTool], 0.06);
  EXPECT_DOUBLE_EQ(ok->base[0].xyz.y(), 0.35);
  EXPECT_DOUBLE_EQ(ok->base[1].xyz.y(), -0.30);  // default kept
  EXPECT_DOUBLE_EQ(ok->workspace[1].hi.z(), 0.7);
  EXPECT_EQ(ok->max_consecutive_rejections, 3);

  struct Case {
    const char* json;
    const char* field;
  };
  for (const Case& c : {Case{R"({"clearence": 0.05})", "clearence: unknown key"},
                        Case{R"({"link_radii": {"hand": 0.05}})", "link_radii.hand: unknown key"},
                        Case{R"({"workspace": [0.7, -0.3, -0.5, 0.5, 0, 0.7]})", "left_workspace: inverted"},
                        Case{R"({"workspace": [0, 1, 2]})", "workspace: expected 6 numbers, got 3"},
                        Case{R"({"left_base": {"xyz": [0, 1]}})", "left_base.xyz: expected 3 numbers"},
                        Case{R"({"link_radii": {"wrist": -0.01}})", "link_radii.wrist: expected a finite number >= 0"},
                        Case{R"({"clearance": "big"})", "clearance: expected a number"},
                        Case{R"({"table_height": NaN})", "not valid JSON"},
                        Case{R"({"tool_length": -0.1})", "tool_length: expected a finite number >= 0"},
                        Case{R"({"clearance": 1e999})", "number overflow"},
                        Case{R"({"max_consecutive_rejections": 0})", "max_consecutive_rejections"},
                        Case{R"({"max_consecutive_rejections": 2.5})", "max_consecutive_rejections: expected an integer"},
                        Case{R"([1, 2])", "expected an object"},
                        Case{R"({"clearance": 0.5, "clearance": 0.0})", "duplicate key \"clearance\""},
                        Case{R"({"link_radii": {"tool": 0.05, "tool": 0}})", "duplicate key \"tool\""}}) {
    auto r = g::parse_geometry_config(c.json);
    ASSERT_FALSE(r) << c.json;
    EXPECT_NE(r.message().find(c.field), std::string::npos) << c.json << " -> " << r.message();
  }
}

TEST(GeometryConfig, HostileJsonGetsAShortError) {
  const std::string deep = std::string(100000, '[') + std::string(100000, ']');  // dump() would recurse that deep
  auto d = g::parse_geometry_config(deep);
  ASSERT_FALSE(d);
  EXPECT_NE(d.message().find("nested deeper than 64 levels"), std::string::npos) << d.message().substr(0, 200);
  const std::string big = R"({"clearance": ")" + std::string(1 << 20, 'x') + R"("})";  // must not come back whole
  auto b = g::parse_geometry_config(big);
  ASSERT_FALSE(b);
  EXPECT_LT(b.message().size(), 300u);
  EXPECT_NE(b.message().find("a string of 1048576 bytes"), std::string::npos) << b.message();
  std::string arr = R"({"link_radii": [0)";
  for (int i = 0; i < 100000; ++i) arr += ",0";
  arr += "]}";
  auto a = g::parse_geometry_config(arr);
  ASSERT_FALSE(a);
  EXPECT_LT(a.message().size(), 300u) << a.message().substr(0, 300);
}

TEST(GeometryConfig, WorkspaceFlag) {
  auto b = g::parse_workspace("--workspace", "-0.3,0.7,-0.5,0.5,-0.05,0.75");
  ASSERT_TRUE(b) << b.message();
  EXPECT_DOUBLE_EQ(b->lo.y(), -0.5);
  EXPECT_DOUBLE_EQ(b->hi.z(), 0.75);
  for (const char* bad : {"", "1,2,3", "0,1,0,1,0,1,0", "0,1,0,1,0,x", "0,1,0,1,0,", "0,1,1,0,0,1", "0,1,0,1,0,nan",
                          " 0,1,0,1,0,1"}) {
    auto r = g::parse_workspace("--workspace", bad);
    EXPECT_FALSE(r) << bad;
    if (!r) {
      EXPECT_EQ(r.message().rfind("--workspace: ", 0), 0u) << r.message();
    }
  }
}
