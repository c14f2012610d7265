#include "lewam/hal/watchdog.h"

namespace lewam::hal {

uint32_t watch_slot_can_id(WatchSlot s) {
  switch (s) {
    case WatchSlot::j12: return 0x2A5;
    case WatchSlot::j34: return 0x2A6;
    case WatchSlot::j56: return 0x2A7;
    case WatchSlot::status: return 0x2A1;
    case WatchSlot::drv1: return 0x261;
    case WatchSlot::drv2: return 0x262;
    case WatchSlot::drv3: return 0x263;
    case WatchSlot::drv4: return 0x264;
    case WatchSlot::drv5: return 0x265;
    case WatchSlot::drv6: return 0x266;
    case WatchSlot::gripper: return 0x2A8;
    case WatchSlot::count: break;
  }
  return 0;
}

bool WriteFailTracker::on_result(bool ok, int err, int64_t now_ns, const WatchdogConfig& cfg) noexcept {
  if (ok) {
    run_.store(0, std::memory_order_relaxed);
    return false;
  }
  total_.fetch_add(1, std::memory_order_relaxed);
  errno_.store(err, std::memory_order_relaxed);
  const int n = run_.fetch_add(1, std::memory_order_acq_rel) + 1;
  if (n == 1) since_.store(now_ns, std::memory_order_release);
  if (n >= cfg.write_fail_count) return true;
  return n > 1 && now_ns - since_.load(std::memory_order_acquire) > cfg.write_fail_ns;
}

bool WriteFailTracker::run_expired(int64_t now_ns, const WatchdogConfig& cfg) const noexcept {
  if (run_.load(std::memory_order_acquire) == 0) return false;
  const int64_t since = since_.load(std::memory_order_acquire);
  return since != 0 && now_ns - since > cfg.write_fail_ns;
}

void Watchdog::arm(int64_t now_ns, bool gripper_fitted) {
  armed_ = true;
  gripper_ = gripper_fitted;
  last_.fill(now_ns);
}

void Watchdog::on_bus_off(int64_t now_ns) {
  if (!bus_off_) bus_off_at_ = now_ns;
  bus_off_ = true;
}

void Watchdog::on_error_passive(bool passive, int64_t now_ns) {
  if (passive) {
    if (!passive_) passive_since_ = now_ns;
    passive_ = true;
  } else {
    passive_ = false;
  }
}

void Watchdog::on_ack_error(int64_t now_ns) {
  if (!ack_run_) ack_since_ = now_ns;
  ack_run_ = true;
}

void Watchdog::on_rx_overflow(int64_t now_ns) {
  overflow_times_[overflow_n_ % 8] = now_ns;
  ++overflow_n_;
}

WatchdogVerdict Watchdog::check(int64_t now_ns) const {
  WatchdogVerdict v;
  if (bus_off_) {
    v.cause = FaultCause::bus_off;
    return v;
  }
  if (passive_) {
    v.degraded = true;
    if (now_ns - passive_since_ > cfg_.error_passive_ns) {
      v.cause = FaultCause::error_passive;
      return v;
    }
  }
  if (ack_run_) {
    v.degraded = true;
    if (now_ns - ack_since_ > cfg_.error_passive_ns) {
      v.cause = FaultCause::error_passive;
      v.detail = 0xACC;  // ACK errors
      return v;
    }
  }
  if (overflow_n_ > 0) {
    v.degraded = true;
    const int need = cfg_.rx_overflow_count < 1 ? 1 : (cfg_.rx_overflow_count > 8 ? 8 : cfg_.rx_overflow_count);
    if (overflow_n_ >= need) {
      const int64_t oldest = overflow_times_[(overflow_n_ - need) % 8];
      if (now_ns - oldest <= cfg_.rx_overflow_window_ns || need == 1) {
        v.cause = FaultCause::rx_overflow;
        v.detail = static_cast<uint32_t>(overflow_n_);
        return v;
      }
    }
  }
  if (!armed_) return v;
  for (int i = 0; i < kWatchSlots; ++i) {
    const auto s = static_cast<WatchSlot>(i);
    int64_t fault_ns, degraded_ns;
    if (s == WatchSlot::gripper) {
      if (!gripper_) continue;
      fault_ns = cfg_.gripper_fault_ns;
      degraded_ns = cfg_.gripper_degraded_ns;
    } else if (s == WatchSlot::status) {
      fault_ns = cfg_.status_fault_ns;
      degraded_ns = cfg_.status_degraded_ns;
    } else if (i <= static_cast<int>(WatchSlot::j56)) {
      fault_ns = cfg_.joint_feedback_fault_ns;
      degraded_ns = cfg_.joint_feedback_degraded_ns;
    } else {
      fault_ns = cfg_.driver_fault_ns;
      degraded_ns = cfg_.driver_degraded_ns;
    }
    const int64_t age = now_ns - last_[i];
    if (age > degraded_ns) v.degraded = true;
    if (age > fault_ns && v.cause == FaultCause::none) {
      v.cause = FaultCause::feedback_stale;
      v.detail = watch_slot_can_id(s);
    }
  }
  return v;
}

}  // namespace lewam::hal
