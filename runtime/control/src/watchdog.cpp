#include "lewam/control/watchdog.h"

#include <algorithm>

namespace lewam::control {

const char* to_string(StopReason r) noexcept {
  switch (r) {
    case StopReason::none: return "none";
    case StopReason::duration_elapsed: return "duration_elapsed";
    case StopReason::rollout_cap: return "rollout_cap";
    case StopReason::operator_stop: return "operator_stop";
    case StopReason::first_chunk_timeout: return "first_chunk_timeout";
    case StopReason::inference_overdue: return "inference_overdue";
    case StopReason::camera_stale: return "camera_stale";
    case StopReason::feedback_stale: return "feedback_stale";
    case StopReason::arm_fault: return "arm_fault";
    case StopReason::arm_not_running: return "arm_not_running";
    case StopReason::geometry: return "geometry";
    case StopReason::monitor: return "monitor";
  }
  return "unknown";
}

bool is_arm_stop(StopReason r) noexcept {
  return r == StopReason::feedback_stale || r == StopReason::arm_fault || r == StopReason::arm_not_running ||
         r == StopReason::geometry;
}

const char* to_string(WatchdogEventKind k) noexcept {
  switch (k) {
    case WatchdogEventKind::inference_hold: return "inference_hold";
    case WatchdogEventKind::inference_resumed: return "inference_resumed";
    case WatchdogEventKind::camera_stale: return "camera_stale";
    case WatchdogEventKind::camera_fresh: return "camera_fresh";
    case WatchdogEventKind::stop: return "stop";
    case WatchdogEventKind::geometry: return "geometry";
    case WatchdogEventKind::schedule_sync: return "schedule_sync";
    case WatchdogEventKind::schedule_async: return "schedule_async";
    case WatchdogEventKind::monitor_over: return "monitor_over";
    case WatchdogEventKind::monitor_hold: return "monitor_hold";
    case WatchdogEventKind::chunk_screened: return "chunk_screened";
    case WatchdogEventKind::schedule_tail: return "schedule_tail";
  }
  return "unknown";
}

WatchdogConfig sanitized(const WatchdogConfig& c) noexcept {
  const WatchdogConfig d{};
  WatchdogConfig r = c;
  auto positive = [](int64_t& v, int64_t def) {
    if (v <= 0) v = def;
  };
  positive(r.rollout_cap_ns, d.rollout_cap_ns);
  positive(r.first_chunk_timeout_ns, d.first_chunk_timeout_ns);
  positive(r.inference_stop_after_ns, d.inference_stop_after_ns);
  positive(r.feedback_stale_ns, d.feedback_stale_ns);
  positive(r.camera_stale_ns, d.camera_stale_ns);
  if (r.duration_ns < 0) r.duration_ns = 0;
  if (!(r.sync_wait_p90_factor > 0.0 && r.sync_wait_p90_factor < 1e6)) r.sync_wait_p90_factor = d.sync_wait_p90_factor;
  return r;
}

void Watchdog::start(int64_t start_ns) noexcept {
  start_ns_ = start_ns;
  empty_since_ns_ = 0;
  holding_ = false;
  camera_stale_ = false;
  is_stopped_ = false;
  stopped_ = {};
}

int64_t Watchdog::sync_wait_limit_ns(int64_t latency_p90_ns) const noexcept {
  const double k = cfg_.sync_wait_p90_factor;  // sanitized: finite and > 0
  const int64_t by_latency = static_cast<int64_t>(k * static_cast<double>(latency_p90_ns > 0 ? latency_p90_ns : 0));
  return std::max(cfg_.inference_stop_after_ns, by_latency);
}

void Watchdog::push(WatchdogResult& r, WatchdogEventKind k, int64_t now, int64_t ref, StopReason reason) const
    noexcept {
  if (r.num_events >= static_cast<int>(r.events.size())) return;
  WatchdogEvent& e = r.events[static_cast<size_t>(r.num_events++)];
  e = {};
  e.kind = k;
  e.reason = reason;
  e.t_ns = now;
  e.reference_ns = ref;
}

// Cameras: edge events only; the stop comes through the inference-overdue path once the queue drains.
// Thresholds are positive (sanitized() at construction): no watchdog can be configured off.
void Watchdog::check_cameras(const WatchdogInputs& in, WatchdogResult& r) noexcept {
  if (in.camera_oldest_stamp_ns >= 0) {
    const int64_t now = in.now_ns;
    const int64_t ref = in.camera_oldest_stamp_ns > 0 ? in.camera_oldest_stamp_ns : start_ns_;
    const bool stale = now - ref > cfg_.camera_stale_ns;
    if (stale && !camera_stale_) push(r, WatchdogEventKind::camera_stale, now, ref);
    if (!stale && camera_stale_) push(r, WatchdogEventKind::camera_fresh, now, ref);
    camera_stale_ = stale;
  }
  r.camera_stale = camera_stale_;
}

// Turns r into the latched stop verdict (and its event); every later evaluate() returns it again.
WatchdogResult Watchdog::latch_stop(WatchdogResult& r, int64_t now, StopReason reason, int64_t ref, uint8_t arm,
                                    hal::FaultCause f) noexcept {
  r.verdict = Verdict::stop;
  r.reason = reason;
  r.reference_ns = ref;
  r.arm = arm;
  r.fault = f;
  push(r, WatchdogEventKind::stop, now, ref, reason);
  r.events[static_cast<size_t>(r.num_events - 1)].arm = arm;
  r.events[static_cast<size_t>(r.num_events - 1)].fault = f;
  is_stopped_ = true;
  stopped_ = r;
  return r;
}

// The stops that hold whatever the queue does, in priority order: the operator, an arm fault (the arm with the
// original cause first; the other may only carry FaultCause::other_arm), stale feedback, the rollout cap, the planned
// duration, no first chunk, the world-model monitor. Returns true when one fired (r is then the stop).
bool Watchdog::check_unconditional_stops(const WatchdogInputs& in, WatchdogResult& r) noexcept {
  const int64_t now = in.now_ns;
  if (in.operator_stop) {
    latch_stop(r, now, StopReason::operator_stop, in.operator_stop_ns > 0 ? in.operator_stop_ns : now);
    return true;
  }
  for (int pass = 0; pass < 2; ++pass) {
    for (uint8_t a = 0; a < 2; ++a) {
      if (in.fault[a] == hal::FaultCause::none || (pass == 0 && in.fault[a] == hal::FaultCause::other_arm)) continue;
      latch_stop(r, now, StopReason::arm_fault, in.fault_since_ns[a] > 0 ? in.fault_since_ns[a] : now, a, in.fault[a]);
      return true;
    }
  }
  for (uint8_t a = 0; a < 2; ++a) {
    const int64_t stamp = in.state_read && in.feedback_stamp_ns[a] > 0 ? in.feedback_stamp_ns[a] : start_ns_;
    if (now - stamp > cfg_.feedback_stale_ns) {
      latch_stop(r, now, StopReason::feedback_stale, stamp, a, hal::FaultCause::feedback_stale);
      return true;
    }
  }
  if (now - start_ns_ >= cfg_.rollout_cap_ns) {
    latch_stop(r, now, StopReason::rollout_cap, start_ns_ + cfg_.rollout_cap_ns);
    return true;
  }
  if (cfg_.duration_ns > 0 && now - start_ns_ >= cfg_.duration_ns) {
    latch_stop(r, now, StopReason::duration_elapsed, start_ns_ + cfg_.duration_ns);
    return true;
  }
  if (!in.any_chunk && now - start_ns_ >= cfg_.first_chunk_timeout_ns) {
    latch_stop(r, now, StopReason::first_chunk_timeout, start_ns_ + cfg_.first_chunk_timeout_ns);
    return true;
  }
  if (in.monitor_stop) {
    latch_stop(r, now, StopReason::monitor, in.monitor_ns > 0 ? in.monitor_ns : now);
    return true;
  }
  return false;
}

// A legitimate sync hold: no inference_hold event, no queue-empty timer; a stop once the wait outlasts its bound
// (sync_wait_limit_ns), blamed on the cameras when they are stale.
WatchdogResult Watchdog::sync_wait(const WatchdogInputs& in, WatchdogResult& r) noexcept {
  const int64_t now = in.now_ns;
  if (holding_) push(r, WatchdogEventKind::inference_resumed, now, empty_since_ns_);
  holding_ = false;
  empty_since_ns_ = 0;
  r.verdict = Verdict::hold;
  if (in.sync_wait_since_ns <= 0) return r;
  const int64_t limit = sync_wait_limit_ns(in.latency_p90_ns);
  if (now - in.sync_wait_since_ns < limit) return r;
  WatchdogResult s = latch_stop(r, now, camera_stale_ ? StopReason::camera_stale : StopReason::inference_overdue,
                                in.sync_wait_since_ns);
  WatchdogEvent& e = stopped_.events[static_cast<size_t>(stopped_.num_events - 1)];
  e.value_ns = now - in.sync_wait_since_ns;
  e.limit_ns = limit;
  s.events[static_cast<size_t>(s.num_events - 1)] = e;
  return s;
}

// No action for this tick outside a sync wait: hold the last target; an empty queue for inference_stop_after stops
// (before the first chunk, first_chunk_timeout bounds the wait instead).
WatchdogResult Watchdog::queue_empty(const WatchdogInputs& in, WatchdogResult& r) noexcept {
  const int64_t now = in.now_ns;
  r.verdict = Verdict::hold;
  if (!in.any_chunk) return r;
  if (empty_since_ns_ == 0) empty_since_ns_ = now;
  if (!holding_) {
    holding_ = true;
    push(r, WatchdogEventKind::inference_hold, now, empty_since_ns_);
  }
  if (now - empty_since_ns_ >= cfg_.inference_stop_after_ns) {
    return latch_stop(r, now, camera_stale_ ? StopReason::camera_stale : StopReason::inference_overdue,
                      empty_since_ns_);
  }
  return r;
}

WatchdogResult Watchdog::evaluate(const WatchdogInputs& in) noexcept {
  if (is_stopped_) {
    WatchdogResult again = stopped_;
    again.num_events = 0;
    return again;
  }
  WatchdogResult r;
  check_cameras(in, r);
  if (check_unconditional_stops(in, r)) return r;
  if (in.monitor_hold) {
    // Latched on purpose: the arms keep the last target until the operator, the duration or the cap ends the run.
    holding_ = false;
    empty_since_ns_ = 0;
    r.verdict = Verdict::hold;
    return r;
  }
  if (!in.have_action && in.sync_wait && in.any_chunk) return sync_wait(in, r);
  if (!in.have_action) return queue_empty(in, r);
  if (holding_) push(r, WatchdogEventKind::inference_resumed, in.now_ns, empty_since_ns_);
  holding_ = false;
  empty_since_ns_ = 0;
  r.verdict = Verdict::run;
  return r;
}

}  // namespace lewam::control
