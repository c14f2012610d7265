// The allocation counter (alloc_counter.h) sees what the "allocates nothing" tests rely on: every operator new form,
// on this thread or on all threads, the malloc family where counts_malloc(), and nothing outside a window.
#include <gtest/gtest.h>

#include <cerrno>
#include <cstdlib>
#include <new>
#include <thread>

#include "alloc_counter.h"

namespace alloc = lewam::test::alloc;

namespace {

struct alignas(64) Wide {
  float v[16];
};

// Volatile sinks keep the compiler from eliding the new/delete pairs.
int* volatile g_int = nullptr;
Wide* volatile g_wide = nullptr;
void* volatile g_raw = nullptr;

void allocate_on_another_thread(int n, bool mark_thread) {
  std::thread t([&] {
    if (mark_thread) alloc::count_this_thread(true);
    for (int i = 0; i < n; ++i) {
      g_int = new int(i);
      delete g_int;
    }
  });
  t.join();
}

TEST(AllocCounter, CountsEveryOperatorNewFormOnThisThread) {
  alloc::Window w;
  g_int = new int(1);
  delete g_int;
  g_int = new int[4];
  delete[] g_int;
  g_int = new (std::nothrow) int(2);
  delete g_int;
  g_wide = new Wide();  // aligned new (alignas 64 > __STDCPP_DEFAULT_NEW_ALIGNMENT__)
  EXPECT_EQ(reinterpret_cast<uintptr_t>(g_wide) % 64, 0u);
  delete g_wide;
  g_wide = new Wide[2];
  delete[] g_wide;
  EXPECT_EQ(w.count(), 5u);
}

TEST(AllocCounter, NothingOutsideTheWindow) {
  uint64_t inside = 0;
  {
    alloc::Window w;
    g_int = new int(1);
    delete g_int;
    inside = w.count();
  }
  const uint64_t total_before = alloc::total();
  g_int = new int(2);
  delete g_int;
  const uint64_t total_after = alloc::total(), counted_after = alloc::counted();
  EXPECT_EQ(inside, 1u);
  EXPECT_EQ(counted_after, 1u) << "the allocation after the window was counted";
  EXPECT_EQ(total_after, total_before + 1) << "total() counts every allocation";
}

TEST(AllocCounter, ThisThreadScopeIgnoresOtherThreads) {
  // Starting a thread allocates on this thread (its state; the first one in a process more); the thread's own
  // allocations must not add to that.
  allocate_on_another_thread(0, false);
  uint64_t idle = 0, busy = 0;
  {
    alloc::Window w;
    allocate_on_another_thread(0, false);
    idle = w.count();
  }
  {
    alloc::Window w;
    allocate_on_another_thread(5, false);
    busy = w.count();
  }
  EXPECT_EQ(busy, idle) << "another thread's allocations counted in a this-thread window";
}

TEST(AllocCounter, AllThreadsScopeCountsOtherThreads) {
  std::thread warm([] {});  // thread start-up allocations happen before the window
  warm.join();
  alloc::Window w(alloc::Scope::all_threads);
  allocate_on_another_thread(3, false);
  w.stop();
  // The std::thread itself allocates its state (at least one allocation) besides the three ints.
  EXPECT_GE(w.count(), 3u);
  const uint64_t after_stop = alloc::counted();
  allocate_on_another_thread(2, false);
  EXPECT_EQ(alloc::counted(), after_stop) << "counted after stop()";
}

TEST(AllocCounter, AThreadCanMarkItself) {
  alloc::reset();
  allocate_on_another_thread(4, true);  // the thread turns counting on for itself, then allocates 4 times
  EXPECT_EQ(alloc::counted(), 4u);
}

TEST(AllocCounter, MallocFamilyWhereSupported) {
  if (!alloc::counts_malloc()) GTEST_SKIP() << "malloc is not replaced in this build (sanitizer or not glibc)";
  alloc::Window w;
  g_raw = std::malloc(16);
  g_raw = std::realloc(g_raw, 64);
  std::free(g_raw);
  g_raw = std::calloc(4, 4);
  std::free(g_raw);
  g_raw = std::aligned_alloc(64, 128);
  std::free(g_raw);
  void* p = nullptr;
  ASSERT_EQ(posix_memalign(&p, 64, 32), 0);
  EXPECT_EQ(reinterpret_cast<uintptr_t>(p) % 64, 0u);
  std::free(p);
  EXPECT_EQ(posix_memalign(&p, 3, 32), EINVAL);  // refused before allocating: not counted
  EXPECT_EQ(w.count(), 5u);
}

TEST(AllocCounter, NewCountSeesOnlyTheOperatorNewForms) {
  alloc::Window w;
  int* volatile a = new int(1);  // volatile: a new/delete pair may otherwise be elided
  int* volatile b = new (std::nothrow) int[4];
  delete a;
  delete[] b;
  void* volatile q = std::malloc(16);  // volatile: the pair cannot be elided
  std::free(q);
  w.stop();  // before the EXPECTs, which may allocate themselves
  EXPECT_EQ(w.new_count(), 2u);
  EXPECT_EQ(w.count(), alloc::counts_malloc() ? 3u : 2u);
}

}  // namespace
