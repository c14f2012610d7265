// export_model: config → tensor check → for each tensor of the file's table (model_config.h) build the fp32 logical
// values from the source (Exporter::build_logical), convert (bf16 RNE via pack.h), pack GEMM weights PANEL16, stream
// into the writer (Exporter::write_tensor). Only one output tensor (plus its sources) is in memory at a time.
#include <chrono>
#include <cmath>
#include <cstring>
#include <cstdio>
#include <functional>
#include <optional>
#include <unordered_map>

#include "lewam/exporter/export.h"
#include "lewam/format/panel16.h"
#include "lewam/format/weight_file.h"
#include "upstream.h"


namespace lewam::exporter {

namespace {

struct Progress {
  bool on = false;
  uint64_t total = 0, done = 0;
  int next_pct = 5;
  std::chrono::steady_clock::time_point t0 = std::chrono::steady_clock::now();
  void add(uint64_t bytes) {
    done += bytes;
    if (!on || total == 0) return;
    const int pct = static_cast<int>(100.0 * double(done) / double(total));
    if (pct >= next_pct) {
      const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      std::fprintf(stderr, "lewam-export: %3d%%  %.2f of %.2f GB written, %.1f s\n", pct, double(done) / 1e9,
                   double(total) / 1e9, s);
      while (next_pct <= pct) next_pct += 5;
    }
  }
};

// One export: the steps of export_model, sharing the source, the config and the buffer of the tensor being built.
class Exporter {
 public:
  Exporter(Checkpoint& ck, const ModelConfig& cfg, const ExportOptions& opt, const EulerSchedule& sched)
      : ck_(ck), cfg_(cfg), opt_(opt), sched_(sched), src_(*ck.tensors), qkv_bias_(encoder_qkv_bias(ck)),
        specs_(format::expected_tensors(cfg)) {
    for (Component c : {Component::predictor, Component::encoder})
      for (const auto& t : src_.list(c)) {
        src_info_[static_cast<int>(c)][t.name] = &t;
        rep_.checkpoint_parameters += elements(t.shape);
      }
    if (!world_model()) std::erase_if(specs_, [](const format::TensorSpec& s) { return s.optional; });
    rep_.config = cfg;
  }
  Result<ExportReport> run(const std::string& out_path);

 private:
  static uint64_t elements(const std::vector<uint64_t>& shape) {
    uint64_t n = 1;
    for (auto d : shape) n *= d;
    return n;
  }
  Status read(Component c, const std::string& name, uint64_t at);
  Status read_aux(Component c, const std::string& name, std::vector<float>& dst);
  Status readp(const std::string& name, uint64_t at = 0) { return read(Component::predictor, name, at); }
  Status reade(const std::string& name, uint64_t at = 0) { return read(Component::encoder, name, at); }
  // The world-model group is written when the checkpoint has all of its upstream tensors, else left out whole (the
  // file then loads without a world model).
  bool world_model() const {
    if (!opt_.world_model) return false;
    const auto& pm = src_info_[static_cast<int>(Component::predictor)];
    for (const char* up : {"mask_token", "query_pos_embed", "next_feature_head.net.0.weight",
                           "next_feature_head.net.0.bias", "next_feature_head.net.3.weight",
                           "next_feature_head.net.3.bias"})
      if (!pm.count(up)) return false;
    return true;
  }
  Status fill(const std::string& n);
  Status fill_encoder(const std::string& n);
  std::optional<Status> fill_predictor(const std::string& n);
  Status fill_tables(const std::string& n);
  struct SmoothGroup {
    std::string ln_w, ln_b, lin_w;
  };
  std::optional<SmoothGroup> smooth_group(const std::string& n) const;
  Status fill_into(const std::string& name, std::vector<float>& dst);
  Result<const std::vector<float>*> smoothing(const SmoothGroup& g);
  Status build_logical(const format::TensorSpec& s);
  Status write_tensor(const format::TensorSpec& s, format::WeightFileWriter& writer, Progress& prog);
  Status check_bf16(const format::TensorSpec& s, const uint16_t* h, uint64_t count) const;

  Checkpoint& ck_;
  const ModelConfig& cfg_;
  const ExportOptions& opt_;
  const EulerSchedule& sched_;
  TensorSource& src_;
  const bool qkv_bias_;
  std::vector<format::TensorSpec> specs_;
  std::unordered_map<std::string, const SourceTensorInfo*> src_info_[2];
  ExportReport rep_;
  std::vector<float> logical_;  // the output tensor being built, fp32 logical values
  std::vector<uint8_t> stored_;
  std::unordered_map<std::string, std::vector<float>> smooth_cache_;  // group (its LN gain's name) → s
  // An int8 weight's per-channel scales, computed with its quantization and written as the NAME.w_scale tensor that
  // follows it in expected_tensors().
  std::string scale_of_;
  std::vector<float> scales_;
};

// Reads source tensor `name` (fp32) into logical_[at, at + n).
Status Exporter::read(Component c, const std::string& name, uint64_t at) {
  auto it = src_info_[static_cast<int>(c)].find(name);
  if (it == src_info_[static_cast<int>(c)].end()) return Status::error(src_.describe(c) + ": tensor '" + name + "' missing");
  const uint64_t n = elements(it->second->shape);
  if (at + n > logical_.size()) return Status::error(src_.describe(c) + ": tensor '" + name + "' larger than expected");
  Status st = src_.read_f32(c, name, logical_.data() + at, n);
  src_.release(c, name);
  rep_.parameters += n;
  return st;
}

// Reads a source tensor into a separate buffer (for precomputation inputs).
Status Exporter::read_aux(Component c, const std::string& name, std::vector<float>& dst) {
  auto it = src_info_[static_cast<int>(c)].find(name);
  if (it == src_info_[static_cast<int>(c)].end()) return Status::error(src_.describe(c) + ": tensor '" + name + "' missing");
  const uint64_t n = elements(it->second->shape);
  dst.resize(n);
  Status st = src_.read_f32(c, name, dst.data(), n);
  src_.release(c, name);
  rep_.parameters += n;
  return st;
}

// Upstream source(s) of each output tensor.
Status Exporter::fill(const std::string& n) {
  if (n.rfind("enc.", 0) == 0) return fill_encoder(n);
  if (std::optional<Status> st = fill_predictor(n)) return *st;
  return fill_tables(n);
}

Status Exporter::fill_encoder(const std::string& n) {
  if (n == "enc.patch.w") return reade("embeddings.patch_embeddings.projection.weight");
  if (n == "enc.patch.b") return reade("embeddings.patch_embeddings.projection.bias");
  if (n == "enc.pos") return reade("embeddings.position_embeddings");
  if (n == "enc.ln.w") return reade("layernorm.weight");
  if (n == "enc.ln.b") return reade("layernorm.bias");
  const size_t dot = n.find('.', 4);
  const std::string l = n.substr(4, dot - 4), what = n.substr(dot + 1);
  const std::string b = "encoder.layer." + l + ".";
  const uint64_t E = cfg_.encoder.hidden;
  static const char* q[3] = {"query", "key", "value"};
  if (what == "qkv.w") {
    for (int i = 0; i < 3; ++i)
      if (Status st = reade(b + "attention.attention." + q[i] + ".weight", uint64_t(i) * E * E); !st) return st;
    return Status::ok();
  }
  if (what == "qkv.b") {
    if (!qkv_bias_) {
      std::fill(logical_.begin(), logical_.end(), 0.0f);
      return Status::ok();
    }
    for (int i = 0; i < 3; ++i)
      if (Status st = reade(b + "attention.attention." + q[i] + ".bias", uint64_t(i) * E); !st) return st;
    return Status::ok();
  }
  static const std::unordered_map<std::string, std::string> m = {
      {"ln1.w", "layernorm_before.weight"},        {"ln1.b", "layernorm_before.bias"},
      {"proj.w", "attention.output.dense.weight"}, {"proj.b", "attention.output.dense.bias"},
      {"ln2.w", "layernorm_after.weight"},         {"ln2.b", "layernorm_after.bias"},
      {"fc1.w", "intermediate.dense.weight"},      {"fc1.b", "intermediate.dense.bias"},
      {"fc2.w", "output.dense.weight"},            {"fc2.b", "output.dense.bias"}};
  auto it = m.find(what);
  if (it == m.end()) return Status::error("internal: no source for '" + n + "'");
  return reade(b + it->second);
}

// The predictor's own tensors (AdaFuse, projections, heads, blocks); nullopt for a tensor that is none of them.
std::optional<Status> Exporter::fill_predictor(const std::string& n) {
  auto starts = [&](const char* p) { return n.rfind(p, 0) == 0; };
  auto suffix = [&](const std::string& suf) {
    return n.size() > suf.size() && n.compare(n.size() - suf.size(), suf.size(), suf) == 0;
  };
  auto wb = [&](const std::string& up) { return readp(up + (suffix(".w") ? ".weight" : ".bias")); };  // .w/.b
  if (n == "fuse.weights") {
    std::vector<float> lg;
    if (Status st = read_aux(Component::predictor, "vision_fuser.layer_logits", lg); !st) return st;
    layer_softmax(lg.data(), cfg_.predictor.fusion_layers, cfg_.encoder.hidden, logical_.data());
    return Status::ok();
  }
  if (n == "fuse.post.w") return readp("vision_fuser.post_fusion_norm.weight");
  if (n == "fuse.post.b") return readp("vision_fuser.post_fusion_norm.bias");
  for (auto [ours, up] : {std::pair{"vproj.", "vision_proj."}, {"aproj.", "action_proj."}, {"ahead.", "action_head."}})
    if (starts(ours)) return wb(std::string(up) + (n.compare(6, 3, "fc1") == 0 ? "net.0" : "net.3"));
  // the world model (optional group): the future-feature head and its query tokens
  if (starts("future.head.")) return wb(std::string("next_feature_head.") + (n.compare(12, 3, "fc1") == 0 ? "net.0" : "net.3"));
  if (n == "future.mask_token") return readp("mask_token");
  if (n == "future.query_pos") return readp("query_pos_embed");
  if (n == "task_embed") return readp("task_embed.weight");
  if (n == "pred.norm.w") return readp("transformer.norm.weight");
  if (n == "pred.norm.b") return readp("transformer.norm.bias");
  if (!starts("pred.")) return std::nullopt;
  const size_t dot = n.find('.', 5);
  const std::string i = n.substr(5, dot - 5), what = n.substr(dot + 1);
  const std::string b = "transformer.layers." + i + ".";
  static const std::unordered_map<std::string, std::string> m = {
      {"ada.w", "adaLN_modulation.1.weight"}, {"ada.b", "adaLN_modulation.1.bias"},
      {"attn_ln.w", "attn.norm.weight"},      {"attn_ln.b", "attn.norm.bias"},
      {"qkv.w", "attn.to_qkv.weight"},        {"q_norm.w", "attn.norm_q.weight"},
      {"k_norm.w", "attn.norm_k.weight"},     {"out.w", "attn.to_out.0.weight"},
      {"out.b", "attn.to_out.0.bias"},        {"fc1.w", "mlp.net.0.weight"},
      {"fc1.b", "mlp.net.0.bias"},            {"fc2.w", "mlp.net.3.weight"},
      {"fc2.b", "mlp.net.3.bias"}};
  auto it = m.find(what);
  if (it == m.end()) return Status::error("internal: no source for '" + n + "'");
  return readp(b + it->second);
}

// Precomputed tables (docs/format.md §6) and the action statistics.
Status Exporter::fill_tables(const std::string& n) {
  if (n == "time.emb") {
    std::vector<float> w0, b0, w2, b2;
    for (auto [name, dst] : {std::pair{"time_embedder.net.0.weight", &w0}, {"time_embedder.net.0.bias", &b0},
                             {"time_embedder.net.2.weight", &w2}, {"time_embedder.net.2.bias", &b2}})
      if (Status st = read_aux(Component::predictor, name, *dst); !st) return st;
    const uint32_t D = cfg_.predictor.token_dim, T = cfg_.predictor.time_freq_dim;
    time_embedding(0.0f, T, D, w0.data(), b0.data(), w2.data(), b2.data(), logical_.data());
    for (uint32_t k = 0; k < cfg_.schedule.steps; ++k)
      time_embedding(sched_.t[k], T, D, w0.data(), b0.data(), w2.data(), b2.data(),
                     logical_.data() + uint64_t(k + 1) * D);
    return Status::ok();
  }
  if (n == "rope.cos" || n == "rope.sin" || n == "future.rope.cos" || n == "future.rope.sin") {
    std::vector<float> c, s;
    if (n.rfind("future.", 0) == 0)
      future_rope_tables(cfg_, c, s);
    else
      rope_tables(cfg_, c, s);
    const auto& v = n.size() > 3 && n.compare(n.size() - 3, 3, "cos") == 0 ? c : s;
    std::copy(v.begin(), v.end(), logical_.begin());
    return Status::ok();
  }
  if (n == "sched.sigmas") return std::copy(sched_.sigmas.begin(), sched_.sigmas.end(), logical_.begin()), Status::ok();
  if (n == "sched.dt") return std::copy(sched_.dt.begin(), sched_.dt.end(), logical_.begin()), Status::ok();
  if (n == "sched.t") return std::copy(sched_.t.begin(), sched_.t.end(), logical_.begin()), Status::ok();
  if (n == "action.mean" || n == "action.std") {
    const bool mean = n == "action.mean";
    const auto& a = ck_.stats["action"]["default"][mean ? "global_mean" : "global_std"];
    for (size_t k = 0; k < logical_.size(); ++k) {
      const double v = a[k].get<double>();
      logical_[k] = static_cast<float>(mean ? v : std::max(v, 1e-6));  // std clipped from below (docs/model.md §9)
    }
    return Status::ok();
  }
  return Status::error("internal: no source for output tensor '" + n + "'");
}

// --smooth: the smoothing factors of a LayerNorm-fed int8 linear, per group (the LN's gain and bias and the linear's
// weight), computed from the three source tensors once, applied to each as it is written.
std::optional<Exporter::SmoothGroup> Exporter::smooth_group(const std::string& n) const {
  if (!opt_.smooth || cfg_.weight_dtype != WeightDtype::int8) return std::nullopt;
  auto layer_prefix = [&](const char* p) -> std::string {
    if (n.rfind(p, 0) != 0) return {};
    const size_t dot = n.find('.', std::strlen(p));
    return dot == std::string::npos ? std::string{} : n.substr(0, dot + 1);
  };
  if (std::string b = layer_prefix("enc."); !b.empty() && b != "enc.patch." && b != "enc.ln.") {
    const std::string what = n.substr(b.size());
    if (what == "ln1.w" || what == "ln1.b" || what == "qkv.w") return SmoothGroup{b + "ln1.w", b + "ln1.b", b + "qkv.w"};
    if (what == "ln2.w" || what == "ln2.b" || what == "fc1.w") return SmoothGroup{b + "ln2.w", b + "ln2.b", b + "fc1.w"};
  }
  if (std::string b = layer_prefix("pred."); !b.empty() && b != "pred.norm.") {
    const std::string what = n.substr(b.size());
    if (what == "attn_ln.w" || what == "attn_ln.b" || what == "qkv.w")
      return SmoothGroup{b + "attn_ln.w", b + "attn_ln.b", b + "qkv.w"};
  }
  return std::nullopt;
}

// Fills a spec tensor into its own buffer (logical_ is the fill target, so it is swapped out meanwhile).
Status Exporter::fill_into(const std::string& name, std::vector<float>& dst) {
  uint64_t elems = 0;
  for (const auto& s : specs_)
    if (s.name == name) elems = elements(s.shape);
  std::vector<float> keep;
  keep.swap(logical_);
  logical_.assign(elems, 0.0f);
  const uint64_t counted = rep_.parameters;  // read again when written: count it then
  Status st = fill(name);
  rep_.parameters = counted;
  dst.swap(logical_);
  logical_.swap(keep);
  return st;
}

Result<const std::vector<float>*> Exporter::smoothing(const SmoothGroup& g) {
  using RS = Result<const std::vector<float>*>;
  auto it = smooth_cache_.find(g.ln_w);
  if (it != smooth_cache_.end()) return RS(&it->second);
  std::vector<float> w, b, lin;
  for (auto [name, dst] : {std::pair{&g.ln_w, &w}, {&g.ln_b, &b}, {&g.lin_w, &lin}})
    if (Status st = fill_into(*name, *dst); !st) return RS(st);
  const size_t k = w.size(), n = k ? lin.size() / k : 0;
  std::vector<float> s(k);
  for (size_t j = 0; j < k; ++j) {
    float wmax = 0.0f;
    for (size_t r = 0; r < n; ++r) wmax = std::max(wmax, std::fabs(lin[r * k + j]));
    const float act = std::max(std::fabs(w[j]) + std::fabs(b[j]), 1e-5f);
    s[j] = std::sqrt(act) / std::sqrt(std::max(wmax, 1e-5f));
  }
  return RS(&smooth_cache_.emplace(g.ln_w, std::move(s)).first->second);
}

// logical_ = the tensor's fp32 values: its source(s), or the scales of the int8 weight before it; smoothed; finite.
Status Exporter::build_logical(const format::TensorSpec& s) {
  const uint64_t elems = elements(s.shape);
  logical_.assign(elems, 0.0f);
  const bool is_scale = s.name.size() > 8 && s.name.compare(s.name.size() - 8, 8, ".w_scale") == 0;
  if (is_scale) {
    if (scale_of_ != s.name.substr(0, s.name.size() - 6) || scales_.size() != elems)
      return Status::error("internal: '" + s.name + "' does not follow its int8 weight");
    logical_ = scales_;
  } else if (Status st = fill(s.name); !st) {
    return Status::error("exporting '" + s.name + "': " + st.message());
  }
  if (const auto g = smooth_group(s.name)) {
    auto sm = smoothing(*g);
    if (!sm) return Status::error("smoothing '" + s.name + "': " + sm.message());
    const std::vector<float>& f = *sm.value();
    if (s.name == g->lin_w) {
      for (size_t i = 0; i < logical_.size(); ++i) logical_[i] *= f[i % f.size()];
    } else {
      for (size_t j = 0; j < logical_.size(); ++j) logical_[j] /= f[j];
    }
  }
  for (float v : logical_)
    if (!std::isfinite(v))
      return Status::error(ck_.origin + ": tensor for '" + s.name + "' contains NaN or Inf (source checkpoint)");
  return Status::ok();
}

// Check what is written, not only what was read: a finite f32 above the largest bf16 (3.3895e38) rounds to ±Inf.
// (f32 output is bit-exact, so build_logical's check covers it.)
Status Exporter::check_bf16(const format::TensorSpec& s, const uint16_t* h, uint64_t count) const {
  for (uint64_t k = 0; k < count; ++k)
    if ((h[k] & 0x7f80u) == 0x7f80u) {
      size_t bad = 0;  // the logical element that overflowed (the packed order differs)
      while (bad + 1 < logical_.size() &&
             std::isfinite(static_cast<double>(format::bf16_to_f32(format::f32_to_bf16(logical_[bad])))))
        ++bad;
      char v[32];
      std::snprintf(v, sizeof v, "%.7g", static_cast<double>(logical_[bad]));
      return Status::error(ck_.origin + ": tensor for '" + s.name + "' element " + std::to_string(bad) + " = " + v +
                           " is finite in f32 but rounds to " + (logical_[bad] < 0 ? "-" : "+") +
                           "Inf in bf16 (largest bf16 is 3.3895e38): export with --dtype f32 or fix the checkpoint");
    }
  return Status::ok();
}

// Converts logical_ to the stored dtype and layout (bf16 RNE, PANEL16 packing, int8 quantization) and writes it.
Status Exporter::write_tensor(const format::TensorSpec& s, format::WeightFileWriter& writer, Progress& prog) {
  if (Status st = build_logical(s); !st) return st;
  const uint64_t elems = logical_.size();
  const void* data = logical_.data();
  uint64_t nbytes = elems * 4;
  if (s.layout == format::Layout::panel16) {
    const size_t N = s.shape[0], K = s.shape[1];
    nbytes = format::packed_bytes(N, K, format::dtype_bytes(s.dtype));
    stored_.resize(nbytes);
    if (s.dtype == format::DType::bf16) {
      format::pack_panel16_bf16(logical_.data(), N, K, reinterpret_cast<uint16_t*>(stored_.data()));
    } else if (s.dtype == format::DType::i8) {
      scales_.assign(N, 0.0f);
      scale_of_ = s.name;
      if (!format::quantize_panel16_i8(logical_.data(), N, K, reinterpret_cast<int8_t*>(stored_.data()),
                                       scales_.data()))
        return Status::error("internal: '" + s.name + "' not finite after the check");
    } else {
      format::pack_panel16_f32(logical_.data(), N, K, reinterpret_cast<float*>(stored_.data()));
    }
    data = stored_.data();
  } else if (s.dtype == format::DType::bf16) {
    stored_.resize(elems * 2);
    auto* d = reinterpret_cast<uint16_t*>(stored_.data());
    for (uint64_t k = 0; k < elems; ++k) d[k] = format::f32_to_bf16(logical_[k]);
    data = stored_.data();
    nbytes = elems * 2;
  }
  if (s.dtype == format::DType::bf16)
    if (Status st = check_bf16(s, static_cast<const uint16_t*>(data), nbytes / 2); !st) return st;
  if (Status st = writer.add(s.name, s.dtype, s.layout, s.shape, data, nbytes); !st) return st;
  prog.add(nbytes);
  return Status::ok();
}

Result<ExportReport> Exporter::run(const std::string& out_path) {
  using R = Result<ExportReport>;
  auto writer_r = format::WeightFileWriter::create(out_path, cfg_, ck_.task_names);
  if (!writer_r) return R(writer_r.status());
  auto& writer = *writer_r;
  Progress prog;
  prog.on = opt_.progress;
  for (const auto& s : specs_) {
    const uint64_t eb = format::dtype_bytes(s.dtype);
    prog.total += s.layout == format::Layout::panel16 ? format::packed_bytes(s.shape[0], s.shape[1], eb)
                                                       : eb * elements(s.shape);
  }
  if (prog.total < (uint64_t(64) << 20)) prog.on = false;  // only big checkpoints report progress
  for (const auto& s : specs_)
    if (Status st = write_tensor(s, *writer, prog); !st) return R(st);
  if (Status st = writer->finish(); !st) return R(st);
  rep_.file_bytes = 128;
  if (FILE* f = std::fopen(out_path.c_str(), "rb")) {  // the writer knows the size; stat keeps the API small
    std::fseek(f, 0, SEEK_END);
    rep_.file_bytes = static_cast<uint64_t>(std::ftell(f));
    std::fclose(f);
  }
  return rep_;
}

}  // namespace

Result<ExportReport> export_model(Checkpoint& ck, const std::string& out_path, const ExportOptions& opt) {
  using R = Result<ExportReport>;
  auto cfg_r = build_config(ck, opt);
  if (!cfg_r) return R(cfg_r.status());
  ModelConfig cfg = *cfg_r;
  if (Status s = check_tensors(ck, cfg); !s) return R(s);
  SchedulerParams sp;
  sp.num_train_timesteps = cfg.schedule.num_train_timesteps;
  if (ck.scheduler.contains("shift_terminal") && ck.scheduler["shift_terminal"].is_number() &&
      ck.scheduler["shift_terminal"].get<double>() != 0.0)
    sp.shift_terminal = ck.scheduler["shift_terminal"].get<double>();
  auto sched = flow_match_euler_schedule(cfg.schedule.steps, opt.shift.value_or(1.0), sp);
  if (!sched) return R(sched.status());
  // The file carries the logical model only: activation memory is each backend's own plan (docs/format.md,
  // "arena_bytes"), so the exporter depends on no runtime library.
  cfg.arena_bytes = 0;
  return Exporter(ck, cfg, opt, *sched).run(out_path);
}

}  // namespace lewam::exporter
