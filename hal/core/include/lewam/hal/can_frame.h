// The classic CAN frame every transport carries: byte-for-byte the Linux `struct can_frame` (16 bytes, CAN_MTU), so a
// SocketCAN read/write, a SOCK_SEQPACKET record and an in-memory queue entry are the same bytes
// (docs/piper-protocol.md §13.1, §14).
//   id        u32 in HOST byte order: bit31 EFF (extended), bit30 RTR, bit29 ERR (error frame), low 11 bits = ID
//   len       payload length 0..8 (`can_dlc` in older Linux headers)
//   data[8]   payload; Piper fields inside it are big-endian (the codec handles that)
// Header-only, no Linux headers needed (static_asserts against <linux/can.h> live in core/src/can_frame.cpp).
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <cstring>

namespace lewam::hal {

constexpr uint32_t kCanEffFlag = 0x80000000u;  // CAN_EFF_FLAG
constexpr uint32_t kCanRtrFlag = 0x40000000u;  // CAN_RTR_FLAG
constexpr uint32_t kCanErrFlag = 0x20000000u;  // CAN_ERR_FLAG
constexpr uint32_t kCanSffMask = 0x000007FFu;  // CAN_SFF_MASK
constexpr uint32_t kCanEffMask = 0x1FFFFFFFu;  // CAN_EFF_MASK
constexpr uint32_t kCanErrMask = 0x1FFFFFFFu;  // CAN_ERR_MASK (error class bits)
constexpr size_t kCanMtu = 16;                 // CAN_MTU

struct CanFrame {
  uint32_t id = 0;        // can_id incl. flags
  uint8_t len = 0;        // payload length
  uint8_t pad = 0;        // __pad
  uint8_t res0 = 0;       // __res0
  uint8_t len8_dlc = 0;   // only for DLC 9..15 on 8-byte payloads; always 0 for us
  alignas(8) uint8_t data[8] = {0, 0, 0, 0, 0, 0, 0, 0};

  uint32_t std_id() const noexcept { return id & kCanSffMask; }
  bool is_extended() const noexcept { return (id & kCanEffFlag) != 0; }
  bool is_rtr() const noexcept { return (id & kCanRtrFlag) != 0; }
  bool is_error() const noexcept { return (id & kCanErrFlag) != 0; }
  // A standard 11-bit data frame (what the Piper protocol consists of).
  bool is_std_data() const noexcept { return (id & (kCanEffFlag | kCanRtrFlag | kCanErrFlag)) == 0; }
};
static_assert(sizeof(CanFrame) == kCanMtu, "CanFrame must match struct can_frame (16 bytes)");
static_assert(offsetof(CanFrame, data) == 8, "CanFrame::data must be at offset 8 like struct can_frame");

// A standard data frame with DLC 8 (all Piper frames), payload zeroed.
inline CanFrame make_frame(uint32_t std_id) noexcept {
  CanFrame f;
  f.id = std_id & kCanSffMask;
  f.len = 8;
  return f;
}
inline CanFrame make_frame(uint32_t std_id, const std::array<uint8_t, 8>& bytes) noexcept {
  CanFrame f = make_frame(std_id);
  std::memcpy(f.data, bytes.data(), 8);
  return f;
}

inline bool operator==(const CanFrame& a, const CanFrame& b) noexcept {
  if (a.id != b.id || a.len != b.len) return false;
  const uint8_t n = a.len > 8 ? 8 : a.len;
  return std::memcmp(a.data, b.data, n) == 0;
}

// candump-style text "1A5#00112233": standard IDs as 3 hex digits, extended as 8, "R" for RTR. `out` needs 32 bytes.
// Returns the number of characters written (without the NUL).
size_t format_frame(const CanFrame& f, char* out, size_t cap) noexcept;
// Parse "ID#HEXBYTES" (cansend's notation, as in docs/piper-protocol.md, e.g. "155#00002710FFFFEA84"). Returns false
// on malformed text.
bool parse_frame(const char* text, CanFrame& out) noexcept;

}  // namespace lewam::hal
