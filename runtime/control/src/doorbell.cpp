#include "lewam/control/doorbell.h"

#include <linux/futex.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <ctime>

namespace lewam::control {

namespace {
long futex(std::atomic<uint32_t>* addr, int op, uint32_t val, const timespec* timeout) noexcept {
  return syscall(SYS_futex, reinterpret_cast<uint32_t*>(addr), op, val, timeout, nullptr, 0);
}
}  // namespace

uint32_t Doorbell::ring() noexcept {
  const uint32_t v = seq_.fetch_add(1, std::memory_order_acq_rel) + 1;
  if (sleepers_.load(std::memory_order_acquire) != 0) futex(&seq_, FUTEX_WAKE_PRIVATE, 1u << 30, nullptr);
  return v;
}

uint32_t Doorbell::wait(uint32_t seen, int64_t timeout_ns) noexcept {
  uint32_t v = seq_.load(std::memory_order_acquire);
  if (v != seen) return v;
  timespec ts{};
  ts.tv_sec = static_cast<time_t>(timeout_ns / 1'000'000'000);
  ts.tv_nsec = static_cast<long>(timeout_ns % 1'000'000'000);
  sleepers_.fetch_add(1, std::memory_order_acq_rel);
  // FUTEX_WAIT returns at once if seq_ != seen (no lost wake-up between the load and the sleep).
  futex(&seq_, FUTEX_WAIT_PRIVATE, seen, &ts);
  sleepers_.fetch_sub(1, std::memory_order_acq_rel);
  return seq_.load(std::memory_order_acquire);
}

}  // namespace lewam::control
