// Internal: the per-ISA entry points behind kernels.h. Only the files compiled for an ISA define its functions.
#pragma once

#include <type_traits>

#include "lewam/kernels/kernels.h"

namespace lewam::kernels {

namespace portable {
void gemm_f32(const float* x, size_t ldx, size_t m, const Panels& w, const Epilogue& ep, float* y, size_t ldy,
              size_t n0, size_t n1);
void gemm_bf16(const uint16_t* x16, size_t ldx16, size_t m, const Panels& w, const Epilogue& ep, float* y,
               size_t ldy, size_t n0, size_t n1);
void gelu(float* x, size_t n);
void softmax_rows(float* s, size_t lds, size_t rows, size_t n, float scale, size_t valid_base, size_t valid_step);
}  // namespace portable

#if defined(__x86_64__)
namespace avx512 {
void gemm_f32(const float* x, size_t ldx, size_t m, const Panels& w, const Epilogue& ep, float* y, size_t ldy,
              size_t n0, size_t n1);
// Widens bf16 weights and activations to f32 (AVX-512F without BF16).
void gemm_bf16_widen(const uint16_t* x16, size_t ldx16, size_t m, const Panels& w, const Epilogue& ep, float* y,
                     size_t ldy, size_t n0, size_t n1);
void gemm_bf16_dp(const uint16_t* x16, size_t ldx16, size_t m, const Panels& w, const Epilogue& ep, float* y,
                  size_t ldy, size_t n0, size_t n1);
void gelu(float* x, size_t n);
void softmax_rows(float* s, size_t lds, size_t rows, size_t n, float scale, size_t valid_base, size_t valid_step);
// Bit-identical to the C++ layernorm / rmsnorm (same partial sums and reduction tree, no FMA).
void layernorm(const float* x, size_t ldx, float* y, size_t ldy, size_t n, float eps, const float* w,
               const float* b, const float* shift, const float* scale, size_t r0, size_t r1);
void rmsnorm(const float* x, size_t ldx, float* y, size_t ldy, size_t n, float eps, const float* w, size_t r0,
             size_t r1);
// Bit-identical to the C++ rope (the same products and sums, no FMA).
void rope(float* x, size_t ldx, size_t heads, size_t dh, const float* cos_t, const float* sin_t, size_t ldt,
          size_t dt, size_t dhh, size_t dw, size_t r0, size_t r1);
// vcvtne2ps2bf16 (round to nearest even), AVX512-BF16 only.
void to_bf16_rows(const float* x, size_t ldx, size_t k, uint16_t* x16, size_t ldx16, size_t r0, size_t r1,
                  Stores st);
// softmax_rows, then the probabilities rounded to bf16 into p16 (row stride ld16 ≥ n, zero past the valid
// columns) as to_bf16_rows would, in the normalising pass (AVX512-BF16). s is left holding the exponentials.
void softmax_rows_bf16(float* s, size_t lds, size_t rows, size_t n, float scale, size_t valid_base,
                       size_t valid_step, uint16_t* p16, size_t ld16);
// bf16 K/V packs with vcvtne2ps2bf16 (AVX512-BF16 and AVX512BW).
void pack_k_bf16(const float* k, size_t ld, size_t head, size_t dh, uint16_t* kpack, size_t t0, size_t t1,
                 Stores st);
void pack_v_bf16(const float* v, size_t ld, size_t head, size_t dh, uint16_t* vpack, size_t cap, size_t t0,
                 size_t t1, Stores st);
}  // namespace avx512
#endif

#if defined(__x86_64__)
namespace avx2 {
void gemm_f32(const float* x, size_t ldx, size_t m, const Panels& w, const Epilogue& ep, float* y, size_t ldy,
              size_t n0, size_t n1);
// bf16 weights and activations widened to f32 in registers (half the weight bytes of f32).
void gemm_bf16(const uint16_t* x16, size_t ldx16, size_t m, const Panels& w, const Epilogue& ep, float* y,
               size_t ldy, size_t n0, size_t n1);
void gelu(float* x, size_t n);
void softmax_rows(float* s, size_t lds, size_t rows, size_t n, float scale, size_t valid_base, size_t valid_step);
}  // namespace avx2
#endif

#if defined(__aarch64__)
namespace neon {
void gemm_f32(const float* x, size_t ldx, size_t m, const Panels& w, const Epilogue& ep, float* y, size_t ldy,
              size_t n0, size_t n1);
void gemm_bf16(const uint16_t* x16, size_t ldx16, size_t m, const Panels& w, const Epilogue& ep, float* y,
               size_t ldy, size_t n0, size_t n1);
// BFDOT (FEAT_BF16): bf16 pairs multiplied and summed in one instruction, f32 accumulation.
void gemm_bf16_dot(const uint16_t* x16, size_t ldx16, size_t m, const Panels& w, const Epilogue& ep, float* y,
                   size_t ldy, size_t n0, size_t n1);
// True when the CPU reports FEAT_BF16 (getauxval(AT_HWCAP2) & HWCAP2_BF16).
bool cpu_has_bf16();
}  // namespace neon
#endif

// Calls f(std::integral_constant<int, R>{}) for the tile height R = min(mr, MR) (mr >= 1): the one row-count
// dispatch of the AVX2 and NEON tile templates.
template <int MR, class F>
inline void with_rows(int mr, F&& f) {
  if constexpr (MR > 1) {
    if (mr < MR) {
      with_rows<MR - 1>(mr, f);
      return;
    }
  }
  f(std::integral_constant<int, MR>{});
}

// Scalar epilogue shared by the portable paths: v = acc + bias, then the op into y.
inline float gelu_scalar(float v);
}  // namespace lewam::kernels

#include <cmath>
namespace lewam::kernels {
inline float gelu_scalar(float v) { return 0.5f * v * (1.0f + std::erf(v * 0.70710678118654752440f)); }
inline void epilogue_scalar(const Epilogue& ep, size_t col, float acc, float* out) {
  const float v = acc + (ep.bias ? ep.bias[col] : 0.0f);
  switch (ep.op) {
    case Epi::store: *out = v; break;
    case Epi::gelu: *out = gelu_scalar(v); break;
    case Epi::add: *out += v; break;
    case Epi::gated_add: *out += ep.gate[col] * v; break;
  }
}
}  // namespace lewam::kernels

// ---- int8 ----
#include <cstdint>
namespace lewam::kernels {
// The product v·s with the rounding of a plain multiply kept apart from the sum that follows it: the compiler may
// not fuse the two into one FMA (every path and the fake-quant oracle round the product, then the sum).
inline float keep_product(float v) {
#if defined(__x86_64__)
  __asm__("" : "+x"(v));
#elif defined(__aarch64__)
  __asm__("" : "+w"(v));
#endif
  return v;
}

namespace portable {
// biased: the operand form of the x86 VNNI paths (q + 128, u8) instead of q (s8).
void quantize_rows_i8(const float* x, size_t ldx, size_t k, uint8_t* x8, size_t ldx8, float* scale, size_t r0,
                      size_t r1, bool biased);
void gemm_i8(const uint8_t* x8, size_t ldx8, const float* xscale, size_t m, const Panels& w, const Epilogue& ep,
             float* y, size_t ldy, size_t n0, size_t n1, bool biased);
}  // namespace portable

#if defined(__x86_64__)
namespace avx512 {
// AVX512-VNNI vpdpbusd on biased (u8) activations; quantize_rows_u8 is bit-identical to portable's biased form.
void gemm_i8_vnni(const uint8_t* x8, size_t ldx8, const float* xscale, size_t m, const Panels& w,
                  const Epilogue& ep, float* y, size_t ldy, size_t n0, size_t n1);
void quantize_rows_u8(const float* x, size_t ldx, size_t k, uint8_t* x8, size_t ldx8, float* scale, size_t r0,
                      size_t r1, Stores st);
bool cpu_has_vnni();  // AVX512-VNNI and AVX512BW
}  // namespace avx512
namespace avx2 {
// AVX-VNNI (the VEX-encoded 256-bit vpdpbusd of Intel client cores since Alder Lake, and of Zen 5).
void gemm_i8_vnni(const uint8_t* x8, size_t ldx8, const float* xscale, size_t m, const Panels& w,
                  const Epilogue& ep, float* y, size_t ldy, size_t n0, size_t n1);
bool cpu_has_avx_vnni();
}  // namespace avx2
#endif

#if defined(__aarch64__)
namespace neon {
// SDOT (FEAT_DotProd) and SMMLA (FEAT_I8MM) on s8 activations.
void gemm_i8_sdot(const uint8_t* x8, size_t ldx8, const float* xscale, size_t m, const Panels& w,
                  const Epilogue& ep, float* y, size_t ldy, size_t n0, size_t n1);
void gemm_i8_mmla(const uint8_t* x8, size_t ldx8, const float* xscale, size_t m, const Panels& w,
                  const Epilogue& ep, float* y, size_t ldy, size_t n0, size_t n1);
bool cpu_has_dotprod();
bool cpu_has_i8mm();
}  // namespace neon
#endif
}  // namespace lewam::kernels
