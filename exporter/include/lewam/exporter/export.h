// lewam-export as a library: read an upstream LeWAM checkpoint (diffusers layout) or build a synthetic one in memory,
// check it against the architecture its configs describe, convert, precompute and write a .lwm file.
// Both checkpoint kinds go through the same conversion code (export_model); only the TensorSource differs.
#pragma once

#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "lewam/format/model_config.h"
#include "lewam/status.h"

namespace lewam::exporter {

enum class Component { predictor, encoder };

struct SourceTensorInfo {
  std::string name;  // upstream name (encoder: with any "ijepa." prefix already stripped)
  std::string dtype; // safetensors dtype string
  bool convertible = true;
  std::vector<uint64_t> shape;
};

// Where tensor data comes from: mmapped safetensors files or a seeded generator.
class TensorSource {
 public:
  virtual ~TensorSource() = default;
  virtual const std::vector<SourceTensorInfo>& list(Component c) const = 0;
  // Writes the tensor as fp32 into dst (count = number of elements, checked).
  virtual Status read_f32(Component c, const std::string& name, float* dst, uint64_t count) = 0;
  virtual void release(Component, const std::string&) {}
  virtual std::string describe(Component c) const = 0;  // file name for messages
};

struct Checkpoint {
  std::string origin;  // directory, or "synthetic tiny (seed 1)"
  nlohmann::json model_index, predictor, encoder, scheduler, stats;
  std::string model_index_path, predictor_path, encoder_path, scheduler_path, stats_path;
  std::unique_ptr<TensorSource> tensors;
  // Task id → name (CheckpointOptions::tasks); empty: the file stores none and takes numeric tasks only.
  std::vector<std::string> task_names;
};

// What a checkpoint folder may lack and where it is then found (upstream's evaluation takes them the same way).
struct CheckpointOptions {
  std::string stats;    // dataset_stats.json used instead of CHECKPOINT/stats/dataset_stats.json
  std::string encoder;  // a transformers I-JEPA folder (config.json, model.safetensors or its sharded index) used
                        // instead of CHECKPOINT/vision_encoder/
  std::string tasks;    // task_name_to_id.json ({"name": id, ...}, ids 0..num_tasks-1 each once): stored in the file
};

// Reads the JSON files and opens (mmaps) the safetensors files: one per component, or the shards that its
// NAME.safetensors.index.json lists (what save_pretrained writes above its shard size). Errors name the file.
Result<Checkpoint> load_checkpoint_dir(const std::string& dir, const CheckpointOptions& options = {});
// Reads a task_name_to_id.json into names[id]; the error names the file and the entry.
Status read_task_names(const std::string& path, std::vector<std::string>& names);

enum class SyntheticKind { full, tiny };
// The released architecture (full, 1.03 B parameters) or a tiny one, with seeded weights scaled like a trained net.
// Tensors are generated on demand, one at a time, in upstream naming.
// outlier_gain > 1: the encoder's pre-norm LayerNorm gains (layernorm_before / _after) of 4 channels (c ≡ 7 mod
// E/4) are that many times the rest, the activation outlier channels trained ViTs show, which per-row int8
// quantization of the LayerNorm's output suffers from (docs/performance.md, int8 fidelity).
Checkpoint make_synthetic_checkpoint(SyntheticKind kind, uint64_t seed, float outlier_gain = 1.0f);
// The upstream-layout JSON configs of a synthetic model (what make_synthetic_checkpoint uses).
void synthetic_configs(SyntheticKind kind, uint64_t seed, Checkpoint& out);
// Replaces a checkpoint's dataset statistics with a dataset_stats.json (lewam-export --stats, also for --synthetic:
// random weights with a real robot's action mean and spread). The export validates its content; errors name the file.
Status replace_stats(Checkpoint& ck, const std::string& path);

struct ExportOptions {
  WeightDtype dtype = WeightDtype::f32;
  std::optional<uint32_t> steps;   // default: model_index.json infer_steps (10 when absent)
  std::optional<double> shift;     // default: 1.0 (as the upstream deployment)
  std::optional<ActionMode> action_mode;
  std::optional<uint32_t> execute_steps;  // default: min(24, horizon)
  bool progress = false;           // a line per ~5% on stderr
  // int8 only: SmoothQuant-style per-input-channel smoothing (alpha 0.5) of the LayerNorm-fed int8 linears (encoder
  // qkv and fc1, predictor qkv), folded into the LayerNorm's affine: s_j = sqrt(|g_j| + |b_j|) / sqrt(max_n |W_nj|),
  // g, b /= s and W[:, j] *= s (the same function in f32). Moves the activation outlier channels that the LayerNorm
  // gains make into the weights, whose per-channel scales absorb them (docs/format.md "int8 files").
  bool smooth = false;
  // Write the world-model group (future.*) when the checkpoint has its tensors. false: leave it out, so the file is
  // 1.0 / 1.1 and loads in runtimes that predate the group (docs/format.md §7).
  bool world_model = true;
};

// Parses and cross-checks every config; the error lists all problems found.
Result<ModelConfig> build_config(const Checkpoint& ck, const ExportOptions& opt);

// Checks every tensor the architecture needs (missing / unexpected / wrong shape / wrong dtype, all in one error).
Status check_tensors(const Checkpoint& ck, const ModelConfig& cfg);

struct ExportReport {
  ModelConfig config;
  uint64_t parameters = 0;             // elements read from the source checkpoint (known-unused tensors excluded)
  uint64_t checkpoint_parameters = 0;  // all elements in the source checkpoint
  uint64_t file_bytes = 0;
};

Result<ExportReport> export_model(Checkpoint& ck, const std::string& out_path, const ExportOptions& opt);

// ---- precomputation, exposed for tests ------------------------------------------------------------------------
struct EulerSchedule {
  std::vector<float> sigmas;  // steps + 1, terminal 0
  std::vector<float> dt;      // steps
  std::vector<float> timesteps;  // scheduler.timesteps (fp32 σ·N)
  std::vector<float> t;       // model time fed to TimeEmb: fp32((timestep / N) · N)
};
struct SchedulerParams {
  uint32_t num_train_timesteps = 1000;
  std::optional<double> shift_terminal;
};
// diffusers FlowMatchEulerDiscreteScheduler rebuilt with `shift`, then set_timesteps(steps).
Result<EulerSchedule> flow_match_euler_schedule(uint32_t steps, double shift, const SchedulerParams& p);

// rope.cos / rope.sin, [P + H][dim_head/2] each.
void rope_tables(const ModelConfig& cfg, std::vector<float>& cos, std::vector<float>& sin);
// The world model's query grids: row (k−1)·P + p = position (k, p / grid_w, p % grid_w) for offsets k = 1..H, with
// the arithmetic of rope_tables.
void future_rope_tables(const ModelConfig& cfg, std::vector<float>& cos, std::vector<float>& sin);

// TimeEmb(t) = W2·SiLU(W0·[cos(t·f), sin(t·f)] + b0) + b2; W0 [4D, F], W2 [D, 4D] row-major fp32.
void time_embedding(float t, uint32_t freq_dim, uint32_t D, const float* w0, const float* b0, const float* w2,
                    const float* b2, float* out);

// softmax over axis 0 of logits [L][E], computed in fp32-exact double and rounded.
void layer_softmax(const float* logits, uint32_t L, uint32_t E, float* out);

}  // namespace lewam::exporter
