// GlesBackend: the graph's ops as GLES 3.1 compute dispatches (docs/gles.md).
//
// GPU memory, all created in create():
//   act      one storage buffer holding every logical activation buffer (Buf) at a 64-float-aligned offset
//   kv       the K/V cache: per predictor layer K [heads][P+H][dh] then V [heads][P+H][dh]
//   scores   attention probabilities, [heads][Tq][Tk] for the largest attention of the graph
//   params   every f32 row-major tensor of the weight file (biases, norms, embeddings, tables), 16-float aligned
//   weights  one buffer per PANEL16 tensor, the file's bytes as they are (f32, or bf16 pairs read as uints)
// An op resolves its Views and TensorRefs to float offsets (checked against the buffer sizes), sets the kernel's
// uniforms and dispatches it, followed by a storage barrier. Nothing in an op allocates or creates a GL object.
#include "gles_backend.h"

#include <GLES2/gl2ext.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdarg>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <string>
#include <vector>

#include "gles_shaders.h"
#include "lewam/kernels/pack.h"
#include "lewam/kernels/thread_pool.h"
#include "lewam/model/limits.h"
#include "lewam/image_view.h"
#include "preprocess.h"

namespace lewam::model {

namespace gles {

namespace {

using Clock = std::chrono::steady_clock;

constexpr size_t kAlign = 64;  // floats between logical buffers in `act`

size_t round_up(size_t n, size_t a) { return (n + a - 1) / a * a; }

const char* gl_error_name(GLenum e) {
  switch (e) {
    case GL_NO_ERROR: return "GL_NO_ERROR";
    case GL_INVALID_ENUM: return "GL_INVALID_ENUM";
    case GL_INVALID_VALUE: return "GL_INVALID_VALUE";
    case GL_INVALID_OPERATION: return "GL_INVALID_OPERATION";
    case GL_INVALID_FRAMEBUFFER_OPERATION: return "GL_INVALID_FRAMEBUFFER_OPERATION";
    case GL_OUT_OF_MEMORY: return "GL_OUT_OF_MEMORY";
    case GL_CONTEXT_LOST_KHR: return "GL_CONTEXT_LOST";
    default: break;
  }
  return "GL error";
}

const char* reset_name(GLenum r) {
  switch (r) {
    case GL_GUILTY_CONTEXT_RESET_KHR: return "a reset caused by this context (GL_GUILTY_CONTEXT_RESET)";
    case GL_INNOCENT_CONTEXT_RESET_KHR: return "a reset caused by another context (GL_INNOCENT_CONTEXT_RESET)";
    case GL_UNKNOWN_CONTEXT_RESET_KHR: return "a reset of unknown cause (GL_UNKNOWN_CONTEXT_RESET)";
    default: break;
  }
  return "a reset";
}

class GlesBackendImpl final : public GlesBackend {
 public:
  GlesBackendImpl(const ModelConfig& cfg, const format::WeightFile& file, const BackendOptions& opt,
                  const TestHooks& hooks)
      : cfg_(cfg), file_(&file), opt_(opt), hooks_(hooks) {}
  ~GlesBackendImpl() override;

  Status init();

  // ---- Backend ----
  const char* name() const noexcept override { return name_.c_str(); }
  size_t memory_bytes() const noexcept override {
    return (act_floats_ + kv_floats_ + scores_floats_) * sizeof(float) + (pre_ ? pre_->memory_bytes() : 0) +
           pre_out_.size() * sizeof(float);
  }
  void upload(View dst, const float* src, size_t rows, size_t cols) noexcept override;
  bool download(float* dst, View src, size_t rows, size_t cols) noexcept override;
  bool sync() noexcept override;
  bool synchronous() const noexcept override { return false; }
  std::string failure() const override { return failed_ ? std::string(failure_) : std::string(); }
  void preprocess(const ImageView& head, const ImageView& left, const ImageView& right, View enc_input) noexcept override;
  void patchify(View img, View patches) noexcept override;
  void linear(View x, size_t m, TensorRef w, TensorRef bias, Epi op, View gate, View y) noexcept override;
  void add_table(View y, size_t rows, size_t n, TensorRef t) noexcept override;
  void layernorm(View x, View y, size_t rows, size_t n, float eps, TensorRef w, TensorRef b, View shift,
                 View scale) noexcept override;
  void fuse_accumulate(View feat, View acc, size_t rows, size_t n, float eps, TensorRef w, bool first) noexcept override;
  void cond_embed(View cond, size_t rows, size_t n, TensorRef time, TensorRef task) noexcept override;
  void self_attention(View qkv, size_t T, size_t heads, size_t dh, float scale, View out) noexcept override;
  void qk_norm_rope(View qkv, size_t T, float eps, TensorRef qn, TensorRef kn, size_t tok0) noexcept override;
  void qk_norm_rope_table(View qkv, size_t T, float eps, TensorRef qn, TensorRef kn, TensorRef cos,
                          TensorRef sin) noexcept override;
  void kv_write(size_t layer, View qkv, size_t T, size_t tok0) noexcept override;
  void cached_attention(size_t layer, View qkv, size_t T, size_t tok0, View out) noexcept override;
  void cached_attention_full(size_t layer, View qkv, size_t T, size_t tok0, View out) noexcept override;
  void axpy(View x, View v, size_t n, float dt) noexcept override;
  void guided_update(View x, View v, View y, View w, size_t rows, size_t cols, float sigma, float g,
                     float dt) noexcept override;
  void begin_stage(Stage s, int step) noexcept override;
  const GpuStageTimings& gpu_stage_timings() noexcept override;

  // ---- GlesBackend ----
  const Capabilities& capabilities() const noexcept override { return ctx_->caps(); }
  bool set_timing(TimingMode mode) noexcept override;
  TimingMode timing() const noexcept override { return timer_.mode(); }
  void simulate_context_reset() noexcept override { simulated_reset_ = true; }
  Status compile_kernel_for_test(const char* name, const char* source) override;
  Status allocate_buffer_for_test(const char* what, int64_t bytes) override;

 private:
  struct Program {
    GLuint id = 0;
    GLint loc_u = -1, loc_f = -1;
  };

  // ---- create() helpers ----
  // The program of one kernel: version, variant defines, the shared preamble, argument defines, body.
  Status compile(const char* name, const char* defines, const char* arg_defines, const char* body, Program& out);
  Status make_buffer(const char* what, size_t bytes, const void* data, GLenum usage, GLuint& out);
  int64_t max_buffer_bytes() const {
    const int64_t dev = ctx_->caps().max_ssbo_bytes;
    return hooks_.max_buffer_bytes > 0 ? std::min(dev, hooks_.max_buffer_bytes) : dev;
  }
  Status zero(GLuint buf, size_t floats);
  Status timing_from_environment();
  Status plan_activations();
  Status upload_weights();

  // ---- op helpers ----
  void fail(const char* fmt, ...) noexcept __attribute__((format(printf, 2, 3)));
  // Acquires the context; false when the backend has failed.
  bool current() noexcept;
  // current() for an op that queues GPU work: a segment of the stage timer paused by a host wait goes on.
  bool ready() noexcept;
  // Float offset of v's element (0, 0) in `act`, after checking rows × cols with row stride v.ld fit its buffer.
  bool view(View v, size_t rows, size_t cols, const char* op, const char* operand, uint32_t& off) noexcept;
  // Float offset of a row-major f32 tensor (from t.offset on, `floats` of it) in `params`; kNone when absent.
  bool param(TensorRef t, size_t floats, const char* op, uint32_t& off) noexcept;
  int tensor_index(const format::TensorView* t) const noexcept;
  void bind(unsigned slot, GLuint buf) noexcept;
  // Sets kernel k's arguments (its own argument struct, gles_kernel_args.h) and dispatches it.
  template <class Args>
  void dispatch(Kernel k, const Args& a, GLuint gx, GLuint gy, GLuint gz) noexcept {
    PackedArgs p;
    a.pack(p);
    dispatch_packed(k, &Args::names, p, gx, gy, gz);
  }
  // `groups` work groups of a 1-D kernel, as a 2-D grid where they exceed the 65535 of one dimension.
  template <class Args>
  void dispatch_1d(Kernel k, const Args& a, size_t groups) noexcept {
    if (groups == 0) return;
    const size_t gx = std::min<size_t>(groups, 65535);
    dispatch(k, a, static_cast<GLuint>(gx), static_cast<GLuint>((groups + gx - 1) / gx), 1);
  }
  void dispatch_packed(Kernel k, ArgNamesFn args, const PackedArgs& p, GLuint gx, GLuint gy, GLuint gz) noexcept;
  void attention(size_t heads, size_t tq, size_t tk, size_t dh, uint32_t q_off, size_t ldq, GLuint kv_buf,
                 uint32_t k_off, size_t ldk, size_t kh, uint32_t v_off, size_t ldv, size_t vh, uint32_t o_off,
                 size_t ldo, size_t vb, size_t vs, float scale) noexcept;
  bool check_health(const char* where) noexcept;
  // The RMSNorm + RoPE dispatches of T rows whose rotation rows start at row0 of the tables at cos_off / sin_off.
  void norm_rope(uint32_t qo, size_t ld, size_t T, float eps, uint32_t qwo, uint32_t kwo, uint32_t cos_off,
                 uint32_t sin_off, size_t row0) noexcept;
  // cached_attention (causal = true) and cached_attention_full (false).
  void cached_attention_at(size_t layer, View qkv, size_t T, size_t tok0, View out, bool causal) noexcept;

  ModelConfig cfg_;
  const format::WeightFile* file_;
  BackendOptions opt_;
  TestHooks hooks_;
  std::unique_ptr<GlesContext> ctx_;
  std::string name_;
  Program prog_[kKernelCount];
  GLuint act_ = 0, kv_ = 0, scores_ = 0, params_ = 0;
  size_t act_floats_ = 0, kv_floats_ = 0, scores_floats_ = 0, params_floats_ = 0;
  size_t base_[kBufCount] = {}, size_[kBufCount] = {};
  std::vector<GLuint> weight_buf_;     // per tensor of the file (0: not a PANEL16 tensor)
  std::vector<uint32_t> param_off_;    // per tensor of the file (kNone: not in params)
  GLuint bound_[kBindings] = {};
  GLuint cur_prog_ = 0;
  size_t heads_ = 0, dh_ = 0, I_ = 0, cap_ = 0, depth_ = 0;
  uint32_t rope_cos_ = kNone, rope_sin_ = kNone, rope_ld_ = 0;
  size_t rope_rows_ = 0;

  std::unique_ptr<CpuPreprocessor> pre_;
  std::unique_ptr<kernels::ThreadPool> pool_;
  std::vector<float> pre_out_;

  bool failed_ = false;
  bool simulated_reset_ = false;
  long reset_after_ = 0, health_checks_ = 0;  // LEWAM_GLES_TEST_RESET_AFTER
  char failure_[768] = {};

  StageTimer timer_;
};

// ------------------------------------------------------------------------------------------------------------------
// create

Status GlesBackendImpl::compile(const char* name, const char* defines, const char* arg_defines, const char* body,
                                Program& out) {
  const auto& caps = ctx_->caps();
  // GLSL ES 3.20 allows barrier() in uniform control flow (the GEMM K loop); 3.10 compilers accept it in practice.
  const char* version = (caps.gles_major > 3 || caps.gles_minor >= 2) ? "#version 320 es\n" : "#version 310 es\n";
  const char* parts[5] = {version, defines, kernel_preamble(), arg_defines, body};
  GLuint sh = create_shader(GL_COMPUTE_SHADER);
  if (!sh) return Status::error(std::string("GLES backend: glCreateShader failed for kernel '") + name + "'");
  glShaderSource(sh, 5, parts, nullptr);
  glCompileShader(sh);
  GLint ok = 0;
  glGetShaderiv(sh, GL_COMPILE_STATUS, &ok);
  auto info_log = [](GLuint obj, bool shader) {
    GLint len = 0;
    if (shader)
      glGetShaderiv(obj, GL_INFO_LOG_LENGTH, &len);
    else
      glGetProgramiv(obj, GL_INFO_LOG_LENGTH, &len);
    std::string log(static_cast<size_t>(std::max(len, 1)), '\0');
    GLsizei got = 0;
    if (shader)
      glGetShaderInfoLog(obj, len, &got, log.data());
    else
      glGetProgramInfoLog(obj, len, &got, log.data());
    log.resize(static_cast<size_t>(std::max(got, 0)));
    while (!log.empty() && (log.back() == '\n' || log.back() == '\0')) log.pop_back();
    return log.empty() ? std::string("(the driver gave no info log)") : log;
  };
  if (!ok) {
    const std::string log = info_log(sh, true);
    glDeleteShader(sh);
    return Status::error(std::string("GLES backend: compute shader '") + name + "' failed to compile on " +
                         caps.gl_renderer + ":\n" + log);
  }
  GLuint prog = create_program();
  glAttachShader(prog, sh);
  glLinkProgram(prog);
  glDeleteShader(sh);  // flagged; freed with the program
  glGetProgramiv(prog, GL_LINK_STATUS, &ok);
  if (!ok) {
    const std::string log = info_log(prog, false);
    glDeleteProgram(prog);
    return Status::error(std::string("GLES backend: compute program '") + name + "' failed to link on " +
                         caps.gl_renderer + ":\n" + log);
  }
  out.id = prog;
  out.loc_u = glGetUniformLocation(prog, "u");
  out.loc_f = glGetUniformLocation(prog, "uf");
  return Status::ok();
}

Status GlesBackendImpl::make_buffer(const char* what, size_t bytes, const void* data, GLenum usage, GLuint& out) {
  const auto& caps = ctx_->caps();
  const size_t alloc = std::max<size_t>(bytes, 16);
  const int64_t limit = max_buffer_bytes();
  if (static_cast<int64_t>(alloc) > limit || alloc > static_cast<size_t>(INT64_MAX))
    return Status::error("GLES backend: out of GPU memory: " + std::string(what) + " needs " +
                         std::to_string(bytes) + " bytes, more than the largest storage buffer of " +
                         caps.gl_renderer + " (GL_MAX_SHADER_STORAGE_BLOCK_SIZE = " + std::to_string(limit) +
                         " bytes)");
  while (glGetError() != GL_NO_ERROR) {
  }
  GLuint b = gen_buffer();
  if (!b) return Status::error("GLES backend: glGenBuffers failed for " + std::string(what));
  glBindBuffer(GL_SHADER_STORAGE_BUFFER, b);
  glBufferData(GL_SHADER_STORAGE_BUFFER, static_cast<GLsizeiptr>(alloc), data, usage);
  const GLenum err = glGetError();
  glBindBuffer(GL_SHADER_STORAGE_BUFFER, 0);
  if (err != GL_NO_ERROR) {
    glDeleteBuffers(1, &b);
    if (err == GL_OUT_OF_MEMORY)
      return Status::error("GLES backend: out of GPU memory: allocating " + std::string(what) + " (" +
                           std::to_string(bytes) + " bytes) on " + caps.gl_renderer + " failed with GL_OUT_OF_MEMORY");
    return Status::error("GLES backend: glBufferData for " + std::string(what) + " (" + std::to_string(bytes) +
                         " bytes) failed with " + gl_error_name(err));
  }
  out = b;
  return Status::ok();
}

Status GlesBackendImpl::zero(GLuint buf, size_t floats) {
  if (floats == 0) return Status::ok();
  bind(kBindAct, buf);
  dispatch_1d(Kernel::fill, FillArgs{.N = floats, .OFF = 0, .VALUE = 0.0f}, (floats + kElemThreads - 1) / kElemThreads);
  return Status::ok();
}

// The activation buffer (every logical buffer at its offset), the K/V cache and the attention scores of the
// largest attention.
Status GlesBackendImpl::plan_activations() {
  // activations: every logical buffer in one storage buffer
  size_t off = 0;
  for (size_t b = 0; b < kBufCount; ++b) {
    base_[b] = off;
    size_[b] = buffer_floats(cfg_, static_cast<Buf>(b), opt_.world_model);
    off += round_up(size_[b], kAlign);
  }
  act_floats_ = off;
  // K/V cache and the attention scores of the largest attention (encoder self-attention, vision prefill, actions)
  kv_floats_ = depth_ * 2 * heads_ * cap_ * dh_;
  const size_t S = cfg_.encoder.image_size, ps = cfg_.encoder.patch_size, grid = ps ? S / ps : 0;
  const auto& pc = cfg_.predictor;
  const size_t Pe = grid * grid, He = cfg_.encoder.heads, P = pc.context_length, H = pc.horizon;
  scores_floats_ = std::max({He * Pe * Pe, heads_ * P * (opt_.world_model ? cap_ : P), heads_ * H * cap_});
  if (Status s = make_buffer("the activation buffer", act_floats_ * 4, nullptr, GL_DYNAMIC_COPY, act_); !s) return s;
  if (Status s = make_buffer("the K/V cache", kv_floats_ * 4, nullptr, GL_DYNAMIC_COPY, kv_); !s) return s;
  if (Status s = make_buffer("the attention scores", scores_floats_ * 4, nullptr, GL_DYNAMIC_COPY, scores_); !s)
    return s;
  if (act_floats_ >= kNone || kv_floats_ >= kNone || scores_floats_ >= kNone)
    return Status::error("GLES backend: out of GPU memory: a buffer exceeds 2^32 floats");
  return Status::ok();
}

// Every tensor of the file: PANEL16 weights one buffer each, the row-major f32 tensors packed into `params`.
Status GlesBackendImpl::upload_weights() {
  // weights: PANEL16 tensors one buffer each; row-major f32 tensors packed into `params`
  const auto& tensors = file_->tensors();
  weight_buf_.assign(tensors.size(), 0);
  param_off_.assign(tensors.size(), kNone);
  size_t poff = 0;
  for (size_t i = 0; i < tensors.size(); ++i) {
    const auto& t = tensors[i];
    if (t.layout == kernels::Layout::panel16) continue;
    if (t.dtype != format::DType::f32)
      return Status::error("GLES backend: tensor '" + t.name + "' is row-major but not f32");
    param_off_[i] = static_cast<uint32_t>(poff);
    poff += round_up(static_cast<size_t>(t.elements()), 16);
    if (poff >= kNone) return Status::error("GLES backend: out of GPU memory: the f32 tensors exceed 2^32 floats");
  }
  params_floats_ = poff;
  if (Status s = make_buffer("the f32 tensors (biases, norms, tables)", params_floats_ * 4, nullptr, GL_STATIC_DRAW,
                             params_);
      !s)
    return s;
  glBindBuffer(GL_COPY_WRITE_BUFFER, params_);
  for (size_t i = 0; i < tensors.size(); ++i) {
    const auto& t = tensors[i];
    if (param_off_[i] == kNone) continue;
    glBufferSubData(GL_COPY_WRITE_BUFFER, static_cast<GLintptr>(param_off_[i]) * 4,
                    static_cast<GLsizeiptr>(t.elements() * 4), t.data);
  }
  glBindBuffer(GL_COPY_WRITE_BUFFER, 0);
  for (size_t i = 0; i < tensors.size(); ++i) {
    const auto& t = tensors[i];
    if (t.layout != kernels::Layout::panel16) continue;
    const std::string what = "weight '" + t.name + "'";
    if (Status s = make_buffer(what.c_str(), static_cast<size_t>(t.nbytes), t.data, GL_STATIC_DRAW, weight_buf_[i]); !s)
      return s;
  }
  const format::TensorView* rc = file_->find("rope.cos");
  const format::TensorView* rs = file_->find("rope.sin");
  if (!rc || !rs || rc->layout != kernels::Layout::row_major || rs->layout != kernels::Layout::row_major ||
      rc->shape[1] * 2 != dh_ || rs->shape[1] * 2 != dh_)
    return Status::error("GLES backend: missing or mistyped tensors: rope.cos / rope.sin");
  rope_cos_ = param_off_[static_cast<size_t>(tensor_index(rc))];
  rope_sin_ = param_off_[static_cast<size_t>(tensor_index(rs))];
  rope_ld_ = static_cast<uint32_t>(rc->shape[1]);
  rope_rows_ = static_cast<size_t>(rc->shape[0]);
  return Status::ok();
}

Status GlesBackendImpl::init() {
  auto c = GlesContext::create();
  if (!c) return c.status();
  ctx_ = std::move(c.value());
  if (!ctx_->acquire()) return Status::error("GLES backend: cannot make the new context current");
  const auto& caps = ctx_->caps();
  Requirements req;
  req.shared_bytes = static_cast<int64_t>(kMaxSharedBytes);
  req.invocations = static_cast<int>(kElemThreads);
  req.group_x = static_cast<int>(kElemThreads);
  req.group_y = 16;
  req.ssbo_blocks = kMaxBlocksPerKernel;
  if (Status s = ctx_->check_requirements(req); !s) return s;
  if (opt_.threads < 1 || opt_.threads > kMaxThreads)
    return Status::error("threads = " + std::to_string(opt_.threads) + ", expected 1.." + std::to_string(kMaxThreads));

  const auto& pc = cfg_.predictor;
  heads_ = pc.heads;
  dh_ = pc.dim_head;
  I_ = heads_ * dh_;
  // the world model's query grid takes P more slots after the actions (backend.h BackendOptions::world_model)
  cap_ = size_t{pc.context_length} + pc.horizon + (opt_.world_model ? pc.context_length : 0);
  depth_ = pc.depth;

  // kernels
  for (size_t k = 0; k < kKernelCount; ++k) {
    const KernelSource& src = kernel_source(static_cast<Kernel>(k));
    const std::string arg_defines = kernel_arg_defines(src.args());
    if (Status s = compile(src.name, src.defines, arg_defines.c_str(), src.body, prog_[k]); !s) return s;
  }

  if (Status s = plan_activations(); !s) return s;
  if (Status s = upload_weights(); !s) return s;

  // zero the activations and the cache (as the CPU arena), then check that everything landed
  if (Status s = zero(act_, act_floats_); !s) return s;
  if (Status s = zero(kv_, kv_floats_); !s) return s;
  if (Status s = zero(scores_, scores_floats_); !s) return s;
  glFinish();
  if (const GLenum err = glGetError(); err != GL_NO_ERROR)
    return Status::error(std::string("GLES backend: uploading the weights and zeroing the buffers failed with ") +
                         gl_error_name(err) + (err == GL_OUT_OF_MEMORY ? " (out of GPU memory)" : ""));

  timer_.init(*ctx_);
  if (Status s = timing_from_environment(); !s) return s;
  // Test hook: LEWAM_GLES_TEST_RESET_AFTER=N simulates a context reset at the N-th sync()/download(), for tests
  // of what a policy or the control loop does when the GPU is lost (llvmpipe never loses a context).
  if (const char* env = std::getenv("LEWAM_GLES_TEST_RESET_AFTER"); env && *env) {
    char* end = nullptr;
    const long n = std::strtol(env, &end, 10);
    if (*end != '\0' || n < 1)
      return Status::error("LEWAM_GLES_TEST_RESET_AFTER = '" + std::string(env) + "', expected a count >= 1");
    reset_after_ = n;
  }

  // CPU preprocessing (cheap next to the GPU work; docs/gles.md) into a host buffer, uploaded to enc_input
  pre_ = std::make_unique<CpuPreprocessor>(cfg_);
  pre_out_.assign(buffer_floats(cfg_, Buf::enc_input), 0.0f);
  if (opt_.threads > 1) pool_ = std::make_unique<kernels::ThreadPool>(opt_.threads, opt_.first_cpu);

  name_ = "gles (" + caps.gl_renderer + ", " + caps.gl_version + ")";
  ctx_->release();
  return Status::ok();
}

GlesBackendImpl::~GlesBackendImpl() {
  pool_.reset();
  if (!ctx_ || !ctx_->acquire()) return;  // a context current elsewhere: destroying it frees its objects
  for (auto& p : prog_)
    if (p.id) glDeleteProgram(p.id);
  for (GLuint b : weight_buf_)
    if (b) glDeleteBuffers(1, &b);
  for (GLuint b : {act_, kv_, scores_, params_})
    if (b) glDeleteBuffers(1, &b);
  timer_.destroy();
  ctx_->release();
}

Status GlesBackendImpl::compile_kernel_for_test(const char* name, const char* source) {
  if (!ctx_->acquire()) return Status::error("GLES backend: cannot make the context current");
  Program p;
  Status s = compile(name, "", "", source, p);
  if (p.id) glDeleteProgram(p.id);
  ctx_->release();
  return s;
}

Status GlesBackendImpl::allocate_buffer_for_test(const char* what, int64_t bytes) {
  if (!ctx_->acquire()) return Status::error("GLES backend: cannot make the context current");
  GLuint b = 0;
  Status s = bytes < 0 ? Status::error("negative size") : make_buffer(what, static_cast<size_t>(bytes), nullptr,
                                                                      GL_DYNAMIC_COPY, b);
  if (b) glDeleteBuffers(1, &b);
  ctx_->release();
  return s;
}

// ------------------------------------------------------------------------------------------------------------------
// op plumbing

void GlesBackendImpl::fail(const char* fmt, ...) noexcept {
  if (failed_) return;
  failed_ = true;
  va_list ap;
  va_start(ap, fmt);
  std::vsnprintf(failure_, sizeof failure_, fmt, ap);
  va_end(ap);
}

bool GlesBackendImpl::current() noexcept {
  if (failed_) return false;
  if (!ctx_->acquire()) {
    fail("GLES backend: cannot make the GLES context current on this thread (eglMakeCurrent failed; is it current "
         "on another thread?)");
    return false;
  }
  return true;
}

bool GlesBackendImpl::ready() noexcept {
  if (!current()) return false;
  timer_.op();
  return true;
}

int GlesBackendImpl::tensor_index(const format::TensorView* t) const noexcept {
  const auto& ts = file_->tensors();
  if (!t || ts.empty() || t < ts.data() || t >= ts.data() + ts.size()) return -1;
  return static_cast<int>(t - ts.data());
}

bool GlesBackendImpl::view(View v, size_t rows, size_t cols, const char* op, const char* operand,
                           uint32_t& off) noexcept {
  if (!v.present() || static_cast<size_t>(v.buf) >= kBufCount) {
    fail("GLES backend: %s: operand %s is absent", op, operand);
    return false;
  }
  const size_t b = static_cast<size_t>(v.buf);
  if (rows > 1 && v.ld < cols) {
    fail("GLES backend: %s: operand %s (%s) has row stride %zu < %zu columns", op, operand, buf_name(v.buf), v.ld,
         cols);
    return false;
  }
  const size_t end = rows == 0 || cols == 0 ? v.offset : v.offset + (rows - 1) * v.ld + cols;
  if (end > size_[b]) {
    fail("GLES backend: %s: operand %s reaches float %zu of %s, which holds %zu", op, operand, end, buf_name(v.buf),
         size_[b]);
    return false;
  }
  off = static_cast<uint32_t>(base_[b] + v.offset);
  return true;
}

bool GlesBackendImpl::param(TensorRef t, size_t floats, const char* op, uint32_t& off) noexcept {
  if (!t.present()) {
    off = kNone;
    return true;
  }
  const int i = tensor_index(t.t);
  if (i < 0 || param_off_[static_cast<size_t>(i)] == kNone) {
    fail("GLES backend: %s: tensor '%s' is not an f32 row-major tensor of this weight file", op,
         t.t->name.c_str());
    return false;
  }
  if (t.offset + floats > t.t->elements()) {
    fail("GLES backend: %s: tensor '%s' has %llu elements, the op reads up to %zu", op, t.t->name.c_str(),
         static_cast<unsigned long long>(t.t->elements()), t.offset + floats);
    return false;
  }
  off = param_off_[static_cast<size_t>(i)] + static_cast<uint32_t>(t.offset);
  return true;
}

void GlesBackendImpl::bind(unsigned slot, GLuint buf) noexcept {
  if (bound_[slot] == buf) return;
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, slot, buf);
  bound_[slot] = buf;
}

void GlesBackendImpl::dispatch_packed(Kernel k, ArgNamesFn args, const PackedArgs& p, GLuint gx, GLuint gy,
                                      GLuint gz) noexcept {
  const KernelSource& src = kernel_source(k);
  if (src.args != args) {
    fail("GLES backend: kernel '%s' dispatched with the arguments of another kernel", src.name);
    return;
  }
  if (gx == 0 || gy == 0 || gz == 0) return;
  const Program& prog = prog_[static_cast<size_t>(k)];
  if (cur_prog_ != prog.id) {
    glUseProgram(prog.id);
    cur_prog_ = prog.id;
  }
  if (p.nu) glUniform1uiv(prog.loc_u, p.nu, p.u);
  if (p.nf) glUniform1fv(prog.loc_f, p.nf, p.f);
  glDispatchCompute(gx, gy, gz);
  glMemoryBarrier(GL_SHADER_STORAGE_BARRIER_BIT);
}

bool GlesBackendImpl::check_health(const char* where) noexcept {
  if (failed_) return false;
  GLenum reset = GL_NO_ERROR;
  if (reset_after_ > 0 && ++health_checks_ >= reset_after_) simulated_reset_ = true;
  if (simulated_reset_)
    reset = GL_UNKNOWN_CONTEXT_RESET_KHR;
  else if (ctx_->ext().get_graphics_reset_status)
    reset = ctx_->ext().get_graphics_reset_status();
  if (reset != GL_NO_ERROR) {
    fail("GLES backend: GPU context lost at %s: glGetGraphicsResetStatus reports %s%s; the backend must be "
         "recreated",
         where, reset_name(reset), simulated_reset_ ? " (simulated by the test hook)" : "");
    return false;
  }
  if (const GLenum err = glGetError(); err != GL_NO_ERROR) {
    fail("GLES backend: %s (0x%04x) from the ops before %s%s", gl_error_name(err), static_cast<unsigned>(err), where,
         err == GL_OUT_OF_MEMORY ? " (out of GPU memory)" : "");
    return false;
  }
  return true;
}

// ------------------------------------------------------------------------------------------------------------------
// stage timing (gles_timing.h)

// LEWAM_GLES_TIMING=off|query|finish overrides the default mode (query where the driver has the extension): finish
// for a driver without it, off to leave out even the queries.
Status GlesBackendImpl::timing_from_environment() {
  const char* env = std::getenv("LEWAM_GLES_TIMING");
  if (!env || !*env) return Status::ok();
  const std::string m = env;
  if (m == "off") {
    timer_.set_mode(TimingMode::off);
  } else if (m == "finish") {
    timer_.set_mode(TimingMode::finish);
  } else if (m == "query") {
    if (!timer_.set_mode(TimingMode::query))
      return Status::error("LEWAM_GLES_TIMING=query, but " + ctx_->caps().gl_renderer +
                           " has no GL_EXT_disjoint_timer_query");
  } else {
    return Status::error("LEWAM_GLES_TIMING = '" + m + "', expected off, query or finish");
  }
  return Status::ok();
}

void GlesBackendImpl::begin_stage(Stage s, int step) noexcept {
  if (timer_.mode() != TimingMode::off && current()) timer_.begin_stage(s, step);
}

bool GlesBackendImpl::set_timing(TimingMode mode) noexcept {
  if (mode == TimingMode::query && !timer_.has_queries()) return false;
  if (!current()) return false;
  return timer_.set_mode(mode);
}

const GpuStageTimings& GlesBackendImpl::gpu_stage_timings() noexcept {
  static const GpuStageTimings none{};
  if (!current()) return none;
  return timer_.collect();
}

// ------------------------------------------------------------------------------------------------------------------
// host transfers

void GlesBackendImpl::upload(View dst, const float* src, size_t rows, size_t cols) noexcept {
  if (!ready()) return;
  uint32_t off = 0;
  if (!view(dst, rows, cols, "upload", "dst", off) || rows == 0 || cols == 0) return;
  glMemoryBarrier(GL_BUFFER_UPDATE_BARRIER_BIT);  // after the shader writes to the same floats
  glBindBuffer(GL_COPY_WRITE_BUFFER, act_);
  if (rows == 1 || dst.ld == cols) {
    glBufferSubData(GL_COPY_WRITE_BUFFER, static_cast<GLintptr>(off) * 4, static_cast<GLsizeiptr>(rows * cols * 4),
                    src);
  } else {
    for (size_t r = 0; r < rows; ++r)
      glBufferSubData(GL_COPY_WRITE_BUFFER, static_cast<GLintptr>(off + r * dst.ld) * 4,
                      static_cast<GLsizeiptr>(cols * 4), src + r * cols);
  }
  glBindBuffer(GL_COPY_WRITE_BUFFER, 0);
}

bool GlesBackendImpl::download(float* dst, View src, size_t rows, size_t cols) noexcept {
  if (!current()) return false;  // reads only: a paused segment stays paused
  uint32_t off = 0;
  if (!view(src, rows, cols, "download", "src", off)) return false;
  if (rows > 0 && cols > 0) {
    const size_t span = (rows - 1) * src.ld + cols;
    glMemoryBarrier(GL_BUFFER_UPDATE_BARRIER_BIT);
    glBindBuffer(GL_COPY_READ_BUFFER, act_);
    const void* mapped = glMapBufferRange(GL_COPY_READ_BUFFER, static_cast<GLintptr>(off) * 4,
                                          static_cast<GLsizeiptr>(span * 4), GL_MAP_READ_BIT);
    if (mapped) {
      const float* p = static_cast<const float*>(mapped);
      for (size_t r = 0; r < rows; ++r) std::memcpy(dst + r * cols, p + r * src.ld, cols * sizeof(float));
      glUnmapBuffer(GL_COPY_READ_BUFFER);
    }
    glBindBuffer(GL_COPY_READ_BUFFER, 0);
    timer_.host_wait();
    if (!check_health("download")) return false;
    if (!mapped) {
      fail("GLES backend: download: glMapBufferRange of %zu floats of %s failed", span, buf_name(src.buf));
      return false;
    }
  } else if (!check_health("download")) {
    return false;
  }
  ctx_->release();
  return true;
}

bool GlesBackendImpl::sync() noexcept {
  if (!current()) return false;
  glFinish();
  timer_.host_wait();
  // The context stays current (the graph syncs after every stage); download() releases it, so the next inference
  // may run on another thread.
  return check_health("sync");
}

// ------------------------------------------------------------------------------------------------------------------
// ops

void GlesBackendImpl::preprocess(const ImageView& head, const ImageView& left, const ImageView& right,
                                 View enc_input) noexcept {
  if (!ready()) return;
  const auto t0 = Clock::now();
  pre_->run(head, left, right, pre_out_.data(), pool_.get(), opt_.min_parallel_work);
  upload(enc_input, pre_out_.data(), 1, pre_out_.size());
  timer_.add_host_preprocess(Clock::now() - t0);
}

void GlesBackendImpl::patchify(View img, View patches) noexcept {
  if (!ready()) return;
  const size_t S = cfg_.encoder.image_size, ps = cfg_.encoder.patch_size, ch = cfg_.encoder.channels;
  const size_t grid = S / ps, Pe = grid * grid, Kp = ch * ps * ps;
  uint32_t io = 0, po = 0;
  if (!view(img, 1, ch * S * S, "patchify", "img", io) || !view(patches, Pe, Kp, "patchify", "patches", po)) return;
  const PatchifyArgs a{.S = S, .PS = ps, .GRID = grid, .IMG_OFF = io, .P_OFF = po, .LDP = patches.ld, .CH = ch};
  bind(kBindAct, act_);
  dispatch_1d(Kernel::patchify, a, (Pe * Kp + kElemThreads - 1) / kElemThreads);
}

void GlesBackendImpl::linear(View x, size_t m, TensorRef w, TensorRef bias, Epi op, View gate, View y) noexcept {
  if (!ready()) return;
  const int wi = tensor_index(w.t);
  if (wi < 0 || weight_buf_[static_cast<size_t>(wi)] == 0) {
    fail("GLES backend: linear: weight '%s' is not a PANEL16 tensor of this weight file", w.t ? w.t->name.c_str() : "(null)");
    return;
  }
  const size_t n = w.t->shape[0], k = w.t->shape[1], kp = (k + 1) / 2 * 2;
  uint32_t xo = 0, yo = 0, go = kNone, bo = kNone;
  if (!view(x, m, k, "linear", "x", xo) || !view(y, m, n, "linear", "y", yo)) return;
  if (op == Epi::gated_add && !view(gate, 1, n, "linear", "gate", go)) return;
  if (!param(bias, n, "linear", bo)) return;
  const bool bf16 = w.t->dtype == format::DType::bf16;
  const bool small = m <= 16;
  const Kernel kern = bf16 ? (small ? Kernel::gemm_bf16_m16 : Kernel::gemm_bf16_m64)
                           : (small ? Kernel::gemm_f32_m16 : Kernel::gemm_f32_m64);
  const size_t tm = small ? 16 : 64;
  const GemmArgs a{.M = m, .N = n, .K = k, .KP = kp, .X_OFF = xo, .LDX = x.ld, .Y_OFF = yo, .LDY = y.ld,
                   .GATE_OFF = go, .BIAS_OFF = bo, .OP = op};
  bind(kBindAct, act_);
  bind(kBindSrc, weight_buf_[static_cast<size_t>(wi)]);
  bind(kBindParams, params_);
  dispatch(kern, a, static_cast<GLuint>((n + kGemmTn - 1) / kGemmTn), static_cast<GLuint>((m + tm - 1) / tm), 1);
}

void GlesBackendImpl::add_table(View y, size_t rows, size_t n, TensorRef t) noexcept {
  if (!ready()) return;
  uint32_t yo = 0, to = 0;
  if (!view(y, rows, n, "add_table", "y", yo) || !param(t, rows * n, "add_table", to)) return;
  if (to == kNone) {
    fail("GLES backend: add_table: no table");
    return;
  }
  bind(kBindAct, act_);
  bind(kBindParams, params_);
  dispatch_1d(Kernel::add_table, AddTableArgs{.ROWS = rows, .N = n, .Y_OFF = yo, .LDY = y.ld, .T_OFF = to},
              (rows * n + kElemThreads - 1) / kElemThreads);
}

void GlesBackendImpl::layernorm(View x, View y, size_t rows, size_t n, float eps, TensorRef w, TensorRef b,
                                View shift, View scale) noexcept {
  if (!ready()) return;
  uint32_t xo = 0, yo = 0, wo = kNone, bo = kNone, so = kNone, co = kNone;
  if (!view(x, rows, n, "layernorm", "x", xo) || !view(y, rows, n, "layernorm", "y", yo)) return;
  if (!param(w, n, "layernorm", wo) || !param(b, n, "layernorm", bo)) return;
  if (shift.present() && !view(shift, 1, n, "layernorm", "shift", so)) return;
  if (scale.present() && !view(scale, 1, n, "layernorm", "scale", co)) return;
  if (rows == 0 || n == 0) return;
  const LayernormArgs a{.ROWS = rows, .N = n, .X_OFF = xo, .LDX = x.ld, .Y_OFF = yo, .LDY = y.ld, .W_OFF = wo,
                        .B_OFF = bo, .SHIFT_OFF = so, .SCALE_OFF = co, .EPS = eps};
  bind(kBindAct, act_);
  bind(kBindParams, params_);
  dispatch_1d(Kernel::layernorm, a, std::min<size_t>(rows, 65535));
}

void GlesBackendImpl::fuse_accumulate(View feat, View acc, size_t rows, size_t n, float eps, TensorRef w,
                                      bool first) noexcept {
  if (!ready()) return;
  uint32_t fo = 0, ao = 0, wo = kNone;
  if (!view(feat, rows, n, "fuse_accumulate", "feat", fo) || !view(acc, rows, n, "fuse_accumulate", "acc", ao) ||
      !param(w, n, "fuse_accumulate", wo))
    return;
  if (wo == kNone) {
    fail("GLES backend: fuse_accumulate: no layer weights");
    return;
  }
  if (rows == 0 || n == 0) return;
  const FuseArgs a{.ROWS = rows, .N = n, .F_OFF = fo, .LDF = feat.ld, .A_OFF = ao, .LDA = acc.ld, .W_OFF = wo,
                   .FIRST = first, .EPS = eps};
  bind(kBindAct, act_);
  bind(kBindParams, params_);
  dispatch_1d(Kernel::fuse_accumulate, a, std::min<size_t>(rows, 65535));
}

void GlesBackendImpl::cond_embed(View cond, size_t rows, size_t n, TensorRef time, TensorRef task) noexcept {
  if (!ready()) return;
  uint32_t co = 0, to = kNone, ko = kNone;
  if (!view(cond, rows, n, "cond_embed", "cond", co) || !param(time, rows * n, "cond_embed", to) ||
      !param(task, n, "cond_embed", ko))
    return;
  if (to == kNone || ko == kNone) {
    fail("GLES backend: cond_embed: missing time or task table");
    return;
  }
  const CondEmbedArgs a{.ROWS = rows, .N = n, .C_OFF = co, .LDC = cond.ld, .T_OFF = to, .K_OFF = ko};
  bind(kBindAct, act_);
  bind(kBindParams, params_);
  dispatch_1d(Kernel::cond_embed, a, (rows * n + kElemThreads - 1) / kElemThreads);
}

void GlesBackendImpl::attention(size_t heads, size_t tq, size_t tk, size_t dh, uint32_t q_off, size_t ldq,
                                GLuint kv_buf, uint32_t k_off, size_t ldk, size_t kh, uint32_t v_off, size_t ldv,
                                size_t vh, uint32_t o_off, size_t ldo, size_t vb, size_t vs, float scale) noexcept {
  if (heads * tq * tk > scores_floats_) {
    fail("GLES backend: attention of %zu heads × %zu queries × %zu keys exceeds the planned scores buffer (%zu)",
         heads, tq, tk, scores_floats_);
    return;
  }
  if (tq == 0 || tk == 0 || heads == 0) return;
  const uint32_t s_ld = static_cast<uint32_t>(tk), s_h = static_cast<uint32_t>(tq * tk);
  bind(kBindAct, act_);
  bind(kBindSrc, kv_buf);
  bind(kBindAux, scores_);
  const AttnScoresArgs sa{.TQ = tq, .TK = tk, .DH = dh, .Q_OFF = q_off, .LDQ = ldq, .QH = dh, .K_OFF = k_off,
                          .LDK = ldk, .KH = kh, .S_LD = s_ld, .S_H = s_h};
  dispatch(Kernel::attn_scores, sa, static_cast<GLuint>((tk + kAttnTile - 1) / kAttnTile),
           static_cast<GLuint>((tq + kAttnTile - 1) / kAttnTile), static_cast<GLuint>(heads));
  const SoftmaxArgs ma{.ROWS = heads * tq, .TQ = tq, .TK = tk, .S_LD = s_ld, .S_H = s_h, .VB = vb, .VS = vs,
                       .SCALE = scale};
  dispatch_1d(Kernel::softmax, ma, std::min<size_t>(heads * tq, 65535));
  const AttnPvArgs pa{.TQ = tq, .TK = tk, .DH = dh, .O_OFF = o_off, .LDO = ldo, .OH = dh, .V_OFF = v_off,
                      .LDV = ldv, .VH = vh, .S_LD = s_ld, .S_H = s_h, .VB = vb, .VS = vs};
  dispatch(Kernel::attn_pv, pa, static_cast<GLuint>((dh + kAttnTile - 1) / kAttnTile),
           static_cast<GLuint>((tq + kAttnTile - 1) / kAttnTile), static_cast<GLuint>(heads));
}

void GlesBackendImpl::self_attention(View qkv, size_t T, size_t heads, size_t dh, float scale, View out) noexcept {
  if (!ready()) return;
  const size_t E = heads * dh;
  uint32_t qo = 0, oo = 0;
  if (!view(qkv, T, 3 * E, "self_attention", "qkv", qo) || !view(out, T, E, "self_attention", "out", oo)) return;
  attention(heads, T, T, dh, qo, qkv.ld, act_, qo + static_cast<uint32_t>(E), qkv.ld, dh,
            qo + static_cast<uint32_t>(2 * E), qkv.ld, dh, oo, out.ld, T, 0, scale);
}

void GlesBackendImpl::qk_norm_rope(View qkv, size_t T, float eps, TensorRef qn, TensorRef kn, size_t tok0) noexcept {
  if (!ready()) return;
  uint32_t qo = 0, qwo = kNone, kwo = kNone;
  if (!view(qkv, T, 2 * I_, "qk_norm_rope", "qkv", qo) || !param(qn, I_, "qk_norm_rope", qwo) ||
      !param(kn, I_, "qk_norm_rope", kwo))
    return;
  if (qwo == kNone || kwo == kNone) {
    fail("GLES backend: qk_norm_rope: missing q_norm / k_norm weights");
    return;
  }
  if (tok0 + T > rope_rows_) {
    fail("GLES backend: qk_norm_rope: tokens [%zu, %zu) past the %zu RoPE table rows", tok0, tok0 + T, rope_rows_);
    return;
  }
  norm_rope(qo, qkv.ld, T, eps, qwo, kwo, rope_cos_, rope_sin_, tok0);
}

void GlesBackendImpl::qk_norm_rope_table(View qkv, size_t T, float eps, TensorRef qn, TensorRef kn, TensorRef cos,
                                         TensorRef sin) noexcept {
  if (!ready()) return;
  uint32_t qo = 0, qwo = kNone, kwo = kNone, co = kNone, so = kNone;
  const size_t half = dh_ / 2;
  if (!view(qkv, T, 2 * I_, "qk_norm_rope_table", "qkv", qo) || !param(qn, I_, "qk_norm_rope_table", qwo) ||
      !param(kn, I_, "qk_norm_rope_table", kwo) || !param(cos, T * half, "qk_norm_rope_table", co) ||
      !param(sin, T * half, "qk_norm_rope_table", so))
    return;
  if (qwo == kNone || kwo == kNone || co == kNone || so == kNone) {
    fail("GLES backend: qk_norm_rope_table: missing q_norm / k_norm weights or RoPE tables");
    return;
  }
  if (cos.t->shape[1] != half || sin.t->shape[1] != half) {
    fail("GLES backend: qk_norm_rope_table: RoPE tables of %zu / %zu columns, expected %zu",
         static_cast<size_t>(cos.t->shape[1]), static_cast<size_t>(sin.t->shape[1]), half);
    return;
  }
  norm_rope(qo, qkv.ld, T, eps, qwo, kwo, co, so, 0);
}

void GlesBackendImpl::norm_rope(uint32_t qo, size_t ld, size_t T, float eps, uint32_t qwo, uint32_t kwo,
                                uint32_t cos_off, uint32_t sin_off, size_t row0) noexcept {
  if (T == 0) return;
  const auto& pc = cfg_.predictor;
  bind(kBindAct, act_);
  bind(kBindParams, params_);
  for (size_t r0 = 0; r0 < T; r0 += 65535) {  // one work group per (token, q|k)
    const size_t rows = std::min<size_t>(T - r0, 65535);
    const QkNormRopeArgs a{.T = rows, .I = I_, .HEADS = heads_, .DH = dh_, .QKV_OFF = qo + static_cast<uint32_t>(r0 * ld),
                           .LD = ld, .QW_OFF = qwo, .KW_OFF = kwo, .COS_OFF = cos_off, .SIN_OFF = sin_off,
                           .TOK0 = row0 + r0, .RDT = pc.rope_dt, .RDH = pc.rope_dh, .RDW = pc.rope_dw,
                           .TAB_LD = rope_ld_, .EPS = eps};
    dispatch(Kernel::qk_norm_rope, a, static_cast<GLuint>(rows), 2, 1);
  }
}

void GlesBackendImpl::kv_write(size_t layer, View qkv, size_t T, size_t tok0) noexcept {
  if (!ready()) return;
  uint32_t qo = 0;
  if (!view(qkv, T, 3 * I_, "kv_write", "qkv", qo)) return;
  if (layer >= depth_ || tok0 + T > cap_) {
    fail("GLES backend: kv_write: layer %zu / tokens [%zu, %zu) outside the cache (%zu layers, %zu slots)", layer,
         tok0, tok0 + T, depth_, cap_);
    return;
  }
  const KvWriteArgs a{.T = T, .I = I_, .DH = dh_, .QKV_OFF = qo, .LD = qkv.ld, .LAYER_OFF = layer * 2 * heads_ * cap_ * dh_,
                      .CAP = cap_, .TOK0 = tok0, .HEADS = heads_};
  bind(kBindAct, act_);
  bind(kBindAux, kv_);
  dispatch_1d(Kernel::kv_write, a, (2 * T * I_ + kElemThreads - 1) / kElemThreads);
}

void GlesBackendImpl::cached_attention(size_t layer, View qkv, size_t T, size_t tok0, View out) noexcept {
  cached_attention_at(layer, qkv, T, tok0, out, true);
}

void GlesBackendImpl::cached_attention_full(size_t layer, View qkv, size_t T, size_t tok0, View out) noexcept {
  cached_attention_at(layer, qkv, T, tok0, out, false);
}

void GlesBackendImpl::cached_attention_at(size_t layer, View qkv, size_t T, size_t tok0, View out,
                                          bool causal) noexcept {
  if (!ready()) return;
  uint32_t qo = 0, oo = 0;
  if (!view(qkv, T, I_, "cached_attention", "qkv", qo) || !view(out, T, I_, "cached_attention", "out", oo)) return;
  if (layer >= depth_ || tok0 + T > cap_) {
    fail("GLES backend: cached_attention: layer %zu / tokens [%zu, %zu) outside the cache", layer, tok0, tok0 + T);
    return;
  }
  const size_t tk = tok0 + T;
  const uint32_t k_off = static_cast<uint32_t>(layer * 2 * heads_ * cap_ * dh_);
  const uint32_t v_off = k_off + static_cast<uint32_t>(heads_ * cap_ * dh_);
  // tok0 = 0 or not causal: every query sees all tk keys; else query i sees keys [0, tok0 + i] (kernels::attention
  // causal_base)
  const bool masked = causal && tok0 != 0;
  const size_t vb = masked ? tok0 + 1 : tk, vs = masked ? 1 : 0;
  const float scale = 1.0f / std::sqrt(static_cast<float>(dh_));
  attention(heads_, T, tk, dh_, qo, qkv.ld, kv_, k_off, dh_, cap_ * dh_, v_off, dh_, cap_ * dh_, oo, out.ld, vb, vs,
            scale);
}

void GlesBackendImpl::axpy(View x, View v, size_t n, float dt) noexcept {
  if (!ready()) return;
  uint32_t xo = 0, vo = 0;
  if (!view(x, 1, n, "axpy", "x", xo) || !view(v, 1, n, "axpy", "v", vo)) return;
  bind(kBindAct, act_);
  dispatch_1d(Kernel::axpy, AxpyArgs{.N = n, .X_OFF = xo, .V_OFF = vo, .DT = dt}, (n + kElemThreads - 1) / kElemThreads);
}

void GlesBackendImpl::guided_update(View x, View v, View y, View w, size_t rows, size_t cols, float sigma, float g,
                                    float dt) noexcept {
  if (!ready()) return;
  uint32_t xo = 0, vo = 0, yo = 0, wo = 0;
  if (!view(x, rows, cols, "guided_update", "x", xo) || !view(v, rows, cols, "guided_update", "v", vo) ||
      !view(y, rows, cols, "guided_update", "y", yo) || !view(w, 1, rows, "guided_update", "w", wo))
    return;
  const GuidedArgs a{.ROWS = rows, .COLS = cols, .X_OFF = xo, .LDX = x.ld, .V_OFF = vo, .LDV = v.ld, .Y_OFF = yo,
                     .LDY = y.ld, .W_OFF = wo, .SIGMA = sigma, .G = g, .DT = dt};
  bind(kBindAct, act_);
  dispatch_1d(Kernel::guided_update, a, (rows * cols + kElemThreads - 1) / kElemThreads);
}

}  // namespace

Result<std::unique_ptr<GlesBackend>> create(const ModelConfig& cfg, const format::WeightFile& file,
                                            const BackendOptions& options, const TestHooks& hooks) {
  using R = Result<std::unique_ptr<GlesBackend>>;
  auto b = std::make_unique<GlesBackendImpl>(cfg, file, options, hooks);
  if (Status s = b->init(); !s) return R(s);
  return R(std::unique_ptr<GlesBackend>(std::move(b)));
}

}  // namespace gles

Result<std::unique_ptr<Backend>> create_gles_backend(const ModelConfig& cfg, const format::WeightFile& file,
                                                     const BackendOptions& options) {
  using R = Result<std::unique_ptr<Backend>>;
  if (cfg.weight_dtype == WeightDtype::int8)
    return R::failure("the GLES backend does not run int8 weight files (" + file.path() +
                      "): use --backend cpu, or export the checkpoint with --dtype bf16 or f32 for the GPU");
  auto r = gles::create(cfg, file, options);
  if (!r) return R(r.status());
  return R(std::unique_ptr<Backend>(std::move(r.value())));
}

bool gles_hardware_gpu_available() noexcept {
  // The answer cannot change while the process runs: probe once (a context costs tens of milliseconds).
  static const bool available = [] {
    try {
      return gles::probe_hardware_gpu();
    } catch (...) {
      return false;
    }
  }();
  return available;
}

}  // namespace lewam::model
