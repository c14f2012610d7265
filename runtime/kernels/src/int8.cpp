// Portable int8 kernels (W8A8): the row quantizer every path's operand comes from, the reference GEMM (any CPU),
// and the column sums of the x86 paths' unsigned-activation correction. Exact integer sums; the float epilogue
// rounds the product of the scales and then adds the bias, as the fake-quant oracle does.
#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>

#include "isa_impl.h"
#include "lewam/kernels/pack.h"

namespace lewam::kernels {

void i8_column_sums(const int8_t* packed, size_t n, size_t k, int32_t* colsum) {
  const size_t kq = (k + 3) / 4;
  for (size_t col = 0; col < n; ++col) {
    const int8_t* p = packed + (col / kPanel) * kq * 4 * kPanel + (col % kPanel) * 4;
    int32_t s = 0;
    for (size_t q = 0; q < kq; ++q)
      for (size_t t = 0; t < 4; ++t) s += p[q * 4 * kPanel + t];
    colsum[col] = s;
  }
}

namespace portable {

void quantize_rows_i8(const float* x, size_t ldx, size_t k, uint8_t* x8, size_t ldx8, float* scale, size_t r0,
                      size_t r1, bool biased) {
  const int zero = biased ? 128 : 0;
  for (size_t i = r0; i < r1; ++i) {
    const float* xr = x + i * ldx;
    uint8_t* q = x8 + i * ldx8;
    float amax = 0.0f;
    bool nan = false;
    for (size_t j = 0; j < k; ++j) {
      nan |= std::isnan(xr[j]);
      amax = std::max(amax, std::fabs(xr[j]));
    }
    if (nan) amax = std::numeric_limits<float>::quiet_NaN();
    scale[i] = format::i8_scale(amax);
    const float f = format::i8_factor(amax);
    for (size_t j = 0; j < k; ++j) {
      float v = std::nearbyint(xr[j] * f);  // round half to even
      v = v != v ? 0.0f : std::min(127.0f, std::max(-127.0f, v));  // NaN (Inf·0): 0; the row's scale carries it
      q[j] = static_cast<uint8_t>(static_cast<int>(v) + zero);
    }
    const size_t k4 = (k + 3) / 4 * 4;
    for (size_t j = k; j < k4; ++j) q[j] = static_cast<uint8_t>(zero);
  }
}

void gemm_i8(const uint8_t* x8, size_t ldx8, const float* xscale, size_t m, const Panels& w, const Epilogue& ep,
             float* y, size_t ldy, size_t n0, size_t n1, bool biased) {
  constexpr size_t kMr = 4;
  const int8_t* W = static_cast<const int8_t*>(w.data);
  const size_t kq = (w.k + 3) / 4;
  for (size_t col0 = n0; col0 < n1; col0 += kPanel) {
    const int8_t* b = W + (col0 / kPanel) * w.panel_stride;
    const size_t valid = std::min<size_t>(kPanel, n1 - col0);
    for (size_t i0 = 0; i0 < m; i0 += kMr) {
      const size_t mr = std::min(kMr, m - i0);
      int32_t acc[kMr][kPanel] = {};
      for (size_t q = 0; q < kq; ++q) {
        const int8_t* bq = b + q * 4 * kPanel;
        for (size_t r = 0; r < mr; ++r) {
          const uint8_t* a = x8 + (i0 + r) * ldx8 + 4 * q;
          int32_t av[4];
          for (int t = 0; t < 4; ++t) av[t] = biased ? int32_t{a[t]} : int32_t{static_cast<int8_t>(a[t])};
          for (size_t j = 0; j < kPanel; ++j)
            for (int t = 0; t < 4; ++t) acc[r][j] += av[t] * bq[j * 4 + t];
        }
      }
      for (size_t r = 0; r < mr; ++r) {
        const float xs = xscale[i0 + r];
        for (size_t j = 0; j < valid; ++j) {
          const size_t col = col0 + j;
          const int32_t s = biased ? acc[r][j] - 128 * w.colsum[col] : acc[r][j];
          const float v = keep_product(static_cast<float>(s) * (xs * w.scale[col]));
          epilogue_scalar(ep, col, v, &y[(i0 + r) * ldy + col]);
        }
      }
    }
  }
}

}  // namespace portable
}  // namespace lewam::kernels
