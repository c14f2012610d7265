// Per-arm communication watchdog (docs/piper-protocol.md §10). Pure logic on CLOCK_MONOTONIC nanoseconds: the arm
// driver feeds it receive times, write results and bus error events, and asks check(now) for a verdict. Not
// thread-safe on its own: PiperArm calls it only from its receive thread (write results arrive through atomics, see
// PiperArm).
#pragma once

#include <array>
#include <atomic>
#include <cstdint>

#include "lewam/hal/arm_system.h"

namespace lewam::hal {

struct WatchdogConfig {
  // Frame ages (fault thresholds; the "degraded" thresholds only raise a flag).
  int64_t joint_feedback_fault_ns = 200'000'000;     // each of 0x2A5/0x2A6/0x2A7
  int64_t joint_feedback_degraded_ns = 50'000'000;
  int64_t status_fault_ns = 200'000'000;             // 0x2A1
  int64_t status_degraded_ns = 50'000'000;
  int64_t driver_fault_ns = 500'000'000;             // each of 0x261..0x266
  int64_t driver_degraded_ns = 250'000'000;
  int64_t gripper_fault_ns = 500'000'000;            // 0x2A8, only when a gripper is fitted
  int64_t gripper_degraded_ns = 100'000'000;
  // write() failures (ENOBUFS / EAGAIN / ENETDOWN): fault after this many in a row, or a run lasting longer than
  // write_fail_ns.
  int write_fail_count = 3;
  int64_t write_fail_ns = 100'000'000;
  // Controller error-passive (TX or RX) or ACK errors persisting longer than this.
  int64_t error_passive_ns = 100'000'000;
  // RX overflow: this many overflow events within rx_overflow_window_ns = "repeated".
  int rx_overflow_count = 2;
  int64_t rx_overflow_window_ns = 1'000'000'000;
};

// Frames whose age is watched.
enum class WatchSlot : uint8_t { j12 = 0, j34, j56, status, drv1, drv2, drv3, drv4, drv5, drv6, gripper, count };
constexpr int kWatchSlots = static_cast<int>(WatchSlot::count);
uint32_t watch_slot_can_id(WatchSlot s);  // 0x2A5.., 0x2A1, 0x261.., 0x2A8

struct WatchdogVerdict {
  FaultCause cause = FaultCause::none;
  uint32_t detail = 0;     // CAN id of the stale frame, number of write failures, ...
  bool degraded = false;   // some signal is past its degraded threshold
};

// Consecutive write() failures, shared between the threads that send (command(), start-up, shutdown) and the
// receive thread that checks the ">100 ms" rule when nobody sends. Lock-free.
class WriteFailTracker {
 public:
  // Returns true when this failure crosses the fault threshold (count in a row, or the run is older than ns).
  bool on_result(bool ok, int err, int64_t now_ns, const WatchdogConfig& cfg) noexcept;
  bool run_expired(int64_t now_ns, const WatchdogConfig& cfg) const noexcept;
  int run() const noexcept { return run_.load(std::memory_order_relaxed); }
  int last_errno() const noexcept { return errno_.load(std::memory_order_relaxed); }
  uint64_t total_failures() const noexcept { return total_.load(std::memory_order_relaxed); }

 private:
  std::atomic<int> run_{0};
  std::atomic<int64_t> since_{0};
  std::atomic<int> errno_{0};
  std::atomic<uint64_t> total_{0};
};

class Watchdog {
 public:
  explicit Watchdog(const WatchdogConfig& cfg = {}) : cfg_(cfg) {}

  // Start checking at `now`: every watched slot counts as just received (start-up has confirmed them).
  void arm(int64_t now_ns, bool gripper_fitted);
  void disarm() { armed_ = false; }
  bool armed() const { return armed_; }

  void on_frame(WatchSlot s, int64_t now_ns) { last_[static_cast<int>(s)] = now_ns; }
  // Any data frame from the arm: proves some node ACKs on the bus, so it clears an ACK-error run.
  void on_data_frame() { ack_run_ = false; }
  void on_bus_off(int64_t now_ns);
  void on_error_passive(bool passive, int64_t now_ns);  // passive=false: back to error-active
  void on_ack_error(int64_t now_ns);                    // counts as error-passive-like until an ACK'd frame arrives
  void on_rx_overflow(int64_t now_ns);

  WatchdogVerdict check(int64_t now_ns) const;

  int64_t age_ns(WatchSlot s, int64_t now_ns) const { return now_ns - last_[static_cast<int>(s)]; }
  const WatchdogConfig& config() const { return cfg_; }

 private:
  WatchdogConfig cfg_;
  bool armed_ = false;
  bool gripper_ = false;
  std::array<int64_t, kWatchSlots> last_{};
  bool bus_off_ = false;
  int64_t bus_off_at_ = 0;
  bool passive_ = false;
  int64_t passive_since_ = 0;
  bool ack_run_ = false;
  int64_t ack_since_ = 0;
  int64_t overflow_times_[8]{};
  int overflow_n_ = 0;
};

}  // namespace lewam::hal
