// lewam-fake-piper as a separate process: CAN link over an inherited socketpair fd, fault injection over stdin,
// exit on quit / stdin EOF / peer close; --socket mode.
#include <gtest/gtest.h>

#include <signal.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <map>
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
