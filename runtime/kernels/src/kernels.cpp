// Run-time dispatch and the ISA-independent kernels (norms, RoPE, packing, attention driver).
#include "lewam/kernels/kernels.h"

#include <algorithm>
#include <cmath>
#include <cstring>

#include "isa_impl.h"
#include "lewam/kernels/pack.h"

namespace lewam::kernels {

namespace {

using GemmF32 = void (*)(const float*, size_t, size_t, const Panels&, const Epilogue&, float*, size_t, size_t,
                         size_t);
using GemmBf16 = void (*)(const uint16_t*, size_t, size_t, const Panels&, const Epilogue&, float*, size_t, size_t,
                          size_t);
using Gelu = void (*)(float*, size_t);
using Softmax = void (*)(float*, size_t, size_t, size_t, float, size_t, size_t);
using GemmI8 = void (*)(const uint8_t*, size_t, const float*, size_t, const Panels&, const Epilogue&, float*, size_t,
                        size_t, size_t);

// The int8 path an ISA level runs: chosen by the CPU's integer dot-product features at that level (an AVX-512
// level with AVX512-VNNI, the AVX2 level with AVX-VNNI, NEON with SDOT, NEON+BF16 with I8MM), so --isa forces each.
struct I8Path {
  GemmI8 gemm;
  const char* name;
  bool biased;        // the operand is q + 128 (u8): the x86 VNNI paths
  bool avx512_quant;  // the AVX-512 quantizer (bit-identical to the portable one)
};

struct Table {
  Isa isa;
  GemmF32 gemm_f32;
  GemmBf16 gemm_bf16;
  Gelu gelu;
  Softmax softmax;
  I8Path i8;
};

void portable_gemm_s8(const uint8_t* x8, size_t ldx8, const float* xs, size_t m, const Panels& w,
                      const Epilogue& ep, float* y, size_t ldy, size_t n0, size_t n1) {
  portable::gemm_i8(x8, ldx8, xs, m, w, ep, y, ldy, n0, n1, false);
}

I8Path i8_path(Isa isa) {
  I8Path p{&portable_gemm_s8, "portable", false, false};
#if defined(__x86_64__)
  if ((isa == Isa::avx512 || isa == Isa::avx512_bf16) && avx512::cpu_has_vnni())
    p = {&avx512::gemm_i8_vnni, "avx512vnni", true, true};
  else if (isa == Isa::avx2 && avx2::cpu_has_avx_vnni())
    p = {&avx2::gemm_i8_vnni, "avxvnni", true, false};
#elif defined(__aarch64__)
  if (isa == Isa::neon_bf16 && neon::cpu_has_i8mm())
    p = {&neon::gemm_i8_mmla, "i8mm", false, false};
  else if ((isa == Isa::neon || isa == Isa::neon_bf16) && neon::cpu_has_dotprod())
    p = {&neon::gemm_i8_sdot, "sdot", false, false};
#else
  (void)isa;
#endif
  return p;
}

Isa detect() {
#if defined(__x86_64__)
  __builtin_cpu_init();
  if (__builtin_cpu_supports("avx512f")) {
    // (every AVX512-BF16 CPU has AVX512BW, which the bf16 K/V packing uses; checked all the same)
    if (__builtin_cpu_supports("avx512bf16") && __builtin_cpu_supports("avx512bw")) return Isa::avx512_bf16;
    return Isa::avx512;
  }
  if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma")) return Isa::avx2;
  return Isa::portable;
#elif defined(__aarch64__)
  return neon::cpu_has_bf16() ? Isa::neon_bf16 : Isa::neon;
#else
  return Isa::portable;
#endif
}

Table make_table(Isa isa) {
  Table t{Isa::portable, &portable::gemm_f32, &portable::gemm_bf16, &portable::gelu, &portable::softmax_rows, {}};
#if defined(__x86_64__)
  if (isa == Isa::avx2) t = {isa, &avx2::gemm_f32, &avx2::gemm_bf16, &avx2::gelu, &avx2::softmax_rows, {}};
  if (isa == Isa::avx512 || isa == Isa::avx512_bf16) {
    t = {isa, &avx512::gemm_f32, &avx512::gemm_bf16_widen, &avx512::gelu, &avx512::softmax_rows, {}};
    if (isa == Isa::avx512_bf16) t.gemm_bf16 = &avx512::gemm_bf16_dp;
  }
#elif defined(__aarch64__)
  if (isa == Isa::neon || isa == Isa::neon_bf16) {
    t.isa = isa;
    t.gemm_f32 = &neon::gemm_f32;
    t.gemm_bf16 = isa == Isa::neon_bf16 ? &neon::gemm_bf16_dot : &neon::gemm_bf16;
  }
#endif
  t.i8 = i8_path(t.isa);
  return t;
}

const Isa g_detected = detect();
Table g_table = make_table(g_detected);

inline size_t round16(size_t n) { return (n + 15) / 16 * 16; }

#if defined(__x86_64__)
// Capability rank on x86-64 (the enum's values are file-format-stable names, not an order). Every AVX-512 CPU the
// kernels target also has AVX2+FMA.
int x86_rank(Isa isa) {
  switch (isa) {
    case Isa::portable: return 0;
    case Isa::avx2: return 1;
    case Isa::avx512: return 2;
    case Isa::avx512_bf16: return 3;
    case Isa::neon:
    case Isa::neon_bf16: return -1;
  }
  return -1;
}
#endif

}  // namespace

Isa detected_isa() { return g_detected; }
Isa active_isa() { return g_table.isa; }

void set_isa(Isa isa) {
  // Clamp to what this CPU supports: x86 order portable < avx2 < avx512 < avx512_bf16; on aarch64 portable < neon <
  // neon_bf16 (neon_bf16 asked of a CPU without FEAT_BF16 gives neon).
  Isa use = Isa::portable;
#if defined(__x86_64__)
  if (x86_rank(isa) >= 0 && x86_rank(isa) <= x86_rank(g_detected)) use = isa;
#elif defined(__aarch64__)
  if (isa == Isa::neon || isa == Isa::neon_bf16) use = isa == Isa::neon_bf16 ? g_detected : Isa::neon;
#endif
  g_table = make_table(use);
}

bool multiplies_bf16(Isa isa) { return isa == Isa::avx512_bf16 || isa == Isa::neon_bf16; }

const char* isa_name(Isa isa) {
  switch (isa) {
    case Isa::portable: return "portable";
    case Isa::neon: return "neon";
    case Isa::neon_bf16: return "neonbf16";
    case Isa::avx512: return "avx512f";
    case Isa::avx512_bf16: return "avx512bf16";
    case Isa::avx2: return "avx2";
  }
  return "?";
}

bool isa_from_name(const char* name, Isa& out) {
  if (!name) return false;
  for (Isa i : {Isa::portable, Isa::neon, Isa::neon_bf16, Isa::avx2, Isa::avx512, Isa::avx512_bf16}) {
    if (std::strcmp(name, isa_name(i)) == 0) {
      out = i;
      return true;
    }
  }
  if (std::strcmp(name, "avx512") == 0) {
    out = Isa::avx512;
    return true;
  }
  return false;
}

IsaList supported_isas() {
  IsaList l;
  l.isa[l.count++] = Isa::portable;
#if defined(__x86_64__)
  for (Isa i : {Isa::avx2, Isa::avx512, Isa::avx512_bf16})
    if (x86_rank(i) <= x86_rank(g_detected)) l.isa[l.count++] = i;
#elif defined(__aarch64__)
  l.isa[l.count++] = Isa::neon;
  if (g_detected == Isa::neon_bf16) l.isa[l.count++] = Isa::neon_bf16;
#endif
  return l;
}

Panels weight_panels(const void* data, WType type, size_t n, size_t k) {
  const PackedShape s = type == WType::i8 ? packed_shape_i8(n, k) : packed_shape(n, k);
  return Panels{data, type, n, k, s.kp * kPanel};
}

void gemm(const float* x, size_t ldx, const uint16_t* x16, size_t ldx16, size_t m, const Panels& w,
          const Epilogue& ep, float* y, size_t ldy, size_t n0, size_t n1) {
  if (n1 <= n0 || m == 0) return;
  const bool tile_writes_y16 = ep.y16 && w.type == WType::bf16 && g_table.isa == Isa::avx512_bf16;
  if (ep.y16 && !tile_writes_y16) {
    // y, then the bf16 rounding of its columns [n0, n1)
    Epilogue e = ep;
    e.y16 = nullptr;
    gemm(x, ldx, x16, ldx16, m, w, e, y, ldy, n0, n1);
    for (size_t i = 0; i < m; ++i)
      for (size_t j = n0; j < n1; ++j) ep.y16[i * ep.ldy16 + j] = f32_to_bf16(y[i * ldy + j]);
  } else if (w.type == WType::f32) {
    g_table.gemm_f32(x, ldx, m, w, ep, y, ldy, n0, n1);
  } else {
    g_table.gemm_bf16(x16, ldx16, m, w, ep, y, ldy, n0, n1);
  }
  if (ep.y16 && n1 == w.n && w.n % 2)
    for (size_t i = 0; i < m; ++i) ep.y16[i * ep.ldy16 + w.n] = 0;  // the next GEMM reads the pair (n − 1, n)
}

void quantize_rows(const float* x, size_t ldx, size_t k, uint8_t* x8, size_t ldx8, float* scale, size_t r0,
                   size_t r1, Stores st) {
#if defined(__x86_64__)
  if (g_table.i8.avx512_quant) {
    avx512::quantize_rows_u8(x, ldx, k, x8, ldx8, scale, r0, r1, st);
    return;
  }
#endif
  (void)st;
  portable::quantize_rows_i8(x, ldx, k, x8, ldx8, scale, r0, r1, g_table.i8.biased);
}

void gemm_i8(const uint8_t* x8, size_t ldx8, const float* xscale, size_t m, const Panels& w, const Epilogue& ep,
             float* y, size_t ldy, size_t n0, size_t n1) {
  if (n1 <= n0 || m == 0) return;
  g_table.i8.gemm(x8, ldx8, xscale, m, w, ep, y, ldy, n0, n1);
}

const char* i8_path_name() { return g_table.i8.name; }
const char* i8_path_for(Isa isa) { return i8_path(isa).name; }

void stream_fence() {
#if defined(__x86_64__)
  __builtin_ia32_sfence();
#endif
}

void to_bf16_rows(const float* x, size_t ldx, size_t k, uint16_t* x16, size_t ldx16, size_t r0, size_t r1,
                  Stores st) {
  (void)st;  // streamed stores on AVX512-BF16 only
#if defined(__x86_64__)
  if (g_table.isa == Isa::avx512_bf16) {
    avx512::to_bf16_rows(x, ldx, k, x16, ldx16, r0, r1, st);
    return;
  }
#endif
  for (size_t i = r0; i < r1; ++i) {
    const float* src = x + i * ldx;
    uint16_t* dst = x16 + i * ldx16;
    for (size_t j = 0; j < k; ++j) dst[j] = f32_to_bf16(src[j]);
    for (size_t j = k; j < ldx16; ++j) dst[j] = 0;
  }
}

namespace {
// Sum with 8 independent partial sums (vectorisable, and far more accurate than one running float sum).
inline float sum8(const float* x, size_t n) {
  float p[8] = {};
  size_t j = 0;
  for (; j + 8 <= n; j += 8)
    for (int t = 0; t < 8; ++t) p[t] += x[j + t];
  for (; j < n; ++j) p[0] += x[j];
  return ((p[0] + p[1]) + (p[2] + p[3])) + ((p[4] + p[5]) + (p[6] + p[7]));
}
inline float sumsq_centered8(const float* x, size_t n, float mean) {
  float p[8] = {};
  size_t j = 0;
  for (; j + 8 <= n; j += 8)
    for (int t = 0; t < 8; ++t) {
      const float d = x[j + t] - mean;
      p[t] += d * d;
    }
  for (; j < n; ++j) {
    const float d = x[j] - mean;
    p[0] += d * d;
  }
  return ((p[0] + p[1]) + (p[2] + p[3])) + ((p[4] + p[5]) + (p[6] + p[7]));
}
}  // namespace

void layernorm(const float* x, size_t ldx, float* y, size_t ldy, size_t n, float eps, const float* w,
               const float* b, const float* shift, const float* scale, size_t r0, size_t r1) {
#if defined(__x86_64__)
  if (g_table.isa == Isa::avx512 || g_table.isa == Isa::avx512_bf16) {
    avx512::layernorm(x, ldx, y, ldy, n, eps, w, b, shift, scale, r0, r1);
    return;
  }
#endif
  for (size_t i = r0; i < r1; ++i) {
    const float* xr = x + i * ldx;
    float* yr = y + i * ldy;
    const float mean = sum8(xr, n) / static_cast<float>(n);
    const float var = sumsq_centered8(xr, n, mean) / static_cast<float>(n);
    const float rstd = 1.0f / std::sqrt(var + eps);
    for (size_t j = 0; j < n; ++j) {
      float v = (xr[j] - mean) * rstd;
      if (w) v = v * w[j] + (b ? b[j] : 0.0f);
      if (scale) v = v * (1.0f + scale[j]) + shift[j];
      yr[j] = v;
    }
  }
}

void rmsnorm(const float* x, size_t ldx, float* y, size_t ldy, size_t n, float eps, const float* w, size_t r0,
             size_t r1) {
#if defined(__x86_64__)
  if (g_table.isa == Isa::avx512 || g_table.isa == Isa::avx512_bf16) {
    avx512::rmsnorm(x, ldx, y, ldy, n, eps, w, r0, r1);
    return;
  }
#endif
  for (size_t i = r0; i < r1; ++i) {
    const float* xr = x + i * ldx;
    float* yr = y + i * ldy;
    const float ms = sumsq_centered8(xr, n, 0.0f) / static_cast<float>(n);
    const float r = 1.0f / std::sqrt(ms + eps);
    for (size_t j = 0; j < n; ++j) yr[j] = xr[j] * r * w[j];
  }
}

void gelu(float* x, size_t n) { g_table.gelu(x, n); }

void silu(float* x, size_t n) {
  for (size_t i = 0; i < n; ++i) x[i] = x[i] / (1.0f + std::exp(-x[i]));
}

void softmax_rows(float* s, size_t lds, size_t rows, size_t n, float scale, size_t valid_base, size_t valid_step) {
  g_table.softmax(s, lds, rows, n, scale, valid_base, valid_step);
}

void softmax_rows_bf16(float* s, size_t lds, size_t rows, size_t n, float scale, size_t valid_base,
                       size_t valid_step, uint16_t* p16, size_t ld16) {
#if defined(__x86_64__)
  if (g_table.isa == Isa::avx512_bf16) {
    avx512::softmax_rows_bf16(s, lds, rows, n, scale, valid_base, valid_step, p16, ld16);
    return;
  }
#endif
  softmax_rows(s, lds, rows, n, scale, valid_base, valid_step);
  to_bf16_rows(s, lds, n, p16, ld16, 0, rows);
}

void rope(float* x, size_t ldx, size_t heads, size_t dh, const float* cos_t, const float* sin_t, size_t ldt,
          size_t dt, size_t dhh, size_t dw, size_t r0, size_t r1) {
#if defined(__x86_64__)
  if (g_table.isa == Isa::avx512 || g_table.isa == Isa::avx512_bf16) {
    avx512::rope(x, ldx, heads, dh, cos_t, sin_t, ldt, dt, dhh, dw, r0, r1);
    return;
  }
#endif
  const size_t chunk_size[3] = {dt, dhh, dw};
  for (size_t i = r0; i < r1; ++i) {
    const float* c = cos_t + i * ldt;
    const float* s = sin_t + i * ldt;
    for (size_t h = 0; h < heads; ++h) {
      float* v = x + i * ldx + h * dh;
      size_t off = 0, col = 0;
      for (size_t a = 0; a < 3; ++a) {
        const size_t half = chunk_size[a] / 2;
        for (size_t j = 0; j < half; ++j) {
          const float x1 = v[off + j], x2 = v[off + j + half];
          v[off + j] = x1 * c[col + j] - x2 * s[col + j];
          v[off + j + half] = x2 * c[col + j] + x1 * s[col + j];
        }
        off += chunk_size[a];
        col += half;
      }
    }
  }
}

namespace {
inline size_t round2(size_t n) { return (n + 1) / 2 * 2; }
}  // namespace

size_t k_pack_floats(size_t cap, size_t dh, WType type) {
  return type == WType::bf16 ? round16(cap) * round2(dh) / 2 : round16(cap) * dh;
}
size_t v_pack_floats(size_t cap, size_t dh, WType type) {
  return type == WType::bf16 ? round16(dh) * round2(cap) / 2 : round16(dh) * cap;
}

void pack_k(const float* k, size_t ld, size_t head, size_t dh, float* kpack, size_t t0, size_t t1) {
  for (size_t t = t0; t < t1; ++t) {
    const float* src = k + (t - t0) * ld + head * dh;
    float* dst = kpack + (t / 16) * (dh * 16) + (t % 16);
    for (size_t d = 0; d < dh; ++d) dst[d * 16] = src[d];
  }
}

void pack_v(const float* v, size_t ld, size_t head, size_t dh, float* vpack, size_t cap, size_t t0, size_t t1) {
  // Each token's channels go 16 at a time to consecutive floats of their panel (one copy, not dh scattered stores).
  for (size_t t = t0; t < t1; ++t) {
    const float* src = v + (t - t0) * ld + head * dh;
    for (size_t d0 = 0; d0 < dh; d0 += 16)
      std::memcpy(vpack + (d0 / 16) * (cap * 16) + t * 16, src + d0, std::min<size_t>(16, dh - d0) * sizeof(float));
  }
}

void pack_k(const float* k, size_t ld, size_t head, size_t dh, uint16_t* kpack, size_t t0, size_t t1,
            Stores st) {
  (void)st;  // streamed stores on AVX512-BF16 only
#if defined(__x86_64__)
  if (g_table.isa == Isa::avx512_bf16) {
    avx512::pack_k_bf16(k, ld, head, dh, kpack, t0, t1, st);
    return;
  }
#endif
  // Panel t/16 is [dh/2 pairs][16 keys][2]: key t's channel pair (2j, 2j+1) is one 32-bit word at pair j, lane t%16.
  const size_t dh2 = round2(dh);
  for (size_t t = t0; t < t1; ++t) {
    const float* src = k + (t - t0) * ld + head * dh;
    uint16_t* dst = kpack + (t / 16) * (dh2 * 16) + (t % 16) * 2;
    for (size_t d = 0; d < dh; ++d) dst[(d / 2) * 32 + (d % 2)] = f32_to_bf16(src[d]);
    if (dh % 2) dst[(dh / 2) * 32 + 1] = 0;
  }
}

void pack_v(const float* v, size_t ld, size_t head, size_t dh, uint16_t* vpack, size_t cap, size_t t0, size_t t1,
            Stores st) {
  (void)st;  // streamed stores on AVX512-BF16 only
#if defined(__x86_64__)
  if (g_table.isa == Isa::avx512_bf16) {
    avx512::pack_v_bf16(v, ld, head, dh, vpack, cap, t0, t1, st);
    return;
  }
#endif
  // Panel c/16 is [cap/2 token pairs][16 channels][2]: token t, channel c at pair t/2, lane c%16, half t%2.
  const size_t ps = round2(cap) * 16;
  for (size_t t = t0; t < t1; ++t) {
    const float* src = v + (t - t0) * ld + head * dh;
    uint16_t* dst = vpack + (t / 2) * 32 + (t % 2);
    for (size_t c = 0; c < dh; ++c) dst[(c / 16) * ps + (c % 16) * 2] = f32_to_bf16(src[c]);
  }
}

size_t attention_scratch_floats(size_t tk, size_t dh) {
  // scores [kAttnRows][round16(tk)] f32, then for bf16 packs the queries [kAttnRows][round2(dh)] and the
  // probabilities [kAttnRows][round2(tk)] as bf16
  return kAttnRows * round16(tk) + kAttnRows * (round2(dh) + round2(tk)) / 2;
}

void attention(const Attention& a, size_t head, size_t q0, size_t q1, float* scratch) {
  const size_t tkp = round16(a.tk);
  const bool b16 = a.kv_type == WType::bf16;
  const size_t dh2 = round2(a.dh), tk2 = round2(a.tk);
  const Panels kp = b16 ? Panels{a.kpack, WType::bf16, a.tk, a.dh, dh2 * 16} : Panels{a.kpack, WType::f32, a.tk, a.dh, a.dh * 16};
  const Panels vp = b16 ? Panels{a.vpack, WType::bf16, a.dh, a.tk, round2(a.cap) * 16}
                        : Panels{a.vpack, WType::f32, a.dh, a.tk, a.cap * 16};
  uint16_t* q16 = reinterpret_cast<uint16_t*>(scratch + kAttnRows * tkp);
  uint16_t* p16 = q16 + kAttnRows * dh2;
  const Epilogue store{};
  for (size_t qb = q0; qb < q1; qb += kAttnRows) {
    const size_t rows = std::min(kAttnRows, q1 - qb);
    const float* q = a.q + qb * a.ldq + head * a.dh;
    // the next block's queries: rows ldq floats apart (a qkv matrix), which the hardware prefetchers do not follow
    for (size_t r = qb + kAttnRows; r < std::min(q1, qb + 2 * kAttnRows); ++r)
      for (size_t c = 0; c < a.dh; c += 16) __builtin_prefetch(a.q + r * a.ldq + head * a.dh + c);
    if (b16) {
      to_bf16_rows(q, a.ldq, a.dh, q16, dh2, 0, rows);
      gemm(nullptr, 0, q16, dh2, rows, kp, store, scratch, tkp, 0, a.tk);
    } else {
      gemm(q, a.ldq, nullptr, 0, rows, kp, store, scratch, tkp, 0, a.tk);
    }
    const size_t vbase = a.causal_base ? a.causal_base + qb + 1 : a.tk, vstep = a.causal_base ? 1 : 0;
    float* out = a.out + qb * a.ldo + head * a.dh;
    // bf16 output: from the PV GEMM's epilogue, except for an odd dh, whose pad column would be the next head's
    Epilogue pv{};
    uint16_t* out16 = a.out16 ? a.out16 + qb * a.ldo16 + head * a.dh : nullptr;
    if (out16 && a.dh % 2 == 0) {
      pv.y16 = out16;
      pv.ldy16 = a.ldo16;
    }
    if (b16) {
      softmax_rows_bf16(scratch, tkp, rows, a.tk, a.scale, vbase, vstep, p16, tk2);
      gemm(nullptr, 0, p16, tk2, rows, vp, pv, out, a.ldo, 0, a.dh);
    } else {
      softmax_rows(scratch, tkp, rows, a.tk, a.scale, vbase, vstep);
      gemm(scratch, tkp, nullptr, 0, rows, vp, pv, out, a.ldo, 0, a.dh);
    }
    if (out16 && !pv.y16)
      for (size_t i = 0; i < rows; ++i)
        for (size_t j = 0; j < a.dh; ++j) out16[i * a.ldo16 + j] = f32_to_bf16(out[i * a.ldo + j]);
  }
}

}  // namespace lewam::kernels
