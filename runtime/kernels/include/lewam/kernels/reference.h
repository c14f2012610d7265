// Scalar references for the kernels (all but to_bf16_rows and the K/V packing, which the tests check against
// f32_to_bf16 and through attention): straightforward loops in double precision on plain row-major data, written
// from the math (docs/model.md §2, §7.3, §7.4) rather than from the fast code. Tests compare the dispatched kernels
// against these.
#pragma once

#include <cstddef>
#include <cstdint>

#include "lewam/kernels/kernels.h"

namespace lewam::kernels::ref {

// y = op(x·Wᵀ + b) over all m rows and w.n columns, reading W from its PANEL16 pack. For bf16 weights x is rounded
// to bf16 first (the semantics of the bf16 GEMM).
void gemm(const float* x, size_t ldx, size_t m, const Panels& w, const Epilogue& ep, float* y, size_t ldy);
void layernorm(const float* x, float* y, size_t rows, size_t n, float eps, const float* w, const float* b,
               const float* shift, const float* scale);
void rmsnorm(const float* x, float* y, size_t rows, size_t n, float eps, const float* w);
float gelu(float x);
float silu(float x);
void softmax_rows(float* s, size_t rows, size_t n, float scale, size_t valid_base, size_t valid_step);
// pos[i] = (t, h, w) of row i; applies the docs/model.md §7.4 rotation computing angles from theta directly.
void rope(float* x, size_t rows, size_t heads, size_t dh, const int (*pos)[3], float theta, size_t dt, size_t dhh,
          size_t dw);
// q [tq][heads·dh], k/v [tk][heads·dh]; query i sees keys [0, causal_base + i] when causal_base > 0, else all.
void attention(const float* q, const float* k, const float* v, size_t tq, size_t tk, size_t heads, size_t dh,
               size_t causal_base, float* out);

}  // namespace lewam::kernels::ref
