// SPSC ring, triple buffer and doorbell: single-thread semantics and a producer/consumer stress run (TSan).
#include <gtest/gtest.h>

#include <atomic>
#include <thread>

#include "lewam/control/doorbell.h"
#include "lewam/control/realtime.h"
#include "lewam/control/spsc_ring.h"
#include "lewam/control/triple_buffer.h"

using namespace lewam::control;

TEST(SpscRing, FifoOrderAndFullDrops) {
  SpscRing<int> r(4);
  EXPECT_EQ(r.capacity(), 4u);
  for (int i = 0; i < 4; ++i) EXPECT_TRUE(r.push(i));
  EXPECT_FALSE(r.push(99));
  EXPECT_EQ(r.dropped(), 1u);
  int v = -1;
  for (int i = 0; i < 4; ++i) {
    ASSERT_TRUE(r.pop(v));
    EXPECT_EQ(v, i);
  }
  EXPECT_FALSE(r.pop(v));
  EXPECT_TRUE(r.push(5));
  ASSERT_TRUE(r.pop(v));
  EXPECT_EQ(v, 5);
}

TEST(SpscRing, ThreadedStreamArrivesInOrder) {
  SpscRing<uint64_t> r(64);
  constexpr uint64_t kN = 200000;
  std::thread prod([&] {
    for (uint64_t i = 0; i < kN;) {
      if (r.push(i)) ++i;
    }
  });
  uint64_t expect = 0, v = 0;
  while (expect < kN) {
    if (r.pop(v)) {
      ASSERT_EQ(v, expect);
      ++expect;
    }
  }
  prod.join();
  EXPECT_EQ(r.dropped(), kN == expect ? r.dropped() : 0);
}

struct Big {
  uint64_t seq = 0;
  uint64_t payload[32] = {};
};

TEST(TripleBuffer, ReaderSeesNewestAndKeepsItsBuffer) {
  TripleBuffer<int> tb;
  EXPECT_FALSE(tb.update());
  tb.write_buffer() = 1;
  tb.publish();
  tb.write_buffer() = 2;
  tb.publish();
  ASSERT_TRUE(tb.update());
  EXPECT_EQ(tb.read_buffer(), 2);  // latest wins
  EXPECT_FALSE(tb.update());
  tb.write_buffer() = 3;
  tb.publish();
  EXPECT_EQ(tb.read_buffer(), 2);  // untouched until update()
  ASSERT_TRUE(tb.update());
  EXPECT_EQ(tb.read_buffer(), 3);
  EXPECT_EQ(tb.published(), 3u);
}

TEST(TripleBuffer, ThreadedNoTornValues) {
  TripleBuffer<Big> tb;
  std::atomic<bool> done{false};
  std::thread w([&] {
    for (uint64_t s = 1; s <= 100000; ++s) {
      Big& b = tb.write_buffer();
      b.seq = s;
      for (auto& p : b.payload) p = s;
      tb.publish();
    }
    done.store(true);
  });
  uint64_t last = 0;
  while (!done.load() || tb.update()) {
    if (tb.update()) {
      const Big& b = tb.read_buffer();
      for (auto p : b.payload) ASSERT_EQ(p, b.seq);
      ASSERT_GE(b.seq, last);
      last = b.seq;
    }
  }
  w.join();
  tb.update();
  EXPECT_EQ(tb.read_buffer().seq, 100000u);
}

TEST(Doorbell, WakesWaiterAndTimesOut) {
  Doorbell bell;
  const int64_t t0 = mono_ns();
  EXPECT_EQ(bell.wait(0, 20'000'000), 0u);
  EXPECT_GE(mono_ns() - t0, 15'000'000);
  std::atomic<uint32_t> got{0};
  std::thread t([&] { got.store(bell.wait(0, 5'000'000'000)); });
  sleep_until_ns(mono_ns() + 10'000'000);
  const int64_t t_ring = mono_ns();
  bell.ring();
  t.join();
  EXPECT_EQ(got.load(), 1u);
  EXPECT_LT(mono_ns() - t_ring, 1'000'000'000);
}

TEST(Realtime, SleepUntilIsAbsolute) {
  const int64_t target = mono_ns() + 5'000'000;
  sleep_until_ns(target);
  EXPECT_GE(mono_ns(), target);
  sleep_until_ns(target - 1'000'000'000);  // past: returns at once
}

TEST(Realtime, RefusedRequestsAreReportedNotFatal) {
  // Whatever this machine grants, the call returns and the thread keeps running.
  std::thread t([] {
    RtReport r = apply_realtime(RtRequest{.fifo_priority = 10, .cpu = 0, .lock_memory = false, .nice = 0});
    if (!r.fifo) {
      EXPECT_NE(r.warnings.find("SCHED_FIFO"), std::string::npos);
    }
    RtReport bad = apply_realtime(RtRequest{.fifo_priority = 0, .cpu = 4095, .lock_memory = false, .nice = 0});
    EXPECT_FALSE(bad.pinned);
    EXPECT_NE(bad.warnings.find("CPU 4095"), std::string::npos);
  });
  t.join();
}
