// lewam-kernel-bench: Google Benchmark micro-benchmarks of the kernels at the model's shapes (single thread).
//   lewam-kernel-bench [--isa portable|avx2|avx512f|avx512bf16|neon|neonbf16] [Google Benchmark flags]
// At start it probes the single-thread peak of the active path's multiply-add instruction (f32 FMA, and the bf16
// instruction) and the streaming read bandwidth; each GEMM reports "% peak" against the probe for its weight type.
// BM_Gemm reuses one weight matrix, so its weights sit in cache; BM_GemmCold cycles through copies totalling 256 MB,
// so every call streams its weights from DRAM as in the full model (2 GB), on 1 or 2 threads of a ThreadPool split
// over column panels as the CPU backend splits a linear, against the probed peak of that many threads. BM_GemmI8 and
// BM_GemmI8Cold do the same for int8 weights (W8A8) against the int8 dot-product peak.
#include <benchmark/benchmark.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <random>
#include <string>
#include <vector>

#include "lewam/kernels/kernels.h"
#include "lewam/kernels/pack.h"
#include "lewam/kernels/probe.h"
#include "lewam/kernels/thread_pool.h"

namespace lk = lewam::kernels;

namespace {
double g_peak_f32 = 0, g_peak_bf16 = 0;  // GFLOP/s, one thread, probed in main()
double g_peak_i8 = 0;                     // GOP/s of the int8 path's dot product, one thread, probed in main()
double g_peak_bf16_threads[3] = {};       // bf16 peak on 1 and 2 threads, probed when BM_GemmCold first runs
double g_peak_i8_threads[3] = {};         // int8 peak on 1 and 2 threads, probed when BM_GemmI8Cold first runs

// The label of a GEMM benchmark: the kernel path, and a warning when the GEMM ran faster than the probed peak of
// its instruction (by more than the probes' run-to-run spread), which means the probe reads low and every "% peak"
// and "% of bound" figure with it (a probe with too few accumulator chains measured the latency once).
std::string gemm_label(double flop_per_iter, int64_t iters, double seconds, double peak_gflops) {
  std::string label = lk::isa_name(lk::active_isa());
  const double pct = seconds > 0 && peak_gflops > 0
                         ? flop_per_iter * static_cast<double>(iters) / seconds * 1e-9 * 100.0 / peak_gflops
                         : 0;
  if (pct > 103.0) label += " WARNING: above the probed peak, the probe reads low";
  return label;
}

std::vector<float> randn(size_t n, uint32_t seed) {
  std::mt19937 g(seed);
  std::normal_distribution<float> d(0.f, 1.f);
  std::vector<float> v(n);
  for (auto& x : v) x = d(g);
  return v;
}

// A GEMM benchmark's rate counter (`unit`: GFLOP/s or GOP/s, 2 per multiply-add) and its % of `peak` (omitted at 0).
void rate_counters(benchmark::State& st, const char* unit, double ops, double peak) {
  st.counters[unit] = benchmark::Counter(ops, benchmark::Counter::kIsIterationInvariantRate, benchmark::Counter::kIs1000);
  if (peak > 0)
    st.counters["% peak"] =
        benchmark::Counter(ops * 100.0 / (peak * 1e9), benchmark::Counter::kIsIterationInvariantRate);
}

// The label of an int8 GEMM benchmark: its int8 path, and the probe warning of gemm_label.
std::string i8_label(double ops, int64_t iters, double seconds, double peak) {
  const bool above = peak > 0 && seconds > 0 && ops * static_cast<double>(iters) / seconds * 1e-9 > 1.03 * peak;
  return std::string(lk::i8_path_name()) + (above ? " WARNING: above the probed peak, the probe reads low" : "");
}

void BM_Gemm(benchmark::State& st) {
  const size_t m = static_cast<size_t>(st.range(0)), n = static_cast<size_t>(st.range(1)),
               k = static_cast<size_t>(st.range(2));
  const bool bf16 = st.range(3) != 0;
  const auto w = randn(n * k, 1), x = randn(m * k, 2);
  std::vector<float> pf;
  std::vector<uint16_t> ph;
  const void* data;
  if (bf16) {
    ph.resize(lk::packed_bytes(n, k, 2) / 2);
    lk::pack_panel16_bf16(w.data(), n, k, ph.data());
    data = ph.data();
  } else {
    pf.resize(lk::packed_bytes(n, k, 4) / 4);
    lk::pack_panel16_f32(w.data(), n, k, pf.data());
    data = pf.data();
  }
  const auto p = lk::weight_panels(data, bf16 ? lk::WType::bf16 : lk::WType::f32, n, k);
  const size_t ld16 = (k + 1) / 2 * 2;
  std::vector<uint16_t> x16(m * ld16);
  lk::to_bf16_rows(x.data(), k, k, x16.data(), ld16, 0, m);
  std::vector<float> y(m * n);
  const auto t0 = std::chrono::steady_clock::now();
  for (auto _ : st) {
    lk::gemm(x.data(), k, x16.data(), ld16, m, p, {}, y.data(), n, 0, n);
    benchmark::DoNotOptimize(y.data());
  }
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  st.counters["GFLOP/s"] =
      benchmark::Counter(2.0 * static_cast<double>(m * n * k), benchmark::Counter::kIsIterationInvariantRate,
                         benchmark::Counter::kIs1000);
  const double peak = bf16 ? g_peak_bf16 : g_peak_f32;
  if (peak > 0)
    st.counters["% peak"] = benchmark::Counter(2.0 * static_cast<double>(m * n * k) * 100.0 / (peak * 1e9),
                                               benchmark::Counter::kIsIterationInvariantRate);
  st.SetLabel(gemm_label(2.0 * static_cast<double>(m * n * k), st.iterations(), seconds, peak));
}
BENCHMARK(BM_Gemm)
    ->ArgNames({"M", "N", "K", "bf16"})
    ->Args({256, 1280, 1280, 0})
    ->Args({256, 5120, 1280, 0})
    ->Args({256, 1280, 5120, 0})
    ->Args({32, 1280, 1280, 0})
    ->Args({32, 5120, 1280, 0})
    ->Args({32, 1280, 5120, 0})
    ->Args({256, 1280, 1280, 1})
    ->Args({256, 5120, 1280, 1})
    ->Args({256, 1280, 5120, 1})
    ->Args({32, 5120, 1280, 1})
    ->Args({32, 1280, 5120, 1})
    ->UseRealTime()  // rates against wall time, like the probes
    ->Unit(benchmark::kMillisecond);

// The int8 GEMM (W8A8) on the active ISA's int8 path, warm, one thread: multiply-adds per second as GOP/s (2 per
// multiply-add, like GFLOP/s), and its % of the probed integer dot-product peak.
void BM_GemmI8(benchmark::State& st) {
  const size_t m = static_cast<size_t>(st.range(0)), n = static_cast<size_t>(st.range(1)),
               k = static_cast<size_t>(st.range(2));
  const auto w = randn(n * k, 1), x = randn(m * k, 2);
  std::vector<int8_t> q(lk::packed_bytes(n, k, 1));
  std::vector<float> scale(n);
  std::vector<int32_t> colsum(n);
  lk::quantize_panel16_i8(w.data(), n, k, q.data(), scale.data());
  lk::i8_column_sums(q.data(), n, k, colsum.data());
  auto p = lk::weight_panels(q.data(), lk::WType::i8, n, k);
  p.scale = scale.data();
  p.colsum = colsum.data();
  const size_t ld8 = lk::i8_stride(k);
  std::vector<uint8_t> x8(m * ld8);
  std::vector<float> xs(m);
  lk::quantize_rows(x.data(), k, k, x8.data(), ld8, xs.data(), 0, m);
  std::vector<float> y(m * n);
  const auto t0 = std::chrono::steady_clock::now();
  for (auto _ : st) {
    lk::gemm_i8(x8.data(), ld8, xs.data(), m, p, {}, y.data(), n, 0, n);
    benchmark::DoNotOptimize(y.data());
  }
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const double ops = 2.0 * static_cast<double>(m * n * k);
  rate_counters(st, "GOP/s", ops, g_peak_i8);
  st.SetLabel(i8_label(ops, st.iterations(), seconds, g_peak_i8));
}
BENCHMARK(BM_GemmI8)
    ->ArgNames({"M", "N", "K"})
    ->Args({256, 3840, 1280})
    ->Args({256, 1280, 1280})
    ->Args({256, 5120, 1280})
    ->Args({256, 1280, 5120})
    ->Args({32, 3840, 1280})
    ->Args({32, 5120, 1280})
    ->Args({32, 1280, 5120})
    ->UseRealTime()
    ->Unit(benchmark::kMillisecond);

// The timed loop of the cold GEMM benchmarks: gemm(copy, c0, c1) runs columns [c0, c1) of one GEMM on weight copy
// `copy` (the next one each call), split over a pool of `threads` as the CPU backend splits a linear. Seconds taken.
template <class Gemm>
double cold_loop(benchmark::State& st, int threads, size_t m, size_t n, size_t copies, Gemm gemm) {
  lk::ThreadPool pool(threads);
  const int pieces = static_cast<int>(lk::gemm_pieces(m, (n + 31) / 32, static_cast<size_t>(threads)));
  size_t c = 0;
  const auto t0 = std::chrono::steady_clock::now();
  for (auto _ : st) {
    const size_t copy = c;
    c = (c + 1) % copies;
    auto job = [&](int, int piece, int npieces) {
      size_t c0, c1;
      lk::ThreadPool::split(n, piece, npieces, 32, c0, c1);
      gemm(copy, c0, c1);
    };
    pool.run_chunks(job, pieces);
  }
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
}

void BM_GemmCold(benchmark::State& st) {
  const size_t m = static_cast<size_t>(st.range(0)), n = static_cast<size_t>(st.range(1)),
               k = static_cast<size_t>(st.range(2));
  const int threads = static_cast<int>(st.range(3));
  const size_t bytes = lk::packed_bytes(n, k, 2), copies = ((size_t{256} << 20) + bytes - 1) / bytes;
  std::vector<uint16_t> ph(bytes / 2);
  lk::pack_panel16_bf16(randn(n * k, 1).data(), n, k, ph.data());
  std::vector<std::vector<uint16_t>> w(copies, ph);  // distinct pages: every call misses the caches
  const auto x = randn(m * k, 2);
  const size_t ld16 = (k + 1) / 2 * 2;
  std::vector<uint16_t> x16(m * ld16);
  lk::to_bf16_rows(x.data(), k, k, x16.data(), ld16, 0, m);
  std::vector<float> y(m * n);
  // probed before the pool exists, so that no worker of ours shares the cores with the probe's threads
  if (g_peak_bf16_threads[threads] == 0)
    g_peak_bf16_threads[threads] = lk::probe_peak_gflops(lk::active_isa(), lk::WType::bf16, threads);
  const double seconds = cold_loop(st, threads, m, n, copies, [&](size_t c, size_t c0, size_t c1) {
    const auto p = lk::weight_panels(w[c].data(), lk::WType::bf16, n, k);
    lk::gemm(nullptr, 0, x16.data(), ld16, m, p, {}, y.data(), n, c0, c1);
  });
  benchmark::DoNotOptimize(y.data());
  const double flop = 2.0 * static_cast<double>(m * n * k);
  rate_counters(st, "GFLOP/s", flop, g_peak_bf16_threads[threads]);
  st.SetLabel(gemm_label(flop, st.iterations(), seconds, g_peak_bf16_threads[threads]));
}
// The cold benchmarks' shapes, on 1 and 2 threads: the encoder's and prefill's 256 rows, the Euler step's 32.
void cold_shapes(benchmark::internal::Benchmark* b) {
  b->ArgNames({"M", "N", "K", "threads"})
      ->ArgsProduct({{256, 32}, {3840, 1280, 5120}, {1280}, {1, 2}})  // qkv, attention out, MLP up
      ->ArgsProduct({{256, 32}, {1280}, {5120}, {1, 2}})              // MLP down
      ->UseRealTime()
      ->Unit(benchmark::kMillisecond);
}
BENCHMARK(BM_GemmCold)->Apply(cold_shapes);

// BM_GemmCold for int8 weights (W8A8): copies of the packed int8 matrix totalling 256 MB, so every call streams its
// weights from DRAM as the 1.09 GB int8 model does, on 1 or 2 threads split as the CPU backend splits a linear,
// against the int8 dot-product peak of that many threads. The activations are quantized once, outside the loop.
void BM_GemmI8Cold(benchmark::State& st) {
  const size_t m = static_cast<size_t>(st.range(0)), n = static_cast<size_t>(st.range(1)),
               k = static_cast<size_t>(st.range(2));
  const int threads = static_cast<int>(st.range(3));
  const size_t bytes = lk::packed_bytes(n, k, 1), copies = ((size_t{256} << 20) + bytes - 1) / bytes;
  std::vector<int8_t> q(bytes);
  std::vector<float> scale(n);
  std::vector<int32_t> colsum(n);
  lk::quantize_panel16_i8(randn(n * k, 1).data(), n, k, q.data(), scale.data());
  lk::i8_column_sums(q.data(), n, k, colsum.data());
  std::vector<std::vector<int8_t>> w(copies, q);  // distinct pages: every call misses the caches
  const auto x = randn(m * k, 2);
  const size_t ld8 = lk::i8_stride(k);
  std::vector<uint8_t> x8(m * ld8);
  std::vector<float> xs(m);
  lk::quantize_rows(x.data(), k, k, x8.data(), ld8, xs.data(), 0, m);
  std::vector<float> y(m * n);
  if (g_peak_i8_threads[threads] == 0)  // before the pool exists, as in BM_GemmCold
    g_peak_i8_threads[threads] = lk::probe_peak_gflops(lk::active_isa(), lk::WType::i8, threads);
  const double seconds = cold_loop(st, threads, m, n, copies, [&](size_t c, size_t c0, size_t c1) {
    auto p = lk::weight_panels(w[c].data(), lk::WType::i8, n, k);
    p.scale = scale.data();
    p.colsum = colsum.data();
    lk::gemm_i8(x8.data(), ld8, xs.data(), m, p, {}, y.data(), n, c0, c1);
  });
  benchmark::DoNotOptimize(y.data());
  const double ops = 2.0 * static_cast<double>(m * n * k);
  rate_counters(st, "GOP/s", ops, g_peak_i8_threads[threads]);
  st.SetLabel(i8_label(ops, st.iterations(), seconds, g_peak_i8_threads[threads]));
}
BENCHMARK(BM_GemmI8Cold)->Apply(cold_shapes);

void BM_Attention(benchmark::State& st) {
  const size_t tq = static_cast<size_t>(st.range(0)), tk = static_cast<size_t>(st.range(1)), dh = 80, heads = 16;
  const bool b16 = st.range(2) != 0;
  const lk::WType type = b16 ? lk::WType::bf16 : lk::WType::f32;
  const size_t I = heads * dh;
  const auto q = randn(tq * I, 3), kv = randn(tk * I, 4);
  std::vector<float> kp(lk::k_pack_floats(tk, dh, type)), vp(lk::v_pack_floats(tk, dh, type));
  if (b16) {
    lk::pack_k(kv.data(), I, 0, dh, reinterpret_cast<uint16_t*>(kp.data()), 0, tk);
    lk::pack_v(kv.data(), I, 0, dh, reinterpret_cast<uint16_t*>(vp.data()), tk, 0, tk);
  } else {
    lk::pack_k(kv.data(), I, 0, dh, kp.data(), 0, tk);
    lk::pack_v(kv.data(), I, 0, dh, vp.data(), tk, 0, tk);
  }
  std::vector<float> out(tq * I), scratch(lk::attention_scratch_floats(tk, dh));
  lk::Attention a;
  a.q = q.data();
  a.ldq = I;
  a.dh = dh;
  a.kv_type = type;
  a.kpack = kp.data();
  a.vpack = vp.data();
  a.cap = tk;
  a.tk = tk;
  a.out = out.data();
  a.ldo = I;
  a.scale = 0.1118f;
  for (auto _ : st) {
    for (size_t h = 0; h < heads; ++h) lk::attention(a, 0, 0, tq, scratch.data());
    benchmark::DoNotOptimize(out.data());
  }
  st.counters["GFLOP/s"] = benchmark::Counter(4.0 * static_cast<double>(tq * tk * dh * heads),
                                              benchmark::Counter::kIsIterationInvariantRate, benchmark::Counter::kIs1000);
  st.SetLabel(lk::isa_name(lk::active_isa()));
}
// The encoder's self-attention as the CPU backend runs it: one piece per head on a pool of 1 or 2 threads, K and V
// packed from the [T][3·E] qkv rows into the thread's scratch, then the attention (16 heads of 80; bf16 packs when
// bf16 is set, as on avx512bf16 for a bf16 file).
void BM_SelfAttention(benchmark::State& st) {
  const size_t T = static_cast<size_t>(st.range(0)), dh = 80, heads = 16, E = heads * dh;
  const bool b16 = st.range(1) != 0;
  const int threads = static_cast<int>(st.range(2));
  const lk::WType type = b16 ? lk::WType::bf16 : lk::WType::f32;
  const auto qkv = randn(T * 3 * E, 3);
  struct Scratch {
    std::vector<float> kp, vp, s;
  };
  std::vector<Scratch> ts(static_cast<size_t>(threads));
  for (auto& t : ts) {
    t.kp.resize(lk::k_pack_floats(T, dh, type));
    t.vp.resize(lk::v_pack_floats(T, dh, type));
    t.s.resize(lk::attention_scratch_floats(T, dh));
  }
  std::vector<float> out(T * E);
  lk::ThreadPool pool(threads);
  auto job = [&](int worker, int head, int) {
    Scratch& t = ts[static_cast<size_t>(worker)];
    const size_t h = static_cast<size_t>(head);
    if (b16) {
      lk::pack_k(qkv.data() + E, 3 * E, h, dh, reinterpret_cast<uint16_t*>(t.kp.data()), 0, T);
      lk::pack_v(qkv.data() + 2 * E, 3 * E, h, dh, reinterpret_cast<uint16_t*>(t.vp.data()), T, 0, T);
    } else {
      lk::pack_k(qkv.data() + E, 3 * E, h, dh, t.kp.data(), 0, T);
      lk::pack_v(qkv.data() + 2 * E, 3 * E, h, dh, t.vp.data(), T, 0, T);
    }
    lk::Attention a;
    a.q = qkv.data();
    a.ldq = 3 * E;
    a.dh = dh;
    a.kv_type = type;
    a.kpack = t.kp.data();
    a.vpack = t.vp.data();
    a.cap = T;
    a.tk = T;
    a.out = out.data();
    a.ldo = E;
    a.scale = 0.1118f;
    lk::attention(a, h, 0, T, t.s.data());
  };
  for (auto _ : st) {
    pool.run_chunks(job, static_cast<int>(heads));
    benchmark::DoNotOptimize(out.data());
  }
  st.counters["GFLOP/s"] = benchmark::Counter(4.0 * static_cast<double>(T * T * dh * heads),
                                              benchmark::Counter::kIsIterationInvariantRate, benchmark::Counter::kIs1000);
  st.SetLabel(lk::isa_name(lk::active_isa()));
}
BENCHMARK(BM_SelfAttention)
    ->ArgNames({"T", "bf16", "threads"})
    ->ArgsProduct({{256}, {0, 1}, {1, 2}})
    ->UseRealTime()
    ->Unit(benchmark::kMicrosecond);

// A fork-join of the pool with no work: one run (a chunk per thread, as a GEMM) or 16 chunks claimed as the threads
// finish (as the per-head attention), 2 threads. What a parallel region costs beyond its work.
void BM_ForkJoin(benchmark::State& st) {
  const int chunks = static_cast<int>(st.range(0));
  lk::ThreadPool pool(2);
  std::atomic<int> sink{0};
  auto job = [&](int, int c, int) { if (c < 0) sink.fetch_add(1, std::memory_order_relaxed); };
  for (auto _ : st) pool.run_chunks(job, chunks);
  benchmark::DoNotOptimize(sink.load());
}
BENCHMARK(BM_ForkJoin)->ArgNames({"chunks"})->Arg(2)->Arg(16)->UseRealTime()->Unit(benchmark::kMicrosecond);

BENCHMARK(BM_Attention)
    ->ArgNames({"tq", "tk", "bf16"})
    ->ArgsProduct({{256}, {256}, {0, 1}})
    ->ArgsProduct({{32}, {288}, {0, 1}})
    ->Unit(benchmark::kMicrosecond);

void BM_Gelu(benchmark::State& st) {
  auto x = randn(256 * 5120, 5);
  for (auto _ : st) {
    lk::gelu(x.data(), x.size());
    benchmark::DoNotOptimize(x.data());
  }
}
BENCHMARK(BM_Gelu)->Unit(benchmark::kMicrosecond);

// The per-row int8 quantization of the encoder's fc2 operand (256 rows of 5120 GELU outputs), 1 thread.
void BM_QuantizeRows(benchmark::State& st) {
  const size_t m = 256, k = 5120, k8 = lk::i8_stride(k);
  const auto x = randn(m * k, 8);
  std::vector<uint8_t> x8(m * k8);
  std::vector<float> scale(m);
  for (auto _ : st) {
    lk::quantize_rows(x.data(), k, k, x8.data(), k8, scale.data(), 0, m);
    benchmark::DoNotOptimize(x8.data());
  }
}
BENCHMARK(BM_QuantizeRows)->Unit(benchmark::kMicrosecond);

void BM_LayerNorm(benchmark::State& st) {
  auto x = randn(256 * 1280, 6);
  auto w = randn(1280, 7);
  for (auto _ : st) {
    lk::layernorm(x.data(), 1280, x.data(), 1280, 1280, 1e-6f, w.data(), w.data(), nullptr, nullptr, 0, 256);
    benchmark::DoNotOptimize(x.data());
  }
}
BENCHMARK(BM_LayerNorm)->Unit(benchmark::kMicrosecond);

// The predictor's RoPE of q or k: tokens × 16 heads of 80 (t | h | w = 26 | 26 | 28), 1 thread.
void BM_Rope(benchmark::State& st) {
  const size_t rows = static_cast<size_t>(st.range(0)), heads = 16, dh = 80;
  auto x = randn(rows * heads * dh, 8);
  const auto c = randn(rows * dh / 2, 9), s = randn(rows * dh / 2, 10);
  for (auto _ : st) {
    lk::rope(x.data(), heads * dh, heads, dh, c.data(), s.data(), dh / 2, 26, 26, 28, 0, rows);
    benchmark::DoNotOptimize(x.data());
  }
  st.SetLabel(lk::isa_name(lk::active_isa()));
}
BENCHMARK(BM_Rope)->ArgName("tokens")->Arg(32)->Arg(256)->Unit(benchmark::kMicrosecond);
}  // namespace

int main(int argc, char** argv) {
  // --isa is ours; everything else goes to Google Benchmark.
  int out = 1;
  for (int i = 1; i < argc; ++i) {
    if (std::strcmp(argv[i], "--isa") == 0 || std::strncmp(argv[i], "--isa=", 6) == 0) {
      const char* name = argv[i][5] == '=' ? argv[i] + 6 : (i + 1 < argc ? argv[++i] : "");
      lk::Isa isa{};
      if (!lk::isa_from_name(name, isa)) {
        std::fprintf(stderr, "lewam-kernel-bench: unknown --isa '%s' (portable, avx2, avx512f, avx512bf16, neon, neonbf16)\n", name);
        return 2;
      }
      lk::set_isa(isa);
      if (lk::active_isa() != isa) {
        std::fprintf(stderr, "lewam-kernel-bench: --isa %s is not supported by this CPU (best: %s)\n", name,
                     lk::isa_name(lk::detected_isa()));
        return 2;
      }
      continue;
    }
    argv[out++] = argv[i];
  }
  argc = out;
  g_peak_f32 = lk::probe_peak_gflops(lk::active_isa(), lk::WType::f32, 1);
  g_peak_bf16 = lk::probe_peak_gflops(lk::active_isa(), lk::WType::bf16, 1);
  g_peak_i8 = lk::probe_peak_gflops(lk::active_isa(), lk::WType::i8, 1);
  std::printf("lewam-kernel-bench: kernels %s; probed 1-thread peak %.1f GFLOP/s (f32 GEMM instruction), %.1f GFLOP/s "
              "(bf16 GEMM instruction); streaming read %.1f GB/s\n",
              lk::isa_name(lk::active_isa()), g_peak_f32, g_peak_bf16, lk::probe_read_gbs(size_t{512} << 20, 1));
  std::fflush(stdout);
  benchmark::Initialize(&argc, argv);
  if (benchmark::ReportUnrecognizedArguments(argc, argv)) return 2;
  benchmark::RunSpecifiedBenchmarks();
  benchmark::Shutdown();
  return 0;
}
