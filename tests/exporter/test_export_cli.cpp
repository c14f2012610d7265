// lewam-export as a program: strict numbers (exit 2 naming the range), and a signal during an export deletes the
// unfinished temporary (a killed export once left PATH.tmp behind) and leaves an existing model untouched.
#include <fcntl.h>
#include <gtest/gtest.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "cli_run.h"

namespace fs = std::filesystem;

namespace {

struct Dir {
  fs::path p = fs::path(::testing::TempDir()) / ("lewam_export_cli_" + std::to_string(::getpid()));
  Dir() { fs::create_directories(p); }
  ~Dir() { fs::remove_all(p); }
};

using CliRun = lewam::test::CliResult;

CliRun run(const Dir& d, const std::string& args) {
  return lewam::test::run_cli(LEWAM_EXPORT_EXE, args, (d.p / "stderr.txt").string());
}

std::vector<std::string> temporaries(const fs::path& dir) {
  std::vector<std::string> r;
  for (const auto& e : fs::directory_iterator(dir))
    if (e.path().filename().string().find(".tmp") != std::string::npos) r.push_back(e.path().filename().string());
  return r;
}

}  // namespace

TEST(ExportCli, NumbersAreParsedStrictly) {
  Dir d;
  const std::string out = " -o " + (d.p / "x.lwm").string();
  struct Case {
    const char* args;
    const char* want;
  };
  const Case cases[] = {
      {"--synthetic tiny --steps 2.7", "--steps: expected an integer in [1, 10000], got '2.7'"},
      {"--synthetic tiny --steps 0", "in [1, 10000], got '0'"},
      {"--synthetic tiny --steps 4294967297", "got '4294967297'"},
      {"--synthetic tiny --steps ''", "got ''"},
      {"--synthetic tiny --shift nan", "--shift: expected a number in [0.000001, 1000000], got 'nan'"},
      {"--synthetic tiny --shift inf", "got 'inf'"},
      {"--synthetic tiny --shift 0", "got '0'"},
      {"--synthetic tiny --shift 1x", "got '1x'"},
      {"--synthetic tiny --seed -1", "--seed: expected an integer in [0, 9223372036854775807], got '-1'"},
      {"--synthetic tiny --execute-steps 1e3", "--execute-steps: expected an integer in [1, 1000000], got '1e3'"},
  };
  for (const Case& c : cases) {
    const CliRun r = run(d, std::string(c.args) + out);
    EXPECT_EQ(r.code, 2) << c.args << ": " << r.err;
    EXPECT_NE(r.err.find(c.want), std::string::npos) << c.args << ": " << r.err;
  }
  EXPECT_FALSE(fs::exists(d.p / "x.lwm"));
}

// SIGINT and SIGTERM in the middle of a (long, full-size synthetic) export: the temporary is deleted, the previous
// model at -o is unchanged, and the process still dies of the signal.
TEST(ExportCli, SignalDuringExportRemovesTheTemporary) {
  Dir d;
  const fs::path out = d.p / "m.lwm";
  for (int sig : {SIGINT, SIGTERM}) {
    { std::ofstream(out) << "previous model"; }
    const pid_t pid = ::fork();
    ASSERT_GE(pid, 0);
    if (pid == 0) {
      const int devnull = ::open("/dev/null", O_WRONLY);
      ::dup2(devnull, 2);
      ::execl(LEWAM_EXPORT_EXE, LEWAM_EXPORT_EXE, "--synthetic", "full", "--dtype", "bf16", "--quiet", "-o",
              out.c_str(), static_cast<char*>(nullptr));
      ::_exit(127);
    }
    // Wait until the temporary exists and has grown past its first tensors.
    const auto t0 = std::chrono::steady_clock::now();
    bool seen = false;
    while (std::chrono::steady_clock::now() - t0 < std::chrono::seconds(60)) {
      const auto t = temporaries(d.p);
      std::error_code ec;
      if (!t.empty() && fs::file_size(d.p / t[0], ec) > (1u << 20) && !ec) {
        seen = true;
        break;
      }
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    }
    ::kill(pid, sig);
    int st = 0;
    ASSERT_EQ(::waitpid(pid, &st, 0), pid);
    ASSERT_TRUE(seen) << "no temporary appeared";
    EXPECT_TRUE(WIFSIGNALED(st) && WTERMSIG(st) == sig) << "status " << st;
    EXPECT_TRUE(temporaries(d.p).empty()) << temporaries(d.p)[0];
    std::ifstream f(out);
    std::string s;
    std::getline(f, s);
    EXPECT_EQ(s, "previous model");
  }
}
