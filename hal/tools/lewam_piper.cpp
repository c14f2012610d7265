// lewam-piper: bring-up CLI for ONE Piper arm, on a real SocketCAN interface or an in-process simulated arm.
//   lewam-piper [--can IF | --sim] status|enable|disable|home|rest|monitor|fk [--seconds N] [options]
// See `lewam-piper --help` and docs/hal.md.
#include <signal.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <optional>
#include <string>
#include <thread>
#include <vector>

#include "lewam/cli.h"
#include "lewam/geometry/arm_geometry.h"
#include "lewam/hal/fake_piper.h"
#include "lewam/hal/piper_arm.h"
#include "lewam/hal/piper_codec.h"
#include "lewam/hal/seqpacket_transport.h"
#include "lewam/hal/socketcan_transport.h"

using namespace lewam;
using namespace lewam::hal;

namespace {

const char kUsage[] =
    "usage: lewam-piper [--can IF | --sim] COMMAND [options]\n"
    "commands:\n"
    "  status    listen, check status, query firmware + limits (0x4AF, 0x472/0x473); print everything; no motion\n"
    "  enable    status + enable joints (0x471, confirmed by 0x26x bit6) and the gripper; leaves the arm powered\n"
    "  disable   disable all joints (0x471 07 01, confirmed). THE ARM DROPS: support it first. Needs --yes on a\n"
    "            real interface\n"
    "  home      full start-up, move to the home pose (all joints 0) at --speed, hold\n"
    "  rest      full start-up, then shutdown(rest): rest pose at low speed, gripper off, stays powered\n"
    "            (--disable: also disable at the rest pose)\n"
    "  monitor   listen and print feedback + per-ID frame rates once a second for --seconds N (default 5)\n"
    "  fk        listen, then print the current joints and the end-effector pose (flange and gripper tip:\n"
    "            xyz in m, roll/pitch/yaw in deg, in the arm's base frame; piper_sdk DH table, docs/hal.md)\n"
    "options:\n"
    "  --can IF          SocketCAN interface (e.g. can_left; bring it up first: docs/hal.md)\n"
    "  --sim             run against an in-process simulated arm (FakePiperArm over a socketpair)\n"
    "  --sim-cmd LINE    (with --sim) send a fault-injection command to the simulator first (repeatable)\n"
    "  --seconds N       monitor duration, 0.1..86400 s (default 5)\n"
    "  --speed PCT       speed percentage for home, 1..100 (default 20)\n"
    "  --gripper-max-mm M  gripper stroke limit in mm, 1..150 (default 70; 100 for the large gripper)\n"
    "  --no-gripper      never command the gripper\n"
    "  --yes             confirm a disable on a real interface\n";

std::atomic<bool> g_stop{false};
void on_signal(int) { g_stop.store(true); }

double deg(double rad) { return rad * 180.0 / M_PI; }

void print_limits(const char* what, const ArmLimits& l) {
  std::printf("%s:", what);
  for (int j = 0; j < kJointsPerArm; ++j) std::printf("  j%d [%.1f, %.1f] deg", j + 1, deg(l.lower[j]), deg(l.upper[j]));
  std::printf("  gripper [%.1f, %.1f] mm\n", l.lower[6] * 1e3, l.upper[6] * 1e3);
}

const char* mode_name(uint8_t m) { return piper::to_string(static_cast<piper::ControlMode>(m)); }
const char* status_name(uint8_t s) { return piper::to_string(static_cast<piper::ArmStatusCode>(s)); }

void print_status(const PiperArm& arm) {
  const ArmDiagnostics d = arm.diagnostics();
  std::printf("arm %s on %s\n", arm.name().c_str(), const_cast<PiperArm&>(arm).transport().name());
  std::printf("firmware: %s\n", d.firmware.empty() ? "(no 0x4AF reply)" : d.firmware.c_str());
  std::printf("reported limits (0x473):");
  for (int j = 0; j < kJointsPerArm; ++j) {
    if (d.reported[j].valid)
      std::printf("  j%d [%.1f, %.1f] deg v%.3f", j + 1, deg(d.reported[j].lower), deg(d.reported[j].upper),
                  d.reported[j].max_speed);
    else
      std::printf("  j%d (none)", j + 1);
  }
  std::printf("\n");
  print_limits("configured limits", arm.config().limits);
  print_limits("effective limits ", arm.limits());
  if (d.have_status)
    std::printf("0x2A1: control mode 0x%02X (%s), status 0x%02X (%s), move mode 0x%02X, teach 0x%02X, motion %s, "
                "error bits 0x%04X\n",
                d.status.control_mode, mode_name(d.status.control_mode), d.status.arm_status,
                status_name(d.status.arm_status), d.status.move_mode, d.status.teach_state,
                d.status.motion_status == 0 ? "reached" : "not reached", d.status.error_bits);
  else
    std::printf("0x2A1: (none)\n");
  std::printf("enable bits (0x261..0x266 bit6):");
  for (int j = 0; j < kJointsPerArm; ++j) std::printf(" j%d=%d", j + 1, d.joint_enabled[j] ? 1 : 0);
  std::printf("   gripper %s%s (0x2A8 status 0x%02X)\n", d.gripper_fitted ? "" : "not seen / ",
              d.gripper_enabled ? "enabled" : "disabled", d.gripper_status);
  std::printf("drivers:");
  for (int j = 0; j < kJointsPerArm; ++j)
    std::printf("  j%d %.1fV %.0f/%.0fC st 0x%02X", j + 1, d.driver_voltage[j], d.driver_temp[j], d.motor_temp[j],
                d.driver_status[j]);
  std::printf("\n");
  std::printf("fault: %s (detail 0x%X)%s\n", to_string(d.fault.cause), d.fault.detail, d.degraded ? "  [degraded]" : "");
  std::printf("counters: rx %llu, foreign 0x15x %llu, decode errors %llu, link events %llu, write failures %llu\n",
              static_cast<unsigned long long>(d.frames_received), static_cast<unsigned long long>(d.foreign_frames),
              static_cast<unsigned long long>(d.decode_errors), static_cast<unsigned long long>(d.link_events),
              static_cast<unsigned long long>(d.write_failures));
}

void print_rates(const ArmDiagnostics& a, const ArmDiagnostics& b) {
  const double dt = (b.taken_ns - a.taken_ns) / 1e9;
  if (dt <= 0) return;
  std::printf("rates (Hz):");
  static const uint32_t kIds[] = {0x2A1, 0x2A5, 0x2A6, 0x2A7, 0x2A8, 0x251, 0x256, 0x261, 0x266};
  for (uint32_t id : kIds) {
    const size_t k = id - 0x250;
    std::printf(" %03X=%.0f", id, static_cast<double>(b.per_id[k] - a.per_id[k]) / dt);
  }
  std::printf(" total=%.0f\n", static_cast<double>(b.frames_received - a.frames_received) / dt);
}

void print_feedback(const PiperArm& arm) {
  ArmState s;
  arm.read_state(s);
  const ArmDiagnostics d = arm.diagnostics();
  std::printf("q (deg):");
  for (int j = 0; j < kJointsPerArm; ++j) std::printf(" %8.3f", deg(s.q[j]));
  std::printf("  gripper %.2f mm  %s  mode 0x%02X status 0x%02X  enabled %s  fault %s\n", s.gripper_m * 1e3,
              s.valid ? "valid" : "no-feedback", d.status.control_mode, d.status.arm_status, s.enabled ? "all" : "no",
              to_string(s.fault.cause));
}

// The command line, parsed.
struct Args {
  std::string iface, command;
  bool sim = false, yes = false, no_gripper = false, also_disable = false;
  double seconds = 5.0, gripper_max_mm = 70.0;
  int speed = 20;
  std::vector<std::string> sim_cmds;
};

// Strict numbers (lewam/cli.h): the whole text, finite, in range, else exit 2 naming the range.
double parse_real(const std::string& flag, const char* v, double lo, double hi) {
  double out = 0;
  std::string err;
  if (!cli::parse_double(flag, v, lo, hi, out, err)) {
    std::fprintf(stderr, "lewam-piper: %s\n", err.c_str());
    std::exit(2);
  }
  return out;
}

long long parse_integer(const std::string& flag, const char* v, long long lo, long long hi) {
  long long out = 0;
  std::string err;
  if (!cli::parse_int(flag, v, lo, hi, out, err)) {
    std::fprintf(stderr, "lewam-piper: %s\n", err.c_str());
    std::exit(2);
  }
  return out;
}

// Fills `args`; an exit code when the program must end here (--help, a bad or missing argument).
std::optional<int> parse_args(int argc, char** argv, Args& args) {
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto need = [&](const char* what) -> const char* {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "lewam-piper: %s needs %s\n", a.c_str(), what);
        std::exit(2);
      }
      return argv[++i];
    };
    if (a == "--can") args.iface = need("an interface name");
    else if (a == "--sim") args.sim = true;
    else if (a == "--sim-cmd") args.sim_cmds.push_back(need("a command line"));
    else if (a == "--seconds") args.seconds = parse_real(a, need("a number"), 0.1, 86400.0);
    else if (a == "--speed") args.speed = static_cast<int>(parse_integer(a, need("a percentage"), 1, 100));
    else if (a == "--gripper-max-mm") args.gripper_max_mm = parse_real(a, need("mm"), 1.0, 150.0);
    else if (a == "--no-gripper") args.no_gripper = true;
    else if (a == "--yes") args.yes = true;
    else if (a == "--disable") args.also_disable = true;
    else if (a == "--help" || a == "-h") {
      std::fputs(kUsage, stdout);
      return 0;
    } else if (!a.empty() && a[0] != '-' && args.command.empty()) args.command = a;
    else {
      std::fprintf(stderr, "lewam-piper: unknown argument '%s'\n%s", a.c_str(), kUsage);
      return 2;
    }
  }
  static const char* const kCommands[] = {"status", "enable", "disable", "home", "rest", "monitor", "fk"};
  bool known = false;
  for (const char* c : kCommands) known = known || args.command == c;
  if (!known || (args.sim == !args.iface.empty())) {
    std::fprintf(stderr, "lewam-piper: give one of --can IF / --sim and one command\n%s", kUsage);
    return 2;
  }
  if (args.command == "disable" && !args.sim && !args.yes) {
    std::fprintf(stderr, "lewam-piper: disable cuts motor power and the arm DROPS. Support the arm, then add --yes.\n");
    return 2;
  }
  return std::nullopt;
}

// The arm's CAN link: a SocketCAN interface, or one end of a socketpair whose other end an in-process simulated arm
// serves.
struct Link {
  std::unique_ptr<CanTransport> transport;
  std::unique_ptr<SeqpacketTransport> sim_end;
  std::unique_ptr<FakePiperArm> fake;

  void close() {
    if (fake) {
      fake->stop();
      sim_end->shutdown();
    }
  }
};

Status open_link(const Args& args, Link& link) {
  if (!args.sim) {
    SocketCanOptions o;
    o.interface = args.iface;
    auto t = SocketCanTransport::open(o);
    if (!t) return Status::error(t.message());
    link.transport = std::move(t).value();
    return Status::ok();
  }
  auto pair = SeqpacketTransport::create_pair("sim");
  if (!pair) return Status::error(pair.message());
  link.transport = std::move(pair.value().first);
  link.sim_end = std::move(pair.value().second);
  FakePiperConfig fc;
  fc.name = "sim";
  fc.initial_q = {0.1, 0.4, -0.3, 0.0, 0.2, 0.0};
  link.fake = std::make_unique<FakePiperArm>(*link.sim_end, fc);
  link.fake->start();
  for (const auto& c : args.sim_cmds) std::printf("sim> %s -> %s\n", c.c_str(), link.fake->handle_command(c).c_str());
  return Status::ok();
}

PiperArmConfig arm_config(const Args& args) {
  PiperArmConfig cfg;
  cfg.name = args.sim ? "sim" : args.iface;
  cfg.limits.upper[kJointsPerArm] = args.gripper_max_mm * 1e-3;
  if (args.no_gripper) cfg.gripper = GripperPolicy::absent;
  return cfg;
}

// Prints the failure; the exit code of a failed command.
int failed(const Status& s) {
  std::fprintf(stderr, "lewam-piper: %s\n", s.message().c_str());
  return 1;
}

void print_pose(const ArmState& st) {
  geometry::JointVector q;
  for (int j = 0; j < kJointsPerArm; ++j) q[j] = st.q[static_cast<size_t>(j)];
  const Eigen::Isometry3d t = geometry::piper_fk(q);
  const double tool = geometry::GeometryConfig{}.tool_length;
  const Eigen::Vector3d tip = t.translation() + tool * t.linear().col(2);
  const Eigen::Vector3d rpy = geometry::rpy(t.linear());
  std::printf("q (deg):");
  for (int j = 0; j < kJointsPerArm; ++j) std::printf(" %8.3f", deg(q[j]));
  std::printf("\nflange  xyz %.4f %.4f %.4f m  rpy %.2f %.2f %.2f deg (base frame)\n", t.translation().x(),
              t.translation().y(), t.translation().z(), deg(rpy.x()), deg(rpy.y()), deg(rpy.z()));
  std::printf("tip     xyz %.4f %.4f %.4f m  (flange + %.3f m along its z axis)\n", tip.x(), tip.y(), tip.z(), tool);
}

int run_fk(PiperArm& arm) {
  int rc = 0;
  if (Status s = arm.connect(); !s) {
    rc = failed(s);
  } else {
    ArmState st;
    arm.read_state(st);
    if (!st.valid) rc = failed(Status::error("fk: no joint feedback"));
    else print_pose(st);
  }
  (void)arm.shutdown(StopMode::hold);
  return rc;
}

// status: one snapshot after half a second; monitor: feedback and rates once a second for --seconds.
int run_status_or_monitor(PiperArm& arm, const Args& args) {
  int rc = 0;
  if (Status s = arm.connect(); !s) rc = failed(s);
  if (args.command == "status") {
    const ArmDiagnostics a = arm.diagnostics();
    std::this_thread::sleep_for(std::chrono::milliseconds(500));
    print_status(arm);
    print_rates(a, arm.diagnostics());
  } else {
    const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(args.seconds);
    while (std::chrono::steady_clock::now() < end && !g_stop.load()) {
      const ArmDiagnostics a = arm.diagnostics();
      std::this_thread::sleep_for(std::chrono::seconds(1));
      print_feedback(arm);
      print_rates(a, arm.diagnostics());
    }
  }
  (void)arm.shutdown(StopMode::hold);
  return rc;
}

int run_enable(PiperArm& arm) {
  const Status s = arm.enable();
  const int rc = s ? 0 : failed(s);
  print_status(arm);
  std::printf("%s\n", s ? "enabled; the arm stays powered and holds (exit leaves it enabled)" : "enable failed");
  return rc;
}

int run_disable(PiperArm& arm) {
  Status s = arm.connect();
  if (s) s = arm.disable();
  const int rc = s ? 0 : failed(s);
  if (s) std::printf("disabled (all six 0x26x enable bits clear)\n");
  (void)arm.shutdown(StopMode::hold);
  return rc;
}

int run_home_or_rest(PiperArm& arm, const Args& args, const PiperArmConfig& cfg) {
  int rc = 0;
  if (Status s = arm.start(); !s) {
    rc = failed(s);
  } else if (args.command == "home") {
    s = arm.move_to(cfg.home_pose, static_cast<uint8_t>(args.speed), cfg.rest_timeout_ns);
    if (!s) rc = failed(s);
    else std::printf("at home pose; holding\n");
    (void)arm.shutdown(StopMode::hold);
  } else {
    s = arm.shutdown(args.also_disable ? StopMode::rest_disable : StopMode::rest);
    if (!s) rc = failed(s);
    else std::printf("at rest pose; gripper off; %s\n", args.also_disable ? "disabled" : "holding (powered)");
  }
  print_feedback(arm);
  return rc;
}

int run_command(PiperArm& arm, const Args& args, const PiperArmConfig& cfg) {
  const std::string& c = args.command;
  if (c == "fk") return run_fk(arm);
  if (c == "status" || c == "monitor") return run_status_or_monitor(arm, args);
  if (c == "enable") return run_enable(arm);
  if (c == "disable") return run_disable(arm);
  return run_home_or_rest(arm, args, cfg);
}

}  // namespace

int main(int argc, char** argv) {
  Args args;
  if (const std::optional<int> rc = parse_args(argc, argv, args)) return *rc;
  ::signal(SIGINT, on_signal);
  ::signal(SIGTERM, on_signal);

  Link link;
  if (const Status s = open_link(args, link); !s) return failed(s);
  const PiperArmConfig cfg = arm_config(args);
  auto arm = std::make_unique<PiperArm>(*link.transport, cfg);
  const int rc = run_command(*arm, args, cfg);
  arm.reset();
  link.close();
  return rc;
}
