// Portable C++ kernels (any CPU). Written as fixed-size tiles so compilers can vectorise them.
#include <algorithm>
#include <cmath>
#include <cstring>

#include "isa_impl.h"
#include "lewam/kernels/pack.h"

namespace lewam::kernels::portable {

namespace {
constexpr size_t kMr = 4;

template <class LoadB, class LoadA>
void gemm_generic(size_t m, size_t k, const Panels& w, const Epilogue& ep, float* y, size_t ldy, size_t n0,
                  size_t n1, LoadA load_a, LoadB load_b) {
  for (size_t col0 = n0; col0 < n1; col0 += kPanel) {
    const size_t panel = col0 / kPanel;
    const size_t valid = std::min<size_t>(kPanel, n1 - col0);
    for (size_t i0 = 0; i0 < m; i0 += kMr) {
      const size_t mr = std::min(kMr, m - i0);
      float acc[kMr][kPanel] = {};
      for (size_t kk = 0; kk < k; ++kk) {
        float b[kPanel];
        load_b(panel, kk, b);
        for (size_t r = 0; r < mr; ++r) {
          const float a = load_a(i0 + r, kk);
          for (size_t j = 0; j < kPanel; ++j) acc[r][j] += a * b[j];
        }
      }
      for (size_t r = 0; r < mr; ++r)
        for (size_t j = 0; j < valid; ++j) epilogue_scalar(ep, col0 + j, acc[r][j], &y[(i0 + r) * ldy + col0 + j]);
    }
  }
  (void)w;
}
}  // namespace

void gemm_f32(const float* x, size_t ldx, size_t m, const Panels& w, const Epilogue& ep, float* y, size_t ldy,
              size_t n0, size_t n1) {
  const float* B = static_cast<const float*>(w.data);
  gemm_generic(
      m, w.k, w, ep, y, ldy, n0, n1, [&](size_t i, size_t kk) { return x[i * ldx + kk]; },
      [&](size_t panel, size_t kk, float* b) { std::memcpy(b, B + panel * w.panel_stride + kk * kPanel, 64); });
}

void gemm_bf16(const uint16_t* x16, size_t ldx16, size_t m, const Panels& w, const Epilogue& ep, float* y,
               size_t ldy, size_t n0, size_t n1) {
  const uint16_t* B = static_cast<const uint16_t*>(w.data);
  gemm_generic(
      m, w.k, w, ep, y, ldy, n0, n1, [&](size_t i, size_t kk) { return bf16_to_f32(x16[i * ldx16 + kk]); },
      [&](size_t panel, size_t kk, float* b) {
        const uint16_t* p = B + panel * w.panel_stride + (kk / 2) * (2 * kPanel) + (kk & 1);
        for (size_t j = 0; j < kPanel; ++j) b[j] = bf16_to_f32(p[2 * j]);
      });
}

void gelu(float* x, size_t n) {
  for (size_t i = 0; i < n; ++i) x[i] = gelu_scalar(x[i]);
}

void softmax_rows(float* s, size_t lds, size_t rows, size_t n, float scale, size_t valid_base, size_t valid_step) {
  for (size_t i = 0; i < rows; ++i) {
    float* r = s + i * lds;
    const size_t valid = std::min(n, valid_base + i * valid_step);
    float mx = -INFINITY;
    for (size_t j = 0; j < valid; ++j) {
      r[j] *= scale;
      mx = std::max(mx, r[j]);
    }
    float sum = 0.f;
    for (size_t j = 0; j < valid; ++j) {
      r[j] = std::exp(r[j] - mx);
      sum += r[j];
    }
    const float inv = 1.0f / sum;
    for (size_t j = 0; j < valid; ++j) r[j] *= inv;
    for (size_t j = valid; j < n; ++j) r[j] = 0.f;
  }
}

}  // namespace lewam::kernels::portable
