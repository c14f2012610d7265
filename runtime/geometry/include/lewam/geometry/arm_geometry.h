// Cartesian safety geometry of the dual-Piper platform: every link of each arm is a capsule (the segment between
// two consecutive distinct frame origins, plus a radius). A pair of joint targets is accepted only when
//   - each moving link's capsule stays above the table plane (world z = table_height, plus table_margin),
//   - each moving link's capsule lies inside its arm's workspace box (an axis-aligned box in that arm's base frame),
//   - the surface distance between any left-arm capsule and any right-arm capsule is >= clearance (world frame).
// Pure computation on fixed-size Eigen types: no heap, no I/O, noexcept (the control thread calls it every tick).
// Defaults: the AgileX dual-Piper platform (docs/hal.md §7.2).
#pragma once

#include <array>
#include <cstdint>
#include <string>

#include <Eigen/Geometry>

#include "lewam/geometry/piper_kinematics.h"

namespace lewam::geometry {

// Links (capsules) of one arm, base to tool.
enum Link : uint8_t {
  kLinkBase = 0,  // base column: frame 0 origin -> frame 1 origin (fixed; only in the arm-to-arm check)
  kLinkUpperArm,  // frame 2 origin (= frame 1) -> frame 3 origin (elbow)
  kLinkForearm,   // elbow -> frame 4 origin (wrist centre)
  kLinkWrist,     // wrist centre -> frame 6 origin (flange)
  kLinkTool,      // flange -> tool tip (tool_length along the flange z axis: the gripper)
  kNumLinks,
};
const char* link_name(int link) noexcept;

struct Box {
  Eigen::Vector3d lo{-0.40, -0.60, -0.05};
  Eigen::Vector3d hi{0.80, 0.60, 0.80};
};

struct Pose {
  Eigen::Vector3d xyz = Eigen::Vector3d::Zero();
  Eigen::Vector3d rpy = Eigen::Vector3d::Zero();  // roll, pitch, yaw (rad), R = Rz(yaw) Ry(pitch) Rx(roll)
  Eigen::Isometry3d isometry() const noexcept;
};

struct GeometryConfig {
  // World frame: origin on the table surface midway between the two bases, x forward, y to the left, z up.
  Pose base[2];              // left, right: each arm's base frame in the world
  Box workspace[2];          // each arm's box, in its own base frame (m)
  double table_height = 0.0; // world z of the table surface (m)
  double table_margin = 0.0; // extra height every moving capsule keeps above the table (m)
  double clearance = 0.05;   // minimum surface distance between a left and a right capsule (m)
  double tool_length = 0.13; // flange -> gripper finger tips (m)
  std::array<double, kNumLinks> radius{0.06, 0.05, 0.045, 0.045, 0.05};  // capsule radius per link (m)
  int max_consecutive_rejections = 15;  // this many rejected commands in a row stop the rollout (hold); 0.5 s at 30 Hz

  GeometryConfig();
  // Start-up check: every number finite, boxes not inverted, radii >= 0, clearance >= 0, tool_length >= 0,
  // max_consecutive_rejections >= 1. Returns an empty string when valid, else a message naming the field.
  std::string validate() const;
};

enum class GeometryCheck : uint8_t { ok = 0, workspace, table, clearance };
const char* to_string(GeometryCheck c) noexcept;

struct GeometryVerdict {
  GeometryCheck check = GeometryCheck::ok;  // the first violated check, in the order table, workspace, clearance
  uint8_t arm = 0xff;                       // 0 left, 1 right (clearance: the left arm)
  uint8_t link = 0xff;                      // the offending link (clearance: the left link)
  uint8_t other_link = 0xff;                // clearance: the right link
  // The signed margin of that check (m, < 0 for a violation except clearance): workspace: distance of the capsule
  // inside the nearest violated face; table: height of the capsule's lowest point above table + margin;
  // clearance: surface distance between the two capsules (compare with GeometryConfig::clearance).
  double distance = 0.0;
  bool ok() const noexcept { return check == GeometryCheck::ok; }
};

struct Segment {
  Eigen::Vector3d p, q;
};

// Minimum distance between two segments (each may be degenerate: p == q), robust for parallel segments.
double segment_distance(const Segment& a, const Segment& b) noexcept;

// Link segments of one arm in its base frame.
void arm_segments(const JointVector& q, double tool_length, std::array<Segment, kNumLinks>& out) noexcept;

class ArmGeometry {
 public:
  explicit ArmGeometry(const GeometryConfig& config = {});
  const GeometryConfig& config() const noexcept { return cfg_; }
  // Checks one pair of joint targets (6 joints each, rad). Hot path: noexcept, no allocation.
  GeometryVerdict check(const JointVector& left, const JointVector& right) const noexcept;
  // Link segments of both arms in the world frame (for tests and tools).
  void world_segments(const JointVector& left, const JointVector& right,
                      std::array<std::array<Segment, kNumLinks>, 2>& out) const noexcept;

 private:
  GeometryConfig cfg_;
  Eigen::Isometry3d base_[2];
};

}  // namespace lewam::geometry
