// FakePolicy: a lewam::Policy test double for the control runtime. infer() writes a smooth, deterministic chunk
// (a function of the call index) after a configurable latency (a knob: set_latency() changes it between calls),
// spent sleeping or burning CPU on `burn_threads` threads (the caller plus helpers, like the real policy's worker
// pool). It can be told to stall (block inside infer() until released) after N calls, to emit NaN actions, or to
// fail calls (InferStatus::non_finite). `chunk_offset` shifts every other chunk's joints by ±offset, so consecutive
// chunks disagree (a jump at each boundary unless guidance removes it). It honours RTC guidance simply: rows [0, d)
// become the target, rows [d, s) blend linearly from the target to its own plan, rows >= s stay its own.
// With world_model set it also has a world model on a small patch grid (monitor tests): predict_future() writes
// predicted_value into every feature (and notes k), observed_features() observed_value, so every score is
// |predicted_value + k · predicted_per_k − observed_value|.
// Header-only; used by tests/control and tests/hil.
#pragma once

#include <algorithm>
#include <array>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <thread>
#include <vector>

#include "lewam/control/chunk.h"
#include "lewam/control/realtime.h"
#include "lewam/policy.h"

namespace lewam::test {

struct FakePolicyConfig {
  int horizon = 32;
  uint32_t execute_steps = 24;
  ActionMode mode = ActionMode::absolute_joints;
  int64_t latency_ns = 100'000'000;
  int burn_threads = 0;       // 0: sleep for the latency; N >= 1: spin on N threads (caller + N-1 helpers)
  double amplitude = 0.05;    // rad around the base pose (absolute) or per-action delta scale (delta)
  double chunk_offset = 0.0;  // rad added to every joint of even calls, subtracted on odd calls
  bool honour_guidance = true;
  hal::DualVector base = {0.0, 1.0, -1.0, 0.0, 0.0, 0.0, 0.03, 0.0, 1.0, -1.0, 0.0, 0.0, 0.0, 0.03};
  bool world_model = false;
  int grid = 4, feature_dim = 8;  // the world model's patch grid (grid × grid) and feature width
  float predicted_value = 0.0f, observed_value = 1.0f;
  float predicted_per_k = 0.0f;  // predict_future(k) writes predicted_value + k · predicted_per_k (which k was scored)
  int64_t future_latency_ns = 0;  // how long predict_future takes (sleeps)
  // >= 0: from this call on, row `bad_row` of every chunk gets bad_row_target (absolute joints) instead (screening)
  int64_t bad_row_after = -1;
  int64_t bad_row_until = -1;  // > bad_row_after: the bad rows stop at this call (exclusive); -1: never
  int bad_row = 19;
  hal::DualVector bad_row_target{};
};

class FakePolicy final : public Policy {
 public:
  explicit FakePolicy(const FakePolicyConfig& c = {}) : c_(c), latency_ns_(c.latency_ns) {
    cfg_.predictor.horizon = static_cast<uint32_t>(c.horizon);
    cfg_.predictor.action_dim = 14;
    cfg_.predictor.num_tasks = 50;
    cfg_.execute_steps = c.execute_steps;
    cfg_.action_mode = c.mode;
    cfg_.predictor.grid_h = cfg_.predictor.grid_w = static_cast<uint32_t>(c.grid);
    cfg_.predictor.context_length = static_cast<uint32_t>(c.grid * c.grid);
    cfg_.encoder.hidden = static_cast<uint32_t>(c.feature_dim);
    for (int i = 1; i < c.burn_threads; ++i) helpers_.emplace_back([this] { helper(); });
  }
  ~FakePolicy() override {
    quit_.store(true);
    release();
    for (auto& t : helpers_) t.join();
  }

  const ModelConfig& config() const override { return cfg_; }

  InferStatus infer(const ImageView& head, const ImageView& left, const ImageView& right, int task_id,
                    const float* /*noise*/, float* out, StageCapture* /*capture*/,
                    const ChunkGuidance* guidance = nullptr) noexcept override {
    const int64_t t0 = control::mono_ns();
    if (!head.data || !left.data || !right.data) return InferStatus::bad_image;
    if (task_id < 0 || task_id >= 50) return InferStatus::bad_task;
    if (guidance && guidance->target_rows > 0 &&
        (!guidance->target || guidance->target_rows > c_.horizon || guidance->delay < 0 ||
         guidance->execution_horizon < guidance->delay || guidance->delay > guidance->target_rows ||
         !(guidance->max_guidance_weight >= 0))) {
      bad_guidance_.fetch_add(1);
      return InferStatus::bad_guidance;
    }
    inferring_.store(true);
    const uint64_t n = calls_.fetch_add(1);
    if (stall_after_.load() >= 0 && static_cast<int64_t>(n) >= stall_after_.load()) {
      stalled_.store(true);
      while (!released_.load()) control::sleep_until_ns(control::mono_ns() + 1'000'000);
      stalled_.store(false);
    }
    for (int k = 0; k < c_.horizon; ++k) {
      for (int i = 0; i < 14; ++i) {
        const double phase = 0.02 * static_cast<double>(n * 24 + static_cast<uint64_t>(k)) + 0.3 * i;
        const bool grip = (i % 7) == 6;
        double v;
        if (c_.mode == ActionMode::absolute_joints) {
          v = c_.base[static_cast<size_t>(i)] + (grip ? 0.01 : c_.amplitude) * std::sin(phase);
        } else {
          v = (grip ? 0.0 : c_.amplitude) * static_cast<double>(k) / c_.horizon;
        }
        if (c_.mode == ActionMode::absolute_joints && !grip) v += (n % 2 == 0 ? 1.0 : -1.0) * c_.chunk_offset;
        out[k * 14 + i] = static_cast<float>(v);
      }
    }
    if (guidance && guidance->target_rows > 0 && c_.honour_guidance) {
      const int d = guidance->delay, rows = guidance->target_rows;
      const int s = std::min(guidance->execution_horizon, rows);
      for (int k = 0; k < rows; ++k) {
        double w = 0;
        if (k < d) w = 1;
        else if (k < s) w = 1.0 - static_cast<double>(k - d + 1) / static_cast<double>(s - d + 1);
        for (int i = 0; i < 14; ++i) {
          float& o = out[k * 14 + i];
          o = static_cast<float>(w * guidance->target[k * 14 + i] + (1 - w) * o);
        }
      }
      guided_.fetch_add(1);
      last_delay_.store(d);
      last_rows_.store(rows);
    }
    if (c_.bad_row_after >= 0 && static_cast<int64_t>(n) >= c_.bad_row_after &&
        (c_.bad_row_until < 0 || static_cast<int64_t>(n) < c_.bad_row_until) && c_.bad_row < c_.horizon) {
      for (int i = 0; i < 14; ++i) out[c_.bad_row * 14 + i] = static_cast<float>(c_.bad_row_target[static_cast<size_t>(i)]);
    }
    if (nan_after_.load() >= 0 && static_cast<int64_t>(n) >= nan_after_.load()) {
      for (int k = 0; k < c_.horizon; ++k) out[k * 14 + 3] = NAN;  // a policy that violates its contract
    }
    const int64_t until = t0 + latency_ns_.load();
    if (c_.burn_threads <= 0) {
      control::sleep_until_ns(until);
    } else {
      burning_.store(true);
      volatile double sink = 0;
      while (control::mono_ns() < until) {
        for (int i = 0; i < 1000; ++i) sink = sink + 1e-9 * i;
      }
      burning_.store(false);
    }
    timings_.total_ns = control::mono_ns() - t0;
    inferring_.store(false);
    const int64_t fa = fail_after_.load(), fo = fail_once_.load();
    if ((fa >= 0 && static_cast<int64_t>(n) >= fa) || (fo >= 0 && static_cast<int64_t>(n) == fo)) {
      return InferStatus::non_finite;  // a failed inference (the chunk must not be used)
    }
    return InferStatus::ok;
  }
  void reseed_noise(uint64_t) noexcept override {}
  bool has_world_model() const noexcept override { return c_.world_model; }
  InferStatus predict_future(int k, float* out) noexcept override {
    if (!c_.world_model || calls_.load() == 0) return InferStatus::no_world_model;
    if (k < 1 || k > c_.horizon || !out) return InferStatus::bad_offset;
    if (c_.future_latency_ns > 0) control::sleep_until_ns(control::mono_ns() + c_.future_latency_ns);
    const float v = c_.predicted_value + static_cast<float>(k) * c_.predicted_per_k;
    for (int i = 0, n = c_.grid * c_.grid * c_.feature_dim; i < n; ++i) out[i] = v;
    last_k_.store(k);
    futures_.fetch_add(1);
    return InferStatus::ok;
  }
  InferStatus observed_features(float* out) noexcept override {
    if (!c_.world_model || calls_.load() == 0) return InferStatus::no_world_model;
    for (int i = 0, n = c_.grid * c_.grid * c_.feature_dim; i < n; ++i) out[i] = c_.observed_value;
    return InferStatus::ok;
  }
  int last_k() const { return last_k_.load(); }
  uint64_t futures() const { return futures_.load(); }
  const StageTimings& last_timings() const noexcept override { return timings_; }
  size_t arena_bytes() const noexcept override { return 0; }
  size_t weight_bytes() const noexcept override { return 0; }

  void stall_after(int64_t calls) { stall_after_.store(calls); }
  void set_latency(int64_t ns) { latency_ns_.store(ns); }
  void fail_after(int64_t calls) { fail_after_.store(calls); }  // every call from this index on fails
  void fail_once(int64_t call) { fail_once_.store(call); }      // only the call with this index fails
  bool inferring() const { return inferring_.load(); }
  uint64_t guided() const { return guided_.load(); }
  uint64_t bad_guidance() const { return bad_guidance_.load(); }
  int last_delay() const { return last_delay_.load(); }
  int last_rows() const { return last_rows_.load(); }
  void nan_after(int64_t calls) { nan_after_.store(calls); }
  void release() { released_.store(true); }
  bool stalled() const { return stalled_.load(); }
  uint64_t calls() const { return calls_.load(); }

 private:
  void helper() {
    while (!quit_.load()) {
      if (burning_.load()) {
        volatile double sink = 0;
        for (int i = 0; i < 10000; ++i) sink = sink + 1e-9 * i;
      } else {
        control::sleep_until_ns(control::mono_ns() + 200'000);
      }
    }
  }

  FakePolicyConfig c_;
  ModelConfig cfg_;
  StageTimings timings_;
  std::atomic<uint64_t> calls_{0};
  std::atomic<int64_t> latency_ns_;
  std::atomic<int64_t> stall_after_{-1}, nan_after_{-1}, fail_after_{-1}, fail_once_{-1};
  std::atomic<bool> inferring_{false};
  std::atomic<uint64_t> guided_{0}, bad_guidance_{0};
  std::atomic<int> last_delay_{0}, last_rows_{0}, last_k_{0};
  std::atomic<uint64_t> futures_{0};
  std::atomic<bool> released_{false}, stalled_{false}, burning_{false}, quit_{false};
  std::vector<std::thread> helpers_;
};

}  // namespace lewam::test
