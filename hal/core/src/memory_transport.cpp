#include "lewam/hal/memory_transport.h"

#include <cerrno>
#include <chrono>
#include <vector>

namespace lewam::hal {

// Shared state of a pair. queue[s] holds frames waiting for side s's receiver.
class MemoryBus {
 public:
  struct Ring {
    std::vector<CanFrame> buf;
    size_t head = 0, count = 0;
    bool push(const CanFrame& f) {
      if (count == buf.size()) return false;
      buf[(head + count) % buf.size()] = f;
      ++count;
      return true;
    }
    CanFrame pop() {
      CanFrame f = buf[head];
      head = (head + 1) % buf.size();
      --count;
      return f;
    }
  };
  static constexpr size_t kMaxEvents = 16;

  std::mutex mu;
  std::condition_variable cv;
  Ring queue[2];
  LinkEvent events[2][kMaxEvents];
  size_t n_events[2] = {0, 0};
  bool shut[2] = {false, false};
  bool link_down_reported[2] = {false, false};
  SendFailureInjector inject[2];
  std::function<int64_t()> clock;

  int64_t now() const { return clock ? clock() : monotonic_ns(); }
};

std::pair<std::unique_ptr<MemoryTransport>, std::unique_ptr<MemoryTransport>> MemoryTransport::create_pair(
    std::string name, size_t capacity, std::function<int64_t()> clock) {
  auto bus = std::make_shared<MemoryBus>();
  if (capacity == 0) capacity = 1;
  bus->queue[0].buf.resize(capacity);
  bus->queue[1].buf.resize(capacity);
  bus->clock = std::move(clock);
  std::unique_ptr<MemoryTransport> a(new MemoryTransport(bus, 0, name + ":a"));
  std::unique_ptr<MemoryTransport> b(new MemoryTransport(bus, 1, name + ":b"));
  return {std::move(a), std::move(b)};
}

MemoryTransport::MemoryTransport(std::shared_ptr<MemoryBus> bus, int side, std::string name)
    : bus_(std::move(bus)), side_(side), name_(std::move(name)) {}

MemoryTransport::~MemoryTransport() { shutdown(); }

SendResult MemoryTransport::send(const CanFrame& f) noexcept {
  SendResult r;
  {
    std::lock_guard<std::mutex> lk(bus_->mu);
    const int peer = 1 - side_;
    SendStatus injected;
    if (bus_->shut[side_]) {
      r.status = SendStatus::closed;
    } else if (bus_->shut[peer]) {
      r.status = SendStatus::link_down;
      r.sys_errno = EPIPE;
    } else if (bus_->inject[side_].should_fail(bus_->now(), injected)) {
      r.status = injected;
      r.sys_errno = errno_for(injected);
    } else if (f.len > 8 && !is_sim_control(f)) {
      r.status = SendStatus::invalid_frame;
    } else if (!bus_->queue[peer].push(f)) {
      r.status = SendStatus::would_block;
      r.sys_errno = EAGAIN;
    }
  }
  if (r.ok()) {
    bus_->cv.notify_all();
    stats_.frames_sent.fetch_add(1, std::memory_order_relaxed);
  } else {
    stats_.send_failures.fetch_add(1, std::memory_order_relaxed);
  }
  return r;
}

RecvResult MemoryTransport::receive(int64_t timeout_ns) noexcept {
  RecvResult r;
  std::unique_lock<std::mutex> lk(bus_->mu);
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::nanoseconds(timeout_ns > 0 ? timeout_ns : 0);
  MemoryBus& b = *bus_;
  const int s = side_;
  for (;;) {
    if (b.shut[s]) {
      r.kind = RecvKind::closed;
      return r;
    }
    if (b.n_events[s] > 0) {
      r.kind = RecvKind::event;
      r.event = b.events[s][0];
      for (size_t i = 1; i < b.n_events[s]; ++i) b.events[s][i - 1] = b.events[s][i];
      --b.n_events[s];
      r.stamp_ns = b.now();
      return r;
    }
    if (b.queue[s].count > 0) {
      const CanFrame f = b.queue[s].pop();
      if (is_sim_control(f)) {
        b.inject[s].apply(f, b.now());
        continue;
      }
      r.stamp_ns = b.now();
      if (f.is_error()) {
        decode_error_frame(f, r.event);
        r.kind = RecvKind::event;
        stats_.error_frames.fetch_add(1, std::memory_order_relaxed);
        return r;
      }
      r.kind = RecvKind::frame;
      r.frame = f;
      stats_.frames_received.fetch_add(1, std::memory_order_relaxed);
      return r;
    }
    if (b.shut[1 - s]) {
      if (!b.link_down_reported[s]) {
        b.link_down_reported[s] = true;
        r.kind = RecvKind::event;
        r.event.bits = kEvLinkDown;
        r.stamp_ns = b.now();
        return r;
      }
      r.kind = RecvKind::closed;
      return r;
    }
    if (timeout_ns == 0) {
      r.kind = RecvKind::timeout;
      return r;
    }
    if (timeout_ns < 0) {
      b.cv.wait(lk);
    } else if (b.cv.wait_until(lk, deadline) == std::cv_status::timeout) {
      // one last look before reporting the timeout
      if (b.queue[s].count == 0 && b.n_events[s] == 0 && !b.shut[s] && !b.shut[1 - s]) {
        r.kind = RecvKind::timeout;
        return r;
      }
    }
  }
}

void MemoryTransport::shutdown() noexcept {
  {
    std::lock_guard<std::mutex> lk(bus_->mu);
    if (bus_->shut[side_]) return;
    bus_->shut[side_] = true;
  }
  bus_->cv.notify_all();
}

TransportStats MemoryTransport::stats() const noexcept { return stats_.load(); }

void MemoryTransport::fail_sends(SendStatus status, uint32_t count, int64_t duration_ns) noexcept {
  std::lock_guard<std::mutex> lk(bus_->mu);
  bus_->inject[side_].arm(status, count, duration_ns, bus_->now());
}

void MemoryTransport::inject_event(const LinkEvent& ev) noexcept {
  {
    std::lock_guard<std::mutex> lk(bus_->mu);
    if (bus_->n_events[side_] < MemoryBus::kMaxEvents) bus_->events[side_][bus_->n_events[side_]++] = ev;
  }
  bus_->cv.notify_all();
}

size_t MemoryTransport::pending() const noexcept {
  std::lock_guard<std::mutex> lk(bus_->mu);
  return bus_->queue[side_].count;
}

}  // namespace lewam::hal
