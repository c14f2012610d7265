// Joint and gripper limits of one Piper arm, the per-command step limit, and the clamp that the driver's send path
// applies to every target (docs/piper-protocol.md §5, §8). All values in SI units: rad for joints, m for the gripper
// stroke.
#pragma once

#include <array>
#include <cmath>
#include <cstdint>
#include <optional>
#include <string>

#include "lewam/hal/arm_system.h"
#include "lewam/status.h"

namespace lewam::hal {

using ArmVector = std::array<double, kDofPerArm>;  // j1..j6 (rad), gripper stroke (m)

struct ArmLimits {
  // Defaults: the SDK column of docs/piper-protocol.md §5 (inside every other source): J1 ±150°, J2 0..180°,
  // J3 -170..0°, J4 ±100°, J5 ±70°, J6 ±120°; gripper 0..70 mm (small gripper; set 0.1 for the large one).
  ArmVector lower{-2.6179938779914944, 0.0, -2.9670597283903604, -1.7453292519943295, -1.2217304763960306,
                  -2.0943951023931953, 0.0};
  ArmVector upper{2.6179938779914944, 3.141592653589793, 0.0, 1.7453292519943295, 1.2217304763960306,
                  2.0943951023931953, 0.070};
  // Largest change of a target between two consecutive command() calls. Default: 3 rad/s (the 0x474 maximum joint
  // speed) x 1/30 s = 0.1 rad per joint; gripper 0.1 m/s x 1/30 s.
  ArmVector max_step{0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.0033};

  // Degenerate (min >= max), non-finite or non-positive step limits are refused (FaultCause::limit_config).
  Status validate(const char* what) const;
};

// A firmware-reported joint limit (0x473): angle range in rad and max speed (unit in doubt,
// docs/piper-protocol.md §15.1; logged only).
struct ReportedJointLimit {
  bool valid = false;
  double lower = 0.0, upper = 0.0, max_speed = 0.0;
};

// Intersect configured limits with what the arm reported. A reported range that is degenerate (min >= max, seen as
// corrupted firmware limits in pyAgxArm #55) makes the result degenerate too, so validate() refuses it.
ArmLimits intersect(const ArmLimits& configured, const std::array<ReportedJointLimit, kJointsPerArm>& reported);

// Result of clamping one target against limits and the step limit relative to the previous sent target.
struct ClampResult {
  bool finite = true;          // false: target contains NaN/Inf; out is untouched
  bool range_clamped = false;  // at least one component was outside [lower, upper]
  bool step_clamped = false;   // at least one component moved by more than max_step
  uint8_t first_bad = 0xFF;    // index of the first non-finite component
};

// out = clamp(clamp(target, lower, upper), prev - max_step, prev + max_step), then clamped into [lower, upper] again
// (prev is itself inside the limits, so the result satisfies both). Allocation-free, noexcept.
ClampResult clamp_target(const ArmLimits& lim, const ArmVector& prev, const ArmVector& target,
                         ArmVector& out) noexcept;

}  // namespace lewam::hal
