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
//   Np = round_up(N, 16), Kp = round_up(K, 2). Padding is zero, so padded lanes never change a result.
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

PackedShape packed_shape(size_t n, size_t k);
// Bytes of a PANEL16 matrix; elem_bytes = 4 (f32) or 2 (bf16).
size_t packed_bytes(size_t n, size_t k, size_t elem_bytes);

// Pack a row-major [n][k] fp32 matrix. dst must hold packed_bytes(n, k, 4).
void pack_panel16_f32(const float* src, size_t n, size_t k, float* dst);
// Pack a row-major [n][k] fp32 matrix as bf16 (round to nearest even). dst must hold packed_bytes(n, k, 2).
void pack_panel16_bf16(const float* src, size_t n, size_t k, uint16_t* dst);

// Element (row, col) of the logical [n][k] matrix from a packed buffer (for tests and debugging).
float packed_at_f32(const float* packed, size_t n, size_t k, size_t row, size_t col);
float packed_at_bf16(const uint16_t* packed, size_t n, size_t k, size_t row, size_t col);

// bf16 conversions (round to nearest even; NaN stays NaN).
uint16_t f32_to_bf16(float f);
float bf16_to_f32(uint16_t h);

}  // namespace lewam::format
