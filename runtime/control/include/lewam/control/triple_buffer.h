// Latest-value triple buffer: one writer, one reader, neither ever waits for the other.
// The writer fills write_buffer() and publish()es it; the reader calls update() and, if it returned true, reads the
// newest published value through read_buffer(), which stays untouched by the writer until the next update().
// The three buffers are constructed once (preallocated); nothing allocates afterwards.
#pragma once

#include <atomic>
#include <cstdint>
#include <utility>

namespace lewam::control {

template <class T>
class TripleBuffer {
 public:
  TripleBuffer() = default;
  // init(buffer) is called once for each of the three buffers (e.g. to allocate a frame of the right size).
  template <class Init>
  explicit TripleBuffer(Init&& init) {
    for (auto& b : buf_) init(b);
  }
  TripleBuffer(const TripleBuffer&) = delete;
  TripleBuffer& operator=(const TripleBuffer&) = delete;

  // Writer side.
  T& write_buffer() noexcept { return buf_[back_]; }
  void publish() noexcept {
    back_ = static_cast<uint8_t>(middle_.exchange(static_cast<uint8_t>(back_ | kFresh), std::memory_order_acq_rel) &
                                 kIndex);
    published_.fetch_add(1, std::memory_order_relaxed);
  }

  // Reader side. True when a value newer than the current read_buffer() was taken.
  bool update() noexcept {
    if ((middle_.load(std::memory_order_acquire) & kFresh) == 0) return false;
    front_ = static_cast<uint8_t>(middle_.exchange(front_, std::memory_order_acq_rel) & kIndex);
    return true;
  }
  const T& read_buffer() const noexcept { return buf_[front_]; }
  T& read_buffer_mut() noexcept { return buf_[front_]; }

  uint64_t published() const noexcept { return published_.load(std::memory_order_relaxed); }

  // Buffer access for set-up (before any thread runs).
  T& raw(int i) noexcept { return buf_[i]; }

 private:
  static constexpr uint8_t kIndex = 0x3, kFresh = 0x4;
  T buf_[3]{};
  uint8_t back_ = 1;   // writer-owned
  uint8_t front_ = 0;  // reader-owned
  std::atomic<uint8_t> middle_{2};
  std::atomic<uint64_t> published_{0};
};

}  // namespace lewam::control
