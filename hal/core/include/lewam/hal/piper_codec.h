// AgileX Piper CAN codec: typed frames in SI units <-> 8-byte classic CAN frames. The protocol is
// docs/piper-protocol.md (§1-§4); every § below points into it.
//  * Every frame is a standard 11-bit data frame with DLC 8, payload big-endian, signed fields two's complement.
//  * Units at this API: rad, rad/s, rad/s^2, m, N*m, A, V, deg C. Wire units (§1):
//      joint angle 0.001 deg (int32)          rad = raw * pi / 180000, raw = round(rad * 180000 / pi)
//      gripper stroke / end pose xyz 0.001 mm m = raw * 1e-6
//      gripper effort 0.001 N*m               (0x159 uint16, 0x2A8 int16)
//      motor speed 0.001 rad/s, current 0.001 A (int16, decoded signed), bus voltage 0.1 V (uint16)
//      0x473 angle limits 0.1 deg (int16), max speed 0.001 rad/s (uint16; SDK unit, the protocol doc says 0.01)
//      0x47C max acceleration 0.001 rad/s^2 (uint16)
//  * Encoding rounds to the nearest wire unit and saturates at the field's range; NaN encodes as 0 (the driver rejects
//    non-finite targets before they reach the codec; this is only a guarantee of defined output).
//  * Decoding checks: data frame (not RTR, not extended, not error), DLC exactly 8, ID known. Enum fields whose value
//    is not in the protocol decode to the enum's `unknown` (the raw byte is kept next to it), never to an error.
//  * Everything here is noexcept and allocation-free (std::variant of trivially copyable structs).
// Joint indices in this header are 1-based (1..6) where they mirror a wire field, as on the wire.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>
#include <variant>

#include "lewam/hal/can_frame.h"

namespace lewam::hal::piper {

// ------------------------------------------------------------------------------------------------------ IDs (§2) --
namespace id {
constexpr uint32_t kMotionCtrl1 = 0x150;   // e-stop / reset / trajectory / teach
constexpr uint32_t kMotionCtrl2 = 0x151;   // control mode, move mode, speed %, MIT flag, installation pose
constexpr uint32_t kJointCtrl12 = 0x155;   // joint targets J1,J2 (0x156 J3,J4; 0x157 J5,J6)
constexpr uint32_t kJointCtrl34 = 0x156;
constexpr uint32_t kJointCtrl56 = 0x157;
constexpr uint32_t kGripperCtrl = 0x159;
constexpr uint32_t kMotorEnable = 0x471;
constexpr uint32_t kLimitQuery = 0x472;
constexpr uint32_t kJointLimitReply = 0x473;
constexpr uint32_t kSettingAck = 0x476;
constexpr uint32_t kJointAccelReply = 0x47C;
constexpr uint32_t kFirmware = 0x4AF;      // query (host->arm, byte0 = 0x01) and reply chunks (arm->host)
constexpr uint32_t kArmStatus = 0x2A1;
constexpr uint32_t kEndPose1 = 0x2A2;      // X,Y  (0x2A3 Z,RX; 0x2A4 RY,RZ)
constexpr uint32_t kEndPose2 = 0x2A3;
constexpr uint32_t kEndPose3 = 0x2A4;
constexpr uint32_t kJointFb12 = 0x2A5;     // joint feedback J1,J2 (0x2A6 J3,J4; 0x2A7 J5,J6)
constexpr uint32_t kJointFb34 = 0x2A6;
constexpr uint32_t kJointFb56 = 0x2A7;
constexpr uint32_t kGripperFb = 0x2A8;
constexpr uint32_t kDriverHighBase = 0x250;  // 0x251..0x256 = joint 1..6
constexpr uint32_t kDriverLowBase = 0x260;   // 0x261..0x266 = joint 1..6
// The control block 0x150..0x15F: a frame from this range that we did not send means a foreign commander (§11).
constexpr uint32_t kCommanderFirst = 0x150;
constexpr uint32_t kCommanderLast = 0x15F;
constexpr bool is_commander(uint32_t std_id) { return std_id >= kCommanderFirst && std_id <= kCommanderLast; }
}  // namespace id

// ------------------------------------------------------------------------------------------------ unit helpers --
constexpr double kPi = 3.14159265358979323846;
// 0.001 deg <-> rad (saturating, NaN -> 0)
int32_t rad_to_millideg(double rad) noexcept;
constexpr double millideg_to_rad(int32_t raw) noexcept { return static_cast<double>(raw) * kPi / 180000.0; }
// 0.001 mm (um) <-> m
int32_t m_to_um(double m) noexcept;
constexpr double um_to_m(int32_t raw) noexcept { return static_cast<double>(raw) * 1e-6; }

// ------------------------------------------------------------------------------------------------------- enums --
// Each enum holds the wire byte for known values and `unknown` (0x100, outside any byte) otherwise.
enum class QuickStop : uint16_t { none = 0x00, estop = 0x01, reset = 0x02, unknown = 0x100 };
enum class ControlMode : uint16_t {  // 0x151 byte0 (0x00/0x01/0x03/0x04/0x07) and 0x2A1 byte0 (all of these)
  standby = 0x00, can_command = 0x01, teach = 0x02, ethernet = 0x03, wifi = 0x04, remote = 0x05,
  linkage_teach_input = 0x06, offline_trajectory = 0x07, unknown = 0x100
};
enum class MoveMode : uint16_t { p = 0x00, j = 0x01, l = 0x02, c = 0x03, m = 0x04, cpv = 0x05, unknown = 0x100 };
enum class MitMode : uint16_t { position_velocity = 0x00, mit = 0xAD, invalid = 0xFF, unknown = 0x100 };
enum class InstallPose : uint16_t { unchanged = 0x00, upright = 0x01, side_left = 0x02, side_right = 0x03,
                                    unknown = 0x100 };
enum class ArmStatusCode : uint16_t {  // 0x2A1 byte1
  normal = 0x00, estop = 0x01, no_ik_solution = 0x02, singularity = 0x03, target_over_limit = 0x04,
  joint_comm_error = 0x05, brake_not_released = 0x06, collision = 0x07, teach_overspeed = 0x08,
  joint_status_error = 0x09, other_error = 0x0A, teach_recording = 0x0B, teach_executing = 0x0C,
  teach_paused = 0x0D, controller_overtemp = 0x0E, brake_resistor_overtemp = 0x0F, unknown = 0x100
};
enum class TeachState : uint16_t {  // 0x150 byte2 / 0x2A1 byte3
  off = 0x00, start_record = 0x01, stop_record = 0x02, replay = 0x03, pause = 0x04, resume = 0x05,
  terminate = 0x06, go_to_start = 0x07, unknown = 0x100
};
enum class TrajectoryCmd : uint16_t {  // 0x150 byte1
  off = 0x00, pause = 0x01, resume = 0x02, clear_current = 0x03, clear_all = 0x04, get_current = 0x05,
  terminate = 0x06, transfer = 0x07, transfer_end = 0x08, unknown = 0x100
};
enum class MotionStatus : uint16_t { reached = 0x00, not_reached = 0x01, unknown = 0x100 };
enum class EnableAction : uint16_t { disable = 0x01, enable = 0x02, unknown = 0x100 };
enum class LimitQueryKind : uint16_t { angle_and_speed = 0x01, max_acceleration = 0x02, unknown = 0x100 };

const char* to_string(ControlMode v) noexcept;
const char* to_string(MoveMode v) noexcept;
const char* to_string(ArmStatusCode v) noexcept;
const char* to_string(QuickStop v) noexcept;
const char* to_string(MitMode v) noexcept;

// ---------------------------------------------------------------------------------------- command frames (§3) --
struct MotionCtrl1 {  // 0x150
  QuickStop quick_stop = QuickStop::none;
  TrajectoryCmd trajectory = TrajectoryCmd::off;
  TeachState teach = TeachState::off;
  uint8_t trajectory_index = 0;
  uint16_t package_name_index = 0;
  uint16_t package_crc = 0;
  uint8_t raw[3] = {0, 0, 0};  // decoded bytes 0..2 as on the wire (meaningful when an enum is `unknown`)
  static MotionCtrl1 estop() noexcept { MotionCtrl1 m; m.quick_stop = QuickStop::estop; return m; }
  static MotionCtrl1 reset() noexcept { MotionCtrl1 m; m.quick_stop = QuickStop::reset; return m; }
};

struct MotionCtrl2 {  // 0x151
  ControlMode control_mode = ControlMode::can_command;
  MoveMode move_mode = MoveMode::j;
  uint8_t speed_pct = 0;  // 0..100 (encode saturates at 100)
  MitMode mit = MitMode::position_velocity;
  uint8_t dwell_s = 0;
  InstallPose install = InstallPose::unchanged;
  uint8_t raw[6] = {0, 0, 0, 0, 0, 0};  // decoded bytes 0..5
};

// 0x155 / 0x156 / 0x157: pair 0 = J1,J2; 1 = J3,J4; 2 = J5,J6. Angles in rad.
struct JointCtrl {
  uint8_t pair = 0;
  std::array<double, 2> rad{};
};

struct GripperCtrl {  // 0x159
  double stroke_m = 0.0;   // 0 = fully closed
  double effort_nm = 0.0;  // 0..5 N*m on the wire (uint16 0.001 N*m; negative saturates to 0)
  bool enable = false;     // byte6 bit0
  bool clear_error = false;  // byte6 bit1
  bool set_zero = false;   // byte7 = 0xAE
  uint8_t control_raw = 0;  // decoded byte6
  uint8_t zero_raw = 0;     // decoded byte7
};

struct MotorEnable {  // 0x471
  uint8_t motor = 7;  // 1..6 joint, 7 all joints, 0xFF all incl. gripper (sources disagree, §15.1)
  EnableAction action = EnableAction::enable;
  uint8_t action_raw = 0;
  static MotorEnable enable_all() noexcept { return MotorEnable{7, EnableAction::enable, 0x02}; }
  static MotorEnable disable_all() noexcept { return MotorEnable{7, EnableAction::disable, 0x01}; }
};

struct LimitQuery {  // 0x472
  uint8_t joint = 1;  // 1..6
  LimitQueryKind kind = LimitQueryKind::angle_and_speed;
  uint8_t kind_raw = 0;
};

// -------------------------------------------------------------------------------------------- replies (§4.6) --
struct JointLimitReply {  // 0x473
  uint8_t joint = 1;
  double max_rad = 0.0, min_rad = 0.0;  // int16 0.1 deg
  double max_speed_rad_s = 0.0;         // uint16 0.001 rad/s (SDK unit; [CONFLICT] doc says 0.01)
  uint16_t max_speed_raw = 0;
};

struct JointAccelReply {  // 0x47C
  uint8_t joint = 1;
  double max_accel_rad_s2 = 0.0;  // uint16 0.001 rad/s^2
};

struct SettingAck {  // 0x476
  uint8_t command_low = 0;  // low byte of the acknowledged command's ID (0x71 for 0x471, 0x75 for 0x475 ...)
  uint8_t zero_ok = 0;      // byte1 0x01 = zero set OK
  std::array<uint8_t, 6> trajectory{};  // bytes 2..7
};

// 0x4AF in either direction: the query is byte0 = 0x01, the replies are 8-byte chunks of ASCII. Use
// FirmwareAssembler to find the version string.
struct FirmwareFrame {
  std::array<uint8_t, 8> bytes{};
  static FirmwareFrame query() noexcept { FirmwareFrame f; f.bytes[0] = 0x01; return f; }
  bool is_query() const noexcept;  // bytes == 01 00 00 00 00 00 00 00
};

// ------------------------------------------------------------------------------------------ feedback (§4) --
struct ArmStatus {  // 0x2A1
  ControlMode control_mode = ControlMode::standby;
  ArmStatusCode status = ArmStatusCode::normal;
  MoveMode move_mode = MoveMode::p;
  TeachState teach = TeachState::off;
  MotionStatus motion = MotionStatus::reached;
  uint8_t trajectory_point = 0;
  // bytes 6-7 as one big-endian uint16: bits 8..13 = angle limit J1..J6, bits 0..5 = comm error J1..J6
  uint16_t error_bits = 0;
  uint8_t raw[5] = {0, 0, 0, 0, 0};  // decoded bytes 0..4
  bool angle_limit(int joint) const noexcept { return (error_bits >> (8 + joint - 1)) & 1u; }   // joint 1..6
  bool comm_error(int joint) const noexcept { return (error_bits >> (joint - 1)) & 1u; }       // joint 1..6
};

// 0x2A2/0x2A3/0x2A4. pair 0: v = {x, y} m; pair 1: {z m, rx rad}; pair 2: {ry, rz} rad.
struct EndPose {
  uint8_t pair = 0;
  std::array<double, 2> v{};
};

// 0x2A5/0x2A6/0x2A7: pair 0 = J1,J2; 1 = J3,J4; 2 = J5,J6. Angles in rad. raw kept for the corrupt-value filter.
struct JointFeedback {
  uint8_t pair = 0;
  std::array<double, 2> rad{};
  std::array<int32_t, 2> raw{};
};
// The SDK drops joint feedback beyond 3,000,000 raw (3000 deg) as corrupt (§4.2).
constexpr int32_t kJointFeedbackAbsurdRaw = 3000000;

struct GripperFeedback {  // 0x2A8
  double stroke_m = 0.0;
  double effort_nm = 0.0;  // int16 0.001 N*m
  uint8_t status = 0;      // bit0 voltage low .. bit5 driver error, bit6 enabled, bit7 homed
  int32_t stroke_raw = 0;
  bool enabled() const noexcept { return status & 0x40; }
  bool homed() const noexcept { return status & 0x80; }
  bool fault() const noexcept { return status & 0x3F; }
};
constexpr double kGripperAbsurdStrokeM = 0.150;  // the SDK drops strokes beyond 150 mm

struct DriverHighSpeed {  // 0x251..0x256
  uint8_t joint = 1;       // 1..6
  double speed_rad_s = 0;  // int16 0.001 rad/s
  double current_a = 0;    // int16 0.001 A (signed, as the SDK decodes it)
  int32_t position_raw = 0;  // unit unconfirmed (§4.4); use 0x2A5-0x2A7 for position
};

// 0x261..0x266 status bits (byte5)
namespace driver_bits {
constexpr uint8_t kVoltageLow = 0x01, kMotorOverTemp = 0x02, kOverCurrent = 0x04, kDriverOverTemp = 0x08,
                  kCollision = 0x10, kDriverError = 0x20, kEnabled = 0x40, kStall = 0x80;
}
struct DriverLowSpeed {  // 0x261..0x266
  uint8_t joint = 1;          // 1..6
  double voltage_v = 0;       // uint16 0.1 V
  double driver_temp_c = 0;   // int16 1 C
  double motor_temp_c = 0;    // int8 1 C
  uint8_t status = 0;         // driver_bits
  double bus_current_a = 0;   // uint16 0.001 A
  bool enabled() const noexcept { return status & driver_bits::kEnabled; }
};

// --------------------------------------------------------------------------------------------- encode / decode --
CanFrame encode(const MotionCtrl1& m) noexcept;
CanFrame encode(const MotionCtrl2& m) noexcept;
CanFrame encode(const JointCtrl& m) noexcept;      // pair > 2 is clamped to 2
CanFrame encode(const GripperCtrl& m) noexcept;
CanFrame encode(const MotorEnable& m) noexcept;
CanFrame encode(const LimitQuery& m) noexcept;
CanFrame encode(const JointLimitReply& m) noexcept;
CanFrame encode(const JointAccelReply& m) noexcept;
CanFrame encode(const SettingAck& m) noexcept;
CanFrame encode(const FirmwareFrame& m) noexcept;
CanFrame encode(const ArmStatus& m) noexcept;
CanFrame encode(const EndPose& m) noexcept;
CanFrame encode(const JointFeedback& m) noexcept;  // uses rad (raw is ignored on encode)
CanFrame encode(const GripperFeedback& m) noexcept;
CanFrame encode(const DriverHighSpeed& m) noexcept;  // joint outside 1..6 is clamped
CanFrame encode(const DriverLowSpeed& m) noexcept;

// Index 0 (std::monostate) only in a failed DecodeResult.
using Message = std::variant<std::monostate, MotionCtrl1, MotionCtrl2, JointCtrl, GripperCtrl, MotorEnable,
                             LimitQuery, JointLimitReply, JointAccelReply, SettingAck, FirmwareFrame, ArmStatus,
                             EndPose, JointFeedback, GripperFeedback, DriverHighSpeed, DriverLowSpeed>;

enum class DecodeError : uint8_t {
  ok = 0,
  error_frame,   // kCanErrFlag set (use decode_error_frame)
  rtr_frame,     // remote request
  extended_id,   // 29-bit ID
  wrong_dlc,     // len != 8
  unknown_id,    // not one of the IDs above (e.g. 0x152, 0x2B1, 0x3A1)
};
const char* to_string(DecodeError e) noexcept;

struct DecodeResult {
  DecodeError error = DecodeError::ok;
  Message msg;
  bool ok() const noexcept { return error == DecodeError::ok; }
};

DecodeResult decode(const CanFrame& f) noexcept;
// Encode whatever the variant holds (monostate -> an all-zero frame with id 0).
CanFrame encode(const Message& m) noexcept;

// ---------------------------------------------------------------------------------------------- 0x4AF helper --
// Collects 0x4AF reply chunks and finds the version "S-V" + 5 more characters (8 total, e.g. "S-V1.8-2"), as the
// SDK does. Fixed 64-byte buffer (oldest bytes dropped), no allocation.
class FirmwareAssembler {
 public:
  void reset() noexcept { len_ = 0; }
  void add(const FirmwareFrame& f) noexcept;
  // True once a complete version is in the buffer; copies it NUL-terminated into out (cap >= 9).
  bool version(char* out, size_t cap) const noexcept;
  size_t size() const noexcept { return len_; }
  const char* data() const noexcept { return buf_; }

 private:
  char buf_[64] = {};
  size_t len_ = 0;
};

}  // namespace lewam::hal::piper
