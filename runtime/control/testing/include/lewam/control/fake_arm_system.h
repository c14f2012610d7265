// FakeArmSystem: an in-process lewam::hal::ArmSystem with no protocol underneath, for unit tests and for
// `lewam-run --robot fake` (when no simulated Piper is wanted). A feedback thread moves the measured joints toward
// the last commanded target at a bounded speed and stamps them at feedback_hz, like the HAL's 200 Hz feedback.
// Lock-free (atomics only), so the control loop never waits on it. Fault injection: silence (feedback stops),
// fault(side, cause), refuse (command() returns `holding` without a fault).
#pragma once

#include <array>
#include <atomic>
#include <cstdint>
#include <thread>

#include "lewam/hal/arm_system.h"

namespace lewam::control {

struct FakeArmConfig {
  hal::Limits limits = default_limits();
  hal::DualVector initial{};      // start pose (clamped into the limits)
  hal::DualVector rest{};         // pose for StopMode::rest
  double feedback_hz = 200.0;
  double joint_speed_rad_s = 3.0; // how fast the "arm" follows the target
  // Piper SDK limits (docs/piper-protocol.md §5), gripper 0..0.07 m, 0.1 rad / 5 mm per tick.
  static hal::Limits default_limits();
};

class FakeArmSystem final : public hal::ArmSystem {
 public:
  explicit FakeArmSystem(const FakeArmConfig& config = {});
  ~FakeArmSystem() override;

  Status start() override;
  bool read_state(hal::DualArmState& out) const noexcept override;
  hal::CommandResult command(const hal::DualVector& target) noexcept override;
  void hold() noexcept override;
  Status shutdown(hal::StopMode mode) override;
  hal::Limits limits() const override { return cfg_.limits; }
  void latch_fault(hal::FaultCause cause) noexcept override;

  // Injection (any thread).
  void inject_silence(bool on) noexcept { silent_.store(on); }
  void inject_fault(hal::Side side, hal::FaultCause cause) noexcept;
  void inject_refuse(bool on) noexcept { refuse_.store(on); }

  // Observation (any thread).
  uint64_t commands() const noexcept { return commands_.load(); }
  uint64_t rejected() const noexcept { return rejected_.load(); }
  bool streaming() const noexcept { return streaming_.load(); }
  int64_t hold_ns() const noexcept { return hold_ns_.load(); }       // first hold() call (0 = never)
  int shutdown_mode() const noexcept { return shutdown_mode_.load(); }  // -1 = not shut down
  int64_t shutdown_ns() const noexcept { return shutdown_ns_.load(); }
  hal::DualVector last_command() const noexcept;
  double max_step_seen() const noexcept;  // largest |Δ| between consecutive accepted commands (any element)
  bool out_of_limits_seen() const noexcept { return out_of_limits_.load(); }

 private:
  void feedback_loop() noexcept;

  FakeArmConfig cfg_;
  std::array<std::atomic<double>, hal::kDualDof> target_{}, q_{};
  std::atomic<int64_t> stamp_{0};
  std::atomic<uint64_t> seq_{0};
  std::array<std::atomic<uint8_t>, 2> fault_{};
  std::array<std::atomic<int64_t>, 2> fault_since_{};
  std::atomic<bool> silent_{false}, refuse_{false}, streaming_{false}, running_{false}, started_{false};
  std::atomic<bool> out_of_limits_{false};
  std::atomic<uint64_t> commands_{0}, rejected_{0};
  std::atomic<int64_t> hold_ns_{0}, shutdown_ns_{0};
  std::atomic<int> shutdown_mode_{-1};
  std::atomic<double> max_step_{0};
  bool have_prev_ = false;
  hal::DualVector prev_{};
  std::thread thread_;
};

}  // namespace lewam::control
