// The config block codec, the tensor table of model_config.h and the config sanity rules.
#include <algorithm>
#include <cmath>
#include <cstring>
#include <sstream>
#include <type_traits>

#include "lewam/format/file_layout.h"
#include "lewam/format/weight_file.h"

namespace lewam::format {

size_t dtype_bytes(DType d) { return d == DType::bf16 ? 2 : d == DType::i8 ? 1 : 4; }

uint64_t TensorView::elements() const {
  uint64_t n = 1;
  for (uint32_t i = 0; i < ndim && i < kMaxDims; ++i) n *= shape[i];
  return n;
}

// ---------------------------------------------------------------------------------------------------------------
// Config block: one visitor lists the fields in on-disk order, used by both encoder and decoder so they cannot drift.
namespace {

template <class Cfg, class F>
void visit_config(Cfg& c, F&& f) {
  f(c.weight_dtype);
  f(c.action_mode);
  f(c.execute_steps);
  auto& e = c.encoder;
  f(e.image_size), f(e.patch_size), f(e.channels), f(e.hidden), f(e.layers), f(e.heads), f(e.mlp);
  f(e.ln_eps), f(e.image_mean), f(e.image_std);
  auto& p = c.predictor;
  f(p.token_dim), f(p.heads), f(p.dim_head), f(p.mlp), f(p.depth), f(p.action_dim), f(p.horizon), f(p.num_tasks);
  f(p.context_length), f(p.grid_h), f(p.grid_w), f(p.rope_theta), f(p.rope_dt), f(p.rope_dh), f(p.rope_dw);
  f(p.fusion_enabled), f(p.fusion_layers), f(p.time_freq_dim);
  f(p.norm_eps), f(p.attn_ln_eps), f(p.qk_norm_eps), f(p.final_ln_eps), f(p.fuse_eps);
  auto& v = c.canvas;
  f(v.canvas_h), f(v.canvas_w), f(v.head_h), f(v.head_w), f(v.wrist_h), f(v.wrist_w);
  auto& s = c.schedule;
  f(s.steps), f(s.shift), f(s.num_train_timesteps);
  f(c.arena_bytes);
}

template <class T>
constexpr size_t field_bytes() {
  return sizeof(T) == 8 ? 8 : 4;
}

uint32_t compute_config_bytes() {
  ModelConfig c;
  uint32_t n = 0;
  visit_config(c, [&](auto& field) { n += static_cast<uint32_t>(field_bytes<std::remove_reference_t<decltype(field)>>()); });
  return n;
}

}  // namespace

const uint32_t kConfigBytesV1 = compute_config_bytes();

std::vector<uint8_t> encode_config(const ModelConfig& cfg) {
  std::vector<uint8_t> out;
  out.reserve(kConfigBytesV1);
  ModelConfig c = cfg;
  visit_config(c, [&](auto& field) {
    using T = std::remove_reference_t<decltype(field)>;
    uint8_t b[8];
    if constexpr (std::is_same_v<T, float>) {
      uint32_t u;
      std::memcpy(&u, &field, 4);
      store_u32(b, u);
      out.insert(out.end(), b, b + 4);
    } else if constexpr (sizeof(T) == 8) {
      store_u64(b, static_cast<uint64_t>(field));
      out.insert(out.end(), b, b + 8);
    } else {
      store_u32(b, static_cast<uint32_t>(field));
      out.insert(out.end(), b, b + 4);
    }
  });
  return out;
}

ModelConfig decode_config(const uint8_t* p, size_t n) {
  ModelConfig c;
  size_t pos = 0;
  visit_config(c, [&](auto& field) {
    using T = std::remove_reference_t<decltype(field)>;
    constexpr size_t w = field_bytes<T>();
    if (pos + w > n) return;
    if constexpr (std::is_same_v<T, float>) {
      const uint32_t u = load_u32(p + pos);
      std::memcpy(&field, &u, 4);
    } else if constexpr (sizeof(T) == 8) {
      field = static_cast<T>(load_u64(p + pos));
    } else {
      field = static_cast<T>(load_u32(p + pos));
    }
    pos += w;
  });
  return c;
}

void reseal_header(uint8_t* h) { store_u32(h + hdr::header_crc, crc32c(h, hdr::header_crc)); }

// ---------------------------------------------------------------------------------------------------------------
Result<RopeSplit> rope_split(uint32_t dim_head) {
  if (dim_head < 6)
    return Result<RopeSplit>::failure("predictor.dim_head = " + std::to_string(dim_head) +
                                      ": 3D RoPE needs dim_head >= 6");
  if (dim_head % 2 != 0)
    return Result<RopeSplit>::failure("predictor.dim_head = " + std::to_string(dim_head) +
                                      ": must be even (3D RoPE rotates pairs; upstream fails for odd head dims)");
  auto even_at_most = [](uint32_t v) { return v % 2 == 0 ? v : v - 1; };
  RopeSplit s;
  s.t = even_at_most(std::max<uint32_t>(2, dim_head / 3));
  const uint32_t rem = dim_head - s.t;
  s.h = even_at_most(std::max<uint32_t>(2, rem / 2));
  s.w = dim_head - s.t - s.h;
  if (s.w % 2 != 0) {  // unreachable for even dim_head; kept to mirror the upstream rule
    if (s.h > 2) {
      s.h -= 2;
      s.w += 2;
    } else if (s.t > 2) {
      s.t -= 2;
      s.w += 2;
    }
  }
  if (s.w < 2) return Result<RopeSplit>::failure("predictor.dim_head = " + std::to_string(dim_head) + ": cannot split");
  return s;
}

// ---------------------------------------------------------------------------------------------------------------
std::vector<TensorSpec> expected_tensors(const ModelConfig& cfg) {
  const bool int8 = cfg.weight_dtype == WeightDtype::int8;
  const DType W = cfg.weight_dtype == WeightDtype::bf16 ? DType::bf16 : DType::f32;
  const auto& e = cfg.encoder;
  const auto& p = cfg.predictor;
  const uint64_t E = e.hidden, Fe = e.mlp, ps = e.patch_size, C = e.channels;
  const uint64_t grid = e.patch_size ? e.image_size / e.patch_size : 0;
  const uint64_t Pe = grid * grid;
  const uint64_t D = p.token_dim, I = uint64_t(p.heads) * p.dim_head, F = p.mlp, A = p.action_dim;
  const uint64_t H = p.horizon, NT = p.num_tasks, P = p.context_length, S = cfg.schedule.steps;

  std::vector<TensorSpec> t;
  auto packed = [&](std::string name, uint64_t n, uint64_t k) {
    t.push_back({std::move(name), W, Layout::panel16, {n, k}});
  };
  auto vec = [&](std::string name, std::vector<uint64_t> shape) {
    t.push_back({std::move(name), DType::f32, Layout::row_major, std::move(shape)});
  };
  auto linear = [&](const std::string& base, uint64_t n, uint64_t k) {
    packed(base + ".w", n, k);
    vec(base + ".b", {n});
  };
  // The big linears of the encoder and the predictor: i8 with their per-channel scales in an int8 file.
  auto qpacked = [&](const std::string& base, uint64_t n, uint64_t k) {
    if (!int8) return packed(base + ".w", n, k);
    t.push_back({base + ".w", DType::i8, Layout::panel16, {n, k}});
    vec(base + ".w_scale", {n});
  };
  auto qlinear = [&](const std::string& base, uint64_t n, uint64_t k) {
    qpacked(base, n, k);
    vec(base + ".b", {n});
  };

  packed("enc.patch.w", E, C * ps * ps);
  vec("enc.patch.b", {E});
  vec("enc.pos", {Pe, E});
  for (uint32_t l = 0; l < e.layers; ++l) {
    const std::string b = "enc." + std::to_string(l) + ".";
    vec(b + "ln1.w", {E});
    vec(b + "ln1.b", {E});
    qlinear(b + "qkv", 3 * E, E);
    qlinear(b + "proj", E, E);
    vec(b + "ln2.w", {E});
    vec(b + "ln2.b", {E});
    qlinear(b + "fc1", Fe, E);
    qlinear(b + "fc2", E, Fe);
  }
  vec("enc.ln.w", {E});
  vec("enc.ln.b", {E});
  if (p.fusion_enabled) {
    vec("fuse.weights", {p.fusion_layers, E});
    vec("fuse.post.w", {E});
    vec("fuse.post.b", {E});
  }
  qlinear("vproj.fc1", 4 * D, E);
  qlinear("vproj.fc2", D, 4 * D);
  // The action ends: bf16 in an int8 file (f32 accepted too). Their activations are the sampler's own state and its
  // velocity, too few channels for a per-row int8 scale to be harmless (docs/performance.md, fidelity).
  auto alinear = [&](const std::string& base, uint64_t n, uint64_t k) {
    if (!int8) return linear(base, n, k);
    t.push_back({base + ".w", DType::bf16, Layout::panel16, {n, k}, false, DType::f32});
    vec(base + ".b", {n});
  };
  alinear("aproj.fc1", 4 * D, A);
  alinear("aproj.fc2", D, 4 * D);
  alinear("ahead.fc1", 4 * D, D);
  alinear("ahead.fc2", A, 4 * D);
  vec("task_embed", {NT, D});
  vec("time.emb", {S + 1, D});
  for (uint32_t i = 0; i < p.depth; ++i) {
    const std::string b = "pred." + std::to_string(i) + ".";
    qlinear(b + "ada", 6 * D, D);
    vec(b + "attn_ln.w", {D});
    vec(b + "attn_ln.b", {D});
    qpacked(b + "qkv", 3 * I, D);
    vec(b + "q_norm.w", {I});
    vec(b + "k_norm.w", {I});
    qlinear(b + "out", D, I);
    qlinear(b + "fc1", F, D);
    qlinear(b + "fc2", D, F);
  }
  vec("pred.norm.w", {D});
  vec("pred.norm.b", {D});
  vec("rope.cos", {P + H, p.dim_head / 2});
  vec("rope.sin", {P + H, p.dim_head / 2});
  vec("sched.sigmas", {S + 1});
  vec("sched.dt", {S});
  vec("sched.t", {S});
  vec("action.mean", {A});
  vec("action.std", {A});
  // The world-model group (optional, all or none): the predictor's future-feature head and its query tokens.
  const size_t first_optional = t.size();
  vec("future.mask_token", {D});
  vec("future.query_pos", {P, D});
  linear("future.head.fc1", 4 * D, D);
  linear("future.head.fc2", E, 4 * D);
  vec("future.rope.cos", {H * P, p.dim_head / 2});
  vec("future.rope.sin", {H * P, p.dim_head / 2});
  for (size_t i = first_optional; i < t.size(); ++i) t[i].optional = true;
  return t;
}

// ---------------------------------------------------------------------------------------------------------------
namespace {
// Bounds that keep a hostile config from driving huge allocations or overflowing 64-bit size products.
constexpr uint32_t kMaxDim = 1u << 18;
constexpr uint32_t kMaxLayers = 1024;
constexpr uint32_t kMaxSteps = 10000;
}  // namespace

namespace {

// The problems validate_config collects, all of them before it answers.
struct ConfigErrors {
  std::vector<std::string> errs;
  void bad(const std::string& s) { errs.push_back(s); }
  void range(const char* name, uint64_t v, uint64_t lo, uint64_t hi) {
    if (v < lo || v > hi)
      bad(std::string(name) + " = " + std::to_string(v) + ", expected " + std::to_string(lo) + ".." +
          std::to_string(hi));
  }
  void positive(const char* name, float v) {
    if (!(std::isfinite(v) && v > 0.0f)) {
      std::ostringstream o;
      o << name << " = " << v << ", expected a finite value > 0";
      bad(o.str());
    }
  }
};

void check_encoder(const ModelConfig& c, ConfigErrors& x) {
  const auto& e = c.encoder;
  x.range("encoder.image_size", e.image_size, 1, 16384);
  x.range("encoder.patch_size", e.patch_size, 1, 1024);
  if (e.channels != 3) x.bad("encoder.channels = " + std::to_string(e.channels) + ", expected 3 (RGB)");
  x.range("encoder.hidden", e.hidden, 1, kMaxDim);
  x.range("encoder.layers", e.layers, 1, kMaxLayers);
  x.range("encoder.heads", e.heads, 1, kMaxDim);
  x.range("encoder.mlp", e.mlp, 1, kMaxDim);
  x.positive("encoder.ln_eps", e.ln_eps);
  x.positive("encoder.image_std", e.image_std);
  if (!std::isfinite(e.image_mean)) x.bad("encoder.image_mean is not finite");
  if (e.heads && e.hidden % e.heads != 0)
    x.bad("encoder.hidden = " + std::to_string(e.hidden) + " is not divisible by encoder.heads = " +
          std::to_string(e.heads));
  if (e.patch_size && e.image_size % e.patch_size != 0)
    x.bad("encoder.image_size = " + std::to_string(e.image_size) + " is not a multiple of encoder.patch_size = " +
          std::to_string(e.patch_size));

}

void check_predictor(const ModelConfig& c, ConfigErrors& x) {
  const auto& e = c.encoder;
  const auto& p = c.predictor;
  x.range("predictor.token_dim", p.token_dim, 1, kMaxDim);
  x.range("predictor.heads", p.heads, 1, kMaxDim);
  x.range("predictor.dim_head", p.dim_head, 1, kMaxDim);
  x.range("predictor.mlp", p.mlp, 1, kMaxDim);
  x.range("predictor.depth", p.depth, 1, kMaxLayers);
  x.range("predictor.action_dim", p.action_dim, 1, kMaxDim);
  x.range("predictor.horizon", p.horizon, 1, kMaxDim);
  x.range("predictor.num_tasks", p.num_tasks, 1, kMaxDim);
  x.range("predictor.context_length", p.context_length, 1, kMaxDim);
  x.range("predictor.grid_h", p.grid_h, 1, kMaxDim);
  x.range("predictor.grid_w", p.grid_w, 1, kMaxDim);
  if (uint64_t(p.heads) * p.dim_head > kMaxDim)
    x.bad("predictor.heads * dim_head = " + std::to_string(uint64_t(p.heads) * p.dim_head) + " is too large");
  if (uint64_t(p.grid_h) * p.grid_w != p.context_length)
    x.bad("predictor.grid_h * grid_w = " + std::to_string(p.grid_h) + " * " + std::to_string(p.grid_w) + " = " +
          std::to_string(uint64_t(p.grid_h) * p.grid_w) + ", expected context_length = " +
          std::to_string(p.context_length));
  if (e.patch_size && e.image_size % e.patch_size == 0) {
    const uint64_t g = e.image_size / e.patch_size;
    if (g * g != p.context_length)
      x.bad("encoder patch grid (" + std::to_string(e.image_size) + "/" + std::to_string(e.patch_size) + ")^2 = " +
            std::to_string(g * g) + " tokens, expected predictor.context_length = " + std::to_string(p.context_length));
    // Upstream checks only the token count; the predictor's own grid (which may differ from the encoder's, e.g.
    // 2x8 over a 4x4 patch grid) sets the RoPE positions, so it is honoured rather than rejected.
  }
  x.positive("predictor.rope_theta", p.rope_theta);
  auto split = rope_split(p.dim_head);
  if (!split) {
    x.bad(split.message());
  } else if (split->t != p.rope_dt || split->h != p.rope_dh || split->w != p.rope_dw) {
    x.bad("predictor.rope split (t,h,w) = (" + std::to_string(p.rope_dt) + "," + std::to_string(p.rope_dh) + "," +
          std::to_string(p.rope_dw) + "), expected (" + std::to_string(split->t) + "," + std::to_string(split->h) +
          "," + std::to_string(split->w) + ") for dim_head = " + std::to_string(p.dim_head));
  }
  if (p.fusion_enabled > 1)
    x.bad("predictor.fusion_enabled = " + std::to_string(p.fusion_enabled) + ", expected 0 or 1");
  if (p.fusion_enabled == 1 && p.fusion_layers != e.layers)
    x.bad("predictor.fusion_layers = " + std::to_string(p.fusion_layers) + ", expected encoder.layers = " +
          std::to_string(e.layers) + " (AdaFuse fuses every encoder block output)");
  if (p.time_freq_dim == 0 || p.time_freq_dim % 2 != 0 || p.time_freq_dim > kMaxDim)
    x.bad("predictor.time_freq_dim = " + std::to_string(p.time_freq_dim) + ", expected a positive even number");
  x.positive("predictor.norm_eps", p.norm_eps);
  x.positive("predictor.attn_ln_eps", p.attn_ln_eps);
  x.positive("predictor.qk_norm_eps", p.qk_norm_eps);
  x.positive("predictor.final_ln_eps", p.final_ln_eps);
  x.positive("predictor.fuse_eps", p.fuse_eps);

}

void check_canvas_and_schedule(const ModelConfig& c, ConfigErrors& x) {
  const auto& v = c.canvas;
  x.range("canvas.canvas_h", v.canvas_h, 1, 16384);
  x.range("canvas.canvas_w", v.canvas_w, 1, 16384);
  if (v.head_w != v.canvas_w)
    x.bad("canvas.head_w = " + std::to_string(v.head_w) + ", expected canvas_w = " + std::to_string(v.canvas_w));
  if (uint64_t(v.wrist_w) * 2 != v.canvas_w)
    x.bad("canvas.wrist_w = " + std::to_string(v.wrist_w) + ", expected canvas_w/2 = " +
          std::to_string(v.canvas_w / 2) + " (left | right)");
  if (uint64_t(v.head_h) + v.wrist_h != v.canvas_h || v.head_h == 0 || v.wrist_h == 0)
    x.bad("canvas.head_h + wrist_h = " + std::to_string(uint64_t(v.head_h) + v.wrist_h) + ", expected canvas_h = " +
          std::to_string(v.canvas_h) + " with both > 0");

  x.range("schedule.steps", c.schedule.steps, 1, kMaxSteps);
  x.positive("schedule.shift", c.schedule.shift);
  x.range("schedule.num_train_timesteps", c.schedule.num_train_timesteps, 1, 1u << 24);
  x.range("execute_steps", c.execute_steps, 1, c.predictor.horizon ? c.predictor.horizon : 1);
}

}  // namespace

Status validate_config(const ModelConfig& c) {
  ConfigErrors x;
  if (static_cast<uint32_t>(c.weight_dtype) > 2)
    x.bad("weight_dtype = " + std::to_string(static_cast<uint32_t>(c.weight_dtype)) +
          ", expected 0 (f32), 1 (bf16) or 2 (int8)");
  if (static_cast<uint32_t>(c.action_mode) > 1)
    x.bad("action_mode = " + std::to_string(static_cast<uint32_t>(c.action_mode)) +
          ", expected 0 (absolute_joints) or 1 (delta_joints)");

  check_encoder(c, x);
  check_predictor(c, x);
  check_canvas_and_schedule(c, x);
  const std::vector<std::string>& errs = x.errs;
  if (errs.empty()) return Status::ok();
  std::string msg = "invalid model config: ";
  for (size_t i = 0; i < errs.size(); ++i) { if (i) msg += "; "; msg += errs[i]; }
  return Status::error(msg);
}

}  // namespace lewam::format
