// Hot-path contract: CanTransport::send/receive (seqpacket and memory) and the codec allocate nothing.
// Counts the allocations made by this thread inside the measured window (tests/common/alloc_counter.h).
#include <gtest/gtest.h>

#include "alloc_counter.h"
#include "lewam/hal/memory_transport.h"
#include "lewam/hal/piper_codec.h"
#include "lewam/hal/seqpacket_transport.h"

using namespace lewam::hal;
using namespace lewam::hal::piper;
using lewam::test::alloc::Window;

namespace {
void exercise(CanTransport& a, CanTransport& b) {
  for (int i = 0; i < 200; ++i) {
    ASSERT_TRUE(a.send(encode(JointCtrl{static_cast<uint8_t>(i % 3), {0.1 * i, -0.2}})).ok());
    const RecvResult r = b.receive(100'000'000);
    ASSERT_EQ(r.kind, RecvKind::frame);
    const DecodeResult d = decode(r.frame);
    ASSERT_TRUE(d.ok());
  }
  ASSERT_TRUE(a.send(make_bus_off_frame()).ok());
  ASSERT_EQ(b.receive(100'000'000).kind, RecvKind::event);
  ASSERT_EQ(b.receive(0).kind, RecvKind::timeout);
  ASSERT_EQ(b.receive(1'000'000).kind, RecvKind::timeout);
}
}  // namespace

TEST(HotPathAllocations, SeqpacketSendReceiveAndCodec) {
  auto p = SeqpacketTransport::create_pair("alloc");
  ASSERT_TRUE(p.is_ok());
  exercise(*p->first, *p->second);  // warm-up
  Window w;
  exercise(*p->first, *p->second);
  EXPECT_EQ(w.count(), 0u);
}

TEST(HotPathAllocations, MemorySendReceive) {
  auto [a, b] = MemoryTransport::create_pair("alloc");
  exercise(*a, *b);
  Window w;
  exercise(*a, *b);
  EXPECT_EQ(w.count(), 0u);
}

TEST(HotPathAllocations, CounterWorks) {
  static int* volatile sink = nullptr;  // keeps the new/delete pair from being elided
  Window w;
  sink = new int(3);
  delete sink;
  EXPECT_EQ(w.count(), 1u);
}
