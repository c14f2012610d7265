// Test files removed when the test process exits (each discovered test runs in a process of its own, and the models
// tests export once per process would otherwise stay in the temp folder after every run).
#pragma once

#include <cstdio>
#include <string>
#include <vector>

namespace lewam::test {

inline void remove_at_exit(const std::string& path) {
  struct Registry {
    std::vector<std::string> paths;
    ~Registry() {
      for (const std::string& p : paths) std::remove(p.c_str());
    }
  };
  static Registry registry;
  registry.paths.push_back(path);
}

}  // namespace lewam::test
