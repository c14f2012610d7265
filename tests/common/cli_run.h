// Runs one of the project's command-line programs for a test: `exe args` through the shell (args are shell words,
// quoted by the caller), stdout discarded, stderr captured through a file. Header-only; no library to link.
#pragma once

#include <sys/wait.h>

#include <cstdlib>
#include <fstream>
#include <sstream>
#include <string>

namespace lewam::test {

struct CliResult {
  int code = -1;    // exit status, or -1 when the program did not exit normally (a signal)
  std::string err;  // everything it wrote to stderr
};

// stderr_path: a file the test may overwrite (in its temporary directory).
inline CliResult run_cli(const std::string& exe, const std::string& args, const std::string& stderr_path) {
  const std::string cmd = exe + " " + args + " > /dev/null 2> " + stderr_path;
  const int st = std::system(cmd.c_str());
  CliResult r;
  r.code = WIFEXITED(st) ? WEXITSTATUS(st) : -1;
  std::ifstream f(stderr_path);
  std::stringstream ss;
  ss << f.rdbuf();
  r.err = ss.str();
  return r;
}

}  // namespace lewam::test
