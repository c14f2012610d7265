// The inference thread: on each request from the loop it takes the newest camera triplet (refusing stale frames),
// records the measured arm state, runs Policy::infer (which uses the policy's own worker pool) and publishes the
// chunk stamped with the observation time. It runs below the loop's priority (SCHED_OTHER, optionally niced).
//
// RTC guidance (schedule.h): the worker keeps copies of the last four chunks it published (it knows exactly what it
// published, so it never reads the loop's active chunk; the loop names the one it executes in RequestInfo). For an
// async request made while that chunk still executes it guides the new chunk toward the rest of it, shifted into the
// new chunk's time frame; for a sync request toward the held target (action 0 only). The delay d comes from the
// largest latency of the window, not its p90: a d too short leaves the chunk's first executed row where the guidance
// has decayed (a jump at the switch), a d too long only pins rows the loop executes from the old chunk anyway.
// Buffers are preallocated; nothing allocates per request.
//
// Chunk screening: before a chunk is published, every target the loop could execute from it (rows 0..E-1, mapped to
// SI like the loop does, clamped to the safety layer's joint limits) passes the safety geometry; a chunk with a
// non-finite or rejected target is refused whole (never published: the loop finishes what it has, then holds), counted
// and reported to the loop for a chunk_screened event. Here and not on the control thread: 24-32 forward-kinematics
// and capsule checks would cost the tick a multiple of its usual work, while on the worker it adds a fraction of a
// millisecond to an inference of hundreds (docs/deployment.md §Safety layer has the measurement).
//
// World-model monitor (monitor.h): after publishing, the worker scores the previous chunk's prediction against this
// inference's own encoder output (Policy::observed_features), hands the score to the telemetry, the recorder and the
// loop (channel.h), then runs the future pass for the chunk just published (Policy::predict_future at the offset k
// of the frame the next inference is expected to encode). Both after the publish: the chunk never waits for them.
// In async the future pass runs only when it ends before the loop's next request is due (the chunk's end less the
// request lead; its duration the median of the last passes measured, the first in warm_up()), so it never delays a
// chunk: with back-to-back requests (inference near the async budget) the monitor scores nothing, and says so
// (future passes skipped). Sync passes fit while the arms execute the chunk.
#pragma once

#include <array>
#include <atomic>
#include <cstdint>
#include <thread>
#include <vector>

#include "lewam/control/camera.h"
#include "lewam/control/channel.h"
#include "lewam/control/monitor.h"
#include "lewam/control/realtime.h"
#include "lewam/control/telemetry.h"
#include "lewam/hal/arm_system.h"
#include "lewam/policy.h"

namespace lewam::control {

class Recorder;
class SafetyLayer;

struct MonitorConfig {
  MonitorMode mode = MonitorMode::off;
  double threshold = -1;                  // < 0: none (scores are logged, nothing is over)
  int every = 1;                          // a future pass after every N-th published chunk (>= 1)
  int sync_candidates = 3;                // sync: offsets predicted around the expected one (monitor.h
                                          // candidate_offsets; 1..kMaxMonitorCandidates), time permitting
  int64_t lead_margin_ns = 50'000'000;    // the loop's (Rollout fills them): the async request lead
  int64_t default_latency_ns = 500'000'000;
};

struct InferenceConfig {
  int task_id = 0;
  int execute_steps = 0;              // 0: the file's execute_steps
  int64_t camera_stale_ns = 300'000'000;
  int latency_window = 10;            // inferences in the p90 and max (1..16): p90 = the 2nd largest of 10
  bool rtc = true;                    // RTC guidance of the new chunk toward the committed actions
  float rtc_max_guidance = ChunkGuidance::kDefaultMaxGuidanceWeight;
  int rtc_delay_margin_rows = 1;      // added to the predicted delay d (schedule.h predicted_delay_rows)
  // Tests: called on the inference thread after Policy::infer for each request; the thread then sleeps the returned
  // time (ns, inside the measured latency), as a slow inference would. Null: none.
  int64_t (*latency_hook)(void* ctx, uint32_t request) = nullptr;
  void* latency_hook_ctx = nullptr;
  int64_t period_ns = 33'333'333;     // the loop's (Rollout fills it)
  double gripper_scale = 1.0;         // the loop's (for re-basing gripper deltas)
  RtRequest rt{.fifo_priority = 0, .cpu = -1, .lock_memory = false, .nice = 5};
  Recorder* recorder = nullptr;       // flight recorder (recorder.h): the noise is drawn here and every inference
                                      // handed to it (never waits); null: off
  MonitorConfig monitor;              // world-model monitor (off unless the policy has a world model)
  const SafetyLayer* screen = nullptr;  // chunk screening against its limits and geometry (null: off; Rollout sets it)
};

class InferenceWorker {
 public:
  InferenceWorker(Policy& policy, const hal::ArmSystem& arm, CameraRig& cameras, ChunkChannel& channel,
                  Telemetry* telemetry, const InferenceConfig& config);
  ~InferenceWorker();

  // Validates the policy geometry against the runtime (action_dim 14, horizon <= kMaxHorizon, execute_steps).
  Status check() const;
  int execute_steps() const noexcept { return execute_steps_; }
  // The E a worker uses: requested (> 0) or the file's, bounded by the horizon.
  static int resolve_execute_steps(const Policy& policy, int requested) noexcept;
  // One synchronous inference on the current frames (not published): warms caches and seeds the lead time.
  Result<int64_t> warm_up();
  Status start();
  // Asks the thread to end; joins if it becomes idle within timeout_ns (false: still inside infer()).
  bool stop(int64_t timeout_ns = 2'000'000'000);
  bool busy() const noexcept { return in_infer_.load(std::memory_order_acquire); }
  // Whether the future pass runs (a mode other than off, and a policy with a world model).
  bool monitor_active() const noexcept { return monitor_on_; }
  // Future passes not run because the next request was due before one could end (async), since start().
  uint64_t monitor_skipped() const noexcept { return monitor_skipped_.load(std::memory_order_relaxed); }
  // Off for the rest of the rollout after the policy refused a guidance (InferStatus::bad_guidance).
  bool rtc_active() const noexcept { return cfg_.rtc && !rtc_disabled_.load(std::memory_order_relaxed); }
  const RtReport& rt_report() const noexcept { return rt_; }

 private:
  void thread_main() noexcept;
  void handle(uint32_t request) noexcept;
  void note_latency(int64_t ns) noexcept;
  const ChunkGuidance* guide(Chunk& c, const RequestInfo& info, int64_t start_ns, ChunkGuidance& out) noexcept;
  // One request's inputs and outcome, as the recorder needs them.
  struct Inference {
    uint32_t request = 0;
    InferStatus status = InferStatus::ok;
    std::array<ImageView, 3> views{};
    std::array<int64_t, 3> stamps{};
    bool have_state = false;
    hal::DualVector obs{};
    const float* noise = nullptr;
    ChunkGuidance guidance_storage{};         // what `guidance` points to when set
    const ChunkGuidance* guidance = nullptr;
    ChunkRecord rec;
  };
  // The steps of handle(), in order (inference_worker.cpp).
  bool decline_stale_cameras(Inference& q) noexcept;
  void observe(Inference& q, Chunk& c, const RequestInfo& info) noexcept;
  void run_policy(Inference& q, Chunk& c, const RequestInfo& info) noexcept;
  void publish(Inference& q, Chunk& c, const RequestInfo& info) noexcept;
  void record(const Inference& q, const float* actions) noexcept;
  bool refuse_screened(const Chunk& c, const RequestInfo& info, Inference& q) noexcept;
  int screen(const Chunk& c, uint8_t& arm) const noexcept;
  void score_previous(const Chunk& c, const RequestInfo& info, ChunkRecord& rec) noexcept;
  void predict_next(const Chunk& c, const RequestInfo& info, uint32_t request) noexcept;

  Policy& policy_;
  const hal::ArmSystem& arm_;
  CameraRig& cameras_;
  ChunkChannel& channel_;
  Telemetry* telemetry_;
  InferenceConfig cfg_;
  int execute_steps_ = 0;
  uint32_t next_id_ = 1;
  uint32_t seen_at_start_ = 0;
  std::array<int64_t, 16> latency_window_{};
  int latency_count_ = 0;
  std::array<Chunk, 4> published_{};                    // copies of the last published chunks (RTC source: the
                                                        // newest ones may have been skipped as stale or late)
  size_t published_next_ = 0;
  std::array<float, kMaxHorizon * kActionDim> guide_target_{};
  std::array<float, kMaxHorizon * kActionDim> noise_{};  // drawn per request when recording
  // World-model monitor: [patches][dim] buffers allocated at construction, and the prediction waiting for the next
  // observation (the chunk it was made from, k, and what its action 0's time will be measured from).
  bool monitor_on_ = false;
  int patches_ = 0, feature_dim_ = 0;
  std::vector<float> predicted_, observed_, patch_map_;  // predicted_: [kMaxMonitorCandidates][patches][dim]
  struct Pending {
    bool valid = false, sync = false;
    uint32_t chunk_id = 0;
    int n = 0;                                // predicted candidates (1 in async)
    std::array<int, kMaxMonitorCandidates> k{};
    int64_t t_obs_ns = 0;
  } pending_;
  // sync: the last measured time from a chunk's E actions to the next observation (before any: one period)
  bool settle_measured_ = false;
  int64_t settle_estimate_ns_ = 0;
  uint32_t published_count_ = 0;
  // The last future passes' durations (0: none yet); the async fit test takes their median, so one slow pass does
  // not keep the monitor from ever trying again.
  std::array<int64_t, 5> pass_ns_{};
  size_t pass_next_ = 0;
  void note_pass(int64_t ns) noexcept;
  int64_t pass_estimate_ns() const noexcept;
  std::atomic<uint64_t> monitor_skipped_{0};
  std::atomic<bool> rtc_disabled_{false};
  std::atomic<bool> running_{false}, in_infer_{false}, exited_{true};
  std::thread thread_;
  RtReport rt_;
};

}  // namespace lewam::control
