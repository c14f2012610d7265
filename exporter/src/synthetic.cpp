// Synthetic checkpoints: upstream-layout configs plus a generator that produces each upstream-named tensor on demand
// (deterministic per seed and name), so the full 1.03 B-parameter model streams through the normal conversion path
// without ever being held in memory.
#include <cmath>

#include "lewam/exporter/export.h"
#include "upstream.h"

namespace lewam::exporter {

using nlohmann::json;

namespace {

uint64_t splitmix64(uint64_t& s) {
  uint64_t z = (s += 0x9E3779B97F4A7C15ull);
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

uint64_t fnv1a(const std::string& s) {
  uint64_t h = 0xcbf29ce484222325ull;
  for (unsigned char c : s) h = (h ^ c) * 0x100000001b3ull;
  return h;
}

bool ends_with(const std::string& s, const char* suf) {
  const size_t n = std::char_traits<char>::length(suf);
  return s.size() >= n && s.compare(s.size() - n, n, suf) == 0;
}

// Fills dst with uniform values in [lo, hi): two 24-bit draws per 64-bit state step.
void fill_uniform(uint64_t seed, float* dst, uint64_t n, float lo, float hi) {
  uint64_t s = seed;
  const float scale = (hi - lo) / 16777216.0f;
  uint64_t i = 0;
  for (; i + 1 < n; i += 2) {
    const uint64_t r = splitmix64(s);
    dst[i] = lo + static_cast<float>(r & 0xffffff) * scale;
    dst[i + 1] = lo + static_cast<float>((r >> 24) & 0xffffff) * scale;
  }
  if (i < n) dst[i] = lo + static_cast<float>(splitmix64(s) & 0xffffff) * scale;
}

class SyntheticSource final : public TensorSource {
 public:
  SyntheticSource(uint64_t seed, std::string label, const ModelConfig& cfg, float outlier_gain)
      : seed_(seed), label_(std::move(label)), outlier_gain_(outlier_gain) {
    for (Component c : {Component::predictor, Component::encoder}) {
      auto& v = infos_[static_cast<int>(c)];
      for (auto& r : required_tensors(c, cfg, true)) v.push_back({r.name, "F32", true, r.shape});
    }
    // Upstream also stores these training-only tensors; include them so the inventory looks like the release.
    const uint64_t D = cfg.predictor.token_dim, P = cfg.predictor.context_length, E = cfg.encoder.hidden;
    auto& pv = infos_[0];
    pv.push_back({"mask_token", "F32", true, {1, 1, D}});
    pv.push_back({"query_pos_embed", "F32", true, {1, P, D}});
    pv.push_back({"next_feature_head.net.0.weight", "F32", true, {4 * D, D}});
    pv.push_back({"next_feature_head.net.0.bias", "F32", true, {4 * D}});
    pv.push_back({"next_feature_head.net.3.weight", "F32", true, {E, 4 * D}});
    pv.push_back({"next_feature_head.net.3.bias", "F32", true, {E}});
    grid_ = cfg.encoder.patch_size ? cfg.encoder.image_size / cfg.encoder.patch_size : 0;
  }
  const std::vector<SourceTensorInfo>& list(Component c) const override { return infos_[static_cast<int>(c)]; }
  std::string describe(Component c) const override {
    return label_ + (c == Component::predictor ? " predictor/diffusion_pytorch_model.safetensors"
                                               : " vision_encoder/model.safetensors");
  }
  Status read_f32(Component c, const std::string& name, float* dst, uint64_t count) override {
    const SourceTensorInfo* info = nullptr;
    for (const auto& t : infos_[static_cast<int>(c)])
      if (t.name == name) info = &t;
    if (!info) return Status::error(describe(c) + ": no tensor '" + name + "'");
    uint64_t n = 1;
    for (uint64_t d : info->shape) n *= d;
    if (n != count) return Status::error(describe(c) + ": tensor '" + name + "' size mismatch");
    const uint64_t s = seed_ * 0x9E3779B97F4A7C15ull ^ fnv1a(name) ^ (c == Component::encoder ? 0x5555u : 0u);
    generate(name, info->shape, s, dst, n);
    return Status::ok();
  }

 private:
  void generate(const std::string& name, const std::vector<uint64_t>& shape, uint64_t s, float* dst, uint64_t n) {
    if (name == "embeddings.position_embeddings") {  // the fixed 2-D sin-cos table (docs/model.md §4.2)
      const uint64_t E = shape[2], q = E / 4;
      for (uint64_t tok = 0; tok < shape[1]; ++tok) {
        const double r = double(tok / grid_), col = double(tok % grid_);
        for (uint64_t k = 0; k < E; ++k) {
          const uint64_t quarter = k / q, j = k % q;
          const double w = std::pow(10000.0, -double(j) / double(q));
          const double x = (quarter < 2 ? col : r) * w;
          dst[tok * E + k] = quarter >= 4 ? 0.0f : static_cast<float>((quarter % 2 == 0) ? std::sin(x) : std::cos(x));
        }
      }
      return;
    }
    if (name == "vision_fuser.layer_logits") {  // initial logits (final layer ln 124) plus trained-looking noise
      fill_uniform(s, dst, n, -0.5f, 0.5f);
      const uint64_t E = shape[1];
      for (uint64_t c = 0; c < E; ++c) dst[(shape[0] - 1) * E + c] += std::log(124.0f);
      return;
    }
    const bool norm_weight = ends_with(name, "norm.weight") || ends_with(name, "layernorm_before.weight") ||
                             ends_with(name, "layernorm_after.weight") || name == "layernorm.weight" ||
                             ends_with(name, "norm_q.weight") || ends_with(name, "norm_k.weight");
    if (norm_weight) {
      fill_uniform(s, dst, n, 0.9f, 1.1f);
      if (outlier_gain_ > 1.0f &&
          (ends_with(name, "layernorm_before.weight") || ends_with(name, "layernorm_after.weight")) && n >= 4)
        for (uint64_t c = 7 % (n / 4); c < n; c += n / 4) dst[c] *= outlier_gain_;
      return;
    }
    if (ends_with(name, ".bias")) {
      fill_uniform(s, dst, n, -0.02f, 0.02f);
      return;
    }
    if (name == "task_embed.weight") {
      fill_uniform(s, dst, n, -1.0f, 1.0f);
      return;
    }
    if (shape.size() >= 2) {  // Linear / conv weight: variance 1/fan_in (uniform ±sqrt(3/fan_in))
      uint64_t fan_in = 1;
      for (size_t i = 1; i < shape.size(); ++i) fan_in *= shape[i];
      float a = std::sqrt(3.0f / static_cast<float>(fan_in));
      if (name.find("adaLN_modulation") != std::string::npos) a *= 0.5f;  // modest, nonzero gates
      fill_uniform(s, dst, n, -a, a);
      return;
    }
    fill_uniform(s, dst, n, -0.02f, 0.02f);
  }

  uint64_t seed_;
  std::string label_;
  float outlier_gain_ = 1.0f;
  uint64_t grid_ = 0;
  std::vector<SourceTensorInfo> infos_[2];
};

}  // namespace

void synthetic_configs(SyntheticKind kind, uint64_t seed, Checkpoint& ck) {
  const bool full = kind == SyntheticKind::full;
  const uint32_t E = full ? 1280 : 64, enc_layers = full ? 32 : 2, enc_heads = full ? 16 : 4, Fe = full ? 5120 : 256;
  const uint32_t image = full ? 224 : 56, patch = 14, grid = image / patch;
  const uint32_t D = full ? 1280 : 64, heads = full ? 16 : 4, dim_head = full ? 80 : 16, F = full ? 5120 : 256;
  const uint32_t depth = full ? 12 : 2, A = 14, block = 32, NT = 50;
  ck.origin = std::string("synthetic ") + (full ? "full" : "tiny") + " (seed " + std::to_string(seed) + ")";
  ck.model_index_path = ck.origin + " model_index.json";
  ck.predictor_path = ck.origin + " predictor/config.json";
  ck.encoder_path = ck.origin + " vision_encoder/config.json";
  ck.scheduler_path = ck.origin + " scheduler/scheduler_config.json";
  ck.stats_path = ck.origin + " stats/dataset_stats.json";
  ck.model_index = {{"_class_name", "LeWAMPipeline"},
                    {"_diffusers_version", "0.35.2"},
                    {"action_dim", A},
                    {"action_horizon", block},
                    {"infer_steps", 10},
                    {"encoder_type", "ijepa"},
                    {"predictor", {"lewam", "LeWAMModel"}},
                    {"scheduler", {"diffusers", "FlowMatchEulerDiscreteScheduler"}},
                    {"vision_encoder", {"transformers", "IJepaModel"}}};
  ck.predictor = {{"_class_name", "LeWAMModel"},
                  {"_diffusers_version", "0.35.2"},
                  {"action_block_size", block},
                  {"num_transition", 1},
                  {"depth", depth},
                  {"heads", heads},
                  {"dim_head", dim_head},
                  {"input_dim", E},
                  {"token_dim", nullptr},
                  {"vision_hidden_dim", D},
                  {"action_hidden_dim", D},
                  {"vision_mlp_dim", F},
                  {"action_mlp_dim", F},
                  {"dropout", 0.0},
                  {"gradient_checkpointing", false},
                  {"num_tasks", NT},
                  {"context_length", grid * grid},
                  {"grid_h", grid},
                  {"grid_w", grid},
                  {"rope_theta", 10000.0},
                  {"action_dim", A},
                  {"vision_feature_fusion_enabled", true},
                  {"vision_feature_fusion_num_layers", enc_layers},
                  {"vision_feature_fusion_initial_final_weight", 0.8}};
  if (!full) ck.predictor["token_dim"] = D;  // exercise both spellings (full: null → input_dim)
  ck.encoder = {{"architectures", {"IJepaModel"}},
                {"model_type", "ijepa"},
                {"hidden_size", E},
                {"num_hidden_layers", enc_layers},
                {"num_attention_heads", enc_heads},
                {"intermediate_size", Fe},
                {"hidden_act", "gelu"},
                {"hidden_dropout_prob", 0.0},
                {"attention_probs_dropout_prob", 0.0},
                {"initializer_range", 0.02},
                {"layer_norm_eps", 1e-6},
                {"image_size", image},
                {"patch_size", patch},
                {"num_channels", 3},
                {"qkv_bias", true},
                {"torch_dtype", "float32"}};
  ck.scheduler = {{"_class_name", "FlowMatchEulerDiscreteScheduler"},
                  {"_diffusers_version", "0.35.2"},
                  {"num_train_timesteps", 1000},
                  {"shift", 1.0},
                  {"use_dynamic_shifting", false}};
  json mean = json::array(), stdv = json::array();
  uint64_t s = seed ^ 0xA5A5A5A5ull;
  for (uint32_t i = 0; i < A; ++i) {
    mean.push_back(double(splitmix64(s) % 2000) / 1000.0 - 1.0);
    stdv.push_back(0.1 + double(splitmix64(s) % 500) / 1000.0);
  }
  ck.stats = {{"action", {{"default", {{"global_mean", mean}, {"global_std", stdv}}}}}};
}

Checkpoint make_synthetic_checkpoint(SyntheticKind kind, uint64_t seed, float outlier_gain) {
  Checkpoint ck;
  synthetic_configs(kind, seed, ck);
  if (outlier_gain > 1.0f) ck.origin += " with outlier channels x" + std::to_string(outlier_gain);
  auto cfg = build_config(ck, ExportOptions{});
  // The synthetic configs are valid by construction; an error here is a bug in this file.
  ck.tensors = std::make_unique<SyntheticSource>(seed, ck.origin, cfg ? *cfg : ModelConfig{}, outlier_gain);
  return ck;
}

}  // namespace lewam::exporter
