// Forward kinematics of one AgileX Piper arm, from the vendor's published DH table (docs/hal.md §7.1;
// source: agilexrobotics/piper_sdk, piper_sdk/kinematics/piper_fk.py, dh_is_offset = 0x01, the SDK default).
//
// Convention: modified (Craig) DH, as in the SDK's __LinkTransformtion:
//   T_{i-1,i} = RotX(alpha_{i-1}) * TransX(a_{i-1}) * RotZ(q_i + theta_offset_i) * TransZ(d_i)
// Lengths in metres (the SDK's table is in mm), angles in rad; q are the HAL's joint angles (rad, SDK sign).
// Frame 0 is the arm's base frame (origin on the mounting surface, z up); frame 6 is the flange.
// Fixed-size Eigen types only: no heap allocation anywhere (safe on the control thread).
#pragma once

#include <array>

#include <Eigen/Geometry>

namespace lewam::geometry {

struct DhRow {
  double a;             // a_{i-1}, m
  double alpha;         // alpha_{i-1}, rad
  double theta_offset;  // added to the joint angle, rad
  double d;             // d_i, m
};

inline constexpr double kPi = 3.14159265358979323846;
inline constexpr double kDeg = kPi / 180.0;
// Rows i = 1..6 (piper_fk.py, dh_is_offset = 0x01: the "j2, j3 offset 2°" table).
inline constexpr std::array<DhRow, 6> kPiperDh{{
    {0.0, 0.0, 0.0, 0.123},
    {0.0, -kPi / 2, -172.22 * kDeg, 0.0},
    {0.28503, 0.0, -102.78 * kDeg, 0.0},
    {-0.02198, kPi / 2, 0.0, 0.25075},
    {0.0, -kPi / 2, 0.0, 0.0},
    {0.0, kPi / 2, 0.0, 0.091},
}};

using JointVector = Eigen::Matrix<double, 6, 1>;

// One link transform T_{i-1,i}.
Eigen::Isometry3d dh_transform(const DhRow& row, double q) noexcept;

// Base-frame poses of frames 1..6 (frames[k] = T_{0,k+1}).
void piper_frames(const JointVector& q, std::array<Eigen::Isometry3d, 6>& frames) noexcept;

// Base-frame pose of the flange (frame 6).
Eigen::Isometry3d piper_fk(const JointVector& q) noexcept;

// Roll, pitch, yaw (rad) of a rotation, R = Rz(yaw) * Ry(pitch) * Rx(roll) (the SDK's xyz-rpy output convention).
Eigen::Vector3d rpy(const Eigen::Matrix3d& r) noexcept;
Eigen::Matrix3d from_rpy(double roll, double pitch, double yaw) noexcept;

}  // namespace lewam::geometry
