// Telemetry: the loop and the inference thread push fixed-size records into lock-free SPSC rings; a writer thread
// drains them into CSV files (optional) and keeps the numbers for the end-of-rollout summary and the PNG timing plot
// (timing_plot.h, in lewam_control_plot). Every write is checked: the first failure of each file (its path and
// errno) is kept, the file is written no further, and files_status() reports it after stop().
//
// ticks.csv columns: t_s (since start), lateness_us, missed, queue_depth, chunk_id, action_index,
//   state (run/hold/stop/settle/sync_wait), safety_flags, fault_left, fault_right, feedback_age_us, work_us,
//   cmd_0..cmd_13, meas_0..meas_13 (SI: rad, gripper m), mode (async/async_tail/sync), boundary_jump_rad,
//   boundary_deviation_rad (both empty: no boundary)
// chunks.csv columns: chunk_id, t_obs_s, t_request_s, t_start_s, t_ready_s, latency_ms, status (ok / policy_error /
//   camera_stale / screened), guidance (none / async_prefix / sync_hold), guide_rows, guide_delay, then the
//   world-model monitor's score of the previous chunk's prediction against this row's observation (monitor.h):
//   monitor_k, monitor_expected_ms (k·P), monitor_actual_ms (the observation's offset from the predicting chunk's
//   action 0), surprise, comparable (1: within half a period of k·P), over_threshold (all empty: not scored),
//   screened_row (screened chunks: the first refused row)
// events.csv columns: t_s, kind, reason, reference_s, reaction_ms, arm, fault, value_ms, limit_ms, score, threshold,
//   target_row (the last three empty where they do not apply)
#pragma once

#include <array>
#include <atomic>
#include <cstdint>
#include <cstdio>
#include <string>
#include <thread>
#include <utility>
#include <vector>

#include "lewam/control/spsc_ring.h"
#include "lewam/control/watchdog.h"
#include "lewam/status.h"

namespace lewam::control {

// run: a chunk action was executed; hold: no action (queue empty / no chunk yet); settle: sync schedule, holding until
// the arms settle; sync_wait: sync schedule, holding while the requested chunk is computed; stop: the stop tick.
enum class TickState : uint8_t { run = 0, hold = 1, stop = 2, settle = 3, sync_wait = 4 };
const char* to_string(TickState s) noexcept;

struct TickRecord {
  int64_t t_sched_ns = 0;
  int64_t lateness_ns = 0;     // wake-up time − scheduled time
  uint32_t tick = 0;
  uint32_t missed = 0;         // ticks skipped before this one (overrun)
  int32_t chunk_id = 0;
  int16_t queue_depth = 0;     // actions left in the active chunk after this tick
  int16_t action_index = -1;
  TickState state = TickState::run;
  uint16_t safety_flags = 0;
  uint8_t fault[2] = {0, 0};
  int32_t work_us = 0;          // time spent in the tick (wake-up to end of the HAL command); the budget is 1 period
  int32_t feedback_age_us = -1; // age of the older of the two arms' newest joint feedback at this tick
  static constexpr uint8_t kModeAsync = 0, kModeSync = 1, kModeAsyncTail = 2;
  uint8_t mode = kModeAsync;    // in force: async, sync, or async executing the horizon's tail (ticks.csv async_tail)
  float boundary_jump = -1.0f;  // >= 0: first action of a new chunk; largest joint change from the previous action (rad)
  float boundary_deviation = -1.0f;  // ... and from the old chunk's action for this tick (what RTC makes small)
  float commanded[14] = {};
  float measured[14] = {};
};

// screened: the chunk was refused whole (a future target failed the joint limits or the geometry; never published).
enum class ChunkStatus : uint8_t { ok = 0, policy_error, camera_stale, screened };

struct ChunkRecord {
  uint32_t chunk_id = 0;
  ChunkStatus status = ChunkStatus::ok;
  uint8_t infer_status = 0;
  uint8_t guidance = 0;          // Chunk::Guidance
  int16_t guide_rows = 0, guide_delay = 0;
  int64_t t_obs_ns = 0, t_request_ns = 0, t_start_ns = 0, t_ready_ns = 0;
  // World-model monitor: the previous prediction scored against this observation (scored = false: none).
  bool scored = false, comparable = false, over_threshold = false;
  int16_t monitor_k = 0;
  int16_t screened_row = -1;
  float surprise = 0.0f;
  int64_t expected_offset_ns = 0, actual_offset_ns = 0;
};

struct Percentiles {
  double p50 = 0, p90 = 0, p95 = 0, p99 = 0, max = 0;
  size_t n = 0;
};
// Nearest-rank percentiles of a sample (copied, not modified).
Percentiles percentiles(std::vector<double> values);

struct Summary {
  double duration_s = 0;
  uint64_t ticks = 0, missed_ticks = 0, late_ticks = 0;  // late: lateness > period/2
  Percentiles lateness_ms;
  Percentiles work_ms;          // per-tick compute time (read state .. HAL command)
  Percentiles inference_ms;
  uint64_t chunks_published = 0, chunks_used = 0, chunks_skipped = 0, camera_skips = 0, policy_errors = 0;
  uint64_t actions_executed = 0, actions_skipped = 0, hold_ticks = 0;
  uint64_t safety_clamped = 0, safety_rate_limited = 0, safety_non_finite = 0;
  uint64_t safety_geometry = 0;  // targets rejected by the geometry check (not sent; the arm held)
  uint64_t chunks_screened = 0;  // chunks refused whole before their first action (screening)
  // World-model monitor.
  std::string monitor = "off";   // off / log / hold / stop
  double monitor_threshold = -1; // < 0: none
  uint64_t monitor_scored = 0, monitor_not_comparable = 0, monitor_over = 0;
  uint64_t monitor_skipped = 0;  // async future passes skipped: the next request was due before one could end
  Percentiles surprise;          // of the comparable scores
  bool monitor_held = false;
  uint64_t telemetry_dropped = 0;
  // Schedule and motion.
  std::string schedule = "auto";      // configured: async / sync / auto
  std::string final_mode = "async";   // in force at the end
  bool rtc = true;
  uint64_t guided_chunks = 0;
  uint64_t late_chunks = 0;           // guided chunks dropped for arriving past their guided prefix (re-requested)
  double async_s = 0, sync_s = 0;     // time per mode
  double tail_s = 0;                  // of async_s, executing the horizon's tail (auto)
  int64_t period_ns = 33'333'333;     // the loop's (to_text lists holds longer than two periods)
  uint64_t mode_switches = 0;
  uint64_t settle_ticks = 0, sync_wait_ticks = 0;
  double duty_cycle_pct = 0;          // share of ticks that executed a chunk action
  uint64_t boundaries = 0;            // chunk-to-chunk switches of the executed actions
  double max_jump_rad = 0, p95_jump_rad = 0;  // joints only, before the safety layer's rate limit
  double max_deviation_rad = 0, p95_deviation_rad = 0;  // first new action vs the old chunk's action for that tick
  StopReason stop_reason = StopReason::none;
  double stop_after_start_s = 0;
  std::vector<WatchdogEvent> events;
  int64_t start_ns = 0;
  std::string rt_report;
  std::string telemetry_error;        // non-empty: telemetry files that could not be written (path, call, errno)
  std::string to_text() const;
};

// Writes data[0, size) to path (created or truncated), checking fopen, fwrite, fflush and fclose. The error names
// the path, the call that failed and errno's text.
Status write_file(const std::string& path, const void* data, size_t size);

struct TelemetryOptions {
  std::string dir;          // empty: no files
  int64_t period_ns = 33'333'333;
  size_t tick_ring = 4096;  // ~136 s of backlog at 30 Hz
  size_t chunk_ring = 256;
  bool keep_series = true;  // keep lateness per tick / latency per chunk / ticks for the summary and the plot
  int64_t async_budget_ns = 0;  // drawn on the latency panel (schedule.h); 0: not drawn
  bool echo_schedule = false;   // print schedule switches to stderr (from the writer thread)
  double monitor_threshold = -1;  // drawn on the surprise panel (< 0: none)
};

class Telemetry {
 public:
  explicit Telemetry(const TelemetryOptions& options);
  ~Telemetry();
  Status start(int64_t start_ns);  // opens the CSV files (error names the path) and starts the writer thread
  void stop();                     // drains everything and joins the writer

  // Producers (one each; never block, never allocate).
  bool push_tick(const TickRecord& r) noexcept { return ticks_.push(r); }
  bool push_chunk(const ChunkRecord& r) noexcept { return chunks_.push(r); }
  bool push_event(const WatchdogEvent& e) noexcept { return events_.push(e); }

  // After stop(): the collected series.
  const std::vector<double>& lateness_ms() const { return lateness_ms_; }
  const std::vector<double>& work_ms() const { return work_ms_; }
  const std::vector<double>& inference_ms() const { return inference_ms_; }
  const std::vector<WatchdogEvent>& events() const { return event_log_; }
  const std::vector<double>& boundary_jumps() const { return jumps_; }
  const std::vector<double>& boundary_deviations() const { return deviations_; }
  uint64_t guided_chunks() const { return n_guided_; }
  uint64_t ticks() const { return n_ticks_; }
  uint64_t missed() const { return n_missed_; }
  uint64_t late() const { return n_late_; }
  uint64_t holds() const { return n_hold_; }
  uint64_t camera_skips() const { return n_camera_skips_; }
  uint64_t policy_errors() const { return n_policy_errors_; }
  uint64_t screened_chunks() const { return n_screened_; }
  // World-model monitor: scores seen, of which not comparable / over the threshold; the comparable scores.
  uint64_t monitor_scored() const { return n_scored_; }
  uint64_t monitor_not_comparable() const { return n_not_comparable_; }
  uint64_t monitor_over() const { return n_over_; }
  const std::vector<double>& surprise() const { return surprise_; }
  // (chunk ready time s, surprise) of the comparable scores, for the plot's monitor lane.
  const std::vector<std::pair<float, float>>& plot_surprise() const { return plot_surprise_; }
  uint64_t dropped() const { return ticks_.dropped() + chunks_.dropped() + events_.dropped(); }
  // After stop(): ok when every CSV was written completely, else the first failure (path, call, errno) of each.
  Status files_status() const;

  // After stop(): the series of the timing plot (s since the first tick).
  struct PlotTick {
    float t_s;
    uint8_t state, mode;
    int32_t chunk_id;
    float lateness_ms;
    float cmd[12], meas[12];  // joints only
  };
  const std::vector<PlotTick>& plot_ticks() const { return plot_ticks_; }
  const std::vector<std::pair<float, float>>& plot_latency() const { return plot_latency_; }  // (t_ready s, ms)
  const TelemetryOptions& options() const { return opt_; }

 private:
  // One CSV file: written until its first failure, which is kept (errno and the call) for files_status().
  struct CsvFile {
    std::string path;
    std::FILE* f = nullptr;
    int error = 0;                  // errno of the first failure (0: none)
    const char* failed_call = "";   // "fopen", "write", "fflush", "fclose"
    bool writable() const noexcept { return f && error == 0; }
    void check(int rc, const char* call) noexcept;  // rc < 0: failure (errno)
    void print(const char* fmt, ...) noexcept __attribute__((format(printf, 2, 3)));  // checked vfprintf
    void close() noexcept;
  };
  Status open_csv(CsvFile& file, const char* name, const std::string& header);
  void drain() noexcept;
  void drain_ticks() noexcept;
  void drain_chunks() noexcept;
  void drain_events() noexcept;
  void writer_loop() noexcept;
  double sec(int64_t t) const noexcept { return t ? (static_cast<double>(t) - static_cast<double>(start_ns_)) * 1e-9 : 0.0; }

  TelemetryOptions opt_;
  SpscRing<TickRecord> ticks_;
  SpscRing<ChunkRecord> chunks_;
  SpscRing<WatchdogEvent> events_;
  CsvFile tick_csv_, chunk_csv_, event_csv_;
  int64_t start_ns_ = 0;
  std::atomic<bool> running_{false};
  std::thread writer_;
  std::vector<double> lateness_ms_, work_ms_, inference_ms_;
  std::vector<double> jumps_, deviations_;
  std::vector<PlotTick> plot_ticks_;
  std::vector<std::pair<float, float>> plot_latency_;  // (t_ready s, latency ms)
  uint64_t n_guided_ = 0;
  std::vector<WatchdogEvent> event_log_;
  uint64_t n_ticks_ = 0, n_missed_ = 0, n_late_ = 0, n_hold_ = 0, n_camera_skips_ = 0, n_policy_errors_ = 0;
  uint64_t n_screened_ = 0, n_scored_ = 0, n_not_comparable_ = 0, n_over_ = 0;
  std::vector<double> surprise_;
  std::vector<std::pair<float, float>> plot_surprise_;
};

}  // namespace lewam::control
