// The safety layer: the only holder of the ArmSystem's mutating interface inside the control runtime.
//
// The control loop receives a SafetyLayer& and a `const hal::ArmSystem&` (read_state only); command(), hold(),
// shutdown() and latch_fault() are reachable only through this class, so no code path in the loop can send a target
// that was not checked here. Every target is: rejected whole if any element is NaN/Inf (the last valid target is
// held and the rejection counted), clamped to the joint/gripper limits (ArmSystem::limits() intersected with the
// optional tighter config), and rate-limited to max_step per element relative to the previous commanded target.
// Then, when a GeometryConfig is set, the clamped and rate-limited target passes the Cartesian check
// (lewam/geometry/arm_geometry.h: every link capsule above the table and inside its arm's workspace box, left/right
// capsules >= clearance apart): a violating target is not sent, the arm holds its last safe target, the rejection
// is counted and logged as a `geometry` telemetry event (arm, link, distance), and after
// max_consecutive_rejections in a row geometry_stop_requested() turns true (the loop stops with StopReason::geometry,
// arms holding).
#pragma once

#include <atomic>
#include <cstdint>
#include <optional>

#include "lewam/geometry/arm_geometry.h"
#include "lewam/hal/arm_system.h"
#include "lewam/status.h"

namespace lewam::control {

struct SafetyConfig {
  std::optional<hal::DualVector> lower, upper;  // tighter limits (intersected with the arm's)
  std::optional<hal::DualVector> max_step;      // tighter per-tick change (element-wise min with the arm's)
  double max_step_scale = 1.0;                  // multiplies the arm's max_step (<= 1 tightens)
  // Cartesian geometry check (nullopt: off). lewam-run always sets it (platform defaults, --safety, --workspace).
  std::optional<::lewam::geometry::GeometryConfig> geometry;
};

// What happened to one submitted target (bit flags).
enum SafetyFlag : uint16_t {
  kSafetyNone = 0,
  kSafetyClamped = 1 << 0,       // at least one element clamped to a limit
  kSafetyRateLimited = 1 << 1,   // at least one element limited by max_step
  kSafetyNonFinite = 1 << 2,     // the action was rejected (NaN/Inf); the last valid target was re-sent
  kSafetyHeld = 1 << 3,          // no valid action: the last valid target was re-sent
  kSafetyHalRefused = 1 << 4,    // ArmSystem::command() did not return `sent`
  kSafetyGeometry = 1 << 5,      // the target failed the geometry check; the last safe target was re-sent
};

struct SafetyCounters {
  uint64_t submitted = 0, clamped = 0, rate_limited = 0, non_finite = 0, held = 0, hal_refused = 0, geometry = 0;
};

class Telemetry;

class SafetyLayer {
 public:
  SafetyLayer(hal::ArmSystem& arm, const SafetyConfig& config = {});
  SafetyLayer(const SafetyLayer&) = delete;
  SafetyLayer& operator=(const SafetyLayer&) = delete;

  // Start-up: reads the arm's limits, intersects with the config, and refuses degenerate ones (min >= max,
  // max_step <= 0 or non-finite). Seeds the last target with the measured state (never zeros).
  Status init(const hal::DualVector& measured);

  // Hot path (noexcept, no allocation). Checks, clamps and sends a proposed 14-D SI target.
  uint16_t submit(const hal::DualVector& proposed) noexcept;
  // Hot path: no valid action this tick; re-sends the last valid target.
  uint16_t hold_last() noexcept;
  // Stop streaming now (ArmSystem::hold()); both arms keep the last target. Idempotent, noexcept.
  void stop_streaming() noexcept;
  void latch_fault(hal::FaultCause cause) noexcept;

  // Geometry rejections are pushed as WatchdogEventKind::geometry events from submit(), i.e. from the control
  // thread (the events ring's one producer). Set before the loop starts; nullptr: counted only.
  void set_telemetry(Telemetry* telemetry) noexcept { telemetry_ = telemetry; }
  // True once max_consecutive_rejections targets in a row failed the geometry check (the loop then stops).
  bool geometry_stop_requested() const noexcept { return geometry_stop_; }
  // The verdict of the newest rejected target (check == ok: none yet).
  const geometry::GeometryVerdict& last_geometry_rejection() const noexcept { return last_rejection_; }
  // Checks a 14-D target against the configured geometry (ok when none is configured). noexcept, no allocation.
  // It and limits() read only what init() fixed, so the inference thread's chunk screening may call them while the
  // control thread submits.
  geometry::GeometryVerdict check_geometry(const hal::DualVector& target) const noexcept;

  // Non-real-time: the blocking stop sequence.
  Status shutdown(hal::StopMode mode);

  const hal::DualVector& last_target() const noexcept { return last_; }
  const hal::Limits& limits() const noexcept { return limits_; }
  SafetyCounters counters() const noexcept;
  hal::CommandResult last_hal_result() const noexcept { return last_result_; }

  // Pure check/clamp (no I/O), exposed for tests: returns flags; writes the safe target into out.
  static uint16_t sanitize(const hal::DualVector& proposed, const hal::DualVector& previous, const hal::Limits& limits,
                           hal::DualVector& out) noexcept;

 private:
  uint16_t send(const hal::DualVector& target, uint16_t flags) noexcept;

  hal::ArmSystem& arm_;
  SafetyConfig config_;
  hal::Limits limits_{};
  hal::DualVector last_{};
  bool initialised_ = false;
  hal::CommandResult last_result_ = hal::CommandResult::not_running;
  std::optional<geometry::ArmGeometry> geometry_;
  Telemetry* telemetry_ = nullptr;
  int consecutive_geometry_ = 0;
  bool geometry_stop_ = false;
  geometry::GeometryVerdict last_rejection_{};
  std::atomic<uint64_t> submitted_{0}, clamped_{0}, rate_limited_{0}, non_finite_{0}, held_{0}, hal_refused_{0},
      geometry_rejected_{0};
};

}  // namespace lewam::control
