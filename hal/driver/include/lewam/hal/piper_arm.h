// PiperArm: one AgileX Piper arm on one CanTransport (docs/piper-protocol.md §7 start-up, §8 streaming, §9 shutdown,
// §10 watchdog; what this driver does in each: docs/hal.md §2-§4).
//
// Threads:
//   - receive thread (one per arm, started by connect()/start()): drains the transport with a 5 ms receive timeout,
//     decodes feedback into a seqlock snapshot, runs the watchdog after every frame/event/timeout, latches faults.
//   - caller threads: start()/connect()/enable()/disable()/shutdown() block (bounded by PiperArmConfig timeouts);
//     command(), hold(), read_state(), fault(), latch_fault() never block and allocate nothing.
// command() is the 30 Hz send path: it checks the latched fault, validates, clamps to limits and to the step limit,
// encodes and writes 0x151, 0x155, 0x156, 0x157 (+ 0x159 with a gripper) with non-blocking sends.
#pragma once

#include <array>
#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <thread>

#include "lewam/hal/arm_limits.h"
#include "lewam/hal/arm_system.h"
#include "lewam/hal/can_transport.h"
#include "lewam/hal/seqlock.h"
#include "lewam/hal/watchdog.h"
#include "lewam/status.h"

namespace lewam::hal {

enum class GripperPolicy : uint8_t {
  auto_detect,  // use the gripper when 0x2A8 is seen during listen and it enables; otherwise run without it
  required,     // start-up fails when the gripper does not report or does not enable
  absent,       // never command the gripper (no 0x159 streaming)
};

enum class OutOfRangePolicy : uint8_t {
  clamp,   // clamp into the limits and send (CommandResult::sent)
  reject,  // send nothing this cycle (CommandResult::rejected_out_of_range); the arm holds the last target
};

struct PiperArmConfig {
  std::string name = "arm";  // used in every message ("left", "right", "can0")
  ArmLimits limits;          // configured limits; intersected with 0x473 reports at start-up
  bool query_firmware_limits = true;    // send 0x472 x6 and intersect with the 0x473 replies
  bool require_firmware_limits = false; // fail start-up when a 0x473 reply is missing
  GripperPolicy gripper = GripperPolicy::auto_detect;
  double gripper_effort_nm = 1.0;       // 0x159 force limit, 0..5 N*m
  uint8_t speed_percent = 30;           // 0x151 byte2 while streaming
  uint8_t installation_pose = 0;        // 0x151 byte5 (0 = leave unchanged)
  OutOfRangePolicy out_of_range = OutOfRangePolicy::clamp;
  bool non_finite_latches_fault = true; // NaN/Inf target: also latch FaultCause::invalid_target (else only counted)

  // Start-up (docs/hal.md §2.1) timeouts.
  int64_t listen_timeout_ns = 1'000'000'000;        // step 2: fresh 0x2A1, 0x2A5-7, 0x261-6
  int64_t query_timeout_ns = 300'000'000;           // step 4: 0x473 replies, 0x4AF firmware
  int64_t enable_timeout_ns = 3'000'000'000;        // step 5
  int64_t enable_resend_ns = 100'000'000;           // step 5: 0x471 resend period (bounded rate)
  int enable_confirmations = 3;                     // step 5: consecutive enabled frames per joint after the request
  int64_t gripper_enable_timeout_ns = 1'000'000'000;// step 6
  int64_t mode_timeout_ns = 1'000'000'000;          // step 7: per try
  int mode_tries = 3;                               // step 7
  // The measured pose must lie within the limits +- this margin, or the first command would jump (refuse to run).
  double seed_margin_rad = 0.05;

  // Shutdown (docs/hal.md §4).
  ArmVector rest_pose{0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0};  // folded pose, gripper closed
  ArmVector home_pose{0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0};
  uint8_t rest_speed_percent = 15;
  double rest_joint_speed = 0.5;                    // rad/s of the host-side ramp towards the rest pose
  double rest_tolerance_rad = 0.0174532925199433;   // 1 degree
  int64_t rest_timeout_ns = 10'000'000'000;
  int gripper_off_frames = 3;
  int64_t gripper_off_period_ns = 50'000'000;
  int64_t disable_timeout_ns = 2'000'000'000;
  int estop_frames = 3;

  WatchdogConfig watchdog;
  int64_t rx_poll_ns = 5'000'000;  // receive timeout of the receive thread = watchdog check period when silent
};

// Decoded 0x2A1.
struct ArmStatusInfo {
  uint8_t control_mode = 0, arm_status = 0, move_mode = 0, teach_state = 0, motion_status = 0, trajectory_point = 0;
  uint16_t error_bits = 0;  // bits 8..13 angle limit J1..J6, bits 0..5 comm error J1..J6
};

// Everything the bring-up CLI and diagnostics want; copied under a mutex (not for the 30 Hz path).
struct ArmDiagnostics {
  std::string firmware;                 // from 0x4AF, e.g. "S-V1.8-2" (empty if no reply)
  std::array<ReportedJointLimit, kJointsPerArm> reported{};
  ArmLimits effective;                  // limits in force
  bool gripper_fitted = false;
  bool have_status = false;
  ArmStatusInfo status;
  std::array<uint8_t, kJointsPerArm> driver_status{};   // 0x26x byte5
  std::array<double, kJointsPerArm> driver_voltage{}, driver_temp{}, motor_temp{};
  std::array<double, kJointsPerArm> speed{}, current{}; // 0x25x rad/s, A
  uint8_t gripper_status = 0;
  double gripper_effort = 0.0;
  std::array<bool, kJointsPerArm> joint_enabled{};
  bool gripper_enabled = false;
  ArmFault fault;
  bool degraded = false;
  // Counters.
  uint64_t frames_received = 0, foreign_frames = 0, commands_sent = 0, frame_sets_sent = 0;
  uint64_t rejected_non_finite = 0, rejected_out_of_range = 0, range_clamped = 0, step_clamped = 0;
  uint64_t write_failures = 0, link_events = 0, decode_errors = 0;
  // Per-ID receive counts for the IDs we know (index = id - 0x250 for 0x250..0x2AF; others in `other`).
  std::array<uint64_t, 0x60> per_id{};
  uint64_t per_id_other = 0;
  int64_t taken_ns = 0;
};

class PiperArm {
 public:
  // The transport must outlive the arm (or be owned through the unique_ptr overload).
  PiperArm(CanTransport& transport, PiperArmConfig cfg);
  PiperArm(std::unique_ptr<CanTransport> transport, PiperArmConfig cfg);
  ~PiperArm();
  PiperArm(const PiperArm&) = delete;
  PiperArm& operator=(const PiperArm&) = delete;

  // Steps 1-4 of the start-up (docs/hal.md §2.1): start the receive thread, listen, check status, query
  // limits/firmware.
  Status connect();
  // Steps 5-8 (connect() first if needed): enable, gripper enable, mode, seed. On success the arm streams.
  Status start();
  // Only step 5 (+ gripper): for the bring-up CLI.
  Status enable();
  // 0x471 disable with confirmation (all six enable bits clear). The arm DROPS: only at rest or supported.
  Status disable();

  bool read_state(ArmState& out) const noexcept;
  CommandResult command(const ArmVector& target) noexcept;
  void hold() noexcept;
  // Latch a fault (first cause wins, never auto-reset); stops streaming. Safe from any thread.
  void latch_fault(FaultCause cause, uint32_t detail = 0) noexcept;
  ArmFault fault() const noexcept;
  bool running() const noexcept;  // started, streaming allowed and no fault
  // What command() would return without sending anything: sent (= allowed), holding or not_running.
  CommandResult gate() const noexcept;
  // Increases with every published feedback update (seqlock version).
  uint64_t state_version() const noexcept;

  // Blocking shutdown per docs/hal.md §4, bounded by the config timeouts. Stops the receive thread and the transport.
  Status shutdown(StopMode mode);
  // Move to a pose with the host-side ramp (used by shutdown(rest) and the CLI "home"); blocking, bounded.
  Status move_to(const ArmVector& pose, uint8_t speed_percent, int64_t timeout_ns);

  // Limits in force (configured, intersected with 0x473 by connect()). Read it from the thread that calls
  // connect()/start()/command(); other threads use diagnostics().effective.
  const ArmLimits& limits() const noexcept { return limits_; }
  ArmDiagnostics diagnostics() const;
  const PiperArmConfig& config() const noexcept { return cfg_; }
  const std::string& name() const noexcept { return cfg_.name; }
  CanTransport& transport() noexcept { return *tx_; }

  // Called (from whichever thread latched it) once, when the first fault is latched. Must be noexcept-safe and
  // must not block: DualArm uses it to hold the other arm.
  void set_fault_listener(void (*fn)(void* ctx, const PiperArm& arm, ArmFault f), void* ctx) noexcept;

  // Implementation detail (public only so the receive-thread helpers in piper_arm.cpp can name it).
  struct Snapshot;
  struct Impl;

 private:
  std::unique_ptr<CanTransport> owned_;
  CanTransport* tx_;
  PiperArmConfig cfg_;
  ArmLimits limits_;
  std::unique_ptr<Impl> impl_;
};

}  // namespace lewam::hal
