// A wake-up counter on a futex: ring() never blocks (one atomic add and, when someone sleeps, one FUTEX_WAKE);
// wait() sleeps until the counter differs from the value the waiter has already seen, or the timeout passes.
// The control loop rings it to request an inference without ever taking a lock.
#pragma once

#include <atomic>
#include <cstdint>

namespace lewam::control {

class Doorbell {
 public:
  uint32_t ring() noexcept;
  uint32_t value() const noexcept { return seq_.load(std::memory_order_acquire); }
  // Returns the current value (== seen on timeout).
  uint32_t wait(uint32_t seen, int64_t timeout_ns) noexcept;

 private:
  std::atomic<uint32_t> seq_{0};
  std::atomic<uint32_t> sleepers_{0};
};

}  // namespace lewam::control
