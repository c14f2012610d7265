// Hot-path contract: CanTransport::send/receive (seqpacket and memory) and the codec allocate nothing.
// Counts global operator new calls made by this thread inside the measured window.
#include <gtest/gtest.h>

#include <atomic>
#include <cstdlib>
#include <new>

#include "lewam/hal/memory_transport.h"
#include "lewam/hal/piper_codec.h"
#include "lewam/hal/seqpacket_transport.h"

namespace {
thread_local bool g_counting = false;
thread_local long g_allocs = 0;
}  // namespace

#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmismatched-new-delete"
void* operator new(std::size_t n) {
  if (g_counting) ++g_allocs;
  if (void* p = std::malloc(n ? n : 1)) return p;
  throw std::bad_alloc();
}
void operator delete(void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }
#pragma GCC diagnostic pop

using namespace lewam::hal;
using namespace lewam::hal::piper;

namespace {
struct Count {
  Count() {
    g_allocs = 0;
    g_counting = true;
  }
  ~Count() { g_counting = false; }
  long n() const { return g_allocs; }
};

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
  Count c;
  exercise(*p->first, *p->second);
  EXPECT_EQ(c.n(), 0);
}

TEST(HotPathAllocations, MemorySendReceive) {
  auto [a, b] = MemoryTransport::create_pair("alloc");
  exercise(*a, *b);
  Count c;
  exercise(*a, *b);
  EXPECT_EQ(c.n(), 0);
}

TEST(HotPathAllocations, CounterWorks) {
  static int* volatile sink = nullptr;  // keeps the new/delete pair from being elided
  Count c;
  sink = new int(3);
  delete sink;
  EXPECT_EQ(c.n(), 1);
}
