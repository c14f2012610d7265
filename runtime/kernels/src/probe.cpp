// Roofline probes (see probe.h). Each probe thread runs a fixed number of iterations per timing check so the clock
// is read rarely; the figure is total work / wall time of the slowest thread.
#include "lewam/kernels/probe.h"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <string>
#include <thread>
#include <vector>

#if defined(__x86_64__)
#include <immintrin.h>
#elif defined(__aarch64__)
#include <arm_neon.h>
#endif

namespace lewam::kernels {

namespace {

using Clock = std::chrono::steady_clock;

// Independent accumulator chains per probe thread: enough to cover the instruction's latency × its issue rate, or
// the probe measures the latency instead of the peak. vdpbf16ps needed more than 12 on the Zen 5 guest this was
// written on: 12 chains read 840 GFLOP/s on 2 threads, 16 and 24 read 916–919, and the GEMM's 8 × 32 tile (16
// chains) ran at 105–110 % of the 12-chain figure. The FMA probes read the same with 12 and 24 there; 24 leaves
// room for cores with more pipes (four-pipe NEON cores need 16 or more). AVX2 has 16 ymm registers: 12 chains
// plus the two operands.
constexpr int kWideChains = 24;
constexpr int kNarrowChains = 12;

// Runs body(iterations) on `threads` threads until `seconds` passed; returns (total iterations, wall seconds).
template <class Body>
double run_threads(int threads, double seconds, uint64_t chunk, Body body, double& wall) {
  std::atomic<bool> go{false};
  std::vector<uint64_t> done(static_cast<size_t>(threads), 0);
  std::vector<double> sink(static_cast<size_t>(threads), 0);
  std::vector<std::thread> ts;
  const auto budget = std::chrono::duration<double>(seconds);
  for (int t = 0; t < threads; ++t) {
    ts.emplace_back([&, t] {
      while (!go.load(std::memory_order_acquire)) {
      }
      const auto t0 = Clock::now();
      uint64_t n = 0;
      double s = 0;
      while (Clock::now() - t0 < budget) {
        s += body(chunk, t);
        n += chunk;
      }
      done[static_cast<size_t>(t)] = n;
      sink[static_cast<size_t>(t)] = s;
    });
  }
  const auto t0 = Clock::now();
  go.store(true, std::memory_order_release);
  for (auto& th : ts) th.join();
  wall = std::chrono::duration<double>(Clock::now() - t0).count();
  double total = 0;
  for (uint64_t n : done) total += static_cast<double>(n);
  volatile double keep = 0;
  for (double s : sink) keep = keep + s;
  (void)keep;
  return total;
}

#if defined(__x86_64__)
// GCC 12 reports its own _mm512_undefined_* placeholders inside the reduction intrinsics as uninitialized (as in
// x86_avx512.cpp); clang has no such false positive.
#if !defined(__clang__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wuninitialized"
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
__attribute__((target("avx2,fma"))) double fma256(uint64_t iters, int) {
  __m256 a[kNarrowChains];
  for (int i = 0; i < kNarrowChains; ++i) a[i] = _mm256_set1_ps(1.0f + 1e-7f * static_cast<float>(i));
  const __m256 b = _mm256_set1_ps(0.999999f), c = _mm256_set1_ps(1e-7f);
  for (uint64_t it = 0; it < iters; ++it)
#pragma GCC unroll 12
    for (int i = 0; i < kNarrowChains; ++i) a[i] = _mm256_fmadd_ps(a[i], b, c);
  __m256 s = a[0];
  for (int i = 1; i < kNarrowChains; ++i) s = _mm256_add_ps(s, a[i]);
  float o[8];
  _mm256_storeu_ps(o, s);
  return o[0];
}
__attribute__((target("avx512f"))) double fma512(uint64_t iters, int) {
  __m512 a[kWideChains];
  for (int i = 0; i < kWideChains; ++i) a[i] = _mm512_set1_ps(1.0f + 1e-7f * static_cast<float>(i));
  const __m512 b = _mm512_set1_ps(0.999999f), c = _mm512_set1_ps(1e-7f);
  for (uint64_t it = 0; it < iters; ++it)
#pragma GCC unroll 24
    for (int i = 0; i < kWideChains; ++i) a[i] = _mm512_fmadd_ps(a[i], b, c);
  __m512 s = a[0];
  for (int i = 1; i < kWideChains; ++i) s = _mm512_add_ps(s, a[i]);
  return _mm512_reduce_add_ps(s);
}
__attribute__((target("avx512f,avx512bf16"))) double dpbf16(uint64_t iters, int) {
  __m512 a[kWideChains];
  for (int i = 0; i < kWideChains; ++i) a[i] = _mm512_setzero_ps();
  const __m512i b = _mm512_set1_epi32(0x3f803f80);  // bf16 pair (1, 1)
  const __m512i c = _mm512_set1_epi32(0x33d633d6);  // bf16 pair (1e-7, 1e-7)
  for (uint64_t it = 0; it < iters; ++it)
#pragma GCC unroll 24
    for (int i = 0; i < kWideChains; ++i) a[i] = _mm512_dpbf16_ps(a[i], (__m512bh)b, (__m512bh)c);
  __m512 s = a[0];
  for (int i = 1; i < kWideChains; ++i) s = _mm512_add_ps(s, a[i]);
  return _mm512_reduce_add_ps(s);
}
// Integer dot products: vpdpbusd (4 u8·s8 multiply-adds per int32 lane), AVX512-VNNI and AVX-VNNI, written as the
// GEMM tiles write them (asm: GCC 12 copies the accumulator around the intrinsic, x86_avx512.cpp dpbusd).
__attribute__((target("avx512f,avx512bw,avx512vnni"))) inline __m512i dp512(__m512i acc, __m512i a, __m512i b) {
  __asm__("vpdpbusd %2, %1, %0" : "+v"(acc) : "v"(a), "v"(b));
  return acc;
}
__attribute__((target("avx2,avxvnni"))) inline __m256i dp256(__m256i acc, __m256i a, __m256i b) {
  __asm__("%{vex%} vpdpbusd %2, %1, %0" : "+x"(acc) : "x"(a), "x"(b));
  return acc;
}
// 24 named accumulators: an array of them stays in memory around the asm statements (GCC 12 does not promote it).
#define LEWAM_CHAINS24(X) X(0) X(1) X(2) X(3) X(4) X(5) X(6) X(7) X(8) X(9) X(10) X(11) X(12) X(13) X(14) X(15) \
  X(16) X(17) X(18) X(19) X(20) X(21) X(22) X(23)
__attribute__((target("avx512f,avx512bw,avx512vnni"))) double dpbusd512(uint64_t iters, int) {
  static_assert(kWideChains == 24, "LEWAM_CHAINS24 names kWideChains accumulators");
#define LEWAM_DECL(i) __m512i a##i = _mm512_setzero_si512();
#define LEWAM_STEP(i) a##i = dp512(a##i, b, c);
#define LEWAM_SUM(i) s = _mm512_add_epi32(s, a##i);
  LEWAM_CHAINS24(LEWAM_DECL)
  const __m512i b = _mm512_set1_epi32(0x01010101), c = _mm512_set1_epi32(0x01ff01ff);
  for (uint64_t it = 0; it < iters; ++it) {
    LEWAM_CHAINS24(LEWAM_STEP)
  }
  __m512i s = _mm512_setzero_si512();
  LEWAM_CHAINS24(LEWAM_SUM)
#undef LEWAM_DECL
#undef LEWAM_STEP
#undef LEWAM_SUM
  return static_cast<double>(_mm512_reduce_add_epi32(s));
}
#undef LEWAM_CHAINS24
__attribute__((target("avx2,avxvnni"))) double dpbusd256(uint64_t iters, int) {
  __m256i a[kNarrowChains];
  for (int i = 0; i < kNarrowChains; ++i) a[i] = _mm256_setzero_si256();
  const __m256i b = _mm256_set1_epi32(0x01010101), c = _mm256_set1_epi32(0x01ff01ff);
  for (uint64_t it = 0; it < iters; ++it)
#pragma GCC unroll 12
    for (int i = 0; i < kNarrowChains; ++i) a[i] = dp256(a[i], b, c);
  __m256i s = a[0];
  for (int i = 1; i < kNarrowChains; ++i) s = _mm256_add_epi32(s, a[i]);
  alignas(32) int32_t v[8];
  _mm256_store_si256(reinterpret_cast<__m256i*>(v), s);
  return static_cast<double>(v[0]);
}
#if !defined(__clang__)
#pragma GCC diagnostic pop
#endif
#elif defined(__aarch64__)
double fmla128(uint64_t iters, int) {
  float32x4_t a[kWideChains];
  for (int i = 0; i < kWideChains; ++i) a[i] = vdupq_n_f32(1.0f + 1e-7f * static_cast<float>(i));
  const float32x4_t b = vdupq_n_f32(0.999999f), c = vdupq_n_f32(1e-7f);
  for (uint64_t it = 0; it < iters; ++it)
    for (int i = 0; i < kWideChains; ++i) a[i] = vfmaq_f32(c, a[i], b);
  float32x4_t s = a[0];
  for (int i = 1; i < kWideChains; ++i) s = vaddq_f32(s, a[i]);
  return vgetq_lane_f32(s, 0);
}
__attribute__((target("arch=armv8.2-a+bf16"))) double bfdot128(uint64_t iters, int) {
  float32x4_t a[kWideChains];
  for (int i = 0; i < kWideChains; ++i) a[i] = vdupq_n_f32(0.f);
  // Through volatiles: GCC 12 otherwise materialises the constants with an FP16 fmov, which FEAT_BF16 does not
  // imply (the assembler rejects it under this target).
  volatile uint16_t one = 0x3f80, tiny = 0x33d6;  // bf16 1.0 and 1e-7
  const bfloat16x8_t b = vreinterpretq_bf16_u16(vdupq_n_u16(one));
  const bfloat16x8_t c = vreinterpretq_bf16_u16(vdupq_n_u16(tiny));
  for (uint64_t it = 0; it < iters; ++it)
    for (int i = 0; i < kWideChains; ++i) a[i] = vbfdotq_f32(a[i], b, c);
  float32x4_t s = a[0];
  for (int i = 1; i < kWideChains; ++i) s = vaddq_f32(s, a[i]);
  return vgetq_lane_f32(s, 0);
}
// SDOT: 16 s8 multiply-adds per instruction; SMMLA: 32.
__attribute__((target("arch=armv8.2-a+dotprod"))) double sdot128(uint64_t iters, int) {
  int32x4_t a[kWideChains];
  for (int i = 0; i < kWideChains; ++i) a[i] = vdupq_n_s32(0);
  const int8x16_t b = vdupq_n_s8(1), c = vdupq_n_s8(-1);
  for (uint64_t it = 0; it < iters; ++it)
    for (int i = 0; i < kWideChains; ++i) a[i] = vdotq_s32(a[i], b, c);
  int32x4_t s = a[0];
  for (int i = 1; i < kWideChains; ++i) s = vaddq_s32(s, a[i]);
  return static_cast<double>(vgetq_lane_s32(s, 0));
}
__attribute__((target("arch=armv8.2-a+i8mm"))) double smmla128(uint64_t iters, int) {
  int32x4_t a[kWideChains];
  for (int i = 0; i < kWideChains; ++i) a[i] = vdupq_n_s32(0);
  const int8x16_t b = vdupq_n_s8(1), c = vdupq_n_s8(-1);
  for (uint64_t it = 0; it < iters; ++it)
    for (int i = 0; i < kWideChains; ++i) a[i] = vmmlaq_s32(a[i], b, c);
  int32x4_t s = a[0];
  for (int i = 1; i < kWideChains; ++i) s = vaddq_s32(s, a[i]);
  return static_cast<double>(vgetq_lane_s32(s, 0));
}
#endif

}  // namespace

double probe_peak_gflops(Isa isa, WType type, int threads, double seconds) {
  if (threads < 1) threads = 1;
  double (*body)(uint64_t, int) = nullptr;
  double flops_per_iter = 0;  // per thread per loop iteration (one instruction per chain)
#if defined(__x86_64__)
  if (isa == Isa::avx2) body = &fma256, flops_per_iter = kNarrowChains * 8 * 2.0;
  if (isa == Isa::avx512 || (isa == Isa::avx512_bf16 && type == WType::f32)) body = &fma512, flops_per_iter = kWideChains * 16 * 2.0;
  if (isa == Isa::avx512_bf16 && type == WType::bf16) body = &dpbf16, flops_per_iter = kWideChains * 16 * 4.0;
  if (type == WType::i8) {  // the instruction of the int8 path this ISA level runs (kernels.cpp i8_path)
    body = nullptr;
    const std::string p = i8_path_for(isa);
    if (p == "avx512vnni") body = &dpbusd512, flops_per_iter = kWideChains * 16 * 8.0;
    if (p == "avxvnni") body = &dpbusd256, flops_per_iter = kNarrowChains * 8 * 8.0;
  }
#elif defined(__aarch64__)
  if (isa == Isa::neon || (isa == Isa::neon_bf16 && type == WType::f32)) body = &fmla128, flops_per_iter = kWideChains * 4 * 2.0;
  if (isa == Isa::neon_bf16 && type == WType::bf16) body = &bfdot128, flops_per_iter = kWideChains * 4 * 4.0;
  if (type == WType::i8) {
    body = nullptr;
    const std::string p = i8_path_for(isa);
    if (p == "sdot") body = &sdot128, flops_per_iter = kWideChains * 16 * 2.0;
    if (p == "i8mm") body = &smmla128, flops_per_iter = kWideChains * 32 * 2.0;
  }
#endif
  (void)type;
  if (!body) return 0;
  double wall = 0;
  const double iters = run_threads(threads, seconds, 1 << 16, body, wall);
  return wall > 0 ? iters * flops_per_iter / wall * 1e-9 : 0;
}

double probe_read_gbs(size_t bytes, int threads, double seconds) {
  if (threads < 1) threads = 1;
  const size_t n = bytes / sizeof(uint64_t) / static_cast<size_t>(threads) * static_cast<size_t>(threads);
  std::vector<uint64_t> buf(n);
  for (size_t i = 0; i < n; ++i) buf[i] = i;  // touch every page
  const size_t per = n / static_cast<size_t>(threads);
  // One pass over this thread's share per call: eight independent sums so the loads, not an add chain, bound it.
  auto body = [&](uint64_t passes, int t) -> double {
    const uint64_t* p = buf.data() + static_cast<size_t>(t) * per;
    uint64_t s[8] = {};
    for (uint64_t pass = 0; pass < passes; ++pass)
      for (size_t i = 0; i + 8 <= per; i += 8)
        for (int l = 0; l < 8; ++l) s[l] += p[i + static_cast<size_t>(l)];
    return static_cast<double>(s[0] + s[1] + s[2] + s[3] + s[4] + s[5] + s[6] + s[7]);
  };
  double wall = 0;
  const double passes = run_threads(threads, seconds, 1, body, wall);
  return wall > 0 ? passes * static_cast<double>(per * sizeof(uint64_t)) / wall * 1e-9 : 0;
}

}  // namespace lewam::kernels
