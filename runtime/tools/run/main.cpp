// lewam-run: the program that runs on the robot. Cameras → policy (asynchronous chunks) → 30 Hz control loop →
// safety layer → two Piper arms, with watchdogs, telemetry and a clean stop on SIGINT/SIGTERM.
// With no arguments: a 10 s rollout of the demo weights on two simulated arms with synthetic cameras.
#include <pthread.h>
#include <sched.h>
#include <signal.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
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
#include "lewam/policy.h"
#include "lewam/kernels/kernels.h"
#include "lewam/hal/sim_dual_arm.h"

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
--stop-mode runs). Every number must be whole (no trailing text), finite and in range, else exit 2 naming the range.

Model
  --weights FILE         .lwm weight file (default: $LEWAM_WEIGHTS, else <exe_dir>/../share/lewam/demo.lwm)
  --policy model|bringup model (default) or the model-free bring-up policy (delta 0: hold the observed pose;
                         --bringup-amplitude RAD makes the joints sway around it)
  --bringup-amplitude R  sway amplitude of the bring-up policy, rad (default 0)
  --task N               task id (0..num_tasks-1 of the file; default 0)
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
  --execute-steps N      actions executed per chunk (default: the file's, 24 of 32)
  --lead-margin MS       request the next chunk when the current one runs out within p90 latency + MS (default 50)
  --inference-timeout S  queue empty this long -> stop (default 1.0; the arms hold meanwhile)
  --schedule M           when inference runs: async (ahead of the chunk's end, delay-compensated), sync (after the
                         chunk's actions: hold, settle, infer, execute the new chunk from its arrival) or auto
                         (default: async while the p90 latency <= (E*P - P - lead margin)/2, else sync, back below
                         0.8 x that). A sync wait longer than max(--inference-timeout, 2 x p90) stops the rollout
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

Output
  --telemetry DIR        write ticks.csv, chunks.csv, events.csv, summary.txt, timing.png to DIR
  --record DIR           flight recorder: every inference (frames, state, task, noise, guidance, chunk) as
                         DIR/req-NNNNNN.lwr + DIR/manifest.json, and the telemetry files in DIR unless
                         --telemetry names another folder; replay with lewam-replay DIR (--policy model only)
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
  std::string telemetry, stop_mode = "hold", sim_initial_q = "0,0.5,-0.5,0,0,0";
  std::array<std::string, 3> cams{"synthetic", "synthetic", "synthetic"};
  int width = 320, height = 240, task = 0, threads = 0, inference_cpu = -1, execute_steps = 0, rt_priority = 80, cpu = -1, hal_priority = -1;
  double fps = 30, duration = 10, cap = 180, lead_ms = 50, inference_timeout = 1.0, first_chunk_timeout = 30;
  double feedback_ms = 150, camera_ms = 300, gripper_scale = 1.0, max_step_scale = 1.0, amplitude = 0.0;
  uint64_t seed = 42;
  std::string schedule = "auto", rtc = "on";
  model::BackendKind backend = model::BackendKind::automatic;
  double settle_speed = 0.05, settle_max = 0.3, rtc_max_guidance = ChunkGuidance::kDefaultMaxGuidanceWeight;
  bool mlock = true, quiet = false, print_sim = false;
  std::string safety_file;                       // --safety (empty: platform defaults)
  std::optional<geometry::Box> workspace;        // --workspace
};

[[maybe_unused]] std::string exe_dir() {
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

// The 3-minute rollout cap (issue 14): with real arms (--robot can) --rollout-cap and --duration accept [1, 180] s
// and nothing else, so no command line can switch the cap off or raise it. Simulated arms (sim, sim_thread, fake)
// drive no hardware and accept up to an hour, for soak runs (docs/deployment.md §Watchdogs).
constexpr double kMaxRolloutCapS = 180.0;
constexpr double kMaxSimRolloutCapS = 3600.0;

// Strict integer in [lo, hi] (lewam/cli.h): no "2.7", no wrap-around of 4294967297; a usage error otherwise.
long long strict_int(const std::string& opt, const char* v, long long lo, long long hi) {
  long long out = 0;
  std::string err;
  if (!cli::parse_int(opt, v, lo, hi, out, err)) bad(err);
  return out;
}

// Strict real in [lo, hi] (lewam/cli.h): the whole string, finite, in range; a usage error otherwise.
double strict_real(const std::string& opt, const char* v, double lo, double hi) {
  double out = 0;
  std::string err;
  if (!cli::parse_double(opt, v, lo, hi, out, err)) bad(err);
  return out;
}

Args parse(int argc, char** argv) {
  Args a;
  for (int i = 1; i < argc; ++i) {
    const std::string o = argv[i];
    auto val = [&]() -> const char* {
      if (i + 1 >= argc) bad(o + " needs a value");
      return argv[++i];
    };
    auto real = [&](double lo, double hi) { return strict_real(o, val(), lo, hi); };
    auto integer = [&](long long lo, long long hi) { return strict_int(o, val(), lo, hi); };
    if (o == "--help" || o == "-h") {
      std::fputs(kUsage, stdout);
      std::exit(0);
    } else if (o == "--weights") a.weights = val();
    else if (o == "--policy") a.policy = val();
    else if (o == "--bringup-amplitude") a.amplitude = real(0.0, 1.0);
    else if (o == "--task") a.task = static_cast<int>(integer(0, 65535));  // the file's range is checked at start
    else if (o == "--backend") {
      const std::string v = val();
      if (!model::backend_kind_from_name(v, a.backend)) bad("--backend: expected cpu, gles or auto, got '" + v + "'");
    }
    else if (o == "--threads") a.threads = static_cast<int>(integer(1, 16));  // model::kMaxThreads
    else if (o == "--inference-cpu") a.inference_cpu = static_cast<int>(integer(0, CPU_SETSIZE - 1));
    else if (o == "--seed") a.seed = static_cast<uint64_t>(integer(0, INT64_MAX));
    else if (o == "--robot") a.robot = val();
    else if (o == "--can-left") a.can_left = val();
    else if (o == "--can-right") a.can_right = val();
    else if (o == "--sim-initial-q") {
      a.sim_initial_q = val();
      double q[6];
      std::string err;  // finite, inside one turn; the simulator clamps to its joint limits
      if (!cli::parse_doubles(o, a.sim_initial_q, q, 6, -6.3, 6.3, err)) bad(err);
    }
    else if (o == "--stop-mode") a.stop_mode = val();
    else if (o == "--gripper-scale") a.gripper_scale = real(1e-3, 1000.0);
    else if (o == "--max-step-scale") a.max_step_scale = real(0.01, 1.0);
    else if (o == "--cameras") {
      const std::string first = val();
      if (first == "synthetic") {
        a.cams = {"synthetic", "synthetic", "synthetic"};
      } else {
        if (i + 2 >= argc) bad("--cameras needs 'synthetic' or three sources (head left right)");
        a.cams = {first, argv[i + 1], argv[i + 2]};
        i += 2;
      }
    } else if (o == "--head") a.cams[0] = val();
    else if (o == "--left") a.cams[1] = val();
    else if (o == "--right") a.cams[2] = val();
    else if (o == "--camera-size") {
      std::string err;
      if (!cli::parse_size(o, val(), 16, 4096, 12, 4096, a.width, a.height, err)) bad(err);  // camera limit 4096
    } else if (o == "--camera-fps") a.fps = real(1.0, 240.0);
    else if (o == "--duration") a.duration = real(0.0, kMaxSimRolloutCapS);  // 0 = until the cap; see kMaxRolloutCapS
    else if (o == "--rollout-cap") a.cap = real(1.0, kMaxSimRolloutCapS);
    else if (o == "--execute-steps") a.execute_steps = static_cast<int>(integer(1, 4096));
    else if (o == "--lead-margin") a.lead_ms = real(0.0, 10000.0);
    else if (o == "--inference-timeout") a.inference_timeout = real(0.01, 60.0);
    else if (o == "--first-chunk-timeout") a.first_chunk_timeout = real(0.1, 600.0);
    else if (o == "--feedback-stale") a.feedback_ms = real(1.0, 1000.0);
    else if (o == "--camera-stale") a.camera_ms = real(1.0, 60000.0);
    else if (o == "--rt-priority") a.rt_priority = static_cast<int>(integer(0, 99));
    else if (o == "--hal-priority") a.hal_priority = static_cast<int>(integer(0, 99));
    else if (o == "--cpu") a.cpu = static_cast<int>(integer(0, CPU_SETSIZE - 1));
    else if (o == "--schedule") a.schedule = val();
    else if (o == "--settle-speed") a.settle_speed = strict_real(o, val(), 1e-6, 10.0);
    else if (o == "--settle-max") a.settle_max = strict_real(o, val(), 0.0, 60.0);
    else if (o == "--rtc") a.rtc = val();
    else if (o == "--rtc-max-guidance") a.rtc_max_guidance = strict_real(o, val(), 0.0, 1000.0);
    else if (o == "--no-mlock") a.mlock = false;
    else if (o == "--safety") a.safety_file = val();
    else if (o == "--workspace") {
      auto b = geometry::parse_workspace("--workspace", val());
      if (!b) bad(b.message());
      a.workspace = *b;
    }
    else if (o == "--telemetry") a.telemetry = val();
    else if (o == "--record") a.record = val();
    else if (o == "--quiet") a.quiet = true;
    else if (o == "--print-sim-state") a.print_sim = true;
    else bad("unknown option '" + o + "'");
  }
  if (a.policy != "model" && a.policy != "bringup") bad("--policy: expected model or bringup");
  if (!a.record.empty() && a.policy != "model") bad("--record: needs --policy model (a replay re-runs the weights)");
  if (ScheduleMode m{}; !parse_schedule(a.schedule, m)) bad("--schedule: expected async, sync or auto, got '" + a.schedule + "'");
  if (a.rtc != "on" && a.rtc != "off") bad("--rtc: expected on or off, got '" + a.rtc + "'");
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

}  // namespace

int main(int argc, char** argv) {
  const Args a = parse(argc, argv);
  // Safety geometry: platform defaults, then --safety FILE, then --workspace (a bad file is a start-up error).
  geometry::GeometryConfig geometry_cfg;
  if (!a.safety_file.empty()) {
    auto g = geometry::load_geometry_config(a.safety_file);
    if (!g) {
      std::fprintf(stderr, "lewam-run: %s\n", g.message().c_str());
      return 1;
    }
    geometry_cfg = *g;
  }
  if (a.workspace) geometry_cfg.workspace[0] = geometry_cfg.workspace[1] = *a.workspace;
  struct sigaction sa {};
  sa.sa_handler = on_signal;
  sigemptyset(&sa.sa_mask);
  sa.sa_flags = SA_RESTART;
  // SIGHUP (the SSH session to the robot closed) and SIGQUIT (Ctrl-backslash) stop like SIGINT/SIGTERM: the arms
  // hold, the stop sequence runs and the summary is printed; their default actions killed the program mid-motion.
  for (int sig : {SIGINT, SIGTERM, SIGHUP, SIGQUIT}) sigaction(sig, &sa, nullptr);
  auto say = [&](const std::string& s) {
    if (!a.quiet) std::fprintf(stderr, "lewam: %s\n", s.c_str());
  };

  // 1. Policy.
  std::unique_ptr<Policy> policy;
  std::string weights_used;  // for the recorder's manifest
  int policy_threads = 0;
  if (a.policy == "bringup") {
    BringUpPolicyConfig bc;
    bc.amplitude_rad = a.amplitude;
    policy = std::make_unique<BringUpPolicy>(bc);
    say("policy: bring-up (delta, amplitude " + std::to_string(a.amplitude) + " rad)");
  } else {
    std::string w = a.weights;
    if (w.empty()) {
      const char* env = std::getenv("LEWAM_WEIGHTS");
      w = env && *env ? env : exe_dir() + "/../share/lewam/demo.lwm";
    }
    PolicyOptions po;
    po.threads = a.threads > 0 ? a.threads : std::clamp(static_cast<int>(std::thread::hardware_concurrency()), 1, 16);
    po.first_cpu = a.inference_cpu;
    po.lock_memory = a.mlock;
    po.noise_seed = a.seed;
    po.backend = a.backend;
    auto p = Policy::create(w, po);
    if (!p) {
      std::fprintf(stderr, "lewam-run: cannot load the policy: %s\n", p.message().c_str());
      if (a.weights.empty()) std::fprintf(stderr, "lewam-run: (build the demo weights with `cmake --build <build> --target demo-weights`, or pass --weights)\n");
      return 1;
    }
    policy = std::move(p.value());
    weights_used = w;
    policy_threads = po.threads;
    say("policy: " + w + " (horizon " + std::to_string(policy->horizon()) + ", execute_steps " +
        std::to_string(policy->config().execute_steps) + ", " +
        (policy->config().action_mode == ActionMode::delta_joints ? "delta" : "absolute") + " joints, " +
        std::to_string(po.threads) + " threads, backend " + policy->backend_name() + ")");
  }
  if (stop_requested("start-up")) return 0;

  // 2. Cameras (geometry checked at open).
  std::array<CameraSpec, 3> specs;
  for (size_t i = 0; i < 3; ++i) specs[i] = CameraSpec{a.cams[i], a.width, a.height, a.fps};
  auto rig = CameraRig::open(specs);
  if (!rig) {
    std::fprintf(stderr, "lewam-run: %s\n", rig.message().c_str());
    return 1;
  }
  std::unique_ptr<CameraRig> cameras = std::move(rig.value());

  // 3. Arms. Threads and processes the HAL creates inherit this thread's scheduling: SCHED_FIFO hal_priority
  // (when permitted) while the arms are created and started, then this thread goes back to SCHED_OTHER.
  sched_param keep{};
  int keep_policy = SCHED_OTHER;
  pthread_getschedparam(pthread_self(), &keep_policy, &keep);
  if (a.hal_priority > 0) {
    RtReport r = apply_realtime(RtRequest{.fifo_priority = a.hal_priority, .cpu = -1, .lock_memory = false, .nice = 0});
    if (!r.fifo && !a.quiet) std::fputs(("lewam: HAL threads: " + r.warnings).c_str(), stderr);
  }
  std::unique_ptr<hal::ArmSystem> arms;
  hal::DualArm* dual = nullptr;
  if (a.robot == "fake") {
    FakeArmConfig fc;
    double q[6] = {0, 0.5, -0.5, 0, 0, 0};
    std::sscanf(a.sim_initial_q.c_str(), "%lf,%lf,%lf,%lf,%lf,%lf", &q[0], &q[1], &q[2], &q[3], &q[4], &q[5]);
    for (int s = 0; s < 2; ++s)
      for (int j = 0; j < 6; ++j) fc.initial[static_cast<size_t>(s * 7 + j)] = q[j];
    arms = std::make_unique<FakeArmSystem>(fc);
  } else {
    hal::SimDualArmConfig dc;
    dc.backend = a.robot == "can" ? hal::DualBackend::socketcan
                 : a.robot == "sim_thread" ? hal::DualBackend::sim_thread : hal::DualBackend::sim_process;
    dc.left_interface = a.can_left;
    dc.right_interface = a.can_right;
    if (a.robot == "sim") {
      dc.sim_left_args = {"--initial-q", a.sim_initial_q};
      dc.sim_right_args = {"--initial-q", a.sim_initial_q};
    } else if (a.robot == "sim_thread") {
      double q[6] = {0, 0.5, -0.5, 0, 0, 0};
      std::sscanf(a.sim_initial_q.c_str(), "%lf,%lf,%lf,%lf,%lf,%lf", &q[0], &q[1], &q[2], &q[3], &q[4], &q[5]);
      for (int j = 0; j < 6; ++j) dc.sim_left.initial_q[static_cast<size_t>(j)] = dc.sim_right.initial_q[static_cast<size_t>(j)] = q[j];
    }
    auto d = hal::create_dual_arm(dc);
    if (!d) {
      pthread_setschedparam(pthread_self(), keep_policy, &keep);
      std::fprintf(stderr, "lewam-run: arms: %s\n", d.message().c_str());
      return 1;
    }
    dual = d.value().get();
    arms = std::move(d.value());
  }
  say("arms: starting (" + a.robot + ")");
  Status started = arms->start();
  pthread_setschedparam(pthread_self(), keep_policy, &keep);
  if (Status s = std::move(started); !s) {
    std::fprintf(stderr, "lewam-run: arm start-up failed: %s\n", s.message().c_str());
    return 1;
  }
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

  // 4. Rollout.
  RolloutConfig rc;
  rc.task_id = a.task;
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
  rc.safety.geometry = geometry_cfg;
  parse_schedule(a.schedule, rc.loop.schedule);
  rc.loop.settle_speed_rad_s = a.settle_speed;
  rc.loop.settle_max_ns = ns(a.settle_max);
  rc.inference.rtc = a.rtc == "on";
  rc.inference.rtc_max_guidance = static_cast<float>(a.rtc_max_guidance);
  rc.stop_mode = a.stop_mode == "rest" ? hal::StopMode::rest
                 : a.stop_mode == "rest_disable" ? hal::StopMode::rest_disable : hal::StopMode::hold;
  rc.telemetry_dir = a.telemetry;
  rc.write_plot = write_timing_plot;
  // Flight recorder (recorder.h): slots sized for the camera frames; the tick log is telemetry's ticks.csv.
  std::unique_ptr<Recorder> recorder;
  if (!a.record.empty()) {
    RecorderOptions ro;
    ro.dir = a.record;
    ro.max_width = a.width;
    ro.max_height = a.height;
    ro.horizon = policy->horizon();
    ro.action_dim = policy->action_dim();
    auto r = Recorder::create(ro);
    Manifest m;
    Status ms = r ? read_weights_identity(weights_used, m) : Status::ok();
    if (r && ms) {
      char resolved[PATH_MAX];
      m.weights_path = realpath(weights_used.c_str(), resolved) ? resolved : weights_used;
      m.build = recorder_build_version();
      m.isa = kernels::isa_name(kernels::active_isa());
      m.threads = policy_threads;
      m.schedule = a.schedule;
      m.rtc = a.rtc == "on";
      m.task_id = a.task;
      m.noise_seed = a.seed;
      if (rc.telemetry_dir.empty()) rc.telemetry_dir = a.record;
      m.ticks_file = rc.telemetry_dir == a.record ? "ticks.csv" : rc.telemetry_dir + "/ticks.csv";
      ms = write_manifest(a.record, m);
    }
    if (!r || !ms) {
      std::fprintf(stderr, "lewam-run: --record: %s\n", (!r ? r.message() : ms.message()).c_str());
      (void)arms->shutdown(hal::StopMode::hold);
      return 1;
    }
    recorder = std::move(r.value());
    rc.inference.recorder = recorder.get();
    say("recorder: " + a.record + " (" + std::to_string(ro.slots) + " slots)");
  }
  rc.quiet = a.quiet;
  char line[256];
  std::snprintf(line, sizeof(line), "rollout: %s, cap %.1f s, stop mode %s, task %d, schedule %s, rtc %s",
                a.duration > 0 ? (std::to_string(a.duration).substr(0, std::to_string(a.duration).find('.') + 2) + " s").c_str()
                               : "until stopped",
                a.cap, a.stop_mode.c_str(), a.task, a.schedule.c_str(), a.rtc.c_str());
  say(line);
  std::string sim_report;
  if (dual && dual->simulated() && a.print_sim) {
    // The simulators' view right after the loop stopped: the arms must hold (no new target sets between the two
    // snapshots). They are released by the shutdown sequence, so this is the last chance to look.
    rc.on_stopped = [&](const LoopResult&) {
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
  std::fputs(rep->summary.to_text().c_str(), stdout);
  if (recorder) {
    recorder->close();
    std::printf("  %s\n", recorder->summary_line().c_str());
  }
  std::fputs(sim_report.c_str(), stdout);
  if (!a.telemetry.empty() && rep->telemetry_status) std::printf("  telemetry           %s/{ticks,chunks,events}.csv, summary.txt, timing.png\n", a.telemetry.c_str());
  std::fflush(stdout);
  if (!rep->shutdown_status) return 3;
  const StopReason r = rep->loop.reason;
  if (r != StopReason::duration_elapsed && r != StopReason::rollout_cap && r != StopReason::operator_stop) return 3;
  return rep->telemetry_status ? 0 : 4;
}
