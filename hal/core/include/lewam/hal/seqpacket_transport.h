// SeqpacketTransport: AF_UNIX SOCK_SEQPACKET carrying one 16-byte can_frame record per message (message boundaries
// kept; real fd semantics: poll timeouts, EAGAIN, EPIPE). Used for the simulated arm in another thread or process.
//   * A record of any other size is dropped and counted (stats().malformed).
//   * Error frames (kCanErrFlag) arrive as RecvKind::event, exactly as from SocketCAN; sim control records
//     (sim_link.h) are applied to this end's send path and never returned.
//   * Peer closed (EOF / POLLHUP): receive() returns one event with kEvLinkDown, then RecvKind::closed; send() returns
//     link_down (EPIPE; MSG_NOSIGNAL, no SIGPIPE).
//   * send() uses MSG_DONTWAIT: a full peer buffer is would_block (never blocks).
//   * shutdown() wakes a blocked receive() through an eventfd; the socket fd is closed by the destructor.
// Ways to get one:
//   create_pair()             both ends in this process (threads)
//   make_socketpair()         two raw fds (CLOEXEC set); pass one to a child (clear CLOEXEC / dup2 before exec) and
//                             adopt() the other; the child adopt()s its fd (`lewam-fake-piper --fd N`)
//   listen() + accept()       a named socket (`lewam-fake-piper --socket PATH`)
//   connect(path, timeout)    retries until the path exists and accepts (a freshly spawned listener may be late)
#pragma once

#include <atomic>
#include <cstdint>
#include <memory>
#include <string>
#include <utility>

#include "lewam/hal/can_transport.h"
#include "lewam/hal/sim_link.h"
#include "lewam/status.h"

namespace lewam::hal {

class SeqpacketTransport final : public CanTransport {
 public:
  static Result<std::pair<std::unique_ptr<SeqpacketTransport>, std::unique_ptr<SeqpacketTransport>>> create_pair(
      const std::string& name = "seqpacket");
  // Raw socketpair(AF_UNIX, SOCK_SEQPACKET | SOCK_CLOEXEC); fds[0], fds[1].
  static Result<std::pair<int, int>> make_socketpair();
  // Take ownership of a connected SOCK_SEQPACKET fd (checks SO_TYPE; the fd is closed on error too).
  static Result<std::unique_ptr<SeqpacketTransport>> adopt(int fd, const std::string& name = "");
  static Result<std::unique_ptr<SeqpacketTransport>> connect(const std::string& path, int64_t timeout_ns,
                                                             const std::string& name = "");
  ~SeqpacketTransport() override;

  SendResult send(const CanFrame& f) noexcept override;
  RecvResult receive(int64_t timeout_ns) noexcept override;
  void shutdown() noexcept override;
  TransportStats stats() const noexcept override { return stats_.load(); }
  const char* name() const noexcept override { return name_.c_str(); }
  int fd() const noexcept { return fd_; }

 private:
  SeqpacketTransport(int fd, int wake_fd, std::string name);
  int fd_ = -1;
  int wake_fd_ = -1;  // eventfd
  std::string name_;
  std::atomic<bool> shut_{false};
  bool link_down_reported_ = false;  // receiver thread only
  // Injected failures from sim control records: written by the receiver thread, read by the sender thread.
  std::atomic<uint8_t> inj_status_{0};
  std::atomic<uint32_t> inj_remaining_{0};
  std::atomic<int64_t> inj_until_ns_{0};
  AtomicTransportStats stats_;
};

// A listening named unix SOCK_SEQPACKET socket (unlinks a stale path first; unlinks it again on destruction).
class SeqpacketListener {
 public:
  // Binds PATH. An existing PATH is replaced only when it is a stale socket (connect() refused); a live socket or
  // any other file is an error naming it.
  static Result<std::unique_ptr<SeqpacketListener>> listen(const std::string& path);
  ~SeqpacketListener();
  // Wait up to timeout_ns (< 0 forever) for one connection. Error on timeout.
  Result<std::unique_ptr<SeqpacketTransport>> accept(int64_t timeout_ns);
  int fd() const noexcept { return fd_; }
  const std::string& path() const noexcept { return path_; }

 private:
  SeqpacketListener(int fd, std::string path) : fd_(fd), path_(std::move(path)) {}
  int fd_ = -1;
  std::string path_;
  uint64_t dev_ = 0, ino_ = 0;  // the socket file we bound (the destructor removes only that one)
};

}  // namespace lewam::hal
