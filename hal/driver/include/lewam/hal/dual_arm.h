// DualArm: the two Piper arms as one lewam::hal::ArmSystem (what the control loop sees).
//   DualArm::create(config)                        the robot: SocketCanTransport on left_interface / right_interface
//   DualArm::create(config, links, simulators)     the arms on transports the caller made, each optionally with the
//                                                  ArmSimulator at its far end, which DualArm then owns
// The simulated back ends (in-process FakePiperArm threads, lewam-fake-piper child processes) are built the second
// way by lewam_hal_sim (lewam/hal/sim_dual_arm.h); this library (lewam_hal) contains no simulator.
// Start-up runs both arms' sequences in parallel; state is one DualArmState in policy order
// [left j1..j6, left gripper, right j1..j6, right gripper]. Fault policy hold_both (default): the first fault in
// either arm latches FaultCause::other_arm on the other one, from the thread that latched the first fault, so both
// stop streaming within the same watchdog check.
#pragma once

#include <array>
#include <memory>
#include <string>
#include <string_view>

#include "lewam/hal/arm_system.h"
#include "lewam/hal/can_transport.h"
#include "lewam/hal/piper_arm.h"
#include "lewam/status.h"

namespace lewam::hal {

enum class DualFaultPolicy : uint8_t {
  hold_both,    // a fault in either arm holds both (the other gets FaultCause::other_arm)
  independent,  // only the faulted arm holds; the other keeps streaming
};

struct DualArmConfig {
  std::string left_interface = "can_left";
  std::string right_interface = "can_right";
  // Per-arm driver settings: limits (incl. max_step = rate limit), rest pose, speeds, start-up timeouts, watchdog
  // thresholds. create() sets the names to "left"/"right" when they are left at the default "arm".
  PiperArmConfig left, right;
  DualFaultPolicy fault_policy = DualFaultPolicy::hold_both;
};

// What sits at the far end of one arm's transport when it is not a Piper: a simulated controller that takes
// fault-injection text commands. DualArm owns it, forwards sim_command() to it, stops it when the arms are shut down
// (and before it is destroyed), and destroys it after the arm that talks to it. Implementations: lewam_hal_sim.
class ArmSimulator {
 public:
  virtual ~ArmSimulator() = default;
  // One command line ("snapshot", "silence all", ...) -> its one-line answer in *reply (when given); an error Status
  // when the simulator answered an error or could not be reached.
  virtual Status command(std::string_view line, std::string* reply) = 0;
  // Stop simulating (idempotent); called after the arm stopped streaming to it.
  virtual void stop() = 0;
};

class DualArm final : public ArmSystem {
 public:
  // Opens SocketCAN on config.left_interface / right_interface.
  static Result<std::unique_ptr<DualArm>> create(const DualArmConfig& config);
  // Both arms on the given transports (left, right; none may be null); simulators[i], when set, is what links[i]
  // talks to. When create() fails, the simulators are stopped and destroyed before it returns.
  static Result<std::unique_ptr<DualArm>> create(const DualArmConfig& config,
                                                 std::array<std::unique_ptr<CanTransport>, 2> links,
                                                 std::array<std::unique_ptr<ArmSimulator>, 2> simulators = {});
  // The checks create() applies to a config before it opens anything (configured limits of both arms).
  static Status validate(const DualArmConfig& config);
  ~DualArm() override;

  Status start() override;
  bool read_state(DualArmState& out) const noexcept override;
  CommandResult command(const DualVector& target) noexcept override;
  void hold() noexcept override;
  Status shutdown(StopMode mode) override;
  Limits limits() const override;
  void latch_fault(FaultCause cause) noexcept override;

  PiperArm& arm(Side s) noexcept { return *arms_[static_cast<int>(s)]; }
  const PiperArm& arm(Side s) const noexcept { return *arms_[static_cast<int>(s)]; }
  const DualArmConfig& config() const noexcept { return cfg_; }
  bool simulated() const noexcept { return sims_[0] != nullptr || sims_[1] != nullptr; }

  // Simulated arms only: send one fault-injection command line (fake_piper.h: "silence all", "leader on",
  // "status 0x02", "enable_loss 3", "bus_off", "error_passive", "send_fail 3", "clear", "snapshot", ...) to that
  // arm's simulator (in lewam_hal_sim: the in-process FakePiperArm, or the child's stdin). `reply` gets its one-line
  // answer. An arm without a simulator (SocketCAN) is an error.
  Status sim_command(Side side, std::string_view line, std::string* reply = nullptr);
  // That arm's simulator (nullptr for a real arm).
  ArmSimulator* simulator(Side side) noexcept { return sims_[static_cast<int>(side)].get(); }
  const ArmSimulator* simulator(Side side) const noexcept { return sims_[static_cast<int>(side)].get(); }

 private:
  explicit DualArm(const DualArmConfig& cfg) : cfg_(cfg) {}
  static void on_fault(void* ctx, const PiperArm& arm, ArmFault f);
  void release_sims();

  DualArmConfig cfg_;
  struct SideCtx {
    DualArm* self = nullptr;
    int side = 0;
  };
  std::array<SideCtx, 2> ctx_{};
  // Declaration order = reverse destruction order: arms (and their transports) go before the simulators.
  std::array<std::unique_ptr<ArmSimulator>, 2> sims_;
  std::array<std::unique_ptr<PiperArm>, 2> arms_;
  bool shut_down_ = false;
};

}  // namespace lewam::hal
