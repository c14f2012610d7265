// The control loop thread allocates nothing after start-up: the allocation counter (tests/common/alloc_counter.h)
// counts what the loop thread allocates from its first tick on (the tick hook marks the thread) during a full
// rollout; and the inference thread allocates nothing per request with the monitor and the chunk screening on.
#include <gtest/gtest.h>

#include <atomic>

#include "alloc_counter.h"
#include "lewam/control/fake_arm_system.h"
#include "rollout_fixture.h"

using namespace lewam;
using namespace lewam::control;
using namespace lewam::test;

namespace {
std::atomic<uint32_t> g_ticks{0};
void hook(void*, uint32_t tick) {
  alloc::count_this_thread(true);  // from the first tick on, everything on this thread is counted
  g_ticks.store(tick + 1, std::memory_order_relaxed);
  if (tick == 3) {  // one deliberate allocation proves the counter sees this thread
    int* volatile p = new int(3);
    delete p;
  }
}
}  // namespace

namespace {
void run_and_count(ScheduleMode mode) {
  alloc::reset();
  g_ticks.store(0);
  FakePolicyConfig pc;
  pc.latency_ns = 100'000'000;
  pc.chunk_offset = 0.05;  // guidance has something to do
  FakePolicy policy(pc);
  FakeArmConfig ac;
  ac.initial = pc.base;
  FakeArmSystem arm(ac);
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  RolloutConfig cfg = short_config(mode == ScheduleMode::sync ? 3.0 : 2.0);
  cfg.loop.schedule = mode;
  cfg.loop.tick_hook = &hook;
  // Exercise every branch: chunks arrive, actions get clamped, a hold happens, and the stop path runs.
  Rollout r(policy, arm, *cams, cfg);
  const uint64_t before = alloc::total();
  auto rep = run_with(r);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  EXPECT_GT(g_ticks.load(), 50u);
  EXPECT_GE(rep->summary.chunks_used, 2u);
  const uint64_t loop_allocs = alloc::counted();
  EXPECT_GT(alloc::total(), before);  // the counter works (start-up and the writer thread allocate)
  EXPECT_EQ(loop_allocs, 1u) << "the control loop thread allocated after its first tick (1 = the test's own)";
  EXPECT_GE(rep->summary.guided_chunks, 1u);
  if (mode == ScheduleMode::sync) {
    EXPECT_GT(rep->summary.settle_ticks, 0u);
    EXPECT_GT(rep->summary.sync_wait_ticks, 0u);
  }
  std::printf("%s: loop thread allocations after start-up: %llu over %u ticks (1 is the test's deliberate one)\n",
              to_string(mode), static_cast<unsigned long long>(loop_allocs), g_ticks.load());
}
}  // namespace

// Async with RTC guidance (the default auto schedule stays async at 100 ms).
TEST(LoopAllocations, NoneAfterStartUp) { run_and_count(ScheduleMode::automatic); }

// Sync: settling, the sync wait, chunks from action 0, the held-pose guidance.
TEST(LoopAllocations, NoneAfterStartUpInSyncMode) { run_and_count(ScheduleMode::sync); }

// The inference thread allocates nothing per request either, with the world-model monitor (score, future pass) and
// the chunk screening (limits and geometry) on: the latency hook, called on that thread after each infer(), marks it.
namespace {
int64_t mark_worker(void*, uint32_t) {
  alloc::count_this_thread(true);
  return 0;
}
}  // namespace

TEST(LoopAllocations, InferenceThreadNoneWithMonitorAndScreening) {
  alloc::reset();
  FakePolicyConfig pc;
  pc.latency_ns = 60'000'000;
  pc.world_model = true;
  FakePolicy policy(pc);
  FakeArmConfig ac;
  ac.initial = pc.base;
  FakeArmSystem arm(ac);
  ASSERT_TRUE(arm.start().is_ok());
  auto cams = synthetic_cameras();
  ASSERT_TRUE(cams);
  RolloutConfig cfg = short_config(2.5);
  cfg.safety.geometry = geometry::GeometryConfig{};
  cfg.inference.monitor.mode = MonitorMode::log;
  cfg.inference.latency_hook = &mark_worker;
  Rollout r(policy, arm, *cams, cfg);
  auto rep = run_with(r);
  ASSERT_TRUE(rep.is_ok()) << rep.message();
  EXPECT_GE(rep->summary.monitor_scored, 2u);
  EXPECT_GE(policy.futures(), 2u);
  EXPECT_EQ(alloc::counted(), 0u) << "the inference thread allocated while handling requests";
}
