// The one link between the control loop and the inference thread, with no lock on either side:
//   loop → worker: request_time + Doorbell::ring() (request number n);
//   worker → loop: the chunk through a triple buffer (latest wins; Chunk::request = the request it answers),
//                  `declined` = the last request answered without a chunk (stale cameras, policy error),
//                  latency_p90 (for the loop's lead time, the auto schedule and the sync wait bound),
//                  latency_max (the RTC delay estimate);
//   loop → worker: RequestInfo (active chunk, held target, sync or async) for RTC guidance;
//   worker → loop: the world-model monitor's over-threshold scores (count, the newest score and its time) and the
//                  reaction it asks for (monitor.h: hold or stop, latched).
// The loop has at most one request outstanding: it asks again only when the previous one was answered.
#pragma once

#include <atomic>
#include <cstdint>

#include "lewam/control/chunk.h"
#include "lewam/control/doorbell.h"
#include "lewam/control/triple_buffer.h"

namespace lewam::control {

// What the loop tells the worker with a request (for RTC guidance and sync timing). Written by the loop only while no
// request is outstanding, read by the worker only after it saw the doorbell ring (acq_rel) and before it answers
// (publish / declined, release): the two never touch it at the same time, so it needs no atomics of its own.
struct RequestInfo {
  int64_t t_request_ns = 0;
  bool sync = false;             // a sync request: the arms hold `held`, the chunk will execute from action 0
  uint32_t active_id = 0;        // chunk the loop executes now (0 = none)
  int64_t active_t0_ns = 0;      // time of that chunk's action 0 (t_obs for async chunks, the arrival tick for sync)
  hal::DualVector held{};        // the last commanded target (SI)
  int execute_steps = 0;         // actions the loop will execute from the new chunk (0: the worker's own E)
};

struct ChunkChannel {
  TripleBuffer<Chunk> mailbox;
  Doorbell bell;
  std::atomic<uint32_t> declined{0};
  std::atomic<int64_t> request_time_ns{0};
  std::atomic<int64_t> latency_p90_ns{0};  // request → chunk ready, over the worker's window; 0 until measured
  std::atomic<int64_t> latency_max_ns{0};  // largest of the same window: the RTC delay estimate (0 until measured)
  std::atomic<uint32_t> latency_samples{0};  // inferences measured so far (the p90 changes only when this does)
  RequestInfo info;                          // see RequestInfo
  // World-model monitor (worker → loop). monitor_over counts the comparable scores above the threshold; the score and
  // time fields describe the newest one and are written before the count is released. monitor_reaction is 0, or
  // MonitorMode::hold / stop once the first such score asked for it (never reset during a rollout).
  std::atomic<uint32_t> monitor_over{0};
  std::atomic<float> monitor_over_score{0.0f};
  std::atomic<float> monitor_threshold{0.0f};
  std::atomic<int64_t> monitor_over_ns{0};
  std::atomic<uint8_t> monitor_reaction{0};
  // Chunk screening (worker → loop): chunks refused whole before publishing; row / time of the newest refusal,
  // written before the count is released. The loop turns each into a chunk_screened event.
  std::atomic<uint32_t> screened{0};
  std::atomic<int32_t> screened_row{-1};
  std::atomic<uint8_t> screened_arm{0xff};
  std::atomic<int64_t> screened_ns{0};

  // Loop side (no request outstanding).
  uint32_t request(int64_t now_ns) noexcept {
    request_time_ns.store(now_ns, std::memory_order_relaxed);
    info.t_request_ns = now_ns;
    return bell.ring();
  }
};

}  // namespace lewam::control
