// A fixed pool of worker threads created once (Policy::create) for the hot path.
//
// run(f) splits a job into size() fixed chunks and calls f(chunk, size()) once per chunk; the caller takes part and
// run() returns when every chunk is done: one fork-join (= one barrier) per call. Chunk boundaries are fixed, so
// results never depend on which thread ran a chunk; chunks are claimed from an atomic counter, so a worker that
// the OS has descheduled does not stall the caller (it takes the chunk itself). Per-chunk scratch may be indexed by
// the chunk number. f is passed by reference through a plain function pointer: a call allocates nothing and never
// builds a std::function. Workers spin briefly for the next job and then sleep on a futex-backed atomic wait.
//
// run_chunks(f, n) splits a job into n chunks (n may exceed size(): the threads then balance the load by claiming
// chunks as they finish, which absorbs a core that runs slower or is descheduled) and calls f(worker, chunk, n)
// once per chunk; worker in [0, size()) is the thread running it (0 = the caller), so per-thread scratch is indexed
// by worker, never by chunk.
#pragma once

#include <atomic>
#include <cstddef>
#include <cstdint>
#include <thread>
#include <vector>

namespace lewam::kernels {

class ThreadPool {
 public:
  // threads: total including the caller (>= 1). first_cpu >= 0 pins worker i (i >= 1) to CPU first_cpu + i.
  explicit ThreadPool(int threads, int first_cpu = -1);
  ~ThreadPool();
  ThreadPool(const ThreadPool&) = delete;
  ThreadPool& operator=(const ThreadPool&) = delete;

  int size() const { return threads_; }
  // True when every requested pinning succeeded (or none was requested).
  bool pinned() const { return pinned_ok_.load(); }

  template <class F>
  void run(F& f) {
    dispatch(&trampoline<F>, &f, threads_);
  }
  template <class F>
  void run_chunks(F& f, int chunks) {
    if (chunks > 0) dispatch(&trampoline_chunks<F>, &f, chunks);
  }

  // Contiguous static share [begin, end) of n items for chunk `tid` of `nthreads`, in units of `grain` items.
  static void split(size_t n, int tid, int nthreads, size_t grain, size_t& begin, size_t& end) {
    const size_t units = (n + grain - 1) / grain;
    const size_t per = units / static_cast<size_t>(nthreads), extra = units % static_cast<size_t>(nthreads);
    const size_t t = static_cast<size_t>(tid);
    const size_t ub = t * per + (t < extra ? t : extra);
    const size_t ue = ub + per + (t < extra ? 1 : 0);
    begin = ub * grain < n ? ub * grain : n;
    end = ue * grain < n ? ue * grain : n;
  }

 private:
  using Fn = void (*)(void* ctx, int worker, int chunk, int chunks);
  template <class F>
  static void trampoline(void* ctx, int, int chunk, int chunks) {
    (*static_cast<F*>(ctx))(chunk, chunks);
  }
  template <class F>
  static void trampoline_chunks(void* ctx, int worker, int chunk, int chunks) {
    (*static_cast<F*>(ctx))(worker, chunk, chunks);
  }
  void dispatch(Fn fn, void* ctx, int chunks);
  void worker(int tid);
  void work_chunks(int worker);

  int threads_ = 1;
  std::vector<std::thread> workers_;
  std::atomic<uint32_t> generation_{0};  // bumped per job; workers wait on it
  std::atomic<uint32_t> open_{0};        // generation currently accepting workers (0 = closed)
  std::atomic<int> next_chunk_{0};
  std::atomic<int> done_chunks_{0};
  int chunks_ = 1;                       // chunks of the current job
  std::atomic<int> active_{0};           // workers inside a job
  std::atomic<int> sleepers_{0};
  std::atomic<bool> stop_{false};
  std::atomic<bool> pinned_ok_{true};
  Fn fn_ = nullptr;
  void* ctx_ = nullptr;
};

}  // namespace lewam::kernels
