// FakePiperArm: a simulated AgileX Piper arm controller that speaks the real CAN protocol (piper_codec.h) over any
// CanTransport. Library `lewam_fake_piper`; executable `lewam-fake-piper` (hal/sim/src/fake_piper_main.cpp).
//
// The executable (one arm per process; spawn helper: fake_piper_process.h):
//   lewam-fake-piper (--fd N | --socket PATH) [--name left|right] [--enable-delay-ms T] [--enable-one-by-one]
//                    [--never-enable] [--speed RAD_S] [--limit J:MIN_DEG:MAX_DEG]... [--initial-q a,b,c,d,e,f]
//                    [--gripper-max-m M] [--firmware STR] [--seed N] [--accept-timeout-ms T]
//   --fd N: an inherited connected SOCK_SEQPACKET fd (socketpair end). --socket PATH: listen there, serve the first
//   connection (SeqpacketTransport::connect retries until it is up). The arm runs threaded (real time).
//   stdin: the text commands below, one per line; stdout: exactly one answer line per command, flushed; nothing
//   else is ever printed on stdout (diagnostics go to stderr). Exit status 0 on `quit`, stdin EOF, or peer close;
//   2 on bad options, 1 on set-up failure.
//
// Two ways to run it:
//   * threaded:  start() spawns a thread that receives commands and emits feedback on CLOCK_MONOTONIC; stop() joins.
//   * stepped:   step(now_ns) (no thread) processes every frame already waiting on the transport (receive(0)),
//                advances the physics to now_ns and emits the feedback that is due. Deterministic for tests with a
//                MemoryTransport. Do not mix with start().
// All public methods are thread-safe (one internal mutex); injection methods may be called while the thread runs.
//
// Model (docs/piper-protocol.md §3, §4, §6):
//   * Power-on: control mode standby, all joints disabled, status normal, q = initial_q, gripper disabled.
//   * 0x471 motor 7 / 0xFF enable: after enable_delay_ns all six joints report bit6 in 0x261..0x266 (with
//     enable_one_by_one, joint k (1..6) enables at t + enable_delay_ns * k / 6). Motor 1..6 enables one joint.
//     never_enable ignores enable requests. 0x471 disable cuts power at once (the joint "falls", see below).
//   * 0x151: stores control mode, move mode (echoed in 0x2A1 bytes 0 and 2), speed %, MIT flag.
//   * 0x155..0x157: new target pair. Acted on only when enabled (all six), control mode CAN, move mode J, no e-stop.
//     A target outside the configured joint limits makes 0x2A1 status 0x04 (target over limit) and the arm holds
//     (ignores that set) until a set inside the limits arrives. Joints move toward targets at
//     min(max_joint_speed_rad_s, limit max speed) x speed_pct / 100 (each joint independently). 0x2A1 byte4 = 0x00
//     once every joint is within 1e-4 rad of its target.
//   * 0x159: byte6 bit0 enables the gripper (0x2A8 bit6); when enabled it moves toward the stroke target (clamped to
//     [0, gripper_max_m]) at gripper_speed_m_s. byte7 0xAE while disabled sets the current stroke as zero (homed bit).
//   * 0x150 0x01: e-stop = damping: status 0x01, targets ignored, J2/J3 sink toward 0 at estop_sink_rad_s.
//     0x150 0x02: reset = power cut: all disabled, control mode standby, status normal, injected faults kept.
//   * Joints that lose power (reset, 0x471 disable) fall toward 0 (the rest pose) at fall_speed_rad_s. At power-on
//     they rest at initial_q (no falling). A joint with injected enable loss holds its position.
//   * Feedback: every high_period_ns (default 5 ms, 200 Hz): 0x2A1, 0x2A5, 0x2A6, 0x2A7, 0x2A8, 0x251..0x256;
//     every low_period_ns (default 25 ms, 40 Hz): 0x261..0x266. (End pose 0x2A2-0x2A4 is not emitted.)
//   * 0x472 joint j kind 1 -> 0x473 (config limits, 0.1 deg; degenerate limits are sent as configured);
//     kind 2 -> 0x47C. 0x4AF query -> the firmware text "S-V..." in 8-byte 0x4AF chunks (NUL padded).
//
// Fault injection (methods below; the same as text commands, see handle_command):
//   silence all / silence ID     stop emitting all feedback / one ID (commands are still processed)
//   leader on                    emits only 0x151 (01 01 00 AD ..), 0x155..0x157 (its own pose), 0x159 at the high
//                                rate; no feedback; ignores all commands (a foreign commander on the bus)
//   status B / error_bits W      0x2A1 byte1 forced to B; bytes 6-7 forced to W (until clear)
//   enable_loss N                joint N's enable bit (0x26N bit6) drops; it holds position. A new 0x471 enable for
//                                that joint (or all) restores it. N = 0 restores all.
//   bus_off                      sends a bus-off error frame to the peer, then goes silent (no feedback) until clear
//   error_passive / error_active sends a controller error-passive / back-to-active error frame
//   ack_error / rx_overflow      sends an ACK-error / RX-overflow error frame
//   send_fail N [errno]          the PEER's next N sends fail (errno: enobufs (default) | enetdown | eagain)
//   send_fail_ms T [errno]       the PEER's sends fail for T ms.   Both use a control record (sim_link.h) that
//                                SeqpacketTransport and MemoryTransport apply on the receiving side.
//   drop ID P                    each frame of that ID is dropped with probability P (0..1; seeded RNG)
//   torn on|off|P                each cycle 0x2A5 is sent but 0x2A6 and 0x2A7 are skipped with probability P (on=1)
//   out_of_range on|off          J1 feedback reads 4000 deg (beyond the SDK's 3000 deg corrupt filter) and the
//                                gripper 200 mm (beyond 150 mm)
//   never_enable on|off, enable_delay_ms T   as the config options
//   clear                        removes every injected fault (silence, leader, status, bits, enable loss, bus-off,
//                                drops, torn, out of range); never_enable/enable_delay are config and stay
#pragma once

#include <array>
#include <atomic>
#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <string_view>
#include <thread>

#include "lewam/hal/can_transport.h"
#include "lewam/hal/piper_codec.h"

namespace lewam::hal {

struct FakeJointLimit {
  double min_rad = 0.0, max_rad = 0.0;
  double max_speed_rad_s = 3.0;     // reported in 0x473 (0.001 rad/s) and caps the simulated speed
  double max_accel_rad_s2 = 5.0;    // reported in 0x47C
};

struct FakePiperConfig {
  std::string name = "left";
  std::string firmware = "S-V1.8-2";
  // Default limits: the SDK column of docs/piper-protocol.md §5.
  std::array<FakeJointLimit, 6> limits{{{-2.6179938779914944, 2.6179938779914944},
                                        {0.0, 3.141592653589793},
                                        {-2.9670597283903604, 0.0},
                                        {-1.7453292519943295, 1.7453292519943295},
                                        {-1.2217304763960306, 1.2217304763960306},
                                        {-2.0943951023931953, 2.0943951023931953}}};
  std::array<double, 6> initial_q{};      // rad
  double initial_gripper_m = 0.0;
  double gripper_max_m = 0.070;
  double gripper_speed_m_s = 0.10;
  bool gripper_homed = true;
  double max_joint_speed_rad_s = 3.0;     // x speed_pct / 100
  double fall_speed_rad_s = 1.0;          // joints after a power cut, toward 0
  double estop_sink_rad_s = 0.05;         // damping: J2, J3 toward 0
  int64_t enable_delay_ns = 0;
  bool enable_one_by_one = false;
  bool never_enable = false;
  int64_t high_period_ns = 5'000'000;     // 200 Hz
  int64_t low_period_ns = 25'000'000;     // 40 Hz
  uint64_t seed = 1;                      // drop / torn RNG
};

// Observable state for tests (copied under the lock).
struct FakePiperSnapshot {
  piper::ControlMode control_mode = piper::ControlMode::standby;
  piper::MoveMode move_mode = piper::MoveMode::p;
  uint8_t speed_pct = 0;
  piper::MitMode mit = piper::MitMode::position_velocity;
  uint8_t enabled_mask = 0;         // bit k-1 = joint k enabled (what 0x26k reports, incl. enable loss)
  bool gripper_enabled = false;
  bool estop = false;
  bool leader = false;
  bool bus_off = false;
  uint8_t status_byte = 0;          // what 0x2A1 byte1 currently reports
  uint16_t error_bits = 0;          // what 0x2A1 bytes 6-7 report
  std::array<double, 6> q{};        // simulated joint angles, rad
  std::array<double, 6> target{};   // active target, rad
  std::array<double, 6> last_cmd{}; // last 0x155..0x157 values received (even if not acted on), rad
  double gripper_m = 0.0, gripper_target_m = 0.0, gripper_effort_nm = 0.0;
  uint64_t rx_joint_frames = 0;     // 0x155..0x157 received
  uint64_t rx_target_sets = 0;      // 0x157 received (one complete set, sent last by the driver)
  uint64_t rx_motion1 = 0, rx_motion2 = 0, rx_gripper = 0, rx_enable = 0, rx_limit_query = 0, rx_firmware = 0;
  uint64_t rx_other = 0;            // anything else (incl. undecodable)
  uint64_t tx_frames = 0, tx_failures = 0;
  int64_t now_ns = 0;               // the simulation's clock
};

class FakePiperArm {
 public:
  // The transport must outlive the arm.
  FakePiperArm(CanTransport& transport, FakePiperConfig config);
  ~FakePiperArm();  // stop()
  FakePiperArm(const FakePiperArm&) = delete;
  FakePiperArm& operator=(const FakePiperArm&) = delete;

  void start();  // spawn the simulation thread (no-op if running)
  void stop();   // join it (does not shut the transport down)
  // Stepped mode: process pending frames, advance to now_ns (monotonic, ns), emit due feedback.
  void step(int64_t now_ns);
  // True once the peer closed the link (RecvKind::closed / kEvLinkDown seen); the thread then exits on its own.
  bool peer_closed() const noexcept { return peer_closed_.load(std::memory_order_acquire); }

  // ---- fault injection (see the table above) ----
  void silence_all(bool on);
  void silence_id(uint32_t id, bool on);
  void set_leader(bool on);
  void set_status_override(int status_byte);   // -1 = no override
  void set_error_bits_override(int bits);      // -1 = no override
  void lose_enable(int joint);                 // 1..6; 0 restores all
  void inject_bus_off();
  void inject_error_passive();
  void inject_error_active();
  void inject_ack_error();
  void inject_rx_overflow();
  // Make the peer's sends fail: count > 0 -> the next count sends; duration_ns > 0 -> for that long. status is
  // no_buffer_space, link_down or would_block.
  void inject_peer_send_failures(SendStatus status, uint32_t count, int64_t duration_ns);
  void set_drop(uint32_t id, double probability);
  void set_torn(double probability);
  void set_out_of_range(bool on);
  void set_never_enable(bool on);
  void set_enable_delay_ns(int64_t ns);
  void clear_faults();

  FakePiperSnapshot snapshot() const;
  // The snapshot as one line of key=value pairs (what the `snapshot` text command prints after "ok "), keys in order:
  //   name control_mode(0xHH) move_mode speed_pct mit enabled(0xHH, bit k-1 = joint k) gripper_enabled(0|1) estop
  //   leader bus_off status(0xHH, what 0x2A1 byte1 reports) error_bits(0xHHHH) q=a,b,c,d,e,f target=... last_cmd=...
  //   (rad, 6 decimals) gripper gripper_target (m) rx_joint rx_sets rx_150 rx_151 rx_159 rx_471 rx_472 rx_4af
  //   rx_other tx tx_fail (counters). Example: "name=left control_mode=0x01 move_mode=0x01 speed_pct=30 ...".
  std::string snapshot_line() const;

  // Text command protocol (lewam-fake-piper stdin; also usable in-process). One command per line, tokens separated
  // by blanks, numbers decimal or 0x-hex. Returns exactly one line without '\n':
  //   "ok"                      command applied
  //   "ok k=v k=v ..."          for `snapshot`
  //   "error: <why>"            unknown command / bad argument (nothing changed)
  // Commands: silence all | silence ID | unsilence | leader on|off | status B | error_bits W | enable_loss N |
  //   bus_off | error_passive | error_active | ack_error | rx_overflow | send_fail N [enobufs|enetdown|eagain] |
  //   send_fail_ms T [errno] | drop ID P | torn on|off|P | out_of_range on|off | never_enable on|off |
  //   enable_delay_ms T | clear | snapshot | quit
  // `quit` returns "ok" and sets *quit (if given); the executable then exits. Blank lines and lines starting with
  // '#' return "ok".
  std::string handle_command(std::string_view line, bool* quit = nullptr);

 private:
  struct State;
  struct FrameHandler;  // handle_locked's per-command steps (fake_piper.cpp)
  struct TextCommand;   // handle_command's commands (fake_piper.cpp)
  void run();
  // step(): receive_locked, advance_locked, then the feedback that is due.
  void step_locked(int64_t now_ns);
  void receive_locked(int64_t now_ns);
  void advance_locked(int64_t now_ns);
  void emit_leader_locked();
  void emit_high_rate_locked();
  void emit_low_rate_locked();
  void handle_locked(const CanFrame& f, int64_t now_ns);
  void emit(const CanFrame& f);

  CanTransport& transport_;
  mutable std::mutex mu_;
  std::unique_ptr<State> st_;
  std::thread thread_;
  std::atomic<bool> running_{false};
  std::atomic<bool> peer_closed_{false};
};

}  // namespace lewam::hal
