// lewam-fake-piper as a separate process: CAN link over an inherited socketpair fd, fault injection over stdin,
// exit on quit / stdin EOF / peer close; the caller's SIGPIPE disposition left alone; --socket mode.
#include <gtest/gtest.h>

#include <fcntl.h>
#include <pthread.h>
#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <cstring>
#include <map>
#include <tuple>
#include <thread>
#include <vector>

#include "lewam/hal/fake_piper_process.h"
#include "lewam/hal/piper_codec.h"

using namespace lewam::hal;
using namespace lewam::hal::piper;

namespace {
constexpr int64_t kMs = 1'000'000;
const char* kExe = LEWAM_FAKE_PIPER_EXE;

// Receive for `ns`, counting frames per id; returns the last decoded 0x26x enable mask.
struct Listen {
  std::map<uint32_t, int> count;
  std::vector<LinkEvent> events;
  uint8_t enabled = 0;
  bool closed = false;
  // Receive for `ns`, or until done() is true (checked after every frame/event).
  template <class Done = bool (*)(const Listen&)>
  void run(CanTransport& t, int64_t ns, Done done = [](const Listen&) { return false; }) {
    const int64_t end = monotonic_ns() + ns;
    while (monotonic_ns() < end) {
      if (done(*this)) return;
      const RecvResult r = t.receive(5 * kMs);
      if (r.kind == RecvKind::closed) {
        closed = true;
        return;
      }
      if (r.kind == RecvKind::event) events.push_back(r.event);
      if (r.kind != RecvKind::frame) continue;
      ++count[r.frame.std_id()];
      const DecodeResult d = decode(r.frame);
      if (const auto* ls = std::get_if<DriverLowSpeed>(&d.msg)) {
        const uint8_t bit = static_cast<uint8_t>(1 << (ls->joint - 1));
        enabled = ls->enabled() ? (enabled | bit) : (enabled & ~bit);
      }
    }
  }
};
}  // namespace

// Waits below stop as soon as the condition holds; their timeouts are generous for a loaded CI box.
constexpr int64_t kWait = 3000 * kMs;

TEST(FakePiperProcess, DrivenOverSocketpairAndStdin) {
  auto p = FakePiperProcess::spawn(kExe, {"--name", "right", "--enable-delay-ms", "100", "--firmware", "S-V1.8-6"});
  ASSERT_TRUE(p.is_ok()) << p.message();
  auto& proc = **p;
  CanTransport& link = *proc.transport();
  Listen l;
  l.run(link, kWait, [](const Listen& s) { return s.count.count(0x266) > 0; });
  ASSERT_GT(l.count[0x2A1], 0);
  EXPECT_EQ(l.enabled, 0);
  ASSERT_TRUE(link.send(encode(MotorEnable::enable_all())).ok());
  MotionCtrl2 m;
  m.speed_pct = 100;
  ASSERT_TRUE(link.send(encode(m)).ok());
  const int64_t t0 = monotonic_ns();
  l.run(link, kWait, [](const Listen& s) { return s.enabled == 0x3F; });
  EXPECT_EQ(l.enabled, 0x3F);
  EXPECT_GE(monotonic_ns() - t0, 90 * kMs);  // --enable-delay-ms 100
  auto snap = proc.command("snapshot");
  ASSERT_TRUE(snap.is_ok()) << snap.message();
  EXPECT_NE(snap->find("name=right"), std::string::npos) << *snap;
  EXPECT_NE(snap->find("enabled=0x3F"), std::string::npos) << *snap;
  EXPECT_NE(snap->find("control_mode=0x01"), std::string::npos) << *snap;

  // fault injection through stdin takes effect on the link
  ASSERT_TRUE(proc.command("enable_loss 2").is_ok());
  l.run(link, kWait, [](const Listen& s) { return s.enabled == (0x3F & ~0x02); });
  EXPECT_EQ(l.enabled, 0x3F & ~0x02);
  ASSERT_TRUE(proc.command("silence all").is_ok());
  l = Listen{};
  l.run(link, 50 * kMs);  // frames already in flight may still arrive
  l = Listen{};
  l.run(link, 100 * kMs);
  EXPECT_TRUE(l.count.empty());
  ASSERT_TRUE(proc.command("clear").is_ok());
  ASSERT_TRUE(proc.command("bus_off").is_ok());
  l = Listen{};
  l.run(link, kWait, [](const Listen& s) { return !s.events.empty(); });
  ASSERT_FALSE(l.events.empty());
  EXPECT_TRUE(l.events[0].has(kEvBusOff));
  ASSERT_TRUE(proc.command("clear").is_ok());
  ASSERT_TRUE(proc.command("send_fail 2").is_ok());
  // The control record queues behind feedback already in flight: keep receiving and sending until a send fails.
  SendStatus st = SendStatus::ok;
  const int64_t t1 = monotonic_ns();
  while (st == SendStatus::ok && monotonic_ns() - t1 < kWait) {
    l.run(link, 1 * kMs);
    st = link.send(encode(m)).status;
  }
  EXPECT_EQ(st, SendStatus::no_buffer_space);
  EXPECT_EQ(link.send(encode(m)).status, SendStatus::no_buffer_space);
  EXPECT_TRUE(link.send(encode(m)).ok());

  auto bad = proc.command("frobnicate");
  ASSERT_FALSE(bad.is_ok());
  EXPECT_NE(bad.message().find("error: unknown command"), std::string::npos) << bad.message();

  ASSERT_TRUE(proc.command("quit").is_ok());
  EXPECT_EQ(proc.finish(), 0);
  l = Listen{};
  l.run(link, kWait, [](const Listen& s) { return s.closed; });
  EXPECT_TRUE(l.closed);  // link down seen, then closed
}

TEST(FakePiperProcess, ExitsOnStdinEof) {
  auto p = FakePiperProcess::spawn(kExe, {});
  ASSERT_TRUE(p.is_ok()) << p.message();
  ASSERT_TRUE((*p)->command("clear").is_ok());
  const int64_t t0 = monotonic_ns();
  EXPECT_EQ((*p)->finish(), 0);  // closes stdin
  EXPECT_LT(monotonic_ns() - t0, 2000 * kMs);
}

TEST(FakePiperProcess, ExitsWhenPeerClosesTheLink) {
  auto p = FakePiperProcess::spawn(kExe, {"--name", "left"});
  ASSERT_TRUE(p.is_ok()) << p.message();
  ASSERT_TRUE((*p)->command("clear").is_ok());
  (*p)->take_transport().reset();  // close our end
  const int64_t t0 = monotonic_ns();
  while ((*p)->running() && monotonic_ns() - t0 < 2000 * kMs) std::this_thread::sleep_for(std::chrono::milliseconds(2));
  EXPECT_FALSE((*p)->running());
  EXPECT_EQ((*p)->finish(), 0);
}

// spawn() must not set SIGPIPE to SIG_IGN for the whole process: a library may not change a process-wide signal
// disposition. The test puts SIGPIPE at its default action and unblocked, so the process would die if the library
// raised it: with the child killed, a command must come back as an EPIPE error, the disposition must still be the
// default after spawn, command and the failed command, and no SIGPIPE may be pending.
TEST(FakePiperProcess, LeavesSigpipeAloneAndADeadChildIsAnError) {
  struct sigaction dfl {};
  dfl.sa_handler = SIG_DFL;
  sigemptyset(&dfl.sa_mask);
  struct sigaction saved {};
  ASSERT_EQ(::sigaction(SIGPIPE, &dfl, &saved), 0);
  sigset_t pipe_only, saved_mask;
  sigemptyset(&pipe_only);
  sigaddset(&pipe_only, SIGPIPE);
  ASSERT_EQ(::pthread_sigmask(SIG_UNBLOCK, &pipe_only, &saved_mask), 0);
  auto disposition_is_default = [] {
    struct sigaction now {};
    return ::sigaction(SIGPIPE, nullptr, &now) == 0 && now.sa_handler == SIG_DFL && (now.sa_flags & SA_SIGINFO) == 0;
  };
  {
    auto p = FakePiperProcess::spawn(kExe, {"--name", "left"});
    ASSERT_TRUE(p.is_ok()) << p.message();
    EXPECT_TRUE(disposition_is_default()) << "spawn() changed the SIGPIPE disposition";
    ASSERT_TRUE((*p)->command("clear").is_ok());
    EXPECT_TRUE(disposition_is_default()) << "command() changed the SIGPIPE disposition";

    ASSERT_EQ(::kill((*p)->pid(), SIGKILL), 0);
    const int64_t t0 = monotonic_ns();
    while ((*p)->running() && monotonic_ns() - t0 < kWait) std::this_thread::sleep_for(std::chrono::milliseconds(2));
    ASSERT_FALSE((*p)->running());  // reaped: nobody holds the other end of its stdin any more
    auto r = (*p)->command("clear");  // the write itself fails: this process must survive it
    ASSERT_FALSE(r.is_ok());
    EXPECT_NE(r.message().find(std::strerror(EPIPE)), std::string::npos) << r.message();
    EXPECT_NE(r.message().find("writing 'clear' failed"), std::string::npos) << r.message();
    EXPECT_TRUE(disposition_is_default()) << "a failed command() changed the SIGPIPE disposition";
    sigset_t pending;
    sigemptyset(&pending);
    ASSERT_EQ(::sigpending(&pending), 0);
    EXPECT_EQ(::sigismember(&pending, SIGPIPE), 0);
    EXPECT_EQ((*p)->finish(), 128 + SIGKILL);
  }
  ASSERT_EQ(::pthread_sigmask(SIG_SETMASK, &saved_mask, nullptr), 0);
  ASSERT_EQ(::sigaction(SIGPIPE, &saved, nullptr), 0);
}

TEST(FakePiperProcess, NamedSocketMode) {
  const std::string path = "/tmp/lewam_fake_piper_" + std::to_string(::getpid()) + ".sock";
  int in_pipe[2];
  ASSERT_EQ(::pipe(in_pipe), 0);
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  posix_spawn_file_actions_adddup2(&fa, in_pipe[0], 0);
  posix_spawn_file_actions_addclose(&fa, in_pipe[1]);
  std::string exe = kExe, a1 = "--socket", a2 = path, a3 = "--accept-timeout-ms", a4 = "3000";
  char* argv[] = {exe.data(), a1.data(), a2.data(), a3.data(), a4.data(), nullptr};
  pid_t pid = -1;
  ASSERT_EQ(::posix_spawn(&pid, kExe, &fa, nullptr, argv, nullptr), 0);
  posix_spawn_file_actions_destroy(&fa);
  ::close(in_pipe[0]);
  auto link = SeqpacketTransport::connect(path, 3000 * kMs);
  ASSERT_TRUE(link.is_ok()) << link.message();
  Listen l;
  l.run(**link, kWait, [](const Listen& s) { return s.count.count(0x2A1) > 0; });
  EXPECT_GT(l.count[0x2A1], 0);
  ASSERT_TRUE((*link)->send(encode(FirmwareFrame::query())).ok());
  l.run(**link, kWait, [](const Listen& s) { return s.count.count(0x4AF) > 0; });
  EXPECT_GE(l.count[0x4AF], 1);
  ::close(in_pipe[1]);  // stdin EOF -> exit
  int st = -1;
  const int64_t t0 = monotonic_ns();
  pid_t r = 0;
  while ((r = ::waitpid(pid, &st, WNOHANG)) == 0 && monotonic_ns() - t0 < 2000 * kMs)
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  if (r == 0) {
    ::kill(pid, SIGKILL);
    ::waitpid(pid, &st, 0);
  }
  ASSERT_EQ(r, pid);
  EXPECT_TRUE(WIFEXITED(st));
  EXPECT_EQ(WEXITSTATUS(st), 0);
}

namespace {
// Runs lewam-fake-piper with args (stdin /dev/null), returns exit status and stderr.
std::pair<int, std::string> run_exe(std::vector<std::string> args, int64_t timeout_ns = 3000 * kMs) {
  int err_pipe[2];
  EXPECT_EQ(::pipe(err_pipe), 0);
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  posix_spawn_file_actions_addopen(&fa, 0, "/dev/null", O_RDONLY, 0);
  posix_spawn_file_actions_adddup2(&fa, err_pipe[1], 2);
  posix_spawn_file_actions_addclose(&fa, err_pipe[0]);
  args.insert(args.begin(), kExe);
  std::vector<char*> argv;
  for (auto& a : args) argv.push_back(a.data());
  argv.push_back(nullptr);
  pid_t pid = -1;
  EXPECT_EQ(::posix_spawn(&pid, kExe, &fa, nullptr, argv.data(), nullptr), 0);
  posix_spawn_file_actions_destroy(&fa);
  ::close(err_pipe[1]);
  std::string err;
  char buf[512];
  ssize_t n;
  while ((n = ::read(err_pipe[0], buf, sizeof buf)) > 0) err.append(buf, static_cast<size_t>(n));
  ::close(err_pipe[0]);
  int st = -1;
  const int64_t t0 = monotonic_ns();
  while (::waitpid(pid, &st, WNOHANG) == 0) {
    if (monotonic_ns() - t0 > timeout_ns) {
      ::kill(pid, SIGKILL);
      ::waitpid(pid, &st, 0);
      return {-1, err + " [timed out]"};
    }
    std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
  return {WIFEXITED(st) ? WEXITSTATUS(st) : -1, err};
}
}  // namespace

// --socket PATH must not delete whatever PATH is: only a stale socket is replaced.
TEST(FakePiperProcess, SocketPathThatIsAFileOrALiveSocketIsRefused) {
  const std::string path = "/tmp/lewam_fake_piper_keep_" + std::to_string(::getpid());
  ::unlink(path.c_str());
  {
    FILE* f = std::fopen(path.c_str(), "w");
    ASSERT_TRUE(f);
    std::fputs("precious", f);
    std::fclose(f);
  }
  auto [rc, err] = run_exe({"--socket", path, "--accept-timeout-ms", "100"});
  EXPECT_EQ(rc, 1) << err;
  EXPECT_NE(err.find("exists and is not a socket"), std::string::npos) << err;
  FILE* f = std::fopen(path.c_str(), "r");
  ASSERT_TRUE(f) << "the file was removed";
  char buf[16] = {};
  EXPECT_TRUE(std::fgets(buf, sizeof buf, f));
  std::fclose(f);
  EXPECT_STREQ(buf, "precious");
  ::unlink(path.c_str());
  // A live socket: another listener holds it.
  auto live = SeqpacketListener::listen(path);
  ASSERT_TRUE(live.is_ok()) << live.message();
  std::tie(rc, err) = run_exe({"--socket", path, "--accept-timeout-ms", "100"});
  EXPECT_EQ(rc, 1) << err;
  EXPECT_NE(err.find("is a live socket"), std::string::npos) << err;
}

// Numbers are strict; a NaN start pose (it would report q = nan forever) is a usage error; the help text
// prints "100 %", not "100 %%".
TEST(FakePiperProcess, BadNumbersAreUsageErrors) {
  for (auto [args, want] : std::vector<std::pair<std::vector<std::string>, std::string>>{
           {{"--fd", "3", "--initial-q", "nan,0,0,0,0,0"}, "--initial-q: expected 6 comma-separated numbers"},
           {{"--fd", "3", "--initial-q", "0,0,0,0,0"}, "--initial-q: expected 6"},
           {{"--fd", "3", "--speed", "4294967297"}, "--speed: expected a number in [0.001, 100]"},
           {{"--fd", "3", "--speed", "inf"}, "got 'inf'"},
           {{"--fd", "-1"}, "--fd: expected an integer"},
           {{"--fd", "3", "--seed", "1.5"}, "--seed: expected an integer"},
           {{"--fd", "3", "--limit", "2:0:18x"}, "--limit: expected J:MIN_DEG:MAX_DEG"},
           {{"--fd", "3", "--enable-delay-ms", "nan"}, "--enable-delay-ms: expected a number"}}) {
    auto [rc, err] = run_exe(args);
    EXPECT_EQ(rc, 2) << err;
    EXPECT_NE(err.find(want), std::string::npos) << err;
  }
  int out_pipe[2];
  ASSERT_EQ(::pipe(out_pipe), 0);
  posix_spawn_file_actions_t fa;
  posix_spawn_file_actions_init(&fa);
  posix_spawn_file_actions_adddup2(&fa, out_pipe[1], 1);
  posix_spawn_file_actions_addclose(&fa, out_pipe[0]);
  std::string exe = kExe, h = "--help";
  char* argv[] = {exe.data(), h.data(), nullptr};
  pid_t pid = -1;
  ASSERT_EQ(::posix_spawn(&pid, kExe, &fa, nullptr, argv, nullptr), 0);
  posix_spawn_file_actions_destroy(&fa);
  ::close(out_pipe[1]);
  std::string out;
  char buf[512];
  ssize_t n;
  while ((n = ::read(out_pipe[0], buf, sizeof buf)) > 0) out.append(buf, static_cast<size_t>(n));
  ::close(out_pipe[0]);
  int st = 0;
  ::waitpid(pid, &st, 0);
  EXPECT_NE(out.find("at 100 % (default"), std::string::npos) << out;
  EXPECT_EQ(out.find("%%"), std::string::npos) << out;
}
