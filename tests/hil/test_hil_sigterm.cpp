// SIGTERM mid-rollout: lewam-run as a child process (bring-up policy, two simulated arms in their own processes);
// after kill -TERM it must stop cleanly with both arms holding (the simulators' snapshots show no target set
// arriving after the stop) and run the configured stop sequence.
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <sstream>
#include <string>
#include <vector>

#include "hil_support.h"
#include "lewam/control/realtime.h"

using namespace lewam;
using namespace lewam::test;

namespace {
struct Child {
  pid_t pid = -1;
  int out = -1;
};

Child spawn(const std::vector<std::string>& args) {
  int fds[2];
  if (pipe(fds) != 0) return {};
  const pid_t pid = fork();
  if (pid == 0) {
    dup2(fds[1], 1);
    close(fds[0]);
    close(fds[1]);
    std::vector<char*> argv;
    for (const auto& a : args) argv.push_back(const_cast<char*>(a.c_str()));
    argv.push_back(nullptr);
    execv(argv[0], argv.data());
    _exit(127);
  }
  close(fds[1]);
  return {pid, fds[0]};
}

std::string read_all(int fd) {
  std::string s;
  char buf[4096];
  ssize_t n;
  while ((n = read(fd, buf, sizeof buf)) > 0) s.append(buf, static_cast<size_t>(n));
  close(fd);
  return s;
}

void run_and_terminate(const std::string& stop_mode) {
  Child c = spawn({LEWAM_RUN_PATH, "--policy", "bringup", "--bringup-amplitude", "0.1", "--robot", "sim", "--duration",
                   "30", "--stop-mode", stop_mode, "--quiet", "--print-sim-state"});
  ASSERT_GT(c.pid, 0);
  control::sleep_until_ns(control::mono_ns() + 3'500'000'000);
  const int64_t t_kill = control::mono_ns();
  ASSERT_EQ(kill(c.pid, SIGTERM), 0);
  const std::string out = read_all(c.out);
  int status = 0;
  ASSERT_EQ(waitpid(c.pid, &status, 0), c.pid);
  const double exit_s = static_cast<double>(control::mono_ns() - t_kill) * 1e-9;
  std::printf("%s", out.c_str());
  ASSERT_TRUE(WIFEXITED(status)) << "lewam-run did not exit normally (signal " << (WIFSIGNALED(status) ? WTERMSIG(status) : 0) << ")";
  EXPECT_EQ(WEXITSTATUS(status), 0);
  EXPECT_NE(out.find("stop: operator_stop"), std::string::npos);
  EXPECT_NE(out.find("stop sequence       " + stop_mode + " ok"), std::string::npos);
  // Reaction: the summary's stop event "reaction X ms after its cause" (cause = the signal).
  const size_t p = out.find("stop (operator_stop)");
  ASSERT_NE(p, std::string::npos);
  const size_t q = out.find("reaction ", p);
  ASSERT_NE(q, std::string::npos);
  const double react_ms = std::strtod(out.c_str() + q + 9, nullptr);
  std::printf("[hil] SIGTERM (%s): loop held %.1f ms after the signal (bound 1 tick); process exited %.2f s after it\n",
              stop_mode.c_str(), react_ms, exit_s);
  EXPECT_LT(react_ms, 34.0);
  // Both simulators: holding (enabled, CAN mode, no estop) with no new target set 100 ms after the stop.
  std::istringstream lines(out);
  std::string line;
  long long sets[2][2] = {{-1, -1}, {-1, -1}};
  while (std::getline(lines, line)) {
    for (int s = 0; s < 2; ++s) {
      const std::string tag = std::string("  sim ") + (s == 0 ? "left " : "right");
      if (line.rfind(tag, 0) != 0) continue;
      const int pass = line.find("+100 ms") != std::string::npos ? 1 : 0;
      sets[s][pass] = snapshot_value(line, "rx_sets");
      EXPECT_EQ(snapshot_value(line, "enabled"), 0x3F) << line;
      EXPECT_EQ(snapshot_value(line, "estop"), 0) << line;
    }
  }
  for (int s = 0; s < 2; ++s) {
    EXPECT_GT(sets[s][0], 10) << "arm " << s << ": too few target sets before the stop";
    EXPECT_EQ(sets[s][0], sets[s][1]) << "arm " << s << " received targets after the stop";
  }
}
}  // namespace

TEST(HilSigterm, LeavesBothArmsHolding) { run_and_terminate("hold"); }
TEST(HilSigterm, RunsTheRestSequence) { run_and_terminate("rest"); }
