// Offline precomputation (design decision 2): frozen Euler schedule, RoPE tables, time embeddings, AdaFuse weights.
// Each mirrors the upstream arithmetic, including which parts run in fp32 (torch) and which in float64 (numpy).
#include <algorithm>
#include <cmath>
#include <vector>

#include "lewam/exporter/export.h"
#include "lewam/format/file_layout.h"

namespace lewam::exporter {

// diffusers FlowMatchEulerDiscreteScheduler, as LeWAM uses it: from_config(config, shift=S), set_timesteps(n).
//  __init__ (torch fp32):  σ_train = linspace(1, N, N)[::-1] / N;  σ_train = s·σ/(1 + (s−1)·σ)
//                          sigma_max = σ_train[0], sigma_min = σ_train[-1]  (as Python floats)
//  set_timesteps (numpy float64): ts = linspace(sigma_max·N, sigma_min·N, n); σ = ts/N; σ = s·σ/(1 + (s−1)·σ);
//                          optional shift_terminal stretch; then σ → fp32, timesteps = σ·N (fp32), append σ = 0.
Result<EulerSchedule> flow_match_euler_schedule(uint32_t steps, double shift, const SchedulerParams& p) {
  if (steps == 0) return Result<EulerSchedule>::failure("schedule: steps must be >= 1");
  if (!(shift > 0.0) || !std::isfinite(shift)) return Result<EulerSchedule>::failure("schedule: shift must be > 0");
  if (p.num_train_timesteps == 0) return Result<EulerSchedule>::failure("schedule: num_train_timesteps must be >= 1");
  const uint32_t N = p.num_train_timesteps;
  const float Nf = static_cast<float>(N);
  const float s_f = static_cast<float>(shift);
  const float sm1_f = static_cast<float>(shift - 1.0);
  auto init_shift = [&](float sig) {
    const float num = s_f * sig;
    const float den = 1.0f + sm1_f * sig;
    return num / den;
  };
  const double sigma_max = init_shift(Nf / Nf);
  const double sigma_min = init_shift(1.0f / Nf);

  const double start = sigma_max * N, stop = sigma_min * N;
  std::vector<double> sig(steps);
  if (steps == 1) {
    sig[0] = start;
  } else {
    const double step = (stop - start) / static_cast<double>(steps - 1);
    for (uint32_t i = 0; i < steps; ++i) sig[i] = static_cast<double>(i) * step + start;
    sig[steps - 1] = stop;
  }
  for (double& v : sig) {
    v = v / N;
    v = shift * v / (1.0 + (shift - 1.0) * v);
  }
  if (p.shift_terminal) {
    const double one_minus_last = 1.0 - sig.back();
    const double scale = one_minus_last / (1.0 - *p.shift_terminal);
    for (double& v : sig) v = 1.0 - (1.0 - v) / scale;
  }
  EulerSchedule s;
  s.sigmas.resize(steps + 1);
  s.timesteps.resize(steps);
  s.dt.resize(steps);
  s.t.resize(steps);
  for (uint32_t i = 0; i < steps; ++i) {
    s.sigmas[i] = static_cast<float>(sig[i]);
    s.timesteps[i] = s.sigmas[i] * Nf;
  }
  s.sigmas[steps] = 0.0f;
  for (uint32_t i = 0; i < steps; ++i) {
    s.dt[i] = s.sigmas[i + 1] - s.sigmas[i];
    // pipeline: normalized = timestep.to(fp32) / N; time = normalized * N  (fp32, not bf16-rounded: docs/model.md §8.2)
    const float normalized = s.timesteps[i] / Nf;
    s.t[i] = normalized * Nf;
  }
  for (uint32_t i = 0; i <= steps; ++i)
    if (!std::isfinite(s.sigmas[i]))
      return Result<EulerSchedule>::failure("schedule: sigma " + std::to_string(i) + " is not finite");
  return s;
}

namespace {

// cos / sin of the rotation pairs of the position ids pos(r) = {t, h, w} for rows r < rows.
template <class Pos>
void rope_rows(const PredictorConfig& p, uint32_t rows, Pos pos_of, std::vector<float>& cos, std::vector<float>& sin) {
  const uint32_t half = p.dim_head / 2;
  cos.assign(size_t(rows) * half, 0.0f);
  sin.assign(size_t(rows) * half, 0.0f);
  const uint32_t dims[3] = {p.rope_dt, p.rope_dh, p.rope_dw};
  // inv_freq_a[i] = 1 / θ^(fp32(2i) / d_a), fp32 throughout (torch: theta ** (arange(0,d,2,fp32)/d), then 1.0/x)
  std::vector<float> inv[3];
  const float theta = p.rope_theta;
  for (int a = 0; a < 3; ++a)
    for (uint32_t i = 0; i < dims[a] / 2; ++i) {
      const float ex = static_cast<float>(2 * i) / static_cast<float>(dims[a]);
      inv[a].push_back(1.0f / std::pow(theta, ex));
    }
  for (uint32_t r = 0; r < rows; ++r) {
    int64_t pos[3];
    pos_of(r, pos);
    uint32_t col = 0;
    for (int a = 0; a < 3; ++a)
      for (uint32_t i = 0; i < dims[a] / 2; ++i, ++col) {
        const float ang = static_cast<float>(pos[a]) * inv[a][i];  // fp32 angle, as torch.outer
        cos[size_t(r) * half + col] = static_cast<float>(std::cos(static_cast<double>(ang)));
        sin[size_t(r) * half + col] = static_cast<float>(std::sin(static_cast<double>(ang)));
      }
  }
}

}  // namespace

void rope_tables(const ModelConfig& cfg, std::vector<float>& cos, std::vector<float>& sin) {
  const auto& p = cfg.predictor;
  rope_rows(p, p.context_length + p.horizon, [&](uint32_t r, int64_t* pos) {
    if (r < p.context_length) {
      pos[0] = 0;
      pos[1] = r / p.grid_w;
      pos[2] = r % p.grid_w;
    } else {
      pos[0] = r - p.context_length;  // action k: (k, −1, −1)
      pos[1] = -1;
      pos[2] = -1;
    }
  }, cos, sin);
}

void future_rope_tables(const ModelConfig& cfg, std::vector<float>& cos, std::vector<float>& sin) {
  const auto& p = cfg.predictor;
  rope_rows(p, p.horizon * p.context_length, [&](uint32_t r, int64_t* pos) {
    const uint32_t patch = r % p.context_length;
    pos[0] = r / p.context_length + 1;  // grid at offset k = r / P + 1: (k, p / gw, p % gw)
    pos[1] = patch / p.grid_w;
    pos[2] = patch % p.grid_w;
  }, cos, sin);
}

void time_embedding(float t, uint32_t freq_dim, uint32_t D, const float* w0, const float* b0, const float* w2,
                    const float* b2, float* out) {
  const uint32_t half = freq_dim / 2;
  std::vector<float> emb(freq_dim);
  const float neg_log = static_cast<float>(-std::log(10000.0));
  for (uint32_t j = 0; j < half; ++j) {
    // DiT: freqs = exp(−ln(10000) · arange(half, fp32) / half); args = t · freqs; emb = [cos, sin]
    const float f = std::exp(neg_log * static_cast<float>(j) / static_cast<float>(half));
    const float arg = t * f;
    emb[j] = static_cast<float>(std::cos(static_cast<double>(arg)));
    emb[half + j] = static_cast<float>(std::sin(static_cast<double>(arg)));
  }
  const uint32_t H = 4 * D;
  std::vector<float> h(H);
  for (uint32_t o = 0; o < H; ++o) {
    double acc = b0[o];
    const float* w = w0 + size_t(o) * freq_dim;
    for (uint32_t k = 0; k < freq_dim; ++k) acc += double(w[k]) * emb[k];
    const double x = acc;
    h[o] = static_cast<float>(x / (1.0 + std::exp(-x)));  // SiLU
  }
  for (uint32_t o = 0; o < D; ++o) {
    double acc = b2[o];
    const float* w = w2 + size_t(o) * H;
    for (uint32_t k = 0; k < H; ++k) acc += double(w[k]) * h[k];
    out[o] = static_cast<float>(acc);
  }
}

void layer_softmax(const float* logits, uint32_t L, uint32_t E, float* out) {
  for (uint32_t c = 0; c < E; ++c) {
    double m = -INFINITY;
    for (uint32_t l = 0; l < L; ++l) m = std::max<double>(m, logits[size_t(l) * E + c]);
    double sum = 0.0;
    for (uint32_t l = 0; l < L; ++l) sum += std::exp(double(logits[size_t(l) * E + c]) - m);
    for (uint32_t l = 0; l < L; ++l)
      out[size_t(l) * E + c] = static_cast<float>(std::exp(double(logits[size_t(l) * E + c]) - m) / sum);
  }
}

}  // namespace lewam::exporter
