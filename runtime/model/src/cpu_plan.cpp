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

CpuPlan cpu_plan(const ModelConfig& cfg, int threads) {
  const auto& e = cfg.encoder;
  const auto& p = cfg.predictor;
  const size_t S = e.image_size, ps = e.patch_size, ch = e.channels;
  const size_t grid = ps ? S / ps : 0;
  const size_t Pe = grid * grid, E = e.hidden, Fe = e.mlp;
  const size_t D = p.token_dim, I = static_cast<size_t>(p.heads) * p.dim_head, F = p.mlp, Hd = 4 * D;
  const size_t P = p.context_length, H = p.horizon, A = p.action_dim;
  const size_t depth = p.depth, steps = cfg.schedule.steps;
  const size_t Kpatch = ch * ps * ps;

  CpuPlan L;
  Planner pl;
  // Lifetimes: the encoder's buffers are dead once AdaFuse has written `fused`; the prefill's once the K/V cache
  // holds the vision keys; the Euler loop's are written only after the prefill. The three phases share one region
  // (overlaid at the same offset); what lives across phases (fused, the modulation cache, the guidance, the K/V
  // cache, staging and scratch) gets its own slot.
  auto phase_of = [](Buf b) -> int {
    switch (b) {
      case Buf::enc_input: case Buf::patches: case Buf::enc_h: case Buf::enc_a: case Buf::enc_qkv:
      case Buf::enc_mlp: case Buf::fuse_acc:
        return 0;
      case Buf::vis_x: case Buf::vis_n: case Buf::vis_qkv: case Buf::vis_attn: case Buf::vis_mlp:
        return 1;
      case Buf::act_x: case Buf::act_v: case Buf::act_h: case Buf::act_n: case Buf::act_qkv: case Buf::act_attn:
      case Buf::act_mlp:
        return 2;
      default:
        return -1;  // fused, cond, mod, guide_target, guide_weight
    }
  };
  for (size_t b = 0; b < kBufCount; ++b)
    if (phase_of(static_cast<Buf>(b)) < 0) L.buf[b] = pl.floats(buffer_floats(cfg, static_cast<Buf>(b)));
  const size_t shared_base = pl.cursor;
  size_t shared_end = shared_base;
  for (int ph = 0; ph < 3; ++ph) {
    pl.cursor = shared_base;
    for (size_t b = 0; b < kBufCount; ++b)
      if (phase_of(static_cast<Buf>(b)) == ph) L.buf[b] = pl.floats(buffer_floats(cfg, static_cast<Buf>(b)));
    shared_end = std::max(shared_end, pl.cursor);
  }
  pl.cursor = shared_end;
  {
    const size_t dh = p.dim_head, cap = P + H;
    L.kv_k_floats = kernels::k_pack_floats(cap, dh);
    L.kv_head_floats = (L.kv_k_floats + kernels::v_pack_floats(cap, dh) + 15) / 16 * 16;
    L.kv = pl.floats(depth * p.heads * L.kv_head_floats);
  }
  {
    const size_t m_max = std::max({Pe, P, H, steps + 1});
    size_t k_max = std::max({Kpatch, E, Fe, D, I, F, Hd, A});
    k_max = (k_max + 1) / 2 * 2;
    L.k16 = k_max;
    L.gemm_a16 = pl.take(cfg.weight_dtype == WeightDtype::bf16 ? m_max * k_max * sizeof(uint16_t) : 0);
  }
  {
    const size_t dhe = e.heads ? E / e.heads : 0;
    const size_t row = std::max({E, D, I, Fe, F, Hd});
    auto r16 = [](size_t n) { return (n + 15) / 16 * 16; };
    L.ts_enc_k = 0;
    L.ts_enc_v = L.ts_enc_k + r16(kernels::k_pack_floats(Pe, dhe));
    L.ts_scores = L.ts_enc_v + r16(kernels::v_pack_floats(Pe, dhe));
    L.ts_row = L.ts_scores + r16(kernels::attention_scratch_floats(std::max(Pe, P + H)));
    const size_t per_thread = (L.ts_row + r16(row)) * sizeof(float);
    L.thread_scratch_stride = (per_thread + kAlign - 1) / kAlign * kAlign;
    L.thread_scratch = pl.take(L.thread_scratch_stride * static_cast<size_t>(std::clamp(threads, 1, kMaxThreads)));
  }
  L.total_bytes = pl.cursor;
  return L;
}

}  // namespace lewam::model
