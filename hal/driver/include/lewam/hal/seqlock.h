// Single-writer, two-slot seqlock for a small trivially copyable snapshot. The payload is stored as relaxed atomic
// 64-bit words so concurrent readers are free of data races in the C++ model (and under TSan).
//
// The writer fills the slot that is not published, then publishes it. A reader copies the published slot and checks
// that slot's own sequence, so a writer that is preempted in the middle of a store (a receive thread losing its core
// to the inference threads) never makes a reader wait or fail: the published slot is not the one being written. A
// reader retries only when the writer completes a store and starts the next one into the slot it is copying, which
// needs the reader itself to stall for a whole publication period.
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
  Seqlock() {
    uint64_t buf[kWords] = {};
    const T zero{};
    std::memcpy(buf, &zero, sizeof(T));
    for (Slot& sl : slots_)
      for (size_t i = 0; i < kWords; ++i) sl.words[i].store(buf[i], std::memory_order_relaxed);
  }

  // Only one thread may call store() (or stage() and publish()).
  void store(const T& v) noexcept {
    stage(v);
    publish();
  }

  // The two halves of store(), public so a test can hold a write half-done: stage() fills the unpublished slot,
  // publish() makes it the one readers copy. Between the two, readers still get the previous value.
  void stage(const T& v) noexcept {
    uint64_t buf[kWords] = {};
    std::memcpy(buf, &v, sizeof(T));
    Slot& sl = slots_[(published_.load(std::memory_order_relaxed) + 1) & 1];
    const uint64_t s = sl.seq.load(std::memory_order_relaxed);
    sl.seq.store(s + 1, std::memory_order_relaxed);
    // Release on each word keeps the odd sequence store ordered before it (no fences: TSan does not model them).
    for (size_t i = 0; i < kWords; ++i) sl.words[i].store(buf[i], std::memory_order_release);
    sl.seq.store(s + 2, std::memory_order_release);
  }
  void publish() noexcept { published_.fetch_add(1, std::memory_order_release); }

  // Returns false only when max_tries consecutive copies were overtaken by two stores of the writer.
  bool load(T& out, int max_tries = 1000) const noexcept {
    for (int t = 0; t < max_tries; ++t) {
      const Slot& sl = slots_[published_.load(std::memory_order_acquire) & 1];
      const uint64_t s1 = sl.seq.load(std::memory_order_acquire);
      if (s1 & 1) continue;
      uint64_t buf[kWords];
      for (size_t i = 0; i < kWords; ++i) buf[i] = sl.words[i].load(std::memory_order_acquire);
      if (sl.seq.load(std::memory_order_relaxed) == s1) {
        std::memcpy(&out, buf, sizeof(T));
        return true;
      }
    }
    return false;
  }

  // Number of completed publications.
  uint64_t version() const noexcept { return published_.load(std::memory_order_acquire); }

 private:
  struct Slot {
    std::atomic<uint64_t> seq{0};
    std::array<std::atomic<uint64_t>, kWords> words{};
  };
  std::atomic<uint64_t> published_{0};
  std::array<Slot, 2> slots_{};
};

}  // namespace lewam::hal
