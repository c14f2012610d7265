// Weight layouts of the .lwm file, as the GEMM kernels consume them: y[M,N] = x[M,K] · Wᵀ, W given PyTorch-style as
// [N][K] row-major. Part of lewam_format (the reader validates stored sizes, the exporter packs); lewam_kernels uses
// the same definitions (lewam/kernels/pack.h names them in lewam::kernels).
//
// PANEL16 (the only packed layout, layout code 1 in the file's tensor directory):
//   N is split into panels of 16 output columns (the last panel zero-padded), K is padded to an even count.
//   f32 : panel p holds, for k = 0..Kp-1, the 16 values W[16p + j][k], j = 0..15           → [Np/16][Kp][16]
//   bf16: panel p holds, for kk = 0..Kp/2-1, the 16 pairs (W[16p+j][2kk], W[16p+j][2kk+1]) → [Np/16][Kp/2][16][2]
//   (the bf16 pair order is what AVX512-BF16 vdpbf16ps consumes; the f32 order feeds a broadcast-A FMA micro-kernel
//   on AVX-512 and, as 4×float32x4, on NEON.)
//   i8  : panel p holds, for kq = 0..Kq-1, the 16 quads (W[16p+j][4kq], .., W[16p+j][4kq+3]) → [Np/16][Kq][16][4],
//         Kq = ceil(K/4): one 32-bit lane per column and k quad, what vpdpbusd and SDOT consume (symmetric int8,
//         one f32 scale per output channel beside it in the file: quantize_panel16_i8).
//   Np = round_up(N, 16), Kp = round_up(K, 2) (f32, bf16) or round_up(K, 4) (i8). Padding is zero, so padded lanes
//   never change a result.
#pragma once

#include <cstddef>
#include <cstdint>

namespace lewam::format {

constexpr uint32_t kPanel = 16;

enum class Layout : uint32_t { row_major = 0, panel16 = 1 };

struct PackedShape {
  size_t n = 0, k = 0;    // logical
  size_t np = 0, kp = 0;  // padded
};

PackedShape packed_shape(size_t n, size_t k);           // f32 and bf16 (kp = round_up(k, 2))
PackedShape packed_shape_i8(size_t n, size_t k);        // i8 (kp = round_up(k, 4))
// Bytes of a PANEL16 matrix; elem_bytes = 4 (f32), 2 (bf16) or 1 (i8).
size_t packed_bytes(size_t n, size_t k, size_t elem_bytes);

// Pack a row-major [n][k] fp32 matrix. dst must hold packed_bytes(n, k, 4).
void pack_panel16_f32(const float* src, size_t n, size_t k, float* dst);
// Pack a row-major [n][k] fp32 matrix as bf16 (round to nearest even). dst must hold packed_bytes(n, k, 2).
void pack_panel16_bf16(const float* src, size_t n, size_t k, uint16_t* dst);

// Symmetric per-output-channel int8 of a row-major [n][k] fp32 matrix: scale[r] = max_c |W[r][c]| / 127 and
// q = round_half_even(W · (127 / max)) clamped to [-127, 127] (a row of zeros: scale 0, q 0). dst must hold
// packed_bytes(n, k, 1); scale n floats. false (dst unspecified) when a value is not finite.
bool quantize_panel16_i8(const float* src, size_t n, size_t k, int8_t* dst, float* scale);
// The int8 row quantizer shared by the weights above and, at run time, the activations (kernels::quantize_rows):
// the scale of a row whose largest magnitude is amax, and the factor its values are multiplied by before rounding.
// amax below kI8MinAmax counts as a zero row (scale 0, factor 0: 127 / amax would overflow); NaN gives a NaN scale.
constexpr float kI8MinAmax = 1e-30f;
inline float i8_scale(float amax) { return amax >= kI8MinAmax ? amax / 127.0f : amax >= 0.0f ? 0.0f : amax; }
inline float i8_factor(float amax) { return amax >= kI8MinAmax ? 127.0f / amax : 0.0f; }

// Element (row, col) of the logical [n][k] matrix from a packed buffer (for tests and debugging).
float packed_at_f32(const float* packed, size_t n, size_t k, size_t row, size_t col);
float packed_at_bf16(const uint16_t* packed, size_t n, size_t k, size_t row, size_t col);
int8_t packed_at_i8(const int8_t* packed, size_t n, size_t k, size_t row, size_t col);

// bf16 conversions (round to nearest even; NaN stays NaN).
uint16_t f32_to_bf16(float f);
float bf16_to_f32(uint16_t h);

}  // namespace lewam::format
