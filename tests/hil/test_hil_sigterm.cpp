// SIGTERM mid-rollout: lewam-run as a child process (bring-up policy, two simulated arms in their own processes);
// after kill -TERM it must stop cleanly with both arms holding (the simulators' snapshots show no target set
// arriving after the stop) and run the configured stop sequence.
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cstdio>
#include <cstring>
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

void run_and_terminate(const std::string& stop_mode, int sig = SIGTERM) {
  Child c = spawn({LEWAM_RUN_PATH, "--policy", "bringup", "--bringup-amplitude", "0.1", "--robot", "sim", "--duration",
                   "30", "--stop-mode", stop_mode, "--quiet", "--print-sim-state"});
  ASSERT_GT(c.pid, 0);
  control::sleep_until_ns(control::mono_ns() + 3'500'000'000);
  const int64_t t_kill = control::mono_ns();
  ASSERT_EQ(kill(c.pid, sig), 0);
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
  std::printf("[hil] %s (%s): loop held %.1f ms after the signal (bound 1 tick); process exited %.2f s after it\n",
              strsignal(sig), stop_mode.c_str(), react_ms, exit_s);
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
// SIGHUP (the SSH session to the robot closing) and SIGQUIT stop lewam-run with the hold and the summary, as SIGTERM does.
TEST(HilSigterm, SighupAndSigquitStopLikeSigterm) {
  run_and_terminate("hold", SIGHUP);
  run_and_terminate("hold", SIGQUIT);
}

// Every numeric flag of lewam-run is parsed strictly (whole text, finite, in range) or refused with exit 2
// and the range, before anything starts; no bad number can switch a watchdog off or raise the rollout cap.
TEST(RunCli, BadNumbersAreUsageErrorsNamingTheRange) {
  struct Case {
    std::vector<std::string> args;
    const char* want;
  };
  const Case cases[] = {
      {{"--task", "2.7"}, "--task: expected an integer in [0, 65535], got '2.7'"},
      {{"--task", "1e10"}, "got '1e10'"},
      {{"--threads", "-3"}, "--threads: expected an integer in [1, 16], got '-3'"},
      {{"--threads", "99999999999"}, "got '99999999999'"},
      {{"--camera-fps", "0"}, "--camera-fps: expected a number in [1, 240], got '0'"},
      {{"--gripper-scale", "-1"}, "--gripper-scale: expected a number in [0.001, 1000], got '-1'"},
      {{"--gripper-scale", "nan"}, "got 'nan'"},
      {{"--camera-size", "320x240junk"}, "--camera-size: expected WxH with W in [16, 4096] and H in [12, 4096], got"},
      {{"--camera-size", "320x-240"}, "got '320x-240'"},
      {{"--sim-initial-q", "nan,0,0,0,0,0"}, "--sim-initial-q: expected 6 comma-separated numbers"},
      {{"--sim-initial-q", "0,0,0"}, "--sim-initial-q: expected 6 comma-separated numbers"},
      {{"--rollout-cap", "1e-12"}, "--rollout-cap: expected a number in [1, 3600], got '1e-12'"},
      {{"--rollout-cap", "inf", "--duration", "0"}, "got 'inf'"},
      {{"--rollout-cap", "0"}, "got '0'"},
      {{"--robot", "can", "--rollout-cap", "181"}, "--rollout-cap: at most 180 s with --robot can"},
      {{"--robot", "can", "--duration", "200"}, "--duration: at most 180 s with --robot can"},
      {{"--feedback-stale", "0"}, "--feedback-stale: expected a number in [1, 1000], got '0'"},
      {{"--feedback-stale", "-5"}, "got '-5'"},
      {{"--feedback-stale", "nan"}, "got 'nan'"},
      {{"--inference-timeout", "0"}, "--inference-timeout: expected a number in [0.01, 60], got '0'"},
      {{"--inference-timeout", "nan"}, "got 'nan'"},
      {{"--camera-stale", "0"}, "--camera-stale: expected a number in [1, 60000], got '0'"},
      {{"--first-chunk-timeout", "0"}, "--first-chunk-timeout: expected a number in [0.1, 600], got '0'"},
      {{"--duration", "nan"}, "--duration: expected a number in [0, 3600], got 'nan'"},
      {{"--seed", "1.5"}, "--seed: expected an integer"},
      {{"--rt-priority", "100"}, "--rt-priority: expected an integer in [0, 99], got '100'"},
      {{"--cpu", "-1"}, "--cpu: expected an integer"},
      {{"--execute-steps", "0"}, "--execute-steps: expected an integer in [1, 4096], got '0'"},
      {{"--max-step-scale", "2"}, "--max-step-scale: expected a number in [0.01, 1], got '2'"},
  };
  for (const Case& c : cases) {
    std::vector<std::string> args{LEWAM_RUN_PATH};
    args.insert(args.end(), c.args.begin(), c.args.end());
    int fds[2];
    ASSERT_EQ(pipe(fds), 0);
    const pid_t pid = fork();
    if (pid == 0) {
      dup2(fds[1], 2);
      close(fds[0]);
      close(fds[1]);
      std::vector<char*> argv;
      for (const auto& a : args) argv.push_back(const_cast<char*>(a.c_str()));
      argv.push_back(nullptr);
      execv(argv[0], argv.data());
      _exit(127);
    }
    close(fds[1]);
    const std::string err = read_all(fds[0]);
    int status = 0;
    ASSERT_EQ(waitpid(pid, &status, 0), pid);
    std::string joined;
    for (const auto& a : c.args) joined += a + " ";
    EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 2) << joined << "-> status " << status << ": " << err;
    EXPECT_NE(err.find(c.want), std::string::npos) << joined << "-> " << err;
  }
}
