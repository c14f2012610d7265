// AVX-512F FP32 FMA and AVX512-BF16 (vdpbf16ps) kernels. Compiled with per-function target attributes so the
// portable build carries them and kernels.cpp picks them at run time with __builtin_cpu_supports.
#if defined(__x86_64__)
// GCC 12 reports its own _mm512_undefined_* placeholders inside the masked intrinsics as (maybe-)uninitialized
// (clang has no such warning group and would reject the pragma under -Werror).
#if !defined(__clang__)
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#pragma GCC diagnostic ignored "-Wuninitialized"
#endif
#include <immintrin.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>

#include "isa_impl.h"
#include "lewam/kernels/pack.h"

#define LEWAM_AVX512 __attribute__((target("avx512f")))
#define LEWAM_AVX512BF16 __attribute__((target("avx512f,avx512bw,avx512vl,avx512bf16")))

namespace lewam::kernels::avx512 {

namespace {

// exp(x) for x in float range: 2^n · p(r), r = x − n·ln2, degree-7 Taylor polynomial on |r| ≤ ln2/2 (< 1 ulp of
// truncation), scaling with vscalefps (handles under/overflow).
// NaN must come out as NaN: vminps/vmaxps return their SECOND operand when either is NaN, so x goes second
// (min(x, 88.7) would turn a NaN attention score into exp(88.7), a finite, wrong probability).
// The upper clamp lies just above ln(FLT_MAX) = 88.7228, so +Inf (and anything that overflows) stays +Inf.
LEWAM_AVX512 inline __m512 exp512(__m512 x) {
  x = _mm512_max_ps(_mm512_set1_ps(-103.0f), _mm512_min_ps(_mm512_set1_ps(88.75f), x));
  const __m512 n = _mm512_roundscale_ps(_mm512_mul_ps(x, _mm512_set1_ps(1.44269504088896341f)),
                                        _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  __m512 r = _mm512_fnmadd_ps(n, _mm512_set1_ps(0.693145751953125f), x);
  r = _mm512_fnmadd_ps(n, _mm512_set1_ps(1.428606765330187045e-06f), r);
  __m512 p = _mm512_set1_ps(1.0f / 5040.0f);
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f / 720.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f / 120.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f / 24.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f / 6.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(0.5f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f));
  p = _mm512_fmadd_ps(p, r, _mm512_set1_ps(1.0f));
  return _mm512_scalef_ps(p, n);
}

// Exact-erf GELU, erf from Abramowitz & Stegun 7.1.26 (|error| ≤ 1.5e-7 absolute, about one float ulp of 1).
LEWAM_AVX512 inline __m512 gelu512(__m512 x) {
  const __m512 z = _mm512_mul_ps(_mm512_abs_ps(x), _mm512_set1_ps(0.70710678118654752440f));
  const __m512 t = _mm512_div_ps(_mm512_set1_ps(1.0f), _mm512_fmadd_ps(z, _mm512_set1_ps(0.3275911f), _mm512_set1_ps(1.0f)));
  __m512 p = _mm512_set1_ps(1.061405429f);
  p = _mm512_fmadd_ps(p, t, _mm512_set1_ps(-1.453152027f));
  p = _mm512_fmadd_ps(p, t, _mm512_set1_ps(1.421413741f));
  p = _mm512_fmadd_ps(p, t, _mm512_set1_ps(-0.284496736f));
  p = _mm512_fmadd_ps(p, t, _mm512_set1_ps(0.254829592f));
  p = _mm512_mul_ps(p, t);
  const __m512 e = exp512(_mm512_sub_ps(_mm512_setzero_ps(), _mm512_mul_ps(z, z)));
  __m512 erf_abs = _mm512_fnmadd_ps(p, e, _mm512_set1_ps(1.0f));
  // 1 + erf(x/√2) = 1 ± erf_abs
  const __mmask16 neg = _mm512_cmp_ps_mask(x, _mm512_setzero_ps(), _CMP_LT_OQ);
  const __m512 one_plus = _mm512_mask_sub_ps(_mm512_add_ps(_mm512_set1_ps(1.0f), erf_abs), neg,
                                             _mm512_set1_ps(1.0f), erf_abs);
  return _mm512_mul_ps(_mm512_mul_ps(_mm512_set1_ps(0.5f), x), one_plus);
}

LEWAM_AVX512 inline void epilogue(const Epilogue& ep, size_t col, __mmask16 mask, __m512 acc, float* out) {
  if (ep.bias) acc = _mm512_add_ps(acc, _mm512_maskz_loadu_ps(mask, ep.bias + col));
  switch (ep.op) {
    case Epi::store: break;
    case Epi::gelu: acc = gelu512(acc); break;
    case Epi::add: acc = _mm512_add_ps(_mm512_maskz_loadu_ps(mask, out), acc); break;
    case Epi::gated_add:
      acc = _mm512_fmadd_ps(_mm512_maskz_loadu_ps(mask, ep.gate + col), acc, _mm512_maskz_loadu_ps(mask, out));
      break;
  }
  _mm512_mask_storeu_ps(out, mask, acc);
}

// The first min(left, 16) lanes.
inline __mmask16 tail_mask(size_t left) {
  return left >= 16 ? static_cast<__mmask16>(0xffff) : static_cast<__mmask16>((1u << left) - 1u);
}

inline __mmask16 col_mask(size_t col, size_t n1) { return tail_mask(n1 - col); }

// MR rows × NP panels (16 columns each) over the full k.
template <int MR, int NP>
LEWAM_AVX512 void tile_f32(const float* a, size_t lda, const float* b, size_t ps, size_t k, const Epilogue& ep,
                           float* y, size_t ldy, size_t col, size_t n1) {
  __m512 acc[MR][NP];
#pragma GCC unroll 8
  for (int r = 0; r < MR; ++r)
#pragma GCC unroll 2
    for (int c = 0; c < NP; ++c) acc[r][c] = _mm512_setzero_ps();
  for (size_t kk = 0; kk < k; ++kk) {
    __m512 bv[NP];
#pragma GCC unroll 2
    for (int c = 0; c < NP; ++c) bv[c] = _mm512_loadu_ps(b + c * ps + kk * 16);
#pragma GCC unroll 8
    for (int r = 0; r < MR; ++r) {
      const __m512 av = _mm512_set1_ps(a[r * lda + kk]);
#pragma GCC unroll 2
      for (int c = 0; c < NP; ++c) acc[r][c] = _mm512_fmadd_ps(av, bv[c], acc[r][c]);
    }
  }
#pragma GCC unroll 2
  for (int c = 0; c < NP; ++c) {
    const size_t cc = col + 16 * c;
    const __mmask16 mask = col_mask(cc, n1);
#pragma GCC unroll 8
    for (int r = 0; r < MR; ++r) epilogue(ep, cc, mask, acc[r][c], y + r * ldy + cc);
  }
}

// bf16 weights widened to f32; activations (already bf16-rounded) widened too.
LEWAM_AVX512 inline __m512 widen_bf16_pairs_lo(const uint16_t* p) {
  // p points at 16 pairs [j][2]; return the 16 first-of-pair values (even k).
  const __m512i v = _mm512_loadu_si512(p);
  return _mm512_castsi512_ps(_mm512_slli_epi32(v, 16));
}
LEWAM_AVX512 inline __m512 widen_bf16_pairs_hi(const uint16_t* p) {
  const __m512i v = _mm512_loadu_si512(p);
  return _mm512_castsi512_ps(_mm512_and_si512(v, _mm512_set1_epi32(static_cast<int>(0xffff0000u))));
}

// pf, pfs: lines to prefetch (prefetcht1, into L2), as tile_bf16_dp.
template <int MR, int NP>
LEWAM_AVX512 void tile_bf16_widen(const uint16_t* a, size_t lda, const uint16_t* b, size_t ps, size_t k,
                                  const Epilogue& ep, float* y, size_t ldy, size_t col, size_t n1,
                                  const uint16_t* pf = nullptr, size_t pfs = 0) {
  __m512 acc[MR][NP];
#pragma GCC unroll 8
  for (int r = 0; r < MR; ++r)
#pragma GCC unroll 2
    for (int c = 0; c < NP; ++c) acc[r][c] = _mm512_setzero_ps();
  const size_t kp = (k + 1) / 2;
  for (size_t kk = 0; kk < kp; ++kk) {
    __m512 lo[NP], hi[NP];
    if (pf) _mm_prefetch(reinterpret_cast<const char*>(pf + kk * pfs), _MM_HINT_T1);
#pragma GCC unroll 2
    for (int c = 0; c < NP; ++c) {
      lo[c] = widen_bf16_pairs_lo(b + c * ps + kk * 32);
      hi[c] = widen_bf16_pairs_hi(b + c * ps + kk * 32);
    }
#pragma GCC unroll 8
    for (int r = 0; r < MR; ++r) {
      uint32_t pair;
      std::memcpy(&pair, a + r * lda + 2 * kk, 4);
      const __m512 a0 = _mm512_castsi512_ps(_mm512_set1_epi32(static_cast<int>(pair << 16)));
      const __m512 a1 = _mm512_castsi512_ps(_mm512_set1_epi32(static_cast<int>(pair & 0xffff0000u)));
#pragma GCC unroll 2
      for (int c = 0; c < NP; ++c) {
        acc[r][c] = _mm512_fmadd_ps(a0, lo[c], acc[r][c]);
        acc[r][c] = _mm512_fmadd_ps(a1, hi[c], acc[r][c]);
      }
    }
  }
#pragma GCC unroll 2
  for (int c = 0; c < NP; ++c) {
    const size_t cc = col + 16 * c;
    const __mmask16 mask = col_mask(cc, n1);
#pragma GCC unroll 8
    for (int r = 0; r < MR; ++r) epilogue(ep, cc, mask, acc[r][c], y + r * ldy + cc);
  }
}

template <int MR, int NP>
LEWAM_AVX512BF16 void tile_bf16_dp(const uint16_t* a, size_t lda, const uint16_t* b, size_t ps, size_t k,
                                   const Epilogue& ep, float* y, size_t ldy, size_t col, size_t n1,
                                   // pf: prefetch pf + kk·pfs at pair kk (tile_prefetch; non-temporal, below)
                                   const uint16_t* pf = nullptr, size_t pfs = 0,
                                   const float* park_in = nullptr, float* park_out = nullptr) {
  // park_in: start from these accumulators ([MR][NP][16] floats) instead of zero; park_out: store the accumulators
  // there ([MR][NP][16]) and skip the epilogue (a k range that is not the last).
  __m512 acc[MR][NP];
#pragma GCC unroll 8
  for (int r = 0; r < MR; ++r)
#pragma GCC unroll 3
    for (int c = 0; c < NP; ++c)
      acc[r][c] = park_in ? _mm512_load_ps(park_in + (r * NP + c) * 16) : _mm512_setzero_ps();
  const size_t kp = (k + 1) / 2;
  for (size_t kk = 0; kk < kp; ++kk) {
    __m512i bv[NP];
    // Non-temporal: each weight line is used by this GEMM's row tiles and then not again until the next step.
    // Against prefetcht1, 13 alternating pairs of the full model all read the Euler step faster, by 0.2-0.9 ms
    // (prefetcht2 read as prefetcht1; the AVX-512F tile_bf16_widen measured alike with both and keeps t1).
    if (pf) _mm_prefetch(reinterpret_cast<const char*>(pf + kk * pfs), _MM_HINT_NTA);
#pragma GCC unroll 3
    for (int c = 0; c < NP; ++c) bv[c] = _mm512_loadu_si512(b + c * ps + kk * 32);
#pragma GCC unroll 8
    for (int r = 0; r < MR; ++r) {
      int32_t pair;
      std::memcpy(&pair, a + r * lda + 2 * kk, 4);
      const __m512i av = _mm512_set1_epi32(pair);
#pragma GCC unroll 3
      for (int c = 0; c < NP; ++c) acc[r][c] = _mm512_dpbf16_ps(acc[r][c], (__m512bh)av, (__m512bh)bv[c]);
    }
  }
  if (park_out) {
#pragma GCC unroll 8
    for (int r = 0; r < MR; ++r)
#pragma GCC unroll 3
      for (int c = 0; c < NP; ++c) _mm512_store_ps(park_out + (r * NP + c) * 16, acc[r][c]);
    return;
  }
#pragma GCC unroll 3
  for (int c = 0; c < NP; ++c) {
    const size_t cc = col + 16 * c;
    const __mmask16 mask = col_mask(cc, n1);
    if (ep.y16) {  // store / gelu straight to bf16 (vcvtneps2bf16, the rounding of to_bf16_rows); y untouched
#pragma GCC unroll 8
      for (int r = 0; r < MR; ++r) {
        __m512 v = acc[r][c];
        if (ep.bias) v = _mm512_add_ps(v, _mm512_maskz_loadu_ps(mask, ep.bias + cc));
        if (ep.op == Epi::gelu) v = gelu512(v);
        _mm256_mask_storeu_epi16(ep.y16 + r * ep.ldy16 + cc, mask, (__m256i)_mm512_cvtneps_pbh(v));
      }
      continue;
    }
#pragma GCC unroll 8
    for (int r = 0; r < MR; ++r) epilogue(ep, cc, mask, acc[r][c], y + r * ldy + cc);
  }
}

constexpr int kMr = 8;

// The epilogue of a row tile starting at row i: its bf16 output (when there is one) moved down i rows.
inline Epilogue rows_from(const Epilogue& ep, size_t i) {
  Epilogue e = ep;
  if (e.y16) e.y16 += i * e.ldy16;
  return e;
}
constexpr size_t kPrefetchRows = 32;  // the bf16 GEMMs prefetch the next weight panels up to this many rows

// What row tile t = i / kMr of a few-row bf16 GEMM (kMr < m ≤ kPrefetchRows) prefetches while it runs: the
// lines at p + kk·step (uint16 elements) at its k pair kk, p null for none.
struct TilePrefetch {
  const uint16_t* p = nullptr;
  size_t step = 0;
};
// The next two panels' first `len` pairs are at q0 and q1 (null where the panel is not in the GEMM's columns). Four
// row tiles (the Euler steps' 32 rows) share them: tile t takes half t % 2 of panel t / 2, a 64-byte line every
// second pair (step 16: each line is touched twice, no branch), so the weight stream runs at the same rate through
// all four tiles. Measured in the full model, six alternating pairs: Euler step 24.8–26.5 → 23.4–24.3 ms against
// tiles 0 and 1 each taking one panel whole, a line per pair, which is what two or three row tiles still do.
inline TilePrefetch tile_prefetch(const uint16_t* q0, const uint16_t* q1, size_t len, size_t m, size_t i) {
  if (m <= kMr || m > kPrefetchRows) return {};
  const size_t t = i / kMr;
  if (m > 3 * kMr) {
    const uint16_t* q = t / 2 ? q1 : q0;
    return {q ? q + (t % 2) * ((len + 1) / 2) * 32 : nullptr, 16};
  }
  return {t == 0 ? q0 : t == 1 ? q1 : nullptr, 32};
}
// tile_prefetch for a tile over the pair at b (panel b / ps, columns col..) streaming the next pair, whose panels
// exist where their first column is below n1; k pairs each.
inline TilePrefetch next_pair_prefetch(const uint16_t* b, size_t ps, size_t kp, size_t m, size_t col, size_t n1,
                                       size_t i) {
  return tile_prefetch(col + 32 < n1 ? b + 2 * ps : nullptr, col + 48 < n1 ? b + 3 * ps : nullptr, kp, m, i);
}

// Many rows (the encoder's and the prefill's 256: 32 row tiles per pair): row tile t over a panel pair streams the
// t-th equal share of the next pair (one or two panels, those inside the range), non-temporal as above, so the
// next pair's first tile finds its lines in cache instead of waiting on DRAM. Measured (performance.md):
// BM_GemmCold 256 rows 4-5 % faster on 1 and 2 threads, the full model's encoder 421-432 -> 408-414 ms.
inline TilePrefetch spread_prefetch(const uint16_t* b, size_t ps, size_t kp, size_t m, size_t col, size_t n1,
                                    size_t i) {
  if (col + 32 >= n1) return {};
  const size_t panels = col + 48 < n1 ? 2 : 1;
  const size_t share = panels * ps / ((m + kMr - 1) / kMr);  // elements of the next pair per row tile
  return {b + 2 * ps + (i / kMr) * share, std::max<size_t>(1, share / kp)};
}

// Loop order: panel pairs outer, rows inner, so a pair of weight panels is reused from cache across all rows.
template <class T, class Tile1, class Tile2>
inline void drive(const T* x, size_t ldx, size_t m, const Panels& w, float* y, size_t ldy, size_t n0, size_t n1,
                  Tile1 one, Tile2 two) {
  const T* B = static_cast<const T*>(w.data);
  const size_t ps = w.panel_stride;
  for (size_t col = n0; col < n1; col += 32) {
    const bool pair = col + 16 < n1;
    const T* b = B + (col / 16) * ps;
    for (size_t i = 0; i < m; i += kMr) {
      const int mr = static_cast<int>(std::min<size_t>(kMr, m - i));
      if (pair)
        two(mr, x + i * ldx, b, y + i * ldy, col, i);
      else
        one(mr, x + i * ldx, b, y + i * ldy, col, i);
    }
  }
}

#define LEWAM_TILE_SWITCH(FN, NP, mr, ...) \
  switch (mr) {                            \
    case 1: FN<1, NP>(__VA_ARGS__); break; \
    case 2: FN<2, NP>(__VA_ARGS__); break; \
    case 3: FN<3, NP>(__VA_ARGS__); break; \
    case 4: FN<4, NP>(__VA_ARGS__); break; \
    case 5: FN<5, NP>(__VA_ARGS__); break; \
    case 6: FN<6, NP>(__VA_ARGS__); break; \
    case 7: FN<7, NP>(__VA_ARGS__); break; \
    default: FN<8, NP>(__VA_ARGS__); break; \
  }

}  // namespace

void gemm_f32(const float* x, size_t ldx, size_t m, const Panels& w, const Epilogue& ep, float* y, size_t ldy,
              size_t n0, size_t n1) {
  const size_t ps = w.panel_stride, k = w.k;
  drive<float>(
      x, ldx, m, w, y, ldy, n0, n1,
      [&](int mr, const float* a, const float* b, float* yy, size_t col, size_t) {
        LEWAM_TILE_SWITCH(tile_f32, 1, mr, a, ldx, b, ps, k, ep, yy, ldy, col, n1)
      },
      [&](int mr, const float* a, const float* b, float* yy, size_t col, size_t) {
        LEWAM_TILE_SWITCH(tile_f32, 2, mr, a, ldx, b, ps, k, ep, yy, ldy, col, n1)
      });
}

void gemm_bf16_widen(const uint16_t* x16, size_t ldx16, size_t m, const Panels& w, const Epilogue& ep, float* y,
                     size_t ldy, size_t n0, size_t n1) {
  const size_t ps = w.panel_stride, k = w.k;
  // Few rows: the same next-pair prefetch as gemm_bf16_dp (cold 32-row shapes 1-13 % faster per run, performance.md).
  const size_t kp = (k + 1) / 2;
  auto next = [&](const uint16_t* b, size_t col, size_t i) { return next_pair_prefetch(b, ps, kp, m, col, n1, i); };
  drive<uint16_t>(
      x16, ldx16, m, w, y, ldy, n0, n1,
      [&](int mr, const uint16_t* a, const uint16_t* b, float* yy, size_t col, size_t i) {
        const TilePrefetch pf = next(b, col, i);
        LEWAM_TILE_SWITCH(tile_bf16_widen, 1, mr, a, ldx16, b, ps, k, ep, yy, ldy, col, n1, pf.p, pf.step)
      },
      [&](int mr, const uint16_t* a, const uint16_t* b, float* yy, size_t col, size_t i) {
        const TilePrefetch pf = next(b, col, i);
        LEWAM_TILE_SWITCH(tile_bf16_widen, 2, mr, a, ldx16, b, ps, k, ep, yy, ldy, col, n1, pf.p, pf.step)
      });
}

namespace {

// Few rows and a long k (the Euler steps' fc2, k = 5120): a panel pair is 320 KB, so the three row tiles after the
// first re-read it from L2 while its lines and the 32 rows' activations (another 320 KB) crowd each other out.
// This order takes k in ranges of about kRangePairs pairs (40 KB of a panel pair, 10 KB of a row tile's
// activations: L1-sized): for each panel pair, every range runs over all row tiles before the next range, the
// accumulators parked in a 4 KB stack buffer between ranges (stored and reloaded as f32: the sum over k is the same
// sequence of vdpbf16ps, bit for bit). The prefetch streams the next range (the same pair's next k range, or the
// next pair's first). Measured cold on 2 threads, 32 × 1280 × 5120: 0.64–0.72 → 0.51–0.56 ms; ranges of 160–384
// pairs read alike, 64 pairs was slower, and the k = 1280 shapes (640 pairs) gained nothing (performance.md).
constexpr size_t kRangePairs = 320;
static_assert(kPrefetchRows % kMr == 0);

LEWAM_AVX512BF16 void gemm_bf16_dp_ranges(const uint16_t* x16, size_t ldx16, size_t m, const Panels& w,
                                          const Epilogue& ep, float* y, size_t ldy, size_t n0, size_t n1) {
  const size_t ps = w.panel_stride, k = w.k, kp = (k + 1) / 2;
  const size_t ranges = (kp + kRangePairs - 1) / kRangePairs;
  const size_t kc = (kp + ranges - 1) / ranges;  // pairs per range; the last range takes the rest
  alignas(64) float park[kPrefetchRows / kMr][kMr * 2 * 16];
  const uint16_t* B = static_cast<const uint16_t*>(w.data);
  for (size_t col = n0; col < n1; col += 32) {
    const bool pair = col + 16 < n1;
    const uint16_t* b = B + (col / 16) * ps;
    for (size_t h = 0; h < ranges; ++h) {
      const size_t p0 = h * kc;
      const bool last = h + 1 == ranges;
      const size_t klen = last ? k - 2 * p0 : 2 * kc;  // elements of k in this range
      for (size_t i = 0; i < m; i += kMr) {
        const size_t t = i / kMr;
        const int mr = static_cast<int>(std::min<size_t>(kMr, m - i));
        // the row tiles prefetch the next range (tile_prefetch): this pair's next k range, after the last one
        // the next pair's first
        const size_t q = (p0 + kc) * 32;
        const TilePrefetch pf = last ? next_pair_prefetch(b, ps, kc, m, col, n1, i)
                                     : tile_prefetch(b + q, pair ? b + ps + q : nullptr, std::min(kc, kp - p0 - kc), m, i);
        const Epilogue e = rows_from(ep, i);
        float* pin = h > 0 ? park[t] : nullptr;
        float* pout = last ? nullptr : park[t];
        const uint16_t* a = x16 + i * ldx16 + 2 * p0;
        float* yy = y + i * ldy;
        if (pair) {
          LEWAM_TILE_SWITCH(tile_bf16_dp, 2, mr, a, ldx16, b + p0 * 32, ps, klen, e, yy, ldy, col, n1, pf.p, pf.step, pin,
                            pout)
        } else {
          LEWAM_TILE_SWITCH(tile_bf16_dp, 1, mr, a, ldx16, b + p0 * 32, ps, klen, e, yy, ldy, col, n1, pf.p, pf.step, pin,
                            pout)
        }
      }
    }
  }
}

}  // namespace

void gemm_bf16_dp(const uint16_t* x16, size_t ldx16, size_t m, const Panels& w, const Epilogue& ep, float* y,
                  size_t ldy, size_t n0, size_t n1) {
  const size_t ps = w.panel_stride, k = w.k;
  // Few rows (the Euler steps' 32): each weight panel pair serves only m/8 row tiles, so the first tile over a pair
  // would wait on DRAM while the others run from cache. The tiles over a pair prefetch the next pair as they
  // run (tile_prefetch), so the stream overlaps the arithmetic. More rows spread the next pair over all their row
  // tiles (spread_prefetch).
  const bool prefetch = m > kMr && m <= kPrefetchRows;
  if (prefetch && (k + 1) / 2 > 2 * kRangePairs) return gemm_bf16_dp_ranges(x16, ldx16, m, w, ep, y, ldy, n0, n1);
  const size_t kp = (k + 1) / 2;
  // An odd number of panels (the attention's P·V at dh = 80: five) would end on a one-panel tile, whose 8
  // accumulator chains are too few to cover vdpbf16ps's latency (it ran at about half the rate of the two-panel
  // tiles in BM_Attention). Such a range starts with a three-panel tile (24 chains) instead, and the pairs follow.
  const size_t panels = (n1 - n0 + 15) / 16;
  if (panels >= 3 && panels % 2 == 1) {
    const uint16_t* b = static_cast<const uint16_t*>(w.data) + (n0 / 16) * ps;
    for (size_t i = 0; i < m; i += kMr) {
      const int mr = static_cast<int>(std::min<size_t>(kMr, m - i));
      const Epilogue e = rows_from(ep, i);
      LEWAM_TILE_SWITCH(tile_bf16_dp, 3, mr, x16 + i * ldx16, ldx16, b, ps, k, e, y + i * ldy, ldy, n0, n1)
    }
    n0 += 48;
  }
  drive<uint16_t>(
      x16, ldx16, m, w, y, ldy, n0, n1,
      [&](int mr, const uint16_t* a, const uint16_t* b, float* yy, size_t col, size_t i) {
        const Epilogue e = rows_from(ep, i);
        const TilePrefetch pf = next_pair_prefetch(b, ps, kp, m, col, n1, i);
        LEWAM_TILE_SWITCH(tile_bf16_dp, 1, mr, a, ldx16, b, ps, k, e, yy, ldy, col, n1, pf.p, pf.step)
      },
      [&](int mr, const uint16_t* a, const uint16_t* b, float* yy, size_t col, size_t i) {
        const Epilogue e = rows_from(ep, i);
        const TilePrefetch pf = m > kPrefetchRows ? spread_prefetch(b, ps, kp, m, col, n1, i)
                                                  : next_pair_prefetch(b, ps, kp, m, col, n1, i);
        LEWAM_TILE_SWITCH(tile_bf16_dp, 2, mr, a, ldx16, b, ps, k, e, yy, ldy, col, n1, pf.p, pf.step)
      });
}

LEWAM_AVX512 void gelu(float* x, size_t n) {
  size_t i = 0;
  for (; i + 16 <= n; i += 16) _mm512_storeu_ps(x + i, gelu512(_mm512_loadu_ps(x + i)));
  if (i < n) {
    const __mmask16 m = static_cast<__mmask16>((1u << (n - i)) - 1u);
    _mm512_mask_storeu_ps(x + i, m, gelu512(_mm512_maskz_loadu_ps(m, x + i)));
  }
}

namespace {
// One row's softmax of r·scale over [0, valid), in two parts that softmax_rows_bf16 runs for a block of rows at a
// time: all the rows' maxima first, then all their exponentials. Each row's chain (its max's reduction, then its
// sum's) no longer stalls the next row (BM_Attention, BM_SelfAttention bf16: 2-3 % faster than row by row); the
// same operations in the same order, so bit-identical.
// First part: r[j] = r[j]·scale on [0, valid); returns the max (−inf for an empty row).
LEWAM_AVX512 inline float softmax_row_max(float* r, size_t valid, __m512 vs) {
  __m512 mx = _mm512_set1_ps(-INFINITY);
  size_t j = 0;
  for (; j + 16 <= valid; j += 16) {
    const __m512 v = _mm512_mul_ps(_mm512_loadu_ps(r + j), vs);
    _mm512_storeu_ps(r + j, v);
    mx = _mm512_max_ps(mx, v);
  }
  if (j < valid) {
    const __mmask16 m = static_cast<__mmask16>((1u << (valid - j)) - 1u);
    const __m512 v = _mm512_mul_ps(_mm512_maskz_loadu_ps(m, r + j), vs);
    _mm512_mask_storeu_ps(r + j, m, v);
    mx = _mm512_mask_max_ps(mx, m, mx, v);
  }
  return _mm512_reduce_max_ps(mx);
}
// Second part: r[j] = exp(r[j] − max) on [0, valid); returns 1 / Σ exp. The callers' normalising passes multiply
// by it.
LEWAM_AVX512 inline float softmax_row_exp(float* r, size_t valid, float max) {
  const __m512 vmax = _mm512_set1_ps(max);
  __m512 sum = _mm512_setzero_ps();
  size_t j = 0;
  for (; j + 16 <= valid; j += 16) {
    const __m512 e = exp512(_mm512_sub_ps(_mm512_loadu_ps(r + j), vmax));
    _mm512_storeu_ps(r + j, e);
    sum = _mm512_add_ps(sum, e);
  }
  if (j < valid) {
    const __mmask16 m = static_cast<__mmask16>((1u << (valid - j)) - 1u);
    const __m512 e = exp512(_mm512_sub_ps(_mm512_maskz_loadu_ps(m, r + j), vmax));
    _mm512_mask_storeu_ps(r + j, m, e);
    sum = _mm512_mask_add_ps(sum, m, sum, e);
  }
  return 1.0f / _mm512_reduce_add_ps(sum);
}
constexpr size_t kSoftmaxBlock = 32;  // rows whose maxima, then exponentials, go in one phase (the attention's block)
// inv[i] = 1 / Σ exp for rows [i0, i0 + rows) of a block, their exponentials left in s (row valid(i) keys; a row
// with no key gets inv 0).
LEWAM_AVX512 inline void softmax_block_exp(float* s, size_t lds, size_t i0, size_t rows, size_t n, __m512 vs,
                                           size_t valid_base, size_t valid_step, float* inv) {
  float mx[kSoftmaxBlock];
  for (size_t i = 0; i < rows; ++i) {
    const size_t valid = std::min(n, valid_base + (i0 + i) * valid_step);
    mx[i] = valid ? softmax_row_max(s + (i0 + i) * lds, valid, vs) : 0.0f;
  }
  for (size_t i = 0; i < rows; ++i) {
    const size_t valid = std::min(n, valid_base + (i0 + i) * valid_step);
    inv[i] = valid ? softmax_row_exp(s + (i0 + i) * lds, valid, mx[i]) : 0.0f;
  }
}
}  // namespace

// Row by row: the f32 attention's products, not this, bound it (BM_Attention f32 alike either way).
LEWAM_AVX512 void softmax_rows(float* s, size_t lds, size_t rows, size_t n, float scale, size_t valid_base,
                               size_t valid_step) {
  const __m512 vs = _mm512_set1_ps(scale);
  for (size_t i = 0; i < rows; ++i) {
    float* r = s + i * lds;
    const size_t valid = std::min(n, valid_base + i * valid_step);
    const __m512 inv = _mm512_set1_ps(valid ? softmax_row_exp(r, valid, softmax_row_max(r, valid, vs)) : 0.0f);
    size_t j = 0;
    for (; j + 16 <= valid; j += 16) _mm512_storeu_ps(r + j, _mm512_mul_ps(_mm512_loadu_ps(r + j), inv));
    if (j < valid) {
      const __mmask16 m = static_cast<__mmask16>((1u << (valid - j)) - 1u);
      _mm512_mask_storeu_ps(r + j, m, _mm512_mul_ps(_mm512_maskz_loadu_ps(m, r + j), inv));
    }
    for (j = valid; j < n; ++j) r[j] = 0.f;
  }
}

LEWAM_AVX512BF16 void softmax_rows_bf16(float* s, size_t lds, size_t rows, size_t n, float scale, size_t valid_base,
                                        size_t valid_step, uint16_t* p16, size_t ld16) {
  const __m512 vs = _mm512_set1_ps(scale);
  float inv[kSoftmaxBlock];
  for (size_t i0 = 0; i0 < rows; i0 += kSoftmaxBlock) {
    const size_t block = std::min(kSoftmaxBlock, rows - i0);
    softmax_block_exp(s, lds, i0, block, n, vs, valid_base, valid_step, inv);
    for (size_t b = 0; b < block; ++b) {
      const size_t i = i0 + b;
      float* r = s + i * lds;
      uint16_t* o = p16 + i * ld16;
      const size_t valid = std::min(n, valid_base + i * valid_step);
      const __m512 vi = _mm512_set1_ps(inv[b]);  // 0 for a row with no key: all zero
      // 32 columns per step as 16 words of bf16 pairs (ld16 is even); lanes past valid load 0 and round to bf16 0
      for (size_t j = 0; j < ld16; j += 32) {
        const __mmask16 mlo = j < valid ? tail_mask(valid - j) : 0;
        const __mmask16 mhi = j + 16 < valid ? tail_mask(valid - j - 16) : 0;
        const __m512 lo = _mm512_mul_ps(_mm512_maskz_loadu_ps(mlo, r + j), vi);
        const __m512 hi = _mm512_mul_ps(_mm512_maskz_loadu_ps(mhi, r + j + 16), vi);
        _mm512_mask_storeu_epi32(o + j, tail_mask((ld16 - j) / 2), (__m512i)_mm512_cvtne2ps_pbh(hi, lo));
      }
    }
  }
}

// LayerNorm / RMSNorm, bit-identical to the C++ versions in kernels.cpp: their sums keep 8 partial sums (lane t
// takes elements j ≡ t mod 8) reduced by the same tree, so the sums run on one 8-lane ymm with separate multiply
// and add, and the per-element part is the same sequence of IEEE operations 16 lanes at a time. GCC contracts a
// multiply and an add into an FMA in C++ (even with -std=c++20) wherever the target has FMA, which the SSE2-built
// C++ versions never do: contraction is switched off for these functions (the golden test caught it).
#if defined(__clang__)
#define LEWAM_NO_CONTRACT _Pragma("clang fp contract(off)")
#else
#pragma GCC push_options
#pragma GCC optimize("fp-contract=off")
#define LEWAM_NO_CONTRACT
#endif
namespace {
LEWAM_AVX512 inline float sum8(const float* x, size_t n) {
  LEWAM_NO_CONTRACT
  __m256 p = _mm256_setzero_ps();
  size_t j = 0;
  for (; j + 8 <= n; j += 8) p = _mm256_add_ps(p, _mm256_loadu_ps(x + j));
  alignas(32) float t[8];
  _mm256_store_ps(t, p);
  for (; j < n; ++j) t[0] += x[j];
  return ((t[0] + t[1]) + (t[2] + t[3])) + ((t[4] + t[5]) + (t[6] + t[7]));
}
LEWAM_AVX512 inline float sumsq_centered8(const float* x, size_t n, float mean) {
  LEWAM_NO_CONTRACT
  const __m256 m = _mm256_set1_ps(mean);
  __m256 p = _mm256_setzero_ps();
  size_t j = 0;
  for (; j + 8 <= n; j += 8) {
    const __m256 d = _mm256_sub_ps(_mm256_loadu_ps(x + j), m);
    p = _mm256_add_ps(p, _mm256_mul_ps(d, d));
  }
  alignas(32) float t[8];
  _mm256_store_ps(t, p);
  for (; j < n; ++j) {
    const float d = x[j] - mean;
    t[0] += d * d;
  }
  return ((t[0] + t[1]) + (t[2] + t[3])) + ((t[4] + t[5]) + (t[6] + t[7]));
}
}  // namespace

LEWAM_AVX512 void layernorm(const float* x, size_t ldx, float* y, size_t ldy, size_t n, float eps, const float* w,
                            const float* b, const float* shift, const float* scale, size_t r0, size_t r1) {
  LEWAM_NO_CONTRACT
  const __m512 one = _mm512_set1_ps(1.0f);
  for (size_t i = r0; i < r1; ++i) {
    const float* xr = x + i * ldx;
    float* yr = y + i * ldy;
    const float mean = sum8(xr, n) / static_cast<float>(n);
    const float var = sumsq_centered8(xr, n, mean) / static_cast<float>(n);
    const float rstd = 1.0f / std::sqrt(var + eps);
    const __m512 vm = _mm512_set1_ps(mean), vr = _mm512_set1_ps(rstd);
    for (size_t j = 0; j < n; j += 16) {
      const __mmask16 k = tail_mask(n - j);
      __m512 v = _mm512_mul_ps(_mm512_sub_ps(_mm512_maskz_loadu_ps(k, xr + j), vm), vr);
      if (w)  // C++: v * w + (b ? b : 0.0f); adding +0.0 is kept (it turns −0 into +0 there too)
        v = _mm512_add_ps(_mm512_mul_ps(v, _mm512_maskz_loadu_ps(k, w + j)),
                          b ? _mm512_maskz_loadu_ps(k, b + j) : _mm512_setzero_ps());
      if (scale)
        v = _mm512_add_ps(_mm512_mul_ps(v, _mm512_add_ps(one, _mm512_maskz_loadu_ps(k, scale + j))),
                          _mm512_maskz_loadu_ps(k, shift + j));
      _mm512_mask_storeu_ps(yr + j, k, v);
    }
  }
}

LEWAM_AVX512 void rmsnorm(const float* x, size_t ldx, float* y, size_t ldy, size_t n, float eps, const float* w,
                          size_t r0, size_t r1) {
  LEWAM_NO_CONTRACT
  for (size_t i = r0; i < r1; ++i) {
    const float* xr = x + i * ldx;
    float* yr = y + i * ldy;
    const float ms = sumsq_centered8(xr, n, 0.0f) / static_cast<float>(n);
    const __m512 r = _mm512_set1_ps(1.0f / std::sqrt(ms + eps));
    for (size_t j = 0; j < n; j += 16) {
      const __mmask16 k = tail_mask(n - j);
      _mm512_mask_storeu_ps(yr + j, k, _mm512_mul_ps(_mm512_mul_ps(_mm512_maskz_loadu_ps(k, xr + j), r),
                                                     _mm512_maskz_loadu_ps(k, w + j)));
    }
  }
}
// The C++ rope's products and sums, 16 pairs of a t/h/w chunk per masked step; no FMA, so bit-identical to it.
// When every chunk's half fits one step (the model's 13 / 13 / 14), a head's six loads all come before its
// stores: a masked store followed by a load of the bytes next to it stalls store forwarding.
LEWAM_AVX512 void rope(float* x, size_t ldx, size_t heads, size_t dh, const float* cos_t, const float* sin_t,
                       size_t ldt, size_t dt, size_t dhh, size_t dw, size_t r0, size_t r1) {
  LEWAM_NO_CONTRACT
  const size_t half[3] = {dt / 2, dhh / 2, dw / 2};
  const size_t off[3] = {0, dt, dt + dhh}, col[3] = {0, half[0], half[0] + half[1]};
  const bool one_step = half[0] <= 16 && half[1] <= 16 && half[2] <= 16;
  const __mmask16 k[3] = {tail_mask(half[0]), tail_mask(half[1]), tail_mask(half[2])};
  for (size_t i = r0; i < r1; ++i) {
    const float* c = cos_t + i * ldt;
    const float* s = sin_t + i * ldt;
    if (one_step) {
      __m512 cv[3], sv[3];
      for (int a = 0; a < 3; ++a) {
        cv[a] = _mm512_maskz_loadu_ps(k[a], c + col[a]);
        sv[a] = _mm512_maskz_loadu_ps(k[a], s + col[a]);
      }
      for (size_t h = 0; h < heads; ++h) {
        float* v = x + i * ldx + h * dh;
        __m512 x1[3], x2[3];
        for (int a = 0; a < 3; ++a) {
          x1[a] = _mm512_maskz_loadu_ps(k[a], v + off[a]);
          x2[a] = _mm512_maskz_loadu_ps(k[a], v + off[a] + half[a]);
        }
        for (int a = 0; a < 3; ++a) {
          _mm512_mask_storeu_ps(v + off[a], k[a], _mm512_sub_ps(_mm512_mul_ps(x1[a], cv[a]), _mm512_mul_ps(x2[a], sv[a])));
          _mm512_mask_storeu_ps(v + off[a] + half[a], k[a],
                                _mm512_add_ps(_mm512_mul_ps(x2[a], cv[a]), _mm512_mul_ps(x1[a], sv[a])));
        }
      }
      continue;
    }
    for (size_t h = 0; h < heads; ++h) {
      float* v = x + i * ldx + h * dh;
      for (int a = 0; a < 3; ++a)
        for (size_t j = 0; j < half[a]; j += 16) {
          const __mmask16 m = tail_mask(half[a] - j);
          float* p1 = v + off[a] + j;
          float* p2 = p1 + half[a];
          const __m512 x1 = _mm512_maskz_loadu_ps(m, p1), x2 = _mm512_maskz_loadu_ps(m, p2);
          const __m512 cj = _mm512_maskz_loadu_ps(m, c + col[a] + j), sj = _mm512_maskz_loadu_ps(m, s + col[a] + j);
          _mm512_mask_storeu_ps(p1, m, _mm512_sub_ps(_mm512_mul_ps(x1, cj), _mm512_mul_ps(x2, sj)));
          _mm512_mask_storeu_ps(p2, m, _mm512_add_ps(_mm512_mul_ps(x2, cj), _mm512_mul_ps(x1, sj)));
        }
    }
  }
}
#if !defined(__clang__)
#pragma GCC pop_options
#endif
#undef LEWAM_NO_CONTRACT

namespace {
inline bool line_aligned(const void* p) { return reinterpret_cast<uintptr_t>(p) % 64 == 0; }
// One 64-byte store: streamed (non-temporal) when asked and p is line-aligned, else cached.
LEWAM_AVX512BF16 inline void store_line(void* p, __m512i v, bool stream) {
  if (stream && line_aligned(p))
    _mm512_stream_si512(static_cast<__m512i*>(p), v);
  else
    _mm512_storeu_si512(p, v);
}
}  // namespace

LEWAM_AVX512BF16 void to_bf16_rows(const float* x, size_t ldx, size_t k, uint16_t* x16, size_t ldx16, size_t r0,
                                   size_t r1, Stores st) {
  const bool stream = st == Stores::streamed;
  for (size_t i = r0; i < r1; ++i) {
    const float* src = x + i * ldx;
    uint16_t* dst = x16 + i * ldx16;
    size_t j = 0;
    for (; j + 32 <= k; j += 32)
      store_line(dst + j, (__m512i)_mm512_cvtne2ps_pbh(_mm512_loadu_ps(src + j + 16), _mm512_loadu_ps(src + j)),
                 stream);
    for (; j < k; ++j) dst[j] = f32_to_bf16(src[j]);
    for (; j < ldx16; ++j) dst[j] = 0;
  }
}

// bf16 K/V packs (kernels.h layouts), vcvtne2ps2bf16 like to_bf16_rows. K: a key's channel pairs are 32-bit words
// that go 16 words (one 64-byte pair row) apart, so each group of 16 pairs is one scatter. V: a token pair's 16
// channels are interleaved word by word (vpermw) into one 64-byte row of its panel.
namespace {
// In-register transpose of 16 rows × 16 dwords: r[i] word j -> r[j] word i (32-bit interleave, 64-bit interleave,
// then two rounds of 128-bit lane shuffles).
LEWAM_AVX512BF16 inline void transpose16x16(__m512i r[16]) {
  __m512i t[16], u[16];
#pragma GCC unroll 8
  for (int i = 0; i < 8; ++i) {
    t[2 * i] = _mm512_unpacklo_epi32(r[2 * i], r[2 * i + 1]);
    t[2 * i + 1] = _mm512_unpackhi_epi32(r[2 * i], r[2 * i + 1]);
  }
#pragma GCC unroll 4
  for (int g = 0; g < 4; ++g) {  // u[4g + c]: rows 4g..4g+3 of columns c, c+4, c+8, c+12 (one per 128-bit lane)
    u[4 * g + 0] = _mm512_unpacklo_epi64(t[4 * g], t[4 * g + 2]);
    u[4 * g + 1] = _mm512_unpackhi_epi64(t[4 * g], t[4 * g + 2]);
    u[4 * g + 2] = _mm512_unpacklo_epi64(t[4 * g + 1], t[4 * g + 3]);
    u[4 * g + 3] = _mm512_unpackhi_epi64(t[4 * g + 1], t[4 * g + 3]);
  }
#pragma GCC unroll 4
  for (int c = 0; c < 4; ++c) {
    const __m512i v = _mm512_shuffle_i32x4(u[c], u[4 + c], 0x88), w = _mm512_shuffle_i32x4(u[c], u[4 + c], 0xDD);
    const __m512i v2 = _mm512_shuffle_i32x4(u[8 + c], u[12 + c], 0x88);
    const __m512i w2 = _mm512_shuffle_i32x4(u[8 + c], u[12 + c], 0xDD);
    r[c] = _mm512_shuffle_i32x4(v, v2, 0x88);
    r[c + 8] = _mm512_shuffle_i32x4(v, v2, 0xDD);
    r[c + 4] = _mm512_shuffle_i32x4(w, w2, 0x88);
    r[c + 12] = _mm512_shuffle_i32x4(w, w2, 0xDD);
  }
}
// 16 channel pairs from pair j0 of one key row: word i = bf16(ch 2(j0+i)) | bf16(ch 2(j0+i)+1) << 16.
LEWAM_AVX512BF16 inline __m512i key_words(const float* src, size_t dh, size_t j0) {
  const size_t d = 2 * j0, left = dh - d;
  const __m512 lo = _mm512_maskz_loadu_ps(tail_mask(left), src + d);
  const __m512 hi = left > 16 ? _mm512_maskz_loadu_ps(tail_mask(left - 16), src + d + 16) : _mm512_setzero_ps();
  return (__m512i)_mm512_cvtne2ps_pbh(hi, lo);
}
}  // namespace

LEWAM_AVX512BF16 void pack_k_bf16(const float* k, size_t ld, size_t head, size_t dh, uint16_t* kpack, size_t t0,
                                    size_t t1, Stores st) {
  const bool stream = st == Stores::streamed;
  const size_t dh2 = (dh + 1) / 2 * 2, pairs = dh2 / 2;
  const __m512i idx = _mm512_mullo_epi32(_mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15),
                                         _mm512_set1_epi32(16));
  size_t t = t0;
  while (t < t1) {
    if (t % 16 == 0 && t + 16 <= t1) {
      // A whole panel: 16 keys' words transposed in registers, one 64-byte row per channel pair.
      const float* src = k + (t - t0) * ld + head * dh;
      uint16_t* panel = kpack + (t / 16) * (dh2 * 16);
      // the next panel's keys: rows ld floats apart, which the hardware prefetchers do not follow
      if (t + 32 <= t1)
        for (int i = 0; i < 16; ++i)
          for (size_t c = 0; c < dh; c += 16)
            _mm_prefetch(reinterpret_cast<const char*>(src + (16 + i) * ld + c), _MM_HINT_T0);
      for (size_t j0 = 0; j0 < pairs; j0 += 16) {
        __m512i r[16];
#pragma GCC unroll 16
        for (int i = 0; i < 16; ++i) r[i] = key_words(src + i * ld, dh, j0);
        transpose16x16(r);
        const size_t n = std::min<size_t>(16, pairs - j0);
        for (size_t j = 0; j < n; ++j) store_line(panel + (j0 + j) * 32, r[j], stream);
      }
      t += 16;
      continue;
    }
    // A key of a partial panel: its words scattered 16 words (one pair row) apart.
    const float* src = k + (t - t0) * ld + head * dh;
    uint16_t* dst = kpack + (t / 16) * (dh2 * 16) + (t % 16) * 2;
    for (size_t j0 = 0; j0 < pairs; j0 += 16)
      _mm512_mask_i32scatter_epi32(dst + j0 * 32, tail_mask(pairs - j0), idx, key_words(src, dh, j0), 4);
    ++t;
  }
}

LEWAM_AVX512BF16 void pack_v_bf16(const float* v, size_t ld, size_t head, size_t dh, uint16_t* vpack, size_t cap,
                                    size_t t0, size_t t1, Stores st) {
  const bool stream = st == Stores::streamed;
  const size_t ps = (cap + 1) / 2 * 2 * 16;
  // word i of the output = (token 2p channel i, token 2p+1 channel i): bf16 lanes 0..15 hold token 2p, 16..31 2p+1
  const __m512i inter = _mm512_set_epi16(31, 15, 30, 14, 29, 13, 28, 12, 27, 11, 26, 10, 25, 9, 24, 8, 23, 7, 22, 6,
                                         21, 5, 20, 4, 19, 3, 18, 2, 17, 1, 16, 0);
  size_t t = t0;
  for (; t < t1; ++t) {
    const float* src = v + (t - t0) * ld + head * dh;
    if (t % 2 == 0 && t + 1 < t1) {  // a whole token pair: one interleaved row per 16 channels
      const float* src1 = src + ld;
      if (t + 9 < t1)  // the pair 4 pairs ahead (rows ld floats apart)
        for (size_t c = 0; c < dh; c += 16) {
          _mm_prefetch(reinterpret_cast<const char*>(src + 8 * ld + c), _MM_HINT_T0);
          _mm_prefetch(reinterpret_cast<const char*>(src + 9 * ld + c), _MM_HINT_T0);
        }
      for (size_t c = 0; c < dh; c += 16) {
        const __mmask16 m = tail_mask(dh - c);
        const __m512i w = (__m512i)_mm512_cvtne2ps_pbh(_mm512_maskz_loadu_ps(m, src1 + c), _mm512_maskz_loadu_ps(m, src + c));
        uint16_t* row = vpack + (c / 16) * ps + (t / 2) * 32;
        if (dh - c >= 16)
          store_line(row, _mm512_permutexvar_epi16(inter, w), stream);
        else
          _mm512_mask_storeu_epi16(row, (1u << (2 * (dh - c))) - 1u, _mm512_permutexvar_epi16(inter, w));
      }
      ++t;
      continue;
    }
    // a lone token (an odd end of the range): its half of each pair word, the other half left as it is
    uint16_t* dst = vpack + (t / 2) * 32 + (t % 2);
    for (size_t c = 0; c < dh; c += 16) {
      const __mmask16 m = tail_mask(dh - c);
      const __m512i w = (__m512i)_mm512_cvtne2ps_pbh(_mm512_setzero_ps(), _mm512_maskz_loadu_ps(m, src + c));
      alignas(64) uint16_t b[32];
      _mm512_store_si512(b, w);
      for (size_t i = 0; i < std::min<size_t>(16, dh - c); ++i) dst[(c / 16) * ps + i * 2] = b[i];
    }
  }
}


// ---- int8: AVX512-VNNI ----
#define LEWAM_VNNI512 __attribute__((target("avx512f,avx512bw,avx512vl,avx512vnni")))

bool cpu_has_vnni() {
  __builtin_cpu_init();
  return __builtin_cpu_supports("avx512vnni") && __builtin_cpu_supports("avx512bw");
}

namespace {
// acc += u8 a · s8 b by 4-byte groups (vpdpbusd). Through asm: GCC 12 copies the accumulator to a fresh register
// around every _mm512_dpbusd_epi32, and with a tile's 16-24 accumulators the copies (and the spills they cause)
// cut the instruction's rate to 0.4 of vdpbf16ps's, against 1.0 written this way (2 per cycle here).
LEWAM_VNNI512 inline __m512i dpbusd(__m512i acc, __m512i a, __m512i b) {
  __asm__("vpdpbusd %2, %1, %0" : "+v"(acc) : "v"(a), "v"(b));
  return acc;
}

// MR rows × NP panels over the whole k, int32 sums of (q_x + 128)·q_w by vpdpbusd; the epilogue removes the 128·Σq_w
// of the unsigned form, scales by xscale[r]·w.scale[j] and hands the product to the float epilogue. pf / pfs: the
// next panels' lines as tile_bf16_dp takes them (uint16 units: one 64-byte line per k quad, as per bf16 pair).
template <int MR, int NP>
LEWAM_VNNI512 void tile_i8(const uint8_t* a, size_t lda, const int8_t* b, size_t ps, const Panels& w,
                           const float* xs, const Epilogue& ep, float* y, size_t ldy, size_t col, size_t n1,
                           const uint16_t* pf = nullptr, size_t pfs = 0) {
  __m512i acc[MR][NP];
#pragma GCC unroll 8
  for (int r = 0; r < MR; ++r)
#pragma GCC unroll 3
    for (int c = 0; c < NP; ++c) acc[r][c] = _mm512_setzero_si512();
  const size_t kq = (w.k + 3) / 4;
  for (size_t q = 0; q < kq; ++q) {
    __m512i bv[NP];
    if (pf) _mm_prefetch(reinterpret_cast<const char*>(pf + q * pfs), _MM_HINT_NTA);
#pragma GCC unroll 3
    for (int c = 0; c < NP; ++c) bv[c] = _mm512_loadu_si512(b + c * ps + q * 64);
#pragma GCC unroll 8
    for (int r = 0; r < MR; ++r) {
      int32_t quad;
      std::memcpy(&quad, a + r * lda + 4 * q, 4);
      const __m512i av = _mm512_set1_epi32(quad);
#pragma GCC unroll 3
      for (int c = 0; c < NP; ++c) acc[r][c] = dpbusd(acc[r][c], av, bv[c]);
    }
  }
#pragma GCC unroll 3
  for (int c = 0; c < NP; ++c) {
    const size_t cc = col + 16 * c;
    const __mmask16 mask = col_mask(cc, n1);
    const __m512 ws = _mm512_maskz_loadu_ps(mask, w.scale + cc);
    const __m512i corr = _mm512_slli_epi32(_mm512_maskz_loadu_epi32(mask, w.colsum + cc), 7);
#pragma GCC unroll 8
    for (int r = 0; r < MR; ++r) {
      const __m512 v = _mm512_cvtepi32_ps(_mm512_sub_epi32(acc[r][c], corr));
      // an explicitly rounded product: the compiler cannot fuse it with the epilogue's bias add (keep_product)
      const __m512 s = _mm512_mul_ps(_mm512_set1_ps(xs[r]), ws);
      epilogue(ep, cc, mask, _mm512_mul_round_ps(v, s, _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC),
               y + r * ldy + cc);
    }
  }
}
}  // namespace

void gemm_i8_vnni(const uint8_t* x8, size_t ldx8, const float* xscale, size_t m, const Panels& w,
                  const Epilogue& ep, float* y, size_t ldy, size_t n0, size_t n1) {
  const size_t ps = w.panel_stride, kq = (w.k + 3) / 4;
  // The weight lines as the bf16 prefetch helpers count them: uint16 units, one 64-byte line per k step.
  auto as16 = [](const uint8_t* p) { return reinterpret_cast<const uint16_t*>(p); };
  drive<uint8_t>(
      x8, ldx8, m, w, y, ldy, n0, n1,
      [&](int mr, const uint8_t* a, const uint8_t* b, float* yy, size_t col, size_t i) {
        const TilePrefetch pf = next_pair_prefetch(as16(b), ps / 2, kq, m, col, n1, i);
        const int8_t* bw = reinterpret_cast<const int8_t*>(b);
        LEWAM_TILE_SWITCH(tile_i8, 1, mr, a, ldx8, bw, ps, w, xscale + i, ep, yy, ldy, col, n1, pf.p, pf.step)
      },
      [&](int mr, const uint8_t* a, const uint8_t* b, float* yy, size_t col, size_t i) {
        const TilePrefetch pf = m > kPrefetchRows ? spread_prefetch(as16(b), ps / 2, kq, m, col, n1, i)
                                                  : next_pair_prefetch(as16(b), ps / 2, kq, m, col, n1, i);
        const int8_t* bw = reinterpret_cast<const int8_t*>(b);
        LEWAM_TILE_SWITCH(tile_i8, 2, mr, a, ldx8, bw, ps, w, xscale + i, ep, yy, ldy, col, n1, pf.p, pf.step)
      });
}

// Bit-identical to portable::quantize_rows_i8(..., biased = true): the same amax (exact in any order), factor, and
// round-half-even (vcvtps2dq under the default rounding mode).
LEWAM_VNNI512 void quantize_rows_u8(const float* x, size_t ldx, size_t k, uint8_t* x8, size_t ldx8, float* scale,
                                    size_t r0, size_t r1, Stores st) {
  (void)st;
  const size_t k4 = (k + 3) / 4 * 4;
  for (size_t i = r0; i < r1; ++i) {
    const float* xr = x + i * ldx;
    uint8_t* q = x8 + i * ldx8;
    __m512 vmax = _mm512_setzero_ps();
    __mmask16 nan = 0;
    for (size_t j = 0; j < k; j += 16) {
      const __mmask16 m = tail_mask(k - j);
      const __m512 v = _mm512_maskz_loadu_ps(m, xr + j);
      nan |= _mm512_cmp_ps_mask(v, v, _CMP_UNORD_Q);
      vmax = _mm512_max_ps(vmax, _mm512_abs_ps(v));
    }
    const float amax = nan ? std::numeric_limits<float>::quiet_NaN() : _mm512_reduce_max_ps(vmax);
    scale[i] = format::i8_scale(amax);
    const __m512 f = _mm512_set1_ps(format::i8_factor(amax));
    for (size_t j = 0; j < k; j += 16) {
      const __mmask16 m = tail_mask(k - j);
      const __m512 p = _mm512_mul_ps(_mm512_maskz_loadu_ps(m, xr + j), f);
      const __m512i r = _mm512_cvtps_epi32(_mm512_maskz_mov_ps(_mm512_cmp_ps_mask(p, p, _CMP_ORD_Q), p));
      const __m512i c = _mm512_min_epi32(_mm512_max_epi32(r, _mm512_set1_epi32(-127)), _mm512_set1_epi32(127));
      _mm_mask_storeu_epi8(q + j, m, _mm512_cvtepi32_epi8(_mm512_add_epi32(c, _mm512_set1_epi32(128))));
    }
    for (size_t j = k; j < k4; ++j) q[j] = 128;
  }
}
}  // namespace lewam::kernels::avx512
#endif  // __x86_64__
