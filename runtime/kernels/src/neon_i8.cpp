// NEON int8 GEMMs (aarch64) on the i8 PANEL16 quads and s8 activations, int32 sums over the whole k:
// - SDOT (FEAT_DotProd: Cortex-A76/A78, Neoverse N1 and later): 4 rows × 16 columns, each instruction a quad of
//   one row against the quads of 4 columns (the stored lane order);
// - SMMLA (FEAT_I8MM: Neoverse V1/N2/V2, Cortex-A710 and later): a 2×8 by 8×2 block per instruction, 2 rows ×
//   2 columns, 32 multiply-adds; the 8-deep column blocks are zipped from two stored quads in registers.
// The epilogue rounds float(sum)·(xscale·wscale), then hands it to the scalar epilogue (keep_product).
#if defined(__aarch64__)
#include <arm_neon.h>
#include <sys/auxv.h>

#include <algorithm>
#include <cstring>

#include "isa_impl.h"
#include "lewam/kernels/pack.h"

#define LEWAM_SDOT __attribute__((target("arch=armv8.2-a+dotprod")))
#define LEWAM_I8MM __attribute__((target("arch=armv8.2-a+dotprod+i8mm")))

namespace lewam::kernels::neon {

bool cpu_has_dotprod() { return (getauxval(AT_HWCAP) & HWCAP_ASIMDDP) != 0; }
bool cpu_has_i8mm() { return (getauxval(AT_HWCAP2) & HWCAP2_I8MM) != 0; }

namespace {
// Row r's sums of a 16-column tile → y, through the scalar epilogue.
inline void finish_row(const int32_t* sums, float xs, const Panels& w, const Epilogue& ep, float* yrow, size_t col,
                       size_t n1) {
  for (size_t j = 0; j < 16 && col + j < n1; ++j) {
    const float v = keep_product(static_cast<float>(sums[j]) * (xs * w.scale[col + j]));
    epilogue_scalar(ep, col + j, v, yrow + col + j);
  }
}

template <int MR>
LEWAM_SDOT void tile_sdot(const int8_t* a, size_t lda, const int8_t* b, const Panels& w, const float* xs,
                          const Epilogue& ep, float* y, size_t ldy, size_t col, size_t n1) {
  int32x4_t acc[MR][4];
  for (int r = 0; r < MR; ++r)
    for (int c = 0; c < 4; ++c) acc[r][c] = vdupq_n_s32(0);
  const size_t kq = (w.k + 3) / 4;
  size_t q = 0;
  for (; q + 4 <= kq; q += 4) {
    int8x16_t av[MR];
    for (int r = 0; r < MR; ++r) av[r] = vld1q_s8(a + r * lda + 4 * q);
#define LEWAM_SDOT_LANE(L)                                                        \
  {                                                                               \
    int8x16_t bv[4];                                                              \
    for (int c = 0; c < 4; ++c) bv[c] = vld1q_s8(b + (q + L) * 64 + 16 * c);      \
    for (int r = 0; r < MR; ++r)                                                  \
      for (int c = 0; c < 4; ++c) acc[r][c] = vdotq_laneq_s32(acc[r][c], bv[c], av[r], L); \
  }
    LEWAM_SDOT_LANE(0)
    LEWAM_SDOT_LANE(1)
    LEWAM_SDOT_LANE(2)
    LEWAM_SDOT_LANE(3)
#undef LEWAM_SDOT_LANE
  }
  for (; q < kq; ++q) {  // the last k quads, one at a time
    int8x16_t bv[4];
    for (int c = 0; c < 4; ++c) bv[c] = vld1q_s8(b + q * 64 + 16 * c);
    for (int r = 0; r < MR; ++r) {
      int32_t quad;
      std::memcpy(&quad, a + r * lda + 4 * q, 4);
      const int8x16_t av = vreinterpretq_s8_s32(vdupq_n_s32(quad));
      for (int c = 0; c < 4; ++c) acc[r][c] = vdotq_laneq_s32(acc[r][c], bv[c], av, 0);
    }
  }
  for (int r = 0; r < MR; ++r) {
    int32_t sums[16];
    for (int c = 0; c < 4; ++c) vst1q_s32(sums + 4 * c, acc[r][c]);
    finish_row(sums, xs[r], w, ep, y + r * ldy, col, n1);
  }
}

// 8 bytes of row r at k quad q (two quads; the second zero past kq).
LEWAM_I8MM inline int8x8_t row8(const int8_t* row, size_t q, size_t kq) {
  int8_t t[8] = {};
  std::memcpy(t, row + 4 * q, q + 1 < kq ? 8 : 4);
  return vld1_s8(t);
}

// MR (1..4) rows × 16 columns: row pairs × column pairs of SMMLA blocks.
template <int MR>
LEWAM_I8MM void tile_mmla(const int8_t* a, size_t lda, const int8_t* b, const Panels& w, const float* xs,
                          const Epilogue& ep, float* y, size_t ldy, size_t col, size_t n1) {
  constexpr int RP = (MR + 1) / 2;  // row pairs (an odd last row pairs with zeros)
  int32x4_t acc[RP][8];
  for (int p = 0; p < RP; ++p)
    for (int c = 0; c < 8; ++c) acc[p][c] = vdupq_n_s32(0);
  const size_t kq = (w.k + 3) / 4;
  const int8x16_t zero = vdupq_n_s8(0);
  for (size_t q = 0; q < kq; q += 2) {
    int8x16_t bz[8];
    for (int g = 0; g < 4; ++g) {  // columns 4g..4g+3: quads q and q + 1 zipped into 8-deep blocks per column pair
      const int8x16_t b0 = vld1q_s8(b + q * 64 + 16 * g);
      const int8x16_t b1 = q + 1 < kq ? vld1q_s8(b + (q + 1) * 64 + 16 * g) : zero;
      bz[2 * g] = vreinterpretq_s8_s32(vzip1q_s32(vreinterpretq_s32_s8(b0), vreinterpretq_s32_s8(b1)));
      bz[2 * g + 1] = vreinterpretq_s8_s32(vzip2q_s32(vreinterpretq_s32_s8(b0), vreinterpretq_s32_s8(b1)));
    }
    for (int p = 0; p < RP; ++p) {
      const int8x8_t lo = row8(a + (2 * p) * lda, q, kq);
      const int8x8_t hi = 2 * p + 1 < MR ? row8(a + (2 * p + 1) * lda, q, kq) : vdup_n_s8(0);
      const int8x16_t av = vcombine_s8(lo, hi);
      for (int c = 0; c < 8; ++c) acc[p][c] = vmmlaq_s32(acc[p][c], av, bz[c]);
    }
  }
  for (int p = 0; p < RP; ++p) {
    int32_t sums[2][16];
    for (int c = 0; c < 8; ++c) {  // block c = [r0 c', r0 c'+1, r1 c', r1 c'+1] with c' = 2c
      int32_t blk[4];
      vst1q_s32(blk, acc[p][c]);
      sums[0][2 * c] = blk[0];
      sums[0][2 * c + 1] = blk[1];
      sums[1][2 * c] = blk[2];
      sums[1][2 * c + 1] = blk[3];
    }
    for (int h = 0; h < 2 && 2 * p + h < MR; ++h)
      finish_row(sums[h], xs[2 * p + h], w, ep, y + (2 * p + h) * ldy, col, n1);
  }
}

template <class Tile>
inline void drive_i8(const uint8_t* x8, size_t ldx8, size_t m, const Panels& w, size_t n0, size_t n1, Tile tile) {
  const int8_t* B = static_cast<const int8_t*>(w.data);
  for (size_t col = n0; col < n1; col += 16)
    for (size_t i = 0; i < m; i += 4)
      tile(static_cast<int>(std::min<size_t>(4, m - i)), reinterpret_cast<const int8_t*>(x8 + i * ldx8),
           B + (col / 16) * w.panel_stride, i, col);
}
}  // namespace

void gemm_i8_sdot(const uint8_t* x8, size_t ldx8, const float* xscale, size_t m, const Panels& w,
                  const Epilogue& ep, float* y, size_t ldy, size_t n0, size_t n1) {
  drive_i8(x8, ldx8, m, w, n0, n1, [&](int mr, const int8_t* a, const int8_t* b, size_t i, size_t col) {
    with_rows<4>(mr, [&](auto R) {
      tile_sdot<decltype(R)::value>(a, ldx8, b, w, xscale + i, ep, y + i * ldy, ldy, col, n1);
    });
  });
}

void gemm_i8_mmla(const uint8_t* x8, size_t ldx8, const float* xscale, size_t m, const Panels& w,
                  const Epilogue& ep, float* y, size_t ldy, size_t n0, size_t n1) {
  drive_i8(x8, ldx8, m, w, n0, n1, [&](int mr, const int8_t* a, const int8_t* b, size_t i, size_t col) {
    with_rows<4>(mr, [&](auto R) {
      tile_mmla<decltype(R)::value>(a, ldx8, b, w, xscale + i, ep, y + i * ldy, ldy, col, n1);
    });
  });
}

}  // namespace lewam::kernels::neon
#endif  // __aarch64__
