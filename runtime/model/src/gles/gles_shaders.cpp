// GLSL ES compute kernels of the GLES backend. The semantics of each one are those of the CPU kernels
// (runtime/kernels: kernels.h, portable.cpp); only the accumulation order differs.
#include "gles_shaders.h"

namespace lewam::model::gles {

namespace {

// The preamble shared by every kernel (after the version line and the variant's defines, before the argument
// defines and the body).
//
// Every barrier() is preceded by memoryBarrierShared(): in GLSL ES, barrier() orders execution, and the shared
// memory writes before it are guaranteed visible after it only with the memory barrier (Mesa's llvmpipe really does
// reorder: a reduction read a stale partial sum without it).
//
// bf16_round: round to nearest even through bf16 (kernels::f32_to_bf16 then back), NaN stays a quiet NaN.
//
// one_plus_erf(x) = 1 + erf(x) for exact-erf GELU; GLSL ES has no erf. Three pieces, fitted (least squares on a
// Chebyshev basis, in double, against the C library's erf/erfc) for this backend:
//   |x| < 1     1 + x·P(x²), P of degree 7 (relative error of P < 2e-10)
//   1 ≤ |x| ≤ 4 erfc(|x|) = exp(−x²)·Q(s), s = (|x| − 2.5)/1.5, Q of degree 13 (|error of erfc| < 4e-10)
//   |x| > 4     erfc(|x|) = exp(−x²)/(|x|√π)·(1 − r/2 + 3r²/4 − 15r³/8), r = 1/x² (relative error < 1e-4 of a
//               value below 1.6e-8)
// and 1 + erf(x) = erfc(−x) for x < 0, 2 − erfc(x) for x > 0, so the left tail is accurate relatively too.
// Evaluated in fp32: |error| ≤ 2.1e-7 (1.7 ulp of values in [1, 2)) over the whole line; the CPU's 1 + erff(x) is
// as accurate. (Abramowitz–Stegun 7.1.26, 1.5e-7 in erf itself but only ~1e-3 relative in the left tail, is not
// used.)
const char* const kCommon = R"GLSL(
precision highp float;
precision highp int;

#define NONE 0xffffffffu
#define BIND_ACT )GLSL" LEWAM_GLES_STR(LEWAM_GLES_BIND_ACT) R"GLSL(
#define BIND_SRC )GLSL" LEWAM_GLES_STR(LEWAM_GLES_BIND_SRC) R"GLSL(
#define BIND_PARAMS )GLSL" LEWAM_GLES_STR(LEWAM_GLES_BIND_PARAMS) R"GLSL(
#define BIND_AUX )GLSL" LEWAM_GLES_STR(LEWAM_GLES_BIND_AUX) R"GLSL(

uint group_index() { return gl_WorkGroupID.y * gl_NumWorkGroups.x + gl_WorkGroupID.x; }

float bf16_round(float v) {
  uint b = floatBitsToUint(v);
  if ((b & 0x7f800000u) == 0x7f800000u && (b & 0x007fffffu) != 0u) return uintBitsToFloat(((b >> 16) | 0x40u) << 16);
  b = b + 0x7fffu + ((b >> 16) & 1u);
  return uintBitsToFloat(b & 0xffff0000u);
}

float one_plus_erf(float x) {
  float ax = abs(x);
  if (ax < 1.0) {
    float z = x * x;
    float p = -9.809260145e-06;
    p = p * z + 1.131311095e-04;
    p = p * z - 8.490194074e-04;
    p = p * z + 5.221422771e-03;
    p = p * z - 2.686555825e-02;
    p = p * z + 1.128378446e-01;
    p = p * z - 3.761263858e-01;
    p = p * z + 1.128379167e+00;
    return 1.0 + x * p;
  }
  float q;
  if (ax <= 4.0) {
    float s = (ax - 2.5) * 0.6666666666666667;
    q = -4.975288287e-06;
    q = q * s + 1.358252346e-05;
    q = q * s - 2.074289637e-05;
    q = q * s + 5.561074652e-05;
    q = q * s - 1.642015942e-04;
    q = q * s + 4.138151384e-04;
    q = q * s - 1.004953196e-03;
    q = q * s + 2.402032417e-03;
    q = q * s - 5.570884753e-03;
    q = q * s + 1.248963309e-02;
    q = q * s - 2.700528081e-02;
    q = q * s + 5.611047802e-02;
    q = q * s - 1.115210206e-01;
    q = q * s + 2.108063642e-01;
  } else {
    float r = 1.0 / (ax * ax);
    q = 0.5641895835477563 / ax * (1.0 - r * (0.5 - r * (0.75 - 1.875 * r)));
  }
  float e = exp(-(ax * ax)) * q;
  return x < 0.0 ? e : 2.0 - e;
}

float gelu_erf(float v) { return 0.5 * v * one_plus_erf(v * 0.70710678118654752440); }

float neg_inf() { return uintBitsToFloat(0xff800000u); }
)GLSL";

// ---- GEMM: y[m][n] = op(x[m][k]·W[n][k]ᵀ + b[n]) on PANEL16 weights ----
// 16×16 threads; a TM×64 output tile per work group (thread (tx, ty) owns rows ty + 16i, columns tx + 16j); K in
// chunks of 16 staged in shared memory. f32: panel p holds W[16p + j][k] at p·KP·16 + k·16 + j. bf16: the uint at
// p·(KP/2)·16 + kk·16 + j holds W[16p + j][2kk] (low half) and W[16p + j][2kk + 1] (high half), the file's pair
// order read as little-endian uints. For bf16 weights x is rounded to bf16 as it is staged (kernels::to_bf16_rows).
const char* const kGemm = R"GLSL(
layout(local_size_x = 16, local_size_y = 16, local_size_z = 1) in;
layout(std430, binding = BIND_ACT) buffer Act { float act[]; };
#if BF16
layout(std430, binding = BIND_SRC) readonly buffer Wt { uint wt[]; };
#else
layout(std430, binding = BIND_SRC) readonly buffer Wt { float wt[]; };
#endif
layout(std430, binding = BIND_PARAMS) readonly buffer Par { float par[]; };
#define TN 64
#define TK 16
#define RM (TM / 16)
shared float xs[TK * TM];
shared float ws[TK * TN];

void main() {
  uint tx = gl_LocalInvocationID.x, ty = gl_LocalInvocationID.y;
  uint tid = ty * 16u + tx;
  uint col0 = gl_WorkGroupID.x * uint(TN);
  uint row0 = gl_WorkGroupID.y * uint(TM);
  float acc[RM * 4];
  for (int i = 0; i < RM * 4; ++i) acc[i] = 0.0;
  for (uint k0 = 0u; k0 < K; k0 += uint(TK)) {
    for (uint e = tid; e < uint(TM * TK); e += 256u) {
      uint r = e / uint(TK), kk = e % uint(TK);
      uint row = row0 + r, k = k0 + kk;
      float v = 0.0;
      if (row < M && k < K) v = act[X_OFF + row * LDX + k];
#if BF16
      v = bf16_round(v);
#endif
      xs[kk * uint(TM) + r] = v;
    }
#if BF16
    for (uint e = tid; e < uint(TN * TK / 2); e += 256u) {
      uint c = e % uint(TN), kk2 = e / uint(TN);
      uint col = col0 + c, k2 = k0 / 2u + kk2;
      uint p = 0u;
      if (col < N && 2u * k2 < KP) p = wt[(col / 16u) * (KP / 2u) * 16u + k2 * 16u + (col % 16u)];
      ws[(2u * kk2) * uint(TN) + c] = uintBitsToFloat(p << 16);
      ws[(2u * kk2 + 1u) * uint(TN) + c] = uintBitsToFloat(p & 0xffff0000u);
    }
#else
    for (uint e = tid; e < uint(TN * TK); e += 256u) {
      uint c = e % uint(TN), kk = e / uint(TN);
      uint col = col0 + c, k = k0 + kk;
      float w = 0.0;
      if (col < N && k < KP) w = wt[(col / 16u) * KP * 16u + k * 16u + (col % 16u)];
      ws[kk * uint(TN) + c] = w;
    }
#endif
    memoryBarrierShared(); barrier();
    for (int kk = 0; kk < TK; ++kk) {
      float b[4];
      for (int j = 0; j < 4; ++j) b[j] = ws[kk * TN + int(tx) + 16 * j];
      for (int i = 0; i < RM; ++i) {
        float a = xs[kk * TM + int(ty) + 16 * i];
        for (int j = 0; j < 4; ++j) acc[i * 4 + j] += a * b[j];
      }
    }
    memoryBarrierShared(); barrier();
  }
  for (int i = 0; i < RM; ++i) {
    uint row = row0 + ty + 16u * uint(i);
    if (row >= M) continue;
    for (int j = 0; j < 4; ++j) {
      uint col = col0 + tx + 16u * uint(j);
      if (col >= N) continue;
      float v = acc[i * 4 + j];
      if (BIAS_OFF != NONE) v += par[BIAS_OFF + col];
      uint yi = Y_OFF + row * LDY + col;
      if (OP == 0u) act[yi] = v;
      else if (OP == 1u) act[yi] = gelu_erf(v);
      else if (OP == 2u) act[yi] = act[yi] + v;
      else act[yi] = act[yi] + act[GATE_OFF + col] * v;
    }
  }
}
)GLSL";

// Block-wide sum over kRowThreads threads (used by the per-row kernels).
#define LEWAM_GLES_BLOCK_SUM                                                        \
  "shared float red[128];\n"                                                        \
  "float block_sum(float v) {\n"                                                    \
  "  uint t = gl_LocalInvocationID.x;\n"                                            \
  "  red[t] = v;\n"                                                                 \
  "  memoryBarrierShared(); barrier();\n"                                                                  \
  "  for (uint s = 64u; s > 0u; s >>= 1) {\n"                                       \
  "    if (t < s) red[t] += red[t + s];\n"                                          \
  "    memoryBarrierShared(); barrier();\n"                                                                \
  "  }\n"                                                                           \
  "  float r = red[0];\n"                                                           \
  "  memoryBarrierShared(); barrier();\n"                                                                  \
  "  return r;\n"                                                                   \
  "}\n"                                                                             \
  "float block_max(float v) {\n"                                                    \
  "  uint t = gl_LocalInvocationID.x;\n"                                            \
  "  red[t] = v;\n"                                                                 \
  "  memoryBarrierShared(); barrier();\n"                                                                  \
  "  for (uint s = 64u; s > 0u; s >>= 1) {\n"                                       \
  "    if (t < s) red[t] = max(red[t], red[t + s]);\n"                              \
  "    memoryBarrierShared(); barrier();\n"                                                                \
  "  }\n"                                                                           \
  "  float r = red[0];\n"                                                           \
  "  memoryBarrierShared(); barrier();\n"                                                                  \
  "  return r;\n"                                                                   \
  "}\n"

// LayerNorm statistics of act[o, o + n) over the work group (needs `act` and block_sum): the mean and
// 1/sqrt(biased variance + eps), in the order the CPU kernel computes them (sum, then squared deviations).
#define LEWAM_GLES_ROW_MOMENTS                                                      \
  "void row_moments(uint o, uint n, float eps, out float mean, out float rstd) {\n" \
  "  uint t = gl_LocalInvocationID.x;\n"                                            \
  "  float s = 0.0;\n"                                                              \
  "  for (uint j = t; j < n; j += 128u) s += act[o + j];\n"                         \
  "  mean = block_sum(s) / float(n);\n"                                             \
  "  float q = 0.0;\n"                                                              \
  "  for (uint j = t; j < n; j += 128u) {\n"                                        \
  "    float d = act[o + j] - mean;\n"                                              \
  "    q += d * d;\n"                                                               \
  "  }\n"                                                                           \
  "  float var = block_sum(q) / float(n);\n"                                        \
  "  rstd = 1.0 / sqrt(var + eps);\n"                                               \
  "}\n"

// LayerNorm (biased variance, two passes like the CPU), then ·w + b (affine, when W_OFF is set), then the AdaLN
// modulation ·(1 + scale) + shift (activation rows, broadcast over the rows). One work group per row; y may be x
// (each thread writes only the elements it alone read after the statistics' barriers).
const char* const kLayernorm = R"GLSL(
layout(local_size_x = 128) in;
layout(std430, binding = BIND_ACT) buffer Act { float act[]; };
layout(std430, binding = BIND_PARAMS) readonly buffer Par { float par[]; };
)GLSL" LEWAM_GLES_BLOCK_SUM LEWAM_GLES_ROW_MOMENTS R"GLSL(
void main() {
  uint t = gl_LocalInvocationID.x;
  // rows beyond the grid (more than 65535) are taken in turn; the loop is uniform over the work group
  for (uint row = gl_WorkGroupID.x; row < ROWS; row += gl_NumWorkGroups.x) {
  uint xo = X_OFF + row * LDX, yo = Y_OFF + row * LDY;
  float mean, rstd;
  row_moments(xo, N, EPS, mean, rstd);
  for (uint j = t; j < N; j += 128u) {
    float v = (act[xo + j] - mean) * rstd;
    if (W_OFF != NONE) v = v * par[W_OFF + j] + (B_OFF != NONE ? par[B_OFF + j] : 0.0);
    if (SCALE_OFF != NONE) v = v * (1.0 + act[SCALE_OFF + j]);
    if (SHIFT_OFF != NONE) v = v + act[SHIFT_OFF + j];
    act[yo + j] = v;
  }
  memoryBarrierShared(); barrier();
  }
}
)GLSL";

// AdaFuse, one layer: acc[r] = (FIRST ? 0 : acc[r]) + LN_eps(feat[r]) ⊙ w (plain LN, no affine).
const char* const kFuse = R"GLSL(
layout(local_size_x = 128) in;
layout(std430, binding = BIND_ACT) buffer Act { float act[]; };
layout(std430, binding = BIND_PARAMS) readonly buffer Par { float par[]; };
)GLSL" LEWAM_GLES_BLOCK_SUM LEWAM_GLES_ROW_MOMENTS R"GLSL(
void main() {
  uint t = gl_LocalInvocationID.x;
  for (uint row = gl_WorkGroupID.x; row < ROWS; row += gl_NumWorkGroups.x) {
  uint fo = F_OFF + row * LDF, ao = A_OFF + row * LDA;
  float mean, rstd;
  row_moments(fo, N, EPS, mean, rstd);
  for (uint j = t; j < N; j += 128u) {
    float v = (act[fo + j] - mean) * rstd;
    act[ao + j] = FIRST != 0u ? v * par[W_OFF + j] : act[ao + j] + v * par[W_OFF + j];
  }
  memoryBarrierShared(); barrier();
  }
}
)GLSL";

// cond[r][j] = SiLU(time[r·N + j] + task[j]), SiLU(v) = v / (1 + exp(−v)).
const char* const kCondEmbed = R"GLSL(
layout(local_size_x = 256) in;
layout(std430, binding = BIND_ACT) buffer Act { float act[]; };
layout(std430, binding = BIND_PARAMS) readonly buffer Par { float par[]; };
void main() {
  uint e = group_index() * 256u + gl_LocalInvocationID.x;
  if (e >= ROWS * N) return;
  uint r = e / N, j = e % N;
  float v = par[T_OFF + r * N + j] + par[K_OFF + j];
  act[C_OFF + r * LDC + j] = v / (1.0 + exp(-v));
}
)GLSL";

// y[r][c] += t[r·N + c].
const char* const kAddTable = R"GLSL(
layout(local_size_x = 256) in;
layout(std430, binding = BIND_ACT) buffer Act { float act[]; };
layout(std430, binding = BIND_PARAMS) readonly buffer Par { float par[]; };
void main() {
  uint e = group_index() * 256u + gl_LocalInvocationID.x;
  if (e >= ROWS * N) return;
  uint r = e / N, j = e % N;
  uint yi = Y_OFF + r * LDY + j;
  act[yi] = act[yi] + par[T_OFF + e];
}
)GLSL";

// im2col: [3][S][S] → [Pe][3·ps·ps], patch p = (py, px) row-major, flattened (c, ky, kx) like the conv weight.
const char* const kPatchify = R"GLSL(
layout(local_size_x = 256) in;
layout(std430, binding = BIND_ACT) buffer Act { float act[]; };
void main() {
  uint kp = CH * PS * PS;
  uint e = group_index() * 256u + gl_LocalInvocationID.x;
  if (e >= GRID * GRID * kp) return;
  uint p = e / kp, q = e % kp;
  uint c = q / (PS * PS), ky = (q / PS) % PS, kx = q % PS;
  uint py = p / GRID, px = p % GRID;
  act[P_OFF + p * LDP + q] = act[IMG_OFF + c * S * S + (py * PS + ky) * S + px * PS + kx];
}
)GLSL";

// Attention scores of head z: S[z][i][j] = Σ_c Q[i][z·QH + c] · K[j][c] for i < TQ, j < TK. Q in the activations,
// K in binding 1 (the activations for encoder self-attention, the K/V cache for the predictor) at
// K_OFF + z·KH + j·LDK + c. 32×32 tile per work group, 2×2 per thread, dh in chunks of 16.
const char* const kAttnScores = R"GLSL(
layout(local_size_x = 16, local_size_y = 16, local_size_z = 1) in;
layout(std430, binding = BIND_ACT) readonly buffer Act { float act[]; };
layout(std430, binding = BIND_SRC) readonly buffer Src { float src[]; };
layout(std430, binding = BIND_AUX) writeonly buffer Sc { float sc[]; };
shared float qs[16 * 32];
shared float ks[16 * 32];
void main() {
  uint tx = gl_LocalInvocationID.x, ty = gl_LocalInvocationID.y, tid = ty * 16u + tx;
  uint z = gl_WorkGroupID.z;
  uint j0 = gl_WorkGroupID.x * 32u, i0 = gl_WorkGroupID.y * 32u;
  float acc[4] = float[4](0.0, 0.0, 0.0, 0.0);
  for (uint c0 = 0u; c0 < DH; c0 += 16u) {
    for (uint e = tid; e < 512u; e += 256u) {
      uint r = e / 16u, cc = e % 16u, c = c0 + cc;
      uint i = i0 + r, j = j0 + r;
      qs[cc * 32u + r] = (i < TQ && c < DH) ? act[Q_OFF + i * LDQ + z * QH + c] : 0.0;
      ks[cc * 32u + r] = (j < TK && c < DH) ? src[K_OFF + z * KH + j * LDK + c] : 0.0;
    }
    memoryBarrierShared(); barrier();
    for (uint cc = 0u; cc < 16u; ++cc) {
      float a0 = qs[cc * 32u + ty], a1 = qs[cc * 32u + ty + 16u];
      float b0 = ks[cc * 32u + tx], b1 = ks[cc * 32u + tx + 16u];
      acc[0] += a0 * b0;
      acc[1] += a0 * b1;
      acc[2] += a1 * b0;
      acc[3] += a1 * b1;
    }
    memoryBarrierShared(); barrier();
  }
  for (uint a = 0u; a < 2u; ++a)
    for (uint b = 0u; b < 2u; ++b) {
      uint i = i0 + ty + 16u * a, j = j0 + tx + 16u * b;
      if (i < TQ && j < TK) sc[z * S_H + i * S_LD + j] = acc[a * 2u + b];
    }
}
)GLSL";

// Row softmax of S·scale over the first valid = min(TK, VB + i·VS) columns (kernels::softmax_rows); the rest 0.
// One work group per (head, query row).
const char* const kSoftmax = R"GLSL(
layout(local_size_x = 128) in;
layout(std430, binding = BIND_AUX) buffer Sc { float sc[]; };
)GLSL" LEWAM_GLES_BLOCK_SUM R"GLSL(
void main() {
  uint t = gl_LocalInvocationID.x;
  for (uint g = gl_WorkGroupID.x; g < ROWS; g += gl_NumWorkGroups.x) {
  uint z = g / TQ, i = g % TQ;
  uint base = z * S_H + i * S_LD;
  uint valid = min(TK, VB + i * VS);
  float m = neg_inf();
  for (uint j = t; j < valid; j += 128u) m = max(m, sc[base + j] * SCALE);
  m = block_max(m);
  float s = 0.0;
  for (uint j = t; j < valid; j += 128u) s += exp(sc[base + j] * SCALE - m);
  float inv = 1.0 / block_sum(s);
  for (uint j = t; j < TK; j += 128u) sc[base + j] = j < valid ? exp(sc[base + j] * SCALE - m) * inv : 0.0;
  memoryBarrierShared(); barrier();
  }
}
)GLSL";

// O[i][z·OH + c] = Σ_j P[z][i][j] · V[j][c], V in binding 1 at V_OFF + z·VH + j·LDV + c. 32×32 tile (rows × dh
// columns), keys in chunks of 16; keys past the tile's last valid one (causal rows) are skipped (their P is 0).
const char* const kAttnPv = R"GLSL(
layout(local_size_x = 16, local_size_y = 16, local_size_z = 1) in;
layout(std430, binding = BIND_ACT) buffer Act { float act[]; };
layout(std430, binding = BIND_SRC) readonly buffer Src { float src[]; };
layout(std430, binding = BIND_AUX) readonly buffer Sc { float sc[]; };
shared float ps[16 * 32];
shared float vs[16 * 32];
void main() {
  uint tx = gl_LocalInvocationID.x, ty = gl_LocalInvocationID.y, tid = ty * 16u + tx;
  uint z = gl_WorkGroupID.z;
  uint c0 = gl_WorkGroupID.x * 32u, i0 = gl_WorkGroupID.y * 32u;
  uint last = min(TQ - 1u, i0 + 31u);
  uint jend = min(TK, VB + last * VS);
  float acc[4] = float[4](0.0, 0.0, 0.0, 0.0);
  for (uint j0 = 0u; j0 < jend; j0 += 16u) {
    for (uint e = tid; e < 512u; e += 256u) {
      uint r = e / 16u, jj = e % 16u, j = j0 + jj;
      uint i = i0 + r;
      ps[jj * 32u + r] = (i < TQ && j < jend) ? sc[z * S_H + i * S_LD + j] : 0.0;
      uint c = c0 + (e % 32u);
      uint jv = j0 + e / 32u;
      vs[(e / 32u) * 32u + (e % 32u)] = (jv < jend && c < DH) ? src[V_OFF + z * VH + jv * LDV + c] : 0.0;
    }
    memoryBarrierShared(); barrier();
    for (uint jj = 0u; jj < 16u; ++jj) {
      float a0 = ps[jj * 32u + ty], a1 = ps[jj * 32u + ty + 16u];
      float b0 = vs[jj * 32u + tx], b1 = vs[jj * 32u + tx + 16u];
      acc[0] += a0 * b0;
      acc[1] += a0 * b1;
      acc[2] += a1 * b0;
      acc[3] += a1 * b1;
    }
    memoryBarrierShared(); barrier();
  }
  for (uint a = 0u; a < 2u; ++a)
    for (uint b = 0u; b < 2u; ++b) {
      uint i = i0 + ty + 16u * a, c = c0 + tx + 16u * b;
      if (i < TQ && c < DH) act[O_OFF + i * LDO + z * OH + c] = acc[a * 2u + b];
    }
}
)GLSL";

// RMSNorm over the full inner width I of q (group y = 0, weights QW) or k (y = 1, weights KW) of one token, then
// the 3-axis rotate-half RoPE of every head with table row TOK0 + token (kernels::rmsnorm + kernels::rope).
const char* const kQkNormRope = R"GLSL(
layout(local_size_x = 128) in;
layout(std430, binding = BIND_ACT) buffer Act { float act[]; };
layout(std430, binding = BIND_PARAMS) readonly buffer Par { float par[]; };
)GLSL" LEWAM_GLES_BLOCK_SUM R"GLSL(
void main() {
  uint row = gl_WorkGroupID.x;
  uint which = gl_WorkGroupID.y;
  uint t = gl_LocalInvocationID.x;
  uint base = QKV_OFF + row * LD + which * I;
  uint w_off = which == 0u ? QW_OFF : KW_OFF;
  float ss = 0.0;
  for (uint j = t; j < I; j += 128u) {
    float v = act[base + j];
    ss += v * v;
  }
  float r = 1.0 / sqrt(block_sum(ss) / float(I) + EPS);
  uint half_dh = DH / 2u;
  uint ht = RDT / 2u, hh = RDH / 2u;
  uint tab = (TOK0 + row) * TAB_LD;
  for (uint p = t; p < HEADS * half_dh; p += 128u) {
    uint h = p / half_dh, pj = p % half_dh;
    uint off, j, half_chunk;
    if (pj < ht) {
      off = 0u; j = pj; half_chunk = ht;
    } else if (pj < ht + hh) {
      off = RDT; j = pj - ht; half_chunk = hh;
    } else {
      off = RDT + RDH; j = pj - ht - hh; half_chunk = RDW / 2u;
    }
    uint e1 = h * DH + off + j, e2 = e1 + half_chunk;
    float x1 = act[base + e1] * r * par[w_off + e1];
    float x2 = act[base + e2] * r * par[w_off + e2];
    float c = par[COS_OFF + tab + pj], s = par[SIN_OFF + tab + pj];
    act[base + e1] = x1 * c - x2 * s;
    act[base + e2] = x2 * c + x1 * s;
  }
}
)GLSL";

// K and V of T tokens (qkv columns [I, 2I) and [2I, 3I)) → cache slots [TOK0, TOK0 + T) of one layer. Cache
// layout per layer: K [heads][cap][dh], then V [heads][cap][dh].
const char* const kKvWrite = R"GLSL(
layout(local_size_x = 256) in;
layout(std430, binding = BIND_ACT) readonly buffer Act { float act[]; };
layout(std430, binding = BIND_AUX) buffer Kv { float kv[]; };
void main() {
  uint e = group_index() * 256u + gl_LocalInvocationID.x;
  if (e >= 2u * T * I) return;
  uint which = e / (T * I), rem = e % (T * I);
  uint t = rem / I, col = rem % I;
  uint h = col / DH, c = col % DH;
  kv[LAYER_OFF + which * HEADS * CAP * DH + h * CAP * DH + (TOK0 + t) * DH + c] =
      act[QKV_OFF + t * LD + (1u + which) * I + col];
}
)GLSL";

// x += dt · v over n floats.
const char* const kAxpy = R"GLSL(
layout(local_size_x = 256) in;
layout(std430, binding = BIND_ACT) buffer Act { float act[]; };
void main() {
  uint e = group_index() * 256u + gl_LocalInvocationID.x;
  if (e >= N) return;
  act[X_OFF + e] = act[X_OFF + e] + DT * act[V_OFF + e];
}
)GLSL";

// RTC guided step: w[r] == 0 → x += dt·v; else x̂ = x − σ·v, v' = v − g·w[r]·(y − x̂), x += dt·v'.
const char* const kGuided = R"GLSL(
layout(local_size_x = 256) in;
layout(std430, binding = BIND_ACT) buffer Act { float act[]; };
void main() {
  uint e = group_index() * 256u + gl_LocalInvocationID.x;
  if (e >= ROWS * COLS) return;
  uint r = e / COLS, j = e % COLS;
  uint xi = X_OFF + r * LDX + j;
  float x = act[xi], v = act[V_OFF + r * LDV + j];
  float w = act[W_OFF + r];
  if (w == 0.0) {
    act[xi] = x + DT * v;
    return;
  }
  float gw = G * w;
  float xhat = x - SIGMA * v;
  float vg = v - gw * (act[Y_OFF + r * LDY + j] - xhat);
  act[xi] = x + DT * vg;
}
)GLSL";

// buf[OFF + i] = VALUE for i < N (zeroing the activations and the K/V cache in create()).
const char* const kFill = R"GLSL(
layout(local_size_x = 256) in;
layout(std430, binding = BIND_ACT) buffer Act { float act[]; };
void main() {
  uint e = group_index() * 256u + gl_LocalInvocationID.x;
  if (e >= N) return;
  act[OFF + e] = VALUE;
}
)GLSL";

const KernelSource kSources[kKernelCount] = {
    {"gemm_f32_m64", "#define BF16 0\n#define TM 64\n", &GemmArgs::names, kGemm},
    {"gemm_f32_m16", "#define BF16 0\n#define TM 16\n", &GemmArgs::names, kGemm},
    {"gemm_bf16_m64", "#define BF16 1\n#define TM 64\n", &GemmArgs::names, kGemm},
    {"gemm_bf16_m16", "#define BF16 1\n#define TM 16\n", &GemmArgs::names, kGemm},
    {"layernorm", "", &LayernormArgs::names, kLayernorm},
    {"fuse_accumulate", "", &FuseArgs::names, kFuse},
    {"cond_embed", "", &CondEmbedArgs::names, kCondEmbed},
    {"add_table", "", &AddTableArgs::names, kAddTable},
    {"patchify", "", &PatchifyArgs::names, kPatchify},
    {"attn_scores", "", &AttnScoresArgs::names, kAttnScores},
    {"softmax", "", &SoftmaxArgs::names, kSoftmax},
    {"attn_pv", "", &AttnPvArgs::names, kAttnPv},
    {"qk_norm_rope", "", &QkNormRopeArgs::names, kQkNormRope},
    {"kv_write", "", &KvWriteArgs::names, kKvWrite},
    {"axpy", "", &AxpyArgs::names, kAxpy},
    {"guided_update", "", &GuidedArgs::names, kGuided},
    {"fill", "", &FillArgs::names, kFill},
};

}  // namespace

const KernelSource& kernel_source(Kernel k) { return kSources[static_cast<size_t>(k)]; }
const char* kernel_preamble() { return kCommon; }

std::string kernel_arg_defines(const KernelArgNames& args) {
  std::string out = "uniform uint u[" + std::to_string(kMaxUintArgs) + "];\n";
  for (int i = 0; i < args.nu; ++i) out += std::string("#define ") + args.u[i] + " u[" + std::to_string(i) + "]\n";
  if (args.nf > 0) out += "uniform float uf[" + std::to_string(kMaxFloatArgs) + "];\n";
  for (int i = 0; i < args.nf; ++i) out += std::string("#define ") + args.f[i] + " uf[" + std::to_string(i) + "]\n";
  return out;
}

}  // namespace lewam::model::gles
