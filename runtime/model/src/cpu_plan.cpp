#include "cpu_plan.h"

#include <algorithm>

#include "lewam/kernels/kernels.h"

namespace lewam::model {

namespace {
constexpr size_t kAlign = 64;

struct Planner {
  size_t cursor = 0;
  Slot take(size_t bytes) {
    Slot s;
    s.offset = cursor;
    s.bytes = bytes;
    cursor += (bytes + kAlign - 1) / kAlign * kAlign;
    return s;
  }
  Slot floats(size_t n) { return take(n * sizeof(float)); }
};
}  // namespace

CpuPlan cpu_plan(const ModelConfig& cfg, int threads, bool f32_attention, bool world_model) {
  const ModelDims d = ModelDims::of(cfg);
  const size_t Pe = d.Pe, E = d.E, Fe = d.Fe, D = d.D, I = d.I, F = d.F, Hd = d.Hd, P = d.P, H = d.H, A = d.A;
  const size_t depth = d.depth, steps = d.steps, Kpatch = d.Kpatch;

  CpuPlan L;
  Planner pl;
  // A bf16 or int8 model keeps its K/V (cache and encoder packs) in bf16 where the kernels multiply bf16 natively,
  // unless f32 attention is asked for. The widening paths run bf16 attention 1.5–2.3× slower than f32 (performance.md):
  // they keep f32.
  const bool low_precision = cfg.weight_dtype == WeightDtype::bf16 || cfg.weight_dtype == WeightDtype::int8;
  L.kv_type = low_precision && !f32_attention && kernels::multiplies_bf16(kernels::active_isa()) ? kernels::WType::bf16
                                                                                                 : kernels::WType::f32;
  // Lifetimes (buffer_phase): the encoder's, the prefill's and the Euler loop's working buffers share one region
  // (overlaid at the same offset); what lives across phases (fused, the modulation cache, the guidance, the K/V
  // cache, staging and scratch) gets its own slot.
  for (size_t b = 0; b < kBufCount; ++b)
    if (buffer_phase(static_cast<Buf>(b)) < 0) L.buf[b] = pl.floats(buffer_floats(cfg, static_cast<Buf>(b), world_model));
  const size_t shared_base = pl.cursor;
  size_t shared_end = shared_base;
  for (int ph = 0; ph < 3; ++ph) {
    pl.cursor = shared_base;
    for (size_t b = 0; b < kBufCount; ++b)
      if (buffer_phase(static_cast<Buf>(b)) == ph) L.buf[b] = pl.floats(buffer_floats(cfg, static_cast<Buf>(b), world_model));
    shared_end = std::max(shared_end, pl.cursor);
  }
  pl.cursor = shared_end;
  {
    const size_t dh = d.dh, cap = P + H + (world_model ? P : 0);
    L.kv_cap = cap;
    L.kv_k_floats = (kernels::k_pack_floats(cap, dh, L.kv_type) + 15) / 16 * 16;
    L.kv_head_floats = (L.kv_k_floats + kernels::v_pack_floats(cap, dh, L.kv_type) + 15) / 16 * 16;
    L.kv = pl.floats(depth * d.heads * L.kv_head_floats);
  }
  {
    const size_t m_max = std::max({Pe, P, H, steps + 1});
    const size_t a16_row = a16_stride(std::max({Kpatch, E, Fe, D, I, F, Hd, A}));
    const bool i8 = cfg.weight_dtype == WeightDtype::int8;
    // bf16 staging: every GEMM of a bf16 file; an int8 file's bf16 action ends (H rows) when they run in bf16
    const size_t a16_rows = cfg.weight_dtype == WeightDtype::bf16 ? m_max : i8 && L.kv_type == kernels::WType::bf16 ? H : 0;
    L.gemm_a16 = pl.take(a16_rows * a16_row * sizeof(uint16_t));
    L.h16 = (std::max({Fe, F, Hd}) + 1) / 2 * 2;
    L.gemm_h16 = pl.take(a16_rows * L.h16 * sizeof(uint16_t));
    L.gemm_a8 = pl.take(i8 ? m_max * kernels::i8_stride(std::max({E, Fe, D, I, F, Hd})) : 0);
    L.gemm_a8_scale = pl.take(i8 ? m_max * sizeof(float) : 0);
  }
  {
    const size_t dhe = d.dhe;
    const size_t row = std::max({E, D, I, Fe, F, Hd});
    auto r16 = [](size_t n) { return (n + 15) / 16 * 16; };
    L.ts_enc_k = 0;
    L.ts_enc_v = L.ts_enc_k + r16(kernels::k_pack_floats(Pe, dhe, L.kv_type));
    L.ts_scores = L.ts_enc_v + r16(kernels::v_pack_floats(Pe, dhe, L.kv_type));
    L.ts_row = L.ts_scores + r16(kernels::attention_scratch_floats(std::max(Pe, L.kv_cap), std::max(dhe, d.dh)));
    const size_t per_thread = (L.ts_row + r16(row)) * sizeof(float);
    L.thread_scratch_stride = (per_thread + kAlign - 1) / kAlign * kAlign;
    L.thread_scratch = pl.take(L.thread_scratch_stride * static_cast<size_t>(std::clamp(threads, 1, kMaxThreads)));
  }
  L.total_bytes = pl.cursor;
  return L;
}

}  // namespace lewam::model
