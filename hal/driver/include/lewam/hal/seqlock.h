// Single-writer seqlock for a small trivially copyable snapshot. The payload is stored as relaxed atomic 64-bit words
// so concurrent readers are free of data races in the C++ model (and under TSan); readers retry while a write is in
// progress and never block the writer. read() is wait-free for the writer, lock-free for readers (bounded retries).
#pragma once

#include <array>
#include <atomic>
#include <cstdint>
#include <cstring>
#include <type_traits>

namespace lewam::hal {

template <class T>
class Seqlock {
  static_assert(std::is_trivially_copyable_v<T>, "Seqlock payload must be trivially copyable");
  static constexpr size_t kWords = (sizeof(T) + 7) / 8;

 public:
  Seqlock() { store(T{}); seq_.store(0, std::memory_order_relaxed); }

  // Only one thread may call store().
  void store(const T& v) noexcept {
    uint64_t buf[kWords] = {};
    std::memcpy(buf, &v, sizeof(T));
    const uint64_t s = seq_.load(std::memory_order_relaxed);
    seq_.store(s + 1, std::memory_order_relaxed);
    // Release on each word keeps the odd sequence store ordered before it (no fences: TSan does not model them).
    for (size_t i = 0; i < kWords; ++i) words_[i].store(buf[i], std::memory_order_release);
    seq_.store(s + 2, std::memory_order_release);
  }

  // Returns false only when max_tries consecutive attempts overlapped a write (practically never: a write takes
  // tens of nanoseconds).
  bool load(T& out, int max_tries = 1000) const noexcept {
    for (int t = 0; t < max_tries; ++t) {
      const uint64_t s1 = seq_.load(std::memory_order_acquire);
      if (s1 & 1) continue;
      uint64_t buf[kWords];
      for (size_t i = 0; i < kWords; ++i) buf[i] = words_[i].load(std::memory_order_acquire);
      if (seq_.load(std::memory_order_relaxed) == s1) {
        std::memcpy(&out, buf, sizeof(T));
        return true;
      }
    }
    return false;
  }

  uint64_t version() const noexcept { return seq_.load(std::memory_order_acquire) / 2; }

 private:
  std::atomic<uint64_t> seq_{0};
  std::array<std::atomic<uint64_t>, kWords> words_{};
};

}  // namespace lewam::hal
