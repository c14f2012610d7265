// AVX2 + FMA kernels, for x86-64 controllers without AVX-512 (Intel client CPUs since Alder Lake, most robot PCs).
// Compiled with per-function target attributes like the AVX-512 file, picked at run time (kernels.cpp).
//
// Register budget: 16 ymm. The f32 micro-kernel keeps a 6-row × 16-column tile in 12 accumulators, two weight
// vectors and one broadcast (15 registers): per k step 8 loads feed 12 FMAs, so it is FMA-bound. The bf16 kernel
// widens the PANEL16 pairs in registers (exact: bf16 → f32 is a 16-bit shift), which reads half the weight bytes of
// f32; with many rows its activations are widened once per k block into a small f32 pack (tile_bf16_block), with
// few rows both operands are widened in registers (tile_bf16).
#if defined(__x86_64__)
#include <cpuid.h>
#include <immintrin.h>

#include <algorithm>
#include <cmath>
#include <cstring>

#include "isa_impl.h"
#include "lewam/kernels/pack.h"

#define LEWAM_AVX2 __attribute__((target("avx2,fma")))

namespace lewam::kernels::avx2 {

namespace {

// exp(x): 2^n · p(r), r = x − n·ln2 (two-part ln2), degree-7 Taylor polynomial on |r| ≤ ln2/2, the same polynomial
// as the AVX-512 path. 2^n is applied as two factors 2^(n/2)·2^(n−n/2) built in the exponent field, so every n in
// [−150, 128] is exact: results underflow to 0 and overflow to +Inf as they should.
// NaN stays NaN: vminps/vmaxps return their SECOND operand when either is NaN, so x goes second in the clamp.
LEWAM_AVX2 inline __m256 exp256(__m256 x) {
  x = _mm256_max_ps(_mm256_set1_ps(-104.0f), _mm256_min_ps(_mm256_set1_ps(88.75f), x));
  const __m256 n = _mm256_round_ps(_mm256_mul_ps(x, _mm256_set1_ps(1.44269504088896341f)),
                                   _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC);
  __m256 r = _mm256_fnmadd_ps(n, _mm256_set1_ps(0.693145751953125f), x);
  r = _mm256_fnmadd_ps(n, _mm256_set1_ps(1.428606765330187045e-06f), r);
  __m256 p = _mm256_set1_ps(1.0f / 5040.0f);
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.0f / 720.0f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.0f / 120.0f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.0f / 24.0f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.0f / 6.0f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(0.5f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.0f));
  p = _mm256_fmadd_ps(p, r, _mm256_set1_ps(1.0f));
  const __m256i ni = _mm256_cvtps_epi32(n);
  const __m256i n1 = _mm256_srai_epi32(ni, 1);
  const __m256i n2 = _mm256_sub_epi32(ni, n1);
  const __m256i bias = _mm256_set1_epi32(127);
  const __m256 s1 = _mm256_castsi256_ps(_mm256_slli_epi32(_mm256_add_epi32(n1, bias), 23));
  const __m256 s2 = _mm256_castsi256_ps(_mm256_slli_epi32(_mm256_add_epi32(n2, bias), 23));
  return _mm256_mul_ps(_mm256_mul_ps(p, s1), s2);
}

// Exact-erf GELU with erf from Abramowitz & Stegun 7.1.26, as on the AVX-512 path.
LEWAM_AVX2 inline __m256 gelu256(__m256 x) {
  const __m256 sign = _mm256_set1_ps(-0.0f);
  const __m256 z = _mm256_mul_ps(_mm256_andnot_ps(sign, x), _mm256_set1_ps(0.70710678118654752440f));
  const __m256 t = _mm256_div_ps(_mm256_set1_ps(1.0f), _mm256_fmadd_ps(z, _mm256_set1_ps(0.3275911f), _mm256_set1_ps(1.0f)));
  __m256 p = _mm256_set1_ps(1.061405429f);
  p = _mm256_fmadd_ps(p, t, _mm256_set1_ps(-1.453152027f));
  p = _mm256_fmadd_ps(p, t, _mm256_set1_ps(1.421413741f));
  p = _mm256_fmadd_ps(p, t, _mm256_set1_ps(-0.284496736f));
  p = _mm256_fmadd_ps(p, t, _mm256_set1_ps(0.254829592f));
  p = _mm256_mul_ps(p, t);
  const __m256 e = exp256(_mm256_sub_ps(_mm256_setzero_ps(), _mm256_mul_ps(z, z)));
  const __m256 erf_abs = _mm256_fnmadd_ps(p, e, _mm256_set1_ps(1.0f));
  // 1 + erf(x/√2) = 1 ± erf_abs, the sign of x applied to erf_abs.
  const __m256 erf = _mm256_or_ps(erf_abs, _mm256_and_ps(sign, x));
  return _mm256_mul_ps(_mm256_mul_ps(_mm256_set1_ps(0.5f), x), _mm256_add_ps(_mm256_set1_ps(1.0f), erf));
}

// acc (16 columns as two halves) → out[0..16), with the epilogue.
LEWAM_AVX2 inline void epilogue16(const Epilogue& ep, size_t col, __m256 lo, __m256 hi, float* out) {
  if (ep.bias) {
    lo = _mm256_add_ps(lo, _mm256_loadu_ps(ep.bias + col));
    hi = _mm256_add_ps(hi, _mm256_loadu_ps(ep.bias + col + 8));
  }
  switch (ep.op) {
    case Epi::store: break;
    case Epi::gelu:
      lo = gelu256(lo);
      hi = gelu256(hi);
      break;
    case Epi::add:
      lo = _mm256_add_ps(_mm256_loadu_ps(out), lo);
      hi = _mm256_add_ps(_mm256_loadu_ps(out + 8), hi);
      break;
    case Epi::gated_add:
      lo = _mm256_fmadd_ps(_mm256_loadu_ps(ep.gate + col), lo, _mm256_loadu_ps(out));
      hi = _mm256_fmadd_ps(_mm256_loadu_ps(ep.gate + col + 8), hi, _mm256_loadu_ps(out + 8));
      break;
  }
  _mm256_storeu_ps(out, lo);
  _mm256_storeu_ps(out + 8, hi);
}

// The same for a panel with only `valid` (< 16) columns left: bias, gate and out are staged through zero-padded
// stack buffers so nothing past column n1 is read or written.
LEWAM_AVX2 inline void epilogue_tail(const Epilogue& ep, size_t col, size_t valid, __m256 lo, __m256 hi,
                                     float* out) {
  alignas(32) float b[16] = {}, g[16] = {}, o[16] = {};
  for (size_t j = 0; j < valid; ++j) {
    if (ep.bias) b[j] = ep.bias[col + j];
    if (ep.gate) g[j] = ep.gate[col + j];
    o[j] = out[j];
  }
  const Epilogue local{ep.op, ep.bias ? b : nullptr, ep.gate ? g : nullptr};
  epilogue16(local, 0, lo, hi, o);
  for (size_t j = 0; j < valid; ++j) out[j] = o[j];
}

LEWAM_AVX2 inline void finish(const Epilogue& ep, size_t col, size_t n1, __m256 lo, __m256 hi, float* out) {
  if (col + 16 <= n1)
    epilogue16(ep, col, lo, hi, out);
  else
    epilogue_tail(ep, col, n1 - col, lo, hi, out);
}

// MR rows × one panel (16 columns) over the full k, f32 weights.
template <int MR>
LEWAM_AVX2 void tile_f32(const float* a, size_t lda, const float* b, size_t k, const Epilogue& ep, float* y,
                         size_t ldy, size_t col, size_t n1) {
  __m256 lo[MR], hi[MR];
#pragma GCC unroll 6
  for (int r = 0; r < MR; ++r) lo[r] = hi[r] = _mm256_setzero_ps();
  for (size_t kk = 0; kk < k; ++kk) {
    const __m256 b0 = _mm256_loadu_ps(b + kk * 16);
    const __m256 b1 = _mm256_loadu_ps(b + kk * 16 + 8);
#pragma GCC unroll 6
    for (int r = 0; r < MR; ++r) {
      const __m256 av = _mm256_broadcast_ss(a + r * lda + kk);
      lo[r] = _mm256_fmadd_ps(av, b0, lo[r]);
      hi[r] = _mm256_fmadd_ps(av, b1, hi[r]);
    }
  }
#pragma GCC unroll 6
  for (int r = 0; r < MR; ++r) finish(ep, col, n1, lo[r], hi[r], y + r * ldy + col);
}

// bf16 with few rows (under kPackedMinRows): MR rows × one panel, weight pairs and activation pairs both widened
// in registers. From kPackedMinRows on, the packed kernel below is faster (with its next column block prefetched,
// gemm_bf16: 6-13 % at 32 rows on 1 thread, 2-9 % on 2; performance.md).
template <int MR>
LEWAM_AVX2 void tile_bf16(const uint16_t* a, size_t lda, const uint16_t* b, size_t k, const Epilogue& ep,
                          float* y, size_t ldy, size_t col, size_t n1) {
  __m256 lo[MR], hi[MR];
#pragma GCC unroll 4
  for (int r = 0; r < MR; ++r) lo[r] = hi[r] = _mm256_setzero_ps();
  const __m256i himask = _mm256_set1_epi32(static_cast<int>(0xffff0000u));
  const size_t kp = (k + 1) / 2;
  for (size_t kk = 0; kk < kp; ++kk) {
    // 16 lanes × (even k, odd k): lanes 0..7 in the first 32 bytes, lanes 8..15 in the next.
    const __m256i v0 = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(b + kk * 32));
    const __m256i v1 = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(b + kk * 32 + 16));
    const __m256 e0 = _mm256_castsi256_ps(_mm256_slli_epi32(v0, 16));
    const __m256 o0 = _mm256_castsi256_ps(_mm256_and_si256(v0, himask));
    const __m256 e1 = _mm256_castsi256_ps(_mm256_slli_epi32(v1, 16));
    const __m256 o1 = _mm256_castsi256_ps(_mm256_and_si256(v1, himask));
#pragma GCC unroll 4
    for (int r = 0; r < MR; ++r) {
      int32_t pair;
      std::memcpy(&pair, a + r * lda + 2 * kk, 4);
      const __m256i pv = _mm256_set1_epi32(pair);
      const __m256 a0 = _mm256_castsi256_ps(_mm256_slli_epi32(pv, 16));
      const __m256 a1 = _mm256_castsi256_ps(_mm256_and_si256(pv, himask));
      lo[r] = _mm256_fmadd_ps(a0, e0, lo[r]);
      hi[r] = _mm256_fmadd_ps(a0, e1, hi[r]);
      lo[r] = _mm256_fmadd_ps(a1, o0, lo[r]);
      hi[r] = _mm256_fmadd_ps(a1, o1, hi[r]);
    }
  }
#pragma GCC unroll 4
  for (int r = 0; r < MR; ++r) finish(ep, col, n1, lo[r], hi[r], y + r * ldy + col);
}

// bf16 with many rows (the encoder's and the prefill's 256): activation rows are widened once into a small
// k-blocked f32 pack, weights are widened in registers.
//
// tile_bf16 widens both operands inside the k loop: per k pair and 4 rows, 16 FMAs against 16 other vector ops
// (4 for the weights, 12 for broadcasting and widening each row's activation pair), which leaves the FMA ports
// idle about a third of the time. Here a row tile's activations are widened once per k block into apack
// [row][2·kc] f32 (exact: bf16 → f32 is a 16-bit shift), shared by every panel of a column block, so the inner
// loop broadcasts straight from memory: per k pair and 5 rows, 20 FMAs against 4 weight loads, 4 widening ops and
// 10 broadcast loads (5 × 16 tile: 10 accumulators, two weight vectors, one broadcast and the mask; a 6-row tile
// made GCC spill accumulators).
//
// Per output element the FMAs run in exactly tile_bf16's order (even k then odd k, k ascending); the accumulators
// are only parked in acc between k blocks, so both kernels give bit-identical results.
constexpr int kMrBf16 = 5;
constexpr size_t kPackedMinRows = 16;  // fewer rows take tile_bf16 (the adaLN linears' steps + 1 rows)
constexpr size_t kKcPairs = 256;  // k pairs per block: apack = 5 rows × 512 floats = 10 KB, in L1 beside the weights
constexpr size_t kApackLd = 2 * kKcPairs;

// pf: a panel's k block to prefetch into L2 (one line per k pair, at the rate this tile consumes its own), or null.
template <int MR>
LEWAM_AVX2 void tile_bf16_block(const float* ap, const uint16_t* b, size_t kpc, bool first, float* acc,
                                const uint16_t* pf) {
  __m256 lo[MR], hi[MR];
#pragma GCC unroll 6
  for (int r = 0; r < MR; ++r) {
    lo[r] = first ? _mm256_setzero_ps() : _mm256_loadu_ps(acc + r * 16);
    hi[r] = first ? _mm256_setzero_ps() : _mm256_loadu_ps(acc + r * 16 + 8);
  }
  const __m256i himask = _mm256_set1_epi32(static_cast<int>(0xffff0000u));
  for (size_t kk = 0; kk < kpc; ++kk) {
    // 16 lanes × (even k, odd k): lanes 0..7 in the first 32 bytes, lanes 8..15 in the next.
    const __m256i* bp = reinterpret_cast<const __m256i*>(b + kk * 32);
    if (pf) _mm_prefetch(reinterpret_cast<const char*>(pf + kk * 32), _MM_HINT_T1);
    const float* a = ap + kk * 2;
    {
      const __m256 e0 = _mm256_castsi256_ps(_mm256_slli_epi32(_mm256_loadu_si256(bp), 16));
      const __m256 e1 = _mm256_castsi256_ps(_mm256_slli_epi32(_mm256_loadu_si256(bp + 1), 16));
#pragma GCC unroll 6
      for (int r = 0; r < MR; ++r) {
        const __m256 av = _mm256_broadcast_ss(a + r * kApackLd);
        lo[r] = _mm256_fmadd_ps(av, e0, lo[r]);
        hi[r] = _mm256_fmadd_ps(av, e1, hi[r]);
      }
    }
    {
      const __m256 o0 = _mm256_castsi256_ps(_mm256_and_si256(_mm256_loadu_si256(bp), himask));
      const __m256 o1 = _mm256_castsi256_ps(_mm256_and_si256(_mm256_loadu_si256(bp + 1), himask));
#pragma GCC unroll 6
      for (int r = 0; r < MR; ++r) {
        const __m256 av = _mm256_broadcast_ss(a + r * kApackLd + 1);
        lo[r] = _mm256_fmadd_ps(av, o0, lo[r]);
        hi[r] = _mm256_fmadd_ps(av, o1, hi[r]);
      }
    }
  }
#pragma GCC unroll 6
  for (int r = 0; r < MR; ++r) {
    _mm256_storeu_ps(acc + r * 16, lo[r]);
    _mm256_storeu_ps(acc + r * 16 + 8, hi[r]);
  }
}

// Rows [0, mr) of a tile, k pairs [kk0, kk0 + kpc): apack[r][j] = widened x16[r][2·kk0 + j], j < 2·kpc, 8 values
// per step (vpmovzxwd + a 16-bit shift: exact).
LEWAM_AVX2 inline void pack_rows_bf16(const uint16_t* a, size_t lda, int mr, size_t kk0, size_t kpc, float* ap) {
  const size_t n = 2 * kpc;
  for (int r = 0; r < mr; ++r) {
    const uint16_t* src = a + static_cast<size_t>(r) * lda + 2 * kk0;
    float* dst = ap + static_cast<size_t>(r) * kApackLd;
    size_t j = 0;
    for (; j + 8 <= n; j += 8) {
      const __m128i h = _mm_loadu_si128(reinterpret_cast<const __m128i*>(src + j));
      _mm256_store_ps(dst + j, _mm256_castsi256_ps(_mm256_slli_epi32(_mm256_cvtepu16_epi32(h), 16)));
    }
    for (; j < n; ++j) {
      const uint32_t w = static_cast<uint32_t>(src[j]) << 16;
      std::memcpy(dst + j, &w, 4);
    }
  }
}

// f32: panels outer, row blocks inner: one weight panel is reused from cache by every row block.
template <int MR, class T, class Tile>
inline void drive(const T* x, size_t ldx, size_t m, const Panels& w, float* y, size_t ldy, size_t n0, size_t n1,
                  Tile tile) {
  const T* B = static_cast<const T*>(w.data);
  for (size_t col = n0; col < n1; col += 16) {
    const T* b = B + (col / 16) * w.panel_stride;
    for (size_t i = 0; i < m; i += MR) tile(static_cast<int>(std::min<size_t>(MR, m - i)), x + i * ldx, b, y + i * ldy, col);
  }
}

}  // namespace

void gemm_f32(const float* x, size_t ldx, size_t m, const Panels& w, const Epilogue& ep, float* y, size_t ldy,
              size_t n0, size_t n1) {
  const size_t k = w.k;
  drive<6>(x, ldx, m, w, y, ldy, n0, n1, [&](int mr, const float* a, const float* b, float* yy, size_t col) {
    with_rows<6>(mr, [&](auto R) { tile_f32<decltype(R)::value>(a, ldx, b, k, ep, yy, ldy, col, n1); });
  });
}

LEWAM_AVX2 void gemm_bf16(const uint16_t* x16, size_t ldx16, size_t m, const Panels& w, const Epilogue& ep, float* y,
               size_t ldy, size_t n0, size_t n1) {
  if (m < kPackedMinRows) {
    const size_t k = w.k;
    drive<4>(x16, ldx16, m, w, y, ldy, n0, n1, [&](int mr, const uint16_t* a, const uint16_t* b, float* yy, size_t col) {
      with_rows<4>(mr, [&](auto R) { tile_bf16<decltype(R)::value>(a, ldx16, b, k, ep, yy, ldy, col, n1); });
    });
    return;
  }
  const uint16_t* B = static_cast<const uint16_t*>(w.data);
  const size_t kp = (w.k + 1) / 2;
  // Column blocks of up to kNb panels whose weights (kp × 64 bytes a panel) stay in L2 while every row tile passes
  // over them.
  constexpr size_t kNb = 8;
  const size_t nb = std::clamp<size_t>((size_t{512} << 10) / (kp * 64 + 1), 1, kNb);
  alignas(32) float apack[kMrBf16 * kApackLd];
  alignas(32) float acc[kNb][kMrBf16 * 16];
  for (size_t cb = n0; cb < n1; cb += nb * 16) {
    const size_t cend = std::min(n1, cb + nb * 16), panels = (cend - cb + 15) / 16;
    // Row tiles of balanced heights (32 rows: 5,5,5,5,4,4,4, not 6 × 5 + 2): a 2-row tile has too few accumulators
    // to cover the FMA latency.
    const size_t tiles = (m + kMrBf16 - 1) / kMrBf16, base = m / tiles, extra = m % tiles;
    for (size_t t = 0, i = 0; t < tiles; ++t) {
      const int mr = static_cast<int>(base + (t < extra ? 1 : 0));
      for (size_t kk0 = 0; kk0 < kp; kk0 += kKcPairs) {
        const size_t kpc = std::min(kKcPairs, kp - kk0);
        pack_rows_bf16(x16 + i * ldx16, ldx16, mr, kk0, kpc, apack);
        for (size_t pi = 0; pi < panels; ++pi) {
          const uint16_t* b = B + (cb / 16 + pi) * w.panel_stride + kk0 * 32;
          // The last row tile over a column block streams the same k block of the next block's panel into L2,
          // so the next block's first tile does not wait on DRAM.
          const uint16_t* pf = t + 1 == tiles && cend + pi * 16 < n1
                                   ? B + (cend / 16 + pi) * w.panel_stride + kk0 * 32
                                   : nullptr;
          with_rows<kMrBf16>(mr, [&](auto R) {
            tile_bf16_block<decltype(R)::value>(apack, b, kpc, kk0 == 0, acc[pi], pf);
          });
        }
      }
      for (size_t pi = 0; pi < panels; ++pi) {
        const size_t col = cb + pi * 16;
        for (int r = 0; r < mr; ++r)
          finish(ep, col, n1, _mm256_loadu_ps(acc[pi] + r * 16), _mm256_loadu_ps(acc[pi] + r * 16 + 8),
                 y + (i + static_cast<size_t>(r)) * ldy + col);
      }
      i += static_cast<size_t>(mr);
    }
  }
}

LEWAM_AVX2 void gelu(float* x, size_t n) {
  size_t i = 0;
  for (; i + 8 <= n; i += 8) _mm256_storeu_ps(x + i, gelu256(_mm256_loadu_ps(x + i)));
  if (i < n) {
    alignas(32) float t[8] = {};
    std::memcpy(t, x + i, (n - i) * sizeof(float));
    _mm256_store_ps(t, gelu256(_mm256_load_ps(t)));
    std::memcpy(x + i, t, (n - i) * sizeof(float));
  }
}

LEWAM_AVX2 void softmax_rows(float* s, size_t lds, size_t rows, size_t n, float scale, size_t valid_base,
                             size_t valid_step) {
  const __m256 vs = _mm256_set1_ps(scale);
  alignas(32) float t[8];
  for (size_t i = 0; i < rows; ++i) {
    float* r = s + i * lds;
    const size_t valid = std::min(n, valid_base + i * valid_step);
    const size_t full = valid / 8 * 8;
    // Max: a NaN score reaches exp() below (x − max is NaN) and so the row sum, whatever max() made of it.
    __m256 mx = _mm256_set1_ps(-INFINITY);
    for (size_t j = 0; j < full; j += 8) {
      const __m256 v = _mm256_mul_ps(_mm256_loadu_ps(r + j), vs);
      _mm256_storeu_ps(r + j, v);
      mx = _mm256_max_ps(mx, v);
    }
    _mm256_store_ps(t, mx);
    float m = t[0];
    for (int l = 1; l < 8; ++l) m = std::max(m, t[l]);
    for (size_t j = full; j < valid; ++j) {
      r[j] *= scale;
      m = std::max(m, r[j]);
    }
    const __m256 vmax = _mm256_set1_ps(m);
    __m256 sum = _mm256_setzero_ps();
    for (size_t j = 0; j < full; j += 8) {
      const __m256 e = exp256(_mm256_sub_ps(_mm256_loadu_ps(r + j), vmax));
      _mm256_storeu_ps(r + j, e);
      sum = _mm256_add_ps(sum, e);
    }
    float tail = 0.f;
    if (full < valid) {
      // The tail through the same exp256, so every column uses one formula; only its valid lanes are summed.
      for (size_t l = 0; l < 8; ++l) t[l] = full + l < valid ? r[full + l] : 0.f;
      _mm256_store_ps(t, exp256(_mm256_sub_ps(_mm256_load_ps(t), vmax)));
      for (size_t j = full; j < valid; ++j) {
        r[j] = t[j - full];
        tail += r[j];
      }
    }
    _mm256_store_ps(t, sum);
    const float total = (((t[0] + t[1]) + (t[2] + t[3])) + ((t[4] + t[5]) + (t[6] + t[7]))) + tail;
    const __m256 inv = _mm256_set1_ps(1.0f / total);
    for (size_t j = 0; j < full; j += 8) _mm256_storeu_ps(r + j, _mm256_mul_ps(_mm256_loadu_ps(r + j), inv));
    for (size_t j = full; j < valid; ++j) r[j] *= 1.0f / total;
    for (size_t j = valid; j < n; ++j) r[j] = 0.f;
  }
}


// ---- int8: AVX-VNNI (VEX vpdpbusd, 256-bit) ----
#define LEWAM_AVXVNNI __attribute__((target("avx2,fma,avxvnni")))

bool cpu_has_avx_vnni() {
  // CPUID.(EAX=7, ECX=1):EAX bit 4 (clang 14's __builtin_cpu_supports does not know "avxvnni"); the AVX state the
  // OS must save is that of AVX2, which __builtin_cpu_supports checks.
  __builtin_cpu_init();
  unsigned a = 0, b = 0, c = 0, d = 0;
  return __builtin_cpu_supports("avx2") && __get_cpuid_count(7, 1, &a, &b, &c, &d) && ((a >> 4) & 1u);
}

namespace {
// acc += u8 a · s8 b (VEX vpdpbusd), through asm for the reason given at the AVX512-VNNI tile (x86_avx512.cpp).
LEWAM_AVXVNNI inline __m256i dpbusd(__m256i acc, __m256i a, __m256i b) {
  __asm__("%{vex%} vpdpbusd %2, %1, %0" : "+x"(acc) : "x"(a), "x"(b));
  return acc;
}

// MR rows × one panel (16 columns as two halves), the same sums and epilogue arithmetic as the AVX512-VNNI tile.
template <int MR>
LEWAM_AVXVNNI void tile_i8(const uint8_t* a, size_t lda, const int8_t* b, const Panels& w, const float* xs,
                           const Epilogue& ep, float* y, size_t ldy, size_t col, size_t n1) {
  __m256i lo[MR], hi[MR];
  for (int r = 0; r < MR; ++r) lo[r] = hi[r] = _mm256_setzero_si256();
  const size_t kq = (w.k + 3) / 4;
  for (size_t q = 0; q < kq; ++q) {
    const __m256i b0 = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(b + q * 64));
    const __m256i b1 = _mm256_loadu_si256(reinterpret_cast<const __m256i*>(b + q * 64 + 32));
    for (int r = 0; r < MR; ++r) {
      int32_t quad;
      std::memcpy(&quad, a + r * lda + 4 * q, 4);
      const __m256i av = _mm256_set1_epi32(quad);
      lo[r] = dpbusd(lo[r], av, b0);
      hi[r] = dpbusd(hi[r], av, b1);
    }
  }
  alignas(32) float ws[16] = {};
  alignas(32) int32_t cs[16] = {};
  for (size_t j = 0; j < 16 && col + j < n1; ++j) {
    ws[j] = w.scale[col + j];
    cs[j] = w.colsum[col + j] * 128;
  }
  const __m256 ws0 = _mm256_load_ps(ws), ws1 = _mm256_load_ps(ws + 8);
  const __m256i c0 = _mm256_load_si256(reinterpret_cast<const __m256i*>(cs));
  const __m256i c1 = _mm256_load_si256(reinterpret_cast<const __m256i*>(cs + 8));
  for (int r = 0; r < MR; ++r) {
    const __m256 x = _mm256_set1_ps(xs[r]);
    __m256 v0 = _mm256_mul_ps(_mm256_cvtepi32_ps(_mm256_sub_epi32(lo[r], c0)), _mm256_mul_ps(x, ws0));
    __m256 v1 = _mm256_mul_ps(_mm256_cvtepi32_ps(_mm256_sub_epi32(hi[r], c1)), _mm256_mul_ps(x, ws1));
    __asm__("" : "+x"(v0), "+x"(v1));  // keep_product: not fused with the bias add
    finish(ep, col, n1, v0, v1, y + r * ldy + col);
  }
}
}  // namespace

void gemm_i8_vnni(const uint8_t* x8, size_t ldx8, const float* xscale, size_t m, const Panels& w,
                  const Epilogue& ep, float* y, size_t ldy, size_t n0, size_t n1) {
  drive<6>(x8, ldx8, m, w, y, ldy, n0, n1, [&](int mr, const uint8_t* a, const uint8_t* b, float* yy, size_t col) {
    const size_t i = static_cast<size_t>(a - x8) / ldx8;
    const int8_t* bw = reinterpret_cast<const int8_t*>(b);
    with_rows<6>(mr, [&](auto R) { tile_i8<decltype(R)::value>(a, ldx8, bw, w, xscale + i, ep, yy, ldy, col, n1); });
  });
}
}  // namespace lewam::kernels::avx2
#endif  // __x86_64__
