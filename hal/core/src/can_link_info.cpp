#include "lewam/hal/can_link_info.h"

#include <linux/can/netlink.h>
#include <linux/if_link.h>
#include <linux/netlink.h>
#include <linux/rtnetlink.h>
#include <net/if.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>

namespace lewam::hal {

const char* to_string(CanState s) noexcept {
  switch (s) {
    case CanState::error_active: return "ERROR-ACTIVE";
    case CanState::error_warning: return "ERROR-WARNING";
    case CanState::error_passive: return "ERROR-PASSIVE";
    case CanState::bus_off: return "BUS-OFF";
    case CanState::stopped: return "STOPPED";
    case CanState::sleeping: return "SLEEPING";
    case CanState::unknown: break;
  }
  return "UNKNOWN";
}

namespace {

// Walk rtattrs in [p, p+len).
template <class F>
void for_each_attr(const uint8_t* p, size_t len, F&& f) {
  while (len >= sizeof(rtattr)) {
    rtattr a;
    std::memcpy(&a, p, sizeof a);
    if (a.rta_len < sizeof(rtattr) || a.rta_len > len) return;
    f(a.rta_type & NLA_TYPE_MASK, p + RTA_LENGTH(0), static_cast<size_t>(a.rta_len) - RTA_LENGTH(0));
    const size_t step = RTA_ALIGN(a.rta_len);
    if (step >= len) return;
    p += step;
    len -= step;
  }
}

template <class T>
bool read_as(const uint8_t* p, size_t n, T& out) {
  if (n < sizeof(T)) return false;
  std::memcpy(&out, p, sizeof(T));
  return true;
}

}  // namespace

bool parse_link_message(const void* msg, size_t len, CanLinkInfo& out) noexcept {
  const auto* p = static_cast<const uint8_t*>(msg);
  nlmsghdr h;
  if (len < sizeof h) return false;
  std::memcpy(&h, p, sizeof h);
  if (h.nlmsg_type != RTM_NEWLINK || h.nlmsg_len > len || h.nlmsg_len < NLMSG_LENGTH(sizeof(ifinfomsg))) return false;
  ifinfomsg ifi;
  std::memcpy(&ifi, p + NLMSG_HDRLEN, sizeof ifi);
  out.ifindex = ifi.ifi_index;
  out.up = (ifi.ifi_flags & IFF_UP) != 0;
  constexpr unsigned kIffLowerUp = 1u << 16;  // IFF_LOWER_UP (linux/if.h clashes with net/if.h)
  out.running = (ifi.ifi_flags & (IFF_RUNNING | kIffLowerUp)) != 0;
  const size_t off = NLMSG_HDRLEN + NLMSG_ALIGN(sizeof(ifinfomsg));
  if (h.nlmsg_len < off) return false;
  for_each_attr(p + off, h.nlmsg_len - off, [&](unsigned type, const uint8_t* d, size_t n) {
    if (type == IFLA_IFNAME) {
      out.name.assign(reinterpret_cast<const char*>(d), strnlen(reinterpret_cast<const char*>(d), n));
    } else if (type == IFLA_LINKINFO) {
      for_each_attr(d, n, [&](unsigned t2, const uint8_t* d2, size_t n2) {
        if (t2 == IFLA_INFO_KIND) {
          out.kind.assign(reinterpret_cast<const char*>(d2), strnlen(reinterpret_cast<const char*>(d2), n2));
        } else if (t2 == IFLA_INFO_DATA) {
          for_each_attr(d2, n2, [&](unsigned t3, const uint8_t* d3, size_t n3) {
            if (t3 == IFLA_CAN_BITTIMING) {
              can_bittiming bt;
              if (read_as(d3, n3, bt)) {
                out.has_bitrate = true;
                out.bitrate = bt.bitrate;
              }
            } else if (t3 == IFLA_CAN_STATE) {
              uint32_t st;
              if (read_as(d3, n3, st)) {
                out.has_state = true;
                out.state = st <= CAN_STATE_SLEEPING ? static_cast<CanState>(st) : CanState::unknown;
              }
            } else if (t3 == IFLA_CAN_RESTART_MS) {
              read_as(d3, n3, out.restart_ms);
            } else if (t3 == IFLA_CAN_BERR_COUNTER) {
              can_berr_counter bc;
              if (read_as(d3, n3, bc)) {
                out.has_berr = true;
                out.tx_errors = bc.txerr;
                out.rx_errors = bc.rxerr;
              }
            }
          });
        }
      });
    }
  });
  return true;
}

Result<CanLinkInfo> query_can_link(const std::string& ifname) {
  using R = Result<CanLinkInfo>;
  if (ifname.empty() || ifname.size() >= IFNAMSIZ) return R::failure("CAN link: bad interface name '" + ifname + "'");
  const unsigned idx = ::if_nametoindex(ifname.c_str());
  if (idx == 0) return R::failure("CAN link '" + ifname + "': no such interface");
  const int fd = ::socket(AF_NETLINK, SOCK_RAW | SOCK_CLOEXEC, NETLINK_ROUTE);
  if (fd < 0) return R::failure("CAN link '" + ifname + "': netlink socket: " + std::strerror(errno));
  struct {
    nlmsghdr h;
    ifinfomsg i;
  } req{};
  req.h.nlmsg_len = NLMSG_LENGTH(sizeof(ifinfomsg));
  req.h.nlmsg_type = RTM_GETLINK;
  req.h.nlmsg_flags = NLM_F_REQUEST;
  req.h.nlmsg_seq = 1;
  req.i.ifi_family = AF_UNSPEC;
  req.i.ifi_index = static_cast<int>(idx);
  if (::send(fd, &req, req.h.nlmsg_len, 0) < 0) {
    const int e = errno;
    ::close(fd);
    return R::failure("CAN link '" + ifname + "': netlink send: " + std::strerror(e));
  }
  alignas(nlmsghdr) uint8_t buf[16384];
  for (;;) {
    pollfd p{fd, POLLIN, 0};
    if (::poll(&p, 1, 1000) <= 0) {
      ::close(fd);
      return R::failure("CAN link '" + ifname + "': no netlink answer");
    }
    const ssize_t n = ::recv(fd, buf, sizeof buf, 0);
    if (n <= 0) {
      const int e = errno;
      ::close(fd);
      return R::failure("CAN link '" + ifname + "': netlink recv: " + std::strerror(e));
    }
    size_t left = static_cast<size_t>(n);
    for (auto* h = reinterpret_cast<nlmsghdr*>(buf); NLMSG_OK(h, left); h = NLMSG_NEXT(h, left)) {
      if (h->nlmsg_type == NLMSG_ERROR) {
        int err = 0;
        if (h->nlmsg_len >= NLMSG_LENGTH(sizeof(nlmsgerr))) err = -reinterpret_cast<nlmsgerr*>(NLMSG_DATA(h))->error;
        ::close(fd);
        return R::failure("CAN link '" + ifname + "': netlink error: " + std::strerror(err));
      }
      CanLinkInfo info;
      if (parse_link_message(h, h->nlmsg_len, info) && info.ifindex == static_cast<int>(idx)) {
        ::close(fd);
        if (info.name.empty()) info.name = ifname;
        return info;
      }
    }
  }
}

Status check_can_link(const CanLinkInfo& i, uint32_t expected_bitrate) {
  const std::string who = "CAN interface '" + i.name + "'";
  if (!i.up) return Status::error(who + " is DOWN (sudo ip link set " + i.name + " up type can bitrate 1000000)");
  if (!i.is_virtual()) {
    if (i.kind != "can")
      return Status::error(who + " is not a CAN device (link kind '" + i.kind + "')");
    if (!i.has_bitrate || i.bitrate != expected_bitrate)
      return Status::error(who + " bitrate is " + (i.has_bitrate ? std::to_string(i.bitrate) : "unknown") +
                           " bit/s, expected " + std::to_string(expected_bitrate) +
                           " (sudo ip link set " + i.name + " down; sudo ip link set " + i.name +
                           " type can bitrate 1000000; sudo ip link set " + i.name + " up)");
    if (i.has_state && i.state == CanState::bus_off)
      return Status::error(who + " is BUS-OFF (restart: sudo ip link set " + i.name +
                           " type can restart, or set restart-ms)");
  }
  return Status::ok();
}

}  // namespace lewam::hal
