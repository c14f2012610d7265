// The LeWAM policy: one observation (three RGB camera images + task id) → one denormalised action chunk.
//
// create() reads the weight file, validates it, binds every tensor of the graph and creates the backend that runs it
// (PolicyOptions::backend: the CPU kernels and worker pool, or the GLES compute backend), which plans and allocates
// all its memory there. infer() does no heap allocation, no file I/O and throws nothing; it is safe to call
// repeatedly from one thread.
#pragma once

#include <cstdint>
#include <memory>
#include <string>

#include "lewam/format/model_config.h"
#include "lewam/image_view.h"
#include "lewam/model/backend_kind.h"
#include "lewam/model/limits.h"
#include "lewam/status.h"

namespace lewam {

struct PolicyOptions {
  // cpu, gles, or automatic: GLES when a hardware GPU (not a software renderer) offers EGL + GLES 3.1, else CPU.
  model::BackendKind backend = model::BackendKind::automatic;
  int threads = 2;             // CPU worker threads incl. the caller (1..model::kMaxThreads)
  int first_cpu = -1;          // >= 0: pin worker i to CPU first_cpu + i (best effort)
  bool lock_memory = false;    // mlock the weights and the CPU arena (best effort, reported)
  uint64_t noise_seed = 42;    // seed of the built-in N(0,1) generator (used when infer() gets no noise)
  // CPU: a parallel region with less work (≈ multiply-adds) runs on the calling thread. Tests set 0 to push every
  // region through the pool's partitioning on tiny models.
  size_t min_parallel_work = size_t{1} << 18;
  // CPU, bf16 and int8 models: attention in f32 (K/V cache, queries and probabilities) instead of bf16, which it has
  // by default where the kernels multiply bf16 natively (avx512bf16, neonbf16; the other paths always run f32
  // attention); an int8 file's bf16 action ends then run in f32 too (on f32 copies of their weights). Slower; the
  // arithmetic the golden test's saved outputs and the int8 exactness oracle compute.
  bool f32_attention = false;
};

enum class InferStatus : uint8_t {
  ok = 0,
  bad_image,        // null data, not 4:3, too small, stride too short
  bad_task,         // task id outside [0, num_tasks)
  non_finite,       // the output contains NaN/Inf (the chunk must not be used)
  bad_guidance,     // ChunkGuidance inconsistent: null target with rows > 0, rows > horizon, d < 0, s < d,
                    // non-finite target or weight cap (negative cap included)
  backend_failed,   // the backend failed at run time (e.g. a lost GPU context); Policy::backend_failure() says why
  no_world_model,   // predict_future / observed_features on a file without the world-model head, or before an infer()
  bad_offset,       // predict_future: k outside [1, horizon], or a null output pointer
};
const char* to_string(InferStatus s);

// Real-Time Chunking guidance (Black et al. 2025, arXiv 2506.07339: training-free inpainting, identity-Jacobian
// variant): pulls the new chunk's first actions toward actions already committed from the previous chunk.
// Null guidance or target_rows == 0 runs exactly the unguided sampler (bit-identical outputs); delay,
// execution_horizon and the cap are validated whenever the pointer is non-null. Only rows [0, target_rows) of target
// are read. For a delta_joints file the target is in deltas too (relative to the state the new chunk is based on).
// The cap suits the file's Euler step count: ≈ steps (10 for the 10-step schedule; docs/architecture.md).
struct ChunkGuidance {
  static constexpr float kDefaultMaxGuidanceWeight = 10.0f;  // docs/architecture.md "RTC guidance"
  const float* target = nullptr;  // [horizon][action_dim], DENORMALISED policy units (same units as out_actions);
                                  // row k = the action the new chunk should agree with at its own index k
  int target_rows = 0;            // valid rows of target (0..horizon); rows >= target_rows get weight 0
  int delay = 0;                  // d: rows [0, d) get weight 1 (they execute before the new chunk arrives)
  int execution_horizon = 0;      // s: rows [d, s) get an exponentially decaying weight, rows >= s weight 0
  float max_guidance_weight = kDefaultMaxGuidanceWeight;  // beta: cap of the guidance weight (finite, >= 0)
};

// The parts of an Euler step, in the order they run (StageTimings::euler_part_ns). The predictor's four per-block
// parts are summed over its blocks; attention_out is the attention fused with its output projection.
enum class EulerPart : uint8_t { action_in, norm_qkv, qk_norm_kv, attention_out, norm_ffn, action_out };
inline constexpr size_t kEulerParts = static_cast<size_t>(EulerPart::action_out) + 1;  // action_out stays last
const char* to_string(EulerPart p) noexcept;

// The parts of the encoder, in the order they run (StageTimings::encoder_part_ns): the patch embedding (im2col, its
// GEMM, the position table), then per block LayerNorm + qkv, the attention fused with its output projection, and
// LayerNorm + MLP (summed over the blocks), and the final LayerNorm.
enum class EncoderPart : uint8_t { patch_embed, norm_qkv, attention_out, norm_mlp, final_norm };
inline constexpr size_t kEncoderParts = static_cast<size_t>(EncoderPart::final_norm) + 1;  // final_norm stays last
const char* to_string(EncoderPart p) noexcept;

// Median-free raw timings of the last infer() call, nanoseconds.
struct StageTimings {
  // adafuse_ns is 0 on an asynchronous backend (GLES): AdaFuse is then inside encoder_ns.
  int64_t preprocess_ns = 0, encoder_ns = 0, adafuse_ns = 0, vision_proj_ns = 0, prefill_ns = 0;
  int64_t steps_ns = 0;       // all Euler steps together
  int64_t step_ns[64] = {};   // per Euler step
  // Each EulerPart summed over all steps. Only on a synchronous backend (the CPU): on a GPU queue a call returns
  // before its work is done, so these stay 0 there. action_out includes the host's state update.
  int64_t euler_part_ns[kEulerParts] = {};
  // Each EncoderPart of the encoder, on a synchronous backend only (as euler_part_ns); inside encoder_ns.
  int64_t encoder_part_ns[kEncoderParts] = {};
  int64_t total_ns = 0;
};

// The stages of the graph, in the order they run: preprocess (the camera images to the encoder input), encoder
// (patch embedding, I-JEPA blocks, final LN), adafuse (each layer's fuse_accumulate, the post-fusion / plain LN),
// vision_proj, conditioning (the task's conditioning and adaLN modulations, only when the task changes), prefill (the
// vision tokens' K/V), steps (the Euler steps, each with its index), future (the world model's predict_future pass).
enum class Stage : uint8_t { preprocess, encoder, adafuse, vision_proj, conditioning, prefill, steps, future };
inline constexpr size_t kStages = static_cast<size_t>(Stage::future) + 1;  // future stays last
const char* to_string(Stage s) noexcept;

// The GPU's time per stage, nanoseconds (Policy::gpu_stage_timings). A backend that runs on a GPU queue measures it
// on the GPU (GLES: timer queries); StageTimings is the host clock around each stage, which on such a backend also
// holds the submission and the waits. One record covers an infer() and the predict_future() calls after it.
struct GpuStageTimings {
  bool valid = false;       // false: the backend does not time the GPU, timing is off, or the results are unusable
  const char* method = "";  // how they were measured, e.g. "timestamp queries (GL_EXT_disjoint_timer_query)"
  int64_t stage_ns[kStages] = {};  // per Stage; preprocess runs on the CPU and is host time (preprocess + upload)
  int64_t step_ns[64] = {};        // per Euler step (they sum to stage_ns[steps])
  int steps = 0;                   // Euler steps timed
  int64_t total_ns = 0;            // the sum of stage_ns
  int64_t at(Stage s) const noexcept { return stage_ns[static_cast<size_t>(s)]; }
};

// Optional per-stage capture for parity tests (points into caller-owned buffers; null = not captured).
struct StageCapture {
  float* encoder_layers = nullptr;  // [L][Pe][E]: the 32 captured features (last = after final LN)
  float* encoder_input = nullptr;   // [3][image][image] pixel_values after normalise + resize
  float* fused = nullptr;           // [Pe][E]: AdaFuse output (or plain LN when fusion is off)
  float* vision_tokens = nullptr;   // [P][D]: vision_proj output Z0
  float* first_velocity = nullptr;  // [H][A]: velocity of Euler step 0 (the model's, before any RTC correction)
  float* normalized_actions = nullptr;  // [H][A]: final x before de-normalisation
};

class Policy {
 public:
  static Result<std::unique_ptr<Policy>> create(const std::string& weights_path, const PolicyOptions& options = {});
  virtual ~Policy() = default;

  virtual const ModelConfig& config() const = 0;
  int horizon() const { return static_cast<int>(config().predictor.horizon); }
  int action_dim() const { return static_cast<int>(config().predictor.action_dim); }

  // out_actions: horizon × action_dim floats, row-major, denormalised (a = x·std + mean).
  // noise: horizon × action_dim N(0,1) samples, or null to draw from the built-in seeded generator.
  // guidance: optional RTC inpainting toward committed actions (null = unguided); validated → bad_guidance.
  virtual InferStatus infer(const ImageView& head, const ImageView& left, const ImageView& right, int task_id,
                            const float* noise, float* out_actions, StageCapture* capture = nullptr,
                            const ChunkGuidance* guidance = nullptr) noexcept = 0;

  virtual void reseed_noise(uint64_t seed) noexcept = 0;
  // Fills out[horizon × action_dim] with the next samples of the built-in generator: exactly those infer() with a
  // null noise would have drawn, so draw_noise(n) then infer(..., n, ...) is bit-identical to infer(..., nullptr, ...)
  // (the flight recorder stores n). The default, for policies that ignore the noise, writes zeros.
  virtual void draw_noise(float* out) noexcept {
    for (int i = 0, n = horizon() * action_dim(); i < n; ++i) out[i] = 0.0f;
  }
  virtual const StageTimings& last_timings() const noexcept = 0;
  // The GPU time per stage of the last infer() that ran (one refused before it computes, as bad_image, bad_task or
  // bad_guidance, keeps the previous record) and the predict_future() calls after it; valid = false on a backend
  // that does not measure it (the CPU) or after backend_failed. It waits for the GPU's timing results of that work
  // (already done when infer() has returned): call it after infer() / predict_future(), from their thread. No heap
  // allocation.
  virtual const GpuStageTimings& gpu_stage_timings() noexcept {
    static const GpuStageTimings none{};
    return none;
  }
  // Activation memory of the backend's plan (CPU: arena + preprocessing buffers; GLES: GPU buffers).
  virtual size_t arena_bytes() const noexcept = 0;
  // The backend that runs the graph, e.g. "cpu (avx512bf16, 2 threads)"; "none" for policies without one.
  virtual std::string backend_name() const { return "none"; }
  // Why the last infer() returned backend_failed (empty otherwise).
  virtual std::string backend_failure() const { return {}; }
  virtual size_t weight_bytes() const noexcept = 0;

  // World-model monitor (docs/deployment.md, "World-model monitor"). A file that carries the predictor's future head
  // (next_feature_head, mask_token, query_pos_embed) has a world model; older files load unchanged without one.
  virtual bool has_world_model() const noexcept { return false; }
  // After an infer() that returned ok: the final-layer, LayerNorm'd I-JEPA features [patches][encoder dim] (float32,
  // row-major, patch-major) the model predicts for the frame k action rows (1..horizon) after that infer()'s
  // observation, from its vision K/V and its denoised chunk (upstream predict_future_states_from_actions, one grid at
  // offset k). No heap allocation; call it from the thread that calls infer(), after the chunk is published. It
  // leaves the next infer() unchanged (bit for bit). non_finite: the features contain NaN/Inf (must not be scored);
  // backend_failed: as for infer(). An infer() refused before it computes (bad_image, bad_task, bad_guidance) keeps
  // the previous ok one's state; any other infer() that does not return ok leaves no_world_model until the next ok.
  virtual InferStatus predict_future(int k, float* out_features) noexcept {
    (void)k;
    (void)out_features;
    return InferStatus::no_world_model;
  }
  // The last ok infer()'s own final-layer, LayerNorm'd encoder output [patches][encoder dim] (computed by the encoder
  // anyway): the target an earlier predict_future() for this frame is scored against.
  virtual InferStatus observed_features(float* out_features) noexcept {
    (void)out_features;
    return InferStatus::no_world_model;
  }
};

}  // namespace lewam
