// Internal helpers shared by the fd back ends (seqpacket, SocketCAN).
#pragma once

#include <poll.h>
#include <sys/eventfd.h>
#include <unistd.h>

#include <cerrno>
#include <cstdint>
#include <ctime>

#include "lewam/hal/can_transport.h"

namespace lewam::hal::detail {

// Wait until fd is readable, the wake eventfd fired, or the timeout passed. Retries EINTR with the remaining time.
// Returns: 1 fd readable (or hung up / error on fd: revents in *revents), 0 timeout, -1 woken (shutdown), -2 poll
// failed (errno).
inline int wait_readable(int fd, int wake_fd, int64_t timeout_ns, short* revents) noexcept {
  const int64_t deadline = timeout_ns > 0 ? monotonic_ns() + timeout_ns : 0;
  for (;;) {
    pollfd p[2] = {{fd, POLLIN, 0}, {wake_fd, POLLIN, 0}};
    timespec ts{};
    timespec* tsp = nullptr;
    if (timeout_ns >= 0) {
      int64_t left = timeout_ns == 0 ? 0 : deadline - monotonic_ns();
      if (left < 0) left = 0;
      ts.tv_sec = static_cast<time_t>(left / 1'000'000'000);
      ts.tv_nsec = static_cast<long>(left % 1'000'000'000);
      tsp = &ts;
    }
    const int n = ppoll(p, 2, tsp, nullptr);
    if (n < 0) {
      if (errno == EINTR) continue;
      return -2;
    }
    if (p[1].revents) return -1;
    if (n == 0) return 0;
    *revents = p[0].revents;
    return 1;
  }
}

// The wait of one receive() call on an fd back end. A receive loops when it drops what it read (a malformed
// record, an own echo, a spurious wake-up); the timeout is one deadline over all those rounds, so dropped records
// cannot stretch it. timeout_ns > 0: until the deadline; 0: poll once per round; < 0: no timeout.
class ReceiveWait {
 public:
  explicit ReceiveWait(int64_t timeout_ns) noexcept
      : timeout_ns_(timeout_ns), deadline_(timeout_ns > 0 ? monotonic_ns() + timeout_ns : 0) {}

  // True when fd is readable (or poll failed: the read that follows reports it); false with r.kind set when the
  // receive must return: closed (the wake eventfd fired, i.e. shutdown) or timeout.
  bool readable(int fd, int wake_fd, RecvResult& r) const noexcept {
    int64_t left = timeout_ns_;
    if (timeout_ns_ > 0) {
      left = deadline_ - monotonic_ns();
      if (left < 0) left = 0;
    }
    short revents = 0;
    const int w = wait_readable(fd, wake_fd, left, &revents);
    if (w == -1) {
      r.kind = RecvKind::closed;
      return false;
    }
    if (w == 0) {
      r.kind = RecvKind::timeout;
      return false;
    }
    return true;
  }

 private:
  int64_t timeout_ns_;
  int64_t deadline_;
};

inline void wake(int wake_fd) noexcept {
  if (wake_fd < 0) return;
  const uint64_t one = 1;
  [[maybe_unused]] ssize_t w = ::write(wake_fd, &one, sizeof one);
}

}  // namespace lewam::hal::detail
