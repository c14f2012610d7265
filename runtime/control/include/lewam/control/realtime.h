// Real-time plumbing for the 30 Hz loop: the monotonic clock, absolute-time sleeps, and best-effort SCHED_FIFO /
// mlockall / CPU affinity with a report of what was actually granted (the loop works, with a warning, without).
#pragma once

#include <cstdint>
#include <string>

namespace lewam::control {

constexpr int64_t kNsPerMs = 1'000'000;
constexpr int64_t kNsPerSec = 1'000'000'000;

// CLOCK_MONOTONIC in nanoseconds (the clock of every timestamp in the control runtime and the HAL).
int64_t mono_ns() noexcept;

// clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME) until t_ns; restarts on EINTR. Returns at once if t_ns passed.
void sleep_until_ns(int64_t t_ns) noexcept;

struct RtRequest {
  int fifo_priority = 0;   // 1..99: SCHED_FIFO for the calling thread; 0: leave the scheduler alone
  int cpu = -1;            // >= 0: pin the calling thread to this CPU
  bool lock_memory = false;  // mlockall(MCL_CURRENT | MCL_FUTURE) (process-wide)
  int nice = 0;            // applied when SCHED_FIFO is not requested or not granted (e.g. +5 for inference)
};

struct RtReport {
  bool fifo = false;        // SCHED_FIFO granted
  int priority = 0;
  bool pinned = false;
  bool memory_locked = false;
  std::string warnings;     // one line per refused request, with the errno text and what to configure
};

// Applies the request to the calling thread (memory locking to the process). Never fails: each refused part is
// reported in warnings and the thread keeps running under SCHED_OTHER / unpinned / unlocked.
// Not for the hot path (it may allocate for the report).
RtReport apply_realtime(const RtRequest& request);

// Pre-faults `bytes` of stack so the tick never takes a page fault on first deeper use (after mlockall).
void prefault_stack(size_t bytes = 256 * 1024) noexcept;

}  // namespace lewam::control
