// Watchdog state machine with a fake clock: every trigger, its bound and its reference time.
#include <gtest/gtest.h>

#include "lewam/control/watchdog.h"

using namespace lewam;
using namespace lewam::control;

namespace {
constexpr int64_t MS = 1'000'000;
constexpr int64_t T0 = 1'000'000 * MS;

WatchdogInputs healthy(int64_t now) {
  WatchdogInputs in;
  in.now_ns = now;
  in.have_action = true;
  in.any_chunk = true;
  in.state_read = true;
  in.feedback_stamp_ns = {now - 3 * MS, now - 2 * MS};
  in.camera_oldest_stamp_ns = now - 20 * MS;
  return in;
}
WatchdogConfig cfg() {
  WatchdogConfig c;
  c.rollout_cap_ns = 3000 * MS;
  c.inference_stop_after_ns = 500 * MS;
  c.feedback_stale_ns = 100 * MS;
  c.camera_stale_ns = 300 * MS;
  c.first_chunk_timeout_ns = 2000 * MS;
  return c;
}
}  // namespace

TEST(Watchdog, RunsWhileHealthy) {
  Watchdog w(cfg());
  w.start(T0);
  for (int64_t t = T0; t < T0 + 2000 * MS; t += 33 * MS) {
    WatchdogResult r = w.evaluate(healthy(t));
    ASSERT_EQ(r.verdict, Verdict::run);
    ASSERT_EQ(r.num_events, 0);
  }
}

TEST(Watchdog, RolloutCapStopsAtTheFirstTickPastTheCap) {
  Watchdog w(cfg());
  w.start(T0);
  int64_t t = T0;
  WatchdogResult r;
  for (; t < T0 + 10'000 * MS; t += 33 * MS) {
    r = w.evaluate(healthy(t));
    if (r.verdict == Verdict::stop) break;
  }
  EXPECT_EQ(r.reason, StopReason::rollout_cap);
  EXPECT_GE(t, T0 + 3000 * MS);
  EXPECT_LT(t, T0 + 3000 * MS + 33 * MS);
  EXPECT_EQ(r.reference_ns, T0 + 3000 * MS);
  // Sticky.
  EXPECT_EQ(w.evaluate(healthy(t + 33 * MS)).verdict, Verdict::stop);
}

TEST(Watchdog, InferenceOverdueHoldsThenStops) {
  Watchdog w(cfg());
  w.start(T0);
  EXPECT_EQ(w.evaluate(healthy(T0)).verdict, Verdict::run);
  const int64_t empty_at = T0 + 100 * MS;
  WatchdogInputs in = healthy(empty_at);
  in.have_action = false;
  WatchdogResult r = w.evaluate(in);
  EXPECT_EQ(r.verdict, Verdict::hold);
  ASSERT_EQ(r.num_events, 1);
  EXPECT_EQ(r.events[0].kind, WatchdogEventKind::inference_hold);
  int64_t t = empty_at;
  for (; t < empty_at + 2000 * MS; t += 33 * MS) {
    in = healthy(t);
    in.have_action = false;
    r = w.evaluate(in);
    if (r.verdict == Verdict::stop) break;
    ASSERT_EQ(r.verdict, Verdict::hold);
  }
  EXPECT_EQ(r.reason, StopReason::inference_overdue);
  EXPECT_EQ(r.reference_ns, empty_at);
  EXPECT_GE(t - empty_at, 500 * MS);
  EXPECT_LT(t - empty_at, 500 * MS + 33 * MS);
}

TEST(Watchdog, ResumesWhenAChunkArrivesInTime) {
  Watchdog w(cfg());
  w.start(T0);
  WatchdogInputs in = healthy(T0 + 10 * MS);
  in.have_action = false;
  EXPECT_EQ(w.evaluate(in).verdict, Verdict::hold);
  WatchdogResult r = w.evaluate(healthy(T0 + 400 * MS));
  EXPECT_EQ(r.verdict, Verdict::run);
  ASSERT_EQ(r.num_events, 1);
  EXPECT_EQ(r.events[0].kind, WatchdogEventKind::inference_resumed);
  in = healthy(T0 + 800 * MS);  // a new empty period starts its own timer
  in.have_action = false;
  EXPECT_EQ(w.evaluate(in).verdict, Verdict::hold);
  in = healthy(T0 + 1200 * MS);
  in.have_action = false;
  EXPECT_EQ(w.evaluate(in).verdict, Verdict::hold);
  in = healthy(T0 + 1300 * MS);
  in.have_action = false;
  EXPECT_EQ(w.evaluate(in).verdict, Verdict::stop);
}

TEST(Watchdog, FeedbackStaleStopsWithTheLastFeedbackAsReference) {
  Watchdog w(cfg());
  w.start(T0);
  const int64_t last = T0 + 500 * MS;
  WatchdogResult r;
  int64_t t = last;
  for (; t < last + 1000 * MS; t += 33 * MS) {
    WatchdogInputs in = healthy(t);
    in.feedback_stamp_ns[1] = last;  // right arm goes silent
    r = w.evaluate(in);
    if (r.verdict == Verdict::stop) break;
  }
  EXPECT_EQ(r.reason, StopReason::feedback_stale);
  EXPECT_EQ(r.arm, 1);
  EXPECT_EQ(r.reference_ns, last);
  EXPECT_GT(t - last, 100 * MS);
  EXPECT_LE(t - last, 100 * MS + 33 * MS);
  EXPECT_TRUE(is_arm_stop(r.reason));
}

TEST(Watchdog, ArmFaultStopsAtOnce) {
  Watchdog w(cfg());
  w.start(T0);
  WatchdogInputs in = healthy(T0 + 50 * MS);
  in.fault[0] = hal::FaultCause::arm_status;
  in.fault_since_ns[0] = T0 + 40 * MS;
  WatchdogResult r = w.evaluate(in);
  EXPECT_EQ(r.verdict, Verdict::stop);
  EXPECT_EQ(r.reason, StopReason::arm_fault);
  EXPECT_EQ(r.fault, hal::FaultCause::arm_status);
  EXPECT_EQ(r.reference_ns, T0 + 40 * MS);
}

TEST(Watchdog, OperatorStopHasPriority) {
  Watchdog w(cfg());
  w.start(T0);
  WatchdogInputs in = healthy(T0 + 50 * MS);
  in.operator_stop = true;
  in.operator_stop_ns = T0 + 45 * MS;
  in.have_action = false;
  WatchdogResult r = w.evaluate(in);
  EXPECT_EQ(r.reason, StopReason::operator_stop);
  EXPECT_EQ(r.reference_ns, T0 + 45 * MS);
  EXPECT_FALSE(is_arm_stop(r.reason));
}

TEST(Watchdog, CameraStaleIsAnEventThenTheDrainedQueueStops) {
  Watchdog w(cfg());
  w.start(T0);
  const int64_t last_frame = T0 + 100 * MS;
  WatchdogInputs in = healthy(T0 + 350 * MS);
  in.camera_oldest_stamp_ns = last_frame;
  WatchdogResult r = w.evaluate(in);
  EXPECT_EQ(r.verdict, Verdict::run);  // the queue still has actions
  EXPECT_EQ(r.num_events, 0);
  in = healthy(T0 + 420 * MS);
  in.camera_oldest_stamp_ns = last_frame;
  r = w.evaluate(in);
  EXPECT_TRUE(r.camera_stale);
  ASSERT_EQ(r.num_events, 1);
  EXPECT_EQ(r.events[0].kind, WatchdogEventKind::camera_stale);
  EXPECT_EQ(r.events[0].reference_ns, last_frame);
  auto stale_empty = [&](int64_t t) {
    WatchdogInputs x = healthy(t);
    x.camera_oldest_stamp_ns = last_frame;
    x.have_action = false;
    return x;
  };
  EXPECT_EQ(w.evaluate(stale_empty(T0 + 600 * MS)).verdict, Verdict::hold);
  r = w.evaluate(stale_empty(T0 + 1100 * MS));
  EXPECT_EQ(r.verdict, Verdict::stop);
  EXPECT_EQ(r.reason, StopReason::camera_stale);
}

TEST(Watchdog, FirstChunkTimeoutAndDuration) {
  WatchdogConfig c = cfg();
  c.duration_ns = 1000 * MS;
  Watchdog w(c);
  w.start(T0);
  WatchdogInputs in = healthy(T0 + 500 * MS);
  in.any_chunk = false;
  in.have_action = false;
  EXPECT_EQ(w.evaluate(in).verdict, Verdict::hold);  // waiting for the first chunk is not overdue
  in = healthy(T0 + 1000 * MS);
  WatchdogResult r = w.evaluate(in);
  EXPECT_EQ(r.reason, StopReason::duration_elapsed);

  Watchdog w2(cfg());
  w2.start(T0);
  in = healthy(T0 + 2000 * MS);
  in.any_chunk = false;
  in.have_action = false;
  EXPECT_EQ(w2.evaluate(in).reason, StopReason::first_chunk_timeout);
}
