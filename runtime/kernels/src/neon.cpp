// NEON (aarch64) GEMM: 4 rows × one 16-column panel as 4 float32x4 accumulators per row.
//
// bf16 weights: where the CPU has FEAT_BF16 (Armv8.6-A, optional from v8.2: Neoverse V1/N2, Cortex-A510/A710/X2 and
// later), BFDOT multiplies a weight pair by an activation pair and adds both products to an f32 lane in one
// instruction, reading the PANEL16 pairs as stored. Elsewhere the pairs are widened to f32 (a 16-bit shift) for
// the f32 FMA. BFDOT has its own rounding rules (Arm defines them apart from FMA's, and it flushes denormals), so
// its results sit within the bf16 parity tolerance of the widening path, not bit for bit, like vdpbf16ps on x86.
#if defined(__aarch64__)
#include <arm_neon.h>
#include <sys/auxv.h>

#include <algorithm>
#include <cstring>

#include "isa_impl.h"
#include "lewam/kernels/pack.h"

namespace lewam::kernels::neon {

namespace {
template <int MR, class LoadA, class LoadB>
inline void tile(size_t k, LoadA load_a, LoadB load_b, const Epilogue& ep, float* y, size_t ldy, size_t col,
                 size_t n1) {
  float32x4_t acc[MR][4];
  for (int r = 0; r < MR; ++r)
    for (int c = 0; c < 4; ++c) acc[r][c] = vdupq_n_f32(0.f);
  for (size_t kk = 0; kk < k; ++kk) {
    float32x4_t b[4];
    load_b(kk, b);
    for (int r = 0; r < MR; ++r) {
      const float a = load_a(r, kk);
      for (int c = 0; c < 4; ++c) acc[r][c] = vfmaq_n_f32(acc[r][c], b[c], a);
    }
  }
  const size_t valid = std::min<size_t>(16, n1 - col);
  for (int r = 0; r < MR; ++r) {
    float tmp[16];
    for (int c = 0; c < 4; ++c) vst1q_f32(tmp + 4 * c, acc[r][c]);
    for (size_t j = 0; j < valid; ++j) epilogue_scalar(ep, col + j, tmp[j], y + r * ldy + col + j);
  }
}

template <class LoadA, class LoadB>
inline void run(size_t m, size_t k, const Epilogue& ep, float* y, size_t ldy, size_t n0, size_t n1, LoadA la,
                LoadB lb) {
  for (size_t col = n0; col < n1; col += 16) {
    const size_t panel = col / 16;
    for (size_t i = 0; i < m; i += 4) {
      const size_t mr = std::min<size_t>(4, m - i);
      auto a = [&](int r, size_t kk) { return la(i + static_cast<size_t>(r), kk); };
      auto b = [&](size_t kk, float32x4_t* out) { lb(panel, kk, out); };
      float* yy = y + i * ldy;
      with_rows<4>(static_cast<int>(mr), [&](auto R) { tile<decltype(R)::value>(k, a, b, ep, yy, ldy, col, n1); });
    }
  }
}
// BFDOT tile: MR rows × one panel. Per 4 k pairs, each row's 4 activation pairs are one register and
// vbfdotq_laneq_f32 picks pair Q of it for the 4 weight registers of step kk + Q.
#define LEWAM_BF16 __attribute__((target("arch=armv8.2-a+bf16")))

template <int MR, int Q>
LEWAM_BF16 inline void dot_step(const uint16_t* bp, const bfloat16x8_t (&av)[MR], float32x4_t (&acc)[MR][4]) {
  bfloat16x8_t bv[4];
  for (int c = 0; c < 4; ++c) bv[c] = vreinterpretq_bf16_u16(vld1q_u16(bp + 8 * c));
  for (int r = 0; r < MR; ++r)
    for (int c = 0; c < 4; ++c) acc[r][c] = vbfdotq_laneq_f32(acc[r][c], bv[c], av[r], Q);
}

template <int MR>
LEWAM_BF16 void tile_dot(const uint16_t* a, size_t lda, const uint16_t* b, size_t kp, const Epilogue& ep, float* y,
                         size_t ldy, size_t col, size_t n1) {
  float32x4_t acc[MR][4];
  for (int r = 0; r < MR; ++r)
    for (int c = 0; c < 4; ++c) acc[r][c] = vdupq_n_f32(0.f);
  size_t kk = 0;
  for (; kk + 4 <= kp; kk += 4) {
    bfloat16x8_t av[MR];
    for (int r = 0; r < MR; ++r) av[r] = vreinterpretq_bf16_u16(vld1q_u16(a + static_cast<size_t>(r) * lda + 2 * kk));
    dot_step<MR, 0>(b + kk * 32, av, acc);
    dot_step<MR, 1>(b + (kk + 1) * 32, av, acc);
    dot_step<MR, 2>(b + (kk + 2) * 32, av, acc);
    dot_step<MR, 3>(b + (kk + 3) * 32, av, acc);
  }
  for (; kk < kp; ++kk) {  // the last kp % 4 pairs: one pair per row (a row holds 2·kp values, no more)
    bfloat16x8_t av[MR];
    for (int r = 0; r < MR; ++r) {
      uint32_t pair;
      std::memcpy(&pair, a + static_cast<size_t>(r) * lda + 2 * kk, 4);
      av[r] = vreinterpretq_bf16_u32(vdupq_n_u32(pair));
    }
    dot_step<MR, 0>(b + kk * 32, av, acc);
  }
  const size_t valid = std::min<size_t>(16, n1 - col);
  for (int r = 0; r < MR; ++r) {
    float tmp[16];
    for (int c = 0; c < 4; ++c) vst1q_f32(tmp + 4 * c, acc[r][c]);
    for (size_t j = 0; j < valid; ++j) epilogue_scalar(ep, col + j, tmp[j], y + r * ldy + col + j);
  }
}

}  // namespace

#ifndef HWCAP2_BF16
#define HWCAP2_BF16 (1UL << 14)  // Linux arch/arm64 uapi hwcap.h
#endif
bool cpu_has_bf16() { return (getauxval(AT_HWCAP2) & HWCAP2_BF16) != 0; }

void gemm_bf16_dot(const uint16_t* x16, size_t ldx16, size_t m, const Panels& w, const Epilogue& ep, float* y,
                   size_t ldy, size_t n0, size_t n1) {
  const uint16_t* B = static_cast<const uint16_t*>(w.data);
  const size_t kp = (w.k + 1) / 2;
  for (size_t col = n0; col < n1; col += 16) {
    const uint16_t* b = B + (col / 16) * w.panel_stride;
    for (size_t i = 0; i < m; i += 4) {
      const uint16_t* a = x16 + i * ldx16;
      float* yy = y + i * ldy;
      with_rows<4>(static_cast<int>(std::min<size_t>(4, m - i)),
                   [&](auto R) { tile_dot<decltype(R)::value>(a, ldx16, b, kp, ep, yy, ldy, col, n1); });
    }
  }
}

void gemm_f32(const float* x, size_t ldx, size_t m, const Panels& w, const Epilogue& ep, float* y, size_t ldy,
              size_t n0, size_t n1) {
  const float* B = static_cast<const float*>(w.data);
  run(
      m, w.k, ep, y, ldy, n0, n1, [&](size_t i, size_t kk) { return x[i * ldx + kk]; },
      [&](size_t panel, size_t kk, float32x4_t* out) {
        const float* p = B + panel * w.panel_stride + kk * 16;
        for (int c = 0; c < 4; ++c) out[c] = vld1q_f32(p + 4 * c);
      });
}

void gemm_bf16(const uint16_t* x16, size_t ldx16, size_t m, const Panels& w, const Epilogue& ep, float* y,
               size_t ldy, size_t n0, size_t n1) {
  const uint16_t* B = static_cast<const uint16_t*>(w.data);
  run(
      m, w.k, ep, y, ldy, n0, n1, [&](size_t i, size_t kk) { return bf16_to_f32(x16[i * ldx16 + kk]); },
      [&](size_t panel, size_t kk, float32x4_t* out) {
        // 16 pairs [j][2]: take element (kk & 1) of each pair and widen.
        const uint16_t* p = B + panel * w.panel_stride + (kk / 2) * 32;
        for (int c = 0; c < 4; ++c) {
          const uint32x4_t pairs = vld1q_u32(reinterpret_cast<const uint32_t*>(p + 8 * c));
          const uint32x4_t v = (kk & 1) ? vandq_u32(pairs, vdupq_n_u32(0xffff0000u)) : vshlq_n_u32(pairs, 16);
          out[c] = vreinterpretq_f32_u32(v);
        }
      });
}

}  // namespace lewam::kernels::neon
#endif  // __aarch64__
