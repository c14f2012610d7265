// Implementation header of lewam_model (not installed; a Policy user needs only lewam/policy.h).
// The backend seam: the LeWAM graph (graph.cpp: preprocess → encoder + AdaFuse → vision_proj → prefill → Euler
// loop, guided or not) is written once against this interface; a backend executes its ops on its own memory.
//
// Shape of the interface (after ggml's backend interface and ExecuTorch's kernel registry, at the grain the model
// already has rather than per scalar op):
// - The graph names activations by *logical buffer* (Buf) and a float offset / row stride inside it (View). Each
//   buffer's logical size comes from the config (buffer_floats); where and how a backend stores it is its plan
//   (the CPU backend: one arena with offsets, per-thread scratch, a bf16 staging buffer; a GPU backend: SSBOs).
// - Weights are referenced by the TensorView of the weight file (stable for the file's life) plus a float offset
//   (a row of a table). A backend binds or uploads them once in its create(); ops never look them up by name.
// - Ops are enqueued in program order and may run asynchronously; download() and sync() are the only points where
//   the host observes results. Ops take no locks, allocate nothing and throw nothing; a backend that fails at run
//   time (a lost GPU context) reports it through sync()/download() returning false and failure() saying why.
// - The backend also owns the vision K/V cache (its layout is a backend choice: kv_write / cached_attention).
#pragma once

#include <cstddef>
#include <cstdint>
#include <memory>
#include <string>
#include <utility>

#include "lewam/format/model_config.h"
#include "lewam/format/weight_file.h"
#include "lewam/image_view.h"
#include "lewam/model/backend_kind.h"
#include "lewam/policy.h"
#include "lewam/status.h"

namespace lewam::model {

// Logical activation buffers (f32) of the graph. Sizes in floats: buffer_floats().
enum class Buf : uint8_t {
  enc_input,     // [3][S][S]        pixel values after clamp / normalise / resize
  patches,       // [Pe][3·ps·ps]    im2col of the patch embedding
  enc_h,         // [Pe][E]          encoder residual stream
  enc_a,         // [Pe][E]          LN output / attention output
  enc_qkv,       // [Pe][3E]
  enc_mlp,       // [Pe][Fe]
  fuse_acc,      // [Pe][E]          AdaFuse running sum (0 floats without fusion)
  fused,         // [Pe][E]          AdaFuse / plain-LN output
  vis_x,         // [P][D]           Z0, then the vision residual stream
  vis_n,         // [P][D]
  vis_qkv,       // [P][3I]
  vis_attn,      // [P][I]
  vis_mlp,       // [P][max(F, 4D)]  (also vision_proj's hidden)
  cond,          // [steps+1][D]     SiLU(time.emb[row] + task_embed[task])
  mod,           // [depth][steps+1][6D] cached adaLN modulations of the current task
  act_x,         // [H][A]           Euler state
  act_v,         // [H][A]           velocity
  act_h,         // [H][D]
  act_n,         // [H][D]
  act_qkv,       // [H][3I]
  act_attn,      // [H][I]
  act_mlp,       // [H][max(F, 4D)]
  guide_target,  // [H][A]           RTC: normalised target
  guide_weight,  // [H]              RTC: per-row weights
  observed,      // [Pe][E]          world model: the encoder's final LayerNorm output of the last infer()
  future_out,    // [P][E]           world model: next_feature_head's output (the predicted features)
  count
};
constexpr size_t kBufCount = static_cast<size_t>(Buf::count);
const char* buf_name(Buf b);
// world_model: the file carries the world-model head; without it observed and future_out have 0 floats.
size_t buffer_floats(const ModelConfig& cfg, Buf b, bool world_model = false);
// The graph's buffer lifetimes: 0 = the encoder's working buffers (dead once AdaFuse has written `fused`), 1 = the
// vision prefill's (dead once the K/V cache holds the vision keys), 2 = the Euler loop's (written only after the
// prefill); -1 = lives across phases (fused, cond, mod, the guidance, the world model's observed / future_out).
// Buffers of different phases 0..2 are never live together, so a backend may overlay them (the CPU backend does).
// The world model's future pass (after the Euler loop) runs its clean-action rows through every block in the act_*
// buffers first and its query grid in the vis_* buffers after that, so the overlay holds for it too.
int buffer_phase(Buf b);

// The model's sizes, derived once from a config (the graph, the backends' plans and buffer_floats use the same).
struct ModelDims {
  size_t S = 0, ps = 0, ch = 0, grid = 0, Pe = 0, E = 0, Fe = 0, He = 0, dhe = 0, Kpatch = 0;  // encoder
  size_t D = 0, heads = 0, dh = 0, I = 0, F = 0, Hd = 0, Fmax = 0;                               // predictor widths
  size_t P = 0, H = 0, A = 0, depth = 0, steps = 0;                                              // tokens, depth
  static ModelDims of(const ModelConfig& cfg);
};

// A row-major f32 matrix inside a logical buffer: element (r, c) at float offset + r·ld + c.
struct View {
  Buf buf = Buf::count;  // Buf::count = none (an absent optional operand)
  size_t offset = 0;
  size_t ld = 0;
  bool present() const { return buf != Buf::count; }
  View at(size_t floats) const { return View{buf, offset + floats, ld}; }
};

// A weight tensor of the file, from float `offset` on (null = absent).
struct TensorRef {
  const format::TensorView* t = nullptr;
  size_t offset = 0;
  bool present() const { return t != nullptr; }
};

// The parameters of one layernorm() call (see there): eps, the affine w / b and the AdaLN shift / scale rows, each
// optional. first (optional): a LayerNorm applied before this one, so the pair computes LN(LN_first(x)) (the
// predictor's modulated norm followed by its attention norm).
struct Norm {
  float eps = 0.0f;
  TensorRef w, b;
  View shift, scale;
  const Norm* first = nullptr;
};

enum class Epi : uint8_t {
  store,      // y = acc + bias
  gelu,       // y = GELU_erf(acc + bias)
  add,        // y += acc + bias             (residual)
  gated_add,  // y += gate[j] · (acc + bias) (gate broadcast over rows)
};

struct BackendOptions {
  int threads = 2;              // CPU: workers incl. the caller
  int first_cpu = -1;           // CPU: pin worker i to CPU first_cpu + i
  bool lock_memory = false;     // CPU: mlock the arena
  size_t min_parallel_work = size_t{1} << 18;  // CPU: regions with less work (≈ multiply-adds) run on the caller
  // CPU, bf16 and int8 models: keep K/V and the attention products in f32 (PolicyOptions::f32_attention). By
  // default their attention runs with bf16 operands and f32 accumulation on the paths that multiply bf16 natively
  // (avx512bf16, neonbf16); the widening paths keep f32, which is faster there. Where the attention is f32, an int8
  // file's bf16 action ends run in f32 as well.
  bool f32_attention = false;
  // The file carries the world-model head: plan observed / future_out and a K/V cache of P + H + P slots (vision,
  // actions, one query grid) instead of P + H.
  bool world_model = false;
};

class Backend {
 public:
  virtual ~Backend() = default;
  virtual const char* name() const noexcept = 0;  // e.g. "cpu (avx512bf16, 2 threads)" or the GL renderer
  virtual size_t memory_bytes() const noexcept = 0;  // activations + scratch + K/V cache of this backend's plan
  // True when every op has finished when it returns (the CPU). The graph then times AdaFuse layer by layer; an
  // asynchronous backend (a GPU queue) is synchronised only at stage ends, so it is not drained 32 times per encoder.
  virtual bool synchronous() const noexcept { return true; }
  // Why this backend runs instead of the one asked for (automatic's fallback to the CPU), or empty.
  const std::string& note() const noexcept { return note_; }
  void set_note(std::string n) { note_ = std::move(n); }

  // ---- stages ----
  // The graph announces each stage where it begins (lewam::Stage; step = the Euler step's index, -1 for the other
  // stages): the ops after it belong to that stage until the next announcement, and a preprocess announcement
  // begins an inference. A backend that times its work per stage on its own clock (GLES: GPU timer queries) uses
  // it; the default ignores it.
  virtual void begin_stage(Stage s, int step = -1) noexcept {
    (void)s;
    (void)step;
  }
  // The GPU time per stage of the work since the last preprocess announcement (Policy::gpu_stage_timings); waits
  // for the timing results. valid = false on a backend that does not measure it.
  virtual const GpuStageTimings& gpu_stage_timings() noexcept {
    static const GpuStageTimings none{};
    return none;
  }

  // ---- host transfers ----
  // dst/src hold rows × cols floats, row-major, contiguous.
  virtual void upload(View dst, const float* src, size_t rows, size_t cols) noexcept = 0;
  // Waits for every enqueued op; false (and failure() set) when the backend failed.
  virtual bool download(float* dst, View src, size_t rows, size_t cols) noexcept = 0;
  virtual bool sync() noexcept = 0;
  virtual std::string failure() const = 0;  // empty while healthy

  // ---- preprocessing ----
  // The three camera images (already checked: 4:3, within kMaxCamera*, stride ok) → the [3][S][S] encoder input:
  // triplet canvas (head on top, wrists below), clamp, (x − mean)/std with the bf16 round trips of the reference
  // for bf16 files, antialiased bilinear resize to S×S.
  virtual void preprocess(const ImageView& head, const ImageView& left, const ImageView& right,
                          View enc_input) noexcept = 0;
  // im2col: [3][S][S] → [Pe][3·ps·ps], patch flattened (c, ky, kx) like the conv weight.
  virtual void patchify(View img, View patches) noexcept = 0;

  // ---- dense ----
  // y[m][n] = op(x[m][k] · Wᵀ + b), W = the PANEL16 linear weight w (n × k), b = bias (or absent).
  virtual void linear(View x, size_t m, TensorRef w, TensorRef bias, Epi op, View gate, View y) noexcept = 0;
  // A two-layer MLP: hidden = GELU(x · W1ᵀ + b1) into h (m × n1), then y = op(hidden · W2ᵀ + b2) as linear().
  // h is the hidden layer's home; after the call its contents are unspecified (a backend may keep the hidden layer
  // in a faster form, e.g. the bf16 operand of the second GEMM, and never write h). The default is two linears.
  virtual void mlp(View x, size_t m, TensorRef w1, TensorRef b1, View h, TensorRef w2, TensorRef b2, Epi op,
                   View gate, View y) noexcept {
    linear(x, m, w1, b1, Epi::gelu, View{}, h);
    linear(h, m, w2, b2, op, gate, y);
  }
  // y[r][c] += t[r·n + c] for r < rows, c < n (position embedding).
  virtual void add_table(View y, size_t rows, size_t n, TensorRef t) noexcept = 0;
  // LayerNorm (biased variance) of rows × n, then ·w + b when given, then ·(1 + scale) + shift when given (scale /
  // shift rows broadcast over the rows). y may equal x.
  virtual void layernorm(View x, View y, size_t rows, size_t n, float eps, TensorRef w, TensorRef b, View shift,
                         View scale) noexcept = 0;
  // A LayerNorm whose output feeds a linear / an MLP: layernorm(x → y, rows m × n) and then linear(y, …) /
  // mlp(y, …); y holds the LayerNorm's output afterwards. A backend may hand the normalised rows to the GEMM in the
  // form it multiplies (the CPU with bf16 weights: rounded to bf16 in the LayerNorm's pass, which saves the GEMM's
  // own conversion pass over y). The defaults are the two calls.
  virtual void norm_linear(View x, View y, size_t m, size_t n, const Norm& norm, TensorRef w, TensorRef bias, Epi op,
                           View gate, View out) noexcept {
    norms(x, y, m, n, norm);
    linear(y, m, w, bias, op, gate, out);
  }
  virtual void norm_mlp(View x, View y, size_t m, size_t n, const Norm& norm, TensorRef w1, TensorRef b1, View h,
                        TensorRef w2, TensorRef b2, Epi op, View gate, View out) noexcept {
    norms(x, y, m, n, norm);
    mlp(y, m, w1, b1, h, w2, b2, op, gate, out);
  }
  // AdaFuse, one layer: acc[r] (= if first, else +=) LN_eps(feat[r]) ⊙ w  (plain LN, no affine).
  virtual void fuse_accumulate(View feat, View acc, size_t rows, size_t n, float eps, TensorRef w,
                               bool first) noexcept = 0;
  // cond[r][j] = SiLU(time[r·n + j] + task[j]) for r < rows.
  virtual void cond_embed(View cond, size_t rows, size_t n, TensorRef time, TensorRef task) noexcept = 0;

  // ---- attention ----
  // Encoder self-attention over T tokens, heads × dh, qkv = [T][3·heads·dh] (q | k | v), out = [T][heads·dh];
  // softmax(q·kᵀ·scale)·v, no mask.
  virtual void self_attention(View qkv, size_t T, size_t heads, size_t dh, float scale, View out) noexcept = 0;
  // Predictor: RMSNorm of q (weights qn) and k (weights kn) per token over heads·dh, then the 3-axis RoPE of both
  // with table rows [tok0, tok0 + T) (rope.cos / rope.sin, dh/2 columns; split dt, dhh, dw).
  virtual void qk_norm_rope(View qkv, size_t T, float eps, TensorRef qn, TensorRef kn, size_t tok0) noexcept = 0;
  // qk_norm_rope with the rotation of token r taken from row r of the tables cos / sin (dh/2 columns each, from
  // their offsets on) instead of the rope.cos / rope.sin rows: the world model's query grid (future.rope.*).
  virtual void qk_norm_rope_table(View qkv, size_t T, float eps, TensorRef qn, TensorRef kn, TensorRef cos,
                                  TensorRef sin) noexcept = 0;
  // Writes K and V of qkv's T tokens to cache slots [tok0, tok0 + T) of predictor layer `layer`.
  virtual void kv_write(size_t layer, View qkv, size_t T, size_t tok0) noexcept = 0;
  // qk_norm_rope, then kv_write of the same tokens. A backend may run both per token while the row is in cache (the
  // CPU: one fork-join instead of two, each thread packing the rows it normalised). The default is the two calls.
  virtual void qk_norm_rope_kv_write(size_t layer, View qkv, size_t T, float eps, TensorRef qn, TensorRef kn,
                                     size_t tok0) noexcept {
    qk_norm_rope(qkv, T, eps, qn, kn, tok0);
    kv_write(layer, qkv, T, tok0);
  }
  // Queries of qkv's T tokens (cache slots [tok0, tok0 + T)) against the cached keys [0, tok0 + T), scale
  // 1/sqrt(dim_head): with tok0 = 0 (the vision prefix) every query sees all T keys; with tok0 > 0 (the action
  // tokens) query i sees keys [0, tok0 + i] (all vision keys, causal over the actions).
  virtual void cached_attention(size_t layer, View qkv, size_t T, size_t tok0, View out) noexcept = 0;
  // Queries of qkv's T tokens (cache slots [tok0, tok0 + T)) against every cached key [0, tok0 + T), no causal mask
  // (the world model's query grid: Z0, the clean actions before it, and its own grid in both directions).
  virtual void cached_attention_full(size_t layer, View qkv, size_t T, size_t tok0, View out) noexcept = 0;
  // An attention followed by its output projection: self_attention / cached_attention into out, then
  // linear(out, T, w, bias, op, gate, y). out's contents are unspecified afterwards: a backend may hand the
  // attention's output to the GEMM in the form it multiplies and never write out (the CPU with bf16 weights: bf16
  // from the P·V epilogue, which saves the GEMM's conversion pass). The defaults are the two calls.
  virtual void self_attention_linear(View qkv, size_t T, size_t heads, size_t dh, float scale, View out, TensorRef w,
                                     TensorRef bias, Epi op, View gate, View y) noexcept {
    self_attention(qkv, T, heads, dh, scale, out);
    linear(out, T, w, bias, op, gate, y);
  }
  virtual void cached_attention_linear(size_t layer, View qkv, size_t T, size_t tok0, View out, TensorRef w,
                                       TensorRef bias, Epi op, View gate, View y) noexcept {
    cached_attention(layer, qkv, T, tok0, out);
    linear(out, T, w, bias, op, gate, y);
  }
  virtual void cached_attention_full_linear(size_t layer, View qkv, size_t T, size_t tok0, View out, TensorRef w,
                                            TensorRef bias, Epi op, View gate, View y) noexcept {
    cached_attention_full(layer, qkv, T, tok0, out);
    linear(out, T, w, bias, op, gate, y);
  }

  // ---- Euler ----
  // x += dt · v over n floats.
  virtual void axpy(View x, View v, size_t n, float dt) noexcept = 0;
  // RTC guided step over rows × cols: for rows with w[r] == 0 the plain update; else
  // x̂ = x − σ·v, v' = v − g·w[r]·(y − x̂), x += dt·v'.
  virtual void guided_update(View x, View v, View y, View w, size_t rows, size_t cols, float sigma, float g,
                             float dt) noexcept = 0;

 protected:
  // y = the Norm (its first, then itself) of x, as layernorm() calls.
  void norms(View x, View y, size_t m, size_t n, const Norm& norm) noexcept {
    if (norm.first) {
      const Norm& f = *norm.first;
      layernorm(x, y, m, n, f.eps, f.w, f.b, f.shift, f.scale);
      x = y;
    }
    layernorm(x, y, m, n, norm.eps, norm.w, norm.b, norm.shift, norm.scale);
  }

 private:
  std::string note_;
};

// Creates the backend `kind` resolves to for this file (automatic: GLES on a hardware GPU, else CPU). The graph
// has already checked every tensor it binds. The returned backend's plan covers every logical buffer.
Result<std::unique_ptr<Backend>> create_backend(BackendKind kind, const ModelConfig& cfg,
                                                const format::WeightFile& file, const BackendOptions& options);
Result<std::unique_ptr<Backend>> create_cpu_backend(const ModelConfig& cfg, const format::WeightFile& file,
                                                    const BackendOptions& options);

}  // namespace lewam::model
