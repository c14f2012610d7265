// CpuBackend: the graph's ops on the CPU kernels (runtime/kernels: AVX-512 / AVX-512-BF16 / AVX2 / NEON / portable,
// chosen at run time) and a fixed worker pool. Every parallel region is one ThreadPool::run with a static partition
// (results never depend on the thread count), except the few-row GEMMs, whose column split follows the threads'
// measured rates (balanced_gemm; results never depend on the split either); regions below
// PolicyOptions::min_parallel_work run on the caller.
// Memory: one 64-byte-aligned arena laid out by cpu_plan() (logical buffers, K/V cache, bf16 staging, per-thread
// scratch) plus the image preprocessor's buffers, all allocated in create(). Ops run synchronously: sync() has
// nothing to wait for and the CPU backend never fails at run time.
#include <sys/mman.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include "cpu_plan.h"
#include "lewam/kernels/kernels.h"
#include "lewam/kernels/pack.h"
#include "lewam/kernels/thread_pool.h"
#include "backend.h"
#include "lewam/image_view.h"
#include "preprocess.h"

namespace lewam::model {

namespace {

using kernels::ThreadPool;

static_assert(static_cast<int>(Epi::store) == static_cast<int>(kernels::Epi::store) &&
              static_cast<int>(Epi::gelu) == static_cast<int>(kernels::Epi::gelu) &&
              static_cast<int>(Epi::add) == static_cast<int>(kernels::Epi::add) &&
              static_cast<int>(Epi::gated_add) == static_cast<int>(kernels::Epi::gated_add),
              "model::Epi and kernels::Epi name the same epilogues in the same order");

class CpuBackend final : public Backend {
 public:
  CpuBackend(const ModelConfig& cfg, const BackendOptions& opt) : cfg_(cfg), pre_(cfg, opt.threads) {
    plan_ = cpu_plan(cfg, opt.threads, opt.f32_attention, opt.world_model);
    min_work_ = opt.min_parallel_work;
    bf16_ = cfg.weight_dtype == WeightDtype::bf16;
    i8_ = cfg.weight_dtype == WeightDtype::int8;
    dh_ = cfg.predictor.dim_head;
    heads_ = cfg.predictor.heads;
    I_ = heads_ * dh_;
    cap_ = plan_.kv_cap;
    name_ = std::string("cpu (") + kernels::isa_name(kernels::active_isa()) + ", " + std::to_string(opt.threads) +
            (opt.threads == 1 ? " thread" : " threads") +
            (bf16_ ? plan_.kv_type == kernels::WType::bf16 ? ", bf16 attention)" : ", f32 attention)"
             : i8_ ? std::string(", int8 ") + kernels::i8_path_name() +
                         (plan_.kv_type == kernels::WType::bf16 ? ", bf16 attention)" : ", f32 attention)")
                   : std::string(")"));
  }
  ~CpuBackend() override {
    pool_.reset();
    if (arena_) {
      if (locked_) munlock(arena_, plan_.total_bytes);
      std::free(arena_);
    }
  }

  Status allocate(const BackendOptions& opt) {
    const size_t bytes = (plan_.total_bytes + 63) / 64 * 64;
    arena_ = static_cast<uint8_t*>(std::aligned_alloc(64, bytes ? bytes : 64));
    if (!arena_)
      return Status::error("cannot allocate the CPU activation arena of " + std::to_string(plan_.total_bytes) +
                           " bytes");
    std::memset(arena_, 0, plan_.total_bytes);
    if (opt.lock_memory) locked_ = mlock(arena_, plan_.total_bytes) == 0;
    for (size_t b = 0; b < kBufCount; ++b) base_[b] = reinterpret_cast<float*>(arena_ + plan_.buf[b].offset);
    pool_ = std::make_unique<ThreadPool>(opt.threads, opt.first_cpu);
    return Status::ok();
  }

  const char* name() const noexcept override { return name_.c_str(); }
  size_t memory_bytes() const noexcept override { return plan_.total_bytes + pre_.memory_bytes(); }

  void upload(View dst, const float* src, size_t rows, size_t cols) noexcept override {
    for (size_t r = 0; r < rows; ++r) std::memcpy(p(dst) + r * dst.ld, src + r * cols, cols * sizeof(float));
  }
  bool download(float* dst, View src, size_t rows, size_t cols) noexcept override {
    for (size_t r = 0; r < rows; ++r) std::memcpy(dst + r * cols, p(src) + r * src.ld, cols * sizeof(float));
    return true;
  }
  bool sync() noexcept override { return true; }
  std::string failure() const override { return {}; }

  void preprocess(const ImageView& head, const ImageView& left, const ImageView& right, View out) noexcept override {
    pre_.run(head, left, right, p(out), pool_.get(), min_work_);
  }

  void patchify(View img_v, View patches_v) noexcept override {
    const size_t S = cfg_.encoder.image_size, ps = cfg_.encoder.patch_size, grid = S / ps, Pe = grid * grid;
    const size_t Kp = size_t{cfg_.encoder.channels} * ps * ps;
    const float* img = p(img_v);
    float* patches = p(patches_v);
    par(Pe * Kp, [&](int tid, int nt) {
      size_t p0, p1;
      ThreadPool::split(Pe, tid, nt, 1, p0, p1);
      for (size_t q = p0; q < p1; ++q) {
        const size_t py = q / grid, px = q % grid;
        float* dst = patches + q * patches_v.ld;
        for (size_t c = 0; c < 3; ++c)
          for (size_t ky = 0; ky < ps; ++ky)
            std::memcpy(dst + (c * ps + ky) * ps, img + c * S * S + (py * ps + ky) * S + px * ps,
                        ps * sizeof(float));
      }
    });
  }

  void linear(View xv, size_t m, TensorRef w, TensorRef bias, Epi op, View gate, View yv) noexcept override {
    run_linear(xv, nullptr, 0, m, w, bias, op, gate, yv, nullptr);
  }

  // bf16 files: the hidden layer goes from the first GEMM's epilogue straight into the second's bf16 operand
  // (gemm_h16), which saves the f32 store of the hidden layer, its conversion pass and one fork-join. h is written
  // only where the kernels convert after an f32 store (the widening paths), and never read back.
  void mlp(View xv, size_t m, TensorRef w1, TensorRef b1, View hv, TensorRef w2, TensorRef b2, Epi op, View gate,
           View yv) noexcept override {
    if (!runs_bf16(w1)) {
      Backend::mlp(xv, m, w1, b1, hv, w2, b2, op, gate, yv);
      return;
    }
    run_mlp(xv, nullptr, m, w1, b1, hv, w2, b2, op, gate, yv);
  }
  // bf16 files: each row is rounded to bf16 for the GEMM right after its LayerNorm, while it is in L1, instead of
  // in a separate pass (and fork-join) over y; the same rounding as that pass, so the results are bit-identical.
  void norm_linear(View xv, View yv, size_t m, size_t n, const Norm& norm, TensorRef w, TensorRef bias, Epi op,
                   View gate, View out) noexcept override {
    if (is_i8(w)) {  // each row quantized right after its LayerNorm, while it is in L1
      run_layernorm(xv, yv, m, n, norm, nullptr, true);
      run_linear_i8(yv, true, m, w, bias, op, gate, out);
      return;
    }
    if (!bf16_) {
      Backend::norm_linear(xv, yv, m, n, norm, w, bias, op, gate, out);
      return;
    }
    run_linear(yv, norm_to_bf16(xv, yv, m, n, norm), a16_stride(n), m, w, bias, op, gate, out, nullptr);
  }
  void norm_mlp(View xv, View yv, size_t m, size_t n, const Norm& norm, TensorRef w1, TensorRef b1, View hv,
                TensorRef w2, TensorRef b2, Epi op, View gate, View out) noexcept override {
    if (is_i8(w1)) {
      run_layernorm(xv, yv, m, n, norm, nullptr, true);
      run_linear_i8(yv, true, m, w1, b1, Epi::gelu, View{}, hv);
      run_linear(hv, nullptr, 0, m, w2, b2, op, gate, out, nullptr);
      return;
    }
    if (!runs_bf16(w1)) {
      Backend::norm_mlp(xv, yv, m, n, norm, w1, b1, hv, w2, b2, op, gate, out);
      return;
    }
    run_mlp(yv, norm_to_bf16(xv, yv, m, n, norm), m, w1, b1, hv, w2, b2, op, gate, out);
  }
  void add_table(View yv, size_t rows, size_t n, TensorRef t) noexcept override {
    float* y = p(yv);
    const float* tab = f32(t);
    const size_t ld = yv.ld;
    par(rows * n, [&](int tid, int nt) {
      size_t r0, r1;
      ThreadPool::split(rows, tid, nt, 1, r0, r1);
      for (size_t r = r0; r < r1; ++r)
        for (size_t j = 0; j < n; ++j) y[r * ld + j] += tab[r * n + j];
    });
  }

  void layernorm(View xv, View yv, size_t rows, size_t n, float eps, TensorRef w, TensorRef b, View shift,
                 View scale) noexcept override {
    run_layernorm(xv, yv, rows, n, Norm{eps, w, b, shift, scale}, nullptr);
  }

  void fuse_accumulate(View featv, View accv, size_t rows, size_t n, float eps, TensorRef w,
                       bool first) noexcept override {
    const float* feat = p(featv);
    const float* wl = f32(w);
    float* acc = p(accv);
    const size_t ldf = featv.ld, lda = accv.ld;
    par(rows * n * 10, [&](int tid, int nt) {
      size_t r0, r1;
      ThreadPool::split(rows, tid, nt, 1, r0, r1);
      float* row = scratch(tid) + plan_.ts_row;
      for (size_t r = r0; r < r1; ++r) {
        kernels::layernorm(feat + r * ldf, n, row, n, n, eps, nullptr, nullptr, nullptr, nullptr, 0, 1);
        float* ar = acc + r * lda;
        if (first)
          for (size_t j = 0; j < n; ++j) ar[j] = row[j] * wl[j];
        else
          for (size_t j = 0; j < n; ++j) ar[j] = ar[j] + row[j] * wl[j];
      }
    });
  }

  void cond_embed(View condv, size_t rows, size_t n, TensorRef time, TensorRef task) noexcept override {
    float* cond = p(condv);
    const float *te = f32(time), *tk = f32(task);
    for (size_t r = 0; r < rows; ++r) {
      float* c = cond + r * condv.ld;
      for (size_t j = 0; j < n; ++j) c[j] = te[r * n + j] + tk[j];
      kernels::silu(c, n);
    }
  }

  void self_attention(View qkvv, size_t T, size_t heads, size_t dh, float scale, View outv) noexcept override {
    run_self_attention(qkvv, T, heads, dh, scale, outv, nullptr);
  }
  // bf16 files: the attention's output goes to the projection's bf16 operand from the P·V epilogue.
  void self_attention_linear(View qkvv, size_t T, size_t heads, size_t dh, float scale, View outv, TensorRef w,
                             TensorRef bias, Epi op, View gate, View yv) noexcept override {
    if (!bf16_) {
      Backend::self_attention_linear(qkvv, T, heads, dh, scale, outv, w, bias, op, gate, yv);
      return;
    }
    uint16_t* a16 = reinterpret_cast<uint16_t*>(arena_ + plan_.gemm_a16.offset);
    run_self_attention(qkvv, T, heads, dh, scale, outv, a16);
    run_linear(outv, a16, a16_stride(heads * dh), T, w, bias, op, gate, yv, nullptr);
  }
  void cached_attention_linear(size_t layer, View qkvv, size_t T, size_t tok0, View outv, TensorRef w,
                               TensorRef bias, Epi op, View gate, View yv) noexcept override {
    if (!bf16_) {
      Backend::cached_attention_linear(layer, qkvv, T, tok0, outv, w, bias, op, gate, yv);
      return;
    }
    uint16_t* a16 = reinterpret_cast<uint16_t*>(arena_ + plan_.gemm_a16.offset);
    run_cached_attention(layer, qkvv, T, tok0, outv, a16);
    run_linear(outv, a16, a16_stride(I_), T, w, bias, op, gate, yv, nullptr);
  }
  // out16: also (or, see kernels::Attention, only) the output rounded to bf16, row stride a16_stride(heads · dh).
  void run_self_attention(View qkvv, size_t T, size_t heads, size_t dh, float scale, View outv,
                          uint16_t* out16) noexcept {
    const float* qkv = p(qkvv);
    float* out = p(outv);
    const size_t E = heads * dh, ldq = qkvv.ld, ldo = outv.ld;
    par_chunks(2 * T * T * E, heads, [&](int worker, int chunk, int) {
      float* ts = scratch(worker);
      float* kp = ts + plan_.ts_enc_k;
      float* vp = ts + plan_.ts_enc_v;
      const size_t hd = static_cast<size_t>(chunk);
      pack_kv(qkv + E, qkv + 2 * E, ldq, hd, dh, kp, vp, T, 0, T);
      const kernels::Attention at =
          attention_call(qkv, ldq, dh, kp, vp, T, T, 0, out, ldo, scale, out16, a16_stride(E));
      kernels::attention(at, hd, 0, T, ts + plan_.ts_scores);
    });
  }

  void qk_norm_rope(View qkvv, size_t T, float eps, TensorRef qn, TensorRef kn, size_t tok0) noexcept override {
    float* qkv = p(qkvv);
    par(T * I_ * 16, [&](int tid, int nt) {
      size_t r0, r1;
      ThreadPool::split(T, tid, nt, 1, r0, r1);
      norm_rope_rows(qkv, qkvv.ld, eps, f32(qn), f32(kn), rope_cos_ + tok0 * (dh_ / 2), rope_sin_ + tok0 * (dh_ / 2),
                     r0, r1);
    });
  }
  void qk_norm_rope_table(View qkvv, size_t T, float eps, TensorRef qn, TensorRef kn, TensorRef cos,
                          TensorRef sin) noexcept override {
    float* qkv = p(qkvv);
    par(T * I_ * 16, [&](int tid, int nt) {
      size_t r0, r1;
      ThreadPool::split(T, tid, nt, 1, r0, r1);
      norm_rope_rows(qkv, qkvv.ld, eps, f32(qn), f32(kn), f32(cos), f32(sin), r0, r1);
    });
  }
  // Each thread normalises and rotates its rows, then packs their K and V while they are in its cache: one fork-join
  // instead of two, and no row crosses to the other core between the passes. The rows split at multiples of 16 so
  // that each thread writes whole K panels (16 keys) and whole V token pairs; the result does not depend on the
  // split (each row's operations are the same). The packs are streamed (kernels::Stores): the cache slots were read
  // by both cores' attention in the step before.
  void qk_norm_rope_kv_write(size_t layer, View qkvv, size_t T, float eps, TensorRef qn, TensorRef kn,
                             size_t tok0) noexcept override {
    float* qkv = p(qkvv);
    const size_t ld = qkvv.ld;
    float* kv_layer = kv(layer);
    par(T * I_ * 18, [&](int tid, int nt) {
      size_t r0, r1;
      ThreadPool::split(T, tid, nt, 16, r0, r1);
      if (r0 >= r1) return;
      norm_rope_rows(qkv, ld, eps, f32(qn), f32(kn), rope_cos_ + tok0 * (dh_ / 2), rope_sin_ + tok0 * (dh_ / 2), r0,
                     r1);
      for (size_t hd = 0; hd < heads_; ++hd)
        cache_kv(kv_layer, qkv + r0 * ld, ld, hd, tok0 + r0, tok0 + r1);
      kernels::stream_fence();
    });
  }

  void kv_write(size_t layer, View qkvv, size_t T, size_t tok0) noexcept override {
    const float* qkv = p(qkvv);
    float* kv_layer = kv(layer);
    par_chunks(2 * T * I_, heads_, [&](int, int chunk, int) {
      cache_kv(kv_layer, qkv, qkvv.ld, static_cast<size_t>(chunk), tok0, tok0 + T);
      kernels::stream_fence();
    });
  }

  void cached_attention(size_t layer, View qkvv, size_t T, size_t tok0, View outv) noexcept override {
    run_cached_attention(layer, qkvv, T, tok0, outv, nullptr);
  }
  void cached_attention_full(size_t layer, View qkvv, size_t T, size_t tok0, View outv) noexcept override {
    run_cached_attention(layer, qkvv, T, tok0, outv, nullptr, false);
  }
  void cached_attention_full_linear(size_t layer, View qkvv, size_t T, size_t tok0, View outv, TensorRef w,
                                    TensorRef bias, Epi op, View gate, View yv) noexcept override {
    if (!bf16_) {
      Backend::cached_attention_full_linear(layer, qkvv, T, tok0, outv, w, bias, op, gate, yv);
      return;
    }
    uint16_t* a16 = reinterpret_cast<uint16_t*>(arena_ + plan_.gemm_a16.offset);
    run_cached_attention(layer, qkvv, T, tok0, outv, a16, false);
    run_linear(outv, a16, a16_stride(I_), T, w, bias, op, gate, yv, nullptr);
  }
  // causal: query i sees keys [0, tok0 + i] when tok0 > 0 (the action tokens); otherwise every key [0, tok0 + T).
  void run_cached_attention(size_t layer, View qkvv, size_t T, size_t tok0, View outv, uint16_t* out16,
                            bool causal = true) noexcept {
    const float* qkv = p(qkvv);
    float* out = p(outv);
    const size_t ldq = qkvv.ld, ldo = outv.ld;
    float* kv_layer = kv(layer);
    const float scale = 1.0f / std::sqrt(static_cast<float>(dh_));
    par_chunks(2 * T * (tok0 + T) * I_, heads_, [&](int worker, int chunk, int) {
      const size_t hd = static_cast<size_t>(chunk);
      const float* kp = kv_layer + hd * plan_.kv_head_floats;
      // causal base tok0: 0 for the vision prefix and the full variant (no mask)
      const kernels::Attention at =
          attention_call(qkv, ldq, dh_, kp, kp + plan_.kv_k_floats, cap_, tok0 + T, causal ? tok0 : 0, out, ldo, scale,
                         out16, a16_stride(I_));
      kernels::attention(at, hd, 0, T, scratch(worker) + plan_.ts_scores);
    });
  }

  void axpy(View xv, View vv, size_t n, float dt) noexcept override {
    float* x = p(xv);
    const float* v = p(vv);
    for (size_t i = 0; i < n; ++i) x[i] = x[i] + dt * v[i];
  }

  void guided_update(View xv, View vv, View yv, View wv, size_t rows, size_t cols, float sigma, float g,
                     float dt) noexcept override {
    const float *v = p(vv), *y = p(yv), *w = p(wv);
    float* xs = p(xv);
    for (size_t r = 0; r < rows; ++r) {
      float* xr = xs + r * xv.ld;
      const float* vr = v + r * vv.ld;
      if (w[r] == 0.0f) {
        for (size_t j = 0; j < cols; ++j) xr[j] = xr[j] + dt * vr[j];
        continue;
      }
      const float* yr = y + r * yv.ld;
      const float gw = g * w[r];
      for (size_t j = 0; j < cols; ++j) {
        const float xhat = xr[j] - sigma * vr[j];
        const float vg = vr[j] - gw * (yr[j] - xhat);
        xr[j] = xr[j] + dt * vg;
      }
    }
  }

  void set_rope(const float* cos_t, const float* sin_t) {
    rope_cos_ = cos_t;
    rope_sin_ = sin_t;
  }

 private:
  float* p(View v) const { return base_[static_cast<size_t>(v.buf)] + v.offset; }
  static const float* f32(TensorRef t) { return t.t ? t.t->f32() + t.offset : nullptr; }
  float* scratch(int tid) const {
    return reinterpret_cast<float*>(arena_ + plan_.thread_scratch.offset +
                                    static_cast<size_t>(tid) * plan_.thread_scratch_stride);
  }
  // The Norm (its first, then itself) of rows × n into y, row by row while the row is in L1; with y16, each row is
  // then rounded to bf16 into y16 (row stride a16_stride(n)) with streamed stores (kernels::Stores): the GEMM before
  // read y16 on both cores (an Euler step's 32-row norm: 15.7 → 13.2 µs, in-model timers).
  // With q8 (int8 files), each row is quantized into the i8 GEMM operand (gemm_a8, its scales) the same way.
  void run_layernorm(View xv, View yv, size_t rows, size_t n, const Norm& nm, uint16_t* y16, bool q8 = false) noexcept {
    struct Args {
      float eps;
      const float *w, *b, *shift, *scale;
    };
    auto args = [&](const Norm& a) {
      return Args{a.eps, f32(a.w), f32(a.b), a.shift.present() ? p(a.shift) : nullptr,
                  a.scale.present() ? p(a.scale) : nullptr};
    };
    const Args second = args(nm), first = nm.first ? args(*nm.first) : Args{};
    const float* x = p(xv);
    float* y = p(yv);
    const size_t ldx = xv.ld, ldy = yv.ld, k16 = a16_stride(n);
    const bool two = nm.first != nullptr;
    par(rows * n * (two ? 16 : 8), [&](int tid, int nt) {
      size_t r0, r1;
      ThreadPool::split(rows, tid, nt, 1, r0, r1);
      if (!y16 && !two && !q8) {
        kernels::layernorm(x, ldx, y, ldy, n, second.eps, second.w, second.b, second.shift, second.scale, r0, r1);
        return;
      }
      for (size_t r = r0; r < r1; ++r) {
        const float* xr = x;
        size_t ldr = ldx;
        if (two) {
          kernels::layernorm(x, ldx, y, ldy, n, first.eps, first.w, first.b, first.shift, first.scale, r, r + 1);
          xr = y;
          ldr = ldy;
        }
        kernels::layernorm(xr, ldr, y, ldy, n, second.eps, second.w, second.b, second.shift, second.scale, r, r + 1);
        if (y16) kernels::to_bf16_rows(y, ldy, n, y16, k16, r, r + 1, kernels::Stores::streamed);
        if (q8) kernels::quantize_rows(y, ldy, n, a8(), kernels::i8_stride(n), a8_scale(), r, r + 1);
      }
      if (y16) kernels::stream_fence();
    });
  }
  // The LayerNorm into y, its rows rounded to bf16 into the GEMM operand buffer, which is returned.
  const uint16_t* norm_to_bf16(View xv, View yv, size_t rows, size_t n, const Norm& nm) noexcept {
    uint16_t* a16 = reinterpret_cast<uint16_t*>(arena_ + plan_.gemm_a16.offset);
    run_layernorm(xv, yv, rows, n, nm, a16);
    return a16;
  }
  // mlp() for bf16 files, its input already in bf16 when x16_in is given (row stride a16_stride(k)).
  void run_mlp(View xv, const uint16_t* x16_in, size_t m, TensorRef w1, TensorRef b1, View hv, TensorRef w2,
               TensorRef b2, Epi op, View gate, View yv) noexcept {
    uint16_t* h16 = reinterpret_cast<uint16_t*>(arena_ + plan_.gemm_h16.offset);
    run_linear(xv, x16_in, a16_stride(w1.t->shape[1]), m, w1, b1, Epi::gelu, View{}, hv, h16);
    run_linear(hv, h16, plan_.h16, m, w2, b2, op, gate, yv, nullptr);
  }

  // y = op(x · Wᵀ + b). bf16 weights: the activations are rounded into gemm_a16 first, unless x16_in already holds
  // them (row stride ldx16_in); y16 (row stride plan_.h16): the result goes there as bf16 (Epilogue::y16).
  void run_linear(View xv, const uint16_t* x16_in, size_t ldx16_in, size_t m, TensorRef w, TensorRef bias, Epi op,
                  View gate, View yv, uint16_t* y16) noexcept {
    if (is_i8(w)) {
      run_linear_i8(xv, false, m, w, bias, op, gate, yv);
      return;
    }
    const size_t n = w.t->shape[0], k = w.t->shape[1];
    const std::vector<float>& copy = i8_ ? f32_copy_[static_cast<size_t>(w.t - tensors0_)] : no_copy_;
    const kernels::Panels panels =
        !copy.empty() ? kernels::weight_panels(copy.data(), kernels::WType::f32, n, k)
                      : kernels::weight_panels(w.t->data,
                                               w.t->dtype == format::DType::bf16 ? kernels::WType::bf16
                                                                                 : kernels::WType::f32,
                                               n, k);
    const float* x = p(xv);
    const uint16_t* x16 = x16_in;
    const size_t k16 = x16_in ? ldx16_in : a16_stride(k);
    if (panels.type == kernels::WType::bf16 && !x16_in) {
      uint16_t* a16 = reinterpret_cast<uint16_t*>(arena_ + plan_.gemm_a16.offset);
      const size_t ldx = xv.ld;
      par(m * k * 4, [&](int tid, int nt) {
        size_t r0, r1;
        ThreadPool::split(m, tid, nt, 1, r0, r1);
        kernels::to_bf16_rows(x, ldx, k, a16, k16, r0, r1);
      });
      x16 = a16;
    }
    kernels::Epilogue ep{static_cast<kernels::Epi>(op), f32(bias), gate.present() ? p(gate) : nullptr};
    ep.y16 = y16;
    ep.ldy16 = plan_.h16;
    float* y = p(yv);
    const size_t ldx = xv.ld, ldy = yv.ld;
    gemm_columns(m, n, k, [&](size_t c0, size_t c1) {
      kernels::gemm(x, ldx, x16, k16, m, panels, ep, y, ldy, c0, c1);
    });
  }

  // y = op(x · Wᵀ + b) for an i8 weight: x's rows quantized per row into gemm_a8 first (one parallel pass), unless
  // the producer already did (quantized: run_layernorm's q8), then the int8 GEMM.
  void run_linear_i8(View xv, bool quantized, size_t m, TensorRef w, TensorRef bias, Epi op, View gate,
                     View yv) noexcept {
    const size_t n = w.t->shape[0], k = w.t->shape[1], k8 = kernels::i8_stride(k);
    if (!quantized) {
      const float* x = p(xv);
      const size_t ldx = xv.ld;
      par(m * k * 2, [&](int tid, int nt) {
        size_t r0, r1;
        ThreadPool::split(m, tid, nt, 1, r0, r1);
        kernels::quantize_rows(x, ldx, k, a8(), k8, a8_scale(), r0, r1);
      });
    }
    kernels::Panels panels = kernels::weight_panels(w.t->data, kernels::WType::i8, n, k);
    const I8Aux& aux = i8_aux_[static_cast<size_t>(w.t - tensors0_)];
    panels.scale = aux.scale;
    panels.colsum = aux.colsum;
    const kernels::Epilogue ep{static_cast<kernels::Epi>(op), f32(bias), gate.present() ? p(gate) : nullptr};
    float* y = p(yv);
    const size_t ldy = yv.ld;
    const uint8_t* x8 = a8();
    const float* xs = a8_scale();
    gemm_columns(m, n, k, [&](size_t c0, size_t c1) {
      kernels::gemm_i8(x8, k8, xs, m, panels, ep, y, ldy, c0, c1);
    });
  }

  // gemm(c0, c1) over the output columns [0, n) of an m × n × k GEMM, split between the threads: few rows by the
  // threads' measured rates (balanced_gemm), more rows as pieces claimed as the threads finish.
  template <class G>
  void gemm_columns(size_t m, size_t n, size_t k, G gemm) {
    const size_t grain = n >= 64 ? 32 : 16, units = (n + grain - 1) / grain;
    const size_t threads = static_cast<size_t>(pool_->size());
    const size_t pieces = kernels::gemm_pieces(m, units, threads);
    if (pieces == threads && threads > 1 && m * n * k >= min_work_) {
      balanced_gemm(balance_for(n, k), units,
                    [&](size_t u0, size_t u1) { gemm(u0 * grain, std::min(n, u1 * grain)); });
      return;
    }
    par_chunks(m * n * k, pieces, [&](int, int chunk, int nt) {
      size_t c0, c1;
      ThreadPool::split(n, chunk, nt, grain, c0, c1);
      gemm(c0, c1);
    });
  }

 public:
  // int8 files: each i8 weight's scales (NAME_scale beside it) and column sums, indexed by its place in the file's
  // tensor list (a pointer difference in the hot path, no lookup by name).
  Status bind_int8(const format::WeightFile& file) {
    const auto& ts = file.tensors();
    tensors0_ = ts.data();
    i8_aux_.assign(ts.size(), I8Aux{});
    size_t cols = 0;
    for (const auto& t : ts)
      if (t.dtype == format::DType::i8) cols += t.shape[0];
    colsums_.assign(cols, 0);
    size_t at = 0;
    for (size_t i = 0; i < ts.size(); ++i) {
      const format::TensorView& t = ts[i];
      if (t.dtype != format::DType::i8) continue;
      const format::TensorView* s = file.find(t.name + "_scale");
      if (!s || s->dtype != format::DType::f32 || s->elements() != t.shape[0])
        return Status::error("int8 weight '" + t.name + "' has no f32 " + t.name + "_scale of " +
                             std::to_string(t.shape[0]) + " values");
      kernels::i8_column_sums(t.i8(), t.shape[0], t.shape[1], colsums_.data() + at);
      i8_aux_[i] = I8Aux{s->f32(), colsums_.data() + at};
      at += t.shape[0];
    }
    return bind_f32_copies(file);
  }

 private:
  // int8 files whose attention runs in f32 (PolicyOptions::f32_attention, or a path without native bf16
  // multiplies): their bf16 linears (the action ends) run in f32 too, on f32 copies of the bf16 weights made here,
  // so every part that is not int8 has one precision, the one the int8 exactness oracle computes.
  Status bind_f32_copies(const format::WeightFile& file) {
    const auto& ts = file.tensors();
    f32_copy_.assign(ts.size(), {});
    if (!i8_ || plan_.kv_type == kernels::WType::bf16) return Status::ok();
    std::vector<float> logical;
    for (size_t i = 0; i < ts.size(); ++i) {
      const format::TensorView& t = ts[i];
      if (t.dtype != format::DType::bf16 || t.layout != kernels::Layout::panel16 || t.ndim != 2) continue;
      const size_t n = t.shape[0], k = t.shape[1];
      logical.resize(n * k);
      const auto* src = static_cast<const uint16_t*>(t.data);
      for (size_t r = 0; r < n; ++r)
        for (size_t c = 0; c < k; ++c) logical[r * k + c] = kernels::packed_at_bf16(src, n, k, r, c);
      f32_copy_[i].resize(kernels::packed_bytes(n, k, 4) / sizeof(float));
      kernels::pack_panel16_f32(logical.data(), n, k, f32_copy_[i].data());
    }
    return Status::ok();
  }
  // The bf16 GEMM runs this weight (bf16 files; an int8 file's bf16 linears unless they have an f32 copy).
  bool runs_bf16(TensorRef w) const {
    if (bf16_) return true;
    return i8_ && w.t && w.t->dtype == format::DType::bf16 && f32_copy_[static_cast<size_t>(w.t - tensors0_)].empty();
  }
  struct I8Aux {
    const float* scale = nullptr;
    const int32_t* colsum = nullptr;
  };
  static bool is_i8(TensorRef w) { return w.t && w.t->dtype == format::DType::i8; }
  uint8_t* a8() const { return arena_ + plan_.gemm_a8.offset; }
  float* a8_scale() const { return reinterpret_cast<float*>(arena_ + plan_.gemm_a8_scale.offset); }

  // A few-row GEMM (kernels::gemm_pieces: one piece per thread) splits its columns once between the threads. An
  // even split left the thread that finished first waiting 3-5 % of every Euler-step GEMM in calm phases here and
  // 8-10 % while the host slowed one vCPU, nearly always the same thread. So each GEMM shape keeps its threads'
  // shares, smoothed toward their measured rates (units done per ns since the dispatch, so a late start counts
  // too). The split only moves whole units (the GEMM's grain: 32 columns, 16 below 64) between threads, so no
  // output depends on it. What is left, the threads' finish times 2-5 % apart, is noise that
  // changes from call to call; work stealing (a unit per call, the kernel prefetching past each call's columns)
  // shortened the waits but made the qkv, fc1 and fc2 GEMMs slower in every run, by up to 9 %: the calls alone
  // cost 0.5-4 % (performance.md, tried and not kept).
  struct Balance {
    size_t n = 0, k = 0;  // the shape (0: free slot)
    float share[kMaxThreads] = {};
  };
  Balance* balance_for(size_t n, size_t k) {
    for (Balance& b : balance_) {
      if (b.n == n && b.k == k) return &b;
      if (b.n == 0) {
        b.n = n;
        b.k = k;
        for (int t = 0; t < pool_->size(); ++t) b.share[t] = 1.0f / static_cast<float>(pool_->size());
        return &b;
      }
    }
    return nullptr;  // more shapes than slots: an even split
  }
  // fn(u0, u1) over units [u0, u1): thread t takes the t-th run of units by b's shares (even when b is null).
  template <class F>
  void balanced_gemm(Balance* b, size_t units, F fn) {
    using Clock = std::chrono::steady_clock;
    const int nt = pool_->size();
    size_t cut[kMaxThreads + 1];
    cut[0] = 0;
    float acc = 0;
    for (int t = 0; t < nt; ++t) {
      acc += b ? b->share[t] : 1.0f / static_cast<float>(nt);
      cut[t + 1] = t + 1 == nt ? units : std::min(units, static_cast<size_t>(acc * static_cast<float>(units) + 0.5f));
    }
    int64_t done_ns[kMaxThreads] = {};
    const auto t0 = Clock::now();
    par(~size_t{0}, [&](int tid, int) {
      if (cut[tid] < cut[tid + 1]) fn(cut[tid], cut[tid + 1]);
      done_ns[tid] = std::chrono::duration_cast<std::chrono::nanoseconds>(Clock::now() - t0).count();
    });
    if (!b) return;
    // rate = units per ns; a thread given no units keeps its share (it has no rate to measure)
    float rate[kMaxThreads], total = 0;
    for (int t = 0; t < nt; ++t) {
      const size_t u = cut[t + 1] - cut[t];
      rate[t] = u > 0 && done_ns[t] > 0 ? static_cast<float>(u) / static_cast<float>(done_ns[t]) : 0.0f;
      if (rate[t] == 0.0f) return;
      total += rate[t];
    }
    constexpr float kGain = 0.25f, kMin = 0.5f;  // smoothing; no thread below half its even share
    float sum = 0;
    for (int t = 0; t < nt; ++t) {
      const float even = 1.0f / static_cast<float>(nt);
      b->share[t] = std::max(kMin * even, b->share[t] + kGain * (rate[t] / total - b->share[t]));
      sum += b->share[t];
    }
    for (int t = 0; t < nt; ++t) b->share[t] /= sum;
  }

  // One head's kernels::attention arguments over this plan's packs (kv_type), the bf16 output (when out16 is set)
  // at row stride ld16 (that of the projection's operand).
  kernels::Attention attention_call(const float* q, size_t ldq, size_t dh, const float* kp, const float* vp,
                                    size_t cap, size_t tk, size_t causal_base, float* out, size_t ldo, float scale,
                                    uint16_t* out16, size_t ld16) const {
    kernels::Attention at;
    at.q = q;
    at.ldq = ldq;
    at.dh = dh;
    at.kv_type = plan_.kv_type;
    at.kpack = kp;
    at.vpack = vp;
    at.cap = cap;
    at.tk = tk;
    at.causal_base = causal_base;
    at.out = out;
    at.ldo = ldo;
    at.scale = scale;
    at.out16 = out16;
    at.ldo16 = ld16;
    return at;
  }
  // RMSNorm of q and k, then their RoPE, on rows [r0, r1) of a [T][q | k | v] matrix whose row r rotates by row r
  // of the tables rc / rs.
  void norm_rope_rows(float* qkv, size_t ld, float eps, const float* qw, const float* kw, const float* rc,
                      const float* rs, size_t r0, size_t r1) const noexcept {
    const auto& pc = cfg_.predictor;
    const size_t I = I_, half = dh_ / 2;
    kernels::rmsnorm(qkv, ld, qkv, ld, I, eps, qw, r0, r1);
    kernels::rmsnorm(qkv + I, ld, qkv + I, ld, I, eps, kw, r0, r1);
    kernels::rope(qkv, ld, heads_, dh_, rc, rs, half, pc.rope_dt, pc.rope_dh, pc.rope_dw, r0, r1);
    kernels::rope(qkv + I, ld, heads_, dh_, rc, rs, half, pc.rope_dt, pc.rope_dh, pc.rope_dw, r0, r1);
  }
  // K and V of tokens [t0, t1) of one head into its packs (f32 or bf16 per the plan's kv_type; the float* slots
  // hold either).
  void pack_kv(const float* k, const float* v, size_t ld, size_t head, size_t dh, float* kp, float* vp, size_t cap,
               size_t t0, size_t t1, kernels::Stores st = kernels::Stores::cached) const {
    if (plan_.kv_type == kernels::WType::bf16) {
      kernels::pack_k(k, ld, head, dh, reinterpret_cast<uint16_t*>(kp), t0, t1, st);
      kernels::pack_v(v, ld, head, dh, reinterpret_cast<uint16_t*>(vp), cap, t0, t1, st);
    } else {
      kernels::pack_k(k, ld, head, dh, kp, t0, t1);
      kernels::pack_v(v, ld, head, dh, vp, cap, t0, t1);
    }
  }
  // K and V of head hd, tokens [t0, t1), from [q | k | v] rows (the first is token t0) into that layer's cache, with
  // streamed stores (kernels::Stores; the caller fences): both cores' attention read the cache's lines.
  void cache_kv(float* kv_layer, const float* rows, size_t ld, size_t hd, size_t t0, size_t t1) const {
    float* kp = kv_layer + hd * plan_.kv_head_floats;
    pack_kv(rows + I_, rows + 2 * I_, ld, hd, dh_, kp, kp + plan_.kv_k_floats, cap_, t0, t1, kernels::Stores::streamed);
  }
  float* kv(size_t layer) const {
    return reinterpret_cast<float*>(arena_ + plan_.kv.offset) + layer * heads_ * plan_.kv_head_floats;
  }
  // Runs fn(tid, nthreads) on the pool, or inline on the caller when the work (≈ multiply-adds) is too small to
  // pay for a fork-join.
  template <class F>
  void par(size_t work, F fn) {
    if (work < min_work_ || pool_->size() == 1)
      fn(0, 1);
    else
      pool_->run(fn);
  }
  // The same job as `chunks` pieces claimed by the threads as they finish (fn(worker, chunk, chunks)): the
  // threads balance the load when there are more pieces than threads (per-head attention work).
  template <class F>
  void par_chunks(size_t work, size_t chunks, F fn) {
    const int n = static_cast<int>(chunks);
    if (work < min_work_ || pool_->size() == 1)
      for (int c = 0; c < n; ++c) fn(0, c, n);
    else
      pool_->run_chunks(fn, n);
  }

  ModelConfig cfg_;
  CpuPlan plan_{};
  CpuPreprocessor pre_;
  std::unique_ptr<ThreadPool> pool_;
  uint8_t* arena_ = nullptr;
  bool locked_ = false;
  float* base_[kBufCount] = {};
  size_t min_work_ = 0;
  bool bf16_ = false, i8_ = false;
  const format::TensorView* tensors0_ = nullptr;
  std::vector<I8Aux> i8_aux_;
  std::vector<int32_t> colsums_;
  std::vector<std::vector<float>> f32_copy_;  // per file tensor; empty = none (bind_f32_copies)
  const std::vector<float> no_copy_;
  size_t dh_ = 0, heads_ = 0, I_ = 0, cap_ = 0;
  Balance balance_[16];
  const float *rope_cos_ = nullptr, *rope_sin_ = nullptr;
  std::string name_;
};

}  // namespace

Result<std::unique_ptr<Backend>> create_cpu_backend(const ModelConfig& cfg, const format::WeightFile& file,
                                                    const BackendOptions& options) {
  using R = Result<std::unique_ptr<Backend>>;
  if (options.threads < 1 || options.threads > kMaxThreads)
    return R::failure("threads = " + std::to_string(options.threads) + ", expected 1.." +
                      std::to_string(kMaxThreads));
  const format::TensorView* rc = file.find("rope.cos");
  const format::TensorView* rs = file.find("rope.sin");
  if (!rc || !rs || rc->dtype != format::DType::f32 || rs->dtype != format::DType::f32)
    return R::failure("missing or mistyped tensors: rope.cos / rope.sin");
  auto b = std::make_unique<CpuBackend>(cfg, options);
  if (Status s = b->allocate(options); !s) return R(s);
  b->set_rope(rc->f32(), rs->f32());
  if (Status s = b->bind_int8(file); !s) return R(s);
  return R(std::unique_ptr<Backend>(std::move(b)));
}

}  // namespace lewam::model
