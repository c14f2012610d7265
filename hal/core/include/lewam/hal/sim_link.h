// Simulation-only control records carried on SeqpacketTransport / MemoryTransport links (never on SocketCAN).
// A record whose len byte is kSimControlLen (0xFF, impossible for a classic frame) is not a CAN frame: the receiving
// transport consumes it inside receive() and applies it to ITSELF (it is never returned to the caller). This is how
// a simulated arm (FakePiperArm, possibly in another process) makes the driver's sends fail with ENOBUFS etc.
//   data[0]    opcode: 1 = fail sends
//   data[1]    SendStatus to report (no_buffer_space, link_down, would_block)
//   data[2..3] count (big-endian u16): fail the next `count` sends (0 = none)
//   data[4..7] duration in ms (big-endian u32): fail every send for that long after receipt (0 = none)
#pragma once

#include <cstdint>

#include "lewam/hal/can_frame.h"
#include "lewam/hal/can_transport.h"

namespace lewam::hal {

constexpr uint8_t kSimControlLen = 0xFF;
constexpr uint8_t kSimOpFailSends = 1;

inline bool is_sim_control(const CanFrame& f) noexcept { return f.len == kSimControlLen; }

CanFrame make_sim_fail_sends(SendStatus status, uint16_t count, uint32_t duration_ms) noexcept;

// Injected send failures, shared by the sim back ends (not thread-safe by itself; owners guard it).
struct SendFailureInjector {
  SendStatus status = SendStatus::no_buffer_space;
  uint32_t remaining = 0;   // fail this many more sends
  int64_t until_ns = 0;     // fail every send before this time
  void arm(SendStatus s, uint32_t count, int64_t duration_ns, int64_t now_ns) noexcept;
  // True (and consumes one count) if this send must fail; `out` gets the status.
  bool should_fail(int64_t now_ns, SendStatus& out) noexcept;
  // Apply a sim control record; returns false if it was not a valid one.
  bool apply(const CanFrame& f, int64_t now_ns) noexcept;
};

// The errno a SendStatus stands for (for SendResult::sys_errno of injected failures; 0 if none).
int errno_for(SendStatus s) noexcept;

}  // namespace lewam::hal
