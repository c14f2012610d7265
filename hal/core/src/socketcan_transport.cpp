#include "lewam/hal/socketcan_transport.h"

#include <linux/can.h>
#include <linux/can/error.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>

#include "fd_util.h"

namespace lewam::hal {

bool piper_filter_accepts(uint32_t can_id) noexcept {
  for (const auto& flt : kPiperFilters)
    if ((can_id & flt.mask) == (flt.id & flt.mask)) return true;
  return false;
}

uint32_t piper_error_mask() noexcept {
  return CAN_ERR_TX_TIMEOUT | CAN_ERR_LOSTARB | CAN_ERR_CRTL | CAN_ERR_PROT | CAN_ERR_TRX | CAN_ERR_ACK |
         CAN_ERR_BUSOFF | CAN_ERR_RESTARTED;
}

std::string af_can_error_message(int err, const std::string& interface) {
  std::string m = "SocketCAN '" + interface + "': socket(PF_CAN, SOCK_RAW, CAN_RAW) failed: " + std::strerror(err);
  if (err == EAFNOSUPPORT || err == EPROTONOSUPPORT)
    m += " - AF_CAN is not available on this machine (kernel without the can/can_raw modules, or a container "
         "without them); use the simulated arm (SeqpacketTransport/MemoryTransport) or load can, can_raw (and vcan)";
  else if (err == EPERM || err == EACCES)
    m += " - not permitted to open CAN sockets here";
  return m;
}

bool classify_received(const CanFrame& f, size_t nbytes, bool msg_confirm, int64_t stamp_ns, RecvResult& out,
                       RxDrop& why) noexcept {
  why = RxDrop::none;
  if (nbytes != sizeof(CanFrame) || f.len > 8) {
    why = RxDrop::malformed;
    return false;
  }
  if (msg_confirm) {
    why = RxDrop::own_echo;
    return false;
  }
  out.stamp_ns = stamp_ns;
  if (f.is_error()) {
    out.kind = RecvKind::event;
    decode_error_frame(f, out.event);
    return true;
  }
  out.kind = RecvKind::frame;
  out.frame = f;
  return true;
}

bool SocketCanTransport::af_can_available() noexcept {
  const int fd = ::socket(PF_CAN, SOCK_RAW | SOCK_CLOEXEC, CAN_RAW);
  if (fd < 0) return false;
  ::close(fd);
  return true;
}

Result<std::unique_ptr<SocketCanTransport>> SocketCanTransport::open(const SocketCanOptions& o) {
  using R = Result<std::unique_ptr<SocketCanTransport>>;
  const std::string& ifn = o.interface;
  if (ifn.empty() || ifn.size() >= IFNAMSIZ)
    return R::failure("SocketCAN: interface name '" + ifn + "' is empty or longer than " +
                      std::to_string(IFNAMSIZ - 1) + " characters (binding to all interfaces is refused)");
  const int fd = ::socket(PF_CAN, SOCK_RAW | SOCK_CLOEXEC, CAN_RAW);
  if (fd < 0) return R::failure(af_can_error_message(errno, ifn));
  auto fail = [&](const std::string& what) {
    const int e = errno;
    ::close(fd);
    return R::failure("SocketCAN '" + ifn + "': " + what + (e ? std::string(": ") + std::strerror(e) : ""));
  };
  const unsigned ifindex = ::if_nametoindex(ifn.c_str());
  if (ifindex == 0) return fail("interface not found (if_nametoindex)");
  // Interface must be UP.
  ifreq ifr{};
  std::memcpy(ifr.ifr_name, ifn.c_str(), ifn.size() + 1);
  if (::ioctl(fd, SIOCGIFFLAGS, &ifr) == 0 && !(ifr.ifr_flags & IFF_UP)) {
    errno = 0;
    return fail("interface is DOWN (ip link set " + ifn + " up type can bitrate 1000000)");
  }

  can_filter filters[sizeof kPiperFilters / sizeof kPiperFilters[0]];
  for (size_t i = 0; i < sizeof kPiperFilters / sizeof kPiperFilters[0]; ++i) {
    filters[i].can_id = kPiperFilters[i].id;
    filters[i].can_mask = kPiperFilters[i].mask;
  }
  if (::setsockopt(fd, SOL_CAN_RAW, CAN_RAW_FILTER, filters, sizeof filters) != 0) return fail("CAN_RAW_FILTER");
  const can_err_mask_t err_mask = piper_error_mask();
  if (::setsockopt(fd, SOL_CAN_RAW, CAN_RAW_ERR_FILTER, &err_mask, sizeof err_mask) != 0)
    return fail("CAN_RAW_ERR_FILTER");
  const int zero = 0, one = 1;
  if (::setsockopt(fd, SOL_CAN_RAW, CAN_RAW_RECV_OWN_MSGS, &zero, sizeof zero) != 0)
    return fail("CAN_RAW_RECV_OWN_MSGS");
  const int lb = o.loopback ? 1 : 0;
  if (::setsockopt(fd, SOL_CAN_RAW, CAN_RAW_LOOPBACK, &lb, sizeof lb) != 0) return fail("CAN_RAW_LOOPBACK");
  if (::setsockopt(fd, SOL_SOCKET, SO_RXQ_OVFL, &one, sizeof one) != 0) return fail("SO_RXQ_OVFL");
  if (o.rcvbuf_bytes > 0) ::setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &o.rcvbuf_bytes, sizeof o.rcvbuf_bytes);

  sockaddr_can addr{};
  addr.can_family = AF_CAN;
  addr.can_ifindex = static_cast<int>(ifindex);  // never 0 (checked above)
  if (::bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr) != 0) return fail("bind");

  const int wake = ::eventfd(0, EFD_CLOEXEC | EFD_NONBLOCK);
  if (wake < 0) return fail("eventfd");
  return std::unique_ptr<SocketCanTransport>(new SocketCanTransport(fd, wake, ifn));
}

SocketCanTransport::SocketCanTransport(int fd, int wake_fd, std::string name)
    : fd_(fd), wake_fd_(wake_fd), name_(std::move(name)) {}

SocketCanTransport::~SocketCanTransport() {
  shutdown();
  if (fd_ >= 0) ::close(fd_);
  if (wake_fd_ >= 0) ::close(wake_fd_);
}

void SocketCanTransport::shutdown() noexcept {
  if (shut_.exchange(true)) return;
  detail::wake(wake_fd_);
}

SendResult SocketCanTransport::send(const CanFrame& f) noexcept {
  SendResult r;
  if (shut_.load(std::memory_order_acquire)) {
    r.status = SendStatus::closed;
  } else if (f.len > 8 || f.is_error()) {
    r.status = SendStatus::invalid_frame;
  } else {
    r = send_record(fd_, &f, sizeof f, 0);
  }
  if (r.ok())
    stats_.frames_sent.fetch_add(1, std::memory_order_relaxed);
  else
    stats_.send_failures.fetch_add(1, std::memory_order_relaxed);
  return r;
}

RecvResult SocketCanTransport::receive(int64_t timeout_ns) noexcept {
  RecvResult r;
  const detail::ReceiveWait wait(timeout_ns);
  for (;;) {
    if (shut_.load(std::memory_order_acquire) || link_down_reported_) {
      r.kind = RecvKind::closed;
      return r;
    }
    if (pending_drop_ > 0) {
      r.kind = RecvKind::event;
      r.event.bits = kEvRxOverflow;
      r.event.rx_dropped = pending_drop_;
      r.stamp_ns = monotonic_ns();
      pending_drop_ = 0;
      return r;
    }
    if (!wait.readable(fd_, wake_fd_, r)) return r;
    CanFrame f;
    iovec iov{&f, sizeof f};
    alignas(cmsghdr) char cbuf[CMSG_SPACE(sizeof(uint32_t)) + CMSG_SPACE(sizeof(timeval))];
    msghdr msg{};
    msg.msg_iov = &iov;
    msg.msg_iovlen = 1;
    msg.msg_control = cbuf;
    msg.msg_controllen = sizeof cbuf;
    ssize_t n;
    do {
      n = ::recvmsg(fd_, &msg, MSG_DONTWAIT);
    } while (n < 0 && errno == EINTR);
    const int64_t now = monotonic_ns();
    if (n < 0) {
      if (errno == EAGAIN || errno == EWOULDBLOCK) continue;
      // ENETDOWN (interface went down) or another hard error: report link down once.
      link_down_reported_ = true;
      r.kind = RecvKind::event;
      r.event.bits = kEvLinkDown;
      r.stamp_ns = now;
      return r;
    }
    for (cmsghdr* c = CMSG_FIRSTHDR(&msg); c; c = CMSG_NXTHDR(&msg, c)) {
      if (c->cmsg_level == SOL_SOCKET && c->cmsg_type == SO_RXQ_OVFL) {
        uint32_t drops;
        std::memcpy(&drops, CMSG_DATA(c), sizeof drops);
        if (drops != last_drop_count_) {  // the per-socket counter starts at 0
          const uint32_t diff = drops - last_drop_count_;
          pending_drop_ += diff;
          stats_.rx_dropped.fetch_add(diff, std::memory_order_relaxed);
        }
        last_drop_count_ = drops;
        have_drop_count_ = true;
      }
    }
    RxDrop why;
    if (!classify_received(f, static_cast<size_t>(n), (msg.msg_flags & MSG_CONFIRM) != 0, now, r, why)) {
      if (why == RxDrop::own_echo)
        stats_.own_echoes_dropped.fetch_add(1, std::memory_order_relaxed);
      else
        stats_.malformed.fetch_add(1, std::memory_order_relaxed);
      continue;
    }
    if (r.kind == RecvKind::event)
      stats_.error_frames.fetch_add(1, std::memory_order_relaxed);
    else
      stats_.frames_received.fetch_add(1, std::memory_order_relaxed);
    return r;
  }
}

}  // namespace lewam::hal
