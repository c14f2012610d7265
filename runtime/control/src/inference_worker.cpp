#include "lewam/control/inference_worker.h"

#include <algorithm>
#include <cstring>
#include <string>

#include "lewam/control/recorder.h"
#include "lewam/control/schedule.h"

namespace lewam::control {

InferenceWorker::InferenceWorker(Policy& policy, const hal::ArmSystem& arm, CameraRig& cameras,
                                 ChunkChannel& channel, Telemetry* telemetry, const InferenceConfig& config)
    : policy_(policy), arm_(arm), cameras_(cameras), channel_(channel), telemetry_(telemetry), cfg_(config) {
  execute_steps_ = resolve_execute_steps(policy_, cfg_.execute_steps);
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

void InferenceWorker::handle(uint32_t request) noexcept {
  ChunkRecord rec;
  rec.t_request_ns = channel_.request_time_ns.load(std::memory_order_relaxed);
  // Read before answering: the loop rewrites it only for its next request (channel.h).
  const RequestInfo info = channel_.info;
  // Fresh frames only: a stale camera means no new inference (the loop holds when its queue drains).
  const int64_t now = mono_ns();
  const int64_t oldest = cameras_.oldest_newest_stamp_ns();
  if (cfg_.camera_stale_ns > 0 && (oldest == 0 || now - oldest > cfg_.camera_stale_ns)) {
    rec.status = ChunkStatus::camera_stale;
    rec.t_start_ns = rec.t_ready_ns = now;
    if (telemetry_) telemetry_->push_chunk(rec);
    channel_.declined.store(request, std::memory_order_release);
    return;
  }
  std::array<ImageView, 3> views{};
  std::array<int64_t, 3> stamps{};
  cameras_.take_latest(views, stamps);
  hal::DualArmState st{};
  const bool have_state = arm_.read_state(st);

  Chunk& c = channel_.mailbox.write_buffer();
  c.t_obs_ns = std::min({stamps[0], stamps[1], stamps[2]});
  c.obs_state = have_state ? st.measured() : hal::DualVector{};
  c.t_request_ns = rec.t_request_ns;
  c.request = request;
  c.horizon = policy_.horizon();
  c.execute_steps = execute_steps_;
  c.mode = policy_.config().action_mode;
  c.guidance = Chunk::Guidance::none;
  c.guide_rows = c.guide_delay = 0;

  // RTC guidance toward what the loop has committed to execute (schedule.h).
  ChunkGuidance guidance;
  const int64_t start = mono_ns();
  const ChunkGuidance* gp = rtc_active() && have_state ? guide(c, info, start, guidance) : nullptr;

  // Recording: the noise is drawn here (the same samples infer() would draw) so the record can replay it.
  const float* noise = nullptr;
  if (cfg_.recorder) {
    policy_.draw_noise(noise_.data());
    noise = noise_.data();
  }
  in_infer_.store(true, std::memory_order_release);
  c.t_infer_start_ns = start;
  const InferStatus s = policy_.infer(views[0], views[1], views[2], cfg_.task_id, noise, c.actions.data(), nullptr, gp);
  if (cfg_.latency_hook) {
    const int64_t extra = cfg_.latency_hook(cfg_.latency_hook_ctx, request);
    if (extra > 0) sleep_until_ns(mono_ns() + extra);
  }
  c.t_ready_ns = mono_ns();
  in_infer_.store(false, std::memory_order_release);
  if (s == InferStatus::bad_guidance) rtc_disabled_.store(true, std::memory_order_relaxed);  // never again this rollout
  rec.guidance = static_cast<uint8_t>(c.guidance);
  rec.guide_rows = c.guide_rows;
  rec.guide_delay = c.guide_delay;

  rec.t_obs_ns = c.t_obs_ns;
  rec.t_start_ns = c.t_infer_start_ns;
  rec.t_ready_ns = c.t_ready_ns;
  rec.infer_status = static_cast<uint8_t>(s);
  note_latency(c.t_ready_ns - c.t_infer_start_ns);
  auto record = [&](const float* actions) noexcept {  // a copy into a preallocated slot, or dropped and counted
    if (!cfg_.recorder) return;
    const hal::DualVector obs = have_state ? st.measured() : hal::DualVector{};
    RecordInput r;
    r.request = request;
    r.task_id = cfg_.task_id;
    r.status = s;
    r.views = views.data();
    r.camera_stamps_ns = stamps.data();
    r.state = have_state ? obs.data() : nullptr;
    r.noise = noise;
    r.guidance = gp;
    r.actions = actions;
    r.t_request_ns = rec.t_request_ns;
    r.t_obs_ns = rec.t_obs_ns;
    r.t_start_ns = rec.t_start_ns;
    r.t_ready_ns = rec.t_ready_ns;
    r.infer_total_ns = policy_.last_timings().total_ns;
    cfg_.recorder->try_record(r);
  };
  // A delta chunk needs the state at the observation; without it the chunk is unusable.
  if (s != InferStatus::ok || (c.mode == ActionMode::delta_joints && !have_state)) {
    rec.status = ChunkStatus::policy_error;
    if (telemetry_) telemetry_->push_chunk(rec);
    channel_.declined.store(request, std::memory_order_release);
    record(c.actions.data());
    return;
  }
  c.id = next_id_++;
  rec.chunk_id = c.id;
  // Copied before publish (the loop may take it at once, and the worker no longer owns the slot after).
  std::memcpy(static_cast<void*>(&published_[published_next_]), &c, sizeof(Chunk));
  published_next_ = (published_next_ + 1) % published_.size();
  const Chunk& sent = published_[(published_next_ + published_.size() - 1) % published_.size()];
  channel_.mailbox.publish();
  if (telemetry_) telemetry_->push_chunk(rec);
  record(sent.actions.data());  // after publishing: the copy adds nothing to the chunk's latency
}

}  // namespace lewam::control
