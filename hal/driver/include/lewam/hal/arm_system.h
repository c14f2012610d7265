// What the control runtime sees of the robot: two Piper arms as one 14-D joint space, in the policy's order
//   [left j1..j6 (rad), left gripper stroke (m), right j1..j6 (rad), right gripper stroke (m)].
// Implemented by lewam::hal::DualArm (real SocketCAN buses or simulated arms over socketpairs).
// Every method except start()/shutdown() is non-blocking with a stated bound and safe to call from the 30 Hz tick.
#pragma once

#include <array>
#include <cstdint>

#include "lewam/status.h"

namespace lewam::hal {

constexpr int kJointsPerArm = 6;
constexpr int kDofPerArm = 7;   // 6 joints + gripper
constexpr int kDualDof = 14;

using DualVector = std::array<double, kDualDof>;

enum class Side : uint8_t { left = 0, right = 1 };

// Why an arm is faulted (first cause wins; never auto-reset).
enum class FaultCause : uint8_t {
  none = 0,
  feedback_stale,      // joint / status / driver feedback older than its threshold (docs/piper-protocol.md §10)
  write_failed,        // ENOBUFS/EAGAIN/ENETDOWN 3× in a row or for > 100 ms
  bus_off,
  error_passive,       // persisted > 100 ms
  rx_overflow,         // repeated
  arm_status,          // 0x2A1 status/error bits, control mode changed, driver error, collision/stall
  enable_lost,         // a joint's enable bit dropped while running
  foreign_commander,   // 0x15x frames on the bus that we did not send
  limit_config,        // degenerate limits (min >= max) – refuses to run
  startup_timeout,     // a start-up confirmation did not arrive
  invalid_target,      // NaN/Inf target handed to the driver (dropped, not sent)
  operator_stop,
  other_arm,           // held because the other arm faulted (dual-arm fault policy)
};
const char* to_string(FaultCause c);

struct ArmFault {
  FaultCause cause = FaultCause::none;
  int64_t since_ns = 0;    // CLOCK_MONOTONIC time the fault was latched
  uint32_t detail = 0;     // cause-specific (CAN id, errno, status byte, joint index ...)
};

struct ArmState {
  bool valid = false;           // at least one complete joint feedback set received since start
  bool enabled = false;         // all six joint enable bits seen
  bool streaming = false;       // the driver is sending our targets (false = holding / stopped)
  int64_t joints_stamp_ns = 0;  // CLOCK_MONOTONIC receive time of the newest joint feedback
  std::array<double, kJointsPerArm> q{};  // measured joint angles, rad
  double gripper_m = 0.0;       // measured gripper stroke, m
  ArmFault fault;
};

struct DualArmState {
  std::array<ArmState, 2> arm;  // indexed by Side
  uint64_t seq = 0;             // increases with every new feedback set
  DualVector measured() const;  // 14-D view of q + gripper in policy order
};

struct Limits {
  DualVector lower{}, upper{};  // rad / m, already intersected with what the arms report
  DualVector max_step{};        // largest change of a target between two consecutive commands
};

enum class CommandResult : uint8_t { sent, rejected_non_finite, rejected_out_of_range, holding, not_running };

enum class StopMode : uint8_t {
  hold,          // stop streaming; arms stay enabled, holding the last target
  rest,          // move to the configured rest pose at low speed, gripper off, stay enabled holding
  rest_disable,  // rest, then disable (power off the joints) – only when the rest pose is supported
  estop,         // quick e-stop (damping; the arm sinks slowly)
};

class ArmSystem {
 public:
  virtual ~ArmSystem() = default;
  // Blocking start-up of both arms (docs/hal.md §2.1), each step confirmed with a timeout. Error names arm, step
  // and cause.
  virtual Status start() = 0;
  // Latest state snapshot; never blocks (seqlock / atomic copy). Returns false before the first feedback.
  virtual bool read_state(DualArmState& out) const noexcept = 0;
  // Queue the next 14-D target for streaming. Non-blocking. The driver re-checks finiteness, limits and the step
  // limit and never sends a violating frame; the control loop's safety layer is expected to have clamped already.
  virtual CommandResult command(const DualVector& target) noexcept = 0;
  // Stop streaming new targets now (arms hold the last sent target). Non-blocking, idempotent.
  virtual void hold() noexcept = 0;
  // Blocking shutdown sequence (docs/hal.md §4) for both arms; bounded by its own timeouts.
  virtual Status shutdown(StopMode mode) = 0;
  virtual Limits limits() const = 0;
  // Latch an operator-initiated fault (e.g. SIGTERM) so every later command() is refused.
  virtual void latch_fault(FaultCause cause) noexcept = 0;
};

}  // namespace lewam::hal
