// FakePiperProcess: spawn `lewam-fake-piper` as a child process wired to this process by a socketpair (the CAN link,
// passed as the child's fd 3: `--fd 3`), a stream socket as its stdin (fault-injection commands, written with
// MSG_NOSIGNAL) and a pipe as its stdout (the one-line answers). For HIL tests that run the arm and the driver in
// different processes (DualArm spawns two). Nothing here changes a signal disposition of the calling process: a
// command to a child that has died is an error Status ("Broken pipe"), never a SIGPIPE.
//   auto p = FakePiperProcess::spawn(exe, {"--name", "left", "--enable-delay-ms", "300"});
//   std::unique_ptr<SeqpacketTransport> link = p->take_transport();   // give it to the driver
//   p->command("enable_loss 3");                                       // -> "ok" (or an error Status)
// Destruction closes the child's stdin (it exits on EOF) and reaps it, killing it after 2 s. The child also dies
// with this process (it sets PR_SET_PDEATHSIG in --fd mode), so no orphan is left on a crash.
#pragma once

#include <sys/types.h>

#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <vector>

#include "lewam/hal/seqpacket_transport.h"
#include "lewam/status.h"

namespace lewam::hal {

class FakePiperProcess {
 public:
  // exe: path of lewam-fake-piper; args: extra options (not --fd/--socket). Uses posix_spawn (safe with threads).
  static Result<std::unique_ptr<FakePiperProcess>> spawn(const std::string& exe, const std::vector<std::string>& args);
  ~FakePiperProcess();
  FakePiperProcess(const FakePiperProcess&) = delete;
  FakePiperProcess& operator=(const FakePiperProcess&) = delete;

  // Our end of the CAN link (nullptr after take_transport()).
  SeqpacketTransport* transport() noexcept { return link_.get(); }
  std::unique_ptr<SeqpacketTransport> take_transport() noexcept { return std::move(link_); }

  // Send one command line and wait for its answer line. Ok(answer) if the answer starts with "ok" (the whole line
  // is returned, e.g. "ok name=left ..." for snapshot); an error Status with the child's "error: ..." text, or on
  // timeout / child gone. Thread-safe (one command at a time).
  Result<std::string> command(const std::string& line, int64_t timeout_ns = 2'000'000'000);

  // Close stdin and wait up to timeout_ns for the child to exit (SIGKILL after that). Returns the exit status
  // (0..255), 128+signal if killed, or -1 if it could not be reaped. Idempotent.
  int finish(int64_t timeout_ns = 2'000'000'000);
  pid_t pid() const noexcept { return pid_; }
  bool running();  // not yet exited (non-blocking check)

 private:
  FakePiperProcess() = default;
  bool running_locked();
  pid_t pid_ = -1;
  int stdin_fd_ = -1, stdout_fd_ = -1;
  int exit_status_ = -1;
  bool reaped_ = false;
  std::string out_buf_;
  std::mutex mu_;  // command() / finish() / running() from several threads
  std::unique_ptr<SeqpacketTransport> link_;
};

}  // namespace lewam::hal
