#include "lewam/control/bringup_policy.h"

#include <cmath>

#include "lewam/control/realtime.h"

namespace lewam::control {

BringUpPolicy::BringUpPolicy(const BringUpPolicyConfig& config) : cfg_(config) {
  model_.action_mode = ActionMode::delta_joints;
  model_.execute_steps = cfg_.execute_steps;
  model_.predictor.horizon = static_cast<uint32_t>(cfg_.horizon);
  model_.predictor.action_dim = 14;
  model_.predictor.num_tasks = cfg_.num_tasks;
  t0_ = mono_ns();
}

InferStatus BringUpPolicy::infer(const ImageView& head, const ImageView& left, const ImageView& right, int task_id,
                                 const float*, float* out, StageCapture*,
                                 const ChunkGuidance*) noexcept {
  const int64_t start = mono_ns();
  for (const ImageView* v : {&head, &left, &right}) {
    if (!v->data || v->width <= 0 || v->width * 3 != v->height * 4 || v->stride_bytes < 3 * v->width) {
      return InferStatus::bad_image;
    }
  }
  if (task_id < 0 || task_id >= static_cast<int>(cfg_.num_tasks)) return InferStatus::bad_task;
  // Delta relative to the pose at the observation: a(k) = A·(sin(w(t+k·dt)) − sin(w·t)), continuous across chunks
  // up to the pose the arm actually reached.
  const double w = 2.0 * M_PI / cfg_.period_s, t = static_cast<double>(start - t0_) * 1e-9, dt = 1.0 / 30.0;
  for (int k = 0; k < cfg_.horizon; ++k) {
    const double d = cfg_.amplitude_rad * (std::sin(w * (t + k * dt)) - std::sin(w * t));
    for (int i = 0; i < 14; ++i) out[k * 14 + i] = (i % 7 == 6) ? 0.0f : static_cast<float>(d);
  }
  sleep_until_ns(start + cfg_.latency_ns);
  timings_.total_ns = mono_ns() - start;
  return InferStatus::ok;
}

}  // namespace lewam::control
