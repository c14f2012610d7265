// One rollout: cameras → inference thread → control loop → safety → arms, with telemetry and the stop sequence.
// Used by lewam-run and the HIL tests. The arms must already be started (ArmSystem::start()).
#pragma once

#include <atomic>
#include <functional>
#include <memory>
#include <string>

#include "lewam/control/camera.h"
#include "lewam/control/control_loop.h"
#include "lewam/control/inference_worker.h"
#include "lewam/control/safety.h"
#include "lewam/control/telemetry.h"
#include "lewam/control/watchdog.h"
#include "lewam/hal/arm_system.h"
#include "lewam/policy.h"

namespace lewam::control {

struct RolloutConfig {
  int task_id = 0;
  int execute_steps = 0;         // 0: from the weight file
  LoopConfig loop;
  WatchdogConfig watchdog;
  SafetyConfig safety;
  InferenceConfig inference;     // task_id / execute_steps / camera_stale are filled from the fields above
  // Every chunk's executable targets pass the safety layer's limits and geometry before publishing; a chunk with one
  // that fails is refused whole (inference_worker.h).
  bool screen_chunks = true;
  hal::StopMode stop_mode = hal::StopMode::hold;  // for non-arm stops; arm faults always stop with `hold`
  std::string telemetry_dir;     // empty: no files
  // Draws timing.png into telemetry_dir (timing_plot.h's write_timing_plot, which the tools link); null: no plot.
  std::function<Status(const Telemetry&, const std::string& path)> write_plot;
  bool warm_up = true;           // one inference before the clock starts (seeds the lead time)
  bool quiet = false;
  // Called on run()'s thread after the loop stopped (arms holding) and before the shutdown sequence.
  std::function<void(const LoopResult&)> on_stopped;
  int64_t worker_join_timeout_ns = 2'000'000'000;  // how long run() waits for a busy inference thread at the end
};

struct RolloutReport {
  Summary summary;
  LoopResult loop;
  Status shutdown_status;
  hal::StopMode shutdown_mode = hal::StopMode::hold;
  double shutdown_s = 0;
  bool inference_thread_stuck = false;  // still inside Policy::infer() at the end (joined by ~Rollout)
  // The telemetry files (CSVs, timing.png, summary.txt): ok, or every write that failed (path, call, errno). Also in
  // summary.telemetry_error, so the printed summary never claims files that were not written.
  Status telemetry_status;
};

class Rollout {
 public:
  Rollout(Policy& policy, hal::ArmSystem& arm, CameraRig& cameras, const RolloutConfig& config);
  ~Rollout();
  // Blocking. Errors only for start-up failures (limits, geometry, telemetry dir, first frames).
  Result<RolloutReport> run();

 private:
  Policy& policy_;
  hal::ArmSystem& arm_;
  CameraRig& cameras_;
  RolloutConfig cfg_;
  // Members, not locals of run(): an inference thread stuck in Policy::infer() outlives run() and still uses them
  // when it returns; ~Rollout joins it first (declaration order: the worker is destroyed before these).
  std::unique_ptr<ChunkChannel> channel_;
  std::unique_ptr<Telemetry> telemetry_;
  std::unique_ptr<InferenceWorker> worker_;

  Result<InferenceConfig> inference_config() const;
  void summarize(RolloutReport& rep, const Telemetry& telemetry, const SafetyCounters& safety,
                 const RtReport& memory) const;
  Status write_telemetry_files(const Telemetry& telemetry, Summary& summary) const;
};

}  // namespace lewam::control
