#include "lewam/format/panel16.h"

#include <algorithm>
#include <cmath>
#include <cstring>

namespace lewam::format {

PackedShape packed_shape(size_t n, size_t k) {
  return {n, k, (n + kPanel - 1) / kPanel * kPanel, (k + 1) / 2 * 2};
}

PackedShape packed_shape_i8(size_t n, size_t k) {
  return {n, k, (n + kPanel - 1) / kPanel * kPanel, (k + 3) / 4 * 4};
}

size_t packed_bytes(size_t n, size_t k, size_t elem_bytes) {
  const PackedShape s = elem_bytes == 1 ? packed_shape_i8(n, k) : packed_shape(n, k);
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
// i8 quads [kq][j][4] flatten to kq*64 + j*4 + (col&3).
inline size_t panel_index_i8(const PackedShape& s, size_t row, size_t col) {
  return (row / kPanel) * s.kp * kPanel + (col / 4) * (4 * kPanel) + (row % kPanel) * 4 + (col & 3);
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

bool quantize_panel16_i8(const float* src, size_t n, size_t k, int8_t* dst, float* scale) {
  const PackedShape s = packed_shape_i8(n, k);
  std::memset(dst, 0, s.np * s.kp);
  for (size_t r = 0; r < n; ++r) {
    const float* row = src + r * k;
    float amax = 0.0f;
    for (size_t c = 0; c < k; ++c) {
      if (!std::isfinite(row[c])) return false;
      amax = std::max(amax, std::fabs(row[c]));
    }
    scale[r] = i8_scale(amax);
    const float f = i8_factor(amax);
    for (size_t c = 0; c < k; ++c) {
      const float q = std::nearbyint(row[c] * f);  // round half to even (the default rounding mode)
      dst[panel_index_i8(s, r, c)] = static_cast<int8_t>(std::min(127.0f, std::max(-127.0f, q)));
    }
  }
  return true;
}

float packed_at_f32(const float* packed, size_t n, size_t k, size_t row, size_t col) {
  return packed[panel_index_f32(packed_shape(n, k), row, col)];
}

float packed_at_bf16(const uint16_t* packed, size_t n, size_t k, size_t row, size_t col) {
  return bf16_to_f32(packed[panel_index_bf16(packed_shape(n, k), row, col)]);
}

int8_t packed_at_i8(const int8_t* packed, size_t n, size_t k, size_t row, size_t col) {
  return packed[panel_index_i8(packed_shape_i8(n, k), row, col)];
}

}  // namespace lewam::format
