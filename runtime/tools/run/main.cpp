// lewam-run: the program that runs on the robot. Cameras → policy (asynchronous chunks) → 30 Hz control loop →
// safety layer → two Piper arms, with watchdogs, telemetry and a clean stop on SIGINT/SIGTERM.
// With no arguments: a 10 s rollout of the demo weights on two simulated arms with synthetic cameras.
#include <pthread.h>
#include <sched.h>
#include <signal.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cctype>
#include <climits>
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
#include "lewam/control/bringup_policy.h"
#include "lewam/control/camera.h"
#include "lewam/control/fake_arm_system.h"
#include "lewam/control/timing_plot.h"
#include "lewam/control/recorder.h"
#include "lewam/control/rollout.h"
#include "lewam/control/schedule.h"
#include "lewam/geometry/geometry_config.h"
#include "lewam/format/weight_file.h"
#include "lewam/policy.h"
#include "lewam/kernels/kernels.h"
#include "lewam/hal/sim_dual_arm.h"
#include "lewam/regular_file.h"
#include "synthetic_weights.h"

using namespace lewam;
using namespace lewam::control;

namespace {

std::atomic<bool> g_stop{false};
std::atomic<int64_t> g_stop_ns{0};
std::atomic<int> g_signal{0};
static_assert(std::atomic<bool>::is_always_lock_free && std::atomic<int64_t>::is_always_lock_free);

extern "C" void on_signal(int sig) {
  // Async-signal-safe: lock-free atomic stores and clock_gettime only.
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  if (!g_stop.load(std::memory_order_relaxed)) {
    g_stop_ns.store(static_cast<int64_t>(ts.tv_sec) * 1'000'000'000 + ts.tv_nsec, std::memory_order_relaxed);
  }
  g_signal.store(sig, std::memory_order_relaxed);
  g_stop.store(true, std::memory_order_release);
}

const char* kUsage = R"(usage: lewam-run [options]

Runs the LeWAM policy on two AgileX Piper arms at 30 Hz: cameras -> policy (action chunks, --schedule) ->
control loop -> safety layer (limits, per-tick step limit, NaN/Inf rejection, geometry) -> arms. Without arguments it runs a
10 s rollout of the demo weights on two simulated arms (separate lewam-fake-piper processes) with synthetic
cameras and prints the summary. SIGINT, SIGTERM, SIGHUP and SIGQUIT stop the rollout cleanly (the arms hold, then
--stop-mode runs). Every number must be whole (no trailing text), decimal, finite and in range, else exit 2 naming
the range. Options take "--opt VALUE" or "--opt=VALUE", each at most once; an empty value is refused.

Model
  --weights FILE         .lwm weight file (default: $LEWAM_WEIGHTS, else <exe_dir>/../share/lewam/demo.lwm, the
                         demo's random weights). With --robot can the file must be named (--weights or
                         $LEWAM_WEIGHTS) and must not be one made by lewam-export --synthetic
  --allow-synthetic-weights
                         with --robot can: accept the demo fallback or a synthetic (random) weight file
  --policy model|bringup model (default) or the model-free bring-up policy (delta 0: hold the observed pose;
                         --bringup-amplitude RAD makes the joints sway around it)
  --bringup-amplitude R  sway amplitude of the bring-up policy, rad (default 0)
  --task ID|NAME         task id (0..num_tasks-1 of the file; default 0), or its name for a file exported
                         with lewam-export --tasks
  --backend B            what runs the model: cpu, gles or auto (default: GLES on a hardware GPU, else CPU; printed)
  --threads N            policy worker threads incl. the inference thread (default: all CPUs)
  --inference-cpu N      pin policy worker i to CPU N+i (default: not pinned)
  --seed N               seed of the policy's noise generator (default 42)

Robot
  --robot sim|sim_thread|can|fake
                         sim (default): two simulated Pipers in child processes over socketpairs;
                         sim_thread: the same in this process; can: SocketCAN (the robot);
                         fake: an in-process kinematic stand-in (no protocol)
  --can-left IF          left arm's CAN interface (default can_left)
  --can-right IF         right arm's CAN interface (default can_right)
  --sim-initial-q Q      simulated arms' start pose, six comma-separated rad (default 0,0.5,-0.5,0,0,0)
  --stop-mode M          hold (default) | rest | rest_disable: what the stop sequence does after the loop holds.
                         Arm faults and stale feedback always stop with hold.
  --gripper-scale X      gripper action units -> metres of stroke (default 1.0: the action is metres)
  --max-step-scale X     multiply the arms' per-tick step limit (<= 1 tightens; default 1)
  --safety FILE.json     safety geometry: workspace boxes, table height, arm-to-arm clearance, link radii, base
                         poses, max consecutive rejections (docs/hal.md §7.2; default: the AgileX
                         dual-Piper platform). Every target is checked after the joint clamps; a violating one is
                         not sent (the arm holds) and too many in a row stop the rollout (hold).
  --workspace XMIN,XMAX,YMIN,YMAX,ZMIN,ZMAX
                         override both arms' workspace box (m, each arm's base frame; applied after --safety)

Cameras (head, left wrist, right wrist)
  --cameras synthetic    moving test patterns (default)
  --cameras D1 D2 D3     three sources: V4L2 devices (/dev/videoN or N), video files or image folders
  --head S, --left S, --right S   one source each (same forms)
  --camera-size WxH      frame size every source must deliver (default 320x240, 4:3)
  --camera-fps F         requested / replay rate (default 30)

Timing and watchdogs
  --duration S           planned rollout length, s (default 10; 0 = until the cap or a stop; at most the cap's range)
  --rollout-cap S        hard cap, s (default 180; 1..180 with --robot can, where it cannot be raised; up to 3600
                         with simulated arms): ends the rollout with the stop sequence
  --execute-steps N      actions executed per chunk (default: the file's, 24 of 32; auto may use all 32, see
                         --schedule)
  --lead-margin MS       request the next chunk when the current one runs out within p90 latency + MS (default 50)
  --inference-timeout S  queue empty this long -> stop (default 1.0; the arms hold meanwhile)
  --schedule M           when inference runs: async (ahead of the chunk's end, delay-compensated), sync (after the
                         chunk's actions: hold, settle, infer, execute the new chunk from its arrival) or auto
                         (default: async while the p90 latency <= (E*P - P - lead margin)/2; past that, unless
                         --execute-steps was given, async executing each chunk to its horizon H while that moves the
                         arms more than sync would (p90 <= 668 ms for E = 24, H = 32); else sync; back below 0.8 x
                         each threshold). A sync wait longer than max(--inference-timeout, 2 x p90) stops the rollout
  --settle-speed R       sync: the arms count as settled when every joint moves slower than R rad/s (default 0.05)
  --settle-max S         sync: ask for the next chunk after S s of holding even if not settled (default 0.3)
  --rtc on|off           Real-Time Chunking: guide each new chunk toward the actions already committed (the rest
                         of the executing chunk; in sync, the held pose) (default on)
  --rtc-max-guidance X   cap of the RTC guidance weight (default 10; 0 = guidance without effect)
  --first-chunk-timeout S  no first chunk within S -> stop (default 30)
  --feedback-stale MS    arm feedback older than MS -> hold + stop (default 150; the HAL faults at 200)
  --camera-stale MS      newest frame of a camera older than MS -> no new inference (default 300)
  --rt-priority N        SCHED_FIFO priority of the control thread (default 80; 0 = SCHED_OTHER)
  --cpu N                pin the control thread to CPU N (default: not pinned)
  --hal-priority N       SCHED_FIFO priority inherited by the HAL's receive threads (and, for --robot sim, the
                         simulator processes), set while the arms are created (default: --rt-priority - 10;
                         0 = SCHED_OTHER). Starved feedback threads look like stale feedback to the watchdog.
  --no-mlock             do not mlockall()

World-model monitor (docs/deployment.md §World-model monitor)
  --monitor M            off, log, hold or stop (default: log when the weight file has the world-model head, else
                         off). After each chunk the future head predicts the frame the next inference will encode;
                         that inference's encoder output scores it (surprise: mean over patches of the mean absolute
                         feature difference). log: scores in chunks.csv, summary, timing.png and the recorder, and
                         over-threshold chunks are events; hold: also the arms hold (latched) at the first score over
                         the threshold; stop: also the rollout stops with the stop sequence (exit status 3).
                         log/hold/stop with a file without the head is an error
  --monitor-threshold T  FILE (lewam-replay --calibrate; refused with another weight file) or a number >= 0;
                         hold and stop need one
  --monitor-every N      the future pass after every N-th chunk (default 1)
  --monitor-candidates N sync: offsets predicted around the expected one while the arms execute (1..5, default 3;
                         the score takes the nearest to the frame actually encoded)

Output
  --telemetry DIR        write ticks.csv, chunks.csv, events.csv, summary.txt, timing.png to DIR
  --record DIR           flight recorder: every inference (frames, state, task, noise, guidance, chunk) as
                         DIR/req-NNNNNN.lwr + DIR/manifest.json, and the telemetry files in DIR unless
                         --telemetry names another folder; replay with lewam-replay DIR (--policy model only).
                         DIR must be new or empty
  --record-overwrite     --record into a folder that holds an earlier recording: remove its records and manifest
  --print-sim-state      (simulated arms) print both simulators' state right after the stop and 100 ms later
  --quiet                only the summary
  --help                 this text

Exit status: 0 = the rollout ended by duration, cap or operator stop; 3 = a watchdog stopped it;
4 = ended as for 0, but a telemetry file could not be written (named with errno);
1 = a start-up error (the message names the part); 2 = bad arguments.
)";


struct Args {
  std::string weights, policy = "model", robot = "sim", can_left = "can_left", can_right = "can_right";
  std::string record;  // --record DIR
  std::string task_arg;  // --task NAME (empty: the numeric --task)
  std::string telemetry, stop_mode = "hold", sim_initial_q = "0,0.5,-0.5,0,0,0";
  std::array<double, 6> initial_q{0, 0.5, -0.5, 0, 0, 0};  // sim_initial_q, parsed
  std::array<std::string, 3> cams{"synthetic", "synthetic", "synthetic"};
  int width = 320, height = 240, task = 0, threads = 0, inference_cpu = -1, execute_steps = 0, rt_priority = 80, cpu = -1, hal_priority = -1;
  double fps = 30, duration = 10, cap = 180, lead_ms = 50, inference_timeout = 1.0, first_chunk_timeout = 30;
  double feedback_ms = 150, camera_ms = 300, gripper_scale = 1.0, max_step_scale = 1.0, amplitude = 0.0;
  uint64_t seed = 42;
  std::string schedule = "auto", rtc = "on";
  model::BackendKind backend = model::BackendKind::automatic;
  double settle_speed = 0.05, settle_max = 0.3, rtc_max_guidance = ChunkGuidance::kDefaultMaxGuidanceWeight;
  bool mlock = true, quiet = false, print_sim = false, record_overwrite = false, allow_synthetic = false;
  std::string safety_file;                       // --safety (empty: platform defaults)
  std::optional<geometry::Box> workspace;        // --workspace
  std::string monitor;                           // --monitor (empty: log with a world model, else off)
  std::string monitor_threshold;                 // --monitor-threshold FILE|X (empty: none)
  int monitor_every = 1;
  int monitor_candidates = 3;
};

std::string exe_dir() {
  char buf[4096];
  const ssize_t n = readlink("/proc/self/exe", buf, sizeof(buf) - 1);
  if (n <= 0) return ".";
  buf[n] = 0;
  std::string p(buf);
  const size_t s = p.rfind('/');
  return s == std::string::npos ? "." : p.substr(0, s);
}

[[noreturn]] void bad(const std::string& msg) {
  std::fprintf(stderr, "lewam-run: %s (see --help)\n", msg.c_str());
  std::exit(2);
}

// The 3-minute rollout cap: with real arms (--robot can) --rollout-cap and --duration accept [1, 180] s and nothing
// else, so no command line can switch the cap off or raise it. Simulated arms (sim, sim_thread, fake) drive no
// hardware and accept up to an hour, for soak runs (docs/deployment.md §Watchdogs).
constexpr double kMaxRolloutCapS = 180.0;
constexpr double kMaxSimRolloutCapS = 3600.0;

// The typed readers of one option's value (lewam/cli.h: whole, decimal, finite, in range; a usage error otherwise).
struct Values {
  cli::ArgParser& p;
  double real(double lo, double hi) {
    double out = 0;
    std::string err;
    if (!cli::parse_double(p.name(), p.value(), lo, hi, out, err)) bad(err);
    return out;
  }
  long long integer(long long lo, long long hi) {
    long long out = 0;
    std::string err;
    if (!cli::parse_int(p.name(), p.value(), lo, hi, out, err)) bad(err);
    return out;
  }
};

// Model, robot and camera options; false when the option is none of them.
bool parse_model_robot(cli::ArgParser& p, Values& v, Args& a) {
  if (p.is("--weights")) a.weights = p.value();
  else if (p.is("--allow-synthetic-weights")) p.flag(), a.allow_synthetic = true;
  else if (p.is("--policy")) a.policy = p.value();
  else if (p.is("--bringup-amplitude")) a.amplitude = v.real(0.0, 1.0);
  else if (p.is("--task")) {  // a name (starts with a letter or '_'): resolved against the file once it is loaded
    const std::string t = p.value();
    long long id = 0;
    std::string err;
    if (std::isalpha(static_cast<unsigned char>(t[0])) || t[0] == '_') a.task_arg = t;
    else if (!cli::parse_int(p.name(), t, 0, 65535, id, err)) bad(err);
    else a.task = static_cast<int>(id);  // the file's range is checked at start
  }
  else if (p.is("--backend")) {
    const std::string b = p.value();
    if (!model::backend_kind_from_name(b, a.backend)) bad("--backend: expected cpu, gles or auto, got '" + b + "'");
  }
  else if (p.is("--threads")) a.threads = static_cast<int>(v.integer(1, 16));  // model::kMaxThreads
  else if (p.is("--inference-cpu")) a.inference_cpu = static_cast<int>(v.integer(0, CPU_SETSIZE - 1));
  else if (p.is("--seed")) a.seed = static_cast<uint64_t>(v.integer(0, INT64_MAX));
  else if (p.is("--robot")) a.robot = p.value();
  else if (p.is("--can-left")) a.can_left = p.value();
  else if (p.is("--can-right")) a.can_right = p.value();
  else if (p.is("--sim-initial-q")) {
    a.sim_initial_q = p.value();
    std::string err;  // finite, inside one turn; the simulator clamps to its joint limits
    if (!cli::parse_doubles("--sim-initial-q", a.sim_initial_q, a.initial_q.data(), 6, -6.3, 6.3, err)) bad(err);
  }
  else if (p.is("--stop-mode")) a.stop_mode = p.value();
  else if (p.is("--gripper-scale")) a.gripper_scale = v.real(1e-3, 1000.0);
  else if (p.is("--max-step-scale")) a.max_step_scale = v.real(0.01, 1.0);
  else if (p.is("--cameras")) {
    const std::string first = p.value();
    if (first == "synthetic") {
      a.cams = {"synthetic", "synthetic", "synthetic"};
    } else {
      const char* need = "--cameras needs 'synthetic' or three sources (head left right)";
      a.cams[0] = first;
      a.cams[1] = p.extra(need);
      a.cams[2] = p.extra(need);
    }
  }
  else if (p.is("--head")) a.cams[0] = p.value();
  else if (p.is("--left")) a.cams[1] = p.value();
  else if (p.is("--right")) a.cams[2] = p.value();
  else if (p.is("--camera-size")) {
    std::string err;
    if (!cli::parse_size("--camera-size", p.value(), 16, 4096, 12, 4096, a.width, a.height, err)) bad(err);
  }
  else if (p.is("--camera-fps")) a.fps = v.real(1.0, 240.0);
  else if (p.is("--safety")) a.safety_file = p.value();
  else if (p.is("--workspace")) {
    auto b = geometry::parse_workspace("--workspace", p.value());
    if (!b) bad(b.message());
    a.workspace = *b;
  }
  else return false;
  return true;
}

// Timing, watchdog and output options; false when the option is none of them.
bool parse_timing_output(cli::ArgParser& p, Values& v, Args& a) {
  if (p.is("--duration")) a.duration = v.real(0.0, kMaxSimRolloutCapS);  // 0 = until the cap; see kMaxRolloutCapS
  else if (p.is("--rollout-cap")) a.cap = v.real(1.0, kMaxSimRolloutCapS);
  else if (p.is("--execute-steps")) a.execute_steps = static_cast<int>(v.integer(1, 4096));
  else if (p.is("--lead-margin")) a.lead_ms = v.real(0.0, 10000.0);
  else if (p.is("--inference-timeout")) a.inference_timeout = v.real(0.01, 60.0);
  else if (p.is("--first-chunk-timeout")) a.first_chunk_timeout = v.real(0.1, 600.0);
  else if (p.is("--feedback-stale")) a.feedback_ms = v.real(1.0, 1000.0);
  else if (p.is("--camera-stale")) a.camera_ms = v.real(1.0, 60000.0);
  else if (p.is("--rt-priority")) a.rt_priority = static_cast<int>(v.integer(0, 99));
  else if (p.is("--hal-priority")) a.hal_priority = static_cast<int>(v.integer(0, 99));
  else if (p.is("--cpu")) a.cpu = static_cast<int>(v.integer(0, CPU_SETSIZE - 1));
  else if (p.is("--schedule")) a.schedule = p.value();
  else if (p.is("--settle-speed")) a.settle_speed = v.real(1e-6, 10.0);
  else if (p.is("--settle-max")) a.settle_max = v.real(0.0, 60.0);
  else if (p.is("--rtc")) a.rtc = p.value();
  else if (p.is("--rtc-max-guidance")) a.rtc_max_guidance = v.real(0.0, 1000.0);
  else if (p.is("--no-mlock")) p.flag(), a.mlock = false;
  else if (p.is("--telemetry")) a.telemetry = p.value();
  else if (p.is("--record")) a.record = p.value();
  else if (p.is("--record-overwrite")) p.flag(), a.record_overwrite = true;
  else if (p.is("--quiet")) p.flag(), a.quiet = true;
  else if (p.is("--print-sim-state")) p.flag(), a.print_sim = true;
  else if (p.is("--monitor")) a.monitor = p.value();
  else if (p.is("--monitor-threshold")) a.monitor_threshold = p.value();
  else if (p.is("--monitor-every")) a.monitor_every = static_cast<int>(v.integer(1, 1000));
  else if (p.is("--monitor-candidates")) a.monitor_candidates = static_cast<int>(v.integer(1, control::kMaxMonitorCandidates));
  else return false;
  return true;
}

Args parse(int argc, char** argv) {
  Args a;
  cli::ArgParser p(argc, argv, bad);
  Values v{p};
  while (p.next()) {
    if (p.is("--help") || p.is("-h")) {
      std::fputs(kUsage, stdout);
      std::exit(0);
    }
    if (!parse_model_robot(p, v, a) && !parse_timing_output(p, v, a)) p.unknown();
  }
  if (a.policy != "model" && a.policy != "bringup") bad("--policy: expected model or bringup");
  if (!a.record.empty() && a.policy != "model") bad("--record: needs --policy model (a replay re-runs the weights)");
  if (a.record_overwrite && a.record.empty()) bad("--record-overwrite: needs --record DIR");
  if (ScheduleMode m{}; !parse_schedule(a.schedule, m)) bad("--schedule: expected async, sync or auto, got '" + a.schedule + "'");
  if (a.rtc != "on" && a.rtc != "off") bad("--rtc: expected on or off, got '" + a.rtc + "'");
  if (MonitorMode m{}; !a.monitor.empty() && !parse_monitor_mode(a.monitor, m))
    bad("--monitor: expected off, log, hold or stop, got '" + a.monitor + "'");
  if (a.monitor == "off" && !a.monitor_threshold.empty()) bad("--monitor-threshold: the monitor is off (--monitor off)");
  if (a.stop_mode != "hold" && a.stop_mode != "rest" && a.stop_mode != "rest_disable") bad("--stop-mode: expected hold, rest or rest_disable");
  if (a.robot != "sim" && a.robot != "sim_thread" && a.robot != "can" && a.robot != "fake") bad("--robot: expected sim, sim_thread, can or fake");
  if (a.robot == "can" && (a.cap > kMaxRolloutCapS || a.duration > kMaxRolloutCapS))
    bad(std::string(a.cap > kMaxRolloutCapS ? "--rollout-cap" : "--duration") +
        ": at most 180 s with --robot can (the 3-minute rollout cap cannot be raised on real arms)");
  if (a.hal_priority < 0) a.hal_priority = a.rt_priority > 10 ? a.rt_priority - 10 : 0;
  return a;
}

// Seconds → ns for values parse() bounded (finite, in range); a value that is not finite would be UB to convert.
int64_t ns(double s) { return std::isfinite(s) ? static_cast<int64_t>(s * 1e9) : 0; }

bool stop_requested(const char* during) {
  if (!g_stop.load()) return false;
  std::fprintf(stderr, "lewam-run: stopped by signal %d during %s\n", g_signal.load(), during);
  return true;
}

void install_signal_handlers() {
  struct sigaction sa {};
  sa.sa_handler = on_signal;
  sigemptyset(&sa.sa_mask);
  sa.sa_flags = SA_RESTART;
  // SIGHUP (the SSH session to the robot closed) and SIGQUIT (Ctrl-backslash) stop like SIGINT/SIGTERM: the arms
  // hold, the stop sequence runs and the summary is printed; their default actions would kill it mid-motion.
  for (int sig : {SIGINT, SIGTERM, SIGHUP, SIGQUIT}) sigaction(sig, &sa, nullptr);
}

// What a start-up step reports: nothing on success, else the message for stderr (exit 1).
using Step = std::optional<std::string>;

struct Run {
  explicit Run(const Args& args) : a(args), task(args.task) {}
  const Args& a;
  int task;  // --task, resolved against the model file's task names
  geometry::GeometryConfig geometry;
  std::unique_ptr<Policy> policy;
  std::string weights;  // the file the policy came from (model policy)
  int policy_threads = 0;
  std::unique_ptr<CameraRig> cameras;
  std::string telemetry_dir;
  std::unique_ptr<Recorder> recorder;
  Manifest manifest;
  std::unique_ptr<hal::ArmSystem> arms;
  hal::DualArm* dual = nullptr;

  void say(const std::string& s) const {
    if (!a.quiet) std::fprintf(stderr, "lewam: %s\n", s.c_str());
  }
  Step load_geometry();
  Step make_policy();
  Step check_weights_for_real_arms(const std::string& w) const;
  Step make_monitor();
  MonitorConfig monitor;
  Step make_cameras();
  Step check_outputs();
  Step make_recorder();
  Step make_arms();
  RolloutConfig rollout_config() const;
  int drive();
  int report(const RolloutReport& rep, const std::string& sim_report);
};

// Safety geometry: platform defaults, then --safety FILE, then --workspace (a bad file is a start-up error).
Step Run::load_geometry() {
  if (!a.safety_file.empty()) {
    auto g = geometry::load_geometry_config(a.safety_file);
    if (!g) return g.message();
    geometry = *g;
  }
  if (a.workspace) geometry.workspace[0] = geometry.workspace[1] = *a.workspace;
  return std::nullopt;
}

// Real arms are not driven by random weights unless the operator says so: not by the demo fallback (no file named)
// and not by a file lewam-export --synthetic made (synthetic_weights.h tells it from its action statistics).
Step Run::check_weights_for_real_arms(const std::string& w) const {
  if (a.robot != "can" || a.allow_synthetic) return std::nullopt;
  const char* env = std::getenv("LEWAM_WEIGHTS");
  if (a.weights.empty() && !(env && *env))
    return "--robot can: no weight file named (--weights or $LEWAM_WEIGHTS); the default is the demo's random "
           "weights, which real arms do not run without --allow-synthetic-weights";
  auto synthetic = run::weights_look_synthetic(w);
  if (!synthetic) return "cannot load the policy: " + synthetic.message();
  if (*synthetic)
    return "--robot can: " + w + " holds synthetic (random) weights (lewam-export --synthetic; its action statistics "
           "are the synthetic exporter's); real arms do not run them without --allow-synthetic-weights";
  return std::nullopt;
}

Step Run::make_policy() {
  if (a.policy == "bringup") {
    BringUpPolicyConfig bc;
    bc.amplitude_rad = a.amplitude;
    policy = std::make_unique<BringUpPolicy>(bc);
    say("policy: bring-up (delta, amplitude " + std::to_string(a.amplitude) + " rad)");
    return std::nullopt;
  }
  std::string w = a.weights;
  if (w.empty()) {
    const char* env = std::getenv("LEWAM_WEIGHTS");
    w = env && *env ? env : exe_dir() + "/../share/lewam/demo.lwm";
  }
  if (Step s = check_weights_for_real_arms(w)) return s;
  PolicyOptions po;
  po.threads = a.threads > 0 ? a.threads : std::clamp(static_cast<int>(std::thread::hardware_concurrency()), 1, 16);
  po.first_cpu = a.inference_cpu;
  po.lock_memory = a.mlock;
  po.noise_seed = a.seed;
  po.backend = a.backend;
  auto p = Policy::create(w, po);
  if (!p) {
    std::string m = "cannot load the policy: " + p.message();
    if (a.weights.empty()) m += "\nlewam-run: (build the demo weights with `cmake --build <build> --target demo-weights`, or pass --weights)";
    return m;
  }
  policy = std::move(p.value());
  weights = w;
  policy_threads = po.threads;
  if (!a.task_arg.empty()) {  // a task name
    auto wf = format::WeightFile::open(w, {.verify_checksums = false, .lock_memory = false});
    if (!wf) return wf.message();
    auto id = format::resolve_task(a.task_arg, (*wf)->task_names(), policy->config().predictor.num_tasks);
    if (!id) return "--task: " + id.message();
    task = *id;
  }
  say("policy: " + w + " (horizon " + std::to_string(policy->horizon()) + ", execute_steps " +
      std::to_string(policy->config().execute_steps) + ", " +
      (policy->config().action_mode == ActionMode::delta_joints ? "delta" : "absolute") + " joints, " +
      std::to_string(po.threads) + " threads, backend " + policy->backend_name() + ")");
  return std::nullopt;
}

// The monitor's mode and threshold: log by default where the file has the world-model head; an explicit mode that
// needs the head without one, hold/stop without a threshold, or a threshold file calibrated with other weights is a
// start-up error.
Step Run::make_monitor() {
  const bool head = policy->has_world_model();
  MonitorMode m = head ? MonitorMode::log : MonitorMode::off;
  if (!a.monitor.empty()) parse_monitor_mode(a.monitor, m);
  if (m != MonitorMode::off && !head) {
    return "--monitor " + std::string(to_string(m)) + ": " + (weights.empty() ? std::string("this policy") : weights) +
           " has no world-model head (next_feature_head, mask_token, query_pos_embed); use --monitor off";
  }
  if (m == MonitorMode::off && !a.monitor_threshold.empty()) {
    return "--monitor-threshold: the monitor is off (this policy has no world-model head)";
  }
  monitor.mode = m;
  monitor.every = a.monitor_every;
  monitor.sync_candidates = a.monitor_candidates;
  const std::string& t = a.monitor_threshold;
  if (!t.empty()) {
    char* end = nullptr;
    const double x = std::strtod(t.c_str(), &end);
    if (end == t.c_str() + t.size() && end != t.c_str()) {
      if (!std::isfinite(x) || x < 0) return "--monitor-threshold: " + t + " is not a finite number >= 0";
      monitor.threshold = x;
    } else {
      auto f = read_monitor_threshold(t);
      if (!f) return "--monitor-threshold: " + f.message();
      if (Status s = check_threshold_weights(*f, weights); !s) return "--monitor-threshold: " + t + ": " + s.message();
      monitor.threshold = f->threshold;
    }
  }
  if ((m == MonitorMode::hold || m == MonitorMode::stop) && monitor.threshold < 0) {
    return "--monitor " + std::string(to_string(m)) + ": needs --monitor-threshold FILE|X";
  }
  if (m != MonitorMode::off) {
    say("monitor: " + std::string(to_string(m)) + ", threshold " +
        (monitor.threshold >= 0 ? std::to_string(monitor.threshold) : std::string("none")) + ", every " +
        std::to_string(monitor.every) + " chunk(s)");
  }
  return std::nullopt;
}

Step Run::make_cameras() {  // geometry checked at open
  std::array<CameraSpec, 3> specs;
  for (size_t i = 0; i < 3; ++i) specs[i] = CameraSpec{a.cams[i], a.width, a.height, a.fps};
  auto rig = CameraRig::open(specs);
  if (!rig) return rig.message();
  cameras = std::move(rig.value());
  return std::nullopt;
}

// Telemetry opens its files by name once the rollout runs, with the arms already started: a FIFO (or a device, or a
// link to one) at one of those names would block that open and the whole stop path behind it. Refused here, before
// the arms start.
Step Run::check_outputs() {
  telemetry_dir = !a.telemetry.empty() ? a.telemetry : a.record;
  if (telemetry_dir.empty()) return std::nullopt;
  struct stat st {};
  if (::stat(telemetry_dir.c_str(), &st) != 0) return std::nullopt;  // created later
  if (!S_ISDIR(st.st_mode)) return "telemetry: " + telemetry_dir + " is " + file_kind(st.st_mode) + ", expected a directory";
  for (const char* name : {"ticks.csv", "chunks.csv", "events.csv", "summary.txt", "timing.png"}) {
    const std::string path = telemetry_dir + "/" + name;
    if (::lstat(path.c_str(), &st) != 0) continue;
    if (!S_ISREG(st.st_mode))
      return "telemetry: " + path + " is " + (S_ISLNK(st.st_mode) ? "a symbolic link" : file_kind(st.st_mode)) +
             "; telemetry writes a regular file there (remove it or name another folder)";
  }
  return std::nullopt;
}

// Flight recorder (recorder.h): slots sized for the camera frames; the tick log is telemetry's ticks.csv. Made before
// the arms start, so every refusal (a non-empty folder, a name JSON cannot hold) happens with the arms untouched.
Step Run::make_recorder() {
  if (a.record.empty()) return std::nullopt;
  RecorderOptions ro;
  ro.dir = a.record;
  ro.overwrite = a.record_overwrite;
  ro.max_width = a.width;
  ro.max_height = a.height;
  ro.horizon = policy->horizon();
  ro.action_dim = policy->action_dim();
  auto r = Recorder::create(ro);
  if (!r) return "--record: " + r.message();
  Manifest& m = manifest;
  if (Status s = read_weights_identity(weights, m); !s) return "--record: " + s.message();
  char resolved[PATH_MAX];
  m.weights_path = realpath(weights.c_str(), resolved) ? resolved : weights;
  m.build = recorder_build_version();
  m.isa = kernels::isa_name(kernels::active_isa());
  const std::string backend = policy->backend_name();  // "cpu (avx2, 2 threads)", "gles (renderer, version)"
  m.backend = backend.substr(0, backend.find_first_of(" ;"));
  m.threads = policy_threads;
  m.schedule = a.schedule;
  m.rtc = a.rtc == "on";
  m.task_id = task;
  m.noise_seed = a.seed;
  m.ticks_file = telemetry_dir == a.record ? "ticks.csv" : telemetry_dir + "/ticks.csv";
  m.recording_id = (*r)->recording_id();
  if (Status s = write_manifest(a.record, m); !s) return "--record: " + s.message();
  recorder = std::move(r.value());
  say("recorder: " + a.record + " (" + std::to_string(ro.slots) + " slots, recording " + m.recording_id + ")");
  return std::nullopt;
}

// Threads and processes the HAL creates inherit this thread's scheduling: SCHED_FIFO hal_priority (when permitted)
// while the arms are created and started, then this thread goes back to its own.
Step Run::make_arms() {
  sched_param keep{};
  int keep_policy = SCHED_OTHER;
  pthread_getschedparam(pthread_self(), &keep_policy, &keep);
  if (a.hal_priority > 0) {
    RtReport r = apply_realtime(RtRequest{.fifo_priority = a.hal_priority, .cpu = -1, .lock_memory = false, .nice = 0});
    if (!r.fifo && !a.quiet) std::fputs(("lewam: HAL threads: " + r.warnings).c_str(), stderr);
  }
  if (a.robot == "fake") {
    FakeArmConfig fc;
    for (int s = 0; s < 2; ++s)
      for (size_t j = 0; j < 6; ++j) fc.initial[static_cast<size_t>(s * 7) + j] = a.initial_q[j];
    arms = std::make_unique<FakeArmSystem>(fc);
  } else {
    hal::SimDualArmConfig dc;
    dc.backend = a.robot == "can" ? hal::DualBackend::socketcan
                 : a.robot == "sim_thread" ? hal::DualBackend::sim_thread : hal::DualBackend::sim_process;
    dc.left_interface = a.can_left;
    dc.right_interface = a.can_right;
    dc.sim_left_args = dc.sim_right_args = {"--initial-q", a.sim_initial_q};
    dc.sim_left.initial_q = dc.sim_right.initial_q = a.initial_q;
    auto d = hal::create_dual_arm(dc);
    if (!d) {
      pthread_setschedparam(pthread_self(), keep_policy, &keep);
      return "arms: " + d.message();
    }
    dual = d.value().get();
    arms = std::move(d.value());
  }
  say("arms: starting (" + a.robot + ")");
  Status started = arms->start();
  pthread_setschedparam(pthread_self(), keep_policy, &keep);
  if (!started) return "arm start-up failed: " + started.message();
  return std::nullopt;
}

RolloutConfig Run::rollout_config() const {
  RolloutConfig rc;
  rc.task_id = task;
  rc.execute_steps = a.execute_steps;
  rc.loop.gripper_scale = a.gripper_scale;
  rc.loop.lead_margin_ns = ns(a.lead_ms * 1e-3);
  rc.loop.rt = RtRequest{.fifo_priority = a.rt_priority, .cpu = a.cpu, .lock_memory = a.mlock, .nice = 0};
  rc.loop.operator_stop = &g_stop;
  rc.loop.operator_stop_ns = &g_stop_ns;
  rc.watchdog.duration_ns = ns(a.duration);
  rc.watchdog.rollout_cap_ns = ns(a.cap);
  rc.watchdog.inference_stop_after_ns = ns(a.inference_timeout);
  rc.watchdog.first_chunk_timeout_ns = ns(a.first_chunk_timeout);
  rc.watchdog.feedback_stale_ns = ns(a.feedback_ms * 1e-3);
  rc.watchdog.camera_stale_ns = ns(a.camera_ms * 1e-3);
  rc.safety.max_step_scale = a.max_step_scale;
  rc.safety.geometry = geometry;
  parse_schedule(a.schedule, rc.loop.schedule);
  rc.loop.settle_speed_rad_s = a.settle_speed;
  rc.loop.settle_max_ns = ns(a.settle_max);
  rc.inference.rtc = a.rtc == "on";
  rc.inference.rtc_max_guidance = static_cast<float>(a.rtc_max_guidance);
  rc.inference.recorder = recorder.get();
  rc.inference.monitor = monitor;
  rc.stop_mode = a.stop_mode == "rest" ? hal::StopMode::rest
                 : a.stop_mode == "rest_disable" ? hal::StopMode::rest_disable : hal::StopMode::hold;
  rc.telemetry_dir = telemetry_dir;
  rc.write_plot = write_timing_plot;
  rc.quiet = a.quiet;
  return rc;
}

// The arms are started: cameras, the rollout (its stop sequence), the summary. Returns the exit status.
int Run::drive() {
  if (stop_requested("arm start-up")) {
    (void)arms->shutdown(hal::StopMode::hold);
    return 0;
  }
  if (Status s = cameras->start(); !s) {
    std::fprintf(stderr, "lewam-run: %s\n", s.message().c_str());
    (void)arms->shutdown(hal::StopMode::hold);
    return 1;
  }
  say("cameras: " + cameras->describe());
  RolloutConfig rc = rollout_config();
  char line[256];
  std::snprintf(line, sizeof(line), "rollout: %s, cap %.1f s, stop mode %s, task %d, schedule %s, rtc %s",
                a.duration > 0 ? (std::to_string(a.duration).substr(0, std::to_string(a.duration).find('.') + 2) + " s").c_str()
                               : "until stopped",
                a.cap, a.stop_mode.c_str(), task, a.schedule.c_str(), a.rtc.c_str());
  say(line);
  std::string sim_report;
  if (dual && dual->simulated() && a.print_sim) {
    // The simulators' view right after the loop stopped: the arms must hold (no new target sets between the two
    // snapshots). They are released by the shutdown sequence, so this is the last chance to look.
    rc.on_stopped = [this, &sim_report](const LoopResult&) {
      for (int pass = 0; pass < 2; ++pass) {
        if (pass == 1) sleep_until_ns(mono_ns() + 100'000'000);
        for (hal::Side s : {hal::Side::left, hal::Side::right}) {
          std::string reply;
          if (dual->sim_command(s, "snapshot", &reply).is_ok()) {
            sim_report += std::string("  sim ") + (s == hal::Side::left ? "left " : "right") + " +" +
                          (pass == 0 ? "0 ms  " : "100 ms") + " " + reply + "\n";
          }
        }
      }
    };
  }
  Rollout rollout(*policy, *arms, *cameras, rc);
  auto rep = rollout.run();
  cameras->stop();
  if (!rep) {
    std::fprintf(stderr, "lewam-run: %s\n", rep.message().c_str());
    (void)arms->shutdown(hal::StopMode::hold);
    return 1;
  }
  return report(*rep, sim_report);
}

int Run::report(const RolloutReport& rep, const std::string& sim_report) {
  std::fputs(rep.summary.to_text().c_str(), stdout);
  std::printf("  camera frames failed head %llu, left %llu, right %llu (unreadable or undecodable: skipped)\n",
              static_cast<unsigned long long>(cameras->failed_frames(0)),
              static_cast<unsigned long long>(cameras->failed_frames(1)),
              static_cast<unsigned long long>(cameras->failed_frames(2)));
  if (recorder) {
    recorder->close();
    std::printf("  %s\n", recorder->summary_line().c_str());
    set_record_counts(*recorder, manifest);  // the count lewam-replay checks the records against
    if (Status s = write_manifest(a.record, manifest); !s)
      std::fprintf(stderr, "lewam-run: --record: the final manifest: %s\n", s.message().c_str());
  }
  std::fputs(sim_report.c_str(), stdout);
  if (!a.telemetry.empty() && rep.telemetry_status)
    std::printf("  telemetry           %s/{ticks,chunks,events}.csv, summary.txt, timing.png\n", a.telemetry.c_str());
  std::fflush(stdout);
  if (!rep.shutdown_status) return 3;
  const StopReason r = rep.loop.reason;
  if (r != StopReason::duration_elapsed && r != StopReason::rollout_cap && r != StopReason::operator_stop) return 3;
  return rep.telemetry_status ? 0 : 4;
}

}  // namespace

int main(int argc, char** argv) {
  const Args a = parse(argc, argv);
  Run run(a);
  install_signal_handlers();
  for (Step (Run::*step)() : {&Run::load_geometry, &Run::make_policy, &Run::make_monitor, &Run::make_cameras, &Run::check_outputs,
                              &Run::make_recorder}) {
    if (Step err = (run.*step)()) {
      std::fprintf(stderr, "lewam-run: %s\n", err->c_str());
      return 1;
    }
    if (stop_requested("start-up")) return 0;
  }
  if (Step err = run.make_arms()) {
    std::fprintf(stderr, "lewam-run: %s\n", err->c_str());
    return 1;
  }
  // From here the arms are live: whatever fails, they hold and the stop sequence runs before the program ends.
  try {
    return run.drive();
  } catch (const std::exception& e) {
    std::fprintf(stderr, "lewam-run: internal error after the arms started: %s; holding and stopping\n", e.what());
  } catch (...) {
    std::fprintf(stderr, "lewam-run: internal error after the arms started; holding and stopping\n");
  }
  if (run.cameras) run.cameras->stop();
  (void)run.arms->shutdown(hal::StopMode::hold);
  return 1;
}
