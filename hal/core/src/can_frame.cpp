#include "lewam/hal/can_frame.h"

#include <linux/can.h>

#include <cstdio>

namespace lewam::hal {

static_assert(sizeof(CanFrame) == sizeof(struct can_frame));
static_assert(offsetof(CanFrame, len) == offsetof(struct can_frame, len));
static_assert(offsetof(CanFrame, len8_dlc) == offsetof(struct can_frame, len8_dlc));
static_assert(offsetof(CanFrame, data) == offsetof(struct can_frame, data));
static_assert(kCanEffFlag == CAN_EFF_FLAG && kCanRtrFlag == CAN_RTR_FLAG && kCanErrFlag == CAN_ERR_FLAG);
static_assert(kCanSffMask == CAN_SFF_MASK && kCanEffMask == CAN_EFF_MASK && kCanMtu == CAN_MTU);

size_t format_frame(const CanFrame& f, char* out, size_t cap) noexcept {
  if (cap == 0) return 0;
  int n;
  if (f.is_extended() || f.is_error())
    n = std::snprintf(out, cap, "%08X#", static_cast<unsigned>(f.id & kCanEffMask));
  else
    n = std::snprintf(out, cap, "%03X#", static_cast<unsigned>(f.std_id()));
  if (n < 0) return 0;
  size_t pos = static_cast<size_t>(n) < cap ? static_cast<size_t>(n) : cap - 1;
  if (f.is_rtr()) {
    if (pos + 1 < cap) out[pos++] = 'R';
  } else {
    const uint8_t len = f.len > 8 ? 8 : f.len;
    static const char hex[] = "0123456789ABCDEF";
    for (uint8_t i = 0; i < len && pos + 2 < cap; ++i) {
      out[pos++] = hex[f.data[i] >> 4];
      out[pos++] = hex[f.data[i] & 15];
    }
  }
  out[pos] = '\0';
  return pos;
}

static int hexval(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
}

bool parse_frame(const char* text, CanFrame& out) noexcept {
  if (!text) return false;
  CanFrame f;
  size_t i = 0;
  uint32_t id = 0;
  while (text[i] && text[i] != '#') {
    const int v = hexval(text[i]);
    if (v < 0 || i >= 8) return false;
    id = (id << 4) | static_cast<uint32_t>(v);
    ++i;
  }
  if (text[i] != '#' || i == 0) return false;
  if (i == 3) {
    if (id > kCanSffMask) return false;
    f.id = id;
  } else if (i == 8) {
    if (id > kCanEffMask) return false;
    f.id = id | kCanEffFlag;
  } else {
    return false;
  }
  ++i;
  if (text[i] == 'R' && text[i + 1] == '\0') {
    f.id |= kCanRtrFlag;
    out = f;
    return true;
  }
  uint8_t len = 0;
  while (text[i]) {
    const int hi = hexval(text[i]);
    const int lo = text[i + 1] ? hexval(text[i + 1]) : -1;
    if (hi < 0 || lo < 0 || len >= 8) return false;
    f.data[len++] = static_cast<uint8_t>(hi << 4 | lo);
    i += 2;
  }
  f.len = len;
  out = f;
  return true;
}

}  // namespace lewam::hal
