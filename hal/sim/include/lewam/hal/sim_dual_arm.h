// The two arms with a back end chosen at run time, simulated ones included (lewam_hal_sim, hal/sim): what lewam-run
// and the tests use. The production driver (lewam_hal, dual_arm.h) knows only SocketCAN and "transports someone else
// made"; the simulated back ends are wired here, on top of it:
//   backend socketcan   : DualArm::create(config), the robot (SocketCanTransport on left_interface / right_interface)
//   backend sim_thread  : FakePiperArm in this process, one per arm, over SeqpacketTransport socketpairs
//   backend sim_process : two `lewam-fake-piper --fd 3` child processes over socketpairs (fault injection by text
//                         commands on their stdin, see DualArm::sim_command)
//   hal::SimDualArmConfig c;            // a DualArmConfig plus the back end and the simulators' settings
//   c.backend = hal::DualBackend::sim_process;
//   auto arms = hal::create_dual_arm(c);  // Result<std::unique_ptr<hal::DualArm>>
#pragma once

#include <sys/types.h>

#include <cstdint>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include "lewam/hal/dual_arm.h"
#include "lewam/hal/fake_piper.h"
#include "lewam/status.h"

namespace lewam::hal {

enum class DualBackend : uint8_t { socketcan, sim_thread, sim_process };

const char* to_string(DualBackend b) noexcept;
// "socketcan" | "sim_thread" | "sim_process"
bool parse_backend(std::string_view s, DualBackend& out) noexcept;

struct SimDualArmConfig : DualArmConfig {
  DualBackend backend = DualBackend::socketcan;
  // sim_thread: configuration of the in-process simulated arms.
  FakePiperConfig sim_left, sim_right;
  // sim_process: simulator executable (empty = lewam-fake-piper next to the running executable) and extra arguments.
  std::string fake_piper_path;
  std::vector<std::string> sim_left_args, sim_right_args;
};

// The DualArm of config.backend. The configured limits are checked (DualArm::validate) before any simulator starts.
Result<std::unique_ptr<DualArm>> create_dual_arm(const SimDualArmConfig& config);

// sim_thread only: that arm's in-process simulator (nullptr for the other back ends).
FakePiperArm* sim_arm(DualArm& arms, Side side) noexcept;
// sim_process only: that arm's simulator process (-1 for the other back ends).
pid_t sim_pid(const DualArm& arms, Side side) noexcept;

}  // namespace lewam::hal
