// The one link between the control loop and the inference thread, with no lock on either side:
//   loop → worker: request_time + Doorbell::ring() (request number n);
//   worker → loop: the chunk through a triple buffer (latest wins; Chunk::request = the request it answers),
//                  `declined` = the last request answered without a chunk (stale cameras, policy error),
//                  latency_p90 (for the loop's lead time).
// The loop has at most one request outstanding: it asks again only when the previous one was answered.
#pragma once

#include <atomic>
#include <cstdint>

#include "lewam/control/chunk.h"
#include "lewam/control/doorbell.h"
#include "lewam/control/triple_buffer.h"

namespace lewam::control {

struct ChunkChannel {
  TripleBuffer<Chunk> mailbox;
  Doorbell bell;
  std::atomic<uint32_t> declined{0};
  std::atomic<int64_t> request_time_ns{0};
  std::atomic<int64_t> latency_p90_ns{0};  // 0 until measured

  // Loop side.
  uint32_t request(int64_t now_ns) noexcept {
    request_time_ns.store(now_ns, std::memory_order_relaxed);
    return bell.ring();
  }
};

// 14-D measured vector of a DualArmState in policy order (the HAL defines DualArmState::measured() too; this
// header-only copy keeps lewam_control independent of the HAL library).
inline hal::DualVector measured_vector(const hal::DualArmState& s) noexcept {
  hal::DualVector v{};
  for (int a = 0; a < 2; ++a) {
    const auto& arm = s.arm[static_cast<size_t>(a)];
    for (int j = 0; j < hal::kJointsPerArm; ++j) v[static_cast<size_t>(a * hal::kDofPerArm + j)] = arm.q[static_cast<size_t>(j)];
    v[static_cast<size_t>(a * hal::kDofPerArm + hal::kJointsPerArm)] = arm.gripper_m;
  }
  return v;
}

}  // namespace lewam::control
