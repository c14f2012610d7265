// What the kernel knows about a CAN network interface (rtnetlink RTM_GETLINK; works without AF_CAN and unprivileged):
// exists / up, link kind ("can" for a real adapter, "vcan", "vxcan"), bitrate, controller state, restart-ms and the
// error counters. For the start-up check of docs/piper-protocol.md §7 step 1 ("iface UP, bitrate 1 Mbit/s, skip the
// bitrate on vcan") and for bring-up diagnostics (the same facts as `ip -details -statistics link show canX`).
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>

#include "lewam/status.h"

namespace lewam::hal {

enum class CanState : uint8_t { error_active = 0, error_warning, error_passive, bus_off, stopped, sleeping, unknown };
const char* to_string(CanState s) noexcept;

struct CanLinkInfo {
  std::string name;
  int ifindex = 0;
  bool up = false;             // IFF_UP (administratively up)
  bool running = false;        // IFF_RUNNING / IFF_LOWER_UP (carrier)
  std::string kind;            // IFLA_INFO_KIND: "can", "vcan", "vxcan", "" if none (e.g. lo)
  bool has_bitrate = false;    // only real CAN devices report bit timing
  uint32_t bitrate = 0;        // bit/s
  bool has_state = false;
  CanState state = CanState::unknown;
  uint32_t restart_ms = 0;     // 0 = no automatic bus-off recovery
  bool has_berr = false;
  uint16_t tx_errors = 0, rx_errors = 0;
  bool is_virtual() const { return kind == "vcan" || kind == "vxcan"; }
};

// Query one interface by name. Errors name the interface ("no such interface", netlink failures).
Result<CanLinkInfo> query_can_link(const std::string& ifname);
// Parse one RTM_NEWLINK message (nlmsghdr + ifinfomsg + attributes) into `out`. Pure; tested with synthetic
// messages. Returns false if it is not a well-formed RTM_NEWLINK.
bool parse_link_message(const void* msg, size_t len, CanLinkInfo& out) noexcept;
// The start-up step-1 check (docs/piper-protocol.md §7): up, and for a real CAN device bitrate == expected (virtual
// devices skip the bitrate), and not bus-off. Error message names the interface and what was found.
Status check_can_link(const CanLinkInfo& info, uint32_t expected_bitrate = 1'000'000);

}  // namespace lewam::hal
