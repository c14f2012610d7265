#include "lewam/hal/fake_piper.h"

#include <algorithm>
#include <bitset>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <random>
#include <sstream>
#include <string>
#include <variant>
#include <vector>

#include "lewam/hal/sim_link.h"

namespace lewam::hal {

using namespace piper;

struct FakePiperArm::State {
  FakePiperConfig cfg;
  // protocol / mechanical state
  ControlMode ctrl = ControlMode::standby;
  MoveMode move = MoveMode::p;
  uint8_t speed_pct = 0;
  MitMode mit = MitMode::position_velocity;
  std::array<bool, 6> enabled{};
  std::array<int64_t, 6> enable_at{};  // pending enable time, 0 = none
  std::array<bool, 6> lost{};          // injected enable loss
  std::array<bool, 6> falling{};       // lost power after being powered
  std::array<bool, 6> over_limit{};
  bool estop = false;
  std::array<double, 6> q{}, target{}, last_cmd{}, vel{};
  bool gripper_enabled = false;
  double gripper = 0, gripper_target = 0, gripper_effort = 0, gripper_zero = 0;
  bool homed = true;
  // faults
  bool silence_all = false;
  std::bitset<2048> silenced;
  bool leader = false;
  int status_override = -1, error_bits_override = -1;
  bool bus_off = false;
  std::vector<std::pair<uint32_t, double>> drops;
  double torn_p = 0;
  bool out_of_range = false;
  // timing
  bool started = false;
  int64_t now = 0, next_high = 0, next_low = 0;
  std::mt19937_64 rng;
  // counters
  uint64_t rx_joint = 0, rx_sets = 0, rx_m1 = 0, rx_m2 = 0, rx_grip = 0, rx_en = 0, rx_lq = 0, rx_fw = 0,
           rx_other = 0, tx = 0, tx_fail = 0;

  explicit State(FakePiperConfig c) : cfg(std::move(c)), rng(cfg.seed) {
    // A non-finite start pose would report q = nan forever (lewam-fake-piper and lewam-run refuse one at parse;
    // this keeps an in-process caller's bad value from doing so): such joints start at 0.
    for (double& v : cfg.initial_q)
      if (!std::isfinite(v)) v = 0.0;
    if (!std::isfinite(cfg.initial_gripper_m)) cfg.initial_gripper_m = 0.0;
    q = cfg.initial_q;
    target = q;
    gripper = cfg.initial_gripper_m;
    gripper_target = gripper;
    homed = cfg.gripper_homed;
  }
  bool all_enabled() const {
    for (int j = 0; j < 6; ++j)
      if (!enabled[j]) return false;
    return true;
  }
  uint8_t enabled_mask() const {
    uint8_t m = 0;
    for (int j = 0; j < 6; ++j)
      if (enabled[j] && !lost[j]) m |= static_cast<uint8_t>(1u << j);
    return m;
  }
  double uniform() { return std::uniform_real_distribution<double>(0.0, 1.0)(rng); }
  uint8_t status_byte() const {
    if (status_override >= 0) return static_cast<uint8_t>(status_override);
    if (estop) return 0x01;
    for (bool b : over_limit)
      if (b) return 0x04;
    return 0x00;
  }
  uint16_t error_bits() const { return error_bits_override >= 0 ? static_cast<uint16_t>(error_bits_override) : 0; }
  void power_cut(int j) {
    if (enabled[j]) falling[j] = true;
    enabled[j] = false;
    enable_at[j] = 0;
  }
};

FakePiperArm::FakePiperArm(CanTransport& transport, FakePiperConfig config)
    : transport_(transport), st_(std::make_unique<State>(std::move(config))) {}

FakePiperArm::~FakePiperArm() { stop(); }

void FakePiperArm::emit(const CanFrame& f) {
  State& s = *st_;
  if (s.bus_off) return;
  if (!is_sim_control(f) && !f.is_error()) {
    const uint32_t cid = f.std_id();
    if (s.silence_all || s.silenced.test(cid)) return;
    for (const auto& [did, p] : s.drops)
      if (did == cid && s.uniform() < p) return;
  }
  const SendResult r = transport_.send(f);
  if (r.ok())
    ++s.tx;
  else
    ++s.tx_fail;
}

namespace {

double approach(double x, double target, double max_delta) {
  const double d = target - x;
  if (std::fabs(d) <= max_delta) return target;
  return x + (d > 0 ? max_delta : -max_delta);
}

}  // namespace

// handle_locked's steps: one function per command the arm obeys, each counting the frame first. `obey`: neither a
// leader nor bus-off (such an arm still counts what it receives).
struct FakePiperArm::FrameHandler {
  FakePiperArm& arm;
  State& s;
  int64_t now;
  bool obey;

  void operator()(const MotionCtrl1& m1) const {
    ++s.rx_m1;
    if (!obey) return;
    if (m1.quick_stop == QuickStop::estop) {
      s.estop = true;
    } else if (m1.quick_stop == QuickStop::reset) {
      for (int j = 0; j < 6; ++j) s.power_cut(j);
      s.estop = false;
      s.ctrl = ControlMode::standby;
      s.move = MoveMode::p;
      s.over_limit = {};
      s.gripper_enabled = false;
    }
  }

  void operator()(const MotionCtrl2& m2) const {
    ++s.rx_m2;
    if (!obey) return;
    s.ctrl = m2.control_mode;
    s.move = m2.move_mode;
    s.speed_pct = m2.speed_pct > 100 ? 100 : m2.speed_pct;
    s.mit = m2.mit;
  }

  void operator()(const JointCtrl& jc) const {
    ++s.rx_joint;
    if (jc.pair == 2) ++s.rx_sets;
    const int j0 = jc.pair * 2;
    s.last_cmd[j0] = jc.rad[0];
    s.last_cmd[j0 + 1] = jc.rad[1];
    if (!obey) return;
    if (!(s.all_enabled() && s.ctrl == ControlMode::can_command && s.move == MoveMode::j && !s.estop)) return;
    bool inside = true;
    for (int k = 0; k < 2; ++k) {
      const auto& lim = s.cfg.limits[j0 + k];
      if (!(jc.rad[k] >= lim.min_rad - 1e-9 && jc.rad[k] <= lim.max_rad + 1e-9)) inside = false;
    }
    s.over_limit[j0] = s.over_limit[j0 + 1] = !inside;
    if (inside) {
      s.target[j0] = jc.rad[0];
      s.target[j0 + 1] = jc.rad[1];
    }
  }

  void operator()(const GripperCtrl& gc) const {
    ++s.rx_grip;
    if (!obey) return;
    if (gc.set_zero && !gc.enable) {
      s.gripper_zero += s.gripper;
      s.gripper = 0;
      s.gripper_target = 0;
      s.homed = true;
    }
    s.gripper_enabled = gc.enable;
    s.gripper_target = std::clamp(gc.stroke_m, 0.0, s.cfg.gripper_max_m);
    s.gripper_effort = gc.effort_nm;
  }

  void operator()(const MotorEnable& me) const {
    ++s.rx_en;
    if (!obey) return;
    const bool all = me.motor == 7 || me.motor == 0xFF;
    for (int j = 0; j < 6; ++j) {
      if (!all && me.motor != j + 1) continue;
      if (me.action == EnableAction::enable) {
        s.lost[j] = false;
        if (s.enabled[j] || s.enable_at[j] != 0 || s.cfg.never_enable) continue;
        int64_t delay = s.cfg.enable_delay_ns;
        if (s.cfg.enable_one_by_one && all) delay = s.cfg.enable_delay_ns * (j + 1) / 6;
        s.enable_at[j] = now + delay;
        if (s.enable_at[j] == 0) s.enable_at[j] = 1;
      } else if (me.action == EnableAction::disable) {
        s.power_cut(j);
      }
    }
    if (me.motor == 0xFF && me.action == EnableAction::disable) s.gripper_enabled = false;
  }

  void operator()(const LimitQuery& lq) const {
    ++s.rx_lq;
    if (!obey || lq.joint < 1 || lq.joint > 6) return;
    const auto& lim = s.cfg.limits[lq.joint - 1];
    if (lq.kind == LimitQueryKind::angle_and_speed) {
      JointLimitReply rep;
      rep.joint = lq.joint;
      rep.max_rad = lim.max_rad;
      rep.min_rad = lim.min_rad;
      rep.max_speed_rad_s = lim.max_speed_rad_s;
      arm.emit(encode(rep));
    } else if (lq.kind == LimitQueryKind::max_acceleration) {
      JointAccelReply rep;
      rep.joint = lq.joint;
      rep.max_accel_rad_s2 = lim.max_accel_rad_s2;
      arm.emit(encode(rep));
    }
  }

  void operator()(const FirmwareFrame& fw) const {
    ++s.rx_fw;
    if (!obey || !fw.is_query()) return;
    const std::string& text = s.cfg.firmware;
    for (size_t off = 0; off < text.size(); off += 8) {
      FirmwareFrame rep;
      for (size_t i = 0; i < 8 && off + i < text.size(); ++i) rep.bytes[i] = static_cast<uint8_t>(text[off + i]);
      arm.emit(encode(rep));
    }
  }

  // Feedback and replies (another arm's, or our own echoed) are only counted.
  template <class Other>
  void operator()(const Other&) const {
    ++s.rx_other;
  }
};

void FakePiperArm::handle_locked(const CanFrame& f, int64_t now) {
  State& s = *st_;
  const DecodeResult d = decode(f);
  if (!d.ok()) {
    ++s.rx_other;
    return;
  }
  std::visit(FrameHandler{*this, s, now, !s.leader && !s.bus_off}, d.msg);
}

void FakePiperArm::step(int64_t now_ns) {
  std::lock_guard<std::mutex> lk(mu_);
  step_locked(now_ns);
}

void FakePiperArm::step_locked(int64_t now) {
  State& s = *st_;
  if (!s.started) {
    s.started = true;
    s.now = now;
    s.next_high = now;
    s.next_low = now;
  }
  receive_locked(now);
  advance_locked(now);
  if (now >= s.next_high) {
    s.next_high += s.cfg.high_period_ns;
    if (s.next_high <= now) s.next_high = now + s.cfg.high_period_ns;  // fell behind: no bursts
    if (s.leader) emit_leader_locked();
    else emit_high_rate_locked();
  }
  if (now >= s.next_low) {
    s.next_low += s.cfg.low_period_ns;
    if (s.next_low <= now) s.next_low = now + s.cfg.low_period_ns;
    if (!s.leader) emit_low_rate_locked();
  }
}

// The commands waiting on the link.
void FakePiperArm::receive_locked(int64_t now) {
  for (int guard = 0; guard < 100000; ++guard) {
    const RecvResult r = transport_.receive(0);
    if (r.kind == RecvKind::timeout) break;
    if (r.kind == RecvKind::closed || (r.kind == RecvKind::event && r.event.has(kEvLinkDown))) {
      peer_closed_.store(true, std::memory_order_release);
      break;
    }
    if (r.kind == RecvKind::frame) handle_locked(r.frame, now);
  }
}

// The physics from s.now to now: pending enables, joints toward their targets (or sinking on e-stop, falling
// without power), the gripper toward its target.
void FakePiperArm::advance_locked(int64_t now) {
  State& s = *st_;
  const double dt = now > s.now ? static_cast<double>(now - s.now) * 1e-9 : 0.0;
  s.now = std::max(s.now, now);
  for (int j = 0; j < 6; ++j) {
    if (!s.enabled[j] && s.enable_at[j] != 0 && now >= s.enable_at[j]) {
      s.enabled[j] = true;
      s.enable_at[j] = 0;
      s.falling[j] = false;
      s.target[j] = s.q[j];
    }
    const double before = s.q[j];
    if (s.enabled[j] && !s.lost[j]) {
      if (s.estop) {
        if (j == 1 || j == 2) s.q[j] = approach(s.q[j], 0.0, s.cfg.estop_sink_rad_s * dt);
      } else {
        const double vmax = std::min(s.cfg.max_joint_speed_rad_s, s.cfg.limits[j].max_speed_rad_s) *
                            static_cast<double>(s.speed_pct) / 100.0;
        s.q[j] = approach(s.q[j], s.target[j], vmax * dt);
      }
    } else if (!s.enabled[j] && s.falling[j]) {
      s.q[j] = approach(s.q[j], 0.0, s.cfg.fall_speed_rad_s * dt);
    }
    s.vel[j] = dt > 0 ? (s.q[j] - before) / dt : 0.0;
  }
  if (s.gripper_enabled) s.gripper = approach(s.gripper, s.gripper_target, s.cfg.gripper_speed_m_s * dt);
}

// A leader arm sends commands of its own pose instead of feedback.
void FakePiperArm::emit_leader_locked() {
  const State& s = *st_;
  MotionCtrl2 m2;
  m2.control_mode = ControlMode::can_command;
  m2.move_mode = MoveMode::j;
  m2.speed_pct = 0;
  m2.mit = MitMode::mit;
  emit(encode(m2));
  for (uint8_t p = 0; p < 3; ++p) emit(encode(JointCtrl{p, {s.q[p * 2], s.q[p * 2 + 1]}}));
  GripperCtrl gc;
  gc.stroke_m = s.gripper;
  gc.effort_nm = 1.0;
  gc.enable = true;
  emit(encode(gc));
}

// The high-rate feedback: 0x2A1 status, 0x2A5-0x2A7 joints (a torn set stops after the first), 0x2A8 gripper,
// 0x251-0x256 drivers.
void FakePiperArm::emit_high_rate_locked() {
  State& s = *st_;
  ArmStatus as;
  as.control_mode = s.ctrl;
  as.status = ArmStatusCode::normal;
  as.move_mode = s.move;
  as.raw[1] = s.status_byte();
  as.status = ArmStatusCode::unknown;  // encode writes raw[1] verbatim
  bool reached = true;
  for (int j = 0; j < 6; ++j)
    if (std::fabs(s.q[j] - s.target[j]) > 1e-4) reached = false;
  as.motion = reached ? MotionStatus::reached : MotionStatus::not_reached;
  as.error_bits = s.error_bits();
  emit(encode(as));
  const bool torn = s.torn_p > 0 && s.uniform() < s.torn_p;
  for (uint8_t p = 0; p < 3; ++p) {
    if (torn && p > 0) break;
    JointFeedback jf;
    jf.pair = p;
    jf.rad = {s.q[p * 2], s.q[p * 2 + 1]};
    if (s.out_of_range && p == 0) jf.rad[0] = 4000.0 * kPi / 180.0;
    emit(encode(jf));
  }
  GripperFeedback gf;
  gf.stroke_m = s.out_of_range ? 0.200 : s.gripper;
  gf.effort_nm = s.gripper_enabled ? s.gripper_effort * 0.5 : 0.0;
  gf.status = static_cast<uint8_t>((s.gripper_enabled ? 0x40 : 0) | (s.homed ? 0x80 : 0));
  emit(encode(gf));
  for (uint8_t j = 1; j <= 6; ++j) {
    DriverHighSpeed hs;
    hs.joint = j;
    hs.speed_rad_s = s.vel[j - 1];
    hs.current_a = (s.enabled[j - 1] ? 0.3 : 0.0) + 0.5 * std::fabs(s.vel[j - 1]);
    hs.position_raw = rad_to_millideg(s.q[j - 1]);
    emit(encode(hs));
  }
}

// The low-rate feedback: 0x261-0x266 with each joint's enable bit.
void FakePiperArm::emit_low_rate_locked() {
  const uint8_t mask = st_->enabled_mask();
  for (uint8_t j = 1; j <= 6; ++j) {
    DriverLowSpeed ls;
    ls.joint = j;
    ls.voltage_v = 24.0;
    ls.driver_temp_c = 30;
    ls.motor_temp_c = 35;
    ls.status = (mask >> (j - 1)) & 1 ? driver_bits::kEnabled : 0;
    ls.bus_current_a = 0.1;
    emit(encode(ls));
  }
}

void FakePiperArm::start() {
  if (running_.exchange(true)) return;
  thread_ = std::thread([this] { run(); });
}

void FakePiperArm::stop() {
  running_.store(false);
  if (thread_.joinable()) thread_.join();
}

void FakePiperArm::run() {
  while (running_.load(std::memory_order_acquire)) {
    int64_t wait;
    {
      std::lock_guard<std::mutex> lk(mu_);
      const int64_t now = monotonic_ns();
      if (!st_->started) {
        wait = 0;
      } else {
        wait = std::min(st_->next_high, st_->next_low) - now;
      }
    }
    wait = std::clamp<int64_t>(wait, 0, 5'000'000);
    const RecvResult r = transport_.receive(wait);
    std::lock_guard<std::mutex> lk(mu_);
    if (r.kind == RecvKind::closed || (r.kind == RecvKind::event && r.event.has(kEvLinkDown))) {
      peer_closed_.store(true, std::memory_order_release);
      break;
    }
    const int64_t now = monotonic_ns();
    if (r.kind == RecvKind::frame) handle_locked(r.frame, now);
    step_locked(now);
    if (peer_closed_.load()) break;
  }
  running_.store(false);
}

// ------------------------------------------------------------------------------------------------ injection --
void FakePiperArm::silence_all(bool on) {
  std::lock_guard<std::mutex> lk(mu_);
  st_->silence_all = on;
}
void FakePiperArm::silence_id(uint32_t cid, bool on) {
  std::lock_guard<std::mutex> lk(mu_);
  st_->silenced.set(cid & kCanSffMask, on);
}
void FakePiperArm::set_leader(bool on) {
  std::lock_guard<std::mutex> lk(mu_);
  st_->leader = on;
}
void FakePiperArm::set_status_override(int b) {
  std::lock_guard<std::mutex> lk(mu_);
  st_->status_override = b < 0 ? -1 : (b & 0xFF);
}
void FakePiperArm::set_error_bits_override(int b) {
  std::lock_guard<std::mutex> lk(mu_);
  st_->error_bits_override = b < 0 ? -1 : (b & 0xFFFF);
}
void FakePiperArm::lose_enable(int joint) {
  std::lock_guard<std::mutex> lk(mu_);
  if (joint == 0) st_->lost = {};
  if (joint >= 1 && joint <= 6) st_->lost[joint - 1] = true;
}
void FakePiperArm::inject_bus_off() {
  std::lock_guard<std::mutex> lk(mu_);
  emit(make_bus_off_frame());
  st_->bus_off = true;
}
void FakePiperArm::inject_error_passive() {
  std::lock_guard<std::mutex> lk(mu_);
  emit(make_error_passive_frame(136, 0));
}
void FakePiperArm::inject_error_active() {
  std::lock_guard<std::mutex> lk(mu_);
  emit(make_error_active_frame());
}
void FakePiperArm::inject_ack_error() {
  std::lock_guard<std::mutex> lk(mu_);
  emit(make_ack_error_frame());
}
void FakePiperArm::inject_rx_overflow() {
  std::lock_guard<std::mutex> lk(mu_);
  emit(make_rx_overflow_frame());
}
void FakePiperArm::inject_peer_send_failures(SendStatus status, uint32_t count, int64_t duration_ns) {
  std::lock_guard<std::mutex> lk(mu_);
  const uint16_t c = static_cast<uint16_t>(std::min<uint32_t>(count, 0xFFFF));
  const uint32_t ms = duration_ns > 0 ? static_cast<uint32_t>((duration_ns + 999'999) / 1'000'000) : 0;
  const bool was_off = st_->bus_off;
  st_->bus_off = false;  // a control record is not CAN traffic
  emit(make_sim_fail_sends(status, c, ms));
  st_->bus_off = was_off;
}
void FakePiperArm::set_drop(uint32_t cid, double p) {
  std::lock_guard<std::mutex> lk(mu_);
  auto& d = st_->drops;
  d.erase(std::remove_if(d.begin(), d.end(), [&](const auto& e) { return e.first == cid; }), d.end());
  if (p > 0) d.emplace_back(cid, std::min(p, 1.0));
}
void FakePiperArm::set_torn(double p) {
  std::lock_guard<std::mutex> lk(mu_);
  st_->torn_p = std::clamp(p, 0.0, 1.0);
}
void FakePiperArm::set_out_of_range(bool on) {
  std::lock_guard<std::mutex> lk(mu_);
  st_->out_of_range = on;
}
void FakePiperArm::set_never_enable(bool on) {
  std::lock_guard<std::mutex> lk(mu_);
  st_->cfg.never_enable = on;
  if (on) st_->enable_at = {};
}
void FakePiperArm::set_enable_delay_ns(int64_t ns) {
  std::lock_guard<std::mutex> lk(mu_);
  st_->cfg.enable_delay_ns = ns < 0 ? 0 : ns;
}
void FakePiperArm::clear_faults() {
  std::lock_guard<std::mutex> lk(mu_);
  State& s = *st_;
  s.silence_all = false;
  s.silenced.reset();
  s.leader = false;
  s.status_override = s.error_bits_override = -1;
  s.lost = {};
  s.bus_off = false;
  s.drops.clear();
  s.torn_p = 0;
  s.out_of_range = false;
}

FakePiperSnapshot FakePiperArm::snapshot() const {
  std::lock_guard<std::mutex> lk(mu_);
  const State& s = *st_;
  FakePiperSnapshot o;
  o.control_mode = s.ctrl;
  o.move_mode = s.move;
  o.speed_pct = s.speed_pct;
  o.mit = s.mit;
  o.enabled_mask = s.enabled_mask();
  o.gripper_enabled = s.gripper_enabled;
  o.estop = s.estop;
  o.leader = s.leader;
  o.bus_off = s.bus_off;
  o.status_byte = s.status_byte();
  o.error_bits = s.error_bits();
  o.q = s.q;
  o.target = s.target;
  o.last_cmd = s.last_cmd;
  o.gripper_m = s.gripper;
  o.gripper_target_m = s.gripper_target;
  o.gripper_effort_nm = s.gripper_effort;
  o.rx_joint_frames = s.rx_joint;
  o.rx_target_sets = s.rx_sets;
  o.rx_motion1 = s.rx_m1;
  o.rx_motion2 = s.rx_m2;
  o.rx_gripper = s.rx_grip;
  o.rx_enable = s.rx_en;
  o.rx_limit_query = s.rx_lq;
  o.rx_firmware = s.rx_fw;
  o.rx_other = s.rx_other;
  o.tx_frames = s.tx;
  o.tx_failures = s.tx_fail;
  o.now_ns = s.now;
  return o;
}

namespace {
void append_vec(std::string& out, const char* key, const std::array<double, 6>& v) {
  char buf[256];
  int n = std::snprintf(buf, sizeof buf, " %s=%.6f,%.6f,%.6f,%.6f,%.6f,%.6f", key, v[0], v[1], v[2], v[3], v[4], v[5]);
  if (n > 0) out.append(buf, static_cast<size_t>(std::min<int>(n, sizeof buf - 1)));
}
}  // namespace

std::string FakePiperArm::snapshot_line() const {
  const FakePiperSnapshot o = snapshot();
  std::string name;
  {
    std::lock_guard<std::mutex> lk(mu_);
    name = st_->cfg.name;
  }
  char buf[1024];
  std::snprintf(buf, sizeof buf,
                "name=%s control_mode=0x%02X move_mode=0x%02X speed_pct=%u mit=0x%02X enabled=0x%02X "
                "gripper_enabled=%d estop=%d leader=%d bus_off=%d status=0x%02X error_bits=0x%04X",
                name.c_str(), static_cast<unsigned>(o.control_mode) & 0x1FF,
                static_cast<unsigned>(o.move_mode) & 0x1FF, o.speed_pct, static_cast<unsigned>(o.mit) & 0x1FF,
                o.enabled_mask, o.gripper_enabled, o.estop, o.leader, o.bus_off, o.status_byte, o.error_bits);
  std::string line = buf;
  append_vec(line, "q", o.q);
  append_vec(line, "target", o.target);
  append_vec(line, "last_cmd", o.last_cmd);
  std::snprintf(buf, sizeof buf,
                " gripper=%.6f gripper_target=%.6f rx_joint=%llu rx_sets=%llu rx_150=%llu rx_151=%llu rx_159=%llu "
                "rx_471=%llu rx_472=%llu rx_4af=%llu rx_other=%llu tx=%llu tx_fail=%llu",
                o.gripper_m, o.gripper_target_m, static_cast<unsigned long long>(o.rx_joint_frames),
                static_cast<unsigned long long>(o.rx_target_sets), static_cast<unsigned long long>(o.rx_motion1),
                static_cast<unsigned long long>(o.rx_motion2), static_cast<unsigned long long>(o.rx_gripper),
                static_cast<unsigned long long>(o.rx_enable), static_cast<unsigned long long>(o.rx_limit_query),
                static_cast<unsigned long long>(o.rx_firmware), static_cast<unsigned long long>(o.rx_other),
                static_cast<unsigned long long>(o.tx_frames), static_cast<unsigned long long>(o.tx_failures));
  line += buf;
  return line;
}

// ------------------------------------------------------------------------------------------- text commands --
namespace {

bool parse_uint(const std::string& t, uint64_t max, uint64_t& out) {
  if (t.empty()) return false;
  char* end = nullptr;
  errno = 0;
  const unsigned long long v = std::strtoull(t.c_str(), &end, 0);
  if (errno || !end || *end || t[0] == '-' || v > max) return false;
  out = v;
  return true;
}
bool parse_prob(const std::string& t, double& out) {
  if (t.empty()) return false;
  char* end = nullptr;
  const double v = std::strtod(t.c_str(), &end);
  if (!end || *end || !(v >= 0.0 && v <= 1.0)) return false;
  out = v;
  return true;
}
bool parse_onoff(const std::string& t, bool& out) {
  if (t == "on" || t == "1" || t == "true") return out = true, true;
  if (t == "off" || t == "0" || t == "false") return out = false, true;
  return false;
}
bool parse_errno_name(const std::string& t, SendStatus& out) {
  if (t.empty() || t == "enobufs") return out = SendStatus::no_buffer_space, true;
  if (t == "enetdown") return out = SendStatus::link_down, true;
  if (t == "eagain") return out = SendStatus::would_block, true;
  return false;
}

}  // namespace

// One text command line, split into tokens, and a member function per command (they reach FakePiperArm's private
// state), picked by name from the table in run(). Every answer is "ok...", or "error: <command>: <why>" with nothing
// changed.
struct FakePiperArm::TextCommand {
  FakePiperArm& arm;
  const std::vector<std::string>& tok;
  bool* quit;
  uint64_t u = 0;
  bool b = false;
  double p = 0;

  const std::string& c() const { return tok[0]; }
  size_t n() const { return tok.size(); }
  const std::string& arg(size_t i) const {
    static const std::string empty;
    return i < tok.size() ? tok[i] : empty;
  }
  std::string bad(const std::string& why) const { return "error: " + c() + ": " + why; }

  std::string run() {
    using Handler = std::string (TextCommand::*)();
    static constexpr std::pair<const char*, Handler> kCommands[] = {
        {"silence", &TextCommand::silence},         {"unsilence", &TextCommand::unsilence},
        {"leader", &TextCommand::switch_on_off},    {"out_of_range", &TextCommand::switch_on_off},
        {"never_enable", &TextCommand::switch_on_off}, {"status", &TextCommand::status},
        {"error_bits", &TextCommand::error_bits},   {"enable_loss", &TextCommand::enable_loss},
        {"bus_off", &TextCommand::bus_event},       {"error_passive", &TextCommand::bus_event},
        {"error_active", &TextCommand::bus_event},  {"ack_error", &TextCommand::bus_event},
        {"rx_overflow", &TextCommand::bus_event},   {"send_fail", &TextCommand::send_fail},
        {"send_fail_ms", &TextCommand::send_fail},  {"drop", &TextCommand::drop},
        {"torn", &TextCommand::torn},               {"enable_delay_ms", &TextCommand::enable_delay_ms},
        {"clear", &TextCommand::clear},             {"snapshot", &TextCommand::snapshot},
        {"quit", &TextCommand::quit_line},
    };
    for (const auto& [name, handler] : kCommands)
      if (c() == name) return (this->*handler)();
    return "error: unknown command '" + c() + "'";
  }

  std::string silence() {
    if (n() != 2) return bad("usage: silence all|ID");
    if (arg(1) == "all") {
      arm.silence_all(true);
      return "ok";
    }
    if (!parse_uint(arg(1), 0x7FF, u)) return bad("expected 'all' or a CAN id 0..0x7FF, got '" + arg(1) + "'");
    arm.silence_id(static_cast<uint32_t>(u), true);
    return "ok";
  }
  std::string unsilence() {
    if (n() != 1) return bad("takes no argument");
    std::lock_guard<std::mutex> lk(arm.mu_);
    arm.st_->silence_all = false;
    arm.st_->silenced.reset();
    return "ok";
  }
  std::string switch_on_off() {  // leader, out_of_range, never_enable
    if (n() != 2 || !parse_onoff(arg(1), b)) return bad("usage: " + c() + " on|off");
    if (c() == "leader") arm.set_leader(b);
    if (c() == "out_of_range") arm.set_out_of_range(b);
    if (c() == "never_enable") arm.set_never_enable(b);
    return "ok";
  }
  std::string status() {
    if (n() != 2 || !parse_uint(arg(1), 0xFF, u)) return bad("usage: status B (0..0xFF)");
    arm.set_status_override(static_cast<int>(u));
    return "ok";
  }
  std::string error_bits() {
    if (n() != 2 || !parse_uint(arg(1), 0xFFFF, u)) return bad("usage: error_bits W (0..0xFFFF)");
    arm.set_error_bits_override(static_cast<int>(u));
    return "ok";
  }
  std::string enable_loss() {
    if (n() != 2 || !parse_uint(arg(1), 6, u)) return bad("usage: enable_loss N (1..6, 0 = restore all)");
    arm.lose_enable(static_cast<int>(u));
    return "ok";
  }
  std::string bus_event() {  // bus_off, error_passive, error_active, ack_error, rx_overflow
    if (n() != 1) return bad("takes no argument");
    if (c() == "bus_off") arm.inject_bus_off();
    if (c() == "error_passive") arm.inject_error_passive();
    if (c() == "error_active") arm.inject_error_active();
    if (c() == "ack_error") arm.inject_ack_error();
    if (c() == "rx_overflow") arm.inject_rx_overflow();
    return "ok";
  }
  std::string send_fail() {  // send_fail N, send_fail_ms T
    SendStatus st;
    const bool count = c() == "send_fail";
    if ((n() != 2 && n() != 3) || !parse_uint(arg(1), count ? 0xFFFF : 3'600'000, u) || !parse_errno_name(arg(2), st))
      return bad("usage: " + c() + (count ? " N" : " T_MS") + " [enobufs|enetdown|eagain]");
    if (count)
      arm.inject_peer_send_failures(st, static_cast<uint32_t>(u), 0);
    else
      arm.inject_peer_send_failures(st, 0, static_cast<int64_t>(u) * 1'000'000);
    return "ok";
  }
  std::string drop() {
    if (n() != 3 || !parse_uint(arg(1), 0x7FF, u) || !parse_prob(arg(2), p)) return bad("usage: drop ID P (P in 0..1)");
    arm.set_drop(static_cast<uint32_t>(u), p);
    return "ok";
  }
  std::string torn() {
    if (n() != 2) return bad("usage: torn on|off|P");
    if (parse_onoff(arg(1), b))
      arm.set_torn(b ? 1.0 : 0.0);
    else if (parse_prob(arg(1), p))
      arm.set_torn(p);
    else
      return bad("usage: torn on|off|P");
    return "ok";
  }
  std::string enable_delay_ms() {
    if (n() != 2 || !parse_uint(arg(1), 3'600'000, u)) return bad("usage: enable_delay_ms T");
    arm.set_enable_delay_ns(static_cast<int64_t>(u) * 1'000'000);
    return "ok";
  }
  std::string clear() {
    if (n() != 1) return bad("takes no argument");
    arm.clear_faults();
    return "ok";
  }
  std::string snapshot() {
    if (n() != 1) return bad("takes no argument");
    return "ok " + arm.snapshot_line();
  }
  std::string quit_line() {
    if (quit) *quit = true;
    return "ok";
  }
};

std::string FakePiperArm::handle_command(std::string_view line, bool* quit) {
  std::vector<std::string> tok;
  {
    std::istringstream is{std::string(line)};
    std::string t;
    while (is >> t) tok.push_back(t);
  }
  if (tok.empty() || tok[0][0] == '#') return "ok";
  return TextCommand{*this, tok, quit}.run();
}

}  // namespace lewam::hal
