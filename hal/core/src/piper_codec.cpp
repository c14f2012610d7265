#include "lewam/hal/piper_codec.h"

#include <cmath>
#include <cstring>
#include <limits>

namespace lewam::hal::piper {

namespace {

template <class T>
T sat_round(double x) noexcept {
  if (std::isnan(x)) return 0;
  const double r = std::nearbyint(x);
  if (r <= static_cast<double>(std::numeric_limits<T>::min())) return std::numeric_limits<T>::min();
  if (r >= static_cast<double>(std::numeric_limits<T>::max())) return std::numeric_limits<T>::max();
  return static_cast<T>(r);
}

void put_u16(uint8_t* p, uint16_t v) noexcept {
  p[0] = static_cast<uint8_t>(v >> 8);
  p[1] = static_cast<uint8_t>(v);
}
void put_i16(uint8_t* p, int16_t v) noexcept { put_u16(p, static_cast<uint16_t>(v)); }
void put_i32(uint8_t* p, int32_t v) noexcept {
  const auto u = static_cast<uint32_t>(v);
  p[0] = static_cast<uint8_t>(u >> 24);
  p[1] = static_cast<uint8_t>(u >> 16);
  p[2] = static_cast<uint8_t>(u >> 8);
  p[3] = static_cast<uint8_t>(u);
}
uint16_t get_u16(const uint8_t* p) noexcept { return static_cast<uint16_t>(p[0] << 8 | p[1]); }
int16_t get_i16(const uint8_t* p) noexcept { return static_cast<int16_t>(get_u16(p)); }
int32_t get_i32(const uint8_t* p) noexcept {
  return static_cast<int32_t>(static_cast<uint32_t>(p[0]) << 24 | static_cast<uint32_t>(p[1]) << 16 |
                              static_cast<uint32_t>(p[2]) << 8 | p[3]);
}

// Enum <-> byte. `unknown` (0x100) encodes as the raw byte kept from decoding (or 0).
template <class E>
uint8_t enc(E v, uint8_t raw) noexcept {
  const auto u = static_cast<uint16_t>(v);
  return u > 0xFF ? raw : static_cast<uint8_t>(u);
}
template <class E, size_t N>
E dec(uint8_t b, const uint8_t (&known)[N]) noexcept {
  for (uint8_t k : known)
    if (k == b) return static_cast<E>(b);
  return E::unknown;
}

constexpr uint8_t kQuickStop[] = {0, 1, 2};
constexpr uint8_t kControlMode[] = {0, 1, 2, 3, 4, 5, 6, 7};
constexpr uint8_t kMoveMode[] = {0, 1, 2, 3, 4, 5};
constexpr uint8_t kMit[] = {0x00, 0xAD, 0xFF};
constexpr uint8_t kInstall[] = {0, 1, 2, 3};
constexpr uint8_t kArmStatus[] = {0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15};
constexpr uint8_t kTeach[] = {0, 1, 2, 3, 4, 5, 6, 7};
constexpr uint8_t kTraj[] = {0, 1, 2, 3, 4, 5, 6, 7, 8};
constexpr uint8_t kMotion[] = {0, 1};
constexpr uint8_t kEnableAction[] = {1, 2};
constexpr uint8_t kLimitKind[] = {1, 2};

constexpr double kDegToRad = kPi / 180.0;
constexpr double kRadToDeg = 180.0 / kPi;

// 0.1 deg int16 <-> rad
int16_t rad_to_decideg(double rad) noexcept { return sat_round<int16_t>(rad * kRadToDeg * 10.0); }
double decideg_to_rad(int16_t raw) noexcept { return static_cast<double>(raw) * 0.1 * kDegToRad; }

}  // namespace

int32_t rad_to_millideg(double rad) noexcept { return sat_round<int32_t>(rad * (180000.0 / kPi)); }
int32_t m_to_um(double m) noexcept { return sat_round<int32_t>(m * 1e6); }

// ---------------------------------------------------------------------------------------------------- to_string --
const char* to_string(ControlMode v) noexcept {
  switch (v) {
    case ControlMode::standby: return "standby";
    case ControlMode::can_command: return "can_command";
    case ControlMode::teach: return "teach";
    case ControlMode::ethernet: return "ethernet";
    case ControlMode::wifi: return "wifi";
    case ControlMode::remote: return "remote";
    case ControlMode::linkage_teach_input: return "linkage_teach_input";
    case ControlMode::offline_trajectory: return "offline_trajectory";
    case ControlMode::unknown: break;
  }
  return "unknown";
}
const char* to_string(MoveMode v) noexcept {
  switch (v) {
    case MoveMode::p: return "move_p";
    case MoveMode::j: return "move_j";
    case MoveMode::l: return "move_l";
    case MoveMode::c: return "move_c";
    case MoveMode::m: return "move_m";
    case MoveMode::cpv: return "move_cpv";
    case MoveMode::unknown: break;
  }
  return "unknown";
}
const char* to_string(ArmStatusCode v) noexcept {
  switch (v) {
    case ArmStatusCode::normal: return "normal";
    case ArmStatusCode::estop: return "estop";
    case ArmStatusCode::no_ik_solution: return "no_ik_solution";
    case ArmStatusCode::singularity: return "singularity";
    case ArmStatusCode::target_over_limit: return "target_over_limit";
    case ArmStatusCode::joint_comm_error: return "joint_comm_error";
    case ArmStatusCode::brake_not_released: return "brake_not_released";
    case ArmStatusCode::collision: return "collision";
    case ArmStatusCode::teach_overspeed: return "teach_overspeed";
    case ArmStatusCode::joint_status_error: return "joint_status_error";
    case ArmStatusCode::other_error: return "other_error";
    case ArmStatusCode::teach_recording: return "teach_recording";
    case ArmStatusCode::teach_executing: return "teach_executing";
    case ArmStatusCode::teach_paused: return "teach_paused";
    case ArmStatusCode::controller_overtemp: return "controller_overtemp";
    case ArmStatusCode::brake_resistor_overtemp: return "brake_resistor_overtemp";
    case ArmStatusCode::unknown: break;
  }
  return "unknown";
}
const char* to_string(QuickStop v) noexcept {
  switch (v) {
    case QuickStop::none: return "none";
    case QuickStop::estop: return "estop";
    case QuickStop::reset: return "reset";
    case QuickStop::unknown: break;
  }
  return "unknown";
}
const char* to_string(MitMode v) noexcept {
  switch (v) {
    case MitMode::position_velocity: return "position_velocity";
    case MitMode::mit: return "mit";
    case MitMode::invalid: return "invalid";
    case MitMode::unknown: break;
  }
  return "unknown";
}
const char* to_string(DecodeError e) noexcept {
  switch (e) {
    case DecodeError::ok: return "ok";
    case DecodeError::error_frame: return "error frame (CAN_ERR_FLAG)";
    case DecodeError::rtr_frame: return "remote (RTR) frame";
    case DecodeError::extended_id: return "extended 29-bit id";
    case DecodeError::wrong_dlc: return "DLC is not 8";
    case DecodeError::unknown_id: return "id not in the Piper protocol subset";
  }
  return "?";
}

// ------------------------------------------------------------------------------------------------------- encode --
CanFrame encode(const MotionCtrl1& m) noexcept {
  CanFrame f = make_frame(id::kMotionCtrl1);
  f.data[0] = enc(m.quick_stop, m.raw[0]);
  f.data[1] = enc(m.trajectory, m.raw[1]);
  f.data[2] = enc(m.teach, m.raw[2]);
  f.data[3] = m.trajectory_index;
  put_u16(f.data + 4, m.package_name_index);
  put_u16(f.data + 6, m.package_crc);
  return f;
}

CanFrame encode(const MotionCtrl2& m) noexcept {
  CanFrame f = make_frame(id::kMotionCtrl2);
  f.data[0] = enc(m.control_mode, m.raw[0]);
  f.data[1] = enc(m.move_mode, m.raw[1]);
  f.data[2] = m.speed_pct > 100 ? 100 : m.speed_pct;
  f.data[3] = enc(m.mit, m.raw[3]);
  f.data[4] = m.dwell_s;
  f.data[5] = enc(m.install, m.raw[5]);
  return f;
}

CanFrame encode(const JointCtrl& m) noexcept {
  const uint8_t pair = m.pair > 2 ? 2 : m.pair;
  CanFrame f = make_frame(id::kJointCtrl12 + pair);
  put_i32(f.data, rad_to_millideg(m.rad[0]));
  put_i32(f.data + 4, rad_to_millideg(m.rad[1]));
  return f;
}

CanFrame encode(const GripperCtrl& m) noexcept {
  CanFrame f = make_frame(id::kGripperCtrl);
  put_i32(f.data, m_to_um(m.stroke_m));
  put_u16(f.data + 4, sat_round<uint16_t>(m.effort_nm * 1000.0));
  f.data[6] = static_cast<uint8_t>((m.enable ? 0x01 : 0) | (m.clear_error ? 0x02 : 0));
  f.data[7] = m.set_zero ? 0xAE : 0x00;
  return f;
}

CanFrame encode(const MotorEnable& m) noexcept {
  CanFrame f = make_frame(id::kMotorEnable);
  f.data[0] = m.motor;
  f.data[1] = enc(m.action, m.action_raw);
  return f;
}

CanFrame encode(const LimitQuery& m) noexcept {
  CanFrame f = make_frame(id::kLimitQuery);
  f.data[0] = m.joint;
  f.data[1] = enc(m.kind, m.kind_raw);
  return f;
}

CanFrame encode(const JointLimitReply& m) noexcept {
  CanFrame f = make_frame(id::kJointLimitReply);
  f.data[0] = m.joint;
  put_i16(f.data + 1, rad_to_decideg(m.max_rad));
  put_i16(f.data + 3, rad_to_decideg(m.min_rad));
  put_u16(f.data + 5, sat_round<uint16_t>(m.max_speed_rad_s * 1000.0));
  return f;
}

CanFrame encode(const JointAccelReply& m) noexcept {
  CanFrame f = make_frame(id::kJointAccelReply);
  f.data[0] = m.joint;
  put_u16(f.data + 1, sat_round<uint16_t>(m.max_accel_rad_s2 * 1000.0));
  return f;
}

CanFrame encode(const SettingAck& m) noexcept {
  CanFrame f = make_frame(id::kSettingAck);
  f.data[0] = m.command_low;
  f.data[1] = m.zero_ok;
  std::memcpy(f.data + 2, m.trajectory.data(), 6);
  return f;
}

CanFrame encode(const FirmwareFrame& m) noexcept { return make_frame(id::kFirmware, m.bytes); }

bool FirmwareFrame::is_query() const noexcept {
  if (bytes[0] != 0x01) return false;
  for (size_t i = 1; i < 8; ++i)
    if (bytes[i] != 0) return false;
  return true;
}

CanFrame encode(const ArmStatus& m) noexcept {
  CanFrame f = make_frame(id::kArmStatus);
  f.data[0] = enc(m.control_mode, m.raw[0]);
  f.data[1] = enc(m.status, m.raw[1]);
  f.data[2] = enc(m.move_mode, m.raw[2]);
  f.data[3] = enc(m.teach, m.raw[3]);
  f.data[4] = enc(m.motion, m.raw[4]);
  f.data[5] = m.trajectory_point;
  put_u16(f.data + 6, m.error_bits);
  return f;
}

CanFrame encode(const EndPose& m) noexcept {
  const uint8_t pair = m.pair > 2 ? 2 : m.pair;
  CanFrame f = make_frame(id::kEndPose1 + pair);
  // pair 0: x, y (m); pair 1: z (m), rx (rad); pair 2: ry, rz (rad)
  const bool first_len = pair <= 1, second_len = pair == 0;
  put_i32(f.data, first_len ? m_to_um(m.v[0]) : rad_to_millideg(m.v[0]));
  put_i32(f.data + 4, second_len ? m_to_um(m.v[1]) : rad_to_millideg(m.v[1]));
  return f;
}

CanFrame encode(const JointFeedback& m) noexcept {
  const uint8_t pair = m.pair > 2 ? 2 : m.pair;
  CanFrame f = make_frame(id::kJointFb12 + pair);
  put_i32(f.data, rad_to_millideg(m.rad[0]));
  put_i32(f.data + 4, rad_to_millideg(m.rad[1]));
  return f;
}

CanFrame encode(const GripperFeedback& m) noexcept {
  CanFrame f = make_frame(id::kGripperFb);
  put_i32(f.data, m_to_um(m.stroke_m));
  put_i16(f.data + 4, sat_round<int16_t>(m.effort_nm * 1000.0));
  f.data[6] = m.status;
  return f;
}

CanFrame encode(const DriverHighSpeed& m) noexcept {
  const uint8_t j = m.joint < 1 ? 1 : (m.joint > 6 ? 6 : m.joint);
  CanFrame f = make_frame(id::kDriverHighBase + j);
  put_i16(f.data, sat_round<int16_t>(m.speed_rad_s * 1000.0));
  put_i16(f.data + 2, sat_round<int16_t>(m.current_a * 1000.0));
  put_i32(f.data + 4, m.position_raw);
  return f;
}

CanFrame encode(const DriverLowSpeed& m) noexcept {
  const uint8_t j = m.joint < 1 ? 1 : (m.joint > 6 ? 6 : m.joint);
  CanFrame f = make_frame(id::kDriverLowBase + j);
  put_u16(f.data, sat_round<uint16_t>(m.voltage_v * 10.0));
  put_i16(f.data + 2, sat_round<int16_t>(m.driver_temp_c));
  f.data[4] = static_cast<uint8_t>(sat_round<int8_t>(m.motor_temp_c));
  f.data[5] = m.status;
  put_u16(f.data + 6, sat_round<uint16_t>(m.bus_current_a * 1000.0));
  return f;
}

CanFrame encode(const Message& m) noexcept {
  return std::visit(
      [](const auto& v) -> CanFrame {
        if constexpr (std::is_same_v<std::decay_t<decltype(v)>, std::monostate>)
          return CanFrame{};
        else
          return encode(v);
      },
      m);
}

// ------------------------------------------------------------------------------------------------------- decode --
namespace {

// One decoder per message type: `cid` is the frame's standard id (it picks the pair or joint of the multi-id
// messages), `d` its 8 data bytes.
Message decode_motion_ctrl1(uint32_t, const uint8_t* d) noexcept {
  MotionCtrl1 m;
  m.quick_stop = dec<QuickStop>(d[0], kQuickStop);
  m.trajectory = dec<TrajectoryCmd>(d[1], kTraj);
  m.teach = dec<TeachState>(d[2], kTeach);
  m.trajectory_index = d[3];
  m.package_name_index = get_u16(d + 4);
  m.package_crc = get_u16(d + 6);
  std::memcpy(m.raw, d, 3);
  return m;
}

Message decode_motion_ctrl2(uint32_t, const uint8_t* d) noexcept {
  MotionCtrl2 m;
  m.control_mode = dec<ControlMode>(d[0], kControlMode);
  m.move_mode = dec<MoveMode>(d[1], kMoveMode);
  m.speed_pct = d[2];
  m.mit = dec<MitMode>(d[3], kMit);
  m.dwell_s = d[4];
  m.install = dec<InstallPose>(d[5], kInstall);
  std::memcpy(m.raw, d, 6);
  return m;
}

Message decode_joint_ctrl(uint32_t cid, const uint8_t* d) noexcept {
  JointCtrl m;
  m.pair = static_cast<uint8_t>(cid - id::kJointCtrl12);
  m.rad = {millideg_to_rad(get_i32(d)), millideg_to_rad(get_i32(d + 4))};
  return m;
}

Message decode_gripper_ctrl(uint32_t, const uint8_t* d) noexcept {
  GripperCtrl m;
  m.stroke_m = um_to_m(get_i32(d));
  m.effort_nm = get_u16(d + 4) * 1e-3;
  m.control_raw = d[6];
  m.enable = d[6] & 0x01;
  m.clear_error = d[6] & 0x02;
  m.zero_raw = d[7];
  m.set_zero = d[7] == 0xAE;
  return m;
}

Message decode_motor_enable(uint32_t, const uint8_t* d) noexcept {
  MotorEnable m;
  m.motor = d[0];
  m.action = dec<EnableAction>(d[1], kEnableAction);
  m.action_raw = d[1];
  return m;
}

Message decode_limit_query(uint32_t, const uint8_t* d) noexcept {
  LimitQuery m;
  m.joint = d[0];
  m.kind = dec<LimitQueryKind>(d[1], kLimitKind);
  m.kind_raw = d[1];
  return m;
}

Message decode_joint_limit_reply(uint32_t, const uint8_t* d) noexcept {
  JointLimitReply m;
  m.joint = d[0];
  m.max_rad = decideg_to_rad(get_i16(d + 1));
  m.min_rad = decideg_to_rad(get_i16(d + 3));
  m.max_speed_raw = get_u16(d + 5);
  m.max_speed_rad_s = m.max_speed_raw * 1e-3;
  return m;
}

Message decode_joint_accel_reply(uint32_t, const uint8_t* d) noexcept {
  JointAccelReply m;
  m.joint = d[0];
  m.max_accel_rad_s2 = get_u16(d + 1) * 1e-3;
  return m;
}

Message decode_setting_ack(uint32_t, const uint8_t* d) noexcept {
  SettingAck m;
  m.command_low = d[0];
  m.zero_ok = d[1];
  std::memcpy(m.trajectory.data(), d + 2, 6);
  return m;
}

Message decode_firmware(uint32_t, const uint8_t* d) noexcept {
  FirmwareFrame m;
  std::memcpy(m.bytes.data(), d, 8);
  return m;
}

Message decode_arm_status(uint32_t, const uint8_t* d) noexcept {
  ArmStatus m;
  m.control_mode = dec<ControlMode>(d[0], kControlMode);
  m.status = dec<ArmStatusCode>(d[1], kArmStatus);
  m.move_mode = dec<MoveMode>(d[2], kMoveMode);
  m.teach = dec<TeachState>(d[3], kTeach);
  m.motion = dec<MotionStatus>(d[4], kMotion);
  m.trajectory_point = d[5];
  m.error_bits = get_u16(d + 6);
  std::memcpy(m.raw, d, 5);
  return m;
}

Message decode_end_pose(uint32_t cid, const uint8_t* d) noexcept {
  EndPose m;
  m.pair = static_cast<uint8_t>(cid - id::kEndPose1);
  const int32_t a = get_i32(d), b = get_i32(d + 4);
  m.v[0] = m.pair <= 1 ? um_to_m(a) : millideg_to_rad(a);
  m.v[1] = m.pair == 0 ? um_to_m(b) : millideg_to_rad(b);
  return m;
}

Message decode_joint_feedback(uint32_t cid, const uint8_t* d) noexcept {
  JointFeedback m;
  m.pair = static_cast<uint8_t>(cid - id::kJointFb12);
  m.raw = {get_i32(d), get_i32(d + 4)};
  m.rad = {millideg_to_rad(m.raw[0]), millideg_to_rad(m.raw[1])};
  return m;
}

Message decode_gripper_feedback(uint32_t, const uint8_t* d) noexcept {
  GripperFeedback m;
  m.stroke_raw = get_i32(d);
  m.stroke_m = um_to_m(m.stroke_raw);
  m.effort_nm = get_i16(d + 4) * 1e-3;
  m.status = d[6];
  return m;
}

Message decode_driver_high(uint32_t cid, const uint8_t* d) noexcept {
  DriverHighSpeed m;
  m.joint = static_cast<uint8_t>(cid - id::kDriverHighBase);
  m.speed_rad_s = get_i16(d) * 1e-3;
  m.current_a = get_i16(d + 2) * 1e-3;
  m.position_raw = get_i32(d + 4);
  return m;
}

Message decode_driver_low(uint32_t cid, const uint8_t* d) noexcept {
  DriverLowSpeed m;
  m.joint = static_cast<uint8_t>(cid - id::kDriverLowBase);
  m.voltage_v = get_u16(d) * 0.1;
  m.driver_temp_c = get_i16(d + 2);
  m.motor_temp_c = static_cast<int8_t>(d[4]);
  m.status = d[5];
  m.bus_current_a = get_u16(d + 6) * 1e-3;
  return m;
}

// The protocol subset: every id range this codec knows and its decoder. An id outside every range is unknown.
struct DecodeEntry {
  uint32_t first, last;  // inclusive
  Message (*decode)(uint32_t cid, const uint8_t* d) noexcept;
};
constexpr DecodeEntry kDecoders[] = {
    {id::kMotionCtrl1, id::kMotionCtrl1, decode_motion_ctrl1},
    {id::kMotionCtrl2, id::kMotionCtrl2, decode_motion_ctrl2},
    {id::kJointCtrl12, id::kJointCtrl56, decode_joint_ctrl},
    {id::kGripperCtrl, id::kGripperCtrl, decode_gripper_ctrl},
    {id::kMotorEnable, id::kMotorEnable, decode_motor_enable},
    {id::kLimitQuery, id::kLimitQuery, decode_limit_query},
    {id::kJointLimitReply, id::kJointLimitReply, decode_joint_limit_reply},
    {id::kJointAccelReply, id::kJointAccelReply, decode_joint_accel_reply},
    {id::kSettingAck, id::kSettingAck, decode_setting_ack},
    {id::kFirmware, id::kFirmware, decode_firmware},
    {id::kArmStatus, id::kArmStatus, decode_arm_status},
    {id::kEndPose1, id::kEndPose3, decode_end_pose},
    {id::kJointFb12, id::kJointFb56, decode_joint_feedback},
    {id::kGripperFb, id::kGripperFb, decode_gripper_feedback},
    {id::kDriverHighBase + 1, id::kDriverHighBase + 6, decode_driver_high},
    {id::kDriverLowBase + 1, id::kDriverLowBase + 6, decode_driver_low},
};

const DecodeEntry* find_decoder(uint32_t cid) noexcept {
  for (const DecodeEntry& e : kDecoders)
    if (cid >= e.first && cid <= e.last) return &e;
  return nullptr;
}

DecodeResult failed(DecodeError e) noexcept {
  DecodeResult r;
  r.error = e;
  return r;
}

}  // namespace

DecodeResult decode(const CanFrame& f) noexcept {
  if (f.is_error()) return failed(DecodeError::error_frame);
  if (f.is_rtr()) return failed(DecodeError::rtr_frame);
  if (f.is_extended()) return failed(DecodeError::extended_id);
  const uint32_t cid = f.std_id();
  // Unknown id wins over wrong DLC so foreign traffic is classified by id first.
  const DecodeEntry* e = find_decoder(cid);
  if (e == nullptr) return failed(DecodeError::unknown_id);
  if (f.len != 8) return failed(DecodeError::wrong_dlc);
  DecodeResult r;
  r.msg = e->decode(cid, f.data);
  return r;
}

// -------------------------------------------------------------------------------------------- FirmwareAssembler --
void FirmwareAssembler::add(const FirmwareFrame& f) noexcept {
  for (uint8_t b : f.bytes) {
    if (len_ == sizeof buf_) {
      std::memmove(buf_, buf_ + 1, sizeof buf_ - 1);
      --len_;
    }
    buf_[len_++] = static_cast<char>(b);
  }
}

bool FirmwareAssembler::version(char* out, size_t cap) const noexcept {
  if (cap < 9) return false;
  for (size_t i = 0; i + 8 <= len_; ++i) {
    if (buf_[i] == 'S' && buf_[i + 1] == '-' && buf_[i + 2] == 'V') {
      std::memcpy(out, buf_ + i, 8);
      out[8] = '\0';
      return true;
    }
  }
  return false;
}

}  // namespace lewam::hal::piper
