// Test files and folders removed when the test process exits (each discovered test runs in a process of its own, and the models
// tests export once per process would otherwise stay in the temp folder after every run).
#pragma once

#include <unistd.h>

#include <cstdio>
#include <filesystem>
#include <string>
#include <system_error>
#include <utility>
#include <vector>

namespace lewam::test {

// A file, or with tree = true a folder and everything in it (std::filesystem::remove_all; errors are ignored).
inline void remove_at_exit(const std::string& path, bool tree = false) {
  // Only the process that registered a path removes it: a forked child (a death test, a failed exec) that exits
  // through exit() runs this destructor too.
  struct Registry {
    pid_t owner = ::getpid();
    std::vector<std::pair<std::string, bool>> paths;
    ~Registry() {
      if (::getpid() != owner) return;
      for (const auto& [p, t] : paths) {
        std::error_code ec;
        if (t)
          std::filesystem::remove_all(p, ec);
        else
          std::remove(p.c_str());
      }
    }
  };
  static Registry registry;
  registry.paths.emplace_back(path, tree);
}

}  // namespace lewam::test
