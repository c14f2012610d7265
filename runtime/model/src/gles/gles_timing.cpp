// StageTimer: the segments of the graph's stages timed with GPU queries or glFinish (gles_timing.h).
#include "gles_timing.h"

#include <GLES2/gl2ext.h>

#include <algorithm>

namespace lewam::model::gles {

const char* timing_mode_name(TimingMode m) {
  switch (m) {
    case TimingMode::off: return "off";
    case TimingMode::query: return "timer queries (GL_EXT_disjoint_timer_query)";
    case TimingMode::finish: return "glFinish per stage (host clock)";
  }
  return "?";
}

void StageTimer::init(const GlesContext& ctx) noexcept {
  ext_ = &ctx.ext();
  if (!ctx.caps().timer_query) return;
  gen_queries(2 * kMaxSegments, queries_);
  have_queries_ = true;
  timestamps_ = ctx.caps().timestamp_bits > 0;
  mode_ = TimingMode::query;
}

void StageTimer::destroy() noexcept {
  if (!have_queries_ || !ext_ || !ext_->delete_queries) return;
  if (query_open_) ext_->end_query(GL_TIME_ELAPSED_EXT);
  query_open_ = false;
  ext_->delete_queries(2 * kMaxSegments, queries_);
  have_queries_ = false;
}

bool StageTimer::set_mode(TimingMode m) noexcept {
  if (m == TimingMode::query && !have_queries_) return false;
  close_segment();
  mode_ = m;
  new_record();
  return true;
}

void StageTimer::new_record() noexcept {
  close_segment();
  nseg_ = 0;
  overflow_ = false;
  host_pre_ns_ = 0;
  disjoint_ = false;
  if (mode_ == TimingMode::query) {
    GLint stale = 0;
    glGetIntegerv(GL_GPU_DISJOINT_EXT, &stale);  // clears an event of the work before this record
  }
}

void StageTimer::begin_stage(Stage s, int step) noexcept {
  if (mode_ == TimingMode::off) return;
  if (s == Stage::preprocess) {
    new_record();
  } else if (open_ && s == seg_stage_[nseg_ - 1] && step == seg_step_[nseg_ - 1]) {
    op();  // the same stage announced again (e.g. each encoder layer): the segment goes on
    return;
  }
  close_segment();
  if (overflow_) return;
  if (nseg_ >= kMaxSegments) {
    overflow_ = true;
    return;
  }
  open_segment(s, step);
}

void StageTimer::open_segment(Stage s, int step) noexcept {
  const int i = nseg_++;
  seg_stage_[i] = s;
  seg_step_[i] = static_cast<int16_t>(std::clamp(step, -1, 32767));
  seg_ns_[i] = 0;
  open_ = true;
  paused_ = false;
  if (mode_ == TimingMode::query && timestamps_) {
    ext_->query_counter(queries_[2 * i], GL_TIMESTAMP_EXT);
  } else if (mode_ == TimingMode::query) {
    ext_->begin_query(GL_TIME_ELAPSED_EXT, queries_[i]);
    query_open_ = true;
  } else {
    seg_start_ = Clock::now();
  }
}

void StageTimer::close_segment() noexcept {
  if (!open_) return;
  const int i = nseg_ - 1;
  if (mode_ == TimingMode::query && timestamps_) {
    if (!paused_) ext_->query_counter(queries_[2 * i + 1], GL_TIMESTAMP_EXT);  // paused: written at the wait
  } else if (mode_ == TimingMode::query) {
    if (query_open_) ext_->end_query(GL_TIME_ELAPSED_EXT);
    query_open_ = false;
  } else if (mode_ == TimingMode::finish && !paused_) {
    glFinish();
    seg_ns_[i] += std::chrono::duration_cast<std::chrono::nanoseconds>(Clock::now() - seg_start_).count();
  }
  open_ = false;
  paused_ = false;
}

void StageTimer::host_wait() noexcept {
  if (mode_ == TimingMode::off || !open_ || paused_) return;
  const int i = nseg_ - 1;
  if (mode_ == TimingMode::query && timestamps_) {
    // Flushed now, so that a driver holding commands until the next submission does not record the idle time
    // after this wait into the segment. Rewritten when the segment goes on.
    ext_->query_counter(queries_[2 * i + 1], GL_TIMESTAMP_EXT);
    glFlush();
  } else if (mode_ == TimingMode::finish) {
    seg_ns_[i] += std::chrono::duration_cast<std::chrono::nanoseconds>(Clock::now() - seg_start_).count();
  }
  // elapsed: the query stays open over the wait (the GPU's own clock)
  paused_ = true;
}

void StageTimer::resume() noexcept {
  paused_ = false;
  if (mode_ == TimingMode::finish) seg_start_ = Clock::now();
}

void StageTimer::add_host_preprocess(Clock::duration d) noexcept {
  if (mode_ == TimingMode::query) host_pre_ns_ += std::chrono::duration_cast<std::chrono::nanoseconds>(d).count();
}

// Per segment, ns, from the query results (waiting for them); false on a disjoint GPU event.
bool StageTimer::read_query_times(int64_t* ns) noexcept {
  for (int i = 0; i < nseg_; ++i) {
    if (timestamps_) {
      GLuint64 start = 0, end = 0;
      ext_->get_query_objectui64v(queries_[2 * i], GL_QUERY_RESULT_EXT, &start);
      ext_->get_query_objectui64v(queries_[2 * i + 1], GL_QUERY_RESULT_EXT, &end);
      ns[i] = end >= start ? static_cast<int64_t>(end - start) : 0;
    } else {
      GLuint64 t = 0;
      ext_->get_query_objectui64v(queries_[i], GL_QUERY_RESULT_EXT, &t);
      ns[i] = static_cast<int64_t>(t);
    }
  }
  GLint disjoint = 0;
  glGetIntegerv(GL_GPU_DISJOINT_EXT, &disjoint);  // a power or clock event: these results are not comparable
  if (disjoint) disjoint_ = true;
  return !disjoint_;
}

const char* StageTimer::method() const noexcept {
  if (mode_ != TimingMode::query) return timing_mode_name(mode_);
  return timestamps_ ? "timestamp queries (GL_EXT_disjoint_timer_query)"
                     : "time-elapsed queries (GL_EXT_disjoint_timer_query)";
}

const GpuStageTimings& StageTimer::collect() noexcept {
  last_ = GpuStageTimings{};
  last_.method = method();
  if (mode_ == TimingMode::off) return last_;
  close_segment();
  int64_t query_ns[kMaxSegments];
  const bool queries = mode_ == TimingMode::query;
  last_.valid = nseg_ > 0 && !overflow_;
  if (queries && !read_query_times(query_ns)) last_.valid = false;
  for (int i = 0; i < nseg_; ++i) {
    const Stage s = seg_stage_[i];
    if (s == Stage::preprocess && queries) continue;  // host time below
    const int64_t ns = queries ? query_ns[i] : seg_ns_[i];
    last_.stage_ns[static_cast<size_t>(s)] += ns;
    const int k = seg_step_[i];
    if (s == Stage::steps && k >= 0 && k < 64) {
      last_.step_ns[k] += ns;
      last_.steps = std::max(last_.steps, k + 1);
    }
  }
  if (queries) last_.stage_ns[static_cast<size_t>(Stage::preprocess)] = host_pre_ns_;
  for (int64_t v : last_.stage_ns) last_.total_ns += v;
  return last_;
}

}  // namespace lewam::model::gles
