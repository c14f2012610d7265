// SimProcess: one `lewam-fake-piper --fd N` child process, connected to the driver over a SOCK_SEQPACKET socketpair,
// with its stdin/stdout piped so fault-injection commands can be sent as text lines (fake_piper.h command list).
// The child dies with the parent (PR_SET_PDEATHSIG = SIGKILL); stop() / the destructor ask it to quit, then kill and
// reap it, so no zombies or orphans remain.
#pragma once

#include <sys/types.h>

#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "lewam/hal/seqpacket_transport.h"
#include "lewam/status.h"

namespace lewam::hal {

// Directory of the running executable (/proc/self/exe), "" if unknown.
std::string executable_dir();
// Default path of lewam-fake-piper: next to the running executable.
std::string default_fake_piper_path();

class SimProcess {
 public:
  // Spawn `path --fd 3 [extra_args...]`; returns the process and the driver-side transport.
  static Result<std::pair<std::unique_ptr<SimProcess>, std::unique_ptr<SeqpacketTransport>>> spawn(
      const std::string& path, const std::string& name, const std::vector<std::string>& extra_args);
  ~SimProcess();
  SimProcess(const SimProcess&) = delete;
  SimProcess& operator=(const SimProcess&) = delete;

  // Send one command line to the child's stdin and read its one-line reply (timeout 2 s). Thread-safe.
  Status command(std::string_view line, std::string* reply);
  // Ask the child to quit (stdin "quit", then EOF), wait up to grace_ns, then SIGKILL; always reaps. Idempotent.
  // Returns the child's exit status description.
  std::string stop(int64_t grace_ns = 1'000'000'000);
  pid_t pid() const noexcept { return pid_; }
  bool alive() const noexcept;

 private:
  SimProcess(pid_t pid, int in_fd, int out_fd, std::string name)
      : pid_(pid), in_fd_(in_fd), out_fd_(out_fd), name_(std::move(name)) {}
  pid_t pid_ = -1;
  int in_fd_ = -1;   // child's stdin (we write)
  int out_fd_ = -1;  // child's stdout (we read)
  std::string name_;
  std::string pending_;  // bytes read past the last reply line
  std::mutex mu_;
  bool reaped_ = false;
};

}  // namespace lewam::hal
