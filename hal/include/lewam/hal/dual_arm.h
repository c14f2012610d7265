// DualArm: the two Piper arms as one lewam::hal::ArmSystem (what the control loop sees).
//   backend socketcan   : SocketCanTransport on left_interface / right_interface (the robot)
//   backend sim_thread  : FakePiperArm in this process, one per arm, over SeqpacketTransport socketpairs
//   backend sim_process : two `lewam-fake-piper --fd 3` child processes over socketpairs (fault injection by text
//                         commands on their stdin, see sim_command)
// Start-up runs both arms' sequences in parallel; state is one DualArmState in policy order
// [left j1..j6, left gripper, right j1..j6, right gripper]. Fault policy hold_both (default): the first fault in
// either arm latches FaultCause::other_arm on the other one, from the thread that latched the first fault, so both
// stop streaming within the same watchdog check.
#pragma once

#include <array>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "lewam/hal/arm_system.h"
#include "lewam/hal/fake_piper.h"
#include "lewam/hal/piper_arm.h"
#include "lewam/hal/fake_piper_process.h"
#include "lewam/status.h"

namespace lewam::hal {

enum class DualBackend : uint8_t { socketcan, sim_thread, sim_process };
enum class DualFaultPolicy : uint8_t {
  hold_both,    // a fault in either arm holds both (the other gets FaultCause::other_arm)
  independent,  // only the faulted arm holds; the other keeps streaming
};

const char* to_string(DualBackend b) noexcept;
// "socketcan" | "sim_thread" | "sim_process"
bool parse_backend(std::string_view s, DualBackend& out) noexcept;

struct DualArmConfig {
  DualBackend backend = DualBackend::socketcan;
  std::string left_interface = "can_left";
  std::string right_interface = "can_right";
  // Per-arm driver settings: limits (incl. max_step = rate limit), rest pose, speeds, start-up timeouts, watchdog
  // thresholds. create() sets the names to "left"/"right" when they are left at the default "arm".
  PiperArmConfig left, right;
  DualFaultPolicy fault_policy = DualFaultPolicy::hold_both;
  // sim_thread: configuration of the in-process simulated arms.
  FakePiperConfig sim_left, sim_right;
  // sim_process: simulator executable (empty = lewam-fake-piper next to the running executable) and extra arguments.
  std::string fake_piper_path;
  std::vector<std::string> sim_left_args, sim_right_args;
};

class DualArm final : public ArmSystem {
 public:
  static Result<std::unique_ptr<DualArm>> create(const DualArmConfig& config);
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
  bool simulated() const noexcept { return cfg_.backend != DualBackend::socketcan; }

  // Simulation back ends only: send one fault-injection command line (fake_piper.h: "silence all", "leader on",
  // "status 0x02", "enable_loss 3", "bus_off", "error_passive", "send_fail 3", "clear", "snapshot", ...) to that
  // arm's simulator: the in-process FakePiperArm, or the child's stdin. `reply` gets its one-line answer.
  Status sim_command(Side side, std::string_view line, std::string* reply = nullptr);
  // sim_thread only (nullptr otherwise).
  FakePiperArm* sim_arm(Side side) noexcept;
  // sim_process only (-1 otherwise).
  pid_t sim_pid(Side side) const noexcept;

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
  std::array<std::unique_ptr<SeqpacketTransport>, 2> sim_peer_;  // sim_thread: the simulator's end
  std::array<std::unique_ptr<FakePiperArm>, 2> sim_fake_;
  std::array<std::unique_ptr<FakePiperProcess>, 2> sim_proc_;
  std::array<std::unique_ptr<PiperArm>, 2> arms_;
  bool shut_down_ = false;
};

}  // namespace lewam::hal
