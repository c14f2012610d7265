// Out-of-line parts of the shared ArmSystem contract (arm_system.h).
#include "lewam/hal/arm_system.h"

namespace lewam::hal {

const char* to_string(FaultCause c) {
  switch (c) {
    case FaultCause::none: return "none";
    case FaultCause::feedback_stale: return "feedback_stale";
    case FaultCause::write_failed: return "write_failed";
    case FaultCause::bus_off: return "bus_off";
    case FaultCause::error_passive: return "error_passive";
    case FaultCause::rx_overflow: return "rx_overflow";
    case FaultCause::arm_status: return "arm_status";
    case FaultCause::enable_lost: return "enable_lost";
    case FaultCause::foreign_commander: return "foreign_commander";
    case FaultCause::limit_config: return "limit_config";
    case FaultCause::startup_timeout: return "startup_timeout";
    case FaultCause::invalid_target: return "invalid_target";
    case FaultCause::operator_stop: return "operator_stop";
    case FaultCause::other_arm: return "other_arm";
  }
  return "unknown";
}

DualVector DualArmState::measured() const {
  DualVector v{};
  for (int s = 0; s < 2; ++s) {
    const ArmState& a = arm[s];
    for (int j = 0; j < kJointsPerArm; ++j) v[s * kDofPerArm + j] = a.q[j];
    v[s * kDofPerArm + kJointsPerArm] = a.gripper_m;
  }
  return v;
}

}  // namespace lewam::hal
