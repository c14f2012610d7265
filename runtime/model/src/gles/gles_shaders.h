// The compute kernels of the GLES backend: GLSL ES sources (C++ raw string literals in gles_shaders.cpp, nothing is
// read at run time) and the constants the host shares with them (work group shapes, tile sizes, binding points,
// uniform slots). docs/gles.md describes each kernel.
//
// Every kernel reads its scalar parameters from `uniform uint u[16]` and `uniform float uf[4]` (one glUniform*v call
// each per dispatch) through #defines by name; both the names' slots and the C++ struct a dispatch fills come from
// the kernel's one argument list (gles_kernel_args.h).
//
// A kernel's program is: the version line, its variant #defines, the shared preamble (kernel_preamble: precision,
// NONE, the binding points BIND_*, the helpers every kernel may use), its argument #defines (kernel_arg_defines),
// its body.
#pragma once

#include <cstddef>
#include <cstdint>
#include <string>

#include "gles_kernel_args.h"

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
  const char* defines;  // the variant's "#define ..." lines, placed after the version line
  ArgNamesFn args;      // its argument struct's names()
  const char* body;
};
const KernelSource& kernel_source(Kernel k);
// The preamble shared by every kernel (precision, NONE, BIND_*, bf16 rounding, 1 + erf, the linear work group
// index).
const char* kernel_preamble();
// The uniform arrays and one "#define NAME u[slot]" / "#define NAME uf[slot]" line per argument.
std::string kernel_arg_defines(const KernelArgNames& args);

// ---- binding points ----
// Macros so the shared preamble gets the same numbers (#define BIND_ACT … for the kernels' layout qualifiers).
#define LEWAM_GLES_BIND_ACT 0
#define LEWAM_GLES_BIND_SRC 1
#define LEWAM_GLES_BIND_PARAMS 2
#define LEWAM_GLES_BIND_AUX 3
#define LEWAM_GLES_STR2(x) #x
#define LEWAM_GLES_STR(x) LEWAM_GLES_STR2(x)
constexpr unsigned kBindAct = LEWAM_GLES_BIND_ACT;        // activations (all logical buffers), read-write
constexpr unsigned kBindSrc = LEWAM_GLES_BIND_SRC;        // GEMM weights; attention K / V (activations or K/V cache)
constexpr unsigned kBindParams = LEWAM_GLES_BIND_PARAMS;  // the f32 row-major tensors (biases, norms, tables)
constexpr unsigned kBindAux = LEWAM_GLES_BIND_AUX;        // the K/V cache (kv_write) or the attention scores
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
