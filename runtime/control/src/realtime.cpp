#include "lewam/control/realtime.h"

#include <pthread.h>
#include <sched.h>
#include <sys/mman.h>
#include <sys/resource.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <ctime>

namespace lewam::control {

int64_t mono_ns() noexcept {
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<int64_t>(ts.tv_sec) * kNsPerSec + ts.tv_nsec;
}

void sleep_until_ns(int64_t t_ns) noexcept {
  timespec ts{};
  ts.tv_sec = static_cast<time_t>(t_ns / kNsPerSec);
  ts.tv_nsec = static_cast<long>(t_ns % kNsPerSec);
  while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, nullptr) == EINTR) {
  }
}

RtReport apply_realtime(const RtRequest& req) {
  RtReport rep;
  if (req.lock_memory) {
    if (mlockall(MCL_CURRENT | MCL_FUTURE) == 0) {
      rep.memory_locked = true;
    } else {
      rep.warnings += std::string("warning: mlockall failed (") + std::strerror(errno) +
                      "); pages may fault in the loop. Allow it with 'memlock unlimited' in "
                      "/etc/security/limits.conf or LimitMEMLOCK=infinity in the systemd unit.\n";
    }
  }
  bool want_nice = req.nice != 0;
  if (req.fifo_priority > 0) {
    sched_param sp{};
    sp.sched_priority = req.fifo_priority;
    const int rc = pthread_setschedparam(pthread_self(), SCHED_FIFO, &sp);
    if (rc == 0) {
      rep.fifo = true;
      rep.priority = req.fifo_priority;
      want_nice = false;
    } else {
      rep.warnings += std::string("warning: SCHED_FIFO priority ") + std::to_string(req.fifo_priority) +
                      " refused (" + std::strerror(rc) +
                      "); running under SCHED_OTHER. Allow it with 'rtprio 90' in /etc/security/limits.conf, "
                      "LimitRTPRIO=90 in the systemd unit, or CAP_SYS_NICE.\n";
    }
  }
  if (want_nice) {
    const pid_t tid = static_cast<pid_t>(syscall(SYS_gettid));
    if (setpriority(PRIO_PROCESS, static_cast<id_t>(tid), req.nice) != 0) {
      rep.warnings += std::string("warning: nice ") + std::to_string(req.nice) + " refused (" +
                      std::strerror(errno) + ")\n";
    }
  }
  if (req.cpu >= 0) {
    cpu_set_t set;
    CPU_ZERO(&set);
    CPU_SET(req.cpu, &set);
    const int rc = pthread_setaffinity_np(pthread_self(), sizeof(set), &set);
    if (rc == 0) {
      rep.pinned = true;
    } else {
      rep.warnings += std::string("warning: pinning to CPU ") + std::to_string(req.cpu) + " refused (" +
                      std::strerror(rc) + "); the thread may migrate.\n";
    }
  }
  return rep;
}

void prefault_stack(size_t bytes) noexcept {
  // Touch the stack below us one page at a time; volatile keeps the compiler from dropping it.
  constexpr size_t kMax = 512 * 1024;
  if (bytes > kMax) bytes = kMax;
  volatile unsigned char* p = static_cast<unsigned char*>(__builtin_alloca(bytes));
  for (size_t i = 0; i < bytes; i += 4096) p[i] = 0;
}

}  // namespace lewam::control
