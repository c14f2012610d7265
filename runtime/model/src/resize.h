// PyTorch's antialiased bilinear resize (interpolate(mode="bilinear", align_corners=False, antialias=True)) on the
// CPU in fp32, reproduced op by op (docs/model.md §3.2): scale, centre, support and weights in fp32,
// separable with the width pass first, an axis whose size does not change is skipped.
#pragma once

#include <cstddef>
#include <cstdint>

namespace lewam::model {

struct AxisTable {
  size_t in = 0, out = 0, taps = 0;  // taps = weights stored per output index
  int32_t* lo = nullptr;             // [out] first source index
  int32_t* count = nullptr;          // [out] source indices used
  float* w = nullptr;                // [out][taps] normalised weights
  bool identity() const { return in == out; }
};

// Most taps an output index can need on an axis of input length <= in_max resized to out (support = max(in/out, 1);
// taps <= 2·support + 2, plus one for the truncation at both ends of the window).
size_t resize_taps_max(size_t in_max, size_t out);

// Floats of scratch one table needs.
inline size_t axis_table_floats(size_t out, size_t taps) { return out * (2 + taps); }
// Builds the table in `scratch` (axis_table_floats(out, taps) floats). Returns false if a window exceeds taps.
bool build_axis_table(size_t in, size_t out, size_t taps, float* scratch, AxisTable& t);

// dst[i][j] for output rows [r0, r1) of one plane; src(y, x) returns the fp32 source sample. ring holds
// ty.taps rows of tx.out floats and tags ty.taps ints (per-thread scratch): width-pass rows are computed once and
// reused by the overlapping height windows (the windows' starts never decrease, so taps rows suffice).
template <class Src>
void resize_plane(const Src& src, const AxisTable& ty, const AxisTable& tx, float* dst, size_t ldd, size_t r0,
                  size_t r1, float* ring, int64_t* tags) {
  auto hpass = [&](size_t y, float* out) {
    for (size_t j = 0; j < tx.out; ++j) {
      if (tx.identity()) {
        out[j] = src(y, j);
        continue;
      }
      const float* w = tx.w + j * tx.taps;
      const size_t x0 = static_cast<size_t>(tx.lo[j]);
      float acc = src(y, x0) * w[0];
      for (int32_t t = 1; t < tx.count[j]; ++t) acc += src(y, x0 + static_cast<size_t>(t)) * w[t];
      out[j] = acc;
    }
  };
  if (ty.identity()) {
    for (size_t i = r0; i < r1; ++i) hpass(i, dst + i * ldd);
    return;
  }
  const size_t rows = ty.taps;
  for (size_t s = 0; s < rows; ++s) tags[s] = -1;
  for (size_t i = r0; i < r1; ++i) {
    const size_t y0 = static_cast<size_t>(ty.lo[i]);
    const size_t cnt = static_cast<size_t>(ty.count[i]);
    for (size_t t = 0; t < cnt; ++t) {
      const size_t y = y0 + t, slot = y % rows;
      if (tags[slot] != static_cast<int64_t>(y)) {
        hpass(y, ring + slot * tx.out);
        tags[slot] = static_cast<int64_t>(y);
      }
    }
    const float* w = ty.w + i * ty.taps;
    float* out = dst + i * ldd;
    const float* first = ring + (y0 % rows) * tx.out;
    for (size_t j = 0; j < tx.out; ++j) out[j] = first[j] * w[0];
    for (size_t t = 1; t < cnt; ++t) {
      const float* row = ring + ((y0 + t) % rows) * tx.out;
      const float wt = w[t];
      for (size_t j = 0; j < tx.out; ++j) out[j] += row[j] * wt;
    }
  }
}

}  // namespace lewam::model
