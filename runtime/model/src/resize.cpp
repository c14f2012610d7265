#include "resize.h"

#include <algorithm>

namespace lewam::model {

bool build_axis_table(size_t in, size_t out, size_t taps, float* scratch, AxisTable& t) {
  t.in = in;
  t.out = out;
  t.taps = taps;
  t.lo = reinterpret_cast<int32_t*>(scratch);
  t.count = reinterpret_cast<int32_t*>(scratch + out);
  t.w = scratch + 2 * out;
  if (in == out) return true;
  // Same types as PyTorch's _compute_weights_aa with scalar_t = float.
  const float scale = static_cast<float>(in) / static_cast<float>(out);
  const float support = scale >= 1.0f ? scale : 1.0f;  // (interp_size/2)·max(scale, 1), interp_size = 2
  const float invscale = scale >= 1.0f ? 1.0f / scale : 1.0f;
  for (size_t i = 0; i < out; ++i) {
    const float center = static_cast<float>(static_cast<double>(scale) * (static_cast<double>(i) + 0.5));
    const int64_t xmin = std::max<int64_t>(static_cast<int64_t>(static_cast<double>(center - support) + 0.5), 0);
    const int64_t xsize =
        std::min<int64_t>(static_cast<int64_t>(static_cast<double>(center + support) + 0.5), static_cast<int64_t>(in)) -
        xmin;
    if (xsize < 1 || static_cast<size_t>(xsize) > taps) return false;
    float* w = t.w + i * taps;
    float total = 0.0f;
    for (int64_t j = 0; j < xsize; ++j) {
      const float d = static_cast<float>(j + xmin) - center;
      float x = static_cast<float>((static_cast<double>(d) + 0.5) * static_cast<double>(invscale));
      if (x < 0.0f) x = -x;
      const float v = x < 1.0f ? 1.0f - x : 0.0f;
      w[j] = v;
      total += v;
    }
    for (int64_t j = 0; j < xsize; ++j)
      if (total != 0.0f) w[j] /= total;
    for (size_t j = static_cast<size_t>(xsize); j < taps; ++j) w[j] = 0.0f;
    t.lo[i] = static_cast<int32_t>(xmin);
    t.count[i] = static_cast<int32_t>(xsize);
  }
  return true;
}

size_t resize_taps_max(size_t in_max, size_t out) {
  if (out == 0) return 1;
  const size_t s = (in_max + out - 1) / out;
  return 2 * std::max<size_t>(s, 1) + 3;
}

}  // namespace lewam::model
