// GPU time per graph stage for the GLES backend (docs/gles.md, "Per-stage GPU times").
//
// The graph announces each stage where it begins (Backend::begin_stage); the ops from one announcement to the next
// are a segment, and a record holds the segments from a preprocess announcement on (an infer() and the
// predict_future() calls after it). Three ways to time a segment:
//   query, timestamps   glQueryCounterEXT(GL_TIMESTAMP_EXT) where the segment starts and where it ends (the next
//                       announcement, or a host wait): the GPU's clock, no stall
//   query, elapsed      a GL_TIME_ELAPSED_EXT query around the segment, where the driver's timestamps have no bits
//                       (GL_QUERY_COUNTER_BITS_EXT = 0)
//   finish              glFinish where the segment ends and the host clock (a stall per segment; for drivers
//                       without GL_EXT_disjoint_timer_query)
// Preprocessing runs on the CPU: its time is the host's (CPU preprocessing + upload) in every mode.
//
// Every call except init() and collect()'s result reads is allocation-free and expects the context current.
#pragma once

#include <chrono>
#include <cstdint>

#include "gles_context.h"
#include "lewam/policy.h"

namespace lewam::model::gles {

enum class TimingMode : uint8_t {
  off,
  query,   // GL_EXT_disjoint_timer_query (the default where the driver has it)
  finish,  // glFinish at every stage change and the host clock
};
const char* timing_mode_name(TimingMode m);

class StageTimer {
 public:
  // An inference needs about 2 · encoder layers + Euler steps + 6 segments; a record with more stops being timed
  // (valid = false) rather than allocate.
  static constexpr int kMaxSegments = 512;

  StageTimer() = default;
  StageTimer(const StageTimer&) = delete;
  StageTimer& operator=(const StageTimer&) = delete;

  // Creates the query objects where the context has GL_EXT_disjoint_timer_query; the mode is then query, else off.
  // Context current.
  void init(const GlesContext& ctx) noexcept;
  // Deletes the query objects (context current).
  void destroy() noexcept;
  bool has_queries() const noexcept { return have_queries_; }
  // false when the mode cannot be used here (query without the extension). Starts a new, empty record.
  bool set_mode(TimingMode m) noexcept;
  TimingMode mode() const noexcept { return mode_; }

  // The ops from here on belong to stage s (step: the Euler step's index, -1 for the other stages). A preprocess
  // announcement starts a new record.
  void begin_stage(Stage s, int step) noexcept;
  // Every op that queues GPU work calls it: the segment a host wait paused goes on (a download, which only reads,
  // does not).
  void op() noexcept {
    if (paused_) resume();
  }
  // A host wait (sync, download) that found the GPU work so far done: the open segment's time is taken up to here,
  // so the idle time until the next op is not counted in it.
  void host_wait() noexcept;
  // CPU preprocessing + upload, host time of the current record.
  void add_host_preprocess(std::chrono::steady_clock::duration d) noexcept;
  // The current record's times: closes the open segment and waits for its query results. Calling it again (after
  // further announced stages, e.g. a predict_future) recomputes the whole record.
  const GpuStageTimings& collect() noexcept;

 private:
  using Clock = std::chrono::steady_clock;
  void open_segment(Stage s, int step) noexcept;
  void close_segment() noexcept;
  void resume() noexcept;
  void new_record() noexcept;
  bool read_query_times(int64_t* ns) noexcept;
  const char* method() const noexcept;

  const GlExt* ext_ = nullptr;
  TimingMode mode_ = TimingMode::off;
  bool have_queries_ = false;
  bool timestamps_ = false;  // timer queries as timestamps (GL_QUERY_COUNTER_BITS_EXT > 0), else time elapsed
  GLuint queries_[2 * kMaxSegments] = {};  // timestamps: start and end of each segment; elapsed: one per segment
  Stage seg_stage_[kMaxSegments] = {};
  int16_t seg_step_[kMaxSegments] = {};
  int64_t seg_ns_[kMaxSegments] = {};  // finish mode: measured on the host
  int nseg_ = 0;
  bool open_ = false;        // segment nseg_ − 1 takes the ops
  bool paused_ = false;      // a host wait ended the open segment's time; the next op resumes it
  bool query_open_ = false;  // elapsed: the open segment's query has begun
  bool overflow_ = false;    // more than kMaxSegments: the record is not timed
  bool disjoint_ = false;    // GL_GPU_DISJOINT_EXT was seen for this record (reading the flag clears it)
  Clock::time_point seg_start_{};
  int64_t host_pre_ns_ = 0;
  GpuStageTimings last_{};
};

}  // namespace lewam::model::gles
