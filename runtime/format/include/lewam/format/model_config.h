// The model configuration block of a .lwm weight file: every hyperparameter the runtime needs.
// The runtime reads nothing but the .lwm file; the exporter fills this from the upstream configs.
// docs/format.md specifies the on-disk encoding of this struct field by field (little-endian, fixed width).
//
// Contract shared by exporter, runtime and the PyTorch reference (tests/reference). Tensor names in the file:
//
//   name                          shape (logical)        dtype        layout
//   --- encoder (I-JEPA ViT) ---
//   enc.patch.w                   [E, 3*ps*ps]           W            packed   (conv weight [E,3,ps,ps] flattened c,ky,kx)
//   enc.patch.b                   [E]                    f32
//   enc.pos                       [Pe, E]                f32                   (Pe = (image/ps)^2)
//   enc.{l}.ln1.w / .ln1.b        [E]                    f32                   (layernorm_before)
//   enc.{l}.qkv.w                 [3E, E]                W            packed   (query | key | value rows fused)
//   enc.{l}.qkv.b                 [3E]                   f32
//   enc.{l}.proj.w                [E, E]                 W            packed   (attention.output.dense)
//   enc.{l}.proj.b                [E]                    f32
//   enc.{l}.ln2.w / .ln2.b        [E]                    f32                   (layernorm_after)
//   enc.{l}.fc1.w / .fc1.b        [Fe, E] / [Fe]         W / f32      packed   (intermediate.dense)
//   enc.{l}.fc2.w / .fc2.b        [E, Fe] / [E]          W / f32      packed   (output.dense)
//   enc.ln.w / enc.ln.b           [E]                    f32                   (final layernorm)
//   --- AdaFuse (only when fusion_enabled) ---
//   fuse.weights                  [L, E]                 f32                   softmax(layer_logits, axis 0), precomputed
//   fuse.post.w / fuse.post.b     [E]                    f32                   post_fusion_norm
//   --- predictor ---
//   vproj.fc1.w / .fc1.b          [4D, E] / [4D]         W / f32      packed
//   vproj.fc2.w / .fc2.b          [D, 4D] / [D]          W / f32      packed
//   aproj.fc1.w / .fc1.b          [4D, A] / [4D]         W / f32      packed
//   aproj.fc2.w / .fc2.b          [D, 4D] / [D]          W / f32      packed
//   ahead.fc1.w / .fc1.b          [4D, D] / [4D]         W / f32      packed
//   ahead.fc2.w / .fc2.b          [A, 4D] / [A]          W / f32      packed
//   task_embed                    [NT, D]                f32
//   time.emb                      [steps+1, D]           f32                   row 0 = TimeEmb(0); row k+1 = TimeEmb(t_k)
//   pred.{i}.ada.w / .ada.b       [6D, D] / [6D]         W / f32      packed   adaLN_modulation.1
//   pred.{i}.attn_ln.w / .b       [D]                    f32                   attn.norm (affine, eps attn_ln_eps)
//   pred.{i}.qkv.w                [3I, D]                W            packed   attn.to_qkv (no bias)
//   pred.{i}.q_norm.w / k_norm.w  [I]                    f32                   RMSNorm scales
//   pred.{i}.out.w / .out.b       [D, I] / [D]           W / f32      packed   attn.to_out.0
//   pred.{i}.fc1.w / .fc1.b       [F, D] / [F]           W / f32      packed   mlp.net.0
//   pred.{i}.fc2.w / .fc2.b       [D, F] / [D]           W / f32      packed   mlp.net.3
//   pred.norm.w / pred.norm.b     [D]                    f32                   transformer.norm
//   rope.cos / rope.sin           [P + H, dim_head/2]    f32                   rows 0..P-1 vision (0, p/gw, p%gw),
//                                                                              rows P..P+H-1 action k (k, -1, -1);
//                                                                              column j = rotation pair j: pairs of the
//                                                                              t chunk (d_t/2), then h (d_h/2), then w
//   sched.sigmas                  [steps+1]              f32                   σ_0..σ_{steps-1}, terminal 0
//   sched.dt                      [steps]                f32                   σ_{k+1} − σ_k
//   sched.t                       [steps]                f32                   model time t_k = σ_k·1000 (fp32, not bf16-rounded)
//   action.mean / action.std      [A]                    f32                   std already clipped at 1e-6
//   --- world model (optional group: all of it or none; format 1.2) ---
//   future.mask_token             [D]                    f32                   mask_token
//   future.query_pos              [P, D]                 f32                   query_pos_embed
//   future.head.fc1.w / .b        [4D, D] / [4D]         W / f32      packed   next_feature_head.net.0 (f32 in int8)
//   future.head.fc2.w / .b        [E, 4D] / [E]          W / f32      packed   next_feature_head.net.3 (f32 in int8)
//   future.rope.cos / .sin        [H * P, dim_head/2]    f32                   row (k-1)*P + p: grid at offset k,
//                                                                              patch p: position (k, p/gw, p%gw)
//
//   W = the file's weight dtype (f32 or bf16, WeightDtype below); "packed" = layout PANEL16 (lewam/format/panel16.h).
//   All 1-D tensors and all precomputed tables are f32 in every file dtype.
//   int8 files: W = i8 for the encoder blocks' qkv / proj / fc1 / fc2, vproj.fc1 / fc2 and the predictor blocks' ada /
//   qkv / out / fc1 / fc2, each with NAME.w_scale [N] f32 (the per-output-channel scale, quantize_panel16_i8); every
//   other packed weight (enc.patch.w, aproj.*, ahead.*: the image and action ends, 1.3 % of the weights) is f32, as
//   are the activations between the int8 GEMMs and the attention (docs/format.md "int8 files").
#pragma once

#include <cstdint>

namespace lewam {

enum class WeightDtype : uint32_t { f32 = 0, bf16 = 1, int8 = 2 };

// How the policy's output must be interpreted by the control runtime.
enum class ActionMode : uint32_t {
  absolute_joints = 0,  // a = absolute joint/gripper targets (RoboTwin checkpoint)
  delta_joints = 1,     // a = target − joint state measured at the observation time (paper's real-robot checkpoint)
};

struct EncoderConfig {
  uint32_t image_size = 224;   // square encoder input, pixels
  uint32_t patch_size = 14;
  uint32_t channels = 3;
  uint32_t hidden = 1280;      // E
  uint32_t layers = 32;
  uint32_t heads = 16;
  uint32_t mlp = 5120;         // Fe (intermediate_size)
  float ln_eps = 1e-6f;        // layer_norm_eps (HF default 1e-12 when absent)
  float image_mean = 0.5f;     // (x − mean)/std, same for all channels
  float image_std = 0.5f;
};

struct PredictorConfig {
  uint32_t token_dim = 1280;       // D
  uint32_t heads = 16;
  uint32_t dim_head = 80;          // inner I = heads·dim_head
  uint32_t mlp = 5120;             // F (block FFN width)
  uint32_t depth = 12;
  uint32_t action_dim = 14;        // A
  uint32_t horizon = 32;           // H = action_block_size · num_transition
  uint32_t num_tasks = 50;         // NT
  uint32_t context_length = 256;   // P = grid_h · grid_w
  uint32_t grid_h = 16, grid_w = 16;
  float rope_theta = 10000.0f;
  uint32_t rope_dt = 26, rope_dh = 26, rope_dw = 28;  // head-dim split (t | h | w), docs/model.md §7.4
  uint32_t fusion_enabled = 1;
  uint32_t fusion_layers = 32;     // L, must equal EncoderConfig::layers when fusion is on
  uint32_t time_freq_dim = 256;
  float norm_eps = 1e-6f;          // norm1 / norm2 (no affine)
  float attn_ln_eps = 1e-5f;       // attn.norm (affine)
  float qk_norm_eps = 1e-6f;       // RMSNorm q / k
  float final_ln_eps = 1e-5f;      // transformer.norm
  float fuse_eps = 1e-5f;          // AdaFuse pre/post LN; also the no-fusion plain LN
};

struct CanvasConfig {
  uint32_t canvas_h = 384, canvas_w = 320;
  uint32_t head_h = 256, head_w = 320;     // top, full width
  uint32_t wrist_h = 128, wrist_w = 160;   // bottom row: left wrist | right wrist
};

struct ScheduleConfig {
  uint32_t steps = 10;              // Euler steps; sched.* tensors have this length
  float shift = 1.0f;
  uint32_t num_train_timesteps = 1000;
};

struct ModelConfig {
  WeightDtype weight_dtype = WeightDtype::f32;
  ActionMode action_mode = ActionMode::absolute_joints;
  uint32_t execute_steps = 24;      // actions executed per chunk by default (replan_steps upstream)
  EncoderConfig encoder;
  PredictorConfig predictor;
  CanvasConfig canvas;
  ScheduleConfig schedule;
  uint64_t arena_bytes = 0;         // reserved: written 0, not read (memory is each backend's plan; docs/format.md)
};

}  // namespace lewam
