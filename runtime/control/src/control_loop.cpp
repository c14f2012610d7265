#include "lewam/control/control_loop.h"

#include <algorithm>
#include <array>
#include <climits>
#include <cmath>
#include <cstring>

#include "lewam/control/monitor.h"

namespace lewam::control {

// Everything run() carries from one tick to the next, and the values one tick's steps hand each other. One object
// on run()'s stack: the steps below are member functions over it, so the loop itself reads as the list of steps.
struct ControlLoop::RunState {
  LoopResult res;
  int64_t period = 0;
  uint32_t tick = 0;
  int64_t t_sched = 0;  // the next tick on the absolute grid
  int consecutive_refusals = 0;
  int late_drops = 0;  // guided chunks dropped in a row for arriving late
  uint32_t requested = 0, answered = 0;
  uint32_t monitor_seen = 0, screened_seen = 0;  // worker's counters already turned into events
  uint32_t screened_at_request = 0;  // the worker's screened count when the outstanding request went out
  int screen_retries = 0;          // sync waits restarted in a row for screened-out chunks

  // Schedule.
  AutoSchedule autos;
  ScheduleMode mode = ScheduleMode::async;
  uint32_t seen_samples = 0;
  bool sync_outstanding = false;  // the outstanding request is a sync one (its chunk executes from action 0)
  uint32_t sync_request = 0;
  int64_t settle_since = 0;       // sync: holding since (0 = not settling)
  int64_t sync_due_since = 0;     // sync: settled, the request is due since (0 = not waiting)

  // Joint speed from consecutive feedback sets (per arm stamps), for the settle test.
  std::array<int64_t, 2> prev_stamp{};
  hal::DualVector prev_q{};
  std::array<double, 2> arm_speed{1e9, 1e9};

  // Chunk boundaries: the last executed (pre-safety) target and its chunk; what the old chunk would have commanded
  // at the tick of the switch (its action for that time, or the hold at its last executed action).
  hal::DualVector last_exec{};
  uint32_t last_exec_chunk = 0;
  hal::DualVector old_plan{};

  // This tick.
  int64_t wake = 0, lateness = 0, t_tick = 0;
  uint32_t missed = 0;
  hal::DualArmState state{};
  bool have_state = false;
  int64_t p90 = 0;
  int64_t k = -1;  // this tick's action index in the active chunk
  bool have_action = false;
  bool settling = false, sync_waiting = false;
  WatchdogInputs in;
  WatchdogResult wd;
  uint16_t flags = 0;
  int64_t work_end = 0;
  TickRecord rec{};
};

ControlLoop::ControlLoop(SafetyLayer& safety, const hal::ArmSystem& arm, ChunkChannel& channel,
                         const CameraRig* cameras, Telemetry* telemetry, const WatchdogConfig& watchdog,
                         const LoopConfig& config)
    : safety_(safety),
      arm_(arm),
      channel_(channel),
      cameras_(cameras),
      telemetry_(telemetry),
      watchdog_(watchdog),
      cfg_(config) {}

RtReport ControlLoop::apply_rt() const { return apply_realtime(cfg_.rt); }

LoopResult ControlLoop::run() noexcept {
  RunState s;
  s.period = cfg_.period_ns;
  active_.id = 0;
  active_t0_ = 0;
  s.requested = s.answered = channel_.bell.value();
  s.autos.hysteresis = cfg_.auto_hysteresis;
  s.mode = cfg_.schedule == ScheduleMode::sync ? ScheduleMode::sync : ScheduleMode::async;

  // The first tick is one period from now, on the absolute grid from then on.
  const int64_t start = cfg_.start_ns > 0 ? cfg_.start_ns : mono_ns() + s.period;
  s.t_sched = start;
  s.res.start_ns = start;
  watchdog_.start(start);

  for (;;) {
    wait_for_tick(s);
    read_arms(s);            // 1
    take_new_chunk(s);       // 2
    update_auto_schedule(s); // 3
    find_action(s);          // 4
    sync_settle(s);          // 5
    evaluate_watchdogs(s);   // 6
    act(s);                  // 7
    s.work_end = mono_ns();
    request_next_chunk(s);   // 8
    push_telemetry(s);       // 9
    ++s.res.ticks;
    ++s.tick;
    if (s.wd.verdict == Verdict::stop) {
      s.res.stop_ns = mono_ns();
      s.res.final_mode = s.mode;
      s.res.final_tail = s.mode == ScheduleMode::async && s.autos.tail;
      return s.res;
    }
    s.t_sched = s.t_tick + s.period;
  }
}

void ControlLoop::wait_for_tick(RunState& s) noexcept {
  sleep_until_ns(s.t_sched);
  s.wake = mono_ns();
  s.lateness = s.wake - s.t_sched;
  s.missed = 0;
  if (s.lateness >= s.period) {
    // Overrun: the ticks in between are gone; act for the newest due tick (its actions are taken by time).
    s.missed = static_cast<uint32_t>(s.lateness / s.period);
    s.res.missed_ticks += s.missed;
  }
  s.t_tick = s.t_sched + static_cast<int64_t>(s.missed) * s.period;
  if (cfg_.tick_hook) cfg_.tick_hook(cfg_.tick_hook_ctx, s.tick);
}

// 1. Arm state (non-blocking snapshot) and the joint speed (fastest joint, per arm, from the last two feedback sets
//    the loop saw; grippers excluded).
void ControlLoop::read_arms(RunState& s) noexcept {
  s.have_state = arm_.read_state(s.state);
  if (!s.have_state) return;
  for (size_t a = 0; a < 2; ++a) {
    const hal::ArmState& as = s.state.arm[a];
    if (!as.valid || as.joints_stamp_ns <= s.prev_stamp[a]) continue;
    if (s.prev_stamp[a] > 0) {
      const double dt = static_cast<double>(as.joints_stamp_ns - s.prev_stamp[a]) * 1e-9;
      double m = 0;
      for (size_t j = 0; j < hal::kJointsPerArm; ++j) {
        m = std::max(m, std::fabs(as.q[j] - s.prev_q[a * hal::kDofPerArm + j]));
      }
      s.arm_speed[a] = m / dt;
    }
    s.prev_stamp[a] = as.joints_stamp_ns;
    for (size_t j = 0; j < hal::kJointsPerArm; ++j) s.prev_q[a * hal::kDofPerArm + j] = as.q[j];
  }
}

// 2. A newer chunk? Copy it out of the mailbox (the writer may reuse the slot after our next update()). A chunk
//    answering a sync request executes from action 0 at this tick; any other is delay-compensated.
void ControlLoop::take_new_chunk(RunState& s) noexcept {
  if (channel_.mailbox.update()) {
    const Chunk& c = channel_.mailbox.read_buffer();
    s.answered = std::max(s.answered, c.request);
    const bool sync_chunk = s.sync_outstanding && c.request == s.sync_request;
    if (c.request == s.sync_request) s.sync_outstanding = false;
    const int64_t t0 = sync_chunk ? s.t_tick : c.t_obs_ns;
    const int64_t k0 = action_index_for(t0, s.t_tick, s.period);
    if (k0 >= c.execute_steps) {
      ++s.res.chunks_skipped;  // every action of it is already in the past
    } else if (!drop_late(s, c, k0)) {
      switch_to(s, c, t0, k0);
    }
  }
  const uint32_t declined = channel_.declined.load(std::memory_order_acquire);
  if (declined == s.sync_request && s.sync_outstanding) {
    s.sync_outstanding = false;
    // A sync chunk refused by the screening (the worker counts it before it declines, and answers one request at a
    // time): the re-request is a new wait, so the overdue bound restarts, at most max_screen_retries times in a row;
    // then it runs on and stops.
    const bool screened = channel_.screened.load(std::memory_order_acquire) != s.screened_at_request;
    if (screened && s.sync_due_since > 0 && s.screen_retries < cfg_.max_screen_retries) {
      ++s.screen_retries;
      s.sync_due_since = s.t_tick;
    }
  }
  s.answered = std::max(s.answered, declined);
}

// A guided chunk whose first executable row k0 is not inside its guided delay is dropped (LoopConfig::max_late_drops);
// the request it answered counts as answered, so step 8 asks again at once.
bool ControlLoop::drop_late(RunState& s, const Chunk& c, int64_t k0) noexcept {
  const bool late = c.guidance == Chunk::Guidance::async_prefix && k0 >= c.guide_delay;
  if (!late || s.late_drops >= cfg_.max_late_drops) {
    s.late_drops = 0;
    return false;
  }
  ++s.late_drops;
  ++s.res.chunks_late;
  return true;
}

// The new chunk c (action 0 at t0, this tick's action k0) replaces the active one: count what either skips, and
// keep what the old chunk would have commanded now (the reference of the boundary deviation).
void ControlLoop::switch_to(RunState& s, const Chunk& c, int64_t t0, int64_t k0) noexcept {
  s.res.actions_skipped += static_cast<uint64_t>(std::max<int64_t>(k0, 0));
  s.old_plan = s.last_exec;
  if (active_.id != 0) {
    const int64_t k_old = action_index_for(active_t0_, s.t_tick, s.period);
    if (k_old < active_.execute_steps) {
      s.res.actions_skipped += static_cast<uint64_t>(active_.execute_steps - std::max<int64_t>(k_old, 0));
    }
    const int64_t j = std::max<int64_t>(k_old, 0);
    if (j < active_.execute_steps) s.old_plan = action_to_target(active_, static_cast<int>(j), cfg_.gripper_scale);
  }
  std::memcpy(static_cast<void*>(&active_), &c, sizeof(Chunk));
  active_t0_ = t0;
  s.screen_retries = 0;
  s.settle_since = 0;
  s.sync_due_since = 0;
  ++s.res.chunks_used;
}

// 3. Auto schedule: re-decide whenever a new latency was measured (the warm-up's counts: tick 0 decides). Each
//    switch is an event carrying the p90 and the threshold it crossed (value > limit: a budget; else a return).
void ControlLoop::update_auto_schedule(RunState& s) noexcept {
  const uint32_t samples = channel_.latency_samples.load(std::memory_order_acquire);  // before the p90 it covers
  s.p90 = channel_.latency_p90_ns.load(std::memory_order_relaxed);
  if (cfg_.schedule != ScheduleMode::automatic || samples == s.seen_samples) return;
  s.seen_samples = samples;
  const int e = cfg_.execute_steps > 0 ? cfg_.execute_steps : active_.execute_steps;
  if (e <= 0) return;
  const int64_t budget = async_latency_budget_ns(e, s.period, cfg_.lead_margin_ns);
  const int64_t tail = tail_latency_budget_ns(cfg_.tail_steps, e, s.period);
  const bool was_sync = s.autos.current == ScheduleMode::sync;
  const AutoSchedule::Switch sw = s.autos.update(s.p90, budget, tail);
  if (sw == AutoSchedule::Switch::none) return;
  s.mode = s.autos.current;
  ++s.res.mode_switches;
  if (!telemetry_) return;
  WatchdogEvent ev{};
  ev.t_ns = s.wake;
  ev.reference_ns = s.wake;
  ev.value_ns = s.p90;
  switch (sw) {
    case AutoSchedule::Switch::to_sync:
      ev.kind = WatchdogEventKind::schedule_sync;
      ev.limit_ns = tail > budget ? tail : budget;  // with a tail, sync means past its budget
      break;
    case AutoSchedule::Switch::to_tail:
      ev.kind = WatchdogEventKind::schedule_tail;
      ev.limit_ns = was_sync ? s.autos.return_threshold_ns(tail) : budget;
      break;
    default:
      ev.kind = WatchdogEventKind::schedule_async;
      ev.limit_ns = s.autos.return_threshold_ns(budget);
      break;
  }
  telemetry_->push_event(ev);
}

// 4. This tick's action.
void ControlLoop::find_action(RunState& s) noexcept {
  s.k = -1;
  s.have_action = false;
  if (active_.id == 0) return;
  s.k = action_index_for(active_t0_, s.t_tick, s.period);
  if (s.k < 0) s.k = 0;  // a chunk stamped in the future (clock skew): start at its first action
  s.have_action = s.k < active_.execute_steps;
}

// 5. Sync: after the chunk's last action hold until settled, then the request is due; hold until it arrives.
void ControlLoop::sync_settle(RunState& s) noexcept {
  s.settling = s.sync_waiting = false;
  if (s.have_action || active_.id == 0 || !(s.mode == ScheduleMode::sync || s.sync_outstanding)) return;
  if (s.sync_due_since == 0) {
    if (s.settle_since == 0) s.settle_since = s.t_tick;
    const bool slow = std::max(s.arm_speed[0], s.arm_speed[1]) < cfg_.settle_speed_rad_s;
    // At least one tick of holding, so the speed is measured over a period in which the target stood still.
    const bool settled = s.t_tick - s.settle_since >= s.period && slow;
    if (settled || s.t_tick - s.settle_since >= cfg_.settle_max_ns) {
      s.sync_due_since = s.t_tick;
      s.settle_since = 0;
    }
  }
  s.settling = s.sync_due_since == 0;
  s.sync_waiting = !s.settling;
}

// 6. Watchdogs, then the two stops the loop itself decides: the HAL refusing commands, the geometry check.
void ControlLoop::evaluate_watchdogs(RunState& s) noexcept {
  WatchdogInputs& in = s.in;
  in = WatchdogInputs{};
  in.now_ns = s.wake;
  in.have_action = s.have_action;
  in.any_chunk = s.res.chunks_used > 0;
  in.state_read = s.have_state;
  for (size_t a = 0; a < 2; ++a) {
    in.feedback_stamp_ns[a] = s.have_state && s.state.arm[a].valid ? s.state.arm[a].joints_stamp_ns : 0;
    in.fault[a] = s.have_state ? s.state.arm[a].fault.cause : hal::FaultCause::none;
    in.fault_since_ns[a] = s.have_state ? s.state.arm[a].fault.since_ns : 0;
  }
  in.camera_oldest_stamp_ns = cameras_ ? cameras_->oldest_newest_stamp_ns() : -1;
  in.operator_stop = cfg_.operator_stop && cfg_.operator_stop->load(std::memory_order_acquire);
  in.operator_stop_ns = cfg_.operator_stop_ns ? cfg_.operator_stop_ns->load(std::memory_order_acquire) : 0;
  in.sync_wait = s.settling || s.sync_waiting;
  in.sync_wait_since_ns = s.sync_waiting ? s.sync_due_since : 0;
  in.latency_p90_ns = s.p90;
  monitor_inputs(s);
  s.wd = watchdog_.evaluate(in);

  if (s.wd.verdict == Verdict::run && s.consecutive_refusals >= cfg_.hal_refusal_stop_ticks) {
    force_stop(s.wd, StopReason::arm_not_running, 0xff, s.wake);
  }
  if (s.wd.verdict != Verdict::stop && safety_.geometry_stop_requested()) {
    // max_consecutive_rejections targets in a row failed the geometry check: stop, both arms holding.
    force_stop(s.wd, StopReason::geometry, safety_.last_geometry_rejection().arm, s.wake);
  }
  if (telemetry_) {
    for (int e = 0; e < s.wd.num_events; ++e) telemetry_->push_event(s.wd.events[static_cast<size_t>(e)]);
  }
}

// The worker's monitor scores above the threshold and refused chunks become events (the loop is the events ring's
// producer); a latched monitor reaction becomes a watchdog input (hold, or stop through the watchdog's stop path).
void ControlLoop::monitor_inputs(RunState& s) noexcept {
  // How many the worker added to a counter since the loop last looked (taken as seen), and the event for them.
  auto take_new = [](const std::atomic<uint32_t>& counter, uint32_t& seen) noexcept {
    const uint32_t now = counter.load(std::memory_order_acquire), n = now - seen;
    seen = now;
    return n;
  };
  auto event = [&](WatchdogEventKind kind, const std::atomic<int64_t>& cause_ns) noexcept {
    WatchdogEvent ev{};
    ev.kind = kind;
    ev.t_ns = s.wake;
    ev.reference_ns = cause_ns.load(std::memory_order_relaxed);
    return ev;
  };
  if (const uint32_t n = take_new(channel_.monitor_over, s.monitor_seen)) {
    s.res.monitor_over += n;
    WatchdogEvent ev = event(WatchdogEventKind::monitor_over, channel_.monitor_over_ns);
    ev.score = channel_.monitor_over_score.load(std::memory_order_relaxed);
    ev.threshold = channel_.monitor_threshold.load(std::memory_order_relaxed);
    if (telemetry_) telemetry_->push_event(ev);
  }
  if (const uint32_t n = take_new(channel_.screened, s.screened_seen)) {
    s.res.chunks_screened += n;
    WatchdogEvent ev = event(WatchdogEventKind::chunk_screened, channel_.screened_ns);
    ev.arm = channel_.screened_arm.load(std::memory_order_relaxed);
    ev.target_row = static_cast<int16_t>(channel_.screened_row.load(std::memory_order_relaxed));
    if (telemetry_) telemetry_->push_event(ev);
  }
  const uint8_t reaction = channel_.monitor_reaction.load(std::memory_order_acquire);
  s.in.monitor_ns = channel_.monitor_over_ns.load(std::memory_order_relaxed);
  s.in.monitor_stop = reaction == static_cast<uint8_t>(MonitorMode::stop);
  s.in.monitor_hold = reaction == static_cast<uint8_t>(MonitorMode::hold);
  if (s.in.monitor_hold && !s.res.monitor_held) {
    s.res.monitor_held = true;
    if (telemetry_) {
      WatchdogEvent ev{};
      ev.kind = WatchdogEventKind::monitor_hold;
      ev.t_ns = s.wake;
      ev.reference_ns = s.in.monitor_ns;
      telemetry_->push_event(ev);
    }
  }
}

// Turns a run or hold verdict into a stop the loop decided (reason, the arm it concerns or 0xff) and adds its stop
// event (replacing the last one when the event array is full).
void ControlLoop::force_stop(WatchdogResult& wd, StopReason reason, uint8_t arm, int64_t now) noexcept {
  wd.verdict = Verdict::stop;
  wd.reason = reason;
  wd.reference_ns = now;
  wd.arm = arm;
  const int slot = std::min(wd.num_events, 3);
  wd.events[static_cast<size_t>(slot)] = WatchdogEvent{WatchdogEventKind::stop, reason, now, now, arm, hal::FaultCause::none};
  wd.num_events = slot + 1;
}

// 7. Act: stop streaming, hold, or send this tick's action through the safety layer.
void ControlLoop::act(RunState& s) noexcept {
  s.flags = 0;
  s.rec.boundary_jump = s.rec.boundary_deviation = -1.0f;
  if (s.wd.verdict == Verdict::stop) {
    safety_.stop_streaming();  // both arms hold the last target from this instant
    s.rec.state = TickState::stop;
    record_stop(s);
  } else if (s.wd.verdict == Verdict::hold || !s.have_action) {
    s.flags = safety_.hold_last();
    s.rec.state = s.settling ? TickState::settle : s.sync_waiting ? TickState::sync_wait : TickState::hold;
    ++s.res.hold_ticks;
    if (s.settling) ++s.res.settle_ticks;
    if (s.sync_waiting) ++s.res.sync_wait_ticks;
  } else {
    execute_action(s);
  }
  if (s.mode == ScheduleMode::sync) {
    ++s.res.sync_ticks;
  } else {
    ++s.res.async_ticks;
    if (s.autos.tail) ++s.res.tail_ticks;
  }
  if (s.wd.verdict != Verdict::stop) {
    s.consecutive_refusals = (s.flags & kSafetyHalRefused) ? s.consecutive_refusals + 1 : 0;
  }
}

// The stop's reason and its event (the watchdog's own when it produced one for this reason).
void ControlLoop::record_stop(RunState& s) noexcept {
  const WatchdogResult& wd = s.wd;
  s.res.reason = wd.reason;
  for (int e = 0; e < wd.num_events; ++e) {
    if (wd.events[static_cast<size_t>(e)].kind == WatchdogEventKind::stop) s.res.stop_event = wd.events[static_cast<size_t>(e)];
  }
  if (s.res.stop_event.kind != WatchdogEventKind::stop || s.res.stop_event.reason != wd.reason) {
    s.res.stop_event = WatchdogEvent{WatchdogEventKind::stop, wd.reason, s.wake, wd.reference_ns, wd.arm, wd.fault};
  }
}

void ControlLoop::execute_action(RunState& s) noexcept {
  const hal::DualVector target = action_to_target(active_, static_cast<int>(s.k), cfg_.gripper_scale);
  if (s.last_exec_chunk != 0 && s.last_exec_chunk != active_.id) {
    // First executed action of a new chunk: its jump from the last executed action of the previous one.
    const double jump = joint_jump(target, s.last_exec), deviation = joint_jump(target, s.old_plan);
    ++s.res.boundaries;
    s.res.max_jump_rad = std::max(s.res.max_jump_rad, jump);
    s.res.max_deviation_rad = std::max(s.res.max_deviation_rad, deviation);
    s.rec.boundary_jump = static_cast<float>(jump);
    s.rec.boundary_deviation = static_cast<float>(deviation);
  }
  s.last_exec = target;
  s.last_exec_chunk = active_.id;
  s.flags = safety_.submit(target);
  s.rec.state = TickState::run;
  ++s.res.actions_executed;
}

// 8. Ask for the next chunk. One request outstanding at most; it is answered by a chunk (seen in step 2) or declined
//    by the worker. async: early enough, when the active chunk runs out within p90 latency + margin; sync: once the
//    arms have settled after its last action. Before the first chunk: at once, in both.
void ControlLoop::request_next_chunk(RunState& s) noexcept {
  if (s.wd.verdict == Verdict::stop || s.wd.camera_stale || s.answered != s.requested || s.res.monitor_held) return;
  bool want = false;
  if (active_.id == 0) {
    want = true;
  } else if (s.mode == ScheduleMode::sync) {
    want = s.sync_due_since > 0;
  } else {
    int64_t lat = s.p90;
    if (lat <= 0) lat = cfg_.default_latency_ns;
    const int64_t lead = lat + cfg_.lead_margin_ns;
    const int64_t end = active_t0_ + static_cast<int64_t>(active_.execute_steps) * s.period - s.period / 2;
    want = end - s.t_tick <= lead;
  }
  if (!want) return;
  RequestInfo& info = channel_.info;  // the worker reads it only after the ring below
  info.sync = s.mode == ScheduleMode::sync;
  info.active_id = active_.id;
  info.active_t0_ns = active_t0_;
  info.held = safety_.last_target();
  info.execute_steps = s.mode == ScheduleMode::async && s.autos.tail ? cfg_.tail_steps : 0;
  s.screened_at_request = channel_.screened.load(std::memory_order_acquire);
  s.requested = channel_.request(s.wake);
  s.sync_outstanding = info.sync;
  s.sync_request = s.requested;
  ++s.res.requests;
}

// 9. Telemetry (lock-free push; a full ring drops the record and counts it).
void ControlLoop::push_telemetry(RunState& s) noexcept {
  if (!telemetry_) return;
  TickRecord& rec = s.rec;
  rec.t_sched_ns = s.t_tick;
  rec.lateness_ns = s.lateness;
  rec.tick = s.tick;
  rec.missed = s.missed;
  rec.chunk_id = static_cast<int32_t>(active_.id);
  rec.action_index = static_cast<int16_t>(s.have_action ? s.k : -1);
  rec.queue_depth = static_cast<int16_t>(s.have_action ? active_.execute_steps - s.k - 1 : 0);
  rec.safety_flags = s.flags;
  rec.mode = s.mode == ScheduleMode::sync ? TickRecord::kModeSync
             : s.autos.tail                ? TickRecord::kModeAsyncTail
                                           : TickRecord::kModeAsync;
  rec.work_us = static_cast<int32_t>(std::min<int64_t>((s.work_end - s.wake) / 1000, INT32_MAX));
  const hal::DualVector& cmd = safety_.last_target();
  const hal::DualVector meas = s.state.measured();
  for (size_t i = 0; i < hal::kDualDof; ++i) {
    rec.commanded[i] = static_cast<float>(cmd[i]);
    rec.measured[i] = static_cast<float>(meas[i]);
  }
  rec.fault[0] = static_cast<uint8_t>(s.state.arm[0].fault.cause);
  rec.fault[1] = static_cast<uint8_t>(s.state.arm[1].fault.cause);
  const int64_t oldest = std::min(s.in.feedback_stamp_ns[0], s.in.feedback_stamp_ns[1]);
  rec.feedback_age_us = oldest > 0 ? static_cast<int32_t>(std::min<int64_t>((s.wake - oldest) / 1000, INT32_MAX)) : -1;
  telemetry_->push_tick(rec);
}

}  // namespace lewam::control
