// BringUpPolicy: a Policy without a model, for bringing up the loop, the HAL and the cameras on the robot
// (`lewam-run --policy bringup`) and for tests. It emits delta_joints chunks: action k = amplitude·sin(phase)
// on every joint (0 on the grippers), so with amplitude 0 the arms hold the pose measured at each observation, and
// with a small amplitude they sway around it. Its "inference" takes latency_ns (sleeping), checks the images like
// the real policy (non-null, 4:3) and never allocates.
#pragma once

#include <cstdint>

#include "lewam/policy.h"

namespace lewam::control {

struct BringUpPolicyConfig {
  int horizon = 32;
  uint32_t execute_steps = 24;
  double amplitude_rad = 0.0;
  double period_s = 4.0;          // of the sway
  int64_t latency_ns = 50'000'000;
  uint32_t num_tasks = 50;
};

class BringUpPolicy final : public Policy {
 public:
  explicit BringUpPolicy(const BringUpPolicyConfig& config = {});
  const ModelConfig& config() const override { return model_; }
  InferStatus infer(const ImageView& head, const ImageView& left, const ImageView& right, int task_id,
                    const float* noise, float* out_actions, StageCapture* capture = nullptr,
                    const ChunkGuidance* guidance = nullptr) noexcept override;  // guidance ignored
  void reseed_noise(uint64_t) noexcept override {}
  const StageTimings& last_timings() const noexcept override { return timings_; }
  size_t arena_bytes() const noexcept override { return 0; }
  size_t weight_bytes() const noexcept override { return 0; }

 private:
  BringUpPolicyConfig cfg_;
  ModelConfig model_;
  StageTimings timings_;
  int64_t t0_ = 0;
};

}  // namespace lewam::control
