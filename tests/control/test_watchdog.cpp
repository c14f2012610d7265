// Watchdog state machine with a fake clock: every trigger, its bound and its reference time.
#include <gtest/gtest.h>

#include <cstdint>
#include <limits>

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

// A bad number never switches a watchdog off. Zero, negative (and, through lewam-run's seconds → ns
// conversion, NaN or 1e-12 s) thresholds once disabled the watchdog (`cfg_.X > 0 &&`); now each takes its default.
TEST(Watchdog, NonPositiveThresholdsFallBackToTheDefaultsInsteadOfDisabling) {
  for (int64_t bad : {int64_t{0}, int64_t{-5}, INT64_MIN}) {
    WatchdogConfig c;
    c.rollout_cap_ns = c.first_chunk_timeout_ns = c.inference_stop_after_ns = c.feedback_stale_ns = c.camera_stale_ns =
        bad;
    c.duration_ns = bad;
    c.sync_wait_p90_factor = bad == 0 ? std::numeric_limits<double>::quiet_NaN() : -1.0;
    const WatchdogConfig s = sanitized(c), d{};
    EXPECT_EQ(s.rollout_cap_ns, 180'000 * MS);
    EXPECT_EQ(s.first_chunk_timeout_ns, d.first_chunk_timeout_ns);
    EXPECT_EQ(s.inference_stop_after_ns, d.inference_stop_after_ns);
    EXPECT_EQ(s.feedback_stale_ns, d.feedback_stale_ns);
    EXPECT_EQ(s.camera_stale_ns, d.camera_stale_ns);
    EXPECT_EQ(s.duration_ns, 0);  // no planned end: the cap still ends the rollout
    EXPECT_EQ(s.sync_wait_p90_factor, 2.0);
    Watchdog w(c);
    EXPECT_EQ(w.config().rollout_cap_ns, 180'000 * MS);

    // Each watchdog still fires. The cap:
    w.start(T0);
    WatchdogResult r;
    int64_t t = T0;
    for (; t <= T0 + 200'000 * MS; t += 33 * MS)
      if ((r = w.evaluate(healthy(t))).verdict == Verdict::stop) break;
    EXPECT_EQ(r.reason, StopReason::rollout_cap) << bad;
    EXPECT_LT(t, T0 + 180'000 * MS + 33 * MS);
    // Stale feedback:
    Watchdog f(c);
    f.start(T0);
    WatchdogInputs in = healthy(T0 + 1000 * MS);
    in.feedback_stamp_ns[1] = in.now_ns - 151 * MS;
    EXPECT_EQ(f.evaluate(in).reason, StopReason::feedback_stale) << bad;
    // No first chunk:
    Watchdog g(c);
    g.start(T0);
    WatchdogInputs first = healthy(T0 + 10'001 * MS);
    first.any_chunk = first.have_action = false;
    EXPECT_EQ(g.evaluate(first).reason, StopReason::first_chunk_timeout) << bad;
    // Inference overdue (queue empty for longer than 1 s):
    Watchdog h(c);
    h.start(T0);
    WatchdogInputs empty = healthy(T0 + 100 * MS);
    empty.have_action = false;
    h.evaluate(empty);
    empty = healthy(T0 + 1101 * MS);
    empty.have_action = false;
    EXPECT_EQ(h.evaluate(empty).reason, StopReason::inference_overdue) << bad;
    // Cameras stale (300 ms) → the camera_stale event:
    Watchdog k(c);
    k.start(T0);
    WatchdogInputs cam = healthy(T0 + 1000 * MS);
    cam.camera_oldest_stamp_ns = cam.now_ns - 301 * MS;
    const WatchdogResult kr = k.evaluate(cam);
    EXPECT_TRUE(kr.camera_stale) << bad;
  }
}
