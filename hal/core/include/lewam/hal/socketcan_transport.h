// SocketCanTransport: the robot's link. One PF_CAN/SOCK_RAW/CAN_RAW socket per arm interface, used for both TX and
// RX (docs/piper-protocol.md §12, §13):
//   * bound to ONE interface by index (if_nametoindex); an empty/unknown name is an error, ifindex 0 (= all CAN
//     interfaces, which would merge both arms' buses) is never used.
//   * CAN_RAW_FILTER: standard data frames only (EFF|RTR in every mask) for 0x2A0-0x2AF, 0x250-0x25F, 0x260-0x26F,
//     0x470-0x47F, 0x4AF and the commander range 0x150-0x15F (foreign-commander detection).
//   * CAN_RAW_ERR_FILTER: TX_TIMEOUT | LOSTARB | CRTL | PROT | TRX | ACK | BUSOFF | RESTARTED (not BUSERROR: floods).
//   * CAN_RAW_RECV_OWN_MSGS = 0; frames flagged MSG_CONFIRM are dropped as own echoes (see can_transport.h).
//   * SO_RXQ_OVFL on: an increase of the kernel drop counter is reported as an event with kEvRxOverflow.
//   * SO_RCVBUF raised to rcvbuf_bytes (capped by net.core.rmem_max; the effective size is logged by open()).
//   * receive(): ppoll on {socket, eventfd} then recvmsg(MSG_DONTWAIT); CLOCK_MONOTONIC stamp after recvmsg;
//     ENETDOWN on read -> kEvLinkDown event.
//   * send(): one write of 16 bytes with MSG_DONTWAIT; ENOBUFS (nobody ACKs / txqueue full), ENETDOWN, EAGAIN reported
//     as SendStatus; nothing is queued or retried.
// Where AF_CAN does not exist (this development machine, CI: socket() fails with EAFNOSUPPORT), open() returns an
// error whose message says "AF_CAN is not available on this machine" (tested).
#pragma once

#include <atomic>
#include <cstdint>
#include <memory>
#include <string>

#include "lewam/hal/can_transport.h"
#include "lewam/status.h"

namespace lewam::hal {

struct SocketCanOptions {
  std::string interface;             // e.g. "can_left"
  int rcvbuf_bytes = 1 << 20;        // requested SO_RCVBUF
  bool loopback = true;              // CAN_RAW_LOOPBACK (other local sockets see our frames)
};

// One CAN_RAW_FILTER entry {can_id, can_mask}.
struct CanFilter {
  uint32_t id, mask;
};
// The filter set open() installs (exposed for tests and docs).
constexpr CanFilter kPiperFilters[] = {
    {0x2A0, 0x7F0 | kCanEffFlag | kCanRtrFlag}, {0x250, 0x7F0 | kCanEffFlag | kCanRtrFlag},
    {0x260, 0x7F0 | kCanEffFlag | kCanRtrFlag}, {0x470, 0x7F0 | kCanEffFlag | kCanRtrFlag},
    {0x4AF, 0x7FF | kCanEffFlag | kCanRtrFlag}, {0x150, 0x7F0 | kCanEffFlag | kCanRtrFlag},
};
// Would a received can_id pass kPiperFilters (kernel rule: (rx & mask) == (id & mask), OR-ed)? For tests.
bool piper_filter_accepts(uint32_t can_id) noexcept;
// The CAN_RAW_ERR_FILTER mask open() installs.
uint32_t piper_error_mask() noexcept;

class SocketCanTransport final : public CanTransport {
 public:
  static Result<std::unique_ptr<SocketCanTransport>> open(const SocketCanOptions& options);
  // True if socket(PF_CAN, SOCK_RAW, CAN_RAW) works here (for tests that skip without AF_CAN).
  static bool af_can_available() noexcept;
  ~SocketCanTransport() override;

  SendResult send(const CanFrame& f) noexcept override;
  RecvResult receive(int64_t timeout_ns) noexcept override;
  void shutdown() noexcept override;
  TransportStats stats() const noexcept override { return stats_.load(); }
  const char* name() const noexcept override { return name_.c_str(); }

 private:
  SocketCanTransport(int fd, int wake_fd, std::string name);
  int fd_ = -1;
  int wake_fd_ = -1;
  std::string name_;
  std::atomic<bool> shut_{false};
  bool link_down_reported_ = false;
  uint32_t last_drop_count_ = 0;
  bool have_drop_count_ = false;
  uint32_t pending_drop_ = 0;  // drop-counter increase to report as the next event
  AtomicTransportStats stats_;
};

// Shared receive-path classification (used by SocketCAN and testable without AF_CAN): given one received record,
// its size and recvmsg flags, the SO_RXQ_OVFL counter if present, fill `out`. Returns false if the record must be
// dropped (wrong size -> malformed, MSG_CONFIRM -> own echo); `why` says which (counters are the caller's).
enum class RxDrop : uint8_t { none, malformed, own_echo };
bool classify_received(const CanFrame& f, size_t nbytes, bool msg_confirm, int64_t stamp_ns, RecvResult& out,
                       RxDrop& why) noexcept;
// Message for a failed socket(PF_CAN, ...) (EAFNOSUPPORT -> "AF_CAN is not available on this machine ...").
std::string af_can_error_message(int err, const std::string& interface);

}  // namespace lewam::hal
