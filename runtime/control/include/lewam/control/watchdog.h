// Watchdog logic of the control loop, as a pure state machine over explicit timestamps (unit-tested with a fake
// clock). Bounds and actions (docs/deployment.md §Watchdogs):
//
//   watchdog            trigger                                              action
//   rollout cap         now − start >= rollout_cap                           stop (configured stop mode)
//   duration            now − start >= duration (the planned rollout end)    stop (configured stop mode)
//   operator stop       SIGINT / SIGTERM flag seen                           stop (configured stop mode)
//   first chunk         no chunk within first_chunk_timeout of the start      stop (configured stop mode)
//   inference overdue   no action for this tick (queue empty)                hold at once; stop after
//                                                                            inference_stop_after
//   sync wait overdue   sync schedule: the chunk requested after the arms    hold meanwhile; stop after
//                       settled has not arrived                              max(inference_stop_after,
//                                                                            sync_wait_p90_factor × p90)
//   arm feedback stale  newest joint feedback of either arm older than       hold both arms + stop (mode hold)
//                       feedback_stale
//   arm fault           HAL reports a fault on either arm                    hold both arms + stop (mode hold)
//   monitor hold        world-model surprise above the threshold           hold, latched (no inference-overdue
//                       (--monitor hold)                                     stop; the cap, duration, operator
//                                                                            and arm watchdogs still apply)
//   monitor stop        the same with --monitor stop                         stop (configured stop mode)
//   camera stale        the oldest of the three newest frames is older than  no new inference (the worker checks
//                       camera_stale                                         the same bound); hold when the queue
//                                                                            drains, then the overdue stop
// Each verdict reports the time of the underlying cause (reference_ns) so reaction times can be measured.
#pragma once

#include <array>
#include <cstdint>

#include "lewam/hal/arm_system.h"

namespace lewam::control {

enum class StopReason : uint8_t {
  none = 0,
  duration_elapsed,
  rollout_cap,
  operator_stop,
  first_chunk_timeout,
  inference_overdue,
  camera_stale,       // inference overdue while the cameras were stale
  feedback_stale,
  arm_fault,
  arm_not_running,    // the HAL refused commands (not streaming) without a fault
  geometry,           // SafetyLayer: max_consecutive_rejections targets in a row failed the geometry check
  monitor,            // world-model monitor (--monitor stop): a comparable surprise score above the threshold
};
const char* to_string(StopReason r) noexcept;
// Stops caused by the arms use StopMode::hold; the others the configured mode.
bool is_arm_stop(StopReason r) noexcept;

enum class WatchdogEventKind : uint8_t {
  inference_hold = 0,  // queue ran empty → holding
  inference_resumed,   // a chunk arrived after a hold
  camera_stale,        // cameras went stale → inference paused
  camera_fresh,
  stop,                // any stop (reason in the event)
  geometry,            // a target failed the safety geometry check (arm, link, other_link, distance_m)
  schedule_sync,       // the auto schedule went sync (value = p90 latency, limit = the async or tail budget)
  schedule_async,      // the auto schedule went back to plain async (value = p90, limit = return threshold)
  monitor_over,        // a comparable world-model surprise above the threshold (score, threshold)
  monitor_hold,        // --monitor hold latched: the arms hold from here on
  chunk_screened,      // a chunk refused whole before its first action (a future target failed the screening)
  schedule_tail,       // the auto schedule went async with the horizon's tail (value = p90; limit = the async
                       // budget it exceeded, or the tail budget's return threshold it fell below, coming from sync)
};
const char* to_string(WatchdogEventKind k) noexcept;

struct WatchdogEvent {
  WatchdogEventKind kind = WatchdogEventKind::stop;
  StopReason reason = StopReason::none;
  int64_t t_ns = 0;          // tick at which the loop reacted
  int64_t reference_ns = 0;  // time of the cause (last feedback, queue empty since, cap instant, ...)
  uint8_t arm = 0xff;        // arm index for arm causes
  hal::FaultCause fault = hal::FaultCause::none;
  // geometry events: check (geometry::GeometryCheck), link / other_link (geometry::Link), signed margin in m
  uint8_t geometry_check = 0, link = 0xff, other_link = 0xff;
  float distance_m = 0.0f;
  int64_t value_ns = 0, limit_ns = 0;  // schedule switches: the p90 latency and the threshold it crossed;
                                       // sync-wait stops: how long the wait lasted and its bound
  float score = -1.0f, threshold = -1.0f;  // monitor events: the surprise and the threshold it crossed (else < 0)
  int16_t target_row = -1;                 // chunk_screened: the first refused row of the chunk
};

struct WatchdogConfig {
  int64_t duration_ns = 0;                       // 0: no planned end
  int64_t rollout_cap_ns = 180'000'000'000;      // 3 min
  int64_t first_chunk_timeout_ns = 10'000'000'000;
  int64_t inference_stop_after_ns = 1'000'000'000;
  int64_t feedback_stale_ns = 150'000'000;       // between the protocol's "degraded" 50 ms and the HAL's 200 ms
                                                 // fault (docs/piper-protocol.md §10)
  int64_t camera_stale_ns = 300'000'000;         // ~9 frames at 30 fps
  // Sync schedule: a wait for the requested chunk is legitimate (the arms hold) up to
  // max(inference_stop_after, sync_wait_p90_factor × p90 latency); longer means a stalled inference → stop.
  double sync_wait_p90_factor = 2.0;
};

// A bad number never switches a watchdog off: every threshold that is not positive (a NaN or a sub-nanosecond
// value converted to 0, a negative value) is replaced by its default above (rollout cap 180 s, first chunk 10 s,
// inference 1 s, feedback 150 ms, cameras 300 ms); a negative duration means no planned end (the cap still
// applies); a sync-wait factor that is not a finite value > 0 becomes 2. Watchdog applies this to its config;
// lewam-run refuses such values with an error before they get here, so that a typo reaches the operator instead
// of silently becoming a default.
WatchdogConfig sanitized(const WatchdogConfig& c) noexcept;

struct WatchdogInputs {
  int64_t now_ns = 0;
  bool have_action = false;        // the queue has an action for this tick
  bool any_chunk = false;          // at least one chunk was ever used
  bool state_read = false;         // read_state() returned a snapshot
  std::array<int64_t, 2> feedback_stamp_ns{};  // per arm joints_stamp_ns (0 = none yet)
  std::array<hal::FaultCause, 2> fault{};
  std::array<int64_t, 2> fault_since_ns{};
  int64_t camera_oldest_stamp_ns = 0;  // min over cameras of the newest frame stamp (0 = no frame yet)
  bool operator_stop = false;
  int64_t operator_stop_ns = 0;        // when the flag was raised (0 = unknown: use now)
  // Sync schedule: the loop holds on purpose (settling, or waiting for the chunk it asked for after settling).
  // The queue-empty (inference overdue) bound does not apply; instead the wait is bounded from sync_wait_since_ns
  // (when the request became due; 0 while still settling, which the loop bounds by its maximum settle time).
  bool sync_wait = false;
  int64_t sync_wait_since_ns = 0;
  int64_t latency_p90_ns = 0;          // for the sync wait bound (0 = not measured)
  // World-model monitor reactions (latched by the worker, channel.h): hold the arms with no inference-overdue timer,
  // or stop; monitor_ns is the time of the score that asked for it.
  bool monitor_hold = false, monitor_stop = false;
  int64_t monitor_ns = 0;
};

enum class Verdict : uint8_t { run, hold, stop };

struct WatchdogResult {
  Verdict verdict = Verdict::run;
  StopReason reason = StopReason::none;
  int64_t reference_ns = 0;
  uint8_t arm = 0xff;
  hal::FaultCause fault = hal::FaultCause::none;
  bool camera_stale = false;
  // Edge events produced by this evaluation (at most a few per tick).
  std::array<WatchdogEvent, 4> events{};
  int num_events = 0;
};

class Watchdog {
 public:
  explicit Watchdog(const WatchdogConfig& config = {}) : cfg_(sanitized(config)) {}
  void start(int64_t start_ns) noexcept;
  // Called once per tick; noexcept, no allocation. After a stop verdict it keeps returning that stop.
  WatchdogResult evaluate(const WatchdogInputs& in) noexcept;
  const WatchdogConfig& config() const noexcept { return cfg_; }
  int64_t start_ns() const noexcept { return start_ns_; }
  // The sync wait bound for a given p90 latency: max(inference_stop_after, sync_wait_p90_factor × p90).
  int64_t sync_wait_limit_ns(int64_t latency_p90_ns) const noexcept;

 private:
  void push(WatchdogResult& r, WatchdogEventKind k, int64_t now, int64_t ref, StopReason reason = StopReason::none)
      const noexcept;
  // The steps of evaluate(), in order (watchdog.cpp).
  void check_cameras(const WatchdogInputs& in, WatchdogResult& r) noexcept;
  bool check_unconditional_stops(const WatchdogInputs& in, WatchdogResult& r) noexcept;
  WatchdogResult sync_wait(const WatchdogInputs& in, WatchdogResult& r) noexcept;
  WatchdogResult queue_empty(const WatchdogInputs& in, WatchdogResult& r) noexcept;
  WatchdogResult latch_stop(WatchdogResult& r, int64_t now, StopReason reason, int64_t ref, uint8_t arm = 0xff,
                            hal::FaultCause f = hal::FaultCause::none) noexcept;

  WatchdogConfig cfg_;
  int64_t start_ns_ = 0;
  int64_t empty_since_ns_ = 0;  // 0 = the queue is not empty
  bool holding_ = false;
  bool camera_stale_ = false;
  WatchdogResult stopped_{};
  bool is_stopped_ = false;
};

}  // namespace lewam::control
