// export_model: config → tensor check → for each tensor of the file's table (model_config.h) build the fp32 logical
// values from the source, convert (bf16 RNE via pack.h), pack GEMM weights PANEL16, stream into the writer.
// Only one output tensor (plus its sources) is in memory at a time.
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

}  // namespace

Result<ExportReport> export_model(Checkpoint& ck, const std::string& out_path, const ExportOptions& opt) {
  using R = Result<ExportReport>;
  auto cfg_r = build_config(ck, opt);
  if (!cfg_r) return R(cfg_r.status());
  ModelConfig cfg = *cfg_r;
  if (Status s = check_tensors(ck, cfg); !s) return R(s);
  const bool qkv_bias = encoder_qkv_bias(ck);

  SchedulerParams sp;
  sp.num_train_timesteps = cfg.schedule.num_train_timesteps;
  if (ck.scheduler.contains("shift_terminal") && ck.scheduler["shift_terminal"].is_number() &&
      ck.scheduler["shift_terminal"].get<double>() != 0.0)
    sp.shift_terminal = ck.scheduler["shift_terminal"].get<double>();
  auto sched = flow_match_euler_schedule(cfg.schedule.steps, opt.shift.value_or(1.0), sp);
  if (!sched) return R(sched.status());

  ExportReport rep;
  // The file carries the logical model only: activation memory is each backend's own plan (docs/format.md,
  // "arena_bytes"), so the exporter depends on no runtime library.
  cfg.arena_bytes = 0;
  rep.config = cfg;

  auto writer_r = format::WeightFileWriter::create(out_path, cfg);
  if (!writer_r) return R(writer_r.status());
  auto& writer = *writer_r;

  TensorSource& src = *ck.tensors;
  std::unordered_map<std::string, const SourceTensorInfo*> src_info[2];
  for (Component c : {Component::predictor, Component::encoder})
    for (const auto& t : src.list(c)) {
      src_info[static_cast<int>(c)][t.name] = &t;
      uint64_t n = 1;
      for (auto d : t.shape) n *= d;
      rep.checkpoint_parameters += n;
    }

  // The world-model group is written when the checkpoint has all of its upstream tensors, else left out whole (the
  // file then loads without a world model).
  const bool world_model = opt.world_model && [&] {
    const auto& pm = src_info[static_cast<int>(Component::predictor)];
    for (const char* up : {"mask_token", "query_pos_embed", "next_feature_head.net.0.weight",
                           "next_feature_head.net.0.bias", "next_feature_head.net.3.weight", "next_feature_head.net.3.bias"})
      if (!pm.count(up)) return false;
    return true;
  }();
  auto specs = format::expected_tensors(cfg);
  if (!world_model) std::erase_if(specs, [](const format::TensorSpec& s) { return s.optional; });
  Progress prog;
  prog.on = opt.progress;
  for (const auto& s : specs) {
    const uint64_t eb = format::dtype_bytes(s.dtype);
    prog.total += s.layout == format::Layout::panel16 ? format::packed_bytes(s.shape[0], s.shape[1], eb)
                                                       : eb * [&] {
                                                           uint64_t n = 1;
                                                           for (auto d : s.shape) n *= d;
                                                           return n;
                                                         }();
  }
  if (prog.total < (uint64_t(64) << 20)) prog.on = false;  // only big checkpoints report progress

  std::vector<float> logical;
  std::vector<uint8_t> stored;

  // Reads source tensor `name` (fp32) into logical[at, at + n).
  auto read = [&](Component c, const std::string& name, uint64_t at) -> Status {
    auto it = src_info[static_cast<int>(c)].find(name);
    if (it == src_info[static_cast<int>(c)].end())
      return Status::error(src.describe(c) + ": tensor '" + name + "' missing");
    uint64_t n = 1;
    for (auto d : it->second->shape) n *= d;
    if (at + n > logical.size()) return Status::error(src.describe(c) + ": tensor '" + name + "' larger than expected");
    Status st = src.read_f32(c, name, logical.data() + at, n);
    src.release(c, name);
    rep.parameters += n;
    return st;
  };
  auto readp = [&](const std::string& name, uint64_t at = 0) { return read(Component::predictor, name, at); };
  auto reade = [&](const std::string& name, uint64_t at = 0) { return read(Component::encoder, name, at); };
  // Reads a source tensor into a separate buffer (for precomputation inputs).
  auto read_aux = [&](Component c, const std::string& name, std::vector<float>& dst) -> Status {
    auto it = src_info[static_cast<int>(c)].find(name);
    if (it == src_info[static_cast<int>(c)].end())
      return Status::error(src.describe(c) + ": tensor '" + name + "' missing");
    uint64_t n = 1;
    for (auto d : it->second->shape) n *= d;
    dst.resize(n);
    Status st = src.read_f32(c, name, dst.data(), n);
    src.release(c, name);
    rep.parameters += n;
    return st;
  };

  // Upstream source(s) of each output tensor.
  auto fill = [&](const std::string& n) -> Status {
    auto starts = [&](const char* p) { return n.rfind(p, 0) == 0; };
    auto suffix = [&](const std::string& suf) { return n.size() > suf.size() && n.compare(n.size() - suf.size(), suf.size(), suf) == 0; };
    auto wb = [&](const std::string& up) -> Status {  // ".w"/".b" → ".weight"/".bias"
      return readp(up + (suffix(".w") ? ".weight" : ".bias"));
    };
    // --- encoder ---
    if (n == "enc.patch.w") return reade("embeddings.patch_embeddings.projection.weight");
    if (n == "enc.patch.b") return reade("embeddings.patch_embeddings.projection.bias");
    if (n == "enc.pos") return reade("embeddings.position_embeddings");
    if (n == "enc.ln.w") return reade("layernorm.weight");
    if (n == "enc.ln.b") return reade("layernorm.bias");
    if (starts("enc.")) {
      const size_t dot = n.find('.', 4);
      const std::string l = n.substr(4, dot - 4), what = n.substr(dot + 1);
      const std::string b = "encoder.layer." + l + ".";
      const uint64_t E = cfg.encoder.hidden;
      if (what == "qkv.w") {
        for (int i = 0; i < 3; ++i) {
          static const char* q[3] = {"query", "key", "value"};
          if (Status st = reade(b + "attention.attention." + q[i] + ".weight", uint64_t(i) * E * E); !st) return st;
        }
        return Status::ok();
      }
      if (what == "qkv.b") {
        if (!qkv_bias) {
          std::fill(logical.begin(), logical.end(), 0.0f);
          return Status::ok();
        }
        for (int i = 0; i < 3; ++i) {
          static const char* q[3] = {"query", "key", "value"};
          if (Status st = reade(b + "attention.attention." + q[i] + ".bias", uint64_t(i) * E); !st) return st;
        }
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
    // --- AdaFuse ---
    if (n == "fuse.weights") {
      std::vector<float> lg;
      if (Status st = read_aux(Component::predictor, "vision_fuser.layer_logits", lg); !st) return st;
      layer_softmax(lg.data(), cfg.predictor.fusion_layers, cfg.encoder.hidden, logical.data());
      return Status::ok();
    }
    if (n == "fuse.post.w") return readp("vision_fuser.post_fusion_norm.weight");
    if (n == "fuse.post.b") return readp("vision_fuser.post_fusion_norm.bias");
    // --- projections / heads ---
    for (auto [ours, up] : {std::pair{"vproj.", "vision_proj."}, {"aproj.", "action_proj."}, {"ahead.", "action_head."}}) {
      if (starts(ours)) {
        const bool fc1 = n.compare(6, 3, "fc1") == 0;
        return wb(std::string(up) + (fc1 ? "net.0" : "net.3"));
      }
    }
    // --- world model (optional group): the future-feature head and its query tokens ---
    if (starts("future.head.")) return wb(std::string("next_feature_head.") + (n.compare(12, 3, "fc1") == 0 ? "net.0" : "net.3"));
    if (n == "future.mask_token") return readp("mask_token");
    if (n == "future.query_pos") return readp("query_pos_embed");
    if (n == "future.rope.cos" || n == "future.rope.sin") {
      std::vector<float> c, s;
      future_rope_tables(cfg, c, s);
      const auto& v = n == "future.rope.cos" ? c : s;
      std::copy(v.begin(), v.end(), logical.begin());
      return Status::ok();
    }
    if (n == "task_embed") return readp("task_embed.weight");
    if (n == "time.emb") {
      std::vector<float> w0, b0, w2, b2;
      for (auto [name, dst] : {std::pair{"time_embedder.net.0.weight", &w0}, {"time_embedder.net.0.bias", &b0},
                               {"time_embedder.net.2.weight", &w2}, {"time_embedder.net.2.bias", &b2}})
        if (Status st = read_aux(Component::predictor, name, *dst); !st) return st;
      const uint32_t D = cfg.predictor.token_dim, T = cfg.predictor.time_freq_dim;
      time_embedding(0.0f, T, D, w0.data(), b0.data(), w2.data(), b2.data(), logical.data());
      for (uint32_t k = 0; k < cfg.schedule.steps; ++k)
        time_embedding(sched->t[k], T, D, w0.data(), b0.data(), w2.data(), b2.data(),
                       logical.data() + uint64_t(k + 1) * D);
      return Status::ok();
    }
    if (n == "pred.norm.w") return readp("transformer.norm.weight");
    if (n == "pred.norm.b") return readp("transformer.norm.bias");
    if (starts("pred.")) {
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
    // --- precomputed tables ---
    if (n == "rope.cos" || n == "rope.sin") {
      std::vector<float> c, s;
      rope_tables(cfg, c, s);
      const auto& v = n == "rope.cos" ? c : s;
      std::copy(v.begin(), v.end(), logical.begin());
      return Status::ok();
    }
    if (n == "sched.sigmas") return std::copy(sched->sigmas.begin(), sched->sigmas.end(), logical.begin()), Status::ok();
    if (n == "sched.dt") return std::copy(sched->dt.begin(), sched->dt.end(), logical.begin()), Status::ok();
    if (n == "sched.t") return std::copy(sched->t.begin(), sched->t.end(), logical.begin()), Status::ok();
    if (n == "action.mean" || n == "action.std") {
      const bool mean = n == "action.mean";
      const auto& a = ck.stats["action"]["default"][mean ? "global_mean" : "global_std"];
      for (size_t k = 0; k < logical.size(); ++k) {
        const double v = a[k].get<double>();
        logical[k] = static_cast<float>(mean ? v : std::max(v, 1e-6));  // std clipped from below (docs/model.md §9)
      }
      return Status::ok();
    }
    return Status::error("internal: no source for output tensor '" + n + "'");
  };

  // --smooth: the smoothing factors of a LayerNorm-fed int8 linear, per group (the LN's gain and bias and the
  // linear's weight), computed from the three source tensors once, applied to each as it is written.
  struct SmoothGroup {
    std::string ln_w, ln_b, lin_w;
  };
  auto smooth_group = [&](const std::string& n) -> std::optional<SmoothGroup> {
    if (!opt.smooth || cfg.weight_dtype != WeightDtype::int8) return std::nullopt;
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
  };
  std::unordered_map<std::string, std::vector<float>> smooth_cache;  // group (its LN gain's name) → s
  auto spec_elems = [&](const std::string& name) -> uint64_t {
    for (const auto& s : specs)
      if (s.name == name) {
        uint64_t e = 1;
        for (auto d : s.shape) e *= d;
        return e;
      }
    return 0;
  };
  // Fills a spec tensor into its own buffer (the export loop's `logical` is the fill target).
  auto fill_into = [&](const std::string& name, std::vector<float>& dst) -> Status {
    std::vector<float> keep;
    keep.swap(logical);
    logical.assign(spec_elems(name), 0.0f);
    const uint64_t counted = rep.parameters;  // read again when written: count it then
    Status st = fill(name);
    rep.parameters = counted;
    dst.swap(logical);
    logical.swap(keep);
    return st;
  };
  auto smoothing = [&](const SmoothGroup& g) -> Result<const std::vector<float>*> {
    using RS = Result<const std::vector<float>*>;
    auto it = smooth_cache.find(g.ln_w);
    if (it != smooth_cache.end()) return RS(&it->second);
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
    return RS(&smooth_cache.emplace(g.ln_w, std::move(s)).first->second);
  };

  // An int8 weight's per-channel scales, computed with its quantization and written as the NAME.w_scale tensor that
  // follows it in expected_tensors().
  std::string scale_of;
  std::vector<float> scales;
  auto is_scale = [](const std::string& n) { return n.size() > 8 && n.compare(n.size() - 8, 8, ".w_scale") == 0; };
  for (const auto& s : specs) {
    uint64_t elems = 1;
    for (auto d : s.shape) elems *= d;
    logical.assign(elems, 0.0f);
    if (is_scale(s.name)) {
      if (scale_of != s.name.substr(0, s.name.size() - 6) || scales.size() != elems)
        return R(Status::error("internal: '" + s.name + "' does not follow its int8 weight"));
      logical = scales;
    } else if (Status st = fill(s.name); !st) {
      return R(Status::error("exporting '" + s.name + "': " + st.message()));
    }
    if (const auto g = smooth_group(s.name)) {
      auto sm = smoothing(*g);
      if (!sm) return R(Status::error("smoothing '" + s.name + "': " + sm.message()));
      const std::vector<float>& f = *sm.value();
      if (s.name == g->lin_w) {
        for (size_t i = 0; i < logical.size(); ++i) logical[i] *= f[i % f.size()];
      } else {
        for (size_t j = 0; j < logical.size(); ++j) logical[j] /= f[j];
      }
    }
    for (float v : logical)
      if (!std::isfinite(v))
        return R(Status::error(ck.origin + ": tensor for '" + s.name + "' contains NaN or Inf (source checkpoint)"));
    const void* data = logical.data();
    uint64_t nbytes = elems * 4;
    if (s.layout == format::Layout::panel16) {
      const size_t N = s.shape[0], K = s.shape[1];
      nbytes = format::packed_bytes(N, K, format::dtype_bytes(s.dtype));
      stored.resize(nbytes);
      if (s.dtype == format::DType::bf16) {
        format::pack_panel16_bf16(logical.data(), N, K, reinterpret_cast<uint16_t*>(stored.data()));
      } else if (s.dtype == format::DType::i8) {
        scales.assign(N, 0.0f);
        scale_of = s.name;
        if (!format::quantize_panel16_i8(logical.data(), N, K, reinterpret_cast<int8_t*>(stored.data()),
                                         scales.data()))
          return R(Status::error("internal: '" + s.name + "' not finite after the check"));
      } else {
        format::pack_panel16_f32(logical.data(), N, K, reinterpret_cast<float*>(stored.data()));
      }
      data = stored.data();
    } else if (s.dtype == format::DType::bf16) {
      stored.resize(elems * 2);
      auto* d = reinterpret_cast<uint16_t*>(stored.data());
      for (uint64_t k = 0; k < elems; ++k) d[k] = format::f32_to_bf16(logical[k]);
      data = stored.data();
      nbytes = elems * 2;
    }
    // Check what is written, not only what was read: a finite f32 above the largest bf16 (3.3895e38) rounds to
    // ±Inf. (f32 output is bit-exact, so the check above covers it.)
    if (s.dtype == format::DType::bf16) {
      const auto* h = reinterpret_cast<const uint16_t*>(data);
      for (uint64_t k = 0; k < nbytes / 2; ++k)
        if ((h[k] & 0x7f80u) == 0x7f80u) {
          size_t bad = 0;  // the logical element that overflowed (the packed order differs)
          while (bad + 1 < logical.size() && std::isfinite(static_cast<double>(format::bf16_to_f32(
                                                 format::f32_to_bf16(logical[bad])))))
            ++bad;
          char v[32];
          std::snprintf(v, sizeof v, "%.7g", static_cast<double>(logical[bad]));
          return R(Status::error(ck.origin + ": tensor for '" + s.name + "' element " + std::to_string(bad) + " = " +
                                 v + " is finite in f32 but rounds to " + (logical[bad] < 0 ? "-" : "+") +
                                 "Inf in bf16 (largest bf16 is 3.3895e38): export with --dtype f32 or fix the "
                                 "checkpoint"));
        }
    }
    if (Status st = writer->add(s.name, s.dtype, s.layout, s.shape, data, nbytes); !st) return R(st);
    prog.add(nbytes);
  }
  if (Status st = writer->finish(); !st) return R(st);
  rep.file_bytes = 128;
  {
    // the writer knows the size; stat keeps the API small
    if (FILE* f = std::fopen(out_path.c_str(), "rb")) {
      std::fseek(f, 0, SEEK_END);
      rep.file_bytes = static_cast<uint64_t>(std::ftell(f));
      std::fclose(f);
    }
  }
  return rep;
}

}  // namespace lewam::exporter
