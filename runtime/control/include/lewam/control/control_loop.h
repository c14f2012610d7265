// The 30 Hz control loop. run() executes on the calling thread (made SCHED_FIFO / pinned when permitted) and ticks
// on absolute time. Each tick: read the newest arm state, switch to a newer chunk if one was published (delay
// compensation: actions whose time has passed are skipped; a chunk with no future action left is dropped, and so is
// a guided chunk that arrived past its guided prefix, see LoopConfig::max_late_drops), take
// this tick's action, evaluate the watchdogs, and pass the target through the SafetyLayer, the loop's only way to
// command the arms. When it asks for the next inference depends on the schedule (schedule.h):
//   async: when the active chunk runs out within the lead time (inference p90 latency + margin);
//   sync:  after the active chunk's last action, once the arms have settled (measured joint speed below
//          settle_speed, or settle_max elapsed); the chunk it gets executes from action 0 at its arrival;
//   auto:  async or sync by the measured p90 latency against the async budget, with hysteresis (every switch is an
//          event with the numbers).
// The loop keeps ticking (holding) while it waits. It never waits for the inference thread or a camera, takes no
// lock and does not allocate (tested).
#pragma once

#include <atomic>
#include <cstdint>

#include "lewam/control/camera.h"
#include "lewam/control/channel.h"
#include "lewam/control/realtime.h"
#include "lewam/control/safety.h"
#include "lewam/control/schedule.h"
#include "lewam/control/telemetry.h"
#include "lewam/control/watchdog.h"
#include "lewam/hal/arm_system.h"

namespace lewam::control {

struct LoopConfig {
  int64_t period_ns = 33'333'333;      // 30 Hz
  double gripper_scale = 1.0;          // action units → metres of gripper stroke
  int64_t lead_margin_ns = 50'000'000; // added to the inference p90 for the request lead time
  int64_t default_latency_ns = 500'000'000;  // lead time before any latency is measured
  int hal_refusal_stop_ticks = 3;      // consecutive refused commands (no fault reported) → stop
  ScheduleMode schedule = ScheduleMode::automatic;
  int execute_steps = 0;               // E of the chunks (Rollout fills it): the auto schedule's budget
  double auto_hysteresis = 0.8;        // auto: back to async when p90 < hysteresis × async budget
  // auto: when the p90 is past the async budget of E, execute chunks up to this many actions (the horizon) in async
  // while that moves the arms more than sync would (schedule.h tail_latency_budget_ns), before going sync.
  // 0: never (Rollout fills it with the horizon unless the operator chose --execute-steps).
  int tail_steps = 0;
  double settle_speed_rad_s = 0.05;    // sync: settled when the fastest joint moves slower (grippers excluded)
  int64_t settle_max_ns = 300'000'000; // sync: request anyway after this long holding
  // RTC: a guided chunk whose first executable row lies past its guided delay (an inference slower than the delay
  // estimate) would start where the guidance has decayed. It is dropped and the next chunk requested at once (its
  // delay estimate now includes the slow inference), up to this many times in a row; then one is executed anyway.
  // 0: always execute it. docs/deployment.md §RTC under latency outliers has the measurements.
  int max_late_drops = 2;
  // Sync: a chunk the worker's screening refuses (its path leaves the joint limits or the workspace) is asked for
  // again with a fresh overdue bound, up to this many times in a row; after that the bound stops the rollout.
  int max_screen_retries = 5;
  RtRequest rt{.fifo_priority = 80, .cpu = -1, .lock_memory = true, .nice = 0};
  int64_t start_ns = 0;                // first tick (CLOCK_MONOTONIC); 0: one period after run() is called
  const std::atomic<bool>* operator_stop = nullptr;   // raised by a signal handler
  const std::atomic<int64_t>* operator_stop_ns = nullptr;
  // Called on the loop thread at the start of every tick (tests: allocation counting, fault injection timing).
  void (*tick_hook)(void* ctx, uint32_t tick) = nullptr;
  void* tick_hook_ctx = nullptr;
};

struct LoopResult {
  StopReason reason = StopReason::none;
  WatchdogEvent stop_event{};
  int64_t start_ns = 0, stop_ns = 0;
  uint64_t ticks = 0, missed_ticks = 0;
  uint64_t chunks_used = 0, chunks_skipped = 0, actions_executed = 0, actions_skipped = 0, hold_ticks = 0;
  uint64_t chunks_late = 0;  // guided chunks dropped for arriving past their guided prefix (max_late_drops)
  uint64_t requests = 0;
  // Schedule and motion (hold_ticks includes the sync ticks below).
  uint64_t settle_ticks = 0, sync_wait_ticks = 0;  // sync: holding until settled / waiting for the requested chunk
  uint64_t async_ticks = 0, sync_ticks = 0;        // ticks spent in each mode
  uint64_t tail_ticks = 0;                          // of the async ones, with the horizon's tail
  uint64_t mode_switches = 0;
  uint64_t boundaries = 0;                          // executed chunk-to-chunk switches
  double max_jump_rad = 0;                          // largest joint jump at a boundary (before the safety layer)
  double max_deviation_rad = 0;                     // largest joint deviation of the first new action from what
                                                    // the old chunk would have commanded at that tick
  uint64_t monitor_over = 0;      // world-model scores above the threshold the loop saw (events)
  bool monitor_held = false;      // --monitor hold latched
  uint64_t chunks_screened = 0;   // chunks refused whole by the worker's screening (events)
  ScheduleMode final_mode = ScheduleMode::async;
  bool final_tail = false;  // final_mode async, executing the horizon's tail
  RtReport rt;
};

class ControlLoop {
 public:
  ControlLoop(SafetyLayer& safety, const hal::ArmSystem& arm, ChunkChannel& channel, const CameraRig* cameras,
              Telemetry* telemetry, const WatchdogConfig& watchdog, const LoopConfig& config);

  // Blocks until a watchdog stops the rollout; on return the arms are already holding (stop_streaming()).
  // The caller then runs SafetyLayer::shutdown() from a non-real-time context.
  LoopResult run() noexcept;

  // Applies config.rt to the calling thread (run() does it too). Separate for callers that prepare a thread.
  RtReport apply_rt() const;

 private:
  // run()'s state and its per-tick steps (control_loop.cpp), in the order one tick runs them.
  struct RunState;
  void wait_for_tick(RunState& s) noexcept;
  void read_arms(RunState& s) noexcept;
  void take_new_chunk(RunState& s) noexcept;
  void switch_to(RunState& s, const Chunk& c, int64_t t0, int64_t k0) noexcept;
  bool drop_late(RunState& s, const Chunk& c, int64_t k0) noexcept;
  void update_auto_schedule(RunState& s) noexcept;
  void find_action(RunState& s) noexcept;
  void sync_settle(RunState& s) noexcept;
  void evaluate_watchdogs(RunState& s) noexcept;
  void monitor_inputs(RunState& s) noexcept;
  static void force_stop(WatchdogResult& wd, StopReason reason, uint8_t arm, int64_t now) noexcept;
  void act(RunState& s) noexcept;
  void record_stop(RunState& s) noexcept;
  void execute_action(RunState& s) noexcept;
  void request_next_chunk(RunState& s) noexcept;
  void push_telemetry(RunState& s) noexcept;

  SafetyLayer& safety_;
  const hal::ArmSystem& arm_;
  ChunkChannel& channel_;
  const CameraRig* cameras_;
  Telemetry* telemetry_;
  Watchdog watchdog_;
  LoopConfig cfg_;
  Chunk active_{};
  int64_t active_t0_ = 0;  // time of active_'s action 0 (t_obs, or the arrival tick of a sync chunk)
};

}  // namespace lewam::control
