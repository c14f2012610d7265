#include "lewam/control/inference_worker.h"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <string>

#include "lewam/control/recorder.h"
#include "lewam/control/safety.h"
#include "lewam/control/schedule.h"

namespace lewam::control {

InferenceWorker::InferenceWorker(Policy& policy, const hal::ArmSystem& arm, CameraRig& cameras,
                                 ChunkChannel& channel, Telemetry* telemetry, const InferenceConfig& config)
    : policy_(policy), arm_(arm), cameras_(cameras), channel_(channel), telemetry_(telemetry), cfg_(config) {
  execute_steps_ = resolve_execute_steps(policy_, cfg_.execute_steps);
  monitor_on_ = cfg_.monitor.mode != MonitorMode::off && policy_.has_world_model();
  if (monitor_on_) {
    patches_ = static_cast<int>(policy_.config().predictor.context_length);
    feature_dim_ = static_cast<int>(policy_.config().encoder.hidden);
    const size_t n = static_cast<size_t>(patches_) * static_cast<size_t>(feature_dim_);
    predicted_.assign(n * kMaxMonitorCandidates, 0.0f);
    observed_.assign(n, 0.0f);
    patch_map_.assign(static_cast<size_t>(patches_), 0.0f);
  }
  channel_.monitor_threshold.store(static_cast<float>(cfg_.monitor.threshold), std::memory_order_relaxed);
}

int InferenceWorker::resolve_execute_steps(const Policy& policy, int requested) noexcept {
  const int file_steps = static_cast<int>(policy.config().execute_steps);
  int e = requested > 0 ? requested : file_steps;
  if (e <= 0) e = policy.horizon();
  return std::min(e, policy.horizon());
}

InferenceWorker::~InferenceWorker() {
  running_.store(false);
  channel_.bell.ring();
  if (thread_.joinable()) thread_.join();
}

Status InferenceWorker::check() const {
  if (policy_.action_dim() != kActionDim) {
    return Status::error("policy: action_dim is " + std::to_string(policy_.action_dim()) + ", the dual-arm runtime expects " +
                         std::to_string(kActionDim));
  }
  if (policy_.horizon() <= 0 || policy_.horizon() > kMaxHorizon) {
    return Status::error("policy: horizon " + std::to_string(policy_.horizon()) + " outside 1.." +
                         std::to_string(kMaxHorizon));
  }
  if (cfg_.execute_steps > policy_.horizon()) {
    return Status::error("execute_steps " + std::to_string(cfg_.execute_steps) + " exceeds the chunk length " +
                         std::to_string(policy_.horizon()) + " of the weight file");
  }
  if (cfg_.task_id < 0 || cfg_.task_id >= static_cast<int>(policy_.config().predictor.num_tasks)) {
    return Status::error("task " + std::to_string(cfg_.task_id) + " outside 0.." +
                         std::to_string(policy_.config().predictor.num_tasks - 1) + " of the weight file");
  }
  if (cfg_.monitor.mode != MonitorMode::off && !policy_.has_world_model()) {
    return Status::error(std::string("monitor ") + to_string(cfg_.monitor.mode) +
                         ": the weight file has no world-model head (next_feature_head); use --monitor off");
  }
  if (cfg_.monitor.every < 1) return Status::error("monitor: every must be >= 1");
  if (cfg_.monitor.sync_candidates < 1 || cfg_.monitor.sync_candidates > kMaxMonitorCandidates) {
    return Status::error("monitor: sync_candidates must lie in 1.." + std::to_string(kMaxMonitorCandidates));
  }
  if (std::isnan(cfg_.monitor.threshold)) return Status::error("monitor: the threshold is not a number");
  return Status::ok();
}

Result<int64_t> InferenceWorker::warm_up() {
  std::array<ImageView, 3> views{};
  std::array<int64_t, 3> stamps{};
  if (!cameras_.take_latest(views, stamps)) return Status::error("warm-up: no camera frames yet");
  Chunk& c = channel_.mailbox.write_buffer();  // scratch; not published
  const int64_t t0 = mono_ns();
  const InferStatus st = policy_.infer(views[0], views[1], views[2], cfg_.task_id, nullptr, c.actions.data());
  const int64_t dt = mono_ns() - t0;
  if (st != InferStatus::ok) {
    std::string why = to_string(st);
    if (st == InferStatus::backend_failed) why += ": " + policy_.backend_failure();
    return Status::error("warm-up inference failed: " + why);
  }
  note_latency(dt);
  // The future pass's duration, for the async fit test (predict_next): twice, as the first touches cold memory.
  for (int i = 0; monitor_on_ && i < 2; ++i) {
    const int64_t t1 = mono_ns();
    if (policy_.predict_future(std::min(execute_steps_, policy_.horizon()), predicted_.data()) != InferStatus::ok) break;
    note_pass(mono_ns() - t1);
  }
  return dt;
}

Status InferenceWorker::start() {
  if (Status s = check(); !s) return s;
  running_.store(true);
  exited_.store(false);
  // The request counter is sampled here, before the loop can ring: a request made while the thread is still
  // starting must not be mistaken for one already handled.
  seen_at_start_ = channel_.bell.value();
  thread_ = std::thread([this] { thread_main(); });
  return Status::ok();
}

bool InferenceWorker::stop(int64_t timeout_ns) {
  running_.store(false, std::memory_order_release);
  channel_.bell.ring();  // wake it if it sleeps
  const int64_t deadline = mono_ns() + timeout_ns;
  while (!exited_.load(std::memory_order_acquire) && mono_ns() < deadline) sleep_until_ns(mono_ns() + 1'000'000);
  if (!exited_.load(std::memory_order_acquire)) return false;
  if (thread_.joinable()) thread_.join();
  return true;
}

void InferenceWorker::note_latency(int64_t ns) noexcept {
  const int win = std::clamp(cfg_.latency_window, 1, static_cast<int>(latency_window_.size()));
  latency_window_[static_cast<size_t>(latency_count_ % win)] = ns;
  ++latency_count_;
  const int n = std::min(latency_count_, win);
  std::array<int64_t, 16> sorted = latency_window_;
  std::sort(sorted.begin(), sorted.begin() + n);
  const int idx = std::min(n - 1, (n * 9 + 9) / 10 - 1);  // nearest-rank p90
  channel_.latency_p90_ns.store(sorted[static_cast<size_t>(std::max(idx, 0))], std::memory_order_relaxed);
  channel_.latency_max_ns.store(sorted[static_cast<size_t>(n - 1)], std::memory_order_relaxed);
  channel_.latency_samples.fetch_add(1, std::memory_order_release);
}

void InferenceWorker::thread_main() noexcept {
  rt_ = apply_realtime(cfg_.rt);
  uint32_t seen = seen_at_start_;
  while (running_.load(std::memory_order_acquire)) {
    const uint32_t v = channel_.bell.wait(seen, 50'000'000);
    if (!running_.load(std::memory_order_acquire)) break;
    if (v == seen) continue;
    seen = v;
    handle(v);
  }
  exited_.store(true, std::memory_order_release);
}

// Fills `out` (and c's guidance fields) for the request described by info, for a chunk whose inference starts at
// start_ns; null when there is nothing to guide toward (no executing chunk the worker still has, or no rows).
const ChunkGuidance* InferenceWorker::guide(Chunk& c, const RequestInfo& info, int64_t start_ns,
                                            ChunkGuidance& out) noexcept {
  GuidanceRows rows;
  if (info.sync) {
    rows = build_hold_guidance(info.held, c.obs_state, c.mode, cfg_.gripper_scale, guide_target_.data());
    if (rows.rows > 0) c.guidance = Chunk::Guidance::sync_hold;
  } else if (info.active_id != 0) {
    const Chunk* old = nullptr;
    for (const Chunk& p : published_) {
      if (p.id == info.active_id) old = &p;
    }
    if (!old) return nullptr;
    const int d = predicted_delay_rows(c.t_obs_ns, start_ns, channel_.latency_max_ns.load(std::memory_order_relaxed),
                                       cfg_.period_ns, std::max(cfg_.rtc_delay_margin_rows, 0));
    rows = build_async_guidance(*old, info.active_t0_ns, c.t_obs_ns, c.obs_state, c.mode, cfg_.gripper_scale,
                                cfg_.period_ns, d, c.horizon, guide_target_.data());
    if (rows.rows > 0) c.guidance = Chunk::Guidance::async_prefix;
  }
  if (rows.rows <= 0) return nullptr;
  out.target = guide_target_.data();
  out.target_rows = rows.rows;
  out.delay = rows.delay;
  out.execution_horizon = rows.rows;
  out.max_guidance_weight = cfg_.rtc_max_guidance;
  c.guide_rows = static_cast<int16_t>(rows.rows);
  c.guide_delay = static_cast<int16_t>(rows.delay);
  return &out;
}

// One request, in order: decline it when the cameras are stale; take the observation; infer; decline a failed or
// screened chunk; publish; then, off the chunk's latency, score the previous prediction and predict the next one.
void InferenceWorker::handle(uint32_t request) noexcept {
  Inference q;
  q.request = request;
  q.rec.t_request_ns = channel_.request_time_ns.load(std::memory_order_relaxed);
  // Read before answering: the loop rewrites it only for its next request (channel.h).
  const RequestInfo info = channel_.info;
  if (decline_stale_cameras(q)) return;
  Chunk& c = channel_.mailbox.write_buffer();
  observe(q, c, info);
  run_policy(q, c, info);
  // A delta chunk needs the state at the observation; without it the chunk is unusable.
  if (q.status != InferStatus::ok || (c.mode == ActionMode::delta_joints && !q.have_state)) {
    q.rec.status = ChunkStatus::policy_error;
    if (telemetry_) telemetry_->push_chunk(q.rec);
    channel_.declined.store(request, std::memory_order_release);
    record(q, c.actions.data());
    return;
  }
  if (refuse_screened(c, info, q)) return;
  publish(q, c, info);
}

// Fresh frames only: a stale camera means no new inference (the loop holds when its queue drains). True when the
// request was declined for it.
bool InferenceWorker::decline_stale_cameras(Inference& q) noexcept {
  const int64_t now = mono_ns();
  const int64_t oldest = cameras_.oldest_newest_stamp_ns();
  if (cfg_.camera_stale_ns <= 0 || (oldest != 0 && now - oldest <= cfg_.camera_stale_ns)) return false;
  q.rec.status = ChunkStatus::camera_stale;
  q.rec.t_start_ns = q.rec.t_ready_ns = now;
  if (telemetry_) telemetry_->push_chunk(q.rec);
  channel_.declined.store(q.request, std::memory_order_release);
  return true;
}

// The newest frames and joint state, and the chunk's header (its observation time is the oldest frame's; its E the
// loop's, when the auto schedule executes the horizon's tail).
void InferenceWorker::observe(Inference& q, Chunk& c, const RequestInfo& info) noexcept {
  cameras_.take_latest(q.views, q.stamps);
  hal::DualArmState st{};
  q.have_state = arm_.read_state(st);
  q.obs = q.have_state ? st.measured() : hal::DualVector{};
  c.t_obs_ns = std::min({q.stamps[0], q.stamps[1], q.stamps[2]});
  c.obs_state = q.obs;
  c.t_request_ns = q.rec.t_request_ns;
  c.request = q.request;
  c.horizon = policy_.horizon();
  c.execute_steps = info.execute_steps > 0 ? std::min(info.execute_steps, c.horizon) : execute_steps_;
  c.mode = policy_.config().action_mode;
  c.guidance = Chunk::Guidance::none;
  c.guide_rows = c.guide_delay = 0;
}

// The inference itself, with RTC guidance toward what the loop has committed to execute (schedule.h) and, when
// recording, the noise drawn here (the same samples infer() would draw) so the record can replay it.
void InferenceWorker::run_policy(Inference& q, Chunk& c, const RequestInfo& info) noexcept {
  const int64_t start = mono_ns();
  q.guidance = rtc_active() && q.have_state ? guide(c, info, start, q.guidance_storage) : nullptr;
  if (cfg_.recorder) {
    policy_.draw_noise(noise_.data());
    q.noise = noise_.data();
  }
  in_infer_.store(true, std::memory_order_release);
  c.t_infer_start_ns = start;
  q.status = policy_.infer(q.views[0], q.views[1], q.views[2], cfg_.task_id, q.noise, c.actions.data(), nullptr,
                           q.guidance);
  if (cfg_.latency_hook) {
    const int64_t extra = cfg_.latency_hook(cfg_.latency_hook_ctx, q.request);
    if (extra > 0) sleep_until_ns(mono_ns() + extra);
  }
  c.t_ready_ns = mono_ns();
  in_infer_.store(false, std::memory_order_release);
  if (q.status == InferStatus::bad_guidance) rtc_disabled_.store(true, std::memory_order_relaxed);  // never again
  ChunkRecord& rec = q.rec;
  rec.guidance = static_cast<uint8_t>(c.guidance);
  rec.guide_rows = c.guide_rows;
  rec.guide_delay = c.guide_delay;
  rec.t_obs_ns = c.t_obs_ns;
  rec.t_start_ns = c.t_infer_start_ns;
  rec.t_ready_ns = c.t_ready_ns;
  rec.infer_status = static_cast<uint8_t>(q.status);
  // The schedule plans with what the loop waits, request → ready: a future pass still running when the request came
  // delays the chunk as much as a slower inference would (the telemetry's latency stays the inference's own).
  const int64_t asked = rec.t_request_ns > 0 ? std::min(rec.t_request_ns, c.t_infer_start_ns) : c.t_infer_start_ns;
  note_latency(c.t_ready_ns - asked);
}

void InferenceWorker::publish(Inference& q, Chunk& c, const RequestInfo& info) noexcept {
  c.id = next_id_++;
  q.rec.chunk_id = c.id;
  // Copied before publish (the loop may take it at once, and the worker no longer owns the slot after).
  std::memcpy(static_cast<void*>(&published_[published_next_]), &c, sizeof(Chunk));
  published_next_ = (published_next_ + 1) % published_.size();
  const Chunk& sent = published_[(published_next_ + published_.size() - 1) % published_.size()];
  channel_.mailbox.publish();
  // After publishing: the score, the copy and the future pass add nothing to the chunk's latency.
  score_previous(sent, info, q.rec);
  if (telemetry_) telemetry_->push_chunk(q.rec);
  record(q, sent.actions.data());
  predict_next(sent, info, q.request);
}

// A copy into a preallocated slot of the recorder, or dropped and counted.
void InferenceWorker::record(const Inference& q, const float* actions) noexcept {
  if (!cfg_.recorder) return;
  const ChunkRecord& rec = q.rec;
  RecordInput r;
  r.request = q.request;
  r.task_id = cfg_.task_id;
  r.status = q.status;
  r.views = q.views.data();
  r.camera_stamps_ns = q.stamps.data();
  r.state = q.have_state ? q.obs.data() : nullptr;
  r.noise = q.noise;
  r.guidance = q.guidance;
  r.actions = actions;
  r.t_request_ns = rec.t_request_ns;
  r.t_obs_ns = rec.t_obs_ns;
  r.t_start_ns = rec.t_start_ns;
  r.t_ready_ns = rec.t_ready_ns;
  r.infer_total_ns = policy_.last_timings().total_ns;
  r.scored = rec.scored;
  r.comparable = rec.comparable;
  r.monitor_k = rec.monitor_k;
  r.expected_offset_ns = rec.expected_offset_ns;
  r.actual_offset_ns = rec.actual_offset_ns;
  r.surprise = rec.surprise;
  const auto& pc = policy_.config().predictor;
  if (rec.scored && static_cast<int>(pc.grid_h * pc.grid_w) == patches_) {
    r.patch_map = patch_map_.data();
    r.map_h = static_cast<int>(pc.grid_h);
    r.map_w = static_cast<int>(pc.grid_w);
  }
  cfg_.recorder->try_record(r);
}

// Screening (the class comment): a chunk with a refused target is answered as declined, never published; its
// observation still scores the previous prediction. True when it was refused.
bool InferenceWorker::refuse_screened(const Chunk& c, const RequestInfo& info, Inference& q) noexcept {
  if (!cfg_.screen) return false;
  uint8_t arm = 0xff;
  const int row = screen(c, arm);
  if (row < 0) return false;
  q.rec.status = ChunkStatus::screened;
  q.rec.screened_row = static_cast<int16_t>(row);
  channel_.screened_row.store(row, std::memory_order_relaxed);
  channel_.screened_arm.store(arm, std::memory_order_relaxed);
  channel_.screened_ns.store(c.t_ready_ns, std::memory_order_relaxed);
  channel_.screened.fetch_add(1, std::memory_order_release);
  channel_.declined.store(q.request, std::memory_order_release);
  score_previous(c, info, q.rec);
  if (telemetry_) telemetry_->push_chunk(q.rec);
  record(q, c.actions.data());
  return true;
}

// The first row (0..E-1) whose SI target, clamped to the joint limits as the safety layer would, is non-finite or
// fails the geometry check; -1 when every one passes. arm: the arm the geometry check names.
int InferenceWorker::screen(const Chunk& c, uint8_t& arm) const noexcept {
  const hal::Limits& lim = cfg_.screen->limits();
  for (int k = 0; k < c.execute_steps; ++k) {
    hal::DualVector t = action_to_target(c, k, cfg_.gripper_scale);
    for (size_t i = 0; i < t.size(); ++i) {
      if (!std::isfinite(t[i])) {
        arm = static_cast<uint8_t>(i / hal::kDofPerArm);
        return k;
      }
      t[i] = std::clamp(t[i], lim.lower[i], lim.upper[i]);
    }
    const geometry::GeometryVerdict v = cfg_.screen->check_geometry(t);
    if (!v.ok()) {
      arm = v.arm;
      return k;
    }
  }
  return -1;
}

// The prediction made after the previous chunk, scored against this inference's encoder output (monitor.h). Its
// offset is measured from that chunk's action 0: its observation (async), or the newest frame at its arrival tick,
// which the loop reports in RequestInfo (sync). A chunk the loop did not execute (replaced, skipped) predicted for
// actions never taken: not comparable.
void InferenceWorker::score_previous(const Chunk& c, const RequestInfo& info, ChunkRecord& rec) noexcept {
  if (!monitor_on_ || !pending_.valid) return;
  pending_.valid = false;
  if (policy_.observed_features(observed_.data()) != InferStatus::ok) return;
  const int64_t P = cfg_.period_ns;
  const bool executed = info.active_id == pending_.chunk_id;
  int64_t t0 = pending_.t_obs_ns;
  if (pending_.sync && executed) {
    // The newest frame at the arrival tick, on the cameras' frame grid (this observation's phase): offsets then
    // count frames, as in async, instead of sitting half a period off every tick when the frames fall between ticks.
    const int64_t since = info.active_t0_ns - c.t_obs_ns;
    t0 = info.active_t0_ns - ((since % P) + P) % P;
  }
  rec.scored = true;
  rec.actual_offset_ns = c.t_obs_ns - t0;
  const int j = std::max(nearest_candidate(pending_.k.data(), pending_.n, rec.actual_offset_ns, P), 0);
  const int k = pending_.k[static_cast<size_t>(j)];
  rec.monitor_k = static_cast<int16_t>(k);
  rec.expected_offset_ns = static_cast<int64_t>(k) * P;
  const size_t n = static_cast<size_t>(patches_) * static_cast<size_t>(feature_dim_);
  const double score = surprise_score(predicted_.data() + static_cast<size_t>(j) * n, observed_.data(), patches_,
                                      feature_dim_, patch_map_.data());
  rec.comparable = executed && std::isfinite(score) && offset_comparable(k, rec.actual_offset_ns, P);
  rec.surprise = std::isfinite(score) ? static_cast<float>(score) : -1.0f;
  if (pending_.sync && executed) {
    settle_estimate_ns_ = rec.actual_offset_ns - static_cast<int64_t>(execute_steps_) * P;
    settle_measured_ = true;
  }
  rec.over_threshold = rec.comparable && cfg_.monitor.threshold >= 0 && score > cfg_.monitor.threshold;
  if (!rec.over_threshold) return;
  channel_.monitor_over_score.store(rec.surprise, std::memory_order_relaxed);
  channel_.monitor_over_ns.store(mono_ns(), std::memory_order_relaxed);
  if ((cfg_.monitor.mode == MonitorMode::hold || cfg_.monitor.mode == MonitorMode::stop) &&
      channel_.monitor_reaction.load(std::memory_order_relaxed) == 0) {
    channel_.monitor_reaction.store(static_cast<uint8_t>(cfg_.monitor.mode), std::memory_order_relaxed);
  }
  channel_.monitor_over.fetch_add(1, std::memory_order_release);
}

void InferenceWorker::note_pass(int64_t ns) noexcept {
  pass_ns_[pass_next_] = ns;
  pass_next_ = (pass_next_ + 1) % pass_ns_.size();
}

int64_t InferenceWorker::pass_estimate_ns() const noexcept {
  std::array<int64_t, 5> v{};
  size_t n = 0;
  for (int64_t p : pass_ns_) {  // insertion into sorted v[0, n)
    if (p <= 0) continue;
    size_t i = n++;
    for (; i > 0 && v[i - 1] > p; --i) v[i] = v[i - 1];
    v[i] = p;
  }
  return n == 0 ? 0 : v[(n - 1) / 2];  // the lower median: of the warm-up's two, the warm one
}

// The future pass for the chunk just published, at the offset of the frame the next inference is expected to
// encode (monitor.h choose_offset), every monitor.every-th chunk. sync: more candidates around it (monitor.h
// candidate_offsets) while the arms execute, each only when the time since the chunk was ready plus one more pass
// stays within half the chunk's execution and no new request waits.
void InferenceWorker::predict_next(const Chunk& c, const RequestInfo& info, uint32_t request) noexcept {
  if (!monitor_on_) return;
  if (published_count_++ % static_cast<uint32_t>(cfg_.monitor.every) != 0) return;
  OffsetInputs in;
  in.sync = info.sync;
  in.period_ns = cfg_.period_ns;
  in.execute_steps = c.execute_steps;
  in.horizon = c.horizon;
  in.t_obs_ns = c.t_obs_ns;
  in.t_ready_ns = c.t_ready_ns;
  int64_t lat = channel_.latency_p90_ns.load(std::memory_order_relaxed);
  if (lat <= 0) lat = cfg_.monitor.default_latency_ns;
  in.lead_ns = lat + cfg_.monitor.lead_margin_ns;
  in.t_grid_ns = c.t_request_ns;
  in.obs_age_ns = std::max<int64_t>(c.t_request_ns - c.t_obs_ns, 0);
  in.settle_ns = settle_measured_ ? settle_estimate_ns_ : cfg_.period_ns;
  const OffsetChoice choice = choose_offset(in);
  std::array<int, kMaxMonitorCandidates> ks{};
  const int wanted = candidate_offsets(choice.k, c.horizon, info.sync ? cfg_.monitor.sync_candidates : 1, ks.data());
  const size_t n = static_cast<size_t>(patches_) * static_cast<size_t>(feature_dim_);
  // sync: the arms execute the chunk meanwhile, half of it is the budget; async: done before the next request is due.
  const int64_t budget_end =
      info.sync ? c.t_ready_ns + static_cast<int64_t>(c.execute_steps) * cfg_.period_ns / 2
                : std::max(chunk_end_ns(c, cfg_.period_ns) - in.lead_ns, c.t_ready_ns + cfg_.period_ns);
  int done = 0;
  for (; done < wanted; ++done) {
    const int64_t t = mono_ns();
    const int64_t pass_ns = pass_estimate_ns();
    const bool first_fits = info.sync || pass_ns <= 0 || t + pass_ns <= budget_end;
    if (done == 0 && !first_fits) {
      monitor_skipped_.fetch_add(1, std::memory_order_relaxed);
      break;
    }
    if (done > 0 && (t + pass_ns > budget_end || channel_.bell.value() != request ||
                     !running_.load(std::memory_order_acquire))) {
      break;
    }
    if (policy_.predict_future(ks[static_cast<size_t>(done)], predicted_.data() + static_cast<size_t>(done) * n) !=
        InferStatus::ok) {
      break;
    }
    note_pass(mono_ns() - t);
  }
  if (done == 0) {
    pending_.valid = false;  // nothing predicted for this chunk: the next inference scores nothing
    return;
  }
  pending_.valid = true;
  pending_.sync = info.sync;
  pending_.chunk_id = c.id;
  pending_.n = done;
  pending_.k = ks;
  pending_.t_obs_ns = c.t_obs_ns;
}

}  // namespace lewam::control
