// Piper codec: golden vectors from docs/piper-protocol.md §3/§4/§14, round trips for every frame, unknown enums,
// decode rejections. Expected bytes come from the protocol text, never from the encoder.
#include <gtest/gtest.h>

#include <cmath>
#include <random>

#include "lewam/hal/piper_codec.h"

// lewam_hal_core exports only hal/core/include: neither the driver's nor the simulator's headers.
#if __has_include("lewam/hal/piper_arm.h") || __has_include("lewam/hal/fake_piper.h")
#error "lewam_hal_core must not put the driver or simulator headers on its users' include path"
#endif

using namespace lewam::hal;
using namespace lewam::hal::piper;

namespace {

CanFrame F(const char* text) {
  CanFrame f;
  EXPECT_TRUE(parse_frame(text, f)) << text;
  return f;
}
std::string S(const CanFrame& f) {
  char buf[40];
  format_frame(f, buf, sizeof buf);
  return buf;
}
template <class T>
T decode_as(const CanFrame& f) {
  const DecodeResult r = decode(f);
  EXPECT_TRUE(r.ok()) << to_string(r.error) << " for " << S(f);
  const T* p = std::get_if<T>(&r.msg);
  EXPECT_NE(p, nullptr) << "wrong message type for " << S(f);
  return p ? *p : T{};
}
constexpr double kDeg = kPi / 180.0;

}  // namespace

TEST(CanFrameText, FormatAndParse) {
  CanFrame f = F("155#00002710FFFFEA84");
  EXPECT_EQ(f.id, 0x155u);
  EXPECT_EQ(f.len, 8);
  EXPECT_EQ(f.data[3], 0x10);
  EXPECT_EQ(S(f), "155#00002710FFFFEA84");
  CanFrame e;
  EXPECT_TRUE(parse_frame("12345678#01", e));
  EXPECT_TRUE(e.is_extended());
  EXPECT_EQ(e.len, 1);
  EXPECT_FALSE(parse_frame("15#00", e));
  EXPECT_FALSE(parse_frame("155#0", e));
  EXPECT_FALSE(parse_frame("155#000000000000000000", e));
  EXPECT_FALSE(parse_frame("800#00", e));
}

TEST(CodecGolden, MotionCtrl2CanMoveJ50) {
  MotionCtrl2 m;
  m.control_mode = ControlMode::can_command;
  m.move_mode = MoveMode::j;
  m.speed_pct = 50;
  m.mit = MitMode::position_velocity;
  EXPECT_EQ(S(encode(m)), "151#0101320000000000");
  const auto d = decode_as<MotionCtrl2>(F("151#0101320000000000"));
  EXPECT_EQ(d.control_mode, ControlMode::can_command);
  EXPECT_EQ(d.move_mode, MoveMode::j);
  EXPECT_EQ(d.speed_pct, 50);
  EXPECT_EQ(d.mit, MitMode::position_velocity);
  EXPECT_EQ(d.install, InstallPose::unchanged);
}

TEST(CodecGolden, JointTargetsPlus10Minus5p5Deg) {
  JointCtrl j{0, {10.0 * kDeg, -5.5 * kDeg}};
  EXPECT_EQ(S(encode(j)), "155#00002710FFFFEA84");
  const auto d = decode_as<JointCtrl>(F("155#00002710FFFFEA84"));
  EXPECT_EQ(d.pair, 0);
  EXPECT_NEAR(d.rad[0], 10.0 * kDeg, 1e-12);
  EXPECT_NEAR(d.rad[1], -5.5 * kDeg, 1e-12);
  // 0x156 / 0x157 carry J3,J4 / J5,J6
  EXPECT_EQ(encode(JointCtrl{1, {0, 0}}).id, 0x156u);
  EXPECT_EQ(encode(JointCtrl{2, {0, 0}}).id, 0x157u);
}

TEST(CodecGolden, Rad0p2Is11459Millideg) {
  EXPECT_EQ(rad_to_millideg(0.2), 11459);
  EXPECT_EQ(rad_to_millideg(-0.2), -11459);
  JointCtrl j{1, {0.2, 0.0}};
  EXPECT_EQ(S(encode(j)), "156#00002CC300000000");  // 11459 = 0x2CC3
}

TEST(CodecGolden, Gripper50mm1NmEnabled) {
  GripperCtrl g;
  g.stroke_m = 0.050;
  g.effort_nm = 1.0;
  g.enable = true;
  EXPECT_EQ(S(encode(g)), "159#0000C35003E80100");
  const auto d = decode_as<GripperCtrl>(F("159#0000C35003E80100"));
  EXPECT_NEAR(d.stroke_m, 0.050, 1e-12);
  EXPECT_NEAR(d.effort_nm, 1.0, 1e-12);
  EXPECT_TRUE(d.enable);
  EXPECT_FALSE(d.clear_error);
  EXPECT_FALSE(d.set_zero);
  GripperCtrl off;
  EXPECT_EQ(S(encode(off)), "159#0000000000000000");
  GripperCtrl z;
  z.set_zero = true;
  EXPECT_EQ(S(encode(z)), "159#00000000000000AE");
  EXPECT_TRUE(decode_as<GripperCtrl>(F("159#00000000000003AE")).clear_error);
}

TEST(CodecGolden, EnableDisableEstopReset) {
  EXPECT_EQ(S(encode(MotorEnable::enable_all())), "471#0702000000000000");
  EXPECT_EQ(S(encode(MotorEnable::disable_all())), "471#0701000000000000");
  EXPECT_EQ(S(encode(MotionCtrl1::estop())), "150#0100000000000000");
  EXPECT_EQ(S(encode(MotionCtrl1::reset())), "150#0200000000000000");
  const auto en = decode_as<MotorEnable>(F("471#0702000000000000"));
  EXPECT_EQ(en.motor, 7);
  EXPECT_EQ(en.action, EnableAction::enable);
  EXPECT_EQ(decode_as<MotorEnable>(F("471#0701000000000000")).action, EnableAction::disable);
  EXPECT_EQ(decode_as<MotionCtrl1>(F("150#0100000000000000")).quick_stop, QuickStop::estop);
  EXPECT_EQ(decode_as<MotionCtrl1>(F("150#0200000000000000")).quick_stop, QuickStop::reset);
}

TEST(CodecGolden, DriverLowSpeed262) {
  const auto d = decode_as<DriverLowSpeed>(F("262#010E001E23400064"));
  EXPECT_EQ(d.joint, 2);
  EXPECT_NEAR(d.voltage_v, 27.0, 1e-9);
  EXPECT_NEAR(d.driver_temp_c, 30.0, 1e-12);
  EXPECT_NEAR(d.motor_temp_c, 35.0, 1e-12);
  EXPECT_EQ(d.status, 0x40);
  EXPECT_TRUE(d.enabled());
  EXPECT_NEAR(d.bus_current_a, 0.100, 1e-12);
  DriverLowSpeed e;
  e.joint = 2;
  e.voltage_v = 27.0;
  e.driver_temp_c = 30;
  e.motor_temp_c = 35;
  e.status = 0x40;
  e.bus_current_a = 0.1;
  EXPECT_EQ(S(encode(e)), "262#010E001E23400064");
}

TEST(CodecGolden, DriverHighSpeed251) {
  const auto d = decode_as<DriverHighSpeed>(F("251#FF9C01F4000003E8"));
  EXPECT_EQ(d.joint, 1);
  EXPECT_NEAR(d.speed_rad_s, -0.100, 1e-12);
  EXPECT_NEAR(d.current_a, 0.500, 1e-12);
  EXPECT_EQ(d.position_raw, 1000);
  DriverHighSpeed e;
  e.joint = 1;
  e.speed_rad_s = -0.1;
  e.current_a = 0.5;
  e.position_raw = 1000;
  EXPECT_EQ(S(encode(e)), "251#FF9C01F4000003E8");
  // negative current decodes signed (docs/piper-protocol.md §15.1)
  EXPECT_NEAR(decode_as<DriverHighSpeed>(F("256#0000FE0C00000000")).current_a, -0.500, 1e-12);
}

TEST(CodecGolden, ArmStatusErrorBits0102) {
  const auto d = decode_as<ArmStatus>(F("2A1#0100010000000102"));
  EXPECT_EQ(d.control_mode, ControlMode::can_command);
  EXPECT_EQ(d.status, ArmStatusCode::normal);
  EXPECT_EQ(d.move_mode, MoveMode::j);
  EXPECT_EQ(d.motion, MotionStatus::reached);
  EXPECT_EQ(d.error_bits, 0x0102);
  EXPECT_TRUE(d.angle_limit(1));
  EXPECT_FALSE(d.angle_limit(2));
  EXPECT_TRUE(d.comm_error(2));
  EXPECT_FALSE(d.comm_error(1));
  for (int j = 3; j <= 6; ++j) {
    EXPECT_FALSE(d.angle_limit(j));
    EXPECT_FALSE(d.comm_error(j));
  }
}

TEST(CodecGolden, FirmwareQuery) {
  EXPECT_EQ(S(encode(FirmwareFrame::query())), "4AF#0100000000000000");
  EXPECT_TRUE(decode_as<FirmwareFrame>(F("4AF#0100000000000000")).is_query());
  EXPECT_FALSE(decode_as<FirmwareFrame>(F("4AF#532D56312E382D32")).is_query());
}

TEST(CodecGolden, JointFeedbackAndGripperFeedback) {
  // 0x2A6: J3 = -90 deg (-90000 = 0xFFFEA070), J4 = 45.5 deg (45500 = 0x0000B1BC)
  const auto j = decode_as<JointFeedback>(F("2A6#FFFEA0700000B1BC"));
  EXPECT_EQ(j.pair, 1);
  EXPECT_EQ(j.raw[0], -90000);
  EXPECT_NEAR(j.rad[0], -kPi / 2, 1e-12);
  EXPECT_NEAR(j.rad[1], 45.5 * kDeg, 1e-12);
  // 0x2A8: 70 mm (70000 = 0x00011170), effort -0.25 N*m (0xFF06), status enabled + homed (0xC0)
  const auto g = decode_as<GripperFeedback>(F("2A8#00011170FF06C000"));
  EXPECT_NEAR(g.stroke_m, 0.070, 1e-12);
  EXPECT_NEAR(g.effort_nm, -0.250, 1e-12);
  EXPECT_TRUE(g.enabled());
  EXPECT_TRUE(g.homed());
  EXPECT_FALSE(g.fault());
}

TEST(CodecGolden, LimitQueryAndReplies) {
  EXPECT_EQ(S(encode(LimitQuery{3, LimitQueryKind::angle_and_speed, 0})), "472#0301000000000000");
  EXPECT_EQ(S(encode(LimitQuery{6, LimitQueryKind::max_acceleration, 0})), "472#0602000000000000");
  // 0x473 joint 1: max 150.0 deg (1500 = 0x05DC), min -150.0 deg (-1500 = 0xFA24), max speed 3000 (3 rad/s)
  const auto l = decode_as<JointLimitReply>(F("473#0105DCFA240BB800"));
  EXPECT_EQ(l.joint, 1);
  EXPECT_NEAR(l.max_rad, 150.0 * kDeg, 1e-12);
  EXPECT_NEAR(l.min_rad, -150.0 * kDeg, 1e-12);
  EXPECT_NEAR(l.max_speed_rad_s, 3.0, 1e-12);
  EXPECT_EQ(l.max_speed_raw, 3000);
  // 0x47C joint 2: 5 rad/s^2 = 5000 = 0x1388
  const auto a = decode_as<JointAccelReply>(F("47C#0213880000000000"));
  EXPECT_EQ(a.joint, 2);
  EXPECT_NEAR(a.max_accel_rad_s2, 5.0, 1e-12);
  // 0x476 ack of 0x475
  const auto ack = decode_as<SettingAck>(F("476#7501000000000000"));
  EXPECT_EQ(ack.command_low, 0x75);
  EXPECT_EQ(ack.zero_ok, 1);
}

TEST(CodecUnknown, EnumsDecodeAsUnknownNotError) {
  const auto st = decode_as<ArmStatus>(F("2A1#0910070902000000"));
  EXPECT_EQ(st.control_mode, ControlMode::unknown);
  EXPECT_EQ(st.raw[0], 0x09);
  EXPECT_EQ(st.status, ArmStatusCode::unknown);
  EXPECT_EQ(st.raw[1], 0x10);
  EXPECT_EQ(st.move_mode, MoveMode::unknown);
  EXPECT_EQ(st.teach, TeachState::unknown);
  EXPECT_EQ(st.motion, MotionStatus::unknown);
  EXPECT_STREQ(to_string(st.control_mode), "unknown");
  // The raw bytes survive a re-encode.
  EXPECT_EQ(S(encode(st)), "2A1#0910070902000000");
  const auto m2 = decode_as<MotionCtrl2>(F("151#0201321200050000"));
  EXPECT_EQ(m2.control_mode, ControlMode::teach);  // 0x02 is a known control mode value
  EXPECT_EQ(m2.mit, MitMode::unknown);
  EXPECT_EQ(m2.install, InstallPose::unknown);
  EXPECT_EQ(S(encode(m2)), "151#0201321200050000");
  EXPECT_EQ(decode_as<MotionCtrl2>(F("151#01011EAD00000000")).mit, MitMode::mit);
  EXPECT_EQ(decode_as<MotorEnable>(F("471#0703000000000000")).action, EnableAction::unknown);
  EXPECT_EQ(decode_as<LimitQuery>(F("472#0105000000000000")).kind, LimitQueryKind::unknown);
  EXPECT_EQ(decode_as<MotionCtrl1>(F("150#0309080000000000")).quick_stop, QuickStop::unknown);
  // all 16 status codes are known
  for (int b = 0; b <= 0x0F; ++b) {
    CanFrame f = F("2A1#0000000000000000");
    f.data[1] = static_cast<uint8_t>(b);
    EXPECT_EQ(static_cast<int>(decode_as<ArmStatus>(f).status), b);
  }
}

TEST(CodecDecode, RejectsWithReason) {
  CanFrame f = F("2A5#0000000000000000");
  f.len = 7;
  EXPECT_EQ(decode(f).error, DecodeError::wrong_dlc);
  f.len = 0;
  EXPECT_EQ(decode(f).error, DecodeError::wrong_dlc);
  CanFrame r = F("2A5#R");
  EXPECT_EQ(decode(r).error, DecodeError::rtr_frame);
  CanFrame e = F("000002A5#0000000000000000");
  EXPECT_EQ(decode(e).error, DecodeError::extended_id);
  CanFrame err = F("2A5#0000000000000000");
  err.id |= kCanErrFlag;
  EXPECT_EQ(decode(err).error, DecodeError::error_frame);
  EXPECT_EQ(decode(F("152#0000000000000000")).error, DecodeError::unknown_id);
  EXPECT_EQ(decode(F("2B1#0000000000000000")).error, DecodeError::unknown_id);
  EXPECT_EQ(decode(F("250#0000000000000000")).error, DecodeError::unknown_id);
  EXPECT_EQ(decode(F("267#0000000000000000")).error, DecodeError::unknown_id);
  EXPECT_STRNE(to_string(DecodeError::wrong_dlc), "");
  EXPECT_TRUE(std::holds_alternative<std::monostate>(decode(f).msg));
}

TEST(CodecEncode, SaturatesAndHandlesNaN) {
  EXPECT_EQ(rad_to_millideg(std::nan("")), 0);
  EXPECT_EQ(rad_to_millideg(1e30), INT32_MAX);
  EXPECT_EQ(rad_to_millideg(-1e30), INT32_MIN);
  GripperCtrl g;
  g.effort_nm = -3;
  EXPECT_EQ(S(encode(g)), "159#0000000000000000");
  g.effort_nm = 1e9;
  EXPECT_EQ(S(encode(g)), "159#00000000FFFF0000");
  MotionCtrl2 m;
  m.speed_pct = 200;
  EXPECT_EQ(encode(m).data[2], 100);
}

// Every frame type: encode -> decode -> same values within the wire resolution, DLC 8, right id.
TEST(CodecRoundTrip, EveryFrameType) {
  std::mt19937_64 rng(7);
  std::uniform_real_distribution<double> ang(-3.0, 3.0), pos(0.0, 0.1), u01(0.0, 1.0);
  const double kMilliDeg = kPi / 180000.0;
  for (int it = 0; it < 200; ++it) {
    for (uint8_t p = 0; p < 3; ++p) {
      JointCtrl j{p, {ang(rng), ang(rng)}};
      const CanFrame f = encode(j);
      EXPECT_EQ(f.id, 0x155u + p);
      EXPECT_EQ(f.len, 8);
      const auto d = decode_as<JointCtrl>(f);
      EXPECT_EQ(d.pair, p);
      EXPECT_NEAR(d.rad[0], j.rad[0], kMilliDeg / 2 + 1e-15);
      EXPECT_NEAR(d.rad[1], j.rad[1], kMilliDeg / 2 + 1e-15);
      JointFeedback jf;
      jf.pair = p;
      jf.rad = {ang(rng), ang(rng)};
      const auto dj = decode_as<JointFeedback>(encode(jf));
      EXPECT_EQ(encode(jf).id, 0x2A5u + p);
      EXPECT_NEAR(dj.rad[0], jf.rad[0], kMilliDeg / 2 + 1e-15);
      EXPECT_NEAR(dj.rad[1], jf.rad[1], kMilliDeg / 2 + 1e-15);
      EndPose ep{p, {p == 2 ? ang(rng) : pos(rng), p == 0 ? pos(rng) : ang(rng)}};
      const auto de = decode_as<EndPose>(encode(ep));
      EXPECT_EQ(encode(ep).id, 0x2A2u + p);
      EXPECT_NEAR(de.v[0], ep.v[0], p == 2 ? kMilliDeg : 1e-6);
      EXPECT_NEAR(de.v[1], ep.v[1], p == 0 ? 1e-6 : kMilliDeg);
    }
    GripperCtrl g;
    g.stroke_m = pos(rng);
    g.effort_nm = 5 * u01(rng);
    g.enable = u01(rng) < 0.5;
    g.clear_error = u01(rng) < 0.5;
    const auto dg = decode_as<GripperCtrl>(encode(g));
    EXPECT_NEAR(dg.stroke_m, g.stroke_m, 0.5e-6 + 1e-15);
    EXPECT_NEAR(dg.effort_nm, g.effort_nm, 0.5e-3 + 1e-15);
    EXPECT_EQ(dg.enable, g.enable);
    EXPECT_EQ(dg.clear_error, g.clear_error);
    GripperFeedback gf;
    gf.stroke_m = pos(rng);
    gf.effort_nm = 4 * u01(rng) - 2;
    gf.status = static_cast<uint8_t>(rng());
    const auto dgf = decode_as<GripperFeedback>(encode(gf));
    EXPECT_NEAR(dgf.stroke_m, gf.stroke_m, 0.5e-6 + 1e-15);
    EXPECT_NEAR(dgf.effort_nm, gf.effort_nm, 0.5e-3 + 1e-15);
    EXPECT_EQ(dgf.status, gf.status);
    for (uint8_t jn = 1; jn <= 6; ++jn) {
      DriverHighSpeed hs{jn, 20 * u01(rng) - 10, 20 * u01(rng) - 10, static_cast<int32_t>(rng())};
      const auto dh = decode_as<DriverHighSpeed>(encode(hs));
      EXPECT_EQ(encode(hs).id, 0x250u + jn);
      EXPECT_EQ(dh.joint, jn);
      EXPECT_NEAR(dh.speed_rad_s, hs.speed_rad_s, 0.5e-3 + 1e-15);
      EXPECT_NEAR(dh.current_a, hs.current_a, 0.5e-3 + 1e-15);
      EXPECT_EQ(dh.position_raw, hs.position_raw);
      DriverLowSpeed ls;
      ls.joint = jn;
      ls.voltage_v = 30 * u01(rng);
      ls.driver_temp_c = std::round(100 * u01(rng) - 20);
      ls.motor_temp_c = std::round(100 * u01(rng) - 20);
      ls.status = static_cast<uint8_t>(rng());
      ls.bus_current_a = 10 * u01(rng);
      const auto dl = decode_as<DriverLowSpeed>(encode(ls));
      EXPECT_EQ(encode(ls).id, 0x260u + jn);
      EXPECT_NEAR(dl.voltage_v, ls.voltage_v, 0.05 + 1e-12);
      EXPECT_EQ(dl.driver_temp_c, ls.driver_temp_c);
      EXPECT_EQ(dl.motor_temp_c, ls.motor_temp_c);
      EXPECT_EQ(dl.status, ls.status);
      EXPECT_NEAR(dl.bus_current_a, ls.bus_current_a, 0.5e-3 + 1e-15);
      JointLimitReply lr;
      lr.joint = jn;
      lr.max_rad = ang(rng);
      lr.min_rad = ang(rng);
      lr.max_speed_rad_s = 3 * u01(rng);
      const auto dlr = decode_as<JointLimitReply>(encode(lr));
      EXPECT_NEAR(dlr.max_rad, lr.max_rad, 0.05 * kPi / 180 + 1e-12);
      EXPECT_NEAR(dlr.min_rad, lr.min_rad, 0.05 * kPi / 180 + 1e-12);
      EXPECT_NEAR(dlr.max_speed_rad_s, lr.max_speed_rad_s, 0.5e-3 + 1e-15);
      JointAccelReply ar{jn, 5 * u01(rng)};
      EXPECT_NEAR(decode_as<JointAccelReply>(encode(ar)).max_accel_rad_s2, ar.max_accel_rad_s2, 0.5e-3 + 1e-15);
      LimitQuery lq{jn, u01(rng) < 0.5 ? LimitQueryKind::angle_and_speed : LimitQueryKind::max_acceleration, 0};
      const auto dlq = decode_as<LimitQuery>(encode(lq));
      EXPECT_EQ(dlq.joint, jn);
      EXPECT_EQ(dlq.kind, lq.kind);
    }
    MotionCtrl2 m2;
    m2.control_mode = u01(rng) < 0.5 ? ControlMode::can_command : ControlMode::standby;
    m2.move_mode = static_cast<MoveMode>(rng() % 6);
    m2.speed_pct = static_cast<uint8_t>(rng() % 101);
    m2.mit = u01(rng) < 0.5 ? MitMode::mit : MitMode::position_velocity;
    m2.install = static_cast<InstallPose>(rng() % 4);
    const auto d2 = decode_as<MotionCtrl2>(encode(m2));
    EXPECT_EQ(d2.control_mode, m2.control_mode);
    EXPECT_EQ(d2.move_mode, m2.move_mode);
    EXPECT_EQ(d2.speed_pct, m2.speed_pct);
    EXPECT_EQ(d2.mit, m2.mit);
    EXPECT_EQ(d2.install, m2.install);
    ArmStatus as;
    as.control_mode = static_cast<ControlMode>(rng() % 8);
    as.status = static_cast<ArmStatusCode>(rng() % 16);
    as.move_mode = static_cast<MoveMode>(rng() % 6);
    as.teach = static_cast<TeachState>(rng() % 8);
    as.motion = static_cast<MotionStatus>(rng() % 2);
    as.trajectory_point = static_cast<uint8_t>(rng());
    as.error_bits = static_cast<uint16_t>(rng());
    const auto das = decode_as<ArmStatus>(encode(as));
    EXPECT_EQ(das.control_mode, as.control_mode);
    EXPECT_EQ(das.status, as.status);
    EXPECT_EQ(das.move_mode, as.move_mode);
    EXPECT_EQ(das.teach, as.teach);
    EXPECT_EQ(das.motion, as.motion);
    EXPECT_EQ(das.trajectory_point, as.trajectory_point);
    EXPECT_EQ(das.error_bits, as.error_bits);
    MotionCtrl1 m1;
    m1.quick_stop = static_cast<QuickStop>(rng() % 3);
    m1.trajectory = static_cast<TrajectoryCmd>(rng() % 9);
    m1.teach = static_cast<TeachState>(rng() % 8);
    m1.trajectory_index = static_cast<uint8_t>(rng());
    m1.package_name_index = static_cast<uint16_t>(rng());
    m1.package_crc = static_cast<uint16_t>(rng());
    const auto d1 = decode_as<MotionCtrl1>(encode(m1));
    EXPECT_EQ(d1.quick_stop, m1.quick_stop);
    EXPECT_EQ(d1.trajectory, m1.trajectory);
    EXPECT_EQ(d1.teach, m1.teach);
    EXPECT_EQ(d1.trajectory_index, m1.trajectory_index);
    EXPECT_EQ(d1.package_name_index, m1.package_name_index);
    EXPECT_EQ(d1.package_crc, m1.package_crc);
    MotorEnable me{static_cast<uint8_t>(1 + rng() % 7), u01(rng) < 0.5 ? EnableAction::enable : EnableAction::disable,
                   0};
    const auto dme = decode_as<MotorEnable>(encode(me));
    EXPECT_EQ(dme.motor, me.motor);
    EXPECT_EQ(dme.action, me.action);
    SettingAck sa;
    sa.command_low = static_cast<uint8_t>(rng());
    sa.zero_ok = static_cast<uint8_t>(rng());
    for (auto& b : sa.trajectory) b = static_cast<uint8_t>(rng());
    const auto dsa = decode_as<SettingAck>(encode(sa));
    EXPECT_EQ(dsa.command_low, sa.command_low);
    EXPECT_EQ(dsa.trajectory, sa.trajectory);
    FirmwareFrame fw;
    for (auto& b : fw.bytes) b = static_cast<uint8_t>(rng());
    EXPECT_EQ(decode_as<FirmwareFrame>(encode(fw)).bytes, fw.bytes);
    // variant encode == direct encode
    EXPECT_EQ(encode(Message{as}), encode(as));
  }
}

TEST(CodecFirmware, AssemblerFindsVersionAcrossChunks) {
  FirmwareAssembler a;
  char v[16];
  EXPECT_FALSE(a.version(v, sizeof v));
  const char text[16] = {'x', 'x', 'S', '-', 'V', '1', '.', '8', '-', '2', 0, 0, 0, 0, 0, 0};
  FirmwareFrame f1, f2;
  for (int i = 0; i < 8; ++i) f1.bytes[i] = static_cast<uint8_t>(text[i]);
  for (int i = 0; i < 8; ++i) f2.bytes[i] = static_cast<uint8_t>(text[8 + i]);
  a.add(f1);
  EXPECT_FALSE(a.version(v, sizeof v));  // only "S-V1.8" so far
  a.add(f2);
  ASSERT_TRUE(a.version(v, sizeof v));
  EXPECT_STREQ(v, "S-V1.8-2");
  EXPECT_FALSE(a.version(v, 8));  // too small
  for (int i = 0; i < 20; ++i) a.add(FirmwareFrame{});  // buffer wraps without overflow
  EXPECT_EQ(a.size(), 64u);
}
