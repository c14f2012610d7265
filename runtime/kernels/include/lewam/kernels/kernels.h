// The small kernel interface the model is written against. Every kernel works on a caller-chosen slice (rows or
// column panels) so the thread pool can partition statically; none allocates, throws or does I/O.
//
// Paths (kernels.cpp's dispatch table, chosen once at start-up: __builtin_cpu_supports on x86-64; NEON on aarch64,
// with BFDOT where getauxval(AT_HWCAP2) reports FEAT_BF16; set_isa() may force a lower one). Dispatched: gemm,
// gelu, softmax_rows, softmax_rows_bf16, to_bf16_rows, layernorm, rmsnorm, rope and the bf16 pack_k / pack_v:
//   gemm, f32 weights   AVX-512F (8×32 tiles) | AVX2+FMA (6×16) | NEON (4×16) | portable C++ tiles.
//   gemm, bf16 weights  vdpbf16ps on AVX512-BF16 (8×32, and 8×48 first where a range has an odd number of
//                       16-column panels; from 9 rows the row tiles over a panel pair prefetch the next pair,
//                       non-temporal, while they run), BFDOT on NEON with FEAT_BF16 (4×16); on AVX-512F, AVX2
//                       and plain NEON the bf16 pairs are widened to f32 for the f32 FMA (AVX2 from 16 rows: activations
//                       widened once per k block, 5×16 tile over L2-sized column blocks, the next block prefetched);
//                       portable C++ otherwise.
//                       The epilogue (bias, GELU, residual, gated residual) is vectorised in the AVX-512 and AVX2
//                       tiles, scalar on NEON and portable.
//   gelu, softmax_rows  AVX-512F and AVX2 code (the same exp / erf polynomials); NEON and portable run the C++ loops.
//   to_bf16_rows        vcvtne2ps2bf16 on AVX512-BF16 only; a scalar round-to-nearest-even loop on every other path.
//   softmax_rows_bf16   fused on AVX512-BF16; softmax_rows + to_bf16_rows elsewhere.
//   layernorm, rmsnorm, rope  AVX-512F code, bit-identical to the C++ loops every other path runs.
//   pack_k, pack_v      bf16 packs: AVX512-BF16 code (scatter / vpermw); every other pack is C++.
//   silu, f32 pack_k / pack_v: one C++ implementation for every path, vectorised only as far as the compiler
//                       does at the build's baseline ISA (SSE2 on x86-64 unless LEWAM_NATIVE).
//   attention           a driver over gemm (f32 or bf16 K/V panels), to_bf16_rows and softmax_rows, so it runs on
//                       their paths.
//   gemm_i8, quantize_rows  int8 (W8A8): vpdpbusd zmm (8×32 tiles) where an AVX-512 level has AVX512-VNNI, vpdpbusd
//                       ymm (AVX-VNNI, 6×16) at the AVX2 level, SDOT (4×16) at the NEON level, SMMLA (I8MM, 4×16 of
//                       2×2 blocks) at the NEON+BF16 level, portable C++ otherwise (i8_path_name); quantize_rows in
//                       AVX-512 where the VNNI-512 path runs, C++ elsewhere (bit-identical).
// Tests compare every path supported_isas() lists against scalar double-precision references (gemm_i8: against an
// exact integer reference, bit for bit with Epi::store)
// (lewam/kernels/reference.h: gemm, layernorm, rmsnorm, gelu, silu, softmax_rows, rope, attention); to_bf16_rows is
// checked against f32_to_bf16, and pack_k/pack_v through attention.
#pragma once

#include <cstddef>
#include <cstdint>

namespace lewam::kernels {

// x86-64 paths from least to most capable: portable < avx2 (AVX2+FMA) < avx512 (AVX-512F) < avx512_bf16.
// aarch64 paths: portable < neon (Advanced SIMD) < neon_bf16 (NEON plus FEAT_BF16's BFDOT, getauxval(AT_HWCAP2)).
enum class Isa : uint8_t { portable = 0, neon = 1, avx512 = 2, avx512_bf16 = 3, avx2 = 4, neon_bf16 = 5 };
Isa detected_isa();            // best the CPU supports
Isa active_isa();              // what the kernels use now
void set_isa(Isa isa);         // tests/bench: force a path (clamped to what the CPU supports); not thread-safe
const char* isa_name(Isa isa); // "portable", "neon", "neonbf16", "avx2", "avx512f", "avx512bf16"
// The ISA named name (isa_name's spelling; "avx512" is accepted for "avx512f"); false for an unknown name.
bool isa_from_name(const char* name, Isa& out);
// Every path this CPU can run, portable first, detected_isa() last (tests iterate them).
struct IsaList {
  Isa isa[6];
  int count = 0;
  const Isa* begin() const { return isa; }
  const Isa* end() const { return isa + count; }
};
IsaList supported_isas();
// True for the paths whose bf16 GEMM multiplies bf16 natively (vdpbf16ps, BFDOT); the others widen to f32.
bool multiplies_bf16(Isa isa);

enum class WType : uint8_t { f32 = 0, bf16 = 1, i8 = 2 };

// A PANEL16 matrix (pack.h) holding the logical [n][k] W of y = x·Wᵀ. panel_stride = elements between panels
// (kp·16 for packed weight files; any value ≥ k·16 for panels built at run time, e.g. attention K/V).
// i8 panels (gemm_i8) also carry their per-column scale (W ≈ q·scale[j]) and colsum[j] = Σ_k q[j][k], which the
// paths that multiply unsigned activations (x86 VNNI: q + 128) subtract ×128 from their sums.
struct Panels {
  const void* data = nullptr;
  WType type = WType::f32;
  size_t n = 0, k = 0;
  size_t panel_stride = 0;
  const float* scale = nullptr;
  const int32_t* colsum = nullptr;
};
Panels weight_panels(const void* data, WType type, size_t n, size_t k);
// colsum[j] = Σ_k q[j][k] of an i8 PANEL16 matrix (n columns): what Panels::colsum holds.
void i8_column_sums(const int8_t* packed, size_t n, size_t k, int32_t* colsum);

enum class Epi : uint8_t {
  store,      // y = acc + bias
  gelu,       // y = GELU_erf(acc + bias)
  add,        // y += acc + bias             (residual)
  gated_add,  // y += gate[j] · (acc + bias) (AdaLN gated residual; gate broadcast over rows)
};
struct Epilogue {
  Epi op = Epi::store;
  const float* bias = nullptr;  // [n] or null
  const float* gate = nullptr;  // [n], gated_add only
  // store / gelu only: when set, the result goes to y16 rounded to bf16 as to_bf16_rows rounds (row stride ldy16,
  // even; the pad column of an odd n is zeroed), ready to be the next bf16 GEMM's x16. On AVX512-BF16 the tile
  // writes it and y is not touched; every other path writes y as usual and then converts its columns.
  uint16_t* y16 = nullptr;
  size_t ldy16 = 0;
};

// Rows [0, m), output columns [n0, n1) (n0 a multiple of 16, n1 ≤ w.n). acc[i][j] = Σ_k x[i][k]·W[j][k].
// f32 panels read x (row stride ldx floats). bf16 panels read x16: the activations rounded to bf16 (to_bf16_rows),
// row stride ldx16 elements (even, zero-padded past k); products are accumulated in f32.
void gemm(const float* x, size_t ldx, const uint16_t* x16, size_t ldx16, size_t m, const Panels& w,
          const Epilogue& ep, float* y, size_t ldy, size_t n0, size_t n1);

// How many column pieces (ThreadPool::run_chunks, ThreadPool::split of `units` grains) a GEMM of m rows goes out
// as on `threads` threads. From 64 rows up to 4 per thread, claimed as the threads finish, so a core that the OS
// or the hypervisor slows down costs one piece, not half the GEMM. Fewer rows (the Euler steps' 32) keep one
// contiguous range per thread: their weight-panel prefetch runs ahead within a range only.
inline size_t gemm_pieces(size_t m, size_t units, size_t threads) {
  return m >= 64 ? (units < 4 * threads ? units : 4 * threads) : threads;
}

// How a kernel writes its output. streamed: non-temporal stores for whole 64-byte-aligned lines on the AVX512-BF16
// paths (the rest of the output, and every other path, as cached). For output whose lines another core has just
// read: a plain store to such a line waits for that copy's invalidation (7 GB/s from one core to the other measured
// here, against 26 GB/s to read lines the other core modified), a streamed store does not; the data goes to memory
// and its next reader fetches it from there. Streamed stores are weakly ordered: the writing thread calls
// stream_fence() after its last one, before any other thread may read the output (one fence per batch of calls:
// a fence waits for the stores to drain, about 0.1 µs each, so the kernels do not fence per call).
enum class Stores { cached, streamed };
void stream_fence();

// ---- int8 (W8A8: symmetric per-channel int8 weights, symmetric per-row dynamic int8 activations) ----
// An i8 GEMM's operand: row i holds q[i][0..k) in [-127, 127] with x[i] ≈ q[i]·scale[i] (scale = amax / 127,
// q = round_half_even(x · 127 / amax), format::i8_scale / i8_factor), stored in the form the active path multiplies:
// q + 128 (u8) on the x86 VNNI paths (vpdpbusd multiplies unsigned by signed), q (s8) on SDOT, I8MM and portable.
// Row stride i8_stride(k) bytes at least; bytes from k to round_up(k, 4) hold q = 0.
inline size_t i8_stride(size_t k) { return (k + 63) / 64 * 64; }
// Quantizes rows [r0, r1) of x (k columns) into x8 (row stride ldx8) and their scales into scale[r].
void quantize_rows(const float* x, size_t ldx, size_t k, uint8_t* x8, size_t ldx8, float* scale, size_t r0,
                   size_t r1, Stores st = Stores::cached);
// Rows [0, m), output columns [n0, n1) (n0 a multiple of 16) of op(x·Wᵀ + b) for i8 panels w (w.scale and w.colsum
// set): acc = Σ_k q_x[i][k]·q_w[j][k] in int32 over the whole k (exact), then
// v = float(acc) · (xscale[i] · w.scale[j]) + bias[j] (a product, then a sum: no fused multiply-add, so every path
// and the fake-quant oracle round alike), then the epilogue's op. ep.y16 must be null.
void gemm_i8(const uint8_t* x8, size_t ldx8, const float* xscale, size_t m, const Panels& w, const Epilogue& ep,
             float* y, size_t ldy, size_t n0, size_t n1);
// Which int8 path the active ISA runs: "avx512vnni", "avxvnni", "sdot", "i8mm" or "portable"; i8_path_for: the
// path an ISA level runs on this CPU (set_isa(isa) would give it).
const char* i8_path_name();
const char* i8_path_for(Isa isa);

// x16[i][0..k) = bf16(x[i][0..k)), x16[i][k..ldx16) = 0, rows [r0, r1).
void to_bf16_rows(const float* x, size_t ldx, size_t k, uint16_t* x16, size_t ldx16, size_t r0, size_t r1,
                  Stores st = Stores::cached);

// LayerNorm over n channels for rows [r0, r1) (biased variance). Then, when given, ·w + b (affine), then the AdaLN
// modulation ·(1 + scale) + shift (scale/shift broadcast over rows). y may equal x.
void layernorm(const float* x, size_t ldx, float* y, size_t ldy, size_t n, float eps, const float* w,
               const float* b, const float* shift, const float* scale, size_t r0, size_t r1);

// RMSNorm: y = x / sqrt(mean(x²) + eps) · w, rows [r0, r1). y may equal x.
void rmsnorm(const float* x, size_t ldx, float* y, size_t ldy, size_t n, float eps, const float* w, size_t r0,
             size_t r1);

// In place over [0, n): exact-erf GELU, SiLU.
void gelu(float* x, size_t n);
void silu(float* x, size_t n);

// Row softmax of s·scale over the first valid[i] columns; columns [valid, n) are set to 0. valid_base/valid_step:
// row i uses min(n, valid_base + i·valid_step) (valid_step 0 = every row uses valid_base).
void softmax_rows(float* s, size_t lds, size_t rows, size_t n, float scale, size_t valid_base, size_t valid_step);

// softmax_rows, with the probabilities rounded to bf16 into p16 (row stride ld16 ≥ n, even; zero past the valid
// columns and up to ld16), exactly as to_bf16_rows of softmax_rows' output; s is left as scratch. AVX512-BF16 does
// it in the normalising pass, every other path as those two calls.
void softmax_rows_bf16(float* s, size_t lds, size_t rows, size_t n, float scale, size_t valid_base,
                       size_t valid_step, uint16_t* p16, size_t ld16);

// 3D RoPE (rotate-half inside each t/h/w chunk) on rows [r0, r1) of x ([rows][heads·dh], row stride ldx).
// cos/sin tables have one row per token (stride ldt floats): columns = pairs of the t chunk (dt/2), then h, then w.
// Row i of x uses table row i.
void rope(float* x, size_t ldx, size_t heads, size_t dh, const float* cos_t, const float* sin_t, size_t ldt,
          size_t dt, size_t dhh, size_t dw, size_t r0, size_t r1);

// ---- attention on panel-packed K/V ----
// The packs are gemm weight panels (PANEL16, pack.h), in f32 or bf16:
// K of one head: ceil(cap/16) panels holding [dh][16] (f32) or [ceil(dh/2)][16][2] (bf16 pairs of channels): key t
//   at panel t/16, lane t%16 (the logical [cap][dh] matrix).
// V of one head: ceil(dh/16) panels holding [cap][16] (f32) or [ceil(cap/2)][16][2] (bf16 pairs of tokens): value
//   row t, channel c at panel c/16, lane c%16 (the logical [dh][cap] matrix).
// Sizes are in floats for either type (a bf16 pack takes half, rounded up), so one float arena holds both.
size_t k_pack_floats(size_t cap, size_t dh, WType type = WType::f32);
size_t v_pack_floats(size_t cap, size_t dh, WType type = WType::f32);
// Write keys/values of tokens [t0, t1) (source rows start at token t0, stride ld) of head `head` into the packs.
// The bf16 versions round to nearest even as to_bf16_rows does (vcvtne2ps2bf16 on AVX512-BF16, f32_to_bf16
// elsewhere) and zero the pad channel of an odd dh; a V pack's pad token (odd cap) is never written.
void pack_k(const float* k, size_t ld, size_t head, size_t dh, float* kpack, size_t t0, size_t t1);
void pack_v(const float* v, size_t ld, size_t head, size_t dh, float* vpack, size_t cap, size_t t0, size_t t1);
void pack_k(const float* k, size_t ld, size_t head, size_t dh, uint16_t* kpack, size_t t0, size_t t1,
            Stores st = Stores::cached);
void pack_v(const float* v, size_t ld, size_t head, size_t dh, uint16_t* vpack, size_t cap, size_t t0, size_t t1,
            Stores st = Stores::cached);

struct Attention {
  const float* q = nullptr;   // [tq][heads·dh], row stride ldq
  size_t ldq = 0;
  size_t dh = 0;
  // This head's K and V packs, float* for f32, uint16_t* for bf16. With bf16 packs the queries and the softmax
  // probabilities are rounded to bf16 too and both products run on the bf16 GEMM (f32 accumulation): the
  // precision of a bf16 model's linears, at half the K/V bytes.
  WType kv_type = WType::f32;
  const void* kpack = nullptr;
  const void* vpack = nullptr;
  size_t cap = 0;                 // token capacity of the packs
  size_t tk = 0;                  // keys in use
  size_t causal_base = 0;         // 0: every query sees all tk keys; else query i sees keys [0, causal_base + i]
  float* out = nullptr;           // [tq][heads·dh], row stride ldo
  size_t ldo = 0;
  float scale = 1.f;
  // When set, the output also goes to out16 ([tq][heads·dh], row stride ldo16) rounded to bf16 as to_bf16_rows
  // rounds, ready to be the output projection's x16 (this head's dh columns only). On AVX512-BF16 with bf16 packs
  // and an even dh only out16 is written (out is left as it was); otherwise out, then its bf16 rounding.
  uint16_t* out16 = nullptr;
  size_t ldo16 = 0;
};
// Scratch floats one call needs (kAttnRows query rows at a time: the scores, and for bf16 packs the bf16 queries
// and probabilities).
constexpr size_t kAttnRows = 32;
size_t attention_scratch_floats(size_t tk, size_t dh);
// Queries [q0, q1) of head `head` (column offset head·dh in q and out).
void attention(const Attention& a, size_t head, size_t q0, size_t q1, float* scratch);

}  // namespace lewam::kernels
