// Opening a file a program was told to read without trusting what the name points at. A FIFO blocks a plain open()
// until a writer comes (a tool that hangs there ignores its stop), a directory reads as an endless or failing
// stream, and a device can be infinite: every such name is refused before anything is read. The open is
// O_NONBLOCK (returns at once for a FIFO), then fstat decides; a regular file gets its blocking mode back.
#pragma once

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstdint>
#include <cstdio>
#include <cstring>
#include <string>

namespace lewam {

// What st_mode is, for a refusal ("a directory", "a FIFO", ...).
inline const char* file_kind(mode_t mode) {
  if (S_ISDIR(mode)) return "a directory";
  if (S_ISFIFO(mode)) return "a FIFO";
  if (S_ISSOCK(mode)) return "a socket";
  if (S_ISCHR(mode)) return "a character device";
  if (S_ISBLK(mode)) return "a block device";
  return "not a regular file";
}

// Opens path read-only when it is a regular file (a symlink to one is fine). Returns the fd and sets size, or -1 with
// why set to "cannot open: <errno text>" or "is a FIFO, expected a regular file" (and the like).
inline int open_regular_file(const std::string& path, uint64_t& size, std::string& why) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC | O_NONBLOCK | O_NOCTTY);
  if (fd < 0) {
    why = std::string("cannot open: ") + std::strerror(errno);
    return -1;
  }
  struct stat st {};
  if (::fstat(fd, &st) != 0) {
    why = std::string("cannot stat: ") + std::strerror(errno);
    ::close(fd);
    return -1;
  }
  if (!S_ISREG(st.st_mode)) {
    why = std::string("is ") + file_kind(st.st_mode) + ", expected a regular file";
    ::close(fd);
    return -1;
  }
  const int flags = ::fcntl(fd, F_GETFL);
  if (flags >= 0) (void)::fcntl(fd, F_SETFL, flags & ~O_NONBLOCK);
  size = static_cast<uint64_t>(st.st_size);
  return fd;
}

// Creates or truncates path for writing (mode 0644 & ~umask) when it is, or becomes, a regular file, or is a
// character device (/dev/null, /dev/full): a FIFO fails at once (O_NONBLOCK: ENXIO without a reader) or is refused
// after fstat, as are sockets and block devices; the stream is returned in blocking mode. nullptr with why set
// otherwise.
inline std::FILE* open_regular_for_write(const std::string& path, std::string& why) {
  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC | O_NONBLOCK | O_NOCTTY, 0644);
  if (fd < 0) {
    why = errno == ENXIO ? std::string("is a FIFO, expected a regular file") : std::strerror(errno);
    return nullptr;
  }
  struct stat st {};
  if (::fstat(fd, &st) != 0 || !(S_ISREG(st.st_mode) || S_ISCHR(st.st_mode))) {
    why = std::string("is ") + file_kind(st.st_mode) + ", expected a regular file";
    ::close(fd);
    return nullptr;
  }
  const int flags = ::fcntl(fd, F_GETFL);
  if (flags >= 0) (void)::fcntl(fd, F_SETFL, flags & ~O_NONBLOCK);
  std::FILE* f = ::fdopen(fd, "w");
  if (!f) {
    why = std::strerror(errno);
    ::close(fd);
  }
  return f;
}

// Reads exactly n bytes at the fd's position; false (why set) on an error or an early end.
inline bool read_exact(int fd, void* dst, size_t n, std::string& why) {
  auto* p = static_cast<char*>(dst);
  while (n > 0) {
    const ssize_t r = ::read(fd, p, n);
    if (r < 0 && errno == EINTR) continue;
    if (r <= 0) {
      why = r == 0 ? "shorter than its size (changed while being read?)" : std::string("read failed: ") + std::strerror(errno);
      return false;
    }
    p += r;
    n -= static_cast<size_t>(r);
  }
  return true;
}

// The whole of a regular file of at most max_bytes into out; false with why set otherwise.
inline bool read_small_regular_file(const std::string& path, uint64_t max_bytes, std::string& out, std::string& why) {
  uint64_t size = 0;
  const int fd = open_regular_file(path, size, why);
  if (fd < 0) return false;
  bool ok = size <= max_bytes;
  if (!ok) why = "is " + std::to_string(size) + " bytes, more than the " + std::to_string(max_bytes) + " it may have";
  if (ok) {
    out.resize(static_cast<size_t>(size));
    ok = read_exact(fd, out.data(), out.size(), why);
  }
  ::close(fd);
  return ok;
}

}  // namespace lewam
