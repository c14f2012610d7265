// The compute kernels of the GLES backend: GLSL ES sources (C++ raw string literals in gles_shaders.cpp, nothing is
// read at run time) and the constants the host shares with them (work group shapes, tile sizes, binding points,
// uniform slots). docs/gles.md describes each kernel.
//
// Every kernel reads its scalar parameters from `uniform uint u[16]` and `uniform float uf[4]` (one glUniform*v call
// each per dispatch); the slot of each parameter is the #define list at the top of its source.
#pragma once

#include <cstddef>
#include <cstdint>

namespace lewam::model::gles {

enum class Kernel : uint8_t {
  gemm_f32_m64,   // y = op(x·Wᵀ + b), f32 PANEL16 weights, 64×64 tiles
  gemm_f32_m16,   //   16×64 tiles (m ≤ 16)
  gemm_bf16_m64,  // bf16 PANEL16 weights (packed uint pairs), activations rounded to bf16 on load
  gemm_bf16_m16,
  layernorm,      // LN (+ affine) (+ AdaLN modulation), one work group per row
  fuse_accumulate,
  cond_embed,
  add_table,
  patchify,
  attn_scores,    // S = Q·Kᵀ per head (32×32 tiles)
  softmax,        // masked row softmax of S·scale
  attn_pv,        // O = P·V per head (32×32 tiles)
  qk_norm_rope,
  kv_write,
  axpy,
  guided_update,
  fill,
  count
};
constexpr size_t kKernelCount = static_cast<size_t>(Kernel::count);

struct KernelSource {
  const char* name;
  const char* defines;  // "#define ..." lines placed after the version line
  const char* body;
};
const KernelSource& kernel_source(Kernel k);
// Shared helpers (bf16 rounding, 1 + erf, linear work group index) placed before every body.
const char* kernel_common();

// ---- binding points ----
constexpr unsigned kBindAct = 0;     // activations (all logical buffers), read-write
constexpr unsigned kBindSrc = 1;     // GEMM weights; attention K / V source (activations or the K/V cache)
constexpr unsigned kBindParams = 2;  // the f32 row-major tensors of the weight file (biases, norms, tables)
constexpr unsigned kBindAux = 3;     // the K/V cache (kv_write) or the attention scores
constexpr unsigned kBindings = 4;
constexpr int kMaxBlocksPerKernel = 3;  // storage blocks one kernel uses (the GLES 3.1 minimum is 4)

// ---- work group shapes ----
constexpr unsigned kGemmTn = 64, kGemmTk = 16;  // GEMM: 16×16 threads, TM×64 output tile, K chunks of 16
constexpr unsigned kAttnTile = 32;              // attention GEMMs: 16×16 threads, 32×32 tiles
constexpr unsigned kRowThreads = 128;           // per-row reductions (norms, softmax, QK-norm)
constexpr unsigned kElemThreads = 256;          // element-wise kernels
constexpr size_t kMaxSharedBytes = (16 * 64 + 16 * 64) * 4;  // the GEMM tile, the largest footprint
constexpr uint32_t kNone = 0xffffffffu;          // "absent operand" in offset uniforms

}  // namespace lewam::model::gles
