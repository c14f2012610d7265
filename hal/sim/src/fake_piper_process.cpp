#include "lewam/hal/fake_piper_process.h"

#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <spawn.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <thread>

extern char** environ;

namespace lewam::hal {

namespace {
// Move fd to >= 10 with CLOEXEC so dup2 onto 0/1/3 in the child never aliases it.
int high_fd(int fd) {
  const int h = ::fcntl(fd, F_DUPFD_CLOEXEC, 10);
  ::close(fd);
  return h;
}
}  // namespace

Result<std::unique_ptr<FakePiperProcess>> FakePiperProcess::spawn(const std::string& exe,
                                                                  const std::vector<std::string>& args) {
  using R = Result<std::unique_ptr<FakePiperProcess>>;
  auto sp = SeqpacketTransport::make_socketpair();
  if (!sp) return R::failure(sp.message());
  // The child's stdin is a stream socket, not a pipe: command() writes it with send(MSG_NOSIGNAL), so a child that
  // has died gives EPIPE without raising SIGPIPE, and this library never touches the process's signal dispositions.
  // The child reads it with poll/read like any stdin. Its stdout stays a pipe: we only read from it.
  int in_sock[2], out_pipe[2];
  if (::socketpair(AF_UNIX, SOCK_STREAM | SOCK_CLOEXEC, 0, in_sock) != 0) {
    ::close(sp->first);
    ::close(sp->second);
    return R::failure(std::string("fake-piper: socketpair for stdin failed: ") + std::strerror(errno));
  }
  if (::pipe2(out_pipe, O_CLOEXEC) != 0) {
    ::close(sp->first);
    ::close(sp->second);
    ::close(in_sock[0]);
    ::close(in_sock[1]);
    return R::failure(std::string("fake-piper: pipe failed: ") + std::strerror(errno));
  }
  const int child_link = high_fd(sp->second), child_in = high_fd(in_sock[0]), child_out = high_fd(out_pipe[1]);

  std::vector<std::string> argv_s{exe, "--fd", "3"};
  argv_s.insert(argv_s.end(), args.begin(), args.end());
  std::vector<char*> argv;
  for (auto& a : argv_s) argv.push_back(a.data());
  argv.push_back(nullptr);

  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  posix_spawn_file_actions_adddup2(&fa, child_in, 0);
  posix_spawn_file_actions_adddup2(&fa, child_out, 1);
  posix_spawn_file_actions_adddup2(&fa, child_link, 3);
  pid_t pid = -1;
  const int rc = ::posix_spawn(&pid, exe.c_str(), &fa, nullptr, argv.data(), environ);
  posix_spawn_file_actions_destroy(&fa);
  ::close(child_link);
  ::close(child_in);
  ::close(child_out);
  if (rc != 0) {
    ::close(sp->first);
    ::close(in_sock[1]);
    ::close(out_pipe[0]);
    return R::failure("fake-piper: posix_spawn('" + exe + "') failed: " + std::strerror(rc));
  }
  std::unique_ptr<FakePiperProcess> p(new FakePiperProcess());
  p->pid_ = pid;
  p->stdin_fd_ = in_sock[1];
  p->stdout_fd_ = out_pipe[0];
  auto link = SeqpacketTransport::adopt(sp->first, "fake-piper pid " + std::to_string(pid));
  if (!link) return R::failure(link.message());
  p->link_ = std::move(*link);
  return p;
}

FakePiperProcess::~FakePiperProcess() {
  finish();
  if (stdout_fd_ >= 0) ::close(stdout_fd_);
}

Result<std::string> FakePiperProcess::command(const std::string& line, int64_t timeout_ns) {
  using R = Result<std::string>;
  std::lock_guard<std::mutex> lk(mu_);
  if (stdin_fd_ < 0) return R::failure("fake-piper: stdin already closed");
  std::string l = line + "\n";
  size_t off = 0;
  while (off < l.size()) {
    // MSG_NOSIGNAL: a child that has died is EPIPE here, not a SIGPIPE that kills the caller.
    const ssize_t w = ::send(stdin_fd_, l.data() + off, l.size() - off, MSG_NOSIGNAL);
    if (w < 0 && errno == EINTR) continue;
    if (w <= 0) return R::failure("fake-piper pid " + std::to_string(pid_) + ": writing '" + line +
                                  "' failed: " + std::strerror(errno));
    off += static_cast<size_t>(w);
  }
  const int64_t deadline = monotonic_ns() + timeout_ns;
  for (;;) {
    const size_t nl = out_buf_.find('\n');
    if (nl != std::string::npos) {
      std::string ans = out_buf_.substr(0, nl);
      out_buf_.erase(0, nl + 1);
      if (ans.rfind("ok", 0) == 0) return ans;
      return R::failure("fake-piper '" + line + "': " + ans);
    }
    const int64_t left = deadline - monotonic_ns();
    if (left <= 0) return R::failure("fake-piper '" + line + "': no answer within the timeout");
    pollfd p{stdout_fd_, POLLIN, 0};
    const int n = ::poll(&p, 1, static_cast<int>((left + 999'999) / 1'000'000));
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) continue;
    char buf[4096];
    const ssize_t r = ::read(stdout_fd_, buf, sizeof buf);
    if (r < 0 && errno == EINTR) continue;
    if (r <= 0) return R::failure("fake-piper '" + line + "': the process closed its stdout (exited?)");
    out_buf_.append(buf, static_cast<size_t>(r));
  }
}

bool FakePiperProcess::running() {
  std::lock_guard<std::mutex> lk(mu_);
  return running_locked();
}

bool FakePiperProcess::running_locked() {
  if (reaped_ || pid_ <= 0) return false;
  int st = 0;
  const pid_t r = ::waitpid(pid_, &st, WNOHANG);
  if (r == pid_) {
    reaped_ = true;
    exit_status_ = WIFEXITED(st) ? WEXITSTATUS(st) : (WIFSIGNALED(st) ? 128 + WTERMSIG(st) : -1);
    return false;
  }
  return r == 0;
}

int FakePiperProcess::finish(int64_t timeout_ns) {
  std::lock_guard<std::mutex> lk(mu_);
  if (stdin_fd_ >= 0) {
    ::close(stdin_fd_);
    stdin_fd_ = -1;
  }
  if (pid_ <= 0 || reaped_) return exit_status_;
  const int64_t deadline = monotonic_ns() + timeout_ns;
  while (running_locked()) {
    if (monotonic_ns() >= deadline) {
      ::kill(pid_, SIGKILL);
      int st = 0;
      if (::waitpid(pid_, &st, 0) == pid_) {
        reaped_ = true;
        exit_status_ = WIFEXITED(st) ? WEXITSTATUS(st) : (WIFSIGNALED(st) ? 128 + WTERMSIG(st) : -1);
      }
      break;
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
  return exit_status_;
}

}  // namespace lewam::hal
