// Scheduling of inference against the 30 Hz loop (docs/deployment.md §Scheduling modes) and the control side of
// Real-Time Chunking (RTC) guidance. Pure functions and a small state machine, unit-tested without threads.
//
//   async  request the next chunk ahead (p90 latency + lead margin before the active one runs out); actions whose
//          time has passed when it lands are skipped (delay compensation).
//   sync   upstream's semantics: execute the chunk's E actions, hold the last target until the arms have settled,
//          take the observation and infer while holding, execute the new chunk from action 0 timed from its
//          arrival.
//   auto   async while the measured latency can sustain it, sync otherwise, with hysteresis:
//          serial inference keeps an async queue full only if  2·L + P + m <= E·P  (see async_latency_budget_ns);
//          past that, async executing the horizon's tail while that moves the arms more than sync would
//          (tail_latency_budget_ns), then sync.
#pragma once

#include <cmath>
#include <cstdint>
#include <string_view>

#include "lewam/control/chunk.h"

namespace lewam::control {

enum class ScheduleMode : uint8_t { async = 0, sync = 1, automatic = 2 };
const char* to_string(ScheduleMode m) noexcept;  // "async", "sync", "auto"
bool parse_schedule(std::string_view text, ScheduleMode& out) noexcept;

// Largest p90 inference latency L at which the asynchronous schedule keeps its queue full.
// A chunk requested at t_r (observation t_obs ≈ t_r) is usable until t_obs + E·P. With one inference in flight at a
// time, the next request can go out at the earliest when this chunk is seen by the loop, t_r + L + P (the arrival is
// noticed at the next tick), and its chunk lands another L later. No hold requires that to happen lead-margin m
// before the end:
//     t_r + 2·L + P  <=  t_r + E·P − m      ⇔      L  <=  (E·P − P − m) / 2.
// E = 24, P = 33.3 ms, m = 50 ms: 358 ms. Returns <= 0 when even a zero latency cannot sustain it.
inline int64_t async_latency_budget_ns(int execute_steps, int64_t period_ns, int64_t margin_ns) noexcept {
  return (static_cast<int64_t>(execute_steps) * period_ns - period_ns - margin_ns) / 2;
}

// The first tick time >= earliest_ns whose phase on the period grid lies midway in the largest gap between the
// cameras' frame phases (stamps_ns: one recent capture time per camera; <= 0 entries are ignored). A tick that fell
// just after a frame's capture would take that frame or the one before depending on how late the capture thread
// publishes it, so the observation age, and with it the world-model offset and the RTC delay, would flip by a
// whole period from chunk to chunk on a loaded machine; half a period away from every camera it stays put. Cameras
// at the loop rate keep their phase for minutes (crystal drift of 50 ppm moves it 9 ms in 3 min); at another rate
// the choice is harmless. No camera stamp: earliest_ns.
int64_t camera_aligned_start_ns(int64_t earliest_ns, const int64_t* stamps_ns, int n, int64_t period_ns) noexcept;

// Largest p90 latency at which async with the horizon's tail (each chunk executed to its last row, H of them) still
// moves the arms at least as much as sync could. Past async_latency_budget_ns the requests go out back to back: one
// at the tick that sees the previous chunk, so a cycle lasts about x = L + P, and a chunk is about x old when the loop
// takes it (its frames are ~P/2 old at the request, and the ready chunk waits ~P/2 for the next tick). It runs until
// t_obs + H·P, so the arms move for H·P − x of every x. Sync at best (settled in one tick) moves E·P of every
// E·P + P + x. Equal where
//     (H·P − x) / x  =  E·P / (E·P + P + x)   ⇔   x² + (2E + 1 − H)·P·x − H·(E + 1)·P² = 0,
// and async with the tail moves more below it. H = 32, E = 24, P = 33.3 ms: L = 667.8 ms (52 % either way); at 0.5 s
// the tail can move all the time (a cycle rounded up to whole ticks: 15 of 16), sync at most 59 %. Returns <= 0 when
// no latency gives the tail the edge (H <= E).
inline int64_t tail_latency_budget_ns(int horizon, int execute_steps, int64_t period_ns) noexcept {
  if (horizon <= execute_steps || execute_steps <= 0 || period_ns <= 0) return 0;
  const double p = static_cast<double>(period_ns), h = horizon, e = execute_steps;
  const double b = (2.0 * e + 1.0 - h) * p, c = h * (e + 1.0) * p * p;
  const double x = (-b + std::sqrt(b * b + 4.0 * c)) / 2.0;
  return static_cast<int64_t>(x - p);
}

// The auto schedule's state machine, with hysteresis on every way back:
//   async (the file's E)  → async with the horizon's tail  when p90 > budget (E) and p90 <= tail budget;
//                         → sync                           when p90 > budget and above the tail budget too;
//   async with the tail   → sync                           when p90 > tail budget;
//                         → async                          when p90 < hysteresis · budget;
//   sync                  → async                          when p90 < hysteresis · budget;
//                         → async with the tail            when p90 < hysteresis · tail budget.
// tail budget <= 0: no tail (an --execute-steps the operator chose, or E = H): async ⇄ sync as before.
struct AutoSchedule {
  double hysteresis = 0.8;                 // (0, 1]: the return threshold as a share of the budget
  ScheduleMode current = ScheduleMode::async;
  bool tail = false;                       // async with the horizon's tail (current == async)
  enum class Switch : uint8_t { none, to_sync, to_async, to_tail };
  // Feeds the newest p90 (0 = not measured: no change). Returns the switch made, if any.
  Switch update(int64_t p90_ns, int64_t budget_ns, int64_t tail_budget_ns = 0) noexcept {
    if (p90_ns <= 0) return Switch::none;
    const bool tail_ok = tail_budget_ns > budget_ns;
    if (current == ScheduleMode::async && !tail && p90_ns > budget_ns) {
      if (tail_ok && p90_ns <= tail_budget_ns) return go(ScheduleMode::async, true);
      return go(ScheduleMode::sync, false);
    }
    if (current == ScheduleMode::async && tail) {
      if (p90_ns > tail_budget_ns) return go(ScheduleMode::sync, false);
      if (below(p90_ns, budget_ns)) return go(ScheduleMode::async, false);
      return Switch::none;
    }
    if (current == ScheduleMode::sync) {
      if (below(p90_ns, budget_ns)) return go(ScheduleMode::async, false);
      if (tail_ok && below(p90_ns, tail_budget_ns)) return go(ScheduleMode::async, true);
    }
    return Switch::none;
  }
  int64_t return_threshold_ns(int64_t budget_ns) const noexcept {
    return static_cast<int64_t>(hysteresis * static_cast<double>(budget_ns));
  }

 private:
  bool below(int64_t p90_ns, int64_t budget_ns) const noexcept {
    return static_cast<double>(p90_ns) < hysteresis * static_cast<double>(budget_ns);
  }
  Switch go(ScheduleMode m, bool t) noexcept {
    current = m;
    tail = t;
    return m == ScheduleMode::sync ? Switch::to_sync : t ? Switch::to_tail : Switch::to_async;
  }
};

// ---- RTC guidance targets (the worker fills them; the policy guides its Euler loop toward them) ----

// One SI target (rad, gripper m) expressed as an action of a chunk observed at obs_state: the inverse of
// action_to_target. absolute: a = target (gripper / gripper_scale); delta: a = target − obs (gripper likewise / scale).
void target_to_action(const hal::DualVector& target, const hal::DualVector& obs_state, ActionMode mode,
                      double gripper_scale, float* out14) noexcept;

struct GuidanceRows {
  int rows = 0;   // target_rows = execution_horizon s (0: nothing to guide toward)
  int delay = 0;  // d <= rows
};

// Async switch. The loop executes `old` with action j at old_t0 + j·P (j < old.execute_steps; after that it holds
// the last one). Row k of the new chunk (observed at new_t_obs, state new_obs) is meant for new_t_obs + k·P, so its
// target is old action j = action_index_for(old_t0, new_t_obs + k·P) re-based into the new chunk's frame
// (delta: old_delta + old_obs − new_obs, grippers through gripper_scale). Rows [0, delay) execute before the new chunk
// can arrive (committed: the old plan, or the hold at its last executed action once it has run out); rows
// [delay, s) are the rest of the old chunk, up to its horizon (its unexecuted tail is still its plan), bounded by the
// new horizon. When the old chunk runs out inside the delay, the arms hold and s = delay. target: [horizon][14].
GuidanceRows build_async_guidance(const Chunk& old, int64_t old_t0_ns, int64_t new_t_obs_ns,
                                  const hal::DualVector& new_obs_state, ActionMode new_mode, double gripper_scale,
                                  int64_t period_ns, int delay, int horizon, float* target) noexcept;

// Sync switch: the arms hold `held` (the last commanded target) and the new chunk executes from action 0 at its
// arrival, so only action 0 is committed: one row, d = s = 1.
GuidanceRows build_hold_guidance(const hal::DualVector& held, const hal::DualVector& new_obs_state, ActionMode new_mode,
                                 double gripper_scale, float* target) noexcept;

// Predicted delay d in rows: the index of the first action the loop executes from the new chunk (the tick after it
// is ready), from the time inference starts and a latency estimate, plus margin_rows. Overestimating d pins a few
// more rows to the old plan, which the loop would have executed anyway (the new chunk takes over a tick later, still
// continuous); underestimating leaves the first executed row in the decaying region, where the guidance weight is
// already below 1. Hence the worker passes the largest latency of its window (one outlier in it is enough), and one
// row of margin by default for an inference slower than any seen.
inline int predicted_delay_rows(int64_t new_t_obs_ns, int64_t infer_start_ns, int64_t latency_ns,
                                int64_t period_ns, int margin_rows = 0) noexcept {
  const int64_t k = action_index_for(new_t_obs_ns, infer_start_ns + latency_ns, period_ns) + 1 + margin_rows;
  return k < 0 ? 0 : static_cast<int>(k > kMaxHorizon ? kMaxHorizon : k);
}

// Largest per-joint change (rad, the 12 joints; grippers excluded: metres, not comparable) between two SI targets.
double joint_jump(const hal::DualVector& a, const hal::DualVector& b) noexcept;

}  // namespace lewam::control
