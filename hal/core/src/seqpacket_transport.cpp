#include "lewam/hal/seqpacket_transport.h"

#include <fcntl.h>
#include <poll.h>
#include <sys/stat.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <thread>

#include "fd_util.h"

namespace lewam::hal {

namespace {
std::string errstr(int e) { return std::strerror(e); }

// 1 when a socket at `path` is bound by a live process, 0 when the file is stale, -1 when unknown. Reads
// /proc/net/unix (the kernel's table of bound unix sockets, by the path given at bind, absolute or as-is), which
// disturbs nobody; a connect() probe would be accepted as a live simulator's one client and end it. Without
// /proc, a non-blocking connect() decides (refused = stale).
int socket_path_in_use(const std::string& path, const sockaddr_un& addr) {
  std::string abs = path;
  if (!path.empty() && path[0] != '/') {
    char cwd[4096];
    if (::getcwd(cwd, sizeof cwd)) abs = std::string(cwd) + "/" + path;
  }
  if (FILE* f = std::fopen("/proc/net/unix", "re")) {
    char line[4352];
    int found = 0;
    while (!found && std::fgets(line, sizeof line, f)) {
      std::string l(line);
      while (!l.empty() && (l.back() == '\n' || l.back() == '\r')) l.pop_back();
      for (const std::string* p : {&path, static_cast<const std::string*>(&abs)})
        if (l.size() > p->size() && l.compare(l.size() - p->size(), p->size(), *p) == 0 &&
            l[l.size() - p->size() - 1] == ' ')
          found = 1;
    }
    std::fclose(f);
    return found;
  }
  const int probe = ::socket(AF_UNIX, SOCK_SEQPACKET | SOCK_CLOEXEC | SOCK_NONBLOCK, 0);
  if (probe < 0) return -1;
  const int c = ::connect(probe, reinterpret_cast<const sockaddr*>(&addr), sizeof addr);
  const int e = errno;
  ::close(probe);
  if (c == 0 || e == EAGAIN || e == EINPROGRESS) return 1;
  return e == ECONNREFUSED || e == EPROTOTYPE ? 0 : -1;
}
}  // namespace

Result<std::pair<int, int>> SeqpacketTransport::make_socketpair() {
  int fds[2];
  if (::socketpair(AF_UNIX, SOCK_SEQPACKET | SOCK_CLOEXEC, 0, fds) != 0)
    return Result<std::pair<int, int>>::failure("socketpair(AF_UNIX, SOCK_SEQPACKET) failed: " + errstr(errno));
  return std::pair<int, int>(fds[0], fds[1]);
}

Result<std::unique_ptr<SeqpacketTransport>> SeqpacketTransport::adopt(int fd, const std::string& name) {
  using R = Result<std::unique_ptr<SeqpacketTransport>>;
  if (fd < 0) return R::failure("seqpacket: invalid fd " + std::to_string(fd));
  int type = 0;
  socklen_t len = sizeof type;
  if (::getsockopt(fd, SOL_SOCKET, SO_TYPE, &type, &len) != 0) {
    const int e = errno;
    ::close(fd);
    return R::failure("seqpacket: fd " + std::to_string(fd) + " is not a socket: " + errstr(e));
  }
  if (type != SOCK_SEQPACKET) {
    ::close(fd);
    return R::failure("seqpacket: fd " + std::to_string(fd) + " is not a SOCK_SEQPACKET socket (SO_TYPE " +
                      std::to_string(type) + ")");
  }
  ::fcntl(fd, F_SETFD, FD_CLOEXEC);
  const int wake = ::eventfd(0, EFD_CLOEXEC | EFD_NONBLOCK);
  if (wake < 0) {
    const int e = errno;
    ::close(fd);
    return R::failure("seqpacket: eventfd failed: " + errstr(e));
  }
  return std::unique_ptr<SeqpacketTransport>(
      new SeqpacketTransport(fd, wake, name.empty() ? "seqpacket fd " + std::to_string(fd) : name));
}

Result<std::pair<std::unique_ptr<SeqpacketTransport>, std::unique_ptr<SeqpacketTransport>>>
SeqpacketTransport::create_pair(const std::string& name) {
  using P = std::pair<std::unique_ptr<SeqpacketTransport>, std::unique_ptr<SeqpacketTransport>>;
  auto fds = make_socketpair();
  if (!fds) return Result<P>::failure(fds.message());
  auto a = adopt(fds->first, name + ":a");
  if (!a) {
    ::close(fds->second);
    return Result<P>::failure(a.message());
  }
  auto b = adopt(fds->second, name + ":b");
  if (!b) return Result<P>::failure(b.message());
  return P(std::move(*a), std::move(*b));
}

Result<std::unique_ptr<SeqpacketTransport>> SeqpacketTransport::connect(const std::string& path, int64_t timeout_ns,
                                                                        const std::string& name) {
  using R = Result<std::unique_ptr<SeqpacketTransport>>;
  sockaddr_un addr{};
  addr.sun_family = AF_UNIX;
  if (path.empty() || path.size() >= sizeof addr.sun_path)
    return R::failure("seqpacket: socket path '" + path + "' is empty or longer than " +
                      std::to_string(sizeof addr.sun_path - 1) + " bytes");
  std::memcpy(addr.sun_path, path.c_str(), path.size() + 1);
  const int64_t deadline = monotonic_ns() + (timeout_ns > 0 ? timeout_ns : 0);
  for (;;) {
    const int fd = ::socket(AF_UNIX, SOCK_SEQPACKET | SOCK_CLOEXEC, 0);
    if (fd < 0) return R::failure("seqpacket: socket(AF_UNIX, SOCK_SEQPACKET) failed: " + errstr(errno));
    if (::connect(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr) == 0)
      return adopt(fd, name.empty() ? "seqpacket " + path : name);
    const int e = errno;
    ::close(fd);
    const bool retry = (e == ENOENT || e == ECONNREFUSED || e == EAGAIN || e == EINTR);
    if (!retry || monotonic_ns() >= deadline)
      return R::failure("seqpacket: connect('" + path + "') failed: " + errstr(e));
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
}

SeqpacketTransport::SeqpacketTransport(int fd, int wake_fd, std::string name)
    : fd_(fd), wake_fd_(wake_fd), name_(std::move(name)) {}

SeqpacketTransport::~SeqpacketTransport() {
  shutdown();
  if (fd_ >= 0) ::close(fd_);
  if (wake_fd_ >= 0) ::close(wake_fd_);
}

void SeqpacketTransport::shutdown() noexcept {
  if (shut_.exchange(true)) return;
  // SHUT_RDWR makes the peer see EOF now, even if another process still holds a dup of this fd.
  ::shutdown(fd_, SHUT_RDWR);
  detail::wake(wake_fd_);
}

SendResult SeqpacketTransport::send(const CanFrame& f) noexcept {
  SendResult r;
  if (shut_.load(std::memory_order_acquire)) {
    r.status = SendStatus::closed;
  } else if (f.len > 8 && !is_sim_control(f)) {
    r.status = SendStatus::invalid_frame;
  } else {
    // Injected failures (sim control records received from the peer).
    bool injected = false;
    uint32_t rem = inj_remaining_.load(std::memory_order_acquire);
    while (rem > 0 && !inj_remaining_.compare_exchange_weak(rem, rem - 1, std::memory_order_acq_rel)) {
    }
    if (rem > 0) injected = true;
    if (!injected) {
      const int64_t until = inj_until_ns_.load(std::memory_order_acquire);
      injected = until != 0 && monotonic_ns() < until;
    }
    if (injected) {
      r.status = static_cast<SendStatus>(inj_status_.load(std::memory_order_acquire));
      r.sys_errno = errno_for(r.status);
    } else {
      r = send_record(fd_, &f, sizeof f, MSG_NOSIGNAL);
    }
  }
  if (r.ok())
    stats_.frames_sent.fetch_add(1, std::memory_order_relaxed);
  else
    stats_.send_failures.fetch_add(1, std::memory_order_relaxed);
  return r;
}

RecvResult SeqpacketTransport::receive(int64_t timeout_ns) noexcept {
  RecvResult r;
  const detail::ReceiveWait wait(timeout_ns);
  for (;;) {
    if (shut_.load(std::memory_order_acquire) || link_down_reported_) {
      r.kind = RecvKind::closed;
      return r;
    }
    if (!wait.readable(fd_, wake_fd_, r)) return r;
    CanFrame f;
    ssize_t n;
    do {
      n = ::recv(fd_, &f, sizeof f, MSG_DONTWAIT | MSG_TRUNC);
    } while (n < 0 && errno == EINTR);
    const int64_t now = monotonic_ns();
    if (n < 0) {
      if (errno == EAGAIN || errno == EWOULDBLOCK) {
        if (timeout_ns == 0) {
          r.kind = RecvKind::timeout;
          return r;
        }
        continue;
      }
      // ECONNRESET etc.: the peer is gone.
      n = 0;
    }
    if (n == 0 && !shut_.load(std::memory_order_acquire)) {
      // recv() returns 0 both for EOF and for a zero-length SEQPACKET record. Only a shut-down peer sets
      // POLLRDHUP/POLLHUP; an empty record from a live peer is a malformed frame, not a closed link (read as EOF,
      // one stray record would end the simulator as if its driver had gone).
      pollfd hup{fd_, POLLRDHUP, 0};
      if (::poll(&hup, 1, 0) >= 0 && !(hup.revents & (POLLRDHUP | POLLHUP | POLLERR))) {
        stats_.malformed.fetch_add(1, std::memory_order_relaxed);
        continue;
      }
    }
    if (n == 0) {  // EOF: peer closed (or shut down)
      if (shut_.load(std::memory_order_acquire)) {
        r.kind = RecvKind::closed;
        return r;
      }
      link_down_reported_ = true;
      r.kind = RecvKind::event;
      r.event.bits = kEvLinkDown;
      r.stamp_ns = now;
      return r;
    }
    if (n != static_cast<ssize_t>(sizeof f)) {
      stats_.malformed.fetch_add(1, std::memory_order_relaxed);
      continue;
    }
    if (is_sim_control(f)) {
      SendFailureInjector inj;
      if (inj.apply(f, now)) {
        inj_status_.store(static_cast<uint8_t>(inj.status), std::memory_order_release);
        inj_until_ns_.store(inj.until_ns, std::memory_order_release);
        inj_remaining_.store(inj.remaining, std::memory_order_release);
      } else {
        stats_.malformed.fetch_add(1, std::memory_order_relaxed);
      }
      continue;
    }
    r.stamp_ns = now;
    if (f.is_error()) {
      decode_error_frame(f, r.event);
      r.kind = RecvKind::event;
      stats_.error_frames.fetch_add(1, std::memory_order_relaxed);
      return r;
    }
    if (f.len > 8) {
      stats_.malformed.fetch_add(1, std::memory_order_relaxed);
      continue;
    }
    r.kind = RecvKind::frame;
    r.frame = f;
    stats_.frames_received.fetch_add(1, std::memory_order_relaxed);
    return r;
  }
}

// ---------------------------------------------------------------------------------------------------- listener --
Result<std::unique_ptr<SeqpacketListener>> SeqpacketListener::listen(const std::string& path) {
  using R = Result<std::unique_ptr<SeqpacketListener>>;
  sockaddr_un addr{};
  addr.sun_family = AF_UNIX;
  if (path.empty() || path.size() >= sizeof addr.sun_path)
    return R::failure("seqpacket: socket path '" + path + "' is empty or too long");
  std::memcpy(addr.sun_path, path.c_str(), path.size() + 1);
  // Only a stale socket (one nobody listens on) is replaced: a regular file, directory or other file at PATH is
  // refused, and so is a live socket (another simulator serving it): a mistyped PATH must not delete a file.
  struct stat st {};
  if (::lstat(path.c_str(), &st) == 0) {
    if (!S_ISSOCK(st.st_mode))
      return R::failure("seqpacket: '" + path + "' exists and is not a socket: refusing to replace it");
    const int live = socket_path_in_use(path, addr);
    if (live < 0) return R::failure("seqpacket: cannot tell whether the socket '" + path + "' is stale");
    if (live > 0)
      return R::failure("seqpacket: '" + path + "' is a live socket (a process has it bound): refusing to replace it");
    ::unlink(path.c_str());  // stale: whoever bound it is gone
  } else if (errno != ENOENT) {
    return R::failure("seqpacket: cannot stat '" + path + "': " + errstr(errno));
  }
  const int fd = ::socket(AF_UNIX, SOCK_SEQPACKET | SOCK_CLOEXEC, 0);
  if (fd < 0) return R::failure("seqpacket: socket failed: " + errstr(errno));
  if (::bind(fd, reinterpret_cast<sockaddr*>(&addr), sizeof addr) != 0 || ::listen(fd, 1) != 0) {
    const int e = errno;
    ::close(fd);
    return R::failure("seqpacket: bind/listen('" + path + "') failed: " + errstr(e));
  }
  std::unique_ptr<SeqpacketListener> l(new SeqpacketListener(fd, path));
  if (::lstat(path.c_str(), &st) == 0) {
    l->dev_ = st.st_dev;
    l->ino_ = st.st_ino;
  }
  return R(std::move(l));
}

SeqpacketListener::~SeqpacketListener() {
  if (fd_ >= 0) ::close(fd_);
  struct stat st {};  // remove the socket only if PATH is still ours
  if (ino_ != 0 && ::lstat(path_.c_str(), &st) == 0 && st.st_dev == dev_ && st.st_ino == ino_) ::unlink(path_.c_str());
}

Result<std::unique_ptr<SeqpacketTransport>> SeqpacketListener::accept(int64_t timeout_ns) {
  using R = Result<std::unique_ptr<SeqpacketTransport>>;
  pollfd p{fd_, POLLIN, 0};
  const int ms = timeout_ns < 0 ? -1 : static_cast<int>((timeout_ns + 999'999) / 1'000'000);
  int n;
  do {
    n = ::poll(&p, 1, ms);
  } while (n < 0 && errno == EINTR);
  if (n == 0) return R::failure("seqpacket: no connection on '" + path_ + "' within the timeout");
  if (n < 0) return R::failure("seqpacket: poll on '" + path_ + "' failed: " + errstr(errno));
  const int cfd = ::accept4(fd_, nullptr, nullptr, SOCK_CLOEXEC);
  if (cfd < 0) return R::failure("seqpacket: accept on '" + path_ + "' failed: " + errstr(errno));
  return SeqpacketTransport::adopt(cfd, "seqpacket " + path_);
}

}  // namespace lewam::hal
