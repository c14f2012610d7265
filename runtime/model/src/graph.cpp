// The LeWAM graph (docs/model.md §3–§9), written once against the Backend interface (src/backend.h): the Policy.
//
// Stage order inside infer(): preprocess (triplet canvas → clamp/normalise → encoder resize) → patchify → I-JEPA
// encoder (AdaFuse accumulated layer by layer) → vision_proj → prefill (vision K/V cache per layer) → Euler steps
// over the action tokens only (RTC-guided or plain) → de-normalisation on the host. The graph binds every tensor by
// name once in create() and never allocates in infer(); the backend owns memory and execution.
#include "lewam/policy.h"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <numbers>
#include <string>
#include <vector>

#include "lewam/format/weight_file.h"
#include "lewam/kernels/pack.h"
#include "backend.h"
#include "lewam/model/graph.h"
#include "lewam/model/limits.h"
#include "noise.h"

namespace lewam {

const char* to_string(InferStatus s) {
  switch (s) {
    case InferStatus::ok: return "ok";
    case InferStatus::bad_image: return "bad_image (null data, not 4:3, too small/large, or stride too short)";
    case InferStatus::bad_task: return "bad_task (task id outside [0, num_tasks))";
    case InferStatus::non_finite: return "non_finite (the action chunk contains NaN/Inf)";
    case InferStatus::bad_guidance:
      return "bad_guidance (ChunkGuidance: null target with target_rows > 0, target_rows outside [0, horizon], "
             "delay < 0, execution_horizon < delay, or a non-finite target / negative or non-finite "
             "max_guidance_weight)";
    case InferStatus::backend_failed: return "backend_failed (the backend failed at run time; see backend_failure())";
    case InferStatus::no_world_model:
      return "no_world_model (the weight file has no future-feature head, or no infer() has succeeded yet)";
    case InferStatus::bad_offset: return "bad_offset (future offset outside [1, horizon], or a null output)";
  }
  return "unknown";
}

const char* to_string(EulerPart p) noexcept {
  switch (p) {
    case EulerPart::action_in: return "action_in";
    case EulerPart::norm_qkv: return "norm_qkv";
    case EulerPart::qk_norm_kv: return "qk_norm_kv";
    case EulerPart::attention_out: return "attention_out";
    case EulerPart::norm_ffn: return "norm_ffn";
    case EulerPart::action_out: return "action_out";
  }
  return "unknown";
}

const char* to_string(EncoderPart p) noexcept {
  switch (p) {
    case EncoderPart::patch_embed: return "patch_embed";
    case EncoderPart::norm_qkv: return "norm_qkv";
    case EncoderPart::attention_out: return "attention_out";
    case EncoderPart::norm_mlp: return "norm_mlp";
    case EncoderPart::final_norm: return "final_norm";
  }
  return "unknown";
}

const char* to_string(Stage s) noexcept {
  switch (s) {
    case Stage::preprocess: return "preprocess";
    case Stage::encoder: return "encoder";
    case Stage::adafuse: return "adafuse";
    case Stage::vision_proj: return "vision_proj";
    case Stage::conditioning: return "conditioning";
    case Stage::prefill: return "prefill";
    case Stage::steps: return "steps";
    case Stage::future: return "future";
  }
  return "unknown";
}

namespace {

using model::Buf;
using model::Epi;
using model::TensorRef;
using model::Norm;
using model::View;
using Clock = std::chrono::steady_clock;

int64_t ns_since(Clock::time_point t0) {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(Clock::now() - t0).count();
}

// Adds the time since the last mark to ns[part] at each end(part), one clock read per part; does nothing without ns
// (an asynchronous backend, whose calls return before their work is done).
class PartTimer {
 public:
  explicit PartTimer(int64_t* ns) : ns_(ns), t_(ns ? Clock::now() : Clock::time_point{}) {}
  void restart() {
    if (ns_) t_ = Clock::now();
  }
  template <class Part>
  void end(Part part) {
    if (!ns_) return;
    const Clock::time_point now = Clock::now();
    ns_[static_cast<size_t>(part)] += std::chrono::duration_cast<std::chrono::nanoseconds>(now - t_).count();
    t_ = now;
  }

 private:
  int64_t* ns_;
  Clock::time_point t_;
};

// ---- Real-Time Chunking guidance (Black, Galliker, Levine 2025, arXiv 2506.07339, §4; identity-Jacobian variant) ----

// A structurally valid ChunkGuidance for a horizon × action_dim model: delay >= 0, execution_horizon >= delay,
// target_rows in [0, horizon], a finite cap >= 0; with target_rows > 0 also a non-null target whose valid rows are
// finite. Only rows [0, target_rows) of the target are ever read.
bool guidance_valid(const ChunkGuidance& g, size_t H, size_t A) {
  if (g.target_rows < 0 || static_cast<size_t>(g.target_rows) > H) return false;
  if (g.delay < 0 || g.execution_horizon < g.delay) return false;
  if (!std::isfinite(g.max_guidance_weight) || g.max_guidance_weight < 0.0f) return false;
  if (g.target_rows == 0) return true;
  if (!g.target) return false;
  const size_t n = static_cast<size_t>(g.target_rows) * A;
  for (size_t i = 0; i < n; ++i)
    if (!std::isfinite(g.target[i])) return false;
  return true;
}

// The paper's soft mask (eq. 5), written with LeWAM's s = end of the guided overlap (the paper's H − s):
//   W_k = 1                                   for k < d
//   W_k = c_k · (e^{c_k} − 1) / (e − 1),       c_k = (s − k) / (s − d + 1),   for d <= k < s
//   W_k = 0                                   for k >= s,
// and 0 past the rows the caller supplied (k >= target_rows). c_k falls linearly from (s−d)/(s−d+1) at k = d to
// 1/(s−d+1) at k = s−1 (the interior of a linspace(1, 0) over the s−d rows, as LeRobot's EXP schedule).
float rtc_row_weight(int k, const ChunkGuidance& g) {
  if (k >= g.target_rows || k >= g.execution_horizon) return 0.0f;
  if (k < g.delay) return 1.0f;
  const double c = (static_cast<double>(g.execution_horizon) - k) /
                   (static_cast<double>(g.execution_horizon) - g.delay + 1.0);
  return static_cast<float>(c * std::expm1(c) / (std::numbers::e - 1.0));
}

// Guidance weight g = min(β, (1−τ)/τ · 1/r_τ²), r_τ² = (1−τ)² / (τ² + (1−τ)²) (paper eq. 2–4: ΠGDM for a
// rectified flow, τ = 0 at noise, 1 at data). LeWAM integrates σ from 1 (noise) down to 0 with x_σ = σ·noise +
// (1−σ)·a, so τ = 1 − σ and
//   g(σ) = min(β, σ/(1−σ) · (σ² + (1−σ)²)/σ²) = min(β, (σ² + (1−σ)²) / (σ(1−σ)))
// (the expression is symmetric in σ ↔ τ). At σ = 1 (the first step) and σ → 0 the quotient is +inf, i.e. β, as
// LeRobot's nan_to_num(posinf = β); it is never below 2 (σ = ½).
float rtc_guidance_weight(float sigma, float beta) {
  const double s = sigma, den = s * (1.0 - s);
  if (!(den > 0.0)) return beta;
  const double q = (s * s + (1.0 - s) * (1.0 - s)) / den;
  return q < beta ? static_cast<float>(q) : beta;
}

struct Linear {
  TensorRef w, b;
};

struct EncLayer {
  TensorRef ln1_w, ln1_b, ln2_w, ln2_b;
  Linear qkv, proj, fc1, fc2;
};

// Looks the graph's tensors up in a file the reader has already checked against the config's table (so each has a
// dtype its spec allows), collecting the names of any that are missing or not what the graph reads.
struct Binder {
  const format::WeightFile& f;
  const ModelConfig& cfg;
  std::string missing;

  // An f32 tensor (of `elements` values when nonzero).
  TensorRef t32(const std::string& name, size_t elements = 0) {
    const format::TensorView* v = f.find(name);
    if (!v || v->dtype != format::DType::f32 || (elements && v->elements() != elements)) {
      missing += " " + name;
      return {};
    }
    return TensorRef{v, 0};
  }
  // A PANEL16 [n][k] weight (NAME.w; and its bias NAME.b): in the file's dtype; in an int8 file i8 with its
  // per-channel scales, or dense (f32 or bf16).
  Linear lin(const std::string& base, size_t n, size_t k, bool bias) {
    Linear l;
    const format::TensorView* v = f.find(base + ".w");
    if (!v || v->layout != kernels::Layout::panel16 || !(dense(v) || int8_weight(v)) || v->ndim != 2 ||
        v->shape[0] != n || v->shape[1] != k) {
      missing += " " + base + ".w";
      return l;
    }
    l.w = TensorRef{v, 0};
    if (bias) l.b = t32(base + ".b", n);
    return l;
  }
  bool dense(const format::TensorView* v) const {
    const format::DType wdt = cfg.weight_dtype == WeightDtype::bf16 ? format::DType::bf16 : format::DType::f32;
    return v->dtype == wdt || (cfg.weight_dtype == WeightDtype::int8 && v->dtype == format::DType::bf16);
  }
  bool int8_weight(const format::TensorView* v) const {
    if (cfg.weight_dtype != WeightDtype::int8 || v->dtype != format::DType::i8) return false;
    const format::TensorView* s = f.find(v->name + "_scale");
    return s && s->dtype == format::DType::f32 && s->elements() == v->shape[0];
  }
  const float* host(const std::string& name) {
    const TensorRef r = t32(name);
    return r.t ? r.t->f32() : nullptr;
  }
};

struct PredLayer {
  Linear ada, qkv, out, fc1, fc2;
  TensorRef attn_ln_w, attn_ln_b, q_norm, k_norm;
};

// A whole logical buffer as a matrix of row stride ld.
View whole(Buf b, size_t ld) { return View{b, 0, ld}; }
const View kNone{};

class PolicyImpl final : public Policy {
 public:
  ~PolicyImpl() override {
    be_.reset();  // before the file whose tensors it references
  }

  static Result<std::unique_ptr<Policy>> make(const std::string& path, const PolicyOptions& opt);
  static Status check(const format::WeightFile& f) {
    PolicyImpl p;
    p.cfg_ = f.config();
    if (Status s = format::validate_config(p.cfg_); !s) return s;
    return p.bind(f);
  }

  const ModelConfig& config() const override { return cfg_; }
  InferStatus infer(const ImageView& head, const ImageView& left, const ImageView& right, int task_id,
                    const float* noise, float* out_actions, StageCapture* capture,
                    const ChunkGuidance* guidance) noexcept override;
  void reseed_noise(uint64_t seed) noexcept override { rng_.reseed(seed); }
  void draw_noise(float* out) noexcept override { rng_.fill(out, H_ * A_); }
  const StageTimings& last_timings() const noexcept override { return timings_; }
  const GpuStageTimings& gpu_stage_timings() noexcept override { return be_->gpu_stage_timings(); }
  size_t arena_bytes() const noexcept override { return be_->memory_bytes(); }
  size_t weight_bytes() const noexcept override { return file_->file_bytes(); }
  std::string backend_name() const override {
    return be_->note().empty() ? std::string(be_->name()) : std::string(be_->name()) + "; " + be_->note();
  }
  std::string backend_failure() const override { return be_->failure(); }
  bool has_world_model() const noexcept override { return wm_; }
  InferStatus predict_future(int k, float* out_features) noexcept override;
  InferStatus observed_features(float* out_features) noexcept override;

 private:
  PolicyImpl() = default;
  Status bind(const format::WeightFile& f);
  void lin(View x, size_t m, const Linear& l, Epi op, View y, View gate = kNone) {
    be_->linear(x, m, l.w, l.b, op, gate, y);
  }
  // y = op(GELU(x·W1ᵀ + b1)·W2ᵀ + b2), the hidden layer's home h (its contents unspecified afterwards).
  void mlp(View x, size_t m, const Linear& l1, View h, const Linear& l2, Epi op, View y, View gate = kNone) {
    be_->mlp(x, m, l1.w, l1.b, h, l2.w, l2.b, op, gate, y);
  }
  void ln(View x, View y, size_t rows, size_t n, float eps, TensorRef w = {}, TensorRef b = {}, View shift = kNone,
          View scale = kNone) {
    be_->layernorm(x, y, rows, n, eps, w, b, shift, scale);
  }
  // y = the Norm of x (rows m × n; its first norm, when set, before it), then out = op(y · Wᵀ + b) / the MLP on y:
  // the normalised rows feed the GEMM directly.
  void norm_lin(View x, View y, size_t m, size_t n, const Norm& nm, const Linear& l, Epi op, View out,
                View gate = kNone) {
    be_->norm_linear(x, y, m, n, nm, l.w, l.b, op, gate, out);
  }
  void norm_mlp(View x, View y, size_t m, size_t n, const Norm& nm, const Linear& l1, View h, const Linear& l2, Epi op,
                View out, View gate = kNone) {
    be_->norm_mlp(x, y, m, n, nm, l1.w, l1.b, h, l2.w, l2.b, op, gate, out);
  }
  int64_t stage_end(Clock::time_point t0) {
    be_->sync();
    return ns_since(t0);
  }

  bool check_image(const ImageView& im) const;
  void encoder(StageCapture* cap);
  void update_task(int task);
  void prefill();
  // grid_rope: the world model's query grid, its RoPE rows at grid_rope (future.rope.cos; .sin at the same
  // offset) instead of the rope.cos rows [tok0, tok0 + T), attending every cached key [0, tok0 + T).
  void predictor_block(size_t layer, size_t mod_row, Buf x, Buf n, Buf qkv, Buf attn, Buf mlp, size_t T,
                       size_t tok0, bool need_residual, int64_t* part_ns = nullptr, const TensorRef* grid_rope = nullptr);
  void euler(StageCapture* cap, const ChunkGuidance* guidance);
  Status bind_dims();
  void bind_encoder(Binder& b);
  void bind_predictor(Binder& b);
  void bind_world_model(Binder& b);

  ModelConfig cfg_{};
  std::unique_ptr<format::WeightFile> file_;
  std::unique_ptr<model::Backend> be_;
  model::NormalGenerator rng_;
  StageTimings timings_{};
  int cached_task_ = -1;
  std::vector<float> host_x_, host_y_, host_w_;  // [H][A] state / guidance target, [H] guidance weights
  // World model: the file has the head (wm_); the last infer() that started computing returned ok (wm_ready_), so
  // host_x_ holds its normalised chunk, Buf::observed its features and the K/V cache its vision keys.
  bool wm_ = false, wm_ready_ = false;
  std::vector<float> host_query_;  // [P][D] mask_token + query_pos_embed (uploaded as the grid's input)

  // derived sizes
  size_t S_ = 0, ps_ = 0, grid_e_ = 0, Pe_ = 0, E_ = 0, Fe_ = 0, He_ = 0, dhe_ = 0, Kpatch_ = 0;
  size_t D_ = 0, I_ = 0, F_ = 0, Hd_ = 0, P_ = 0, H_ = 0, A_ = 0, heads_ = 0, dh_ = 0, depth_ = 0, steps_ = 0;
  size_t Fmax_ = 0;

  // weights
  Linear patch_;
  TensorRef pos_, enc_ln_w_, enc_ln_b_;
  std::vector<EncLayer> enc_;
  TensorRef fuse_w_, fuse_post_w_, fuse_post_b_;
  Linear vproj1_, vproj2_, aproj1_, aproj2_, ahead1_, ahead2_;
  TensorRef task_embed_, time_emb_;
  std::vector<PredLayer> pred_;
  TensorRef pred_norm_w_, pred_norm_b_;
  Linear fhead1_, fhead2_;                  // next_feature_head (world model)
  TensorRef fmask_, fquery_pos_, frope_cos_, frope_sin_;
  const float *sched_dt_ = nullptr, *sched_sigma_ = nullptr;
  const float *act_mean_ = nullptr, *act_std_ = nullptr;
};

Result<std::unique_ptr<Policy>> PolicyImpl::make(const std::string& path, const PolicyOptions& opt) {
  using R = Result<std::unique_ptr<Policy>>;
  if (opt.threads < 1 || opt.threads > model::kMaxThreads)
    return R::failure("PolicyOptions.threads = " + std::to_string(opt.threads) + ", expected 1.." +
                      std::to_string(model::kMaxThreads));
  format::OpenOptions oo;
  oo.lock_memory = opt.lock_memory;
  auto file = format::WeightFile::open(path, oo);
  if (!file) return R(file.status());
  std::unique_ptr<PolicyImpl> p(new PolicyImpl());
  p->file_ = std::move(file.value());
  p->cfg_ = p->file_->config();
  if (Status s = format::validate_config(p->cfg_); !s) return R::failure(path + ": " + s.message());
  // config.arena_bytes is not read: files written before the backend seam carry their exporter's CPU arena size,
  // newer files 0; each backend plans its own memory (docs/format.md).
  if (Status s = p->bind(*p->file_); !s) return R::failure(path + ": " + s.message());
  model::BackendOptions bo;
  bo.threads = opt.threads;
  bo.first_cpu = opt.first_cpu;
  bo.lock_memory = opt.lock_memory;
  bo.min_parallel_work = opt.min_parallel_work;
  bo.f32_attention = opt.f32_attention;
  bo.world_model = p->wm_;
  auto be = model::create_backend(opt.backend, p->cfg_, *p->file_, bo);
  if (!be) return R::failure(path + ": backend " + model::to_string(opt.backend) + ": " + be.message());
  p->be_ = std::move(be.value());
  p->rng_.reseed(opt.noise_seed);
  p->host_x_.assign(p->H_ * p->A_, 0.0f);
  p->host_y_.assign(p->H_ * p->A_, 0.0f);
  p->host_w_.assign(p->H_, 0.0f);
  if (p->wm_) {
    const float* mask = p->fmask_.t->f32();
    const float* pos = p->fquery_pos_.t->f32();
    p->host_query_.resize(p->P_ * p->D_);
    for (size_t r = 0; r < p->P_; ++r)
      for (size_t j = 0; j < p->D_; ++j) p->host_query_[r * p->D_ + j] = mask[j] + pos[r * p->D_ + j];
  }
  return R(std::unique_ptr<Policy>(std::move(p)));
}

Status PolicyImpl::bind(const format::WeightFile& f) {
  if (Status s = bind_dims(); !s) return s;
  Binder b{f, cfg_, {}};
  bind_encoder(b);
  bind_predictor(b);
  bind_world_model(b);
  if (!b.missing.empty()) return Status::error("missing or mistyped tensors:" + b.missing);
  return Status::ok();
}

// The sizes the graph works with (ModelDims), and the config relations the graph relies on.
Status PolicyImpl::bind_dims() {
  const auto& e = cfg_.encoder;
  const auto& pc = cfg_.predictor;
  const model::ModelDims d = model::ModelDims::of(cfg_);
  S_ = d.S;
  ps_ = d.ps;
  grid_e_ = d.grid;
  Pe_ = d.Pe;
  E_ = d.E;
  Fe_ = d.Fe;
  He_ = d.He;
  dhe_ = d.dhe;
  Kpatch_ = d.Kpatch;
  D_ = d.D;
  heads_ = d.heads;
  dh_ = d.dh;
  I_ = d.I;
  F_ = d.F;
  Hd_ = d.Hd;
  Fmax_ = d.Fmax;
  P_ = d.P;
  H_ = d.H;
  A_ = d.A;
  depth_ = d.depth;
  steps_ = d.steps;
  if (Pe_ != P_)
    return Status::error("predictor.context_length = " + std::to_string(P_) + " but the encoder yields " +
                         std::to_string(Pe_) + " patch tokens ((image_size/patch_size)^2)");
  if (pc.rope_dt + pc.rope_dh + pc.rope_dw != dh_ || pc.rope_dt % 2 || pc.rope_dh % 2 || pc.rope_dw % 2)
    return Status::error("rope split (" + std::to_string(pc.rope_dt) + "," + std::to_string(pc.rope_dh) + "," +
                         std::to_string(pc.rope_dw) + ") must be even chunks summing to dim_head");
  if (pc.fusion_enabled && pc.fusion_layers != e.layers)
    return Status::error("predictor.fusion_layers must equal encoder.layers");
  return Status::ok();
}

void PolicyImpl::bind_encoder(Binder& b) {
  patch_ = b.lin("enc.patch", E_, Kpatch_, true);
  pos_ = b.t32("enc.pos");
  enc_.resize(cfg_.encoder.layers);
  for (size_t l = 0; l < enc_.size(); ++l) {
    const std::string p = "enc." + std::to_string(l) + ".";
    EncLayer& L = enc_[l];
    L.ln1_w = b.t32(p + "ln1.w");
    L.ln1_b = b.t32(p + "ln1.b");
    L.ln2_w = b.t32(p + "ln2.w");
    L.ln2_b = b.t32(p + "ln2.b");
    L.qkv = b.lin(p + "qkv", 3 * E_, E_, true);
    L.proj = b.lin(p + "proj", E_, E_, true);
    L.fc1 = b.lin(p + "fc1", Fe_, E_, true);
    L.fc2 = b.lin(p + "fc2", E_, Fe_, true);
  }
  enc_ln_w_ = b.t32("enc.ln.w");
  enc_ln_b_ = b.t32("enc.ln.b");
  if (cfg_.predictor.fusion_enabled) {
    fuse_w_ = b.t32("fuse.weights");
    fuse_post_w_ = b.t32("fuse.post.w");
    fuse_post_b_ = b.t32("fuse.post.b");
  }
}

void PolicyImpl::bind_predictor(Binder& b) {
  vproj1_ = b.lin("vproj.fc1", Hd_, E_, true);
  vproj2_ = b.lin("vproj.fc2", D_, Hd_, true);
  aproj1_ = b.lin("aproj.fc1", Hd_, A_, true);
  aproj2_ = b.lin("aproj.fc2", D_, Hd_, true);
  ahead1_ = b.lin("ahead.fc1", Hd_, D_, true);
  ahead2_ = b.lin("ahead.fc2", A_, Hd_, true);
  task_embed_ = b.t32("task_embed");
  time_emb_ = b.t32("time.emb");
  pred_.resize(depth_);
  for (size_t i = 0; i < depth_; ++i) {
    const std::string p = "pred." + std::to_string(i) + ".";
    PredLayer& L = pred_[i];
    L.ada = b.lin(p + "ada", 6 * D_, D_, true);
    L.attn_ln_w = b.t32(p + "attn_ln.w");
    L.attn_ln_b = b.t32(p + "attn_ln.b");
    L.qkv = b.lin(p + "qkv", 3 * I_, D_, false);
    L.q_norm = b.t32(p + "q_norm.w");
    L.k_norm = b.t32(p + "k_norm.w");
    L.out = b.lin(p + "out", D_, I_, true);
    L.fc1 = b.lin(p + "fc1", F_, D_, true);
    L.fc2 = b.lin(p + "fc2", D_, F_, true);
  }
  pred_norm_w_ = b.t32("pred.norm.w");
  pred_norm_b_ = b.t32("pred.norm.b");
  (void)b.t32("rope.cos");  // read by the backends (qk_norm_rope); checked here with the rest
  (void)b.t32("rope.sin");
  // host-side tables (the Euler schedule and the de-normalisation run on the host)
  sched_dt_ = b.host("sched.dt");
  sched_sigma_ = b.host("sched.sigmas");
  act_mean_ = b.host("action.mean");
  act_std_ = b.host("action.std");
}

// The optional world-model group (the reader has checked it is all there or all absent): bound when present. The
// head is f32 in int8 files too (docs/format.md).
void PolicyImpl::bind_world_model(Binder& b) {
  wm_ = b.f.find("future.head.fc1.w") != nullptr;
  if (!wm_) return;
  fhead1_ = b.lin("future.head.fc1", Hd_, D_, true);
  fhead2_ = b.lin("future.head.fc2", E_, Hd_, true);
  fmask_ = b.t32("future.mask_token", D_);
  fquery_pos_ = b.t32("future.query_pos", P_ * D_);
  frope_cos_ = b.t32("future.rope.cos", H_ * P_ * (dh_ / 2));
  frope_sin_ = b.t32("future.rope.sin", H_ * P_ * (dh_ / 2));
}

bool PolicyImpl::check_image(const ImageView& im) const {
  if (!im.data || im.width < 4 || im.height < 3) return false;
  if (static_cast<int64_t>(im.width) * 3 != static_cast<int64_t>(im.height) * 4) return false;
  if (im.width > model::kMaxCameraWidth || im.height > model::kMaxCameraHeight) return false;
  if (im.stride_bytes < 3 * im.width) return false;
  return true;
}

void PolicyImpl::encoder(StageCapture* cap) {
  const size_t Pe = Pe_, E = E_;
  const auto& pc = cfg_.predictor;
  const float ln_eps = cfg_.encoder.ln_eps, fuse_eps = pc.fuse_eps;
  const bool fusion = pc.fusion_enabled != 0;
  const View img = whole(Buf::enc_input, S_), patches = whole(Buf::patches, Kpatch_);
  const View h = whole(Buf::enc_h, E), a = whole(Buf::enc_a, E), qkv = whole(Buf::enc_qkv, 3 * E);
  const View mlp_h = whole(Buf::enc_mlp, Fe_), acc = whole(Buf::fuse_acc, E), fused = whole(Buf::fused, E);
  int64_t fuse_ns = 0;
  // The parts are timed between the calls, which on a synchronous backend return when their work is done.
  PartTimer parts(be_->synchronous() ? timings_.encoder_part_ns : nullptr);

  // patch embedding as a GEMM over the im2col matrix (patch flattened c, ky, kx like the conv weight)
  be_->begin_stage(Stage::encoder);
  be_->patchify(img, patches);
  lin(patches, Pe, patch_, Epi::store, h);
  be_->add_table(h, Pe, E, pos_);
  parts.end(EncoderPart::patch_embed);

  const size_t L = enc_.size();
  const float scale = 1.0f / std::sqrt(static_cast<float>(dhe_));
  for (size_t l = 0; l < L; ++l) {
    const EncLayer& W = enc_[l];
    be_->begin_stage(Stage::encoder);
    parts.restart();  // AdaFuse and any capture ran since the last part
    norm_lin(h, a, Pe, E, Norm{ln_eps, W.ln1_w, W.ln1_b, kNone, kNone, nullptr}, W.qkv, Epi::store, qkv);
    parts.end(EncoderPart::norm_qkv);
    be_->self_attention_linear(qkv, Pe, He_, dhe_, scale, a, W.proj.w, W.proj.b, Epi::add, kNone, h);
    parts.end(EncoderPart::attention_out);
    norm_mlp(h, a, Pe, E, Norm{ln_eps, W.ln2_w, W.ln2_b, kNone, kNone, nullptr}, W.fc1, mlp_h, W.fc2, Epi::add, h);
    parts.end(EncoderPart::norm_mlp);

    // capture: block outputs, the last one replaced by the final LN (docs/model.md §4.4)
    const bool last = l + 1 == L;
    View feat = h;
    if (last) {
      // with the world model the final LN goes where it survives the vision prefill (observed_features)
      feat = wm_ ? whole(Buf::observed, E) : a;
      ln(h, feat, Pe, E, ln_eps, enc_ln_w_, enc_ln_b_);
      parts.end(EncoderPart::final_norm);
    }
    if (cap && cap->encoder_layers) be_->download(cap->encoder_layers + l * Pe * E, feat, Pe, E);
    // AdaFuse is timed on its own only on a synchronous backend; on a GPU queue it stays in the encoder's time.
    const bool timed = be_->synchronous();
    const auto tf = Clock::now();
    if (fusion || last) be_->begin_stage(Stage::adafuse);
    if (fusion) {
      be_->fuse_accumulate(feat, acc, Pe, E, fuse_eps, TensorRef{fuse_w_.t, l * E}, l == 0);
      if (last) ln(acc, fused, Pe, E, fuse_eps, fuse_post_w_, fuse_post_b_);
    } else if (last) {
      ln(feat, fused, Pe, E, fuse_eps);
    }
    if (timed) fuse_ns += ns_since(tf);
  }
  timings_.adafuse_ns = fuse_ns;
  if (cap && cap->fused) be_->download(cap->fused, fused, Pe, E);
}

void PolicyImpl::update_task(int task) {
  // c_r = SiLU(TimeEmb(row r) + task_embed[task]); the block modulations depend only on (task, row): cache them.
  const size_t rows = steps_ + 1, D = D_;
  be_->begin_stage(Stage::conditioning);
  be_->cond_embed(whole(Buf::cond, D), rows, D, time_emb_, TensorRef{task_embed_.t, static_cast<size_t>(task) * D});
  for (size_t i = 0; i < depth_; ++i)
    lin(whole(Buf::cond, D), rows, pred_[i].ada, Epi::store, View{Buf::mod, i * rows * 6 * D, 6 * D});
  cached_task_ = task;
}

// One ConditionalBlock (docs/model.md §7.2) over T tokens whose K/V go to cache slots [tok0, tok0 + T).
// Vision tokens (tok0 = 0) attend to themselves; action tokens (tok0 = P) to all vision keys and causally to action
// keys.
// part_ns: when set, each part's time is added to part_ns[EulerPart] (synchronous backends only).
void PolicyImpl::predictor_block(size_t layer, size_t mod_row, Buf xb, Buf nb, Buf qkvb, Buf attnb, Buf mlpb,
                                 size_t T, size_t tok0, bool need_residual, int64_t* part_ns,
                                 const TensorRef* grid_rope) {
  const PredLayer& W = pred_[layer];
  const auto& pc = cfg_.predictor;
  const size_t D = D_, I = I_;
  const View m{Buf::mod, (layer * (steps_ + 1) + mod_row) * 6 * D, 6 * D};
  const View shift_msa = m, scale_msa = m.at(D), gate_msa = m.at(2 * D);
  const View shift_mlp = m.at(3 * D), scale_mlp = m.at(4 * D), gate_mlp = m.at(5 * D);
  const View x = whole(xb, D), n = whole(nb, D), qkv = whole(qkvb, 3 * I), attn = whole(attnb, I);
  const View mlp_h = whole(mlpb, F_);
  PartTimer parts(part_ns);
  const Norm modulate{pc.norm_eps, {}, {}, shift_msa, scale_msa, nullptr};
  norm_lin(x, n, T, D, Norm{pc.attn_ln_eps, W.attn_ln_w, W.attn_ln_b, kNone, kNone, &modulate}, W.qkv, Epi::store,
           qkv);
  parts.end(EulerPart::norm_qkv);
  if (grid_rope) {
    be_->qk_norm_rope_table(qkv, T, pc.qk_norm_eps, W.q_norm, W.k_norm, TensorRef{frope_cos_.t, grid_rope->offset},
                            TensorRef{frope_sin_.t, grid_rope->offset});
    be_->kv_write(layer, qkv, T, tok0);
  } else {
    be_->qk_norm_rope_kv_write(layer, qkv, T, pc.qk_norm_eps, W.q_norm, W.k_norm, tok0);
  }
  parts.end(EulerPart::qk_norm_kv);
  if (!need_residual) return;
  if (grid_rope)
    be_->cached_attention_full_linear(layer, qkv, T, tok0, attn, W.out.w, W.out.b, Epi::gated_add, gate_msa, x);
  else
    be_->cached_attention_linear(layer, qkv, T, tok0, attn, W.out.w, W.out.b, Epi::gated_add, gate_msa, x);
  parts.end(EulerPart::attention_out);
  const Norm modulate_mlp{pc.norm_eps, {}, {}, shift_mlp, scale_mlp, nullptr};
  norm_mlp(x, n, T, D, modulate_mlp, W.fc1, mlp_h, W.fc2, Epi::gated_add, x, gate_mlp);
  parts.end(EulerPart::norm_ffn);
}

void PolicyImpl::prefill() {
  be_->begin_stage(Stage::prefill);
  for (size_t i = 0; i < depth_; ++i)
    // The last block's vision outputs are never read (only its K/V are), so its attention and FFN are skipped.
    predictor_block(i, 0, Buf::vis_x, Buf::vis_n, Buf::vis_qkv, Buf::vis_attn, Buf::vis_mlp, P_, 0, i + 1 < depth_);
}

// guidance: null = the plain sampler; otherwise the normalised target and row weights are already in
// Buf::guide_target / guide_weight (infer() uploads them).
void PolicyImpl::euler(StageCapture* cap, const ChunkGuidance* guidance) {
  const View xs = whole(Buf::act_x, A_), v = whole(Buf::act_v, A_), h = whole(Buf::act_h, D_);
  const View n = whole(Buf::act_n, D_), mlp4 = whole(Buf::act_mlp, Hd_);
  const auto& pc = cfg_.predictor;
  // The parts are timed between the calls, which on a synchronous backend return when their work is done.
  int64_t* part_ns = be_->synchronous() ? timings_.euler_part_ns : nullptr;
  for (size_t k = 0; k < steps_; ++k) {
    const auto t0 = Clock::now();
    be_->begin_stage(Stage::steps, static_cast<int>(k));
    mlp(xs, H_, aproj1_, mlp4, aproj2_, Epi::store, h);
    if (part_ns) part_ns[static_cast<size_t>(EulerPart::action_in)] += ns_since(t0);
    for (size_t i = 0; i < depth_; ++i)
      predictor_block(i, k + 1, Buf::act_h, Buf::act_n, Buf::act_qkv, Buf::act_attn, Buf::act_mlp, H_, P_, true,
                      part_ns);
    const auto t_out = Clock::now();
    const Norm final_norm{pc.final_ln_eps, pred_norm_w_, pred_norm_b_, kNone, kNone, nullptr};
    norm_mlp(h, n, H_, D_, final_norm, ahead1_, mlp4, ahead2_, Epi::store, v);
    if (k == 0 && cap && cap->first_velocity) be_->download(cap->first_velocity, v, H_, A_);
    const float dt = sched_dt_[k];
    if (!guidance) {
      be_->axpy(xs, v, H_ * A_, dt);
    } else {
      // Guided step, identity Jacobian (no backward pass): x̂ = x − σ·v is the model's clean-sample estimate
      // (v = noise − a), e = W ⊙ (Y − x̂), and v' = v − g·e. The paper's velocity is −v (it integrates τ = 1 − σ
      // upwards), so its v_paper + g·Jᵀe with J = I is −v'; x += dt·v' with dt < 0 moves x by |dt|·g·e toward Y.
      // Rows of weight 0 take the plain update (bit for bit).
      const float sigma = sched_sigma_[k];
      const float g = rtc_guidance_weight(sigma, guidance->max_guidance_weight);
      be_->guided_update(xs, v, whole(Buf::guide_target, A_), whole(Buf::guide_weight, 1), H_, A_, sigma, g, dt);
    }
    const int64_t ns = stage_end(t0);
    // action_out ends where the step does (one clock read for both): a read of its own, after the step's, let the
    // parts add up to more than the steps (seen under ASan, 16 µs over 7 ms).
    if (part_ns) {
      part_ns[static_cast<size_t>(EulerPart::action_out)] +=
          ns - std::chrono::duration_cast<std::chrono::nanoseconds>(t_out - t0).count();
    }
    if (k < 64) timings_.step_ns[k] = ns;
    timings_.steps_ns += ns;
  }
}

InferStatus PolicyImpl::infer(const ImageView& head, const ImageView& left, const ImageView& right, int task_id,
                              const float* noise, float* out_actions, StageCapture* capture,
                              const ChunkGuidance* guidance) noexcept {
  if (!check_image(head) || !check_image(left) || !check_image(right) || !out_actions) return InferStatus::bad_image;
  if (task_id < 0 || static_cast<uint32_t>(task_id) >= cfg_.predictor.num_tasks) return InferStatus::bad_task;
  if (guidance && !guidance_valid(*guidance, H_, A_)) return InferStatus::bad_guidance;
  // target_rows == 0 is "no guidance": the plain sampler, bit-identical to a null guidance.
  const ChunkGuidance* guide = guidance && guidance->target_rows > 0 ? guidance : nullptr;
  timings_ = StageTimings{};
  wm_ready_ = false;  // the buffers the future pass reads are rewritten from here on
  const auto t_start = Clock::now();

  auto t = Clock::now();
  const View img = whole(Buf::enc_input, S_);
  be_->begin_stage(Stage::preprocess);
  be_->preprocess(head, left, right, img);
  if (capture && capture->encoder_input) be_->download(capture->encoder_input, img, 3 * S_, S_);
  timings_.preprocess_ns = stage_end(t);

  t = Clock::now();
  encoder(capture);
  timings_.encoder_ns = stage_end(t) - timings_.adafuse_ns;

  t = Clock::now();
  const View vx = whole(Buf::vis_x, D_), vmlp = whole(Buf::vis_mlp, Hd_);
  be_->begin_stage(Stage::vision_proj);
  mlp(whole(Buf::fused, E_), P_, vproj1_, vmlp, vproj2_, Epi::store, vx);
  if (capture && capture->vision_tokens) be_->download(capture->vision_tokens, vx, P_, D_);
  timings_.vision_proj_ns = stage_end(t);

  t = Clock::now();
  if (task_id != cached_task_) update_task(task_id);
  prefill();
  timings_.prefill_ns = stage_end(t);

  float* xs = host_x_.data();
  if (noise)
    std::memcpy(xs, noise, H_ * A_ * sizeof(float));
  else
    rng_.fill(xs, H_ * A_);
  be_->upload(whole(Buf::act_x, A_), xs, H_, A_);
  if (guide) {
    // Normalised target (a − mean)/std, the inverse of the de-normalisation below; rows >= target_rows are never
    // read (weight 0, zero-filled).
    float* y = host_y_.data();
    float* w = host_w_.data();
    const size_t rows = static_cast<size_t>(guide->target_rows);
    for (size_t i = 0; i < H_; ++i) {
      w[i] = rtc_row_weight(static_cast<int>(i), *guide);
      for (size_t j = 0; j < A_; ++j)
        y[i * A_ + j] = i < rows ? (guide->target[i * A_ + j] - act_mean_[j]) / act_std_[j] : 0.0f;
    }
    be_->upload(whole(Buf::guide_target, A_), y, H_, A_);
    be_->upload(whole(Buf::guide_weight, 1), w, H_, 1);
  }
  euler(capture, guide);

  if (!be_->download(xs, whole(Buf::act_x, A_), H_, A_)) {
    // Nothing of this chunk is usable: hand back NaN so a caller that ignores the status cannot execute it.
    for (size_t i = 0; i < H_ * A_; ++i) out_actions[i] = std::numeric_limits<float>::quiet_NaN();
    timings_.total_ns = ns_since(t_start);
    return InferStatus::backend_failed;
  }
  if (capture && capture->normalized_actions) std::memcpy(capture->normalized_actions, xs, H_ * A_ * sizeof(float));
  bool finite = true;
  for (size_t i = 0; i < H_; ++i)
    for (size_t j = 0; j < A_; ++j) {
      const float a = xs[i * A_ + j] * act_std_[j] + act_mean_[j];
      out_actions[i * A_ + j] = a;
      finite = finite && std::isfinite(a);
    }
  timings_.total_ns = ns_since(t_start);
  wm_ready_ = wm_ && finite;
  return finite ? InferStatus::ok : InferStatus::non_finite;
}

// The world model's future pass (docs/architecture.md "World-model monitor"; upstream
// predict_future_state_hidden with one grid): the sequence Z0 | clean A[0, k) | Q, where Z0's per-layer K/V are the
// prefill's (still cached), the clean actions are the denoised chunk through action_proj (row i sees Z0 and clean
// rows 0..i: the action tokens' causal attention) and the grid Q = mask_token + query_pos_embed sees Z0, the k clean
// rows and itself; every row is conditioned on TimeEmb(0) + task (modulation row 0, the vision tokens' own). The
// clean rows go through every block first (the last block needs only their K/V), then the grid; the rows past k
// cannot reach the grid and are not computed.
InferStatus PolicyImpl::predict_future(int k, float* out_features) noexcept {
  if (!wm_) return InferStatus::no_world_model;
  if (k < 1 || static_cast<size_t>(k) > H_ || !out_features) return InferStatus::bad_offset;
  if (!wm_ready_) return InferStatus::no_world_model;
  const size_t K = static_cast<size_t>(k);
  be_->begin_stage(Stage::future);
  // act_x shares memory with the grid's buffers (buffer_phase): the chunk comes from the host copy every call
  be_->upload(whole(Buf::act_x, A_), host_x_.data(), H_, A_);
  mlp(whole(Buf::act_x, A_), K, aproj1_, whole(Buf::act_mlp, Hd_), aproj2_, Epi::store, whole(Buf::act_h, D_));
  for (size_t i = 0; i < depth_; ++i)
    predictor_block(i, 0, Buf::act_h, Buf::act_n, Buf::act_qkv, Buf::act_attn, Buf::act_mlp, K, P_, i + 1 < depth_);
  be_->upload(whole(Buf::vis_x, D_), host_query_.data(), P_, D_);
  const TensorRef rope{frope_cos_.t, (K - 1) * P_ * (dh_ / 2)};
  for (size_t i = 0; i < depth_; ++i)
    predictor_block(i, 0, Buf::vis_x, Buf::vis_n, Buf::vis_qkv, Buf::vis_attn, Buf::vis_mlp, P_, P_ + K, true,
                    nullptr, &rope);
  const Norm final_norm{cfg_.predictor.final_ln_eps, pred_norm_w_, pred_norm_b_, kNone, kNone, nullptr};
  norm_mlp(whole(Buf::vis_x, D_), whole(Buf::vis_n, D_), P_, D_, final_norm, fhead1_, whole(Buf::vis_mlp, Hd_),
           fhead2_, Epi::store, whole(Buf::future_out, E_));
  if (!be_->download(out_features, whole(Buf::future_out, E_), P_, E_)) return InferStatus::backend_failed;
  for (size_t i = 0; i < P_ * E_; ++i)
    if (!std::isfinite(out_features[i])) return InferStatus::non_finite;  // e.g. a hostile future.* tensor
  return InferStatus::ok;
}

InferStatus PolicyImpl::observed_features(float* out_features) noexcept {
  if (!wm_) return InferStatus::no_world_model;
  if (!out_features) return InferStatus::bad_offset;
  if (!wm_ready_) return InferStatus::no_world_model;
  if (!be_->download(out_features, whole(Buf::observed, E_), Pe_, E_)) return InferStatus::backend_failed;
  return InferStatus::ok;
}

}  // namespace

namespace model {
Status check_graph_bindings(const format::WeightFile& file) { return PolicyImpl::check(file); }
}  // namespace model

Result<std::unique_ptr<Policy>> Policy::create(const std::string& weights_path, const PolicyOptions& options) {
  return PolicyImpl::make(weights_path, options);
}

}  // namespace lewam
