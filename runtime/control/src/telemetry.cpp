#include "lewam/control/telemetry.h"

#include <algorithm>
#include <cerrno>
#include <cstdarg>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <sstream>

#include "lewam/control/realtime.h"
#include "lewam/regular_file.h"
#include "lewam/geometry/arm_geometry.h"

namespace lewam::control {

Percentiles percentiles(std::vector<double> v) {
  Percentiles p;
  p.n = v.size();
  if (v.empty()) return p;
  std::sort(v.begin(), v.end());
  auto rank = [&](double q) {
    size_t i = static_cast<size_t>(std::ceil(q * static_cast<double>(v.size())));
    i = std::clamp<size_t>(i, 1, v.size());
    return v[i - 1];
  };
  p.p50 = rank(0.50);
  p.p90 = rank(0.90);
  p.p95 = rank(0.95);
  p.p99 = rank(0.99);
  p.max = v.back();
  return p;
}

const char* to_string(TickState s) noexcept {
  switch (s) {
    case TickState::run: return "run";
    case TickState::hold: return "hold";
    case TickState::stop: return "stop";
    case TickState::settle: return "settle";
    case TickState::sync_wait: return "sync_wait";
  }
  return "?";
}

namespace {

bool is_schedule_event(WatchdogEventKind k) {
  return k == WatchdogEventKind::schedule_sync || k == WatchdogEventKind::schedule_async ||
         k == WatchdogEventKind::schedule_tail;
}

// The summary's schedule, motion, boundary and RTC lines (1 and 4 decimals).
void summary_motion(std::ostream& out, const Summary& s) {
  std::ostringstream m;
  m.setf(std::ios::fixed);
  m.precision(1);
  m << "  schedule            " << s.schedule << (s.schedule == "auto" ? ", at the end " + s.final_mode : std::string())
    << "; time per mode: async " << s.async_s << " s";
  if (s.tail_s > 0) m << " (" << s.tail_s << " s of it with the horizon's tail)";
  m << ", sync " << s.sync_s << " s; mode switches " << s.mode_switches << "\n";
  m << "  motion              duty cycle " << s.duty_cycle_pct << " % (ticks executing a chunk action), settle ticks "
    << s.settle_ticks << ", sync-wait ticks " << s.sync_wait_ticks << "\n";
  m.precision(4);
  m << "  chunk boundaries: " << s.boundaries << " switches, max jump " << s.max_jump_rad << " rad, p95 jump "
    << s.p95_jump_rad << " rad (joints only, grippers excluded; before the safety rate limit)\n";
  m << "  boundary deviation  max " << s.max_deviation_rad << " rad, p95 " << s.p95_deviation_rad
    << " rad (first new action vs the old chunk's action for the same tick)\n";
  m << "  rtc guidance        " << (s.rtc ? "on" : "off") << ", " << s.guided_chunks << " guided chunks, "
    << s.late_chunks << " dropped as late (arrived past the guided prefix; re-requested)\n";
  out << m.str();
}

void summary_monitor(std::ostream& out, const Summary& s) {
  std::ostringstream m;
  m.setf(std::ios::fixed);
  m.precision(4);
  m << "  world-model monitor " << s.monitor;
  if (s.monitor != "off") {
    m << ", threshold ";
    if (s.monitor_threshold >= 0) {
      m << s.monitor_threshold;
    } else {
      m << "none";
    }
    m << "; " << s.monitor_scored << " scored (" << s.monitor_not_comparable << " not comparable: offset off by more "
      << "than half a period), " << s.monitor_over << " over the threshold";
    if (s.surprise.n > 0) {
      m << "; surprise p50 " << s.surprise.p50 << ", p90 " << s.surprise.p90 << ", max " << s.surprise.max;
    }
    if (s.monitor_skipped > 0) {
      m << "; " << s.monitor_skipped << " future passes skipped (async: the next request was due before one could "
        << "end)";
    }
    if (s.monitor_held) m << "; arms held by the monitor";
  }
  out << m.str() << "\n";
}

// One watchdog event: its time from the start, kind and what it carries (o: fixed, 3 decimals).
void summary_event(std::ostream& o, const WatchdogEvent& e, int64_t start_ns) {
  o << "    " << (static_cast<double>(e.t_ns - start_ns) * 1e-9) << " s  " << to_string(e.kind);
  if (is_schedule_event(e.kind)) {
    o << "  inference p90 " << static_cast<double>(e.value_ns) * 1e-6 << " ms "
      << (e.value_ns > e.limit_ns ? "> budget " : "< return threshold ") << static_cast<double>(e.limit_ns) * 1e-6
      << " ms\n";
    return;
  }
  if (e.kind == WatchdogEventKind::stop) o << " (" << to_string(e.reason) << ")";
  if (e.kind == WatchdogEventKind::monitor_over) o << " surprise " << e.score << " > threshold " << e.threshold;
  if (e.kind == WatchdogEventKind::chunk_screened) o << " first refused row " << e.target_row;
  if (e.kind == WatchdogEventKind::geometry) {
    o << " " << geometry::to_string(static_cast<geometry::GeometryCheck>(e.geometry_check)) << " "
      << (e.arm == 1 ? "right." : "left.") << geometry::link_name(e.link);
    if (e.other_link != 0xff) o << " vs right." << geometry::link_name(e.other_link);
    o << " distance " << e.distance_m << " m\n";
    return;
  }
  if (e.kind == WatchdogEventKind::stop && e.limit_ns > 0) {
    o << " sync wait " << static_cast<double>(e.value_ns) * 1e-6 << " ms >= bound "
      << static_cast<double>(e.limit_ns) * 1e-6 << " ms";
  }
  if (e.arm != 0xff) o << " arm " << (e.arm == 0 ? "left" : "right");
  if (e.fault != hal::FaultCause::none) o << " fault " << static_cast<int>(e.fault);
  o << "  reaction " << (static_cast<double>(e.t_ns - e.reference_ns) * 1e-6) << " ms after its cause\n";
}

}  // namespace

std::string Summary::to_text() const {
  std::ostringstream o;
  o.setf(std::ios::fixed);
  o.precision(3);
  o << "rollout summary\n";
  o << "  duration            " << duration_s << " s, stop: " << to_string(stop_reason) << " at " << stop_after_start_s
    << " s\n";
  o << "  ticks               " << ticks << " (missed " << missed_ticks << ", late > period/2: " << late_ticks << ")\n";
  o << "  tick lateness       p50 " << lateness_ms.p50 << " ms, p99 " << lateness_ms.p99 << " ms, max "
    << lateness_ms.max << " ms\n";
  o << "  tick work           p50 " << work_ms.p50 << " ms, p99 " << work_ms.p99 << " ms, max " << work_ms.max
    << " ms (state read .. HAL command)\n";
  o << "  inference latency   p50 " << inference_ms.p50 << " ms, p90 " << inference_ms.p90 << " ms, p99 "
    << inference_ms.p99 << " ms, max " << inference_ms.max << " ms (" << inference_ms.n << " calls)\n";
  o << "  chunks              published " << chunks_published << ", used " << chunks_used << ", skipped (stale) "
    << chunks_skipped << ", declined: camera stale " << camera_skips << ", policy error " << policy_errors << "\n";
  o << "  actions             executed " << actions_executed << ", skipped (delay compensation / replaced) "
    << actions_skipped << ", hold ticks " << hold_ticks << "\n";
  summary_motion(o, *this);
  o << "  safety              clamped " << safety_clamped << ", rate-limited " << safety_rate_limited
    << ", non-finite rejected " << safety_non_finite << ", geometry rejected " << safety_geometry
    << ", chunks screened out " << chunks_screened << "\n";
  summary_monitor(o, *this);
  if (telemetry_dropped) o << "  telemetry dropped   " << telemetry_dropped << " records\n";
  if (!telemetry_error.empty()) o << "  telemetry           FAILED: " << telemetry_error << "\n";
  // A hold of at most two ticks and its resume (async with the horizon's tail holds a tick per cycle by design) are
  // counted, not listed; events.csv has every event.
  std::vector<int64_t> brief;  // reference_ns (the hold's start) of the brief holds
  for (const auto& e : events) {
    if (e.kind == WatchdogEventKind::inference_resumed && e.t_ns - e.reference_ns <= 2 * period_ns) {
      brief.push_back(e.reference_ns);
    }
  }
  auto is_brief = [&](const WatchdogEvent& e) {
    return (e.kind == WatchdogEventKind::inference_hold || e.kind == WatchdogEventKind::inference_resumed) &&
           std::binary_search(brief.begin(), brief.end(), e.reference_ns);
  };
  o << "  watchdog events     " << events.size();
  if (!brief.empty()) {
    o << " (" << brief.size() << " inference holds of at most two ticks and their resumes not listed; events.csv "
      << "has them)";
  }
  o << "\n";
  for (const auto& e : events) {
    if (!is_brief(e)) summary_event(o, e, start_ns);
  }
  if (!rt_report.empty()) o << rt_report;
  return o.str();
}

Status write_file(const std::string& path, const void* data, size_t size) {
  auto fail = [&](const char* call, int err) {
    return Status::error("telemetry: writing '" + path + "' failed (" + call + "): " + std::strerror(err));
  };
  std::string why;
  std::FILE* f = open_regular_for_write(path, why);
  if (!f) return Status::error("telemetry: cannot write '" + path + "': " + why);
  if (size > 0 && std::fwrite(data, 1, size, f) != size) {
    const int err = errno;
    std::fclose(f);
    return fail("write", err);
  }
  if (std::fflush(f) != 0) {
    const int err = errno;
    std::fclose(f);
    return fail("fflush", err);
  }
  if (std::fclose(f) != 0) return fail("fclose", errno);
  return Status::ok();
}

void Telemetry::CsvFile::check(int rc, const char* call) noexcept {
  if (rc >= 0 || error != 0) return;
  error = errno != 0 ? errno : EIO;
  failed_call = call;
}

void Telemetry::CsvFile::close() noexcept {
  if (!f) return;
  errno = 0;
  if (error == 0) check(std::fflush(f) == 0 ? 0 : -1, "fflush");
  errno = 0;
  const int rc = std::fclose(f);
  f = nullptr;
  if (error == 0) check(rc == 0 ? 0 : -1, "fclose");
}

void Telemetry::CsvFile::print(const char* fmt, ...) noexcept {
  if (!writable()) return;
  std::va_list ap;
  va_start(ap, fmt);
  errno = 0;
  const int rc = std::vfprintf(f, fmt, ap);
  va_end(ap);
  check(rc, "write");
}

Telemetry::Telemetry(const TelemetryOptions& options)
    : opt_(options), ticks_(options.tick_ring), chunks_(options.chunk_ring), events_(64) {
  if (opt_.keep_series) {
    lateness_ms_.reserve(1 << 14);
    work_ms_.reserve(1 << 14);
    inference_ms_.reserve(1 << 10);
    jumps_.reserve(1 << 10);
    deviations_.reserve(1 << 10);
    plot_ticks_.reserve(1 << 14);
    plot_latency_.reserve(1 << 10);
  }
}

Telemetry::~Telemetry() { stop(); }

Status Telemetry::open_csv(CsvFile& file, const char* name, const std::string& header) {
  file.path = opt_.dir + "/" + name;
  std::string why;
  file.f = open_regular_for_write(file.path, why);
  if (!file.f) return Status::error("telemetry: cannot write '" + file.path + "': " + why);
  file.print("%s", header.c_str());
  return Status::ok();
}

Status Telemetry::start(int64_t start_ns) {
  start_ns_ = start_ns;
  if (!opt_.dir.empty()) {
    std::error_code ec;
    std::filesystem::create_directories(opt_.dir, ec);
    if (ec) return Status::error("telemetry: cannot create directory '" + opt_.dir + "': " + ec.message());
    std::string th = "t_s,lateness_us,missed,queue_depth,chunk_id,action_index,state,safety_flags,fault_left,fault_right,feedback_age_us,work_us";
    for (int i = 0; i < 14; ++i) th += ",cmd_" + std::to_string(i);
    for (int i = 0; i < 14; ++i) th += ",meas_" + std::to_string(i);
    th += ",mode,boundary_jump_rad,boundary_deviation_rad\n";
    if (Status s = open_csv(tick_csv_, "ticks.csv", th); !s) return s;
    if (Status s = open_csv(chunk_csv_, "chunks.csv", "chunk_id,t_obs_s,t_request_s,t_start_s,t_ready_s,latency_ms,status,guidance,guide_rows,guide_delay,monitor_k,monitor_expected_ms,monitor_actual_ms,surprise,comparable,over_threshold,screened_row\n"); !s) return s;
    if (Status s = open_csv(event_csv_, "events.csv", "t_s,kind,reason,reference_s,reaction_ms,arm,fault,value_ms,limit_ms,score,threshold,target_row\n"); !s) return s;
  }
  running_.store(true);
  writer_ = std::thread([this] { writer_loop(); });
  return Status::ok();
}

void Telemetry::stop() {
  if (running_.exchange(false) && writer_.joinable()) writer_.join();
  if (writer_.joinable()) writer_.join();
  drain();
  for (CsvFile* f : {&tick_csv_, &chunk_csv_, &event_csv_}) f->close();
}

Status Telemetry::files_status() const {
  std::string msg;
  for (const CsvFile* f : {&tick_csv_, &chunk_csv_, &event_csv_}) {
    if (f->error == 0) continue;
    if (!msg.empty()) msg += "; ";
    msg += "writing '" + f->path + "' failed (" + f->failed_call + "): " + std::strerror(f->error);
  }
  return msg.empty() ? Status::ok() : Status::error("telemetry: " + msg);
}

void Telemetry::writer_loop() noexcept {
  while (running_.load(std::memory_order_acquire)) {
    drain();
    sleep_until_ns(mono_ns() + 20'000'000);
  }
}

void Telemetry::drain() noexcept {
  drain_ticks();
  drain_chunks();
  drain_events();
}

void Telemetry::drain_ticks() noexcept {
  TickRecord r;
  while (ticks_.pop(r)) {
    ++n_ticks_;
    n_missed_ += r.missed;
    if (r.lateness_ns * 2 > opt_.period_ns) ++n_late_;
    if (r.state == TickState::hold) ++n_hold_;
    if (opt_.keep_series) {
      try {
        lateness_ms_.push_back(static_cast<double>(r.lateness_ns) * 1e-6);
        work_ms_.push_back(static_cast<double>(r.work_us) * 1e-3);
        if (r.boundary_jump >= 0) jumps_.push_back(static_cast<double>(r.boundary_jump));
        if (r.boundary_deviation >= 0) deviations_.push_back(static_cast<double>(r.boundary_deviation));
        PlotTick p{};
        p.t_s = static_cast<float>(sec(r.t_sched_ns));
        p.state = static_cast<uint8_t>(r.state);
        p.mode = r.mode;
        p.chunk_id = r.chunk_id;
        p.lateness_ms = static_cast<float>(static_cast<double>(r.lateness_ns) * 1e-6);
        for (int a = 0, n = 0; a < 2; ++a) {
          for (int j = 0; j < 6; ++j, ++n) {
            p.cmd[n] = r.commanded[a * 7 + j];
            p.meas[n] = r.measured[a * 7 + j];
          }
        }
        plot_ticks_.push_back(p);
      } catch (...) {
      }
    }
    if (!tick_csv_.writable()) continue;
    CsvFile& f = tick_csv_;
    f.print("%.6f,%.1f,%u,%d,%d,%d,%s,%u,%u,%u,%d,%d", sec(r.t_sched_ns), static_cast<double>(r.lateness_ns) * 1e-3,
            r.missed, r.queue_depth, r.chunk_id, r.action_index, to_string(r.state), r.safety_flags, r.fault[0],
            r.fault[1], r.feedback_age_us, r.work_us);
    for (float v : r.commanded) f.print(",%.6f", static_cast<double>(v));
    for (float v : r.measured) f.print(",%.6f", static_cast<double>(v));
    f.print(",%s,", r.mode == TickRecord::kModeSync       ? "sync"
                    : r.mode == TickRecord::kModeAsyncTail ? "async_tail"
                                                           : "async");
    if (r.boundary_jump >= 0) f.print("%.6f", static_cast<double>(r.boundary_jump));
    f.print(",");
    if (r.boundary_deviation >= 0) f.print("%.6f", static_cast<double>(r.boundary_deviation));
    f.print("\n");
  }
}

void Telemetry::drain_chunks() noexcept {
  ChunkRecord c;
  while (chunks_.pop(c)) {
    static const char* st[] = {"ok", "policy_error", "camera_stale", "screened"};
    if (c.status == ChunkStatus::camera_stale) ++n_camera_skips_;
    if (c.status == ChunkStatus::policy_error) ++n_policy_errors_;
    if (c.status == ChunkStatus::screened) ++n_screened_;
    if (c.scored) {
      ++n_scored_;
      if (!c.comparable) ++n_not_comparable_;
      if (c.over_threshold) ++n_over_;
      if (c.comparable && opt_.keep_series) {
        try {
          surprise_.push_back(static_cast<double>(c.surprise));
          plot_surprise_.emplace_back(static_cast<float>(sec(c.t_ready_ns)), c.surprise);
        } catch (...) {
        }
      }
    }
    const double lat = static_cast<double>(c.t_ready_ns - c.t_start_ns) * 1e-6;
    if (c.status == ChunkStatus::ok && c.guidance != 0) ++n_guided_;
    if (c.status != ChunkStatus::camera_stale && opt_.keep_series) {
      try {
        inference_ms_.push_back(lat);
        plot_latency_.emplace_back(static_cast<float>(sec(c.t_ready_ns)), static_cast<float>(lat));
      } catch (...) {
      }
    }
    if (chunk_csv_.writable()) {
      static const char* gk[] = {"none", "async_prefix", "sync_hold"};
      chunk_csv_.print("%u,%.6f,%.6f,%.6f,%.6f,%.3f,%s,%s,%d,%d", c.chunk_id, sec(c.t_obs_ns), sec(c.t_request_ns),
                       sec(c.t_start_ns), sec(c.t_ready_ns), lat, st[static_cast<int>(c.status)],
                       gk[c.guidance < 3 ? c.guidance : 0], c.guide_rows, c.guide_delay);
      if (c.scored) {
        chunk_csv_.print(",%d,%.3f,%.3f,%.6g,%d,%d", c.monitor_k, static_cast<double>(c.expected_offset_ns) * 1e-6,
                         static_cast<double>(c.actual_offset_ns) * 1e-6, static_cast<double>(c.surprise),
                         c.comparable ? 1 : 0, c.over_threshold ? 1 : 0);
      } else {
        chunk_csv_.print(",,,,,,");
      }
      if (c.screened_row >= 0) {
        chunk_csv_.print(",%d\n", c.screened_row);
      } else {
        chunk_csv_.print(",\n");
      }
    }
  }
}

void Telemetry::drain_events() noexcept {
  WatchdogEvent e;
  while (events_.pop(e)) {
    try {
      event_log_.push_back(e);
    } catch (...) {
    }
    if (event_csv_.writable()) {
      event_csv_.print("%.6f,%s,%s,%.6f,%.3f,%d,%d,%.3f,%.3f", sec(e.t_ns), to_string(e.kind), to_string(e.reason),
                       sec(e.reference_ns), static_cast<double>(e.t_ns - e.reference_ns) * 1e-6,
                       e.arm == 0xff ? -1 : e.arm, static_cast<int>(e.fault), static_cast<double>(e.value_ns) * 1e-6,
                       static_cast<double>(e.limit_ns) * 1e-6);
      if (e.score >= 0) {
        event_csv_.print(",%.6g,%.6g,", static_cast<double>(e.score), static_cast<double>(e.threshold));
      } else {
        event_csv_.print(",,,");
      }
      if (e.target_row >= 0) event_csv_.print("%d", e.target_row);
      event_csv_.print("\n");
    }
    if (opt_.echo_schedule && is_schedule_event(e.kind)) {
      const char* to = e.kind == WatchdogEventKind::schedule_sync    ? "sync"
                       : e.kind == WatchdogEventKind::schedule_async ? "async"
                                                                     : "async with the horizon's tail";
      const char* why = e.value_ns <= e.limit_ns ? "< return threshold (hysteresis x budget) ="
                        : e.kind == WatchdogEventKind::schedule_tail ? "> async budget (E*P - P - margin)/2 ="
                        : e.limit_ns == opt_.async_budget_ns         ? "> async budget (E*P - P - margin)/2 ="
                                                                     : "> tail budget (async with the tail moves less than sync) =";
      std::fprintf(stderr, "lewam: %.3f s: schedule -> %s: inference p90 %.1f ms %s %.1f ms\n", sec(e.t_ns), to,
                   static_cast<double>(e.value_ns) * 1e-6, why, static_cast<double>(e.limit_ns) * 1e-6);
    }
  }
}

}  // namespace lewam::control
