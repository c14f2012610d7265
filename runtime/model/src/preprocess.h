// CPU image preprocessing shared by the backends (docs/model.md §3): the three RGB8 camera images →
// the [3][S][S] f32 encoder input. Triplet canvas (head on top, the two wrists side by side below, each resized with
// PyTorch's antialiased bilinear resize), clamp to [0, 1], (x − mean)/std with the bf16 round trips of the reference
// for bf16 weight files, then the antialiased resize of the canvas to S×S.
//
// The preprocessor owns its buffers (canvas, resize tables, one resize ring per thread), allocated once in the
// constructor; run() allocates nothing. With a pool, rows are split across its threads (results do not depend on
// the thread count).
#pragma once

#include <cstddef>
#include <memory>

#include "lewam/format/model_config.h"
#include "lewam/kernels/thread_pool.h"

namespace lewam {
struct ImageView;
}

namespace lewam::model {

class CpuPreprocessor {
 public:
  // threads: the most threads of the pool run() will be given (one resize ring each).
  explicit CpuPreprocessor(const ModelConfig& cfg, int threads = 1);
  // Images already checked (4:3, ≤ kMaxCamera*, stride ≥ 3·width). out: 3·S·S floats. pool may be null (the
  // caller's thread only); a region with less than min_parallel_work multiply-adds runs on the caller.
  void run(const ImageView& head, const ImageView& left, const ImageView& right, float* out,
           kernels::ThreadPool* pool, size_t min_parallel_work) noexcept;
  size_t memory_bytes() const noexcept { return floats_ * sizeof(float); }

 private:
  template <class F>
  void par(size_t work, F fn);
  void resize_camera(const ImageView& im, size_t out_h, size_t out_w, size_t row0, size_t col0);
  float* ring(int tid) const { return scratch_.get() + ring_offset_ + static_cast<size_t>(tid) * ring_stride_; }

  ModelConfig cfg_;
  int threads_ = 1;
  size_t floats_ = 0;
  std::unique_ptr<float[]> scratch_;
  float* canvas_ = nullptr;
  float* tables_ = nullptr;
  size_t ring_offset_ = 0, ring_stride_ = 0, ring_rows_ = 0, ring_width_ = 0;
  kernels::ThreadPool* pool_ = nullptr;
  size_t min_work_ = 0;
  float u8_to_unit_[256] = {};
};

}  // namespace lewam::model
