#include "lewam/hal/piper_arm.h"

#include <algorithm>
#include <cerrno>
#include <cstdarg>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <string>
#include <variant>

#include "lewam/hal/piper_codec.h"

namespace lewam::hal {

namespace pc = lewam::hal::piper;

namespace {

enum Phase : int { kIdle = 0, kConnected = 1, kRunning = 2, kStopping = 3, kStopped = 4 };

constexpr int kRing = 4;  // per-joint history of enable bits used for "N confirmations after the request"

struct BitSample {
  int64_t stamp = 0;
  bool on = false;
};

struct BitHistory {
  BitSample s[kRing];
  int n = 0;  // total pushes
  void push(int64_t stamp, bool on) {
    s[n % kRing] = {stamp, on};
    ++n;
  }
  // The last `count` samples all have value `on` and were received after `after_ns`.
  bool confirmed(bool on, int count, int64_t after_ns) const {
    if (count > kRing) count = kRing;
    if (count < 1) count = 1;
    if (n < count) return false;
    for (int k = 0; k < count; ++k) {
      const BitSample& b = s[(n - 1 - k) % kRing];
      if (b.on != on || b.stamp <= after_ns) return false;
    }
    return true;
  }
};

void sleep_ns(int64_t ns) { std::this_thread::sleep_for(std::chrono::nanoseconds(ns)); }

std::string fmt(const char* f, ...) __attribute__((format(printf, 1, 2)));
std::string fmt(const char* f, ...) {
  char buf[512];
  va_list ap;
  va_start(ap, f);
  std::vsnprintf(buf, sizeof buf, f, ap);
  va_end(ap);
  return buf;
}

int watch_slot_of(uint32_t id) {
  switch (id) {
    case 0x2A5: return static_cast<int>(WatchSlot::j12);
    case 0x2A6: return static_cast<int>(WatchSlot::j34);
    case 0x2A7: return static_cast<int>(WatchSlot::j56);
    case 0x2A1: return static_cast<int>(WatchSlot::status);
    case 0x2A8: return static_cast<int>(WatchSlot::gripper);
    default: break;
  }
  if (id >= 0x261 && id <= 0x266) return static_cast<int>(WatchSlot::drv1) + static_cast<int>(id - 0x261);
  return -1;
}

}  // namespace

// Fault detail encoding for FaultCause::arm_status (documented in docs/hal.md).
namespace detail_code {
constexpr uint32_t kControlMode = 0x01000000;  // | control mode byte
constexpr uint32_t kArmStatus = 0x02000000;    // | status byte
constexpr uint32_t kErrorBits = 0x03000000;    // | 0x2A1 bytes 6-7
constexpr uint32_t kDriver = 0x04000000;       // | joint << 8 | 0x26x status byte
constexpr uint32_t kGripper = 0x05000000;      // | 0x2A8 status byte
constexpr uint32_t kMoveMode = 0x06000000;     // | move mode byte
}  // namespace detail_code

struct PiperArm::Snapshot {
  bool valid = false;
  bool enabled = false;
  int64_t joints_stamp_ns = 0;
  double q[kJointsPerArm] = {};
  double gripper_m = 0.0;
  uint64_t seq = 0;
};

struct PiperArm::Impl {
  explicit Impl(const PiperArmConfig& c) : wd(c.watchdog) {}

  // ---- shared, lock-free ----
  std::atomic<int> phase{kIdle};
  std::atomic<bool> held{false};
  std::atomic<bool> fault_claimed{false};
  std::atomic<uint64_t> fault_word{0};  // cause | detail << 32; published after fault_since
  std::atomic<int64_t> fault_since{0};
  std::atomic<bool> rx_stop{false};
  std::atomic<bool> wd_arm_request{false};
  std::atomic<bool> wd_disarm_request{false};
  std::atomic<bool> monitor_content{false};  // status / enable checks of the running phase
  std::atomic<bool> gripper_fitted{false};
  std::atomic<bool> gripper_enabled_by_us{false};  // step 6 sent 0x159 enable: shutdown sends gripper-off frames
  std::atomic<bool> gripper_monitor{true};  // cleared before the gripper-off frames of shutdown
  std::atomic<uint64_t> c_commands{0}, c_sets{0}, c_non_finite{0}, c_out_of_range{0}, c_range_clamped{0},
      c_step_clamped{0};
  WriteFailTracker writes;
  void (*listener)(void*, const PiperArm&, ArmFault) = nullptr;
  void* listener_ctx = nullptr;
  Seqlock<Snapshot> snap;

  // ---- receive thread only ----
  std::thread rx;
  Watchdog wd;
  Snapshot rx_snap;
  bool seen_joint[3] = {false, false, false};
  int64_t joint_stamp[3] = {0, 0, 0};
  pc::FirmwareAssembler fw;

  // ---- shared under mu (start-up, diagnostics) ----
  mutable std::mutex mu;
  int64_t last_rx[kWatchSlots] = {};
  BitHistory joint_enable[kJointsPerArm];
  BitHistory gripper_enable;
  ArmDiagnostics diag;
  int64_t status_stamp = 0;
  int64_t limit_reply_stamp[kJointsPerArm] = {};
  int64_t first_foreign_ns = 0;
  uint32_t first_foreign_id = 0;
  double gripper_stroke = 0.0;
  int64_t gripper_stamp = 0;

  // ---- command thread only ----
  ArmVector last_sent{};
};

PiperArm::PiperArm(CanTransport& transport, PiperArmConfig cfg)
    : tx_(&transport), cfg_(std::move(cfg)), limits_(cfg_.limits), impl_(std::make_unique<Impl>(cfg_)) {
  impl_->diag.effective = limits_;
}

PiperArm::PiperArm(std::unique_ptr<CanTransport> transport, PiperArmConfig cfg)
    : owned_(std::move(transport)), tx_(owned_.get()), cfg_(std::move(cfg)), limits_(cfg_.limits),
      impl_(std::make_unique<Impl>(cfg_)) {
  impl_->diag.effective = limits_;
}

PiperArm::~PiperArm() {
  Impl& I = *impl_;
  I.rx_stop.store(true);
  if (I.rx.joinable()) {
    tx_->shutdown();
    I.rx.join();
  }
}

void PiperArm::set_fault_listener(void (*fn)(void*, const PiperArm&, ArmFault), void* ctx) noexcept {
  impl_->listener_ctx = ctx;
  impl_->listener = fn;
}

// --------------------------------------------------------------------------------------------------- faults --
void PiperArm::latch_fault(FaultCause cause, uint32_t detail) noexcept {
  if (cause == FaultCause::none) return;
  Impl& I = *impl_;
  const int64_t now = monotonic_ns();
  // Stop streaming first, then claim the latch (first cause wins), fill in the time, publish the word last: a reader
  // that sees the word also sees its time (release/acquire).
  I.held.store(true, std::memory_order_release);
  if (I.fault_claimed.exchange(true, std::memory_order_acq_rel)) return;
  I.fault_since.store(now, std::memory_order_relaxed);
  const uint64_t word = static_cast<uint64_t>(cause) | (static_cast<uint64_t>(detail) << 32);
  I.fault_word.store(word, std::memory_order_release);
  if (I.listener) I.listener(I.listener_ctx, *this, ArmFault{cause, now, detail});
}

ArmFault PiperArm::fault() const noexcept {
  const Impl& I = *impl_;
  ArmFault f;
  const uint64_t w = I.fault_word.load(std::memory_order_acquire);
  if (w == 0) return f;
  f.cause = static_cast<FaultCause>(w & 0xFF);
  f.detail = static_cast<uint32_t>(w >> 32);
  f.since_ns = I.fault_since.load(std::memory_order_relaxed);
  return f;
}

bool PiperArm::running() const noexcept {
  const Impl& I = *impl_;
  return I.phase.load(std::memory_order_acquire) == kRunning && !I.held.load(std::memory_order_acquire) &&
         I.fault_word.load(std::memory_order_acquire) == 0;
}

CommandResult PiperArm::gate() const noexcept {
  const Impl& I = *impl_;
  const int ph = I.phase.load(std::memory_order_acquire);
  if (ph != kRunning) return ph == kStopping ? CommandResult::holding : CommandResult::not_running;
  if (I.held.load(std::memory_order_acquire) || I.fault_word.load(std::memory_order_acquire) != 0)
    return CommandResult::holding;
  return CommandResult::sent;
}

uint64_t PiperArm::state_version() const noexcept { return impl_->snap.version(); }

void PiperArm::hold() noexcept { impl_->held.store(true, std::memory_order_release); }

// ----------------------------------------------------------------------------------------------- read state --
bool PiperArm::read_state(ArmState& out) const noexcept {
  const Impl& I = *impl_;
  Snapshot s;
  if (!I.snap.load(s)) return false;
  out.valid = s.valid;
  out.enabled = s.enabled;
  out.streaming = running();
  out.joints_stamp_ns = s.joints_stamp_ns;
  for (int j = 0; j < kJointsPerArm; ++j) out.q[j] = s.q[j];
  out.gripper_m = s.gripper_m;
  out.fault = fault();
  return s.valid;
}

// ------------------------------------------------------------------------------------------ receive thread --
namespace {

void publish(PiperArm::Impl& I) {
  ++I.rx_snap.seq;
  I.snap.store(I.rx_snap);
}

}  // namespace

namespace {

// What one decoded feedback frame updates, a function per message type (std::visit), under I.mu. `content`: the
// running phase's status and enable checks are on (they latch faults); `gripper`: also for the gripper.
struct FeedbackUpdate {
  PiperArm& arm;
  PiperArm::Impl& I;
  int64_t now;
  bool content, gripper;

  void operator()(const pc::JointFeedback& jf) const {
    const int p = jf.pair;
    if (p < 0 || p > 2) return;
    if (std::abs(jf.raw[0]) > pc::kJointFeedbackAbsurdRaw || std::abs(jf.raw[1]) > pc::kJointFeedbackAbsurdRaw) {
      ++I.diag.decode_errors;  // corrupt-value filter (docs/piper-protocol.md §4.2): unused, not counted as fresh
      return;
    }
    I.rx_snap.q[2 * p] = jf.rad[0];
    I.rx_snap.q[2 * p + 1] = jf.rad[1];
    I.seen_joint[p] = true;
    I.joint_stamp[p] = now;
    I.rx_snap.joints_stamp_ns = now;
    I.rx_snap.valid = I.seen_joint[0] && I.seen_joint[1] && I.seen_joint[2];
    publish(I);
  }

  void operator()(const pc::ArmStatus& st) const {
    I.status_stamp = now;
    I.diag.have_status = true;
    I.diag.status.control_mode = st.raw[0];
    I.diag.status.arm_status = st.raw[1];
    I.diag.status.move_mode = st.raw[2];
    I.diag.status.teach_state = st.raw[3];
    I.diag.status.motion_status = st.raw[4];
    I.diag.status.trajectory_point = st.trajectory_point;
    I.diag.status.error_bits = st.error_bits;
    if (!content) return;
    if (st.control_mode != pc::ControlMode::can_command)
      arm.latch_fault(FaultCause::arm_status, detail_code::kControlMode | st.raw[0]);
    else if (st.move_mode != pc::MoveMode::j)
      arm.latch_fault(FaultCause::arm_status, detail_code::kMoveMode | st.raw[2]);
    else if (st.status != pc::ArmStatusCode::normal)
      arm.latch_fault(FaultCause::arm_status, detail_code::kArmStatus | st.raw[1]);
    else if ((st.error_bits & 0x3F3F) != 0)
      arm.latch_fault(FaultCause::arm_status, detail_code::kErrorBits | st.error_bits);
  }

  void operator()(const pc::DriverLowSpeed& lo) const {
    const int j = lo.joint - 1;
    if (j < 0 || j >= kJointsPerArm) return;
    I.diag.driver_status[j] = lo.status;
    I.diag.driver_voltage[j] = lo.voltage_v;
    I.diag.driver_temp[j] = lo.driver_temp_c;
    I.diag.motor_temp[j] = lo.motor_temp_c;
    const bool was_all = I.rx_snap.enabled;
    I.diag.joint_enabled[j] = lo.enabled();
    I.joint_enable[j].push(now, lo.enabled());
    bool all = true;
    for (bool e : I.diag.joint_enabled) all = all && e;
    I.rx_snap.enabled = all;
    if (all != was_all) publish(I);
    if (!content) return;
    if (!lo.enabled()) {
      arm.latch_fault(FaultCause::enable_lost, static_cast<uint32_t>(j + 1));
    } else if (lo.status & (pc::driver_bits::kDriverError | pc::driver_bits::kCollision | pc::driver_bits::kStall)) {
      arm.latch_fault(FaultCause::arm_status, detail_code::kDriver | (static_cast<uint32_t>(j + 1) << 8) | lo.status);
    }
  }

  void operator()(const pc::DriverHighSpeed& hi) const {
    const int j = hi.joint - 1;
    if (j < 0 || j >= kJointsPerArm) return;
    I.diag.speed[j] = hi.speed_rad_s;
    I.diag.current[j] = hi.current_a;
  }

  void operator()(const pc::GripperFeedback& g) const {
    if (std::abs(g.stroke_m) > pc::kGripperAbsurdStrokeM) {
      ++I.diag.decode_errors;
      return;
    }
    I.diag.gripper_status = g.status;
    I.diag.gripper_effort = g.effort_nm;
    I.diag.gripper_enabled = g.enabled();
    I.gripper_enable.push(now, g.enabled());
    I.gripper_stroke = g.stroke_m;
    I.gripper_stamp = now;
    I.rx_snap.gripper_m = g.stroke_m;
    publish(I);
    if (!content || !gripper) return;
    if (!g.enabled()) arm.latch_fault(FaultCause::enable_lost, 7);
    else if (g.status & 0x20) arm.latch_fault(FaultCause::arm_status, detail_code::kGripper | g.status);
  }

  void operator()(const pc::JointLimitReply& lr) const {
    const int j = lr.joint - 1;
    if (j < 0 || j >= kJointsPerArm) return;
    I.diag.reported[j] = ReportedJointLimit{true, lr.min_rad, lr.max_rad, lr.max_speed_rad_s};
    I.limit_reply_stamp[j] = now;
  }

  void operator()(const pc::FirmwareFrame& fwf) const {
    if (fwf.is_query()) return;
    I.fw.add(fwf);
    char v[16];
    if (I.diag.firmware.empty() && I.fw.version(v, sizeof v)) I.diag.firmware = v;  // start-up only, once
  }

  // Every other message (end poses, setting acks, the host's own requests seen on the bus) updates nothing.
  template <class Other>
  void operator()(const Other&) const {}
};

}  // namespace

static void handle_frame(PiperArm& arm, PiperArm::Impl& I, const RecvResult& r, bool content, bool gripper) {
  const CanFrame& f = r.frame;
  const int64_t now = r.stamp_ns;
  if (!f.is_std_data()) return;
  const uint32_t id = f.std_id();
  I.wd.on_data_frame();
  if (pc::id::is_commander(id)) {
    {
      std::lock_guard<std::mutex> lk(I.mu);
      ++I.diag.foreign_frames;
      if (I.first_foreign_ns == 0) {
        I.first_foreign_ns = now;
        I.first_foreign_id = id;
      }
    }
    arm.latch_fault(FaultCause::foreign_commander, id);
    return;
  }
  const int slot = watch_slot_of(id);
  if (slot >= 0) I.wd.on_frame(static_cast<WatchSlot>(slot), now);

  const pc::DecodeResult d = pc::decode(f);
  std::lock_guard<std::mutex> lk(I.mu);
  ++I.diag.frames_received;
  if (id >= 0x250 && id < 0x2B0) ++I.diag.per_id[id - 0x250]; else ++I.diag.per_id_other;
  if (!d.ok()) {
    if (d.error != pc::DecodeError::unknown_id) ++I.diag.decode_errors;
    return;
  }
  if (slot >= 0) I.last_rx[slot] = now;
  std::visit(FeedbackUpdate{arm, I, now, content, gripper}, d.msg);
}

static void handle_event(PiperArm& arm, PiperArm::Impl& I, const RecvResult& r) {
  const LinkEvent& e = r.event;
  const int64_t now = r.stamp_ns;
  {
    std::lock_guard<std::mutex> lk(I.mu);
    ++I.diag.link_events;
  }
  if (e.has(kEvBusOff)) I.wd.on_bus_off(now);
  if (e.has(kEvErrorPassive)) I.wd.on_error_passive(true, now);
  if (e.has(kEvErrorActive)) I.wd.on_error_passive(false, now);
  if (e.has(kEvRxOverflow)) I.wd.on_rx_overflow(now);
  if (e.has(kEvAckError)) I.wd.on_ack_error(now);
  if (e.has(kEvLinkDown)) arm.latch_fault(FaultCause::write_failed, ENETDOWN);
}

void rx_loop(PiperArm* arm_ptr, PiperArm::Impl* impl, CanTransport* tx, const PiperArmConfig* cfg) {
  PiperArm& arm = *arm_ptr;
  PiperArm::Impl& I = *impl;
  while (!I.rx_stop.load(std::memory_order_acquire)) {
    const RecvResult r = tx->receive(cfg->rx_poll_ns);
    const bool content = I.monitor_content.load(std::memory_order_acquire);
    if (r.kind == RecvKind::frame) {
      handle_frame(arm, I, r, content,
                   I.gripper_fitted.load(std::memory_order_relaxed) && I.gripper_monitor.load(std::memory_order_acquire));
    } else if (r.kind == RecvKind::event) {
      handle_event(arm, I, r);
    } else if (r.kind == RecvKind::closed) {
      if (!I.rx_stop.load(std::memory_order_acquire)) arm.latch_fault(FaultCause::write_failed, ENETDOWN);
      break;
    }
    const int64_t now = monotonic_ns();
    if (I.wd_disarm_request.exchange(false, std::memory_order_acq_rel)) I.wd.disarm();
    if (I.wd_arm_request.exchange(false, std::memory_order_acq_rel))
      I.wd.arm(now, I.gripper_fitted.load(std::memory_order_relaxed));
    const WatchdogVerdict v = I.wd.check(now);
    if (v.cause != FaultCause::none) arm.latch_fault(v.cause, v.detail);
    if (I.wd.armed() && I.writes.run_expired(now, cfg->watchdog))
      arm.latch_fault(FaultCause::write_failed, static_cast<uint32_t>(I.writes.last_errno()));
    if (v.degraded != I.diag.degraded) {
      std::lock_guard<std::mutex> lk(I.mu);
      I.diag.degraded = v.degraded;
    }
  }
}

// ------------------------------------------------------------------------------------------------- sending --
namespace {
// Send one frame and account for it; returns true on success.
bool send_counted(CanTransport& tx, PiperArm& arm, WriteFailTracker& w, const WatchdogConfig& wc,
                  const CanFrame& f) noexcept {
  const SendResult r = tx.send(f);
  const int64_t now = monotonic_ns();
  const int err = r.sys_errno != 0 ? r.sys_errno
                                   : (r.status == SendStatus::no_buffer_space ? ENOBUFS
                                      : r.status == SendStatus::would_block   ? EAGAIN
                                      : r.status == SendStatus::link_down     ? ENETDOWN
                                                                              : EIO);
  if (w.on_result(r.ok(), r.ok() ? 0 : err, now, wc)) arm.latch_fault(FaultCause::write_failed, static_cast<uint32_t>(err));
  return r.ok();
}
}  // namespace

// Encode and send one frame set (0x151, 0x155-0x157, 0x159). `target` is already inside the limits.
static int send_set(PiperArm& arm, CanTransport& tx, PiperArm::Impl& I, const PiperArmConfig& cfg,
                    const ArmVector& target, uint8_t speed, ArmVector& last_sent) noexcept {
  pc::MotionCtrl2 m;
  m.control_mode = pc::ControlMode::can_command;
  m.move_mode = pc::MoveMode::j;
  m.speed_pct = speed;
  m.mit = pc::MitMode::position_velocity;
  m.install = static_cast<pc::InstallPose>(cfg.installation_pose);
  int ok = 0;
  ok += send_counted(tx, arm, I.writes, cfg.watchdog, pc::encode(m));
  for (int p = 0; p < 3; ++p) {
    pc::JointCtrl jc;
    jc.pair = static_cast<uint8_t>(p);
    jc.rad = {target[2 * p], target[2 * p + 1]};
    if (send_counted(tx, arm, I.writes, cfg.watchdog, pc::encode(jc))) {
      last_sent[2 * p] = target[2 * p];
      last_sent[2 * p + 1] = target[2 * p + 1];
      ++ok;
    }
  }
  if (I.gripper_fitted.load(std::memory_order_relaxed)) {
    pc::GripperCtrl g;
    g.stroke_m = target[kJointsPerArm];
    g.effort_nm = cfg.gripper_effort_nm;
    g.enable = true;
    if (send_counted(tx, arm, I.writes, cfg.watchdog, pc::encode(g))) {
      last_sent[kJointsPerArm] = target[kJointsPerArm];
      ++ok;
    }
  }
  I.c_sets.fetch_add(1, std::memory_order_relaxed);
  return ok;
}

CommandResult PiperArm::command(const ArmVector& target) noexcept {
  Impl& I = *impl_;
  if (const CommandResult g = gate(); g != CommandResult::sent) return g;
  I.c_commands.fetch_add(1, std::memory_order_relaxed);
  ArmVector out;
  const ClampResult c = clamp_target(limits_, I.last_sent, target, out);
  if (!c.finite) {
    I.c_non_finite.fetch_add(1, std::memory_order_relaxed);
    if (cfg_.non_finite_latches_fault) latch_fault(FaultCause::invalid_target, c.first_bad);
    return CommandResult::rejected_non_finite;
  }
  if (c.range_clamped) {
    I.c_range_clamped.fetch_add(1, std::memory_order_relaxed);
    if (cfg_.out_of_range == OutOfRangePolicy::reject) {
      I.c_out_of_range.fetch_add(1, std::memory_order_relaxed);
      return CommandResult::rejected_out_of_range;
    }
  }
  if (c.step_clamped) I.c_step_clamped.fetch_add(1, std::memory_order_relaxed);
  send_set(*this, *tx_, I, cfg_, out, cfg_.speed_percent, I.last_sent);
  // A fault latched by one of these writes means the frames after it may not have gone out; report holding.
  if (I.fault_word.load(std::memory_order_acquire) != 0) return CommandResult::holding;
  return CommandResult::sent;
}

// ------------------------------------------------------------------------------------------------ start-up --
namespace {

template <class Pred>
bool wait_for(int64_t deadline_ns, Pred pred, int64_t poll_ns = 1'000'000) {
  for (;;) {
    if (pred()) return true;
    if (monotonic_ns() >= deadline_ns) return pred();
    sleep_ns(poll_ns);
  }
}

const char* slot_name(int s) {
  static const char* const kN[kWatchSlots] = {"0x2A5", "0x2A6", "0x2A7", "0x2A1", "0x261", "0x262",
                                              "0x263", "0x264", "0x265", "0x266", "0x2A8"};
  return (s >= 0 && s < kWatchSlots) ? kN[s] : "?";
}

}  // namespace

namespace {

// Why start-up step 3 refuses to drive the arm (nullptr: it may) and the fault detail (detail_code) it latches.
struct StatusProblem {
  const char* why = nullptr;
  uint32_t detail = 0;
};

StatusProblem status_problem(const ArmStatusInfo& st, const std::array<uint8_t, kJointsPerArm>& drv) {
  if (st.control_mode == 0x02) return {"control mode 0x02 = teach (drag) mode", detail_code::kControlMode | 2};
  if (st.control_mode == 0x06)
    return {"control mode 0x06 = linkage teaching input (leader arm)", detail_code::kControlMode | 6};
  if (st.arm_status != 0x00) return {"arm status not normal", detail_code::kArmStatus | st.arm_status};
  if ((st.error_bits & 0x3F3F) != 0)
    return {"0x2A1 error bits set (angle limit / joint comm)", detail_code::kErrorBits | st.error_bits};
  for (int j = 0; j < kJointsPerArm; ++j) {
    if (drv[j] & (pc::driver_bits::kDriverError | pc::driver_bits::kCollision | pc::driver_bits::kStall))
      return {"driver error / collision / stall bit in 0x26x",
              detail_code::kDriver | (static_cast<uint32_t>(j + 1) << 8) | drv[j]};
  }
  return {};
}

// The start-up steps 1-6 (docs/hal.md §2.1) of connect() and enable(), each a function returning the step's error,
// and what they share.
struct StartupSteps {
  PiperArm& arm;
  PiperArm::Impl& I;
  CanTransport& tx;
  const PiperArmConfig& cfg;
  const char* nm = cfg.name.c_str();
  int64_t t0 = 0;  // when listening began: only feedback received after it counts
  bool gripper_seen = false;
  std::array<ReportedJointLimit, kJointsPerArm> reported{};
  // The feedback every arm sends: 0x2A1 status, 0x2A5-0x2A7 joints, 0x261-0x266 drivers.
  static constexpr int kRequired[] = {static_cast<int>(WatchSlot::status), 0, 1, 2, 4, 5, 6, 7, 8, 9};

  bool fresh(int slot) const { return I.last_rx[slot] > t0; }  // under I.mu

  // Step 1: the receive thread, once the frames queued before it are discarded (they would be stamped now and look
  // fresh). Bounded: at most 50 ms or 100k frames; link events among them still count (bus-off & co.).
  void start_receiver() {
    if (I.rx.joinable()) return;
    const int64_t drain_end = monotonic_ns() + 50'000'000;
    for (int k = 0; k < 100000 && monotonic_ns() < drain_end; ++k) {
      const RecvResult r = tx.receive(0);
      if (r.kind == RecvKind::timeout || r.kind == RecvKind::closed) break;
      if (r.kind == RecvKind::event) handle_event(arm, I, r);
    }
    I.rx_stop.store(false);
    I.rx = std::thread(rx_loop, &arm, &I, &tx, &cfg);
  }

  // Step 2: every required feedback id fresh within the listen timeout, then the gripper's.
  Status listen() {
    t0 = monotonic_ns();
    const bool ok = wait_for(t0 + cfg.listen_timeout_ns, [&] {
      if (I.fault_word.load() != 0) return true;
      std::lock_guard<std::mutex> lk(I.mu);
      for (int s : kRequired)
        if (!fresh(s)) return false;
      return true;
    });
    if (Status s = listen_fault(); !s) return s;
    if (!ok) return listen_timeout();
    return listen_gripper();
  }

  Status listen_fault() {
    const ArmFault f0 = arm.fault();
    if (f0.cause == FaultCause::foreign_commander) {
      std::lock_guard<std::mutex> lk(I.mu);
      bool any_feedback = false;
      for (int s : kRequired) any_feedback = any_feedback || fresh(s);
      return Status::error(fmt("arm %s (%s) start-up step 2 (listen): foreign 0x%03X frames on the bus%s; both arms "
                               "must be followers (0x470 0xFC) with no leader or other host on the bus",
                               nm, tx.name(), f0.detail, any_feedback ? "" : " and no feedback: the arm is a leader"));
    }
    if (f0.cause != FaultCause::none)
      return Status::error(fmt("arm %s (%s) start-up step 2 (listen): fault %s (detail 0x%X)", nm, tx.name(),
                               to_string(f0.cause), f0.detail));
    return Status::ok();
  }

  Status listen_timeout() {
    std::string missing;
    bool none = true;
    {
      std::lock_guard<std::mutex> lk(I.mu);
      for (int s : kRequired) {
        if (!fresh(s)) {
          if (!missing.empty()) missing += ",";
          missing += slot_name(s);
        } else {
          none = false;
        }
      }
    }
    arm.latch_fault(FaultCause::startup_timeout, 2);
    return Status::error(fmt("arm %s (%s) start-up step 2 (listen): %s within %.0f ms (missing %s)%s", nm, tx.name(),
                             none ? "no feedback at all" : "incomplete feedback", cfg.listen_timeout_ns / 1e6,
                             missing.c_str(), none ? ": no arm, arm unpowered, or wrong interface" : ""));
  }

  // The gripper reports at the high rate: give it a few more cycles.
  Status listen_gripper() {
    if (cfg.gripper != GripperPolicy::absent) {
      gripper_seen = wait_for(monotonic_ns() + 50'000'000, [&] {
        std::lock_guard<std::mutex> lk(I.mu);
        return fresh(static_cast<int>(WatchSlot::gripper));
      });
      if (!gripper_seen && cfg.gripper == GripperPolicy::required) {
        arm.latch_fault(FaultCause::startup_timeout, 2);
        return Status::error(fmt("arm %s (%s) start-up step 2 (listen): no gripper feedback 0x2A8 but the gripper is "
                                 "configured as required", nm, tx.name()));
      }
    }
    I.gripper_fitted.store(gripper_seen);
    return Status::ok();
  }

  // Step 3: the arm reports a state we may drive from (status_problem).
  Status check_status() {
    ArmStatusInfo st;
    std::array<uint8_t, kJointsPerArm> drv{};
    {
      std::lock_guard<std::mutex> lk(I.mu);
      st = I.diag.status;
      drv = I.diag.driver_status;
    }
    const StatusProblem p = status_problem(st, drv);
    if (!p.why) return Status::ok();
    arm.latch_fault(FaultCause::arm_status, p.detail);
    return Status::error(fmt("arm %s (%s) start-up step 3 (status): %s (control mode 0x%02X, status 0x%02X, error bits "
                             "0x%04X); needs an operator reset", nm, tx.name(), p.why, st.control_mode, st.arm_status,
                             st.error_bits));
  }

  // Step 4: firmware version (0x4AF) and each joint's limits (0x472 -> 0x473) into `reported`.
  Status query_firmware_limits() {
    if (!cfg.query_firmware_limits) return Status::ok();
    const int64_t tq = monotonic_ns();
    send_counted(tx, arm, I.writes, cfg.watchdog, pc::encode(pc::FirmwareFrame::query()));
    for (int j = 1; j <= kJointsPerArm; ++j) {
      pc::LimitQuery q;
      q.joint = static_cast<uint8_t>(j);
      q.kind = pc::LimitQueryKind::angle_and_speed;
      send_counted(tx, arm, I.writes, cfg.watchdog, pc::encode(q));
    }
    const bool all = wait_for(tq + cfg.query_timeout_ns, [&] {
      std::lock_guard<std::mutex> lk(I.mu);
      for (int j = 0; j < kJointsPerArm; ++j)
        if (I.limit_reply_stamp[j] <= tq) return false;
      return !I.diag.firmware.empty();
    });
    std::string missing;
    {
      std::lock_guard<std::mutex> lk(I.mu);
      for (int j = 0; j < kJointsPerArm; ++j) {
        if (I.limit_reply_stamp[j] > tq) reported[j] = I.diag.reported[j];
        else missing += fmt("%sj%d", missing.empty() ? "" : ",", j + 1);
      }
    }
    if (!all && !missing.empty() && cfg.require_firmware_limits) {
      arm.latch_fault(FaultCause::startup_timeout, 4);
      return Status::error(fmt("arm %s (%s) start-up step 4 (query): no 0x473 limit reply for %s within %.0f ms", nm,
                               tx.name(), missing.c_str(), cfg.query_timeout_ns / 1e6));
    }
    return Status::ok();
  }

  bool joints_confirmed(int64_t epoch) const {  // under I.mu
    bool ok = true;
    for (int j = 0; j < kJointsPerArm; ++j)
      ok = ok && I.joint_enable[j].confirmed(true, cfg.enable_confirmations, epoch);
    return ok;
  }

  // Step 5: 0x471 enable, resent at a bounded rate, until N enabled reports per joint received after the first send.
  Status enable_joints() {
    const int64_t epoch = monotonic_ns();
    int64_t next_send = epoch;
    const int64_t deadline = epoch + cfg.enable_timeout_ns;
    bool ok = false;
    for (;;) {
      const int64_t now = monotonic_ns();
      if (I.fault_word.load() != 0) break;
      if (now >= next_send) {
        send_counted(tx, arm, I.writes, cfg.watchdog, pc::encode(pc::MotorEnable::enable_all()));
        next_send = now + cfg.enable_resend_ns;
      }
      {
        std::lock_guard<std::mutex> lk(I.mu);
        ok = joints_confirmed(epoch);
      }
      if (ok || now >= deadline) break;
      sleep_ns(1'000'000);
    }
    return ok ? Status::ok() : enable_joints_failed(epoch);
  }

  Status enable_joints_failed(int64_t epoch) {
    const ArmFault f = arm.fault();
    std::string which;
    {
      std::lock_guard<std::mutex> lk(I.mu);
      for (int j = 0; j < kJointsPerArm; ++j)
        if (!I.joint_enable[j].confirmed(true, cfg.enable_confirmations, epoch)) which += fmt(" j%d", j + 1);
    }
    send_counted(tx, arm, I.writes, cfg.watchdog, pc::encode(pc::MotorEnable::disable_all()));
    if (f.cause != FaultCause::none)
      return Status::error(fmt("arm %s (%s) start-up step 5 (enable): fault %s (detail 0x%X)", nm, tx.name(),
                               to_string(f.cause), f.detail));
    arm.latch_fault(FaultCause::startup_timeout, 5);
    return Status::error(fmt("arm %s (%s) start-up step 5 (enable): joints%s did not report enabled (0x26x bit6, %d "
                             "times after the request) within %.0f ms; disable sent", nm, tx.name(), which.c_str(),
                             cfg.enable_confirmations, cfg.enable_timeout_ns / 1e6));
  }

  // Step 6: gripper enable at the measured stroke, resent until 0x2A8 reports it enabled.
  Status enable_gripper() {
    if (!I.gripper_fitted.load()) return Status::ok();
    double stroke;
    uint8_t gst;
    {
      std::lock_guard<std::mutex> lk(I.mu);
      stroke = I.gripper_stroke;
      gst = I.diag.gripper_status;
    }
    stroke = std::clamp(stroke, arm.limits().lower[kJointsPerArm], arm.limits().upper[kJointsPerArm]);
    const int64_t gepoch = monotonic_ns();
    int64_t gnext = gepoch;
    bool gok = false;
    bool first = true;
    for (;;) {
      const int64_t now = monotonic_ns();
      if (I.fault_word.load() != 0) break;
      if (now >= gnext) {
        pc::GripperCtrl g;
        g.stroke_m = stroke;
        g.effort_nm = cfg.gripper_effort_nm;
        g.enable = true;
        g.clear_error = first && (gst & 0x3F) != 0;  // clear a latched gripper error once
        first = false;
        send_counted(tx, arm, I.writes, cfg.watchdog, pc::encode(g));
        I.gripper_enabled_by_us.store(true);
        gnext = now + cfg.enable_resend_ns;
      }
      {
        std::lock_guard<std::mutex> lk(I.mu);
        gok = I.gripper_enable.confirmed(true, 1, gepoch);
      }
      if (gok || now >= gepoch + cfg.gripper_enable_timeout_ns) break;
      sleep_ns(1'000'000);
    }
    return gok ? Status::ok() : enable_gripper_failed();
  }

  // A required gripper fails the start-up; an optional one is dropped with a warning.
  Status enable_gripper_failed() {
    const ArmFault f = arm.fault();
    if (f.cause != FaultCause::none)
      return Status::error(fmt("arm %s (%s) start-up step 6 (gripper): fault %s", nm, tx.name(), to_string(f.cause)));
    if (cfg.gripper == GripperPolicy::required) {
      arm.latch_fault(FaultCause::startup_timeout, 6);
      return Status::error(fmt("arm %s (%s) start-up step 6 (gripper enable): 0x2A8 bit6 not seen within %.0f ms",
                               nm, tx.name(), cfg.gripper_enable_timeout_ns / 1e6));
    }
    std::fprintf(stderr, "lewam-hal: arm %s: gripper did not enable within %.0f ms; running without gripper\n", nm,
                 cfg.gripper_enable_timeout_ns / 1e6);
    I.gripper_fitted.store(false);
    std::lock_guard<std::mutex> lk(I.mu);
    I.diag.gripper_fitted = false;
    return Status::ok();
  }
};

}  // namespace

Status PiperArm::connect() {
  Impl& I = *impl_;
  if (I.phase.load() >= kConnected) return Status::ok();
  if (Status s = cfg_.limits.validate(("arm " + cfg_.name + " configured limits").c_str()); !s) {
    latch_fault(FaultCause::limit_config, 0);
    return s;
  }
  StartupSteps steps{*this, I, *tx_, cfg_};
  steps.start_receiver();
  if (Status s = steps.listen(); !s) return s;
  if (Status s = steps.check_status(); !s) return s;
  if (Status s = steps.query_firmware_limits(); !s) return s;
  const ArmLimits eff = intersect(cfg_.limits, steps.reported);
  if (Status s = eff.validate(("arm " + cfg_.name + " limits (configured intersected with 0x473)").c_str()); !s) {
    latch_fault(FaultCause::limit_config, 0);
    return s;
  }
  limits_ = eff;
  {
    std::lock_guard<std::mutex> lk(I.mu);
    I.diag.effective = eff;
    I.diag.gripper_fitted = steps.gripper_seen;
  }
  I.phase.store(kConnected);
  return Status::ok();
}

Status PiperArm::enable() {
  Impl& I = *impl_;
  if (I.phase.load() < kConnected)
    if (Status s = connect(); !s) return s;
  StartupSteps steps{*this, I, *tx_, cfg_};
  if (Status s = steps.enable_joints(); !s) return s;
  return steps.enable_gripper();
}

Status PiperArm::start() {
  Impl& I = *impl_;
  const char* nm = cfg_.name.c_str();
  if (I.phase.load() == kRunning) return Status::ok();
  if (I.phase.load() > kRunning) return Status::error(fmt("arm %s: start() after shutdown", nm));
  if (Status s = enable(); !s) return s;

  // Step 7: mode CAN / MOVE J, confirmed by 0x2A1.
  bool mode_ok = false;
  for (int t = 0; t < cfg_.mode_tries && !mode_ok; ++t) {
    const int64_t ts = monotonic_ns();
    pc::MotionCtrl2 m;
    m.control_mode = pc::ControlMode::can_command;
    m.move_mode = pc::MoveMode::j;
    m.speed_pct = cfg_.speed_percent;
    m.install = static_cast<pc::InstallPose>(cfg_.installation_pose);
    send_counted(*tx_, *this, I.writes, cfg_.watchdog, pc::encode(m));
    mode_ok = wait_for(ts + cfg_.mode_timeout_ns, [&] {
      if (I.fault_word.load() != 0) return true;
      std::lock_guard<std::mutex> lk(I.mu);
      return I.status_stamp > ts && I.diag.status.control_mode == 0x01 && I.diag.status.move_mode == 0x01;
    });
    if (I.fault_word.load() != 0) mode_ok = false;
    if (I.fault_word.load() != 0) break;
  }
  if (!mode_ok) {
    const ArmFault f = fault();
    if (f.cause != FaultCause::none)
      return Status::error(fmt("arm %s (%s) start-up step 7 (mode): fault %s (detail 0x%X)", nm, tx_->name(),
                               to_string(f.cause), f.detail));
    ArmStatusInfo st;
    {
      std::lock_guard<std::mutex> lk(I.mu);
      st = I.diag.status;
    }
    latch_fault(FaultCause::startup_timeout, 7);
    return Status::error(fmt("arm %s (%s) start-up step 7 (mode): 0x2A1 did not show CAN control / MOVE J after %d "
                             "tries of %.0f ms (control mode 0x%02X, move mode 0x%02X)", nm, tx_->name(),
                             cfg_.mode_tries, cfg_.mode_timeout_ns / 1e6, st.control_mode, st.move_mode));
  }

  // Step 8: seed the command with the measured pose.
  Snapshot s;
  if (!I.snap.load(s) || !s.valid) {
    latch_fault(FaultCause::startup_timeout, 8);
    return Status::error(fmt("arm %s (%s) start-up step 8 (seed): no complete joint feedback", nm, tx_->name()));
  }
  for (int j = 0; j < kJointsPerArm; ++j) {
    if (s.q[j] < limits_.lower[j] - cfg_.seed_margin_rad || s.q[j] > limits_.upper[j] + cfg_.seed_margin_rad) {
      latch_fault(FaultCause::limit_config, static_cast<uint32_t>(j + 1));
      return Status::error(fmt("arm %s (%s) start-up step 8 (seed): measured j%d = %.4f rad is outside the limits "
                               "[%.4f, %.4f] by more than %.3f rad; move it inside by hand", nm, tx_->name(), j + 1,
                               s.q[j], limits_.lower[j], limits_.upper[j], cfg_.seed_margin_rad));
    }
    I.last_sent[j] = std::clamp(s.q[j], limits_.lower[j], limits_.upper[j]);
  }
  {
    std::lock_guard<std::mutex> lk(I.mu);
    I.last_sent[kJointsPerArm] =
        std::clamp(I.gripper_stroke, limits_.lower[kJointsPerArm], limits_.upper[kJointsPerArm]);
  }
  // Step 9: stream. Arm the watchdog and the content checks in the receive thread.
  I.wd_arm_request.store(true, std::memory_order_release);
  // Wait until the receive thread armed it (at most one receive timeout) so a fault from now on is caught.
  wait_for(monotonic_ns() + 4 * cfg_.rx_poll_ns + 50'000'000,
           [&] { return !I.wd_arm_request.load(std::memory_order_acquire); });
  I.monitor_content.store(true, std::memory_order_release);
  I.phase.store(kRunning, std::memory_order_release);
  return Status::ok();
}

// ------------------------------------------------------------------------------------------------ shutdown --
Status PiperArm::move_to(const ArmVector& pose, uint8_t speed_percent, int64_t timeout_ns) {
  Impl& I = *impl_;
  const char* nm = cfg_.name.c_str();
  const int ph = I.phase.load();
  if (ph != kRunning && ph != kStopping) return Status::error(fmt("arm %s: move_to needs a started arm", nm));
  ArmVector goal;
  for (int i = 0; i < kDofPerArm; ++i) goal[i] = std::clamp(pose[i], limits_.lower[i], limits_.upper[i]);
  const int64_t t0 = monotonic_ns();
  const int64_t period = 33'333'333;
  const double dt = period * 1e-9;
  int64_t next = t0;
  int64_t final_sent = 0;
  while (true) {
    const ArmFault f = fault();
    if (f.cause != FaultCause::none && f.cause != FaultCause::operator_stop && f.cause != FaultCause::other_arm)
      return Status::error(fmt("arm %s: move aborted by fault %s (detail 0x%X); holding", nm, to_string(f.cause),
                               f.detail));
    const int64_t now = monotonic_ns();
    if (now - t0 > timeout_ns)
      return Status::error(fmt("arm %s: move to pose not confirmed within %.1f s; holding", nm, timeout_ns / 1e9));
    if (now >= next) {
      ArmVector step = I.last_sent;
      bool at_goal = true;
      for (int i = 0; i < kDofPerArm; ++i) {
        const double max_d = std::min(limits_.max_step[i], i < kJointsPerArm ? cfg_.rest_joint_speed * dt
                                                                             : limits_.max_step[i]);
        const double d = std::clamp(goal[i] - I.last_sent[i], -max_d, max_d);
        step[i] = I.last_sent[i] + d;
        if (std::abs(goal[i] - step[i]) > 1e-9) at_goal = false; else step[i] = goal[i];
      }
      ArmVector out;
      clamp_target(limits_, I.last_sent, step, out);
      send_set(*this, *tx_, I, cfg_, out, speed_percent, I.last_sent);
      if (at_goal && final_sent == 0) final_sent = monotonic_ns();
      next += period;
    }
    if (final_sent != 0) {
      // Confirmed when 0x2A1 (after the final target) says reached and every joint is within tolerance.
      bool done = false;
      {
        std::lock_guard<std::mutex> lk(I.mu);
        done = I.status_stamp > final_sent && I.diag.status.motion_status == 0x00;
      }
      Snapshot s;
      if (done && I.snap.load(s)) {
        for (int j = 0; j < kJointsPerArm; ++j) done = done && std::abs(s.q[j] - goal[j]) <= cfg_.rest_tolerance_rad;
        if (done) return Status::ok();
      }
    }
    sleep_ns(2'000'000);
  }
}

Status PiperArm::disable() {
  Impl& I = *impl_;
  const char* nm = cfg_.name.c_str();
  if (!I.rx.joinable()) return Status::error(fmt("arm %s: disable needs connect() first", nm));
  I.monitor_content.store(false, std::memory_order_release);  // the enable bits are about to drop on purpose
  const int64_t epoch = monotonic_ns();
  int64_t next_send = epoch;
  bool ok = false;
  for (;;) {
    const int64_t now = monotonic_ns();
    if (now >= next_send) {
      send_counted(*tx_, *this, I.writes, cfg_.watchdog, pc::encode(pc::MotorEnable::disable_all()));
      next_send = now + cfg_.enable_resend_ns;
    }
    {
      std::lock_guard<std::mutex> lk(I.mu);
      ok = true;
      for (int j = 0; j < kJointsPerArm; ++j)
        ok = ok && I.joint_enable[j].confirmed(false, cfg_.enable_confirmations, epoch);
    }
    if (ok || now >= epoch + cfg_.disable_timeout_ns) break;
    sleep_ns(1'000'000);
  }
  if (!ok)
    return Status::error(fmt("arm %s (%s): disable not confirmed (0x26x bit6 still set) within %.0f ms", nm,
                             tx_->name(), cfg_.disable_timeout_ns / 1e6));
  return Status::ok();
}

Status PiperArm::shutdown(StopMode mode) {
  Impl& I = *impl_;
  const char* nm = cfg_.name.c_str();
  const int ph = I.phase.exchange(kStopping);
  if (ph == kStopped) {
    I.phase.store(kStopped);
    return Status::ok();
  }
  Status result = Status::ok();
  const ArmFault f = fault();
  const bool own_fault =
      f.cause != FaultCause::none && f.cause != FaultCause::operator_stop && f.cause != FaultCause::other_arm;
  const bool comm_fault = f.cause == FaultCause::bus_off || f.cause == FaultCause::write_failed ||
                          f.cause == FaultCause::feedback_stale || f.cause == FaultCause::error_passive;
  const bool started = ph == kRunning || ph == kStopping;
  if (mode == StopMode::estop && I.rx.joinable()) {
    for (int k = 0; k < cfg_.estop_frames; ++k) {
      send_counted(*tx_, *this, I.writes, cfg_.watchdog, pc::encode(pc::MotionCtrl1::estop()));
      sleep_ns(10'000'000);
    }
  } else if ((mode == StopMode::rest || mode == StopMode::rest_disable) && started) {
    if (own_fault || f.cause == FaultCause::other_arm) {
      result = Status::error(fmt("arm %s: not moving to rest: fault %s (detail 0x%X) latched; holding", nm,
                                 to_string(f.cause), f.detail));
    } else {
      Status m = move_to(cfg_.rest_pose, cfg_.rest_speed_percent, cfg_.rest_timeout_ns);
      if (!m) result = m;
    }
  } else if ((mode == StopMode::rest || mode == StopMode::rest_disable) && !started) {
    result = Status::error(fmt("arm %s: not started; nothing moved", nm));
  }
  // Gripper off frames (docs/piper-protocol.md §9), unless the link is gone or this is an e-stop.
  if (mode != StopMode::estop && I.gripper_enabled_by_us.load() && !comm_fault && I.rx.joinable()) {
    pc::GripperCtrl off;  // all zero: stroke 0, effort 0, disabled
    I.gripper_monitor.store(false, std::memory_order_release);  // its enable bit is about to drop on purpose
    for (int k = 0; k < cfg_.gripper_off_frames; ++k) {
      send_counted(*tx_, *this, I.writes, cfg_.watchdog, pc::encode(off));
      if (k + 1 < cfg_.gripper_off_frames) sleep_ns(cfg_.gripper_off_period_ns);
    }
  }
  if (mode == StopMode::rest_disable && result.is_ok() && started) {
    Status d = disable();
    if (!d) result = d;
  }
  // Stop the receive thread and close the link.
  I.wd_disarm_request.store(true);
  I.monitor_content.store(false);
  I.rx_stop.store(true);
  tx_->shutdown();
  if (I.rx.joinable()) I.rx.join();
  I.phase.store(kStopped);
  return result;
}

ArmDiagnostics PiperArm::diagnostics() const {
  const Impl& I = *impl_;
  ArmDiagnostics d;
  {
    std::lock_guard<std::mutex> lk(I.mu);
    d = I.diag;
  }
  d.fault = fault();
  d.commands_sent = I.c_commands.load();
  d.frame_sets_sent = I.c_sets.load();
  d.rejected_non_finite = I.c_non_finite.load();
  d.rejected_out_of_range = I.c_out_of_range.load();
  d.range_clamped = I.c_range_clamped.load();
  d.step_clamped = I.c_step_clamped.load();
  d.write_failures = I.writes.total_failures();
  d.gripper_fitted = I.gripper_fitted.load();
  d.taken_ns = monotonic_ns();
  return d;
}

}  // namespace lewam::hal
