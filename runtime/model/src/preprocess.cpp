#include "preprocess.h"

#include <algorithm>
#include <cstring>

#include "lewam/kernels/kernels.h"
#include "lewam/kernels/pack.h"
#include "lewam/model/limits.h"
#include "lewam/image_view.h"
#include "resize.h"

namespace lewam::model {

using kernels::ThreadPool;

namespace {
size_t r16(size_t n) { return (n + 15) / 16 * 16; }
}  // namespace

CpuPreprocessor::CpuPreprocessor(const ModelConfig& cfg, int threads)
    : cfg_(cfg), threads_(std::clamp(threads, 1, kMaxThreads)) {
  const auto& c = cfg.canvas;
  const size_t S = cfg.encoder.image_size;
  auto axis = [](size_t in_max, size_t out) { return out * (2 + resize_taps_max(in_max, out)); };
  const size_t head = axis(kMaxCameraWidth, c.head_w) + axis(kMaxCameraHeight, c.head_h);
  const size_t wrist = axis(kMaxCameraWidth, c.wrist_w) + axis(kMaxCameraHeight, c.wrist_h);
  const size_t enc = axis(c.canvas_w, S) + axis(c.canvas_h, S);
  const size_t canvas = r16(size_t{3} * c.canvas_h * c.canvas_w);
  const size_t tables = r16(std::max({head, wrist, enc}));
  ring_rows_ = std::max({resize_taps_max(kMaxCameraHeight, c.head_h), resize_taps_max(kMaxCameraHeight, c.wrist_h),
                         resize_taps_max(c.canvas_h, S)});
  ring_width_ = std::max({static_cast<size_t>(c.head_w), static_cast<size_t>(c.wrist_w), S});
  // ring rows, then the row tags (int64 each = 2 floats)
  ring_stride_ = r16(ring_rows_ * ring_width_) + r16(2 * ring_rows_);
  ring_offset_ = canvas + tables;
  floats_ = ring_offset_ + ring_stride_ * static_cast<size_t>(threads_);
  scratch_.reset(new float[floats_]());
  canvas_ = scratch_.get();
  tables_ = scratch_.get() + canvas;
  for (int i = 0; i < 256; ++i) u8_to_unit_[i] = static_cast<float>(i) / 255.0f;
}

template <class F>
void CpuPreprocessor::par(size_t work, F fn) {
  if (!pool_ || work < min_work_ || pool_->size() == 1 || pool_->size() > threads_)
    fn(0, 1);
  else
    pool_->run(fn);
}

void CpuPreprocessor::resize_camera(const ImageView& im, size_t out_h, size_t out_w, size_t row0, size_t col0) {
  const size_t in_w = static_cast<size_t>(im.width), in_h = static_cast<size_t>(im.height);
  AxisTable tx, ty;
  const size_t taps_x = resize_taps_max(kMaxCameraWidth, out_w);
  const size_t taps_y = resize_taps_max(kMaxCameraHeight, out_h);
  build_axis_table(in_w, out_w, taps_x, tables_, tx);
  build_axis_table(in_h, out_h, taps_y, tables_ + axis_table_floats(out_w, taps_x), ty);
  const size_t CH = cfg_.canvas.canvas_h, CW = cfg_.canvas.canvas_w;
  float* canvas = canvas_;
  const float* lut = u8_to_unit_;
  par(out_h * out_w * 3 * (tx.identity() ? 1 : taps_x) * (ty.identity() ? 1 : taps_y), [&](int tid, int nt) {
    size_t r0, r1;
    ThreadPool::split(out_h, tid, nt, 1, r0, r1);
    for (size_t c = 0; c < 3; ++c) {
      auto src = [&](size_t y, size_t x) {
        return lut[im.data[y * static_cast<size_t>(im.stride_bytes) + 3 * x + c]];
      };
      float* rg = ring(tid);
      resize_plane(src, ty, tx, canvas + c * CH * CW + row0 * CW + col0, CW, r0, r1, rg,
                   reinterpret_cast<int64_t*>(rg + r16(ring_rows_ * ring_width_)));
    }
  });
}

void CpuPreprocessor::run(const ImageView& head, const ImageView& left, const ImageView& right, float* out,
                          kernels::ThreadPool* pool, size_t min_parallel_work) noexcept {
  pool_ = pool;
  min_work_ = min_parallel_work;
  const auto& cv = cfg_.canvas;
  resize_camera(head, cv.head_h, cv.head_w, 0, 0);
  resize_camera(left, cv.wrist_h, cv.wrist_w, cv.head_h, 0);
  resize_camera(right, cv.wrist_h, cv.wrist_w, cv.head_h, cv.wrist_w);
  // clamp, (x − mean)/std, with the bf16 round trips of the reference when the weights are bf16
  float* canvas = canvas_;
  const size_t n = 3 * size_t{cv.canvas_h} * cv.canvas_w;
  const float mean = cfg_.encoder.image_mean, stdv = cfg_.encoder.image_std;
  const bool bf = cfg_.weight_dtype == WeightDtype::bf16;
  par(n * 4, [&](int tid, int nt) {
    size_t i0, i1;
    ThreadPool::split(n, tid, nt, 64, i0, i1);
    for (size_t i = i0; i < i1; ++i) {
      float v = canvas[i];
      if (bf) v = kernels::bf16_to_f32(kernels::f32_to_bf16(v));
      v = std::min(std::max(v, 0.0f), 1.0f);
      v = (v - mean) / stdv;
      if (bf) v = kernels::bf16_to_f32(kernels::f32_to_bf16(v));
      canvas[i] = v;
    }
  });
  // resize canvas → S×S
  const size_t S = cfg_.encoder.image_size;
  AxisTable tx, ty;
  const size_t taps_x = resize_taps_max(cv.canvas_w, S), taps_y = resize_taps_max(cv.canvas_h, S);
  build_axis_table(cv.canvas_w, S, taps_x, tables_, tx);
  build_axis_table(cv.canvas_h, S, taps_y, tables_ + axis_table_floats(S, taps_x), ty);
  const size_t CH = cv.canvas_h, CW = cv.canvas_w;
  par(S * S * 3 * taps_x * taps_y, [&](int tid, int nt) {
    size_t r0, r1;
    ThreadPool::split(S, tid, nt, 1, r0, r1);
    for (size_t c = 0; c < 3; ++c) {
      const float* plane = canvas + c * CH * CW;
      auto src = [&](size_t y, size_t x) { return plane[y * CW + x]; };
      float* rg = ring(tid);
      resize_plane(src, ty, tx, out + c * S * S, S, r0, r1, rg,
                   reinterpret_cast<int64_t*>(rg + r16(ring_rows_ * ring_width_)));
    }
  });
  pool_ = nullptr;
}

}  // namespace lewam::model
