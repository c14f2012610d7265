// MemoryTransport: an in-process pair of CanTransports joined by two bounded queues (A->B, B->A). Deterministic:
// receive(0) never sleeps, and the stamp clock can be replaced by a manual one for stepped tests. receive() with a
// timeout > 0 really waits (condition variable), so the pair also works across threads.
//
// Same semantics as the fd back ends: error frames (kCanErrFlag) are delivered as RecvKind::event, sim control
// records (sim_link.h) are applied by the receiving end, shutdown() of either end makes the peer see kEvLinkDown once
// and then RecvKind::closed; send() after the peer shut down returns link_down. A full queue (capacity frames,
// default 4096) makes send() return would_block, as a full socket buffer would.
//
// Test hooks: fail_sends() makes this end's own sends fail (count and/or duration, e.g. ENOBUFS); inject_event()
// queues a LinkEvent for this end's receiver.
#pragma once

#include <condition_variable>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <string>
#include <utility>

#include "lewam/hal/can_transport.h"
#include "lewam/hal/sim_link.h"

namespace lewam::hal {

class MemoryBus;  // shared state of a pair (internal)

class MemoryTransport final : public CanTransport {
 public:
  // Two connected ends named "<name>:a" and "<name>:b". clock: ns source for stamps and injected-failure durations
  // (default monotonic_ns). The clock is called under the pair's lock; it must not call back into the transports.
  static std::pair<std::unique_ptr<MemoryTransport>, std::unique_ptr<MemoryTransport>> create_pair(
      std::string name = "memory", size_t capacity = 4096, std::function<int64_t()> clock = {});
  ~MemoryTransport() override;

  SendResult send(const CanFrame& f) noexcept override;
  RecvResult receive(int64_t timeout_ns) noexcept override;
  void shutdown() noexcept override;
  TransportStats stats() const noexcept override;
  const char* name() const noexcept override { return name_.c_str(); }

  void fail_sends(SendStatus status, uint32_t count, int64_t duration_ns = 0) noexcept;
  void inject_event(const LinkEvent& ev) noexcept;
  size_t pending() const noexcept;  // frames waiting for this end's receiver

 private:
  MemoryTransport(std::shared_ptr<MemoryBus> bus, int side, std::string name);
  std::shared_ptr<MemoryBus> bus_;
  int side_;
  std::string name_;
  AtomicTransportStats stats_;
};

}  // namespace lewam::hal
