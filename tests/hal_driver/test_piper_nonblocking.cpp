// command() and read_state() never block: no voluntary context switch inside them, and within the stated bound
// (1 ms) when the bus goes silent or the peer stops draining; the worst observed call durations are printed.
#include <gtest/gtest.h>

#include <sys/resource.h>
#include <sys/time.h>

#include <algorithm>

#include "sim_fixture.h"

namespace lewam::hal::test {
namespace {

constexpr double kBoundMs = 1.0;

// A call blocks if the thread sleeps inside it: that is a VOLUNTARY context switch (getrusage RUSAGE_THREAD
// ru_nvcsw). Preemption by the scheduler on a loaded machine is an involuntary one (ru_nivcsw) and says nothing
// about the driver. So: (1) no call may switch voluntarily (it never waits for anything), and (2) calls that were
// not preempted must finish within the bound (2% allowance for hypervisor steal / interrupts on a shared VM).
struct Worst {
  double command_ms = 0, read_ms = 0;  // worst wall time of calls that were not preempted
  double command_any_ms = 0;           // worst wall time including preempted calls (reported only)
  int calls = 0, over = 0, voluntary = 0, preempted = 0;
};

template <class F>
double timed(F&& f, Worst& w, bool& preempted) {
  rusage r0, r1;
  ::getrusage(RUSAGE_THREAD, &r0);
  const int64_t a = monotonic_ns();
  f();
  const int64_t b = monotonic_ns();
  ::getrusage(RUSAGE_THREAD, &r1);
  if (r1.ru_nvcsw != r0.ru_nvcsw) ++w.voluntary;
  preempted = r1.ru_nivcsw != r0.ru_nivcsw;
  if (preempted) ++w.preempted;
  return (b - a) / 1e6;
}

void call_both(PiperArm& arm, const ArmVector& t, Worst& w) {
  ArmState st;
  bool p1 = false, p2 = false;
  const double c = timed([&] { (void)arm.command(t); }, w, p1);
  const double r = timed([&] { (void)arm.read_state(st); }, w, p2);
  w.command_any_ms = std::max(w.command_any_ms, c);
  if (!p1) w.command_ms = std::max(w.command_ms, c);
  if (!p2) w.read_ms = std::max(w.read_ms, r);
  if ((!p1 && c > kBoundMs) || (!p2 && r > kBoundMs)) ++w.over;
  ++w.calls;
}

void check(const Worst& w) {
  EXPECT_EQ(w.voluntary, 0) << "a call slept / blocked";
  EXPECT_LE(w.over, std::max(1, w.calls / 50)) << w.over << " of " << w.calls << " calls above " << kBoundMs << " ms";
}

Worst hammer(PiperArm& arm, const ArmVector& t, double duration_ms) {
  Worst w;
  const int64_t end = monotonic_ns() + static_cast<int64_t>(duration_ms * 1e6);
  while (monotonic_ns() < end) {
    call_both(arm, t, w);
    sleep_ms(2);
  }
  return w;
}

TEST(PiperNonBlocking, SilentBus) {
  SimArm s;
  ASSERT_TRUE(s.arm->start());
  const ArmVector t = measured(*s.arm);
  ASSERT_EQ(s.cmd("silence all"), "ok");
  Worst w = hammer(*s.arm, t, 400);  // spans the stale threshold: before and after the fault
  EXPECT_EQ(s.arm->fault().cause, FaultCause::feedback_stale);
  std::printf("[measured] silent bus: %d calls, worst command() %.3f ms, worst read_state() %.3f ms (not preempted; %d preempted, worst "
              "incl. preempted %.3f ms), %d voluntary switches, %d above the %.1f ms bound\n",
              w.calls, w.command_ms, w.read_ms, w.preempted, w.command_any_ms, w.voluntary, w.over, kBoundMs);
  check(w);
}

TEST(PiperNonBlocking, PeerStopsDraining) {
  SimArm s;
  ASSERT_TRUE(s.arm->start());
  const ArmVector t = measured(*s.arm);
  s.fake->stop();  // nobody reads the socket any more: sends hit EAGAIN once the buffer is full
  Worst w;
  const int64_t end = monotonic_ns() + 400'000'000;
  while (monotonic_ns() < end && s.arm->fault().cause == FaultCause::none) call_both(*s.arm, t, w);
  for (int k = 0; k < 20; ++k) call_both(*s.arm, t, w);  // and after the fault
  const ArmFault f = s.arm->fault();
  EXPECT_TRUE(f.cause == FaultCause::write_failed || f.cause == FaultCause::feedback_stale) << to_string(f.cause);
  std::printf("[measured] peer not draining: %d calls until %s, worst command() %.3f ms, worst read_state() %.3f ms (not "
              "preempted; %d preempted), %d voluntary switches, %d above the bound\n",
              w.calls, to_string(f.cause), w.command_ms, w.read_ms, w.preempted, w.voluntary, w.over);
  check(w);
}

}  // namespace
}  // namespace lewam::hal::test
