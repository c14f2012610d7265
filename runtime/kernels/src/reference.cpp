#include "lewam/kernels/reference.h"

#include <algorithm>
#include <cmath>
#include <vector>

#include "lewam/kernels/pack.h"

namespace lewam::kernels::ref {

void gemm(const float* x, size_t ldx, size_t m, const Panels& w, const Epilogue& ep, float* y, size_t ldy) {
  for (size_t i = 0; i < m; ++i)
    for (size_t j = 0; j < w.n; ++j) {
      double acc = 0;
      for (size_t k = 0; k < w.k; ++k) {
        double wv, xv = x[i * ldx + k];
        const size_t panel = j / kPanel, lane = j % kPanel;
        if (w.type == WType::f32) {
          wv = static_cast<const float*>(w.data)[panel * w.panel_stride + k * kPanel + lane];
        } else {
          wv = bf16_to_f32(static_cast<const uint16_t*>(w.data)[panel * w.panel_stride + (k / 2) * 2 * kPanel +
                                                                 lane * 2 + (k & 1)]);
          xv = bf16_to_f32(f32_to_bf16(x[i * ldx + k]));
        }
        acc += xv * wv;
      }
      if (ep.bias) acc += ep.bias[j];
      float& out = y[i * ldy + j];
      switch (ep.op) {
        case Epi::store: out = static_cast<float>(acc); break;
        case Epi::gelu: out = static_cast<float>(0.5 * acc * (1.0 + std::erf(acc / std::sqrt(2.0)))); break;
        case Epi::add: out = static_cast<float>(out + acc); break;
        case Epi::gated_add: out = static_cast<float>(out + ep.gate[j] * acc); break;
      }
    }
}

void layernorm(const float* x, float* y, size_t rows, size_t n, float eps, const float* w, const float* b,
               const float* shift, const float* scale) {
  for (size_t i = 0; i < rows; ++i) {
    double mean = 0, var = 0;
    for (size_t j = 0; j < n; ++j) mean += x[i * n + j];
    mean /= static_cast<double>(n);
    for (size_t j = 0; j < n; ++j) var += (x[i * n + j] - mean) * (x[i * n + j] - mean);
    var /= static_cast<double>(n);
    const double r = 1.0 / std::sqrt(var + eps);
    for (size_t j = 0; j < n; ++j) {
      double v = (x[i * n + j] - mean) * r;
      if (w) v = v * w[j] + (b ? b[j] : 0.0);
      if (scale) v = v * (1.0 + scale[j]) + shift[j];
      y[i * n + j] = static_cast<float>(v);
    }
  }
}

void rmsnorm(const float* x, float* y, size_t rows, size_t n, float eps, const float* w) {
  for (size_t i = 0; i < rows; ++i) {
    double ms = 0;
    for (size_t j = 0; j < n; ++j) ms += static_cast<double>(x[i * n + j]) * x[i * n + j];
    ms /= static_cast<double>(n);
    const double r = 1.0 / std::sqrt(ms + eps);
    for (size_t j = 0; j < n; ++j) y[i * n + j] = static_cast<float>(x[i * n + j] * r * w[j]);
  }
}

float gelu(float x) { return static_cast<float>(0.5 * x * (1.0 + std::erf(static_cast<double>(x) / std::sqrt(2.0)))); }
float silu(float x) { return static_cast<float>(x / (1.0 + std::exp(-static_cast<double>(x)))); }

void softmax_rows(float* s, size_t rows, size_t n, float scale, size_t valid_base, size_t valid_step) {
  for (size_t i = 0; i < rows; ++i) {
    const size_t valid = std::min(n, valid_base + i * valid_step);
    double mx = -INFINITY, sum = 0;
    for (size_t j = 0; j < valid; ++j) mx = std::max(mx, static_cast<double>(s[i * n + j]) * scale);
    for (size_t j = 0; j < valid; ++j) sum += std::exp(static_cast<double>(s[i * n + j]) * scale - mx);
    for (size_t j = 0; j < n; ++j)
      s[i * n + j] = j < valid ? static_cast<float>(std::exp(static_cast<double>(s[i * n + j]) * scale - mx) / sum) : 0.f;
  }
}

void rope(float* x, size_t rows, size_t heads, size_t dh, const int (*pos)[3], float theta, size_t dt, size_t dhh,
          size_t dw) {
  const size_t sizes[3] = {dt, dhh, dw};
  for (size_t i = 0; i < rows; ++i)
    for (size_t h = 0; h < heads; ++h) {
      float* v = x + i * heads * dh + h * dh;
      size_t off = 0;
      for (int a = 0; a < 3; ++a) {
        const size_t d = sizes[a], half = d / 2;
        for (size_t j = 0; j < half; ++j) {
          const double inv = 1.0 / std::pow(static_cast<double>(theta), static_cast<double>(2 * j) / static_cast<double>(d));
          const double ang = pos[i][a] * inv;
          const double x1 = v[off + j], x2 = v[off + j + half];
          v[off + j] = static_cast<float>(x1 * std::cos(ang) - x2 * std::sin(ang));
          v[off + j + half] = static_cast<float>(x2 * std::cos(ang) + x1 * std::sin(ang));
        }
        off += d;
      }
    }
}

void attention(const float* q, const float* k, const float* v, size_t tq, size_t tk, size_t heads, size_t dh,
               size_t causal_base, float* out) {
  const size_t I = heads * dh;
  std::vector<double> p(tk);
  for (size_t h = 0; h < heads; ++h)
    for (size_t i = 0; i < tq; ++i) {
      const size_t valid = causal_base ? std::min(tk, causal_base + i + 1) : tk;
      double mx = -INFINITY;
      for (size_t t = 0; t < valid; ++t) {
        double s = 0;
        for (size_t d = 0; d < dh; ++d) s += static_cast<double>(q[i * I + h * dh + d]) * k[t * I + h * dh + d];
        p[t] = s / std::sqrt(static_cast<double>(dh));
        mx = std::max(mx, p[t]);
      }
      double sum = 0;
      for (size_t t = 0; t < valid; ++t) sum += (p[t] = std::exp(p[t] - mx));
      for (size_t d = 0; d < dh; ++d) {
        double o = 0;
        for (size_t t = 0; t < valid; ++t) o += p[t] * v[t * I + h * dh + d];
        out[i * I + h * dh + d] = static_cast<float>(o / sum);
      }
    }
}

}  // namespace lewam::kernels::ref
