// The CPU backend's memory plan: where each logical buffer (backend.h Buf) and each CPU-only scratch buffer lives
// inside its one 64-byte-aligned arena. The plan is the CPU backend's alone: the weight file carries the logical
// model, and another backend plans its own memory. Buffers whose lifetimes do not overlap share memory: the encoder's,
// the prefill's and the Euler loop's working buffers are overlaid (cpu_plan.cpp says which live across phases).
#pragma once

#include <cstddef>

#include "lewam/format/model_config.h"
#include "lewam/kernels/kernels.h"
#include "backend.h"
#include "lewam/model/limits.h"

namespace lewam::model {

// One buffer: byte offset from the arena base and size in bytes (offsets are 64-byte aligned).
struct Slot {
  size_t offset = 0;
  size_t bytes = 0;
};

struct CpuPlan {
  Slot buf[kBufCount];   // every logical buffer (buffer_floats(cfg, b) floats)
  // vision + action K/V cache: per layer, per head, a K pack then a V pack (kernels.h layouts, capacity P+H tokens,
  // P+H+P with the world model, sizes in floats for either kv_type);
  // tokens 0..P-1 = vision (written once by the prefill), P.. = action tokens (every step); the world model's
  // future pass writes its k clean actions at P.. and its query grid right after them
  Slot kv;
  kernels::WType kv_type = kernels::WType::f32;  // of the cache and the encoder's packs (bf16 for a bf16 model)
  size_t kv_head_floats = 0;   // floats per (layer, head): k_pack + v_pack
  size_t kv_k_floats = 0;      // floats of the K pack inside it
  // GEMM operand staging (bf16 copy of the activation matrix for the bf16 kernels), u16 [Mmax][a16_stride(Kmax)].
  // A GEMM over k columns lays its operand out at row stride a16_stride(k), not at the widest k's: the rounding
  // passes zero each row from k to its stride, and at 5120 a 1280-column operand had 3840 zeros written per row.
  Slot gemm_a16;
  // the hidden layer of an MLP kept as the second GEMM's bf16 operand (bf16 files), u16 [Mmax][Hmax_even]
  Slot gemm_h16;
  size_t h16 = 0;              // its row stride (elements)
  // int8 files: the quantized operand of an i8 GEMM (kernels::quantize_rows), u8 [Mmax][i8_stride(k)] for a k-column
  // operand, and its per-row scales, f32 [Mmax]
  Slot gemm_a8, gemm_a8_scale;
  // per-thread scratch (one per pool thread): encoder K/V packs, attention scores, one row temporary
  Slot thread_scratch;
  size_t thread_scratch_stride = 0;  // bytes per thread
  size_t ts_enc_k = 0, ts_enc_v = 0, ts_scores = 0, ts_row = 0;  // float offsets inside one thread's scratch
  size_t kv_cap = 0;           // token slots of the cache
  size_t total_bytes = 0;
};

// The row stride (elements) of a k-column bf16 GEMM operand in gemm_a16: k rounded up to 32 (64-byte rows).
inline size_t a16_stride(size_t k) { return (k + 31) / 32 * 32; }

// f32_attention: keep a bf16 model's K/V and attention products in f32 (BackendOptions::f32_attention); they are
// f32 anyway unless the active kernels multiply bf16 natively (kernels::multiplies_bf16).
// world_model: BackendOptions::world_model (observed / future_out planned, K/V capacity P + H + P).
CpuPlan cpu_plan(const ModelConfig& cfg, int threads, bool f32_attention = false, bool world_model = false);

}  // namespace lewam::model
