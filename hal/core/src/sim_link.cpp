#include "lewam/hal/sim_link.h"

#include <cerrno>

namespace lewam::hal {

CanFrame make_sim_fail_sends(SendStatus status, uint16_t count, uint32_t duration_ms) noexcept {
  CanFrame f;
  f.id = 0;
  f.len = kSimControlLen;
  f.data[0] = kSimOpFailSends;
  f.data[1] = static_cast<uint8_t>(status);
  f.data[2] = static_cast<uint8_t>(count >> 8);
  f.data[3] = static_cast<uint8_t>(count);
  f.data[4] = static_cast<uint8_t>(duration_ms >> 24);
  f.data[5] = static_cast<uint8_t>(duration_ms >> 16);
  f.data[6] = static_cast<uint8_t>(duration_ms >> 8);
  f.data[7] = static_cast<uint8_t>(duration_ms);
  return f;
}

void SendFailureInjector::arm(SendStatus s, uint32_t count, int64_t duration_ns, int64_t now_ns) noexcept {
  status = s;
  remaining = count;
  until_ns = duration_ns > 0 ? now_ns + duration_ns : 0;
}

bool SendFailureInjector::should_fail(int64_t now_ns, SendStatus& out) noexcept {
  if (remaining > 0) {
    --remaining;
    out = status;
    return true;
  }
  if (until_ns != 0 && now_ns < until_ns) {
    out = status;
    return true;
  }
  return false;
}

bool SendFailureInjector::apply(const CanFrame& f, int64_t now_ns) noexcept {
  if (!is_sim_control(f) || f.data[0] != kSimOpFailSends) return false;
  const auto s = static_cast<SendStatus>(f.data[1]);
  if (s != SendStatus::no_buffer_space && s != SendStatus::link_down && s != SendStatus::would_block &&
      s != SendStatus::other_error)
    return false;
  const uint32_t count = static_cast<uint32_t>(f.data[2]) << 8 | f.data[3];
  const uint32_t ms = static_cast<uint32_t>(f.data[4]) << 24 | static_cast<uint32_t>(f.data[5]) << 16 |
                      static_cast<uint32_t>(f.data[6]) << 8 | f.data[7];
  arm(s, count, static_cast<int64_t>(ms) * 1'000'000, now_ns);
  return true;
}

int errno_for(SendStatus s) noexcept {
  switch (s) {
    case SendStatus::would_block: return EAGAIN;
    case SendStatus::no_buffer_space: return ENOBUFS;
    case SendStatus::link_down: return ENETDOWN;
    case SendStatus::other_error: return EIO;
    default: return 0;
  }
}

}  // namespace lewam::hal
