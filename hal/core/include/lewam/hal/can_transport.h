// CanTransport: one classic-CAN link to ONE arm's bus (docs/piper-protocol.md §13, §14). Back ends:
//   SocketCanTransport  (socketcan_transport.h)  the robot: PF_CAN/SOCK_RAW/CAN_RAW bound to one interface (or vcan)
//   SeqpacketTransport  (seqpacket_transport.h)  socketpair / named unix SOCK_SEQPACKET carrying 16-byte can_frame
//                                                records (tests, HIL, demo; the peer may be another process)
//   MemoryTransport     (memory_transport.h)     in-process queue pair, deterministic, injectable send failures
// Related: can_link_info.h (interface up / bitrate / bus state via rtnetlink), sim_link.h (sim-only control records),
// fake_piper.h (the simulated arm on the other end).
//
// Threading contract (all back ends): send() may be called from one thread while receive() runs in another; at most
// one thread calls receive() and at most one calls send() at a time. shutdown() may be called from any thread at any
// time, is idempotent, and wakes a receive() that is blocked. stats() may be read from any thread.
//
// Hot-path contract: send() and receive() allocate nothing, throw nothing, log nothing. send() never blocks.
//
// Error frames: a received frame with kCanErrFlag is never returned as a frame. It is decoded by
// decode_error_frame() into a LinkEvent and returned as RecvKind::event. The same applies to SOCK_SEQPACKET and
// memory links, so a simulated arm can deliver "bus-off" exactly as the kernel would.
//
// Own frames: receive() never returns a frame that this transport sent. SocketCAN: CAN_RAW_RECV_OWN_MSGS is set to 0
// explicitly (the default), and any frame the kernel still flags MSG_CONFIRM (= sent by this socket) is dropped and
// counted in stats().own_echoes_dropped. CAN_RAW_LOOPBACK stays on (other local sockets such as candump or a vcan
// simulator still see our frames); because the driver uses ONE socket per interface for both TX and RX, our own 0x15x
// frames can never reach our receiver and trip the foreign-commander check. A 0x15x frame that does arrive was sent
// by another node or another local socket: that is a genuine foreign commander.
#pragma once

#include <atomic>
#include <cstdint>

#include "lewam/hal/can_frame.h"

namespace lewam::hal {

// ---------------------------------------------------------------------------------------------------------- send --
enum class SendStatus : uint8_t {
  ok = 0,
  would_block,      // EAGAIN/EWOULDBLOCK: socket buffer full (peer not draining)
  no_buffer_space,  // ENOBUFS: CAN TX queue full, typically nobody ACKs (arm off / cable off); piper-protocol §13.5
  link_down,        // ENETDOWN / ENXIO / ENODEV (interface down or gone), EPIPE/ECONNRESET (seqpacket peer closed)
  closed,           // shutdown() was called on this transport
  invalid_frame,    // len > 8 or an id this transport refuses (nothing was sent)
  other_error,      // any other errno (in SendResult::sys_errno)
};
const char* to_string(SendStatus s) noexcept;

struct SendResult {
  SendStatus status = SendStatus::ok;
  int sys_errno = 0;  // the errno behind a failure (0 for ok / closed / invalid_frame); injected failures carry
                      // the errno they imitate (ENOBUFS, ENETDOWN, EAGAIN)
  bool ok() const noexcept { return status == SendStatus::ok; }
};

// Map an errno from write()/send() to a SendStatus (shared by all fd back ends; tested directly).
SendStatus classify_send_errno(int err) noexcept;

// One non-blocking send() of a whole record on an fd back end (retries EINTR; a short write or an errno becomes the
// classified SendResult). flags are added to MSG_DONTWAIT.
SendResult send_record(int fd, const void* record, size_t bytes, int flags) noexcept;

// -------------------------------------------------------------------------------------------------------- events --
// Link/error conditions. One error frame can carry several, so they are bits.
enum LinkEventBits : uint32_t {
  kEvBusOff = 1u << 0,           // CAN_ERR_BUSOFF: controller is off the bus until restarted (fatal)
  kEvErrorPassive = 1u << 1,     // CAN_ERR_CRTL with RX_PASSIVE or TX_PASSIVE
  kEvErrorWarning = 1u << 2,     // CAN_ERR_CRTL with RX_WARNING or TX_WARNING
  kEvErrorActive = 1u << 3,      // CAN_ERR_CRTL_ACTIVE: back to error-active (recovery)
  kEvRxOverflow = 1u << 4,       // CAN_ERR_CRTL_RX_OVERFLOW, or the SO_RXQ_OVFL drop counter increased
  kEvTxOverflow = 1u << 5,       // CAN_ERR_CRTL_TX_OVERFLOW
  kEvAckError = 1u << 6,         // CAN_ERR_ACK: no node acknowledged our frame (arm unpowered / unplugged)
  kEvLostArbitration = 1u << 7,  // CAN_ERR_LOSTARB
  kEvTxTimeout = 1u << 8,        // CAN_ERR_TX_TIMEOUT
  kEvProtocol = 1u << 9,         // CAN_ERR_PROT (bit/form/stuff error ...), details in prot_type/prot_location
  kEvTransceiver = 1u << 10,     // CAN_ERR_TRX (wiring), details in transceiver
  kEvRestarted = 1u << 11,       // CAN_ERR_RESTARTED: controller restarted after bus-off
  kEvBusError = 1u << 12,        // CAN_ERR_BUSERROR (not requested by SocketCanTransport; may flood)
  kEvCounters = 1u << 13,        // CAN_ERR_CNT: tx_errors/rx_errors valid
  kEvLinkDown = 1u << 14,        // not an error frame: ENETDOWN on receive, POLLHUP/EOF on a seqpacket peer
};

struct LinkEvent {
  uint32_t bits = 0;         // LinkEventBits
  uint8_t ctrl = 0;          // error frame data[1] (controller status bits, CAN_ERR_CRTL_*)
  uint8_t prot_type = 0;     // data[2]
  uint8_t prot_location = 0; // data[3]
  uint8_t transceiver = 0;   // data[4]
  uint8_t tx_errors = 0;     // data[6] (valid with kEvCounters; many drivers fill it with CRTL events too)
  uint8_t rx_errors = 0;     // data[7]
  uint32_t rx_dropped = 0;   // kEvRxOverflow from SO_RXQ_OVFL: frames the kernel dropped since the last event
  uint32_t raw_id = 0;       // the error frame's can_id (incl. kCanErrFlag); 0 if not from an error frame
  bool has(uint32_t b) const noexcept { return (bits & b) != 0; }
};

// Decode a SocketCAN error frame (id has kCanErrFlag, linux/can/error.h layout). Returns false if `f` is not an error
// frame. Pure function, used by every back end and tested with synthetic frames.
bool decode_error_frame(const CanFrame& f, LinkEvent& out) noexcept;
// Build an error frame (the inverse, for simulators and tests): class bits from `ev.bits`, data from the fields.
CanFrame make_error_frame(const LinkEvent& ev) noexcept;
// Convenience: the error frames a controller emits for bus-off / error-passive / ACK error / RX overflow.
CanFrame make_bus_off_frame() noexcept;
CanFrame make_error_passive_frame(uint8_t tx_errors = 128, uint8_t rx_errors = 0) noexcept;
CanFrame make_error_active_frame() noexcept;
CanFrame make_ack_error_frame() noexcept;
CanFrame make_rx_overflow_frame() noexcept;
// "bus_off|error_passive|..." into `out` (cap >= 160 is always enough). Returns characters written.
size_t format_event(const LinkEvent& ev, char* out, size_t cap) noexcept;

// ------------------------------------------------------------------------------------------------------- receive --
enum class RecvKind : uint8_t {
  frame,    // `frame` holds a standard or extended data/RTR frame (never an error frame, never our own echo)
  timeout,  // nothing arrived within the timeout
  event,    // `event` holds a link/error event (decoded error frame, overflow, link down)
  closed,   // shutdown() was called, or the link went down and that was already reported once as kEvLinkDown
};

struct RecvResult {
  RecvKind kind = RecvKind::timeout;
  CanFrame frame{};
  int64_t stamp_ns = 0;  // CLOCK_MONOTONIC when receive() got it (memory: the bus clock); set for frame and event
  LinkEvent event{};
};

struct TransportStats {
  uint64_t frames_sent = 0;
  uint64_t send_failures = 0;       // every non-ok SendResult (incl. injected ones)
  uint64_t frames_received = 0;     // data frames returned by receive()
  uint64_t error_frames = 0;        // error frames decoded into events
  uint64_t own_echoes_dropped = 0;  // MSG_CONFIRM echoes dropped (SocketCAN only)
  uint64_t rx_dropped = 0;          // SO_RXQ_OVFL total (SocketCAN), or frames lost to a full memory queue
  uint64_t malformed = 0;           // records of the wrong size / len > 8, dropped
};

class CanTransport {
 public:
  virtual ~CanTransport() = default;
  CanTransport() = default;
  CanTransport(const CanTransport&) = delete;
  CanTransport& operator=(const CanTransport&) = delete;

  // Send one frame without blocking. Non-ok results are also counted in stats().
  virtual SendResult send(const CanFrame& f) noexcept = 0;
  // Wait up to timeout_ns (0 = poll once, < 0 = wait forever) for a frame or an event. EINTR is retried with the
  // remaining time. Returns within timeout + scheduling latency (tested: 20 ms timeout on a silent link).
  virtual RecvResult receive(int64_t timeout_ns) noexcept = 0;
  // Close the link and wake a blocked receive() (which then returns RecvKind::closed). Idempotent, any thread.
  // After shutdown() send() returns SendStatus::closed. The object may be destroyed only after receive() returned.
  virtual void shutdown() noexcept = 0;
  virtual TransportStats stats() const noexcept = 0;
  // Interface name / description for messages ("can_left", "seqpacket fd 7", "memory:a").
  virtual const char* name() const noexcept = 0;
};

// Lock-free counters shared by the back ends' implementations (relaxed atomics; stats() copies them).
struct AtomicTransportStats {
  std::atomic<uint64_t> frames_sent{0}, send_failures{0}, frames_received{0}, error_frames{0},
      own_echoes_dropped{0}, rx_dropped{0}, malformed{0};
  TransportStats load() const noexcept;
};

// CLOCK_MONOTONIC now, in ns (the time base of every stamp in the HAL).
int64_t monotonic_ns() noexcept;

}  // namespace lewam::hal
