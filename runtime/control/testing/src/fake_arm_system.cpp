#include "lewam/control/fake_arm_system.h"

#include <algorithm>
#include <cmath>

#include "lewam/control/realtime.h"

namespace lewam::control {

hal::Limits FakeArmConfig::default_limits() {
  hal::Limits l;
  const double lo[7] = {-2.6179, 0.0, -2.967, -1.745, -1.22, -2.0944, 0.0};
  const double hi[7] = {2.6179, 3.14, 0.0, 1.745, 1.22, 2.0944, 0.07};
  for (int a = 0; a < 2; ++a) {
    for (int j = 0; j < 7; ++j) {
      const size_t i = static_cast<size_t>(a * 7 + j);
      l.lower[i] = lo[j];
      l.upper[i] = hi[j];
      l.max_step[i] = j == 6 ? 0.005 : 0.1;
    }
  }
  return l;
}

FakeArmSystem::FakeArmSystem(const FakeArmConfig& config) : cfg_(config) {
  for (size_t i = 0; i < hal::kDualDof; ++i) {
    const double v = std::clamp(cfg_.initial[i], cfg_.limits.lower[i], cfg_.limits.upper[i]);
    q_[i].store(v);
    target_[i].store(v);
  }
}

FakeArmSystem::~FakeArmSystem() {
  running_.store(false);
  if (thread_.joinable()) thread_.join();
}

Status FakeArmSystem::start() {
  if (started_.exchange(true)) return Status::ok();
  running_.store(true);
  streaming_.store(true);
  stamp_.store(mono_ns());
  seq_.fetch_add(1);
  thread_ = std::thread([this] { feedback_loop(); });
  return Status::ok();
}

void FakeArmSystem::feedback_loop() noexcept {
  const int64_t period = static_cast<int64_t>(1e9 / cfg_.feedback_hz);
  const double max_move = cfg_.joint_speed_rad_s * static_cast<double>(period) * 1e-9;
  int64_t next = mono_ns();
  while (running_.load(std::memory_order_acquire)) {
    next += period;
    sleep_until_ns(next);
    if (silent_.load(std::memory_order_relaxed)) continue;
    for (size_t i = 0; i < hal::kDualDof; ++i) {
      const double q = q_[i].load(std::memory_order_relaxed), t = target_[i].load(std::memory_order_relaxed);
      q_[i].store(q + std::clamp(t - q, -max_move, max_move), std::memory_order_relaxed);
    }
    stamp_.store(mono_ns(), std::memory_order_release);
    seq_.fetch_add(1, std::memory_order_release);
  }
}

bool FakeArmSystem::read_state(hal::DualArmState& out) const noexcept {
  if (!started_.load(std::memory_order_acquire)) return false;
  const int64_t stamp = stamp_.load(std::memory_order_acquire);
  for (size_t a = 0; a < 2; ++a) {
    hal::ArmState& s = out.arm[a];
    s.valid = true;
    s.enabled = true;
    s.streaming = streaming_.load(std::memory_order_relaxed) && fault_[a].load(std::memory_order_relaxed) == 0;
    s.joints_stamp_ns = stamp;
    for (size_t j = 0; j < 6; ++j) s.q[j] = q_[a * 7 + j].load(std::memory_order_relaxed);
    s.gripper_m = q_[a * 7 + 6].load(std::memory_order_relaxed);
    s.fault.cause = static_cast<hal::FaultCause>(fault_[a].load(std::memory_order_acquire));
    s.fault.since_ns = fault_since_[a].load(std::memory_order_relaxed);
    s.fault.detail = 0;
  }
  out.seq = seq_.load(std::memory_order_acquire);
  return true;
}

hal::CommandResult FakeArmSystem::command(const hal::DualVector& target) noexcept {
  commands_.fetch_add(1, std::memory_order_relaxed);
  if (fault_[0].load() != 0 || fault_[1].load() != 0) return hal::CommandResult::not_running;
  if (!streaming_.load(std::memory_order_relaxed) || refuse_.load(std::memory_order_relaxed)) {
    return hal::CommandResult::holding;
  }
  for (size_t i = 0; i < hal::kDualDof; ++i) {
    if (!std::isfinite(target[i])) {
      rejected_.fetch_add(1);
      return hal::CommandResult::rejected_non_finite;
    }
    if (target[i] < cfg_.limits.lower[i] - 1e-12 || target[i] > cfg_.limits.upper[i] + 1e-12) {
      out_of_limits_.store(true);
      rejected_.fetch_add(1);
      return hal::CommandResult::rejected_out_of_range;
    }
  }
  if (have_prev_) {
    double m = max_step_.load(std::memory_order_relaxed);
    for (size_t i = 0; i < hal::kDualDof; ++i) m = std::max(m, std::fabs(target[i] - prev_[i]));
    max_step_.store(m, std::memory_order_relaxed);
  }
  prev_ = target;
  have_prev_ = true;
  for (size_t i = 0; i < hal::kDualDof; ++i) target_[i].store(target[i], std::memory_order_relaxed);
  return hal::CommandResult::sent;
}

void FakeArmSystem::hold() noexcept {
  int64_t expected = 0;
  hold_ns_.compare_exchange_strong(expected, mono_ns());
  streaming_.store(false);
}

Status FakeArmSystem::shutdown(hal::StopMode mode) {
  hold();
  if (mode == hal::StopMode::rest || mode == hal::StopMode::rest_disable) {
    for (size_t i = 0; i < hal::kDualDof; ++i) {
      target_[i].store(std::clamp(cfg_.rest[i], cfg_.limits.lower[i], cfg_.limits.upper[i]));
    }
  }
  shutdown_mode_.store(static_cast<int>(mode));
  shutdown_ns_.store(mono_ns());
  return Status::ok();
}

void FakeArmSystem::latch_fault(hal::FaultCause cause) noexcept {
  inject_fault(hal::Side::left, cause);
  inject_fault(hal::Side::right, cause == hal::FaultCause::operator_stop ? cause : hal::FaultCause::other_arm);
}

void FakeArmSystem::inject_fault(hal::Side side, hal::FaultCause cause) noexcept {
  const size_t a = static_cast<size_t>(side);
  uint8_t expected = 0;
  fault_since_[a].store(mono_ns());
  fault_[a].compare_exchange_strong(expected, static_cast<uint8_t>(cause));
}

hal::DualVector FakeArmSystem::last_command() const noexcept {
  hal::DualVector v{};
  for (size_t i = 0; i < hal::kDualDof; ++i) v[i] = target_[i].load();
  return v;
}

double FakeArmSystem::max_step_seen() const noexcept { return max_step_.load(); }

}  // namespace lewam::control
