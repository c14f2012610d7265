#include "lewam/hal/sim_process.h"

#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <sys/prctl.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <climits>
#include <cstring>
#include <thread>

namespace lewam::hal {

std::string executable_dir() {
  char buf[PATH_MAX];
  const ssize_t n = ::readlink("/proc/self/exe", buf, sizeof buf - 1);
  if (n <= 0) return {};
  buf[n] = 0;
  std::string p(buf);
  const size_t slash = p.rfind('/');
  return slash == std::string::npos ? std::string(".") : p.substr(0, slash);
}

std::string default_fake_piper_path() {
  const std::string d = executable_dir();
  return (d.empty() ? std::string(".") : d) + "/lewam-fake-piper";
}

namespace {
constexpr int kChildFd = 3;  // the socketpair end in the child
void close_fd(int& fd) {
  if (fd >= 0) ::close(fd);
  fd = -1;
}
}  // namespace

Result<std::pair<std::unique_ptr<SimProcess>, std::unique_ptr<SeqpacketTransport>>> SimProcess::spawn(
    const std::string& path, const std::string& name, const std::vector<std::string>& extra_args) {
  if (::access(path.c_str(), X_OK) != 0)
    return Status::error("sim_process: simulator executable '" + path + "' is not executable (" +
                         std::strerror(errno) + "); build target lewam-fake-piper or set DualArmConfig.fake_piper_path");
  auto sp = SeqpacketTransport::make_socketpair();
  if (!sp) return sp.status();
  int drv_fd = sp->first, sim_fd = sp->second;
  int in_pipe[2], out_pipe[2];
  if (::pipe2(in_pipe, O_CLOEXEC) != 0) {
    ::close(drv_fd);
    ::close(sim_fd);
    return Status::error(std::string("sim_process: pipe2: ") + std::strerror(errno));
  }
  if (::pipe2(out_pipe, O_CLOEXEC) != 0) {
    ::close(drv_fd);
    ::close(sim_fd);
    ::close(in_pipe[0]);
    ::close(in_pipe[1]);
    return Status::error(std::string("sim_process: pipe2: ") + std::strerror(errno));
  }
  // Everything the child needs is prepared before fork (only async-signal-safe calls after it).
  std::vector<std::string> args = {path, "--fd", std::to_string(kChildFd)};
  args.insert(args.end(), extra_args.begin(), extra_args.end());
  std::vector<char*> argv;
  for (auto& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);
  const pid_t parent = ::getpid();

  const pid_t pid = ::fork();
  if (pid < 0) {
    const int e = errno;
    ::close(drv_fd);
    ::close(sim_fd);
    for (int fd : {in_pipe[0], in_pipe[1], out_pipe[0], out_pipe[1]}) ::close(fd);
    return Status::error(std::string("sim_process: fork: ") + std::strerror(e));
  }
  if (pid == 0) {
    // Child: die with the parent; stdin/stdout to the pipes; the socket on fd 3 without CLOEXEC.
    ::prctl(PR_SET_PDEATHSIG, SIGKILL);
    if (::getppid() != parent) ::_exit(127);
    if (::dup2(in_pipe[0], 0) < 0 || ::dup2(out_pipe[1], 1) < 0) ::_exit(126);
    if (sim_fd == kChildFd) {
      ::fcntl(kChildFd, F_SETFD, 0);
    } else if (::dup2(sim_fd, kChildFd) < 0) {
      ::_exit(126);
    }
    ::execv(argv[0], argv.data());
    ::_exit(127);
  }
  ::close(sim_fd);
  ::close(in_pipe[0]);
  ::close(out_pipe[1]);
  std::unique_ptr<SimProcess> proc(new SimProcess(pid, in_pipe[1], out_pipe[0], name));
  auto tr = SeqpacketTransport::adopt(drv_fd, "sim_process " + name + " (pid " + std::to_string(pid) + ")");
  if (!tr) {
    proc->stop(0);
    return tr.status();
  }
  // Ignore SIGPIPE on writes to a dead child's stdin (write returns EPIPE instead).
  ::signal(SIGPIPE, SIG_IGN);
  return std::make_pair(std::move(proc), std::move(tr).value());
}

SimProcess::~SimProcess() { stop(); }

bool SimProcess::alive() const noexcept { return !reaped_ && pid_ > 0 && ::kill(pid_, 0) == 0; }

Status SimProcess::command(std::string_view line, std::string* reply) {
  std::lock_guard<std::mutex> lk(mu_);
  if (reaped_ || in_fd_ < 0) return Status::error("sim_process " + name_ + ": simulator is not running");
  std::string msg(line);
  msg.push_back('\n');
  size_t off = 0;
  while (off < msg.size()) {
    const ssize_t n = ::write(in_fd_, msg.data() + off, msg.size() - off);
    if (n < 0) {
      if (errno == EINTR) continue;
      return Status::error("sim_process " + name_ + ": write to simulator stdin: " + std::strerror(errno));
    }
    off += static_cast<size_t>(n);
  }
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(2);
  for (;;) {
    const size_t nl = pending_.find('\n');
    if (nl != std::string::npos) {
      std::string r = pending_.substr(0, nl);
      pending_.erase(0, nl + 1);
      const bool ok = r.rfind("error", 0) != 0;
      if (reply) *reply = r;
      if (!ok) return Status::error("sim_process " + name_ + ": '" + std::string(line) + "': " + r);
      return Status::ok();
    }
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(deadline - std::chrono::steady_clock::now());
    if (left.count() <= 0) return Status::error("sim_process " + name_ + ": no reply to '" + std::string(line) + "' within 2 s");
    pollfd p{out_fd_, POLLIN, 0};
    const int pr = ::poll(&p, 1, static_cast<int>(left.count()));
    if (pr < 0 && errno == EINTR) continue;
    if (pr <= 0) continue;
    char buf[4096];
    const ssize_t n = ::read(out_fd_, buf, sizeof buf);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) return Status::error("sim_process " + name_ + ": simulator closed its stdout (exited?)");
    pending_.append(buf, static_cast<size_t>(n));
  }
}

std::string SimProcess::stop(int64_t grace_ns) {
  std::lock_guard<std::mutex> lk(mu_);
  if (reaped_ || pid_ <= 0) return "already reaped";
  if (in_fd_ >= 0) {
    static const char kQuit[] = "quit\n";
    [[maybe_unused]] ssize_t n = ::write(in_fd_, kQuit, sizeof kQuit - 1);
    close_fd(in_fd_);
  }
  int status = 0;
  pid_t r = 0;
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::nanoseconds(grace_ns);
  while ((r = ::waitpid(pid_, &status, WNOHANG)) == 0 && std::chrono::steady_clock::now() < deadline)
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  std::string how;
  if (r == 0) {
    ::kill(pid_, SIGKILL);
    while ((r = ::waitpid(pid_, &status, 0)) < 0 && errno == EINTR) {
    }
    how = "killed after grace period";
  } else if (r < 0) {
    how = std::string("waitpid: ") + std::strerror(errno);
  } else if (WIFEXITED(status)) {
    how = "exited " + std::to_string(WEXITSTATUS(status));
  } else if (WIFSIGNALED(status)) {
    how = "signal " + std::to_string(WTERMSIG(status));
  }
  close_fd(out_fd_);
  reaped_ = true;
  return how;
}

}  // namespace lewam::hal
