#include "lewam/control/rollout.h"

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <thread>

namespace lewam::control {

Rollout::Rollout(Policy& policy, hal::ArmSystem& arm, CameraRig& cameras, const RolloutConfig& config)
    : policy_(policy), arm_(arm), cameras_(cameras), cfg_(config), channel_(std::make_unique<ChunkChannel>()) {}

Rollout::~Rollout() {
  // A policy stuck inside infer() is joined here (after the caller released it); everything else ended in run().
  worker_.reset();
  telemetry_.reset();
}

// The worker's settings from the rollout's (task, E, camera bound, period, gripper scale), with the rollout-level
// range checks.
Result<InferenceConfig> Rollout::inference_config() const {
  InferenceConfig icfg = cfg_.inference;
  icfg.task_id = cfg_.task_id;
  icfg.execute_steps = cfg_.execute_steps;
  icfg.camera_stale_ns = sanitized(cfg_.watchdog).camera_stale_ns;  // the bound the watchdog uses (never off)
  icfg.period_ns = cfg_.loop.period_ns;
  icfg.gripper_scale = cfg_.loop.gripper_scale;
  icfg.monitor.lead_margin_ns = cfg_.loop.lead_margin_ns;
  icfg.monitor.default_latency_ns = cfg_.loop.default_latency_ns;
  if (!(icfg.rtc_max_guidance >= 0) || !std::isfinite(icfg.rtc_max_guidance)) {
    return Status::error("rollout: the RTC maximum guidance weight must be finite and >= 0");
  }
  if (!(cfg_.loop.settle_speed_rad_s > 0) || cfg_.loop.settle_max_ns < 0 || !(cfg_.loop.auto_hysteresis > 0) ||
      cfg_.loop.auto_hysteresis > 1) {
    return Status::error("rollout: schedule settings out of range (settle speed > 0, settle max >= 0, hysteresis in (0, 1])");
  }
  return icfg;
}

Result<RolloutReport> Rollout::run() {
  RolloutReport rep;
  const int64_t period = cfg_.loop.period_ns;

  // Arm state: the seed of the safety layer (never zeros).
  hal::DualArmState st{};
  const int64_t state_deadline = mono_ns() + 1'000'000'000;
  while (!arm_.read_state(st) && mono_ns() < state_deadline) sleep_until_ns(mono_ns() + 5'000'000);
  if (!st.arm[0].valid || !st.arm[1].valid) {
    return Status::error(std::string("rollout: no joint feedback from the ") + (!st.arm[0].valid ? "left" : "right") +
                         " arm within 1 s (is ArmSystem::start() done?)");
  }
  SafetyLayer safety(arm_, cfg_.safety);
  if (Status s = safety.init(st.measured()); !s) return s;

  auto checked = inference_config();
  if (!checked) return checked.status();
  InferenceConfig& icfg = *checked;
  icfg.screen = cfg_.screen_chunks ? &safety : nullptr;  // its limits and geometry are fixed from init() on
  if (worker_) return Status::error("rollout: run() may be called once per Rollout");
  TelemetryOptions topt;
  topt.dir = cfg_.telemetry_dir;
  topt.period_ns = period;
  topt.async_budget_ns = std::max<int64_t>(
      0, async_latency_budget_ns(InferenceWorker::resolve_execute_steps(policy_, icfg.execute_steps), period,
                                 cfg_.loop.lead_margin_ns));
  topt.echo_schedule = !cfg_.quiet;
  topt.monitor_threshold = cfg_.inference.monitor.threshold;
  telemetry_ = std::make_unique<Telemetry>(topt);
  Telemetry& telemetry = *telemetry_;
  safety.set_telemetry(&telemetry);  // geometry events (pushed from the control thread)
  worker_ = std::make_unique<InferenceWorker>(policy_, arm_, cameras_, *channel_, &telemetry, icfg);
  if (Status s = worker_->check(); !s) return s;

  // Process-wide memory lock before the clock starts (weights, arena, rings, stacks stay resident).
  RtReport mem = apply_realtime(RtRequest{.fifo_priority = 0, .cpu = -1, .lock_memory = cfg_.loop.rt.lock_memory, .nice = 0});
  if (cfg_.warm_up) {
    auto w = worker_->warm_up();
    if (!w) return w.status();
    if (!cfg_.quiet) std::fprintf(stderr, "lewam: warm-up inference %.1f ms\n", static_cast<double>(*w) * 1e-6);
  }

  LoopConfig lcfg = cfg_.loop;
  lcfg.rt.lock_memory = false;  // done above
  lcfg.execute_steps = worker_->execute_steps();
  // The horizon's tail is auto's to use only with the file's E; an --execute-steps the operator chose stays.
  lcfg.tail_steps = cfg_.execute_steps > 0 ? 0 : policy_.horizon();
  const int64_t stamps[3] = {cameras_.newest_stamp_ns(0), cameras_.newest_stamp_ns(1), cameras_.newest_stamp_ns(2)};
  lcfg.start_ns = camera_aligned_start_ns(mono_ns() + 2 * period, stamps, 3, period);  // ticks midway between frames
  if (Status s = telemetry.start(lcfg.start_ns); !s) return s;
  if (Status s = worker_->start(); !s) {
    telemetry.stop();
    return s;
  }
  ControlLoop loop(safety, arm_, *channel_, &cameras_, &telemetry, cfg_.watchdog, lcfg);
  RtReport loop_rt;
  std::thread rt_thread([&] {
    loop_rt = loop.apply_rt();
    prefault_stack();
    rep.loop = loop.run();
  });
  rt_thread.join();
  rep.loop.rt = loop_rt;

  if (cfg_.on_stopped) cfg_.on_stopped(rep.loop);
  // Non-real-time part of the stop: the blocking shutdown sequence (arms already hold since the stop tick).
  rep.shutdown_mode = is_arm_stop(rep.loop.reason) ? hal::StopMode::hold : cfg_.stop_mode;
  const int64_t t_sd = mono_ns();
  rep.shutdown_status = safety.shutdown(rep.shutdown_mode);
  rep.shutdown_s = static_cast<double>(mono_ns() - t_sd) * 1e-9;
  if (rep.loop.reason == StopReason::operator_stop) safety.latch_fault(hal::FaultCause::operator_stop);

  rep.inference_thread_stuck = !worker_->stop(cfg_.worker_join_timeout_ns);
  telemetry.stop();

  summarize(rep, telemetry, safety.counters(), mem);

  if (!cfg_.telemetry_dir.empty()) rep.telemetry_status = write_telemetry_files(telemetry, rep.summary);
  return rep;
}

// The summary of a finished rollout: the loop's counts, the telemetry's series, the safety counters, and how the
// threads ran (scheduling, memory lock, stop sequence).
void Rollout::summarize(RolloutReport& rep, const Telemetry& telemetry, const SafetyCounters& sc,
                        const RtReport& mem) const {
  Summary& s = rep.summary;
  const int64_t period = cfg_.loop.period_ns;
  s.start_ns = rep.loop.start_ns;
  s.duration_s = static_cast<double>(rep.loop.stop_ns - rep.loop.start_ns) * 1e-9;
  s.ticks = rep.loop.ticks;
  s.missed_ticks = rep.loop.missed_ticks;
  s.late_ticks = telemetry.late();
  s.lateness_ms = percentiles(telemetry.lateness_ms());
  s.work_ms = percentiles(telemetry.work_ms());
  s.inference_ms = percentiles(telemetry.inference_ms());
  s.chunks_published = channel_->mailbox.published();
  s.chunks_used = rep.loop.chunks_used;
  s.chunks_skipped = rep.loop.chunks_skipped;
  s.camera_skips = telemetry.camera_skips();
  s.policy_errors = telemetry.policy_errors();
  s.actions_executed = rep.loop.actions_executed;
  s.actions_skipped = rep.loop.actions_skipped;
  s.hold_ticks = rep.loop.hold_ticks;
  s.safety_clamped = sc.clamped;
  s.safety_rate_limited = sc.rate_limited;
  s.safety_non_finite = sc.non_finite;
  s.safety_geometry = sc.geometry;
  s.chunks_screened = telemetry.screened_chunks();
  s.monitor = worker_->monitor_active() ? to_string(cfg_.inference.monitor.mode) : "off";
  s.monitor_threshold = cfg_.inference.monitor.threshold;
  s.monitor_scored = telemetry.monitor_scored();
  s.monitor_not_comparable = telemetry.monitor_not_comparable();
  s.monitor_over = telemetry.monitor_over();
  s.surprise = percentiles(telemetry.surprise());
  s.monitor_held = rep.loop.monitor_held;
  s.monitor_skipped = worker_->monitor_skipped();
  s.telemetry_dropped = telemetry.dropped();
  s.schedule = to_string(cfg_.loop.schedule);
  s.final_mode = rep.loop.final_tail ? "async_tail" : to_string(rep.loop.final_mode);
  s.rtc = cfg_.inference.rtc;
  s.guided_chunks = telemetry.guided_chunks();
  s.late_chunks = rep.loop.chunks_late;
  s.async_s = static_cast<double>(rep.loop.async_ticks) * static_cast<double>(period) * 1e-9;
  s.sync_s = static_cast<double>(rep.loop.sync_ticks) * static_cast<double>(period) * 1e-9;
  s.tail_s = static_cast<double>(rep.loop.tail_ticks) * static_cast<double>(period) * 1e-9;
  s.period_ns = period;
  s.mode_switches = rep.loop.mode_switches;
  s.settle_ticks = rep.loop.settle_ticks;
  s.sync_wait_ticks = rep.loop.sync_wait_ticks;
  s.duty_cycle_pct = rep.loop.ticks ? 100.0 * static_cast<double>(rep.loop.actions_executed) / static_cast<double>(rep.loop.ticks) : 0.0;
  s.boundaries = rep.loop.boundaries;
  s.max_jump_rad = rep.loop.max_jump_rad;
  s.p95_jump_rad = percentiles(telemetry.boundary_jumps()).p95;  // over the boundaries the telemetry saw
  s.max_deviation_rad = rep.loop.max_deviation_rad;
  s.p95_deviation_rad = percentiles(telemetry.boundary_deviations()).p95;
  s.stop_reason = rep.loop.reason;
  s.stop_after_start_s = static_cast<double>(rep.loop.stop_event.t_ns - rep.loop.start_ns) * 1e-9;
  s.events = telemetry.events();
  std::string rt;
  rt += std::string("  control thread      ") + (rep.loop.rt.fifo ? "SCHED_FIFO " + std::to_string(rep.loop.rt.priority) : std::string("SCHED_OTHER")) +
        (rep.loop.rt.pinned ? ", pinned" : "") + (mem.memory_locked ? ", memory locked" : ", memory not locked") + "\n";
  rt += "  stop sequence       " + std::string(rep.shutdown_mode == hal::StopMode::hold ? "hold" :
                                               rep.shutdown_mode == hal::StopMode::rest ? "rest" :
                                               rep.shutdown_mode == hal::StopMode::rest_disable ? "rest_disable" : "estop") +
        (rep.shutdown_status ? " ok" : " FAILED: " + rep.shutdown_status.message()) + " (" +
        std::to_string(rep.shutdown_s) + " s)\n";
  if (rep.inference_thread_stuck) rt += "  inference thread    still inside Policy::infer() at the end\n";
  rt += mem.warnings + rep.loop.rt.warnings + (rep.inference_thread_stuck ? std::string() : worker_->rt_report().warnings);
  s.rt_report = rt;
}

// The CSVs' status, then timing.png and summary.txt; every failure goes into the summary's telemetry line.
Status Rollout::write_telemetry_files(const Telemetry& telemetry, Summary& s) const {
  std::string failed;
  auto note = [&](const Status& st) {  // "telemetry: " once, in front of all of them
    if (st) return;
    const std::string& m = st.message();
    failed += (failed.empty() ? "" : "; ") + (m.rfind("telemetry: ", 0) == 0 ? m.substr(11) : m);
  };
  note(telemetry.files_status());
  if (cfg_.write_plot) note(cfg_.write_plot(telemetry, cfg_.telemetry_dir + "/timing.png"));
  s.telemetry_error = failed;
  const std::string text = s.to_text();
  note(write_file(cfg_.telemetry_dir + "/summary.txt", text.data(), text.size()));
  s.telemetry_error = failed;
  if (failed.empty()) return Status::ok();
  if (!cfg_.quiet) std::fprintf(stderr, "lewam: telemetry: %s\n", failed.c_str());
  return Status::error("telemetry: " + failed);
}

}  // namespace lewam::control
