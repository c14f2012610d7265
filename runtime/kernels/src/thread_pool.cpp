#include "lewam/kernels/thread_pool.h"

#if defined(__linux__)
#include <pthread.h>
#include <sched.h>
#endif

namespace lewam::kernels {

namespace {
inline void cpu_relax() {
#if defined(__x86_64__)
  __builtin_ia32_pause();
#elif defined(__aarch64__)
  asm volatile("yield" ::: "memory");
#endif
}
constexpr int kSpinIterations = 4000;  // about 100 µs of pause (Zen: ~65 cycles each) before a worker sleeps
}  // namespace

ThreadPool::ThreadPool(int threads, int first_cpu) : threads_(threads < 1 ? 1 : threads) {
  workers_.reserve(static_cast<size_t>(threads_ - 1));
  for (int t = 1; t < threads_; ++t) {
    workers_.emplace_back([this, t] { worker(t); });
#if defined(__linux__)
    if (first_cpu >= 0) {
      cpu_set_t set;
      CPU_ZERO(&set);
      CPU_SET(first_cpu + t, &set);
      if (pthread_setaffinity_np(workers_.back().native_handle(), sizeof(set), &set) != 0) pinned_ok_ = false;
    }
#else
    if (first_cpu >= 0) pinned_ok_ = false;
#endif
  }
}

ThreadPool::~ThreadPool() {
  stop_.store(true, std::memory_order_seq_cst);
  generation_.fetch_add(1, std::memory_order_seq_cst);
  generation_.notify_all();
  for (auto& w : workers_) w.join();
}

void ThreadPool::work_chunks(int worker) {
  for (;;) {
    const int c = next_chunk_.fetch_add(1, std::memory_order_acq_rel);
    if (c >= chunks_) return;
    fn_(ctx_, worker, c, chunks_);
    done_chunks_.fetch_add(1, std::memory_order_acq_rel);
  }
}

void ThreadPool::dispatch(Fn fn, void* ctx, int chunks) {
  if (threads_ == 1) {
    for (int c = 0; c < chunks; ++c) fn(ctx, 0, c, chunks);
    return;
  }
  fn_ = fn;
  ctx_ = ctx;
  chunks_ = chunks;
  next_chunk_.store(0, std::memory_order_relaxed);
  done_chunks_.store(0, std::memory_order_relaxed);
  uint32_t g = generation_.load(std::memory_order_relaxed) + 1;
  if (g == 0) g = 1;  // 0 means "closed"
  open_.store(g, std::memory_order_seq_cst);
  generation_.store(g, std::memory_order_seq_cst);
  if (sleepers_.load(std::memory_order_seq_cst) > 0) generation_.notify_all();
  work_chunks(0);
  int spins = 0;
  while (done_chunks_.load(std::memory_order_acquire) != chunks) {
    cpu_relax();
    if (++spins > kSpinIterations) std::this_thread::yield();
  }
  // Close the job; a worker that joined before the close has to leave before fn_/ctx_ may change.
  open_.store(0, std::memory_order_seq_cst);
  while (active_.load(std::memory_order_seq_cst) != 0) cpu_relax();
}

void ThreadPool::worker(int tid) {
  uint32_t seen = 0;  // the generation at construction; a job dispatched before this thread starts is not missed
  for (;;) {
    int spins = 0;
    uint32_t g;
    while ((g = generation_.load(std::memory_order_seq_cst)) == seen) {
      if (++spins < kSpinIterations) {
        cpu_relax();
        continue;
      }
      sleepers_.fetch_add(1, std::memory_order_seq_cst);
      // Re-check after announcing ourselves so a dispatch between the load and the wait is not missed.
      if (generation_.load(std::memory_order_seq_cst) == seen) generation_.wait(seen, std::memory_order_seq_cst);
      sleepers_.fetch_sub(1, std::memory_order_seq_cst);
      spins = 0;
    }
    seen = g;
    if (stop_.load(std::memory_order_seq_cst)) return;
    active_.fetch_add(1, std::memory_order_seq_cst);
    if (open_.load(std::memory_order_seq_cst) == g) work_chunks(tid);
    active_.fetch_sub(1, std::memory_order_seq_cst);
  }
}

}  // namespace lewam::kernels
