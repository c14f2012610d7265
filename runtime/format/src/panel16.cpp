#include "lewam/format/panel16.h"

#include <cstring>

namespace lewam::format {

PackedShape packed_shape(size_t n, size_t k) {
  return {n, k, (n + kPanel - 1) / kPanel * kPanel, (k + 1) / 2 * 2};
}

size_t packed_bytes(size_t n, size_t k, size_t elem_bytes) {
  const PackedShape s = packed_shape(n, k);
  return s.np * s.kp * elem_bytes;
}

uint16_t f32_to_bf16(float f) {
  uint32_t u;
  std::memcpy(&u, &f, 4);
  if ((u & 0x7f800000u) == 0x7f800000u && (u & 0x007fffffu)) return static_cast<uint16_t>((u >> 16) | 0x40u);  // quiet NaN
  const uint32_t rounding = 0x7fffu + ((u >> 16) & 1u);
  return static_cast<uint16_t>((u + rounding) >> 16);
}

float bf16_to_f32(uint16_t h) {
  const uint32_t u = static_cast<uint32_t>(h) << 16;
  float f;
  std::memcpy(&f, &u, 4);
  return f;
}

namespace {
// Index (in elements) of logical (row, col) inside a PANEL16 buffer; identical for f32 and bf16 because the bf16
// pair layout [kk][j][2] flattens to kk*32 + j*2 + (col&1), and the f32 layout [k][j] to k*16 + j.
inline size_t panel_index_f32(const PackedShape& s, size_t row, size_t col) {
  return (row / kPanel) * s.kp * kPanel + col * kPanel + row % kPanel;
}
inline size_t panel_index_bf16(const PackedShape& s, size_t row, size_t col) {
  return (row / kPanel) * s.kp * kPanel + (col / 2) * (2 * kPanel) + (row % kPanel) * 2 + (col & 1);
}
}  // namespace

void pack_panel16_f32(const float* src, size_t n, size_t k, float* dst) {
  const PackedShape s = packed_shape(n, k);
  std::memset(dst, 0, s.np * s.kp * sizeof(float));
  for (size_t r = 0; r < n; ++r)
    for (size_t c = 0; c < k; ++c) dst[panel_index_f32(s, r, c)] = src[r * k + c];
}

void pack_panel16_bf16(const float* src, size_t n, size_t k, uint16_t* dst) {
  const PackedShape s = packed_shape(n, k);
  std::memset(dst, 0, s.np * s.kp * sizeof(uint16_t));
  for (size_t r = 0; r < n; ++r)
    for (size_t c = 0; c < k; ++c) dst[panel_index_bf16(s, r, c)] = f32_to_bf16(src[r * k + c]);
}

float packed_at_f32(const float* packed, size_t n, size_t k, size_t row, size_t col) {
  return packed[panel_index_f32(packed_shape(n, k), row, col)];
}

float packed_at_bf16(const uint16_t* packed, size_t n, size_t k, size_t row, size_t col) {
  return bf16_to_f32(packed[panel_index_bf16(packed_shape(n, k), row, col)]);
}

}  // namespace lewam::format
