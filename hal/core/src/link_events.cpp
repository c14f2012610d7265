// Shared by every back end: errno classification, error-frame decoding (linux/can/error.h), counters, the clock.
#include <linux/can.h>
#include <sys/socket.h>
#include <linux/can/error.h>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <ctime>

#include "lewam/hal/can_transport.h"

namespace lewam::hal {

const char* to_string(SendStatus s) noexcept {
  switch (s) {
    case SendStatus::ok: return "ok";
    case SendStatus::would_block: return "would_block (EAGAIN)";
    case SendStatus::no_buffer_space: return "no_buffer_space (ENOBUFS)";
    case SendStatus::link_down: return "link_down";
    case SendStatus::closed: return "closed";
    case SendStatus::invalid_frame: return "invalid_frame";
    case SendStatus::other_error: return "other_error";
  }
  return "?";
}

SendResult send_record(int fd, const void* record, size_t bytes, int flags) noexcept {
  SendResult r;
  for (;;) {
    const ssize_t n = ::send(fd, record, bytes, MSG_DONTWAIT | flags);
    if (n == static_cast<ssize_t>(bytes)) return r;
    if (n < 0 && errno == EINTR) continue;
    r.sys_errno = n < 0 ? errno : EIO;
    r.status = classify_send_errno(r.sys_errno);
    if (r.status == SendStatus::ok) r.status = SendStatus::other_error;
    return r;
  }
}

SendStatus classify_send_errno(int err) noexcept {
  switch (err) {
    case 0: return SendStatus::ok;
    case EAGAIN:
#if EWOULDBLOCK != EAGAIN
    case EWOULDBLOCK:
#endif
      return SendStatus::would_block;
    case ENOBUFS: return SendStatus::no_buffer_space;
    case ENETDOWN:
    case ENXIO:
    case ENODEV:
    case EPIPE:
    case ECONNRESET:
    case ENOTCONN:
    case ENETUNREACH:
      return SendStatus::link_down;
    case EBADF: return SendStatus::closed;
    case EINVAL:
    case EMSGSIZE:
      return SendStatus::invalid_frame;
    default: return SendStatus::other_error;
  }
}

bool decode_error_frame(const CanFrame& f, LinkEvent& out) noexcept {
  if (!f.is_error()) return false;
  LinkEvent ev;
  const uint32_t cls = f.id & kCanErrMask;
  ev.raw_id = f.id;
  ev.ctrl = f.data[1];
  ev.prot_type = f.data[2];
  ev.prot_location = f.data[3];
  ev.transceiver = f.data[4];
  ev.tx_errors = f.data[6];
  ev.rx_errors = f.data[7];
  if (cls & CAN_ERR_TX_TIMEOUT) ev.bits |= kEvTxTimeout;
  if (cls & CAN_ERR_LOSTARB) ev.bits |= kEvLostArbitration;
  if (cls & CAN_ERR_CRTL) {
    const uint8_t c = f.data[1];
    if (c & CAN_ERR_CRTL_RX_OVERFLOW) ev.bits |= kEvRxOverflow;
    if (c & CAN_ERR_CRTL_TX_OVERFLOW) ev.bits |= kEvTxOverflow;
    if (c & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING)) ev.bits |= kEvErrorWarning;
    if (c & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE)) ev.bits |= kEvErrorPassive;
    if (c & CAN_ERR_CRTL_ACTIVE) ev.bits |= kEvErrorActive;
  }
  if (cls & CAN_ERR_PROT) ev.bits |= kEvProtocol;
  if (cls & CAN_ERR_TRX) ev.bits |= kEvTransceiver;
  if (cls & CAN_ERR_ACK) ev.bits |= kEvAckError;
  if (cls & CAN_ERR_BUSOFF) ev.bits |= kEvBusOff;
  if (cls & CAN_ERR_BUSERROR) ev.bits |= kEvBusError;
  if (cls & CAN_ERR_RESTARTED) ev.bits |= kEvRestarted;
  if (cls & CAN_ERR_CNT) ev.bits |= kEvCounters;
  out = ev;
  return true;
}

CanFrame make_error_frame(const LinkEvent& ev) noexcept {
  CanFrame f;
  uint32_t cls = 0;
  uint8_t ctrl = ev.ctrl;
  if (ev.has(kEvTxTimeout)) cls |= CAN_ERR_TX_TIMEOUT;
  if (ev.has(kEvLostArbitration)) cls |= CAN_ERR_LOSTARB;
  if (ev.has(kEvRxOverflow)) ctrl |= CAN_ERR_CRTL_RX_OVERFLOW;
  if (ev.has(kEvTxOverflow)) ctrl |= CAN_ERR_CRTL_TX_OVERFLOW;
  if (ev.has(kEvErrorWarning) && !(ctrl & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING)))
    ctrl |= CAN_ERR_CRTL_TX_WARNING;
  if (ev.has(kEvErrorPassive) && !(ctrl & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE)))
    ctrl |= CAN_ERR_CRTL_TX_PASSIVE;
  if (ev.has(kEvErrorActive)) ctrl |= CAN_ERR_CRTL_ACTIVE;
  if (ctrl) cls |= CAN_ERR_CRTL;
  if (ev.has(kEvProtocol)) cls |= CAN_ERR_PROT;
  if (ev.has(kEvTransceiver)) cls |= CAN_ERR_TRX;
  if (ev.has(kEvAckError)) cls |= CAN_ERR_ACK;
  if (ev.has(kEvBusOff)) cls |= CAN_ERR_BUSOFF;
  if (ev.has(kEvBusError)) cls |= CAN_ERR_BUSERROR;
  if (ev.has(kEvRestarted)) cls |= CAN_ERR_RESTARTED;
  if (ev.has(kEvCounters)) cls |= CAN_ERR_CNT;
  f.id = CAN_ERR_FLAG | cls;
  f.len = CAN_ERR_DLC;
  f.data[1] = ctrl;
  f.data[2] = ev.prot_type;
  f.data[3] = ev.prot_location;
  f.data[4] = ev.transceiver;
  f.data[6] = ev.tx_errors;
  f.data[7] = ev.rx_errors;
  return f;
}

CanFrame make_bus_off_frame() noexcept {
  LinkEvent ev;
  ev.bits = kEvBusOff;
  return make_error_frame(ev);
}
CanFrame make_error_passive_frame(uint8_t tx_errors, uint8_t rx_errors) noexcept {
  LinkEvent ev;
  ev.bits = kEvCounters;
  ev.ctrl = (tx_errors >= 128 ? CAN_ERR_CRTL_TX_PASSIVE : 0) | (rx_errors >= 128 ? CAN_ERR_CRTL_RX_PASSIVE : 0);
  if (!ev.ctrl) ev.ctrl = CAN_ERR_CRTL_TX_PASSIVE;
  ev.tx_errors = tx_errors;
  ev.rx_errors = rx_errors;
  return make_error_frame(ev);
}
CanFrame make_error_active_frame() noexcept {
  LinkEvent ev;
  ev.bits = kEvErrorActive;
  return make_error_frame(ev);
}
CanFrame make_ack_error_frame() noexcept {
  LinkEvent ev;
  ev.bits = kEvAckError;
  return make_error_frame(ev);
}
CanFrame make_rx_overflow_frame() noexcept {
  LinkEvent ev;
  ev.bits = kEvRxOverflow;
  return make_error_frame(ev);
}

size_t format_event(const LinkEvent& ev, char* out, size_t cap) noexcept {
  static const struct {
    uint32_t bit;
    const char* name;
  } names[] = {{kEvBusOff, "bus_off"},         {kEvErrorPassive, "error_passive"}, {kEvErrorWarning, "error_warning"},
               {kEvErrorActive, "error_active"}, {kEvRxOverflow, "rx_overflow"},   {kEvTxOverflow, "tx_overflow"},
               {kEvAckError, "ack_error"},     {kEvLostArbitration, "lost_arbitration"},
               {kEvTxTimeout, "tx_timeout"},   {kEvProtocol, "protocol"},          {kEvTransceiver, "transceiver"},
               {kEvRestarted, "restarted"},    {kEvBusError, "bus_error"},         {kEvCounters, "counters"},
               {kEvLinkDown, "link_down"}};
  if (cap == 0) return 0;
  size_t pos = 0;
  out[0] = '\0';
  for (const auto& n : names) {
    if (!ev.has(n.bit)) continue;
    const int w = std::snprintf(out + pos, cap - pos, "%s%s", pos ? "|" : "", n.name);
    if (w < 0 || static_cast<size_t>(w) >= cap - pos) {
      out[cap - 1] = '\0';
      return cap - 1;
    }
    pos += static_cast<size_t>(w);
  }
  if (pos == 0) {
    const int w = std::snprintf(out, cap, "none");
    pos = w > 0 ? static_cast<size_t>(w) : 0;
  }
  return pos;
}

TransportStats AtomicTransportStats::load() const noexcept {
  TransportStats s;
  s.frames_sent = frames_sent.load(std::memory_order_relaxed);
  s.send_failures = send_failures.load(std::memory_order_relaxed);
  s.frames_received = frames_received.load(std::memory_order_relaxed);
  s.error_frames = error_frames.load(std::memory_order_relaxed);
  s.own_echoes_dropped = own_echoes_dropped.load(std::memory_order_relaxed);
  s.rx_dropped = rx_dropped.load(std::memory_order_relaxed);
  s.malformed = malformed.load(std::memory_order_relaxed);
  return s;
}

int64_t monotonic_ns() noexcept {
  timespec ts;
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<int64_t>(ts.tv_sec) * 1'000'000'000 + ts.tv_nsec;
}

}  // namespace lewam::hal
