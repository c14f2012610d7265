// The replacement allocation functions of alloc_counter.h. They forward to glibc's own allocator entry points
// (__libc_malloc, ...) when the malloc family is replaced too, so an operator new is counted once, not twice.
// The replacement operators forward to malloc/free by design.
#pragma GCC diagnostic ignored "-Wmismatched-new-delete"

#include "alloc_counter.h"

#include <atomic>
#include <cerrno>
#include <cstddef>
#include <cstdlib>
#include <new>

#if !defined(__SANITIZE_ADDRESS__) && !defined(__SANITIZE_THREAD__) && defined(__GLIBC__)
#define LEWAM_ALLOC_COUNTS_MALLOC 1
extern "C" {
void* __libc_malloc(size_t);
void* __libc_calloc(size_t, size_t);
void* __libc_realloc(void*, size_t);
void* __libc_memalign(size_t, size_t);
}
#endif

namespace {

std::atomic<uint64_t> g_total{0};
std::atomic<uint64_t> g_counted{0};
std::atomic<uint64_t> g_counted_new{0};  // the operator new forms among g_counted
std::atomic<bool> g_all_threads{false};
thread_local bool t_counting = false;

inline void note(bool operator_new = false) noexcept {
  g_total.fetch_add(1, std::memory_order_relaxed);
  if (t_counting || g_all_threads.load(std::memory_order_relaxed)) {
    g_counted.fetch_add(1, std::memory_order_relaxed);
    if (operator_new) g_counted_new.fetch_add(1, std::memory_order_relaxed);
  }
}

inline void* raw_malloc(size_t n) noexcept {
#if defined(LEWAM_ALLOC_COUNTS_MALLOC)
  return __libc_malloc(n);
#else
  return std::malloc(n);
#endif
}

inline void* raw_aligned(size_t alignment, size_t n) noexcept {
  if (alignment < sizeof(void*)) alignment = sizeof(void*);
#if defined(LEWAM_ALLOC_COUNTS_MALLOC)
  return __libc_memalign(alignment, n);
#else
  void* p = nullptr;
  return posix_memalign(&p, alignment, n) == 0 ? p : nullptr;
#endif
}

void* counted_new(size_t n) {
  note(true);
  if (void* p = raw_malloc(n ? n : 1)) return p;
  throw std::bad_alloc();
}

void* counted_new_aligned(size_t n, std::align_val_t a) {
  note(true);
  if (void* p = raw_aligned(static_cast<size_t>(a), n ? n : 1)) return p;
  throw std::bad_alloc();
}

}  // namespace

namespace lewam::test::alloc {

uint64_t total() noexcept { return g_total.load(std::memory_order_relaxed); }
uint64_t counted() noexcept { return g_counted.load(std::memory_order_relaxed); }
uint64_t counted_new() noexcept { return g_counted_new.load(std::memory_order_relaxed); }
void reset() noexcept {
  g_counted.store(0, std::memory_order_relaxed);
  g_counted_new.store(0, std::memory_order_relaxed);
}
void count_this_thread(bool on) noexcept { t_counting = on; }
void count_all_threads(bool on) noexcept { g_all_threads.store(on, std::memory_order_relaxed); }
bool counts_malloc() noexcept {
#if defined(LEWAM_ALLOC_COUNTS_MALLOC)
  return true;
#else
  return false;
#endif
}

Window::Window(Scope scope) noexcept : scope_(scope) {
  reset();
  if (scope_ == Scope::all_threads) count_all_threads(true);
  else count_this_thread(true);
}

Window::~Window() { stop(); }

void Window::stop() noexcept {
  if (!active_) return;
  active_ = false;
  if (scope_ == Scope::all_threads) count_all_threads(false);
  else count_this_thread(false);
}

}  // namespace lewam::test::alloc

// ---- the replaced global allocation functions ----
void* operator new(size_t n) { return counted_new(n); }
void* operator new[](size_t n) { return counted_new(n); }
void* operator new(size_t n, const std::nothrow_t&) noexcept {
  note(true);
  return raw_malloc(n ? n : 1);
}
void* operator new[](size_t n, const std::nothrow_t&) noexcept {
  note(true);
  return raw_malloc(n ? n : 1);
}
void* operator new(size_t n, std::align_val_t a) { return counted_new_aligned(n, a); }
void* operator new[](size_t n, std::align_val_t a) { return counted_new_aligned(n, a); }
void* operator new(size_t n, std::align_val_t a, const std::nothrow_t&) noexcept {
  note(true);
  return raw_aligned(static_cast<size_t>(a), n ? n : 1);
}
void* operator new[](size_t n, std::align_val_t a, const std::nothrow_t&) noexcept {
  note(true);
  return raw_aligned(static_cast<size_t>(a), n ? n : 1);
}
void operator delete(void* p) noexcept { std::free(p); }
void operator delete[](void* p) noexcept { std::free(p); }
void operator delete(void* p, size_t) noexcept { std::free(p); }
void operator delete[](void* p, size_t) noexcept { std::free(p); }
void operator delete(void* p, const std::nothrow_t&) noexcept { std::free(p); }
void operator delete[](void* p, const std::nothrow_t&) noexcept { std::free(p); }
void operator delete(void* p, std::align_val_t) noexcept { std::free(p); }
void operator delete[](void* p, std::align_val_t) noexcept { std::free(p); }
void operator delete(void* p, size_t, std::align_val_t) noexcept { std::free(p); }
void operator delete[](void* p, size_t, std::align_val_t) noexcept { std::free(p); }
void operator delete(void* p, std::align_val_t, const std::nothrow_t&) noexcept { std::free(p); }
void operator delete[](void* p, std::align_val_t, const std::nothrow_t&) noexcept { std::free(p); }

#if defined(LEWAM_ALLOC_COUNTS_MALLOC)
extern "C" {
void* malloc(size_t n) {
  note();
  return __libc_malloc(n);
}
void* calloc(size_t count, size_t size) {
  note();
  return __libc_calloc(count, size);
}
void* realloc(void* p, size_t n) {
  note();
  return __libc_realloc(p, n);
}
void* aligned_alloc(size_t alignment, size_t n) {
  note();
  return __libc_memalign(alignment, n);
}
void* memalign(size_t alignment, size_t n) {
  note();
  return __libc_memalign(alignment, n);
}
int posix_memalign(void** out, size_t alignment, size_t n) {
  if (alignment < sizeof(void*) || (alignment & (alignment - 1)) != 0) return EINVAL;
  note();
  void* p = __libc_memalign(alignment, n);
  if (!p) return ENOMEM;
  *out = p;
  return 0;
}
}
#endif
