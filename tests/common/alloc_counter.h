// Allocation counter for the tests' "allocates nothing" checks (library lewam_test_alloc_counter). Linking it
// replaces every form of the global operator new / new[] (plain, nothrow, aligned) and, on glibc without a sanitizer,
// malloc, calloc, realloc, aligned_alloc, memalign and posix_memalign, with versions that count each call before they
// allocate. Every allocation of the process is counted in total(); the ones made while counting applies (the calling
// thread with count_this_thread(true), or every thread with count_all_threads(true)) are counted in counted().
//
//   lewam::test::alloc::Window w;                                        // counts this thread from here ...
//   run_hot_path();
//   EXPECT_EQ(w.count(), 0u);                                            // ... to here
//   lewam::test::alloc::Window all(lewam::test::alloc::Scope::all_threads);  // every thread (worker pools)
//   // from a thread the test does not own (a hook it runs):  lewam::test::alloc::count_this_thread(true);
//
// The sanitizers bring their own allocator: under them only operator new is replaced (counts_malloc() is false), and
// tests that need exact counts are better not built there at all.
#pragma once

#include <cstdint>

namespace lewam::test::alloc {

enum class Scope { this_thread, all_threads };

uint64_t total() noexcept;    // every allocation since the program started
uint64_t counted() noexcept;  // allocations made while counting applied, since the last reset()
uint64_t counted_new() noexcept;  // of those, the operator new forms only (what this program's C++ allocates; a
                                  // C library such as a GL driver allocates with malloc)
void reset() noexcept;        // counted() = 0
void count_this_thread(bool on) noexcept;  // count (or stop counting) the calling thread's allocations
void count_all_threads(bool on) noexcept;  // count (or stop counting) every thread's allocations
bool counts_malloc() noexcept;             // the malloc family is counted too (glibc, no sanitizer)

// reset(), then counts the scope until stop() or destruction; count() = counted() so far.
class Window {
 public:
  explicit Window(Scope scope = Scope::this_thread) noexcept;
  ~Window();
  Window(const Window&) = delete;
  Window& operator=(const Window&) = delete;
  void stop() noexcept;
  uint64_t count() const noexcept { return counted(); }
  uint64_t new_count() const noexcept { return counted_new(); }

 private:
  Scope scope_;
  bool active_ = true;
};

}  // namespace lewam::test::alloc
