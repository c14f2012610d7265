// Machine probes for the roofline figures of the benches: the peak rate of the multiply-add instruction a kernel
// path uses, and the streaming read bandwidth. Bench-only (they spin for the time asked and allocate the read
// buffer); nothing in the inference path calls them.
#pragma once

#include <cstddef>

#include "lewam/kernels/kernels.h"

namespace lewam::kernels {

// GFLOP/s of `threads` threads (each on its own core when the OS spreads them) issuing only the GEMM's inner
// instruction of `isa` for `type` weights: FMA on f32 (vfmadd231ps zmm on avx512*, ymm on avx2, fmla on neon), and
// for bf16 vdpbf16ps on avx512_bf16 (one dot-product = 4 flops per lane) or the FMA peak where the path widens.
// Enough independent accumulator chains per thread (24; 12 for AVX2's 16 registers) to hide the instruction's
// latency: too few measure the latency, not the peak. 0 for the portable path (no bound).
// type i8: the integer dot product of the int8 path the ISA level runs (i8_path_for: vpdpbusd zmm / ymm, SDOT,
// SMMLA), as GOP/s (2 per multiply-add, so it compares with GFLOP/s); 0 where that path is portable.
double probe_peak_gflops(Isa isa, WType type, int threads, double seconds = 0.2);

// GB/s of `threads` threads each streaming its share of a `bytes` buffer (≫ last-level cache) with vector loads,
// best of a few passes.
double probe_read_gbs(size_t bytes, int threads, double seconds = 0.3);

}  // namespace lewam::kernels
