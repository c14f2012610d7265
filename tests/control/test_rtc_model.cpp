// RTC guidance with the real (tiny synthetic) model: the inference worker, driven by hand like the loop drives it,
// builds the guidance from the chunk it published before, and the guided chunk's committed prefix matches the old
// chunk's actions in the new time frame; in sync, action 0 matches the held pose. Also a short async rollout on
// simulated arms: the boundary jump with RTC on is at most half of that with RTC off; and rollouts with injected
// latency outliers (2x, 10x, 50x the typical latency) whose boundary deviation stays within 0.05 rad.
#include <gtest/gtest.h>

#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <string>
#include <vector>

#include "lewam/control/fake_arm_system.h"
#include "lewam/control/inference_worker.h"
#include "lewam/control/schedule.h"
#include "lewam/exporter/export.h"
#include "lewam/policy.h"
#include "rollout_fixture.h"
#include "../common/temp_files.h"

using namespace lewam;
using namespace lewam::control;
using namespace lewam::test;

namespace {
constexpr int64_t MS = 1'000'000;
constexpr int64_t P = 33'333'333;

const std::string& tiny_model(WeightDtype dtype) {
  static std::string paths[2];
  std::string& p = paths[static_cast<int>(dtype)];
  if (p.empty()) {
    p = ::testing::TempDir() + "lewam_rtc_test_" + std::to_string(::getpid()) +
        (dtype == WeightDtype::bf16 ? "_bf16.lwm" : "_f32.lwm");
    auto ck = exporter::make_synthetic_checkpoint(exporter::SyntheticKind::tiny, 1);  // the demo model's seed
    exporter::ExportOptions opt;
    opt.dtype = dtype;
    auto r = exporter::export_model(ck, p, opt);
    EXPECT_TRUE(r.is_ok()) << r.message();
    test::remove_at_exit(p);
  }
  return p;
}

// Requests one chunk with the given request info and waits for it (copied out).
bool request_chunk(ChunkChannel& ch, const RequestInfo& info, Chunk& out) {
  ch.info = info;  // no request outstanding: the worker reads it only after the ring
  const uint32_t req = ch.request(mono_ns());
  const int64_t deadline = mono_ns() + 5'000 * MS;
  while (mono_ns() < deadline) {
    if (ch.mailbox.update() && ch.mailbox.read_buffer().request == req) {
      out = ch.mailbox.read_buffer();
      return true;
    }
    if (ch.declined.load() == req) return false;
    sleep_until_ns(mono_ns() + 200'000);
  }
  return false;
}

// Largest |a − target| over rows [0, rows) (all 14 dims).
double prefix_error(const Chunk& c, const float* target, int rows) {
  double m = 0;
  for (int k = 0; k < rows; ++k)
    for (int i = 0; i < 14; ++i) m = std::max(m, std::fabs(static_cast<double>(c.action(k)[i]) - target[k * 14 + i]));
  return m;
}

struct Rig {
  std::unique_ptr<Policy> policy;
  FakeArmSystem arm;
  std::unique_ptr<CameraRig> cams;
  explicit Rig(WeightDtype dtype) : arm(FakeArmConfig{}) {
    auto p = Policy::create(tiny_model(dtype), PolicyOptions{.threads = 2});
    EXPECT_TRUE(p.is_ok()) << p.message();
    if (p) policy = std::move(p.value());
    EXPECT_TRUE(arm.start().is_ok());
    cams = synthetic_cameras();
  }
};

void guided_prefix_matches(WeightDtype dtype) {
  Rig rig(dtype);
  ASSERT_TRUE(rig.policy && rig.cams);
  ChunkChannel ch;
  InferenceConfig ic;
  ic.rtc = true;
  InferenceWorker w(*rig.policy, rig.arm, *rig.cams, ch, nullptr, ic);
  ASSERT_TRUE(w.start().is_ok());

  Chunk a, b, c;
  ASSERT_TRUE(request_chunk(ch, RequestInfo{}, a));
  EXPECT_EQ(a.guidance, Chunk::Guidance::none);  // nothing executing yet
  {
    double step = 0;
    for (int k = 0; k + 1 < a.execute_steps; ++k)
      for (int i = 0; i < 14; ++i)
        if (i % 7 != 6) step = std::max(step, std::fabs(static_cast<double>(a.action(k + 1)[i]) - a.action(k)[i]));
    std::printf("largest joint step between consecutive actions inside one chunk: %.4f\n", step);
  }

  double worst_guided = 0, worst_unguided = 0;
  for (int round = 0; round < 4; ++round) {
    // The loop executes `a` (time base t_obs) and asks for the next chunk 6..12 actions into it.
    sleep_until_ns(a.t_obs_ns + (6 + 2 * round) * P);
    RequestInfo info;
    info.active_id = a.id;
    info.active_t0_ns = a.t_obs_ns;
    ASSERT_TRUE(request_chunk(ch, info, b));
    ASSERT_EQ(b.guidance, Chunk::Guidance::async_prefix);
    ASSERT_GT(b.guide_rows, 0);
    ASSERT_GE(b.guide_delay, 1);
    std::array<float, kMaxHorizon * 14> target{};
    const GuidanceRows g = build_async_guidance(a, a.t_obs_ns, b.t_obs_ns, b.obs_state, b.mode, 1.0, P,
                                                b.guide_delay, b.horizon, target.data());
    ASSERT_EQ(g.rows, b.guide_rows);
    const double eb = prefix_error(b, target.data(), g.delay);
    // The same rows of an unguided chunk (active 0: no guidance), against its own shifted target.
    ASSERT_TRUE(request_chunk(ch, RequestInfo{}, c));
    ASSERT_EQ(c.guidance, Chunk::Guidance::none);
    std::array<float, kMaxHorizon * 14> target_c{};
    build_async_guidance(a, a.t_obs_ns, c.t_obs_ns, c.obs_state, c.mode, 1.0, P, g.delay, c.horizon, target_c.data());
    const double ec = prefix_error(c, target_c.data(), g.delay);
    std::printf("%s round %d: d %d s %d, committed-prefix error guided %.4f vs unguided %.4f (policy units)\n",
                dtype == WeightDtype::bf16 ? "bf16" : "f32", round, g.delay, g.rows, eb, ec);
    worst_guided = std::max(worst_guided, eb);
    worst_unguided = std::max(worst_unguided, ec);
    a = b;
  }
  EXPECT_LT(worst_guided, 0.2 * worst_unguided);
  EXPECT_LT(worst_guided, 0.05);

  // Sync: action 0 toward the held pose.
  RequestInfo hold;
  hold.sync = true;
  hal::DualArmState st{};
  ASSERT_TRUE(rig.arm.read_state(st));
  hold.held = st.measured();
  for (int i = 0; i < 14; ++i) hold.held[static_cast<size_t>(i)] += (i % 7 == 6) ? 0.01 : 0.3;
  ASSERT_TRUE(request_chunk(ch, hold, b));
  ASSERT_EQ(b.guidance, Chunk::Guidance::sync_hold);
  const hal::DualVector t0 = action_to_target(b, 0, 1.0);
  double e0 = 0;
  for (int i = 0; i < 14; ++i) e0 = std::max(e0, std::fabs(t0[static_cast<size_t>(i)] - hold.held[static_cast<size_t>(i)]));
  std::printf("sync: action 0 within %.4f of the held pose\n", e0);
  EXPECT_LT(e0, 0.05);
  EXPECT_TRUE(w.stop());
}
}  // namespace

TEST(RtcModel, GuidedPrefixMatchesTheCommittedActionsF32) { guided_prefix_matches(WeightDtype::f32); }
TEST(RtcModel, GuidedPrefixMatchesTheCommittedActionsBf16) { guided_prefix_matches(WeightDtype::bf16); }

// The tiny synthetic model's chunks are rough inside (consecutive actions differ by up to ~1.7 rad: random weights),
// so the boundary *jump* (last old action → first new action) is dominated by that roughness with or without RTC.
// What RTC controls is the *deviation* of the first new action from the old chunk's action for the same tick.
TEST(RtcModel, AsyncBoundaryDeviationWithRtcIsAtMostHalfOfWithout) {
  double jump[2] = {0, 0}, dev[2] = {0, 0};
  for (int on = 0; on < 2; ++on) {
    Rig rig(WeightDtype::f32);
    ASSERT_TRUE(rig.policy && rig.cams);
    RolloutConfig cfg = short_config(4.0);
    cfg.loop.schedule = ScheduleMode::async;
    cfg.inference.rtc = on == 1;
    Rollout r(*rig.policy, rig.arm, *rig.cams, cfg);
    auto rep = run_with(r);
    ASSERT_TRUE(rep.is_ok()) << rep.message();
    EXPECT_GE(rep->summary.boundaries, 4u);
    jump[on] = rep->summary.max_jump_rad;
    dev[on] = rep->summary.max_deviation_rad;
    std::printf("tiny model, async, rtc %s: %s", on ? "on" : "off", rep->summary.to_text().c_str());
  }
  std::printf("max jump: rtc off %.4f rad, rtc on %.4f rad; max deviation from the old plan: off %.4f, on %.4f rad\n",
              jump[0], jump[1], dev[0], dev[1]);
  EXPECT_LE(dev[1], 0.5 * dev[0]);
}

// ---- RTC under latency outliers ----
//
// The inference thread's latency hook stretches chosen inferences to `factor` times the typical latency (the mean
// of the unstretched ones so far). Without a reaction, the stretched chunk arrives past the delay it was guided
// for and its first executed row lies where the guidance has decayed. The delay estimate (the window's largest
// latency) and the loop's reaction (drop a late guided chunk, re-request) keep the switch on the guided prefix.
namespace {
struct Outliers {
  const Policy* policy = nullptr;
  double factor = 1;
  uint32_t first = 3, every = 4;  // stretched requests: first, first + every, ...
  double typical_sum_ns = 0;
  int typical_n = 0;
  static int64_t hook(void* ctx, uint32_t request) {
    auto& o = *static_cast<Outliers*>(ctx);
    const double ns = static_cast<double>(o.policy->last_timings().total_ns);
    if (request < o.first || (request - o.first) % o.every != 0 || o.typical_n == 0) {
      o.typical_sum_ns += ns;
      ++o.typical_n;
      return 0;
    }
    const double typical = o.typical_sum_ns / o.typical_n;
    return static_cast<int64_t>(std::max(0.0, o.factor * typical - ns));
  }
};

struct OutlierRun {
  double max_deviation = 0;
  uint64_t boundaries = 0, late = 0;
  double typical_ms = 0;
};

OutlierRun run_with_outliers(double factor, int max_late_drops, double duration_s, const std::string& telemetry = {}) {
  OutlierRun out;
  Rig rig(WeightDtype::f32);
  EXPECT_TRUE(rig.policy && rig.cams);
  if (!rig.policy || !rig.cams) return out;
  Outliers o;
  o.policy = rig.policy.get();
  o.factor = factor;
  RolloutConfig cfg = short_config(duration_s);
  cfg.loop.schedule = ScheduleMode::async;
  cfg.loop.max_late_drops = max_late_drops;
  cfg.watchdog.inference_stop_after_ns = 5'000 * MS;  // a 50x outlier holds the arms for a while: not a stall
  cfg.inference.rtc = true;
  cfg.inference.latency_hook = &Outliers::hook;
  cfg.inference.latency_hook_ctx = &o;
  cfg.telemetry_dir = telemetry;
  Rollout r(*rig.policy, rig.arm, *rig.cams, cfg);
  auto rep = run_with(r);
  EXPECT_TRUE(rep.is_ok()) << rep.message();
  if (!rep) return out;
  EXPECT_EQ(rep->summary.stop_reason, StopReason::duration_elapsed);
  out.max_deviation = rep->summary.max_deviation_rad;
  out.boundaries = rep->summary.boundaries;
  out.late = rep->summary.late_chunks;
  out.typical_ms = o.typical_n ? o.typical_sum_ns / o.typical_n * 1e-6 : 0;
  return out;
}
}  // namespace

TEST(RtcModel, OutliersOf2x10x50xKeepTheBoundaryDeviationSmall) {
  for (double factor : {2.0, 10.0, 50.0}) {
    const OutlierRun r = run_with_outliers(factor, LoopConfig{}.max_late_drops, 4.0);
    std::printf("outliers %.0fx (typical %.1f ms): %llu boundaries, %llu late chunks dropped, max deviation %.4f rad\n",
                factor, r.typical_ms, static_cast<unsigned long long>(r.boundaries),
                static_cast<unsigned long long>(r.late), r.max_deviation);
    EXPECT_GE(r.boundaries, 3u);
    EXPECT_LE(r.max_deviation, 0.05) << factor << "x";
  }
}

// The measurement behind docs/deployment.md (§RTC under latency outliers): LEWAM_RTC_OUTLIER_RUNS=N runs each factor
// N times with the reaction (drop and re-request) and without it (execute the late chunk), and prints the worst and
// median deviations. Skipped by default (N runs take N × 24 s).
TEST(RtcModel, OutlierReactionsMeasured) {
  const char* env = std::getenv("LEWAM_RTC_OUTLIER_RUNS");
  const int runs = env ? std::atoi(env) : 0;
  if (runs <= 0) GTEST_SKIP() << "set LEWAM_RTC_OUTLIER_RUNS=N to measure";
  for (double factor : {2.0, 10.0, 50.0}) {
    for (int drops : {0, LoopConfig{}.max_late_drops}) {
      std::vector<double> dev;
      uint64_t late = 0;
      for (int i = 0; i < runs; ++i) {
        const std::string dir = ::testing::TempDir() + "lewam_rtc_outlier_run";
        const OutlierRun r = run_with_outliers(factor, drops, 4.0, dir);
        if (r.max_deviation > 0.05 && drops > 0) {  // kept for a look: chunks.csv, ticks.csv
          const std::string keep = dir + "_" + std::to_string(static_cast<int>(factor)) + "x_" + std::to_string(i);
          std::filesystem::remove_all(keep);
          std::filesystem::rename(dir, keep);
          std::printf("deviation %.4f rad: telemetry in %s\n", r.max_deviation, keep.c_str());
        }
        dev.push_back(r.max_deviation);
        late += r.late;
      }
      std::sort(dev.begin(), dev.end());
      std::printf("MEASURED factor %.0fx, %s: %d runs, max deviation median %.4f, worst %.4f rad, %llu late dropped\n",
                  factor, drops ? "drop + re-request" : "execute late chunk", runs, dev[dev.size() / 2], dev.back(),
                  static_cast<unsigned long long>(late));
    }
  }
}
