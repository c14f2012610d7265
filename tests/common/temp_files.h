// Test files removed when the test process exits (each discovered test runs in a process of its own, and the models
// tests export once per process would otherwise stay in the temp folder after every run).
#pragma once

#include <unistd.h>

#include <cstdio>
#include <string>
#include <vector>

namespace lewam::test {

inline void remove_at_exit(const std::string& path) {
  // Only the process that registered a file removes it: a forked child (a death test, a failed exec) that exits
  // through exit() runs this destructor too.
  struct Registry {
    pid_t owner = ::getpid();
    std::vector<std::string> paths;
    ~Registry() {
      if (::getpid() != owner) return;
      for (const std::string& p : paths) std::remove(p.c_str());
    }
  };
  static Registry registry;
  registry.paths.push_back(path);
}

}  // namespace lewam::test
