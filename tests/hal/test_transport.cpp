// Transports: error-frame decoding (synthetic frames), errno classification, SocketCAN open failure and filter rules,
// memory and SOCK_SEQPACKET semantics (timeouts measured, shutdown wake-up, peer close, error frames, injected send
// failures).
#include <gtest/gtest.h>

#include <linux/can.h>
#include <linux/can/error.h>
#include <linux/can/netlink.h>
#include <linux/if_link.h>
#include <linux/rtnetlink.h>
#include <net/if.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/un.h>
#include <unistd.h>

#include <cerrno>
#include <cstdio>
#include <chrono>
#include <cstring>
#include <atomic>
#include <thread>
#include <vector>
#include <algorithm>

#include "lewam/hal/can_link_info.h"
#include "lewam/hal/memory_transport.h"
#include "lewam/hal/seqpacket_transport.h"
#include "lewam/hal/sim_link.h"
#include "lewam/hal/socketcan_transport.h"

using namespace lewam::hal;

namespace {
constexpr int64_t kMs = 1'000'000;
// Slack for "returns within the timeout + a small bound" on a loaded 2-core CI box (sanitizers, qemu).
constexpr int64_t kSlackNs = 30 * kMs;

CanFrame data_frame(uint32_t id, uint8_t b0 = 0) {
  CanFrame f = make_frame(id);
  f.data[0] = b0;
  return f;
}
}  // namespace

// ------------------------------------------------------------------------------------------- error frames --
TEST(ErrorFrames, BusOff) {
  CanFrame f;
  f.id = CAN_ERR_FLAG | CAN_ERR_BUSOFF;
  f.len = CAN_ERR_DLC;
  LinkEvent ev;
  ASSERT_TRUE(decode_error_frame(f, ev));
  EXPECT_TRUE(ev.has(kEvBusOff));
  EXPECT_FALSE(ev.has(kEvErrorPassive));
  EXPECT_EQ(ev.raw_id, f.id);
}

TEST(ErrorFrames, ControllerPassiveWarningOverflowActive) {
  CanFrame f;
  f.id = CAN_ERR_FLAG | CAN_ERR_CRTL | CAN_ERR_CNT;
  f.len = 8;
  f.data[1] = CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_WARNING;
  f.data[6] = 100;
  f.data[7] = 130;
  LinkEvent ev;
  ASSERT_TRUE(decode_error_frame(f, ev));
  EXPECT_TRUE(ev.has(kEvErrorPassive));
  EXPECT_TRUE(ev.has(kEvErrorWarning));
  EXPECT_TRUE(ev.has(kEvCounters));
  EXPECT_FALSE(ev.has(kEvRxOverflow));
  EXPECT_EQ(ev.tx_errors, 100);
  EXPECT_EQ(ev.rx_errors, 130);
  f.data[1] = CAN_ERR_CRTL_RX_OVERFLOW;
  ASSERT_TRUE(decode_error_frame(f, ev));
  EXPECT_TRUE(ev.has(kEvRxOverflow));
  EXPECT_FALSE(ev.has(kEvErrorPassive));
  f.data[1] = CAN_ERR_CRTL_TX_OVERFLOW;
  ASSERT_TRUE(decode_error_frame(f, ev));
  EXPECT_TRUE(ev.has(kEvTxOverflow));
  f.data[1] = CAN_ERR_CRTL_ACTIVE;
  ASSERT_TRUE(decode_error_frame(f, ev));
  EXPECT_TRUE(ev.has(kEvErrorActive));
  EXPECT_FALSE(ev.has(kEvErrorPassive));
}

TEST(ErrorFrames, AckLostArbProtocolTransceiverRestarted) {
  CanFrame f;
  f.id = CAN_ERR_FLAG | CAN_ERR_ACK | CAN_ERR_LOSTARB | CAN_ERR_PROT | CAN_ERR_TRX | CAN_ERR_RESTARTED |
         CAN_ERR_TX_TIMEOUT | CAN_ERR_BUSERROR;
  f.len = 8;
  f.data[2] = CAN_ERR_PROT_STUFF;
  f.data[3] = CAN_ERR_PROT_LOC_ACK;
  f.data[4] = CAN_ERR_TRX_CANH_NO_WIRE;
  LinkEvent ev;
  ASSERT_TRUE(decode_error_frame(f, ev));
  for (uint32_t b : {kEvAckError, kEvLostArbitration, kEvProtocol, kEvTransceiver, kEvRestarted, kEvTxTimeout,
                     kEvBusError})
    EXPECT_TRUE(ev.has(b)) << b;
  EXPECT_FALSE(ev.has(kEvBusOff));
  EXPECT_EQ(ev.prot_type, CAN_ERR_PROT_STUFF);
  EXPECT_EQ(ev.prot_location, CAN_ERR_PROT_LOC_ACK);
  EXPECT_EQ(ev.transceiver, CAN_ERR_TRX_CANH_NO_WIRE);
  char text[200];
  format_event(ev, text, sizeof text);
  EXPECT_NE(std::strstr(text, "ack_error"), nullptr);
  EXPECT_NE(std::strstr(text, "lost_arbitration"), nullptr);
}

TEST(ErrorFrames, DataFrameIsNotAnErrorFrame) {
  LinkEvent ev;
  EXPECT_FALSE(decode_error_frame(data_frame(0x2A1), ev));
}

TEST(ErrorFrames, MakersRoundTrip) {
  LinkEvent ev;
  ASSERT_TRUE(decode_error_frame(make_bus_off_frame(), ev));
  EXPECT_EQ(ev.bits, kEvBusOff);
  ASSERT_TRUE(decode_error_frame(make_error_passive_frame(140, 5), ev));
  EXPECT_TRUE(ev.has(kEvErrorPassive));
  EXPECT_EQ(ev.tx_errors, 140);
  ASSERT_TRUE(decode_error_frame(make_ack_error_frame(), ev));
  EXPECT_EQ(ev.bits, kEvAckError);
  ASSERT_TRUE(decode_error_frame(make_rx_overflow_frame(), ev));
  EXPECT_EQ(ev.bits, kEvRxOverflow);
  ASSERT_TRUE(decode_error_frame(make_error_active_frame(), ev));
  EXPECT_EQ(ev.bits, kEvErrorActive);
  // The kernel's class value for bus-off, independent of our maker:
  EXPECT_EQ(make_bus_off_frame().id, CAN_ERR_FLAG | 0x40u);
}

// ---------------------------------------------------------------------------------------------- errno map --
TEST(SendErrno, Classification) {
  EXPECT_EQ(classify_send_errno(ENOBUFS), SendStatus::no_buffer_space);
  EXPECT_EQ(classify_send_errno(ENETDOWN), SendStatus::link_down);
  EXPECT_EQ(classify_send_errno(EPIPE), SendStatus::link_down);
  EXPECT_EQ(classify_send_errno(EAGAIN), SendStatus::would_block);
  EXPECT_EQ(classify_send_errno(EIO), SendStatus::other_error);
  EXPECT_EQ(classify_send_errno(0), SendStatus::ok);
}

// ----------------------------------------------------------------------------------------------- SocketCAN --
TEST(SocketCan, OpenFailsCleanlyWithoutAfCan) {
  if (SocketCanTransport::af_can_available()) GTEST_SKIP() << "AF_CAN exists here; this checks the no-AF_CAN path";
  auto r = SocketCanTransport::open(SocketCanOptions{"can_left"});
  ASSERT_FALSE(r.is_ok());
  EXPECT_NE(r.message().find("AF_CAN is not available"), std::string::npos) << r.message();
  EXPECT_NE(r.message().find("can_left"), std::string::npos) << r.message();
}

TEST(SocketCan, ErrorMessageNamesTheCause) {
  EXPECT_NE(af_can_error_message(EAFNOSUPPORT, "can0").find("AF_CAN is not available"), std::string::npos);
  EXPECT_EQ(af_can_error_message(EACCES, "can0").find("AF_CAN is not available"), std::string::npos);
}

TEST(SocketCan, RefusesEmptyInterfaceName) {
  auto r = SocketCanTransport::open(SocketCanOptions{""});
  ASSERT_FALSE(r.is_ok());
  EXPECT_NE(r.message().find("all interfaces is refused"), std::string::npos) << r.message();
}

TEST(SocketCan, OpensVcanWhereAvailable) {
  if (!SocketCanTransport::af_can_available()) GTEST_SKIP() << "no AF_CAN on this machine (EAFNOSUPPORT)";
  auto r = SocketCanTransport::open(SocketCanOptions{"vcan0"});
  if (!r) GTEST_SKIP() << r.message();
  EXPECT_EQ((*r)->receive(0).kind, RecvKind::timeout);
}

TEST(SocketCan, FilterSetMatchesTheKernelRule) {
  for (uint32_t id : {0x2A1u, 0x2A5u, 0x2A8u, 0x251u, 0x256u, 0x261u, 0x266u, 0x473u, 0x47Cu, 0x476u, 0x4AFu, 0x150u,
                      0x151u, 0x155u, 0x159u, 0x15Fu})
    EXPECT_TRUE(piper_filter_accepts(id)) << std::hex << id;
  for (uint32_t id : {0x000u, 0x121u, 0x160u, 0x2B1u, 0x3A1u, 0x4A0u, 0x4B0u, 0x7FFu})
    EXPECT_FALSE(piper_filter_accepts(id)) << std::hex << id;
  // RTR and extended frames never pass (the flags are in every mask).
  EXPECT_FALSE(piper_filter_accepts(0x2A1u | kCanRtrFlag));
  EXPECT_FALSE(piper_filter_accepts(0x2A1u | kCanEffFlag));
  const uint32_t m = piper_error_mask();
  EXPECT_TRUE(m & CAN_ERR_BUSOFF);
  EXPECT_TRUE(m & CAN_ERR_CRTL);
  EXPECT_TRUE(m & CAN_ERR_ACK);
  EXPECT_TRUE(m & CAN_ERR_LOSTARB);
  EXPECT_FALSE(m & CAN_ERR_BUSERROR);
}

TEST(SocketCan, ReceiveClassification) {
  RecvResult out;
  RxDrop why;
  const CanFrame f = data_frame(0x2A5);
  ASSERT_TRUE(classify_received(f, 16, false, 42, out, why));
  EXPECT_EQ(out.kind, RecvKind::frame);
  EXPECT_EQ(out.stamp_ns, 42);
  EXPECT_FALSE(classify_received(data_frame(0x155), 16, true, 0, out, why));  // MSG_CONFIRM: our own echo
  EXPECT_EQ(why, RxDrop::own_echo);
  EXPECT_FALSE(classify_received(f, 72, false, 0, out, why));  // a CAN FD sized record
  EXPECT_EQ(why, RxDrop::malformed);
  ASSERT_TRUE(classify_received(make_bus_off_frame(), 16, false, 7, out, why));
  EXPECT_EQ(out.kind, RecvKind::event);
  EXPECT_TRUE(out.event.has(kEvBusOff));
}

// ------------------------------------------------------------------------------------------ shared semantics --
// Run the same semantic checks on both sim back ends (0 = memory, 1 = seqpacket).

class LinkSemantics : public ::testing::TestWithParam<int> {
 protected:
  void SetUp() override {
    if (GetParam() == 0) {
      auto [a, b] = MemoryTransport::create_pair("m");
      a_ = std::move(a);
      b_ = std::move(b);
    } else {
      auto p = SeqpacketTransport::create_pair("s");
      ASSERT_TRUE(p.is_ok()) << p.message();
      a_ = std::move(p->first);
      b_ = std::move(p->second);
    }
  }
  std::unique_ptr<CanTransport> a_, b_;
};

TEST_P(LinkSemantics, FramesArriveInOrderWithMonotonicStamps) {
  for (uint8_t i = 0; i < 50; ++i) ASSERT_TRUE(a_->send(data_frame(0x2A5, i)).ok());
  int64_t last = 0;
  for (uint8_t i = 0; i < 50; ++i) {
    const RecvResult r = b_->receive(100 * kMs);
    ASSERT_EQ(r.kind, RecvKind::frame);
    EXPECT_EQ(r.frame.id, 0x2A5u);
    EXPECT_EQ(r.frame.data[0], i);
    EXPECT_GE(r.stamp_ns, last);
    last = r.stamp_ns;
  }
  EXPECT_EQ(b_->receive(0).kind, RecvKind::timeout);
  EXPECT_EQ(a_->stats().frames_sent, 50u);
  EXPECT_EQ(b_->stats().frames_received, 50u);
}

TEST_P(LinkSemantics, TimeoutOnSilentLinkIsAccurate) {
  // Never early; the fastest of 7 within 20 ms + 5 ms and the median within 20 ms + kSlackNs (scheduling noise on a
  // shared CI box is external; a systematic delay, e.g. coarse polling, fails both); never hanging (< 20 + 250 ms).
  std::vector<int64_t> dts;
  for (int i = 0; i < 7; ++i) {
    const int64_t t0 = monotonic_ns();
    const RecvResult r = b_->receive(20 * kMs);
    const int64_t dt = monotonic_ns() - t0;
    EXPECT_EQ(r.kind, RecvKind::timeout);
    EXPECT_GE(dt, 20 * kMs - kMs / 2) << "returned early";
    EXPECT_LE(dt, 270 * kMs) << "took " << dt / 1e6 << " ms";
    dts.push_back(dt);
  }
  std::sort(dts.begin(), dts.end());
  EXPECT_LE(dts[0], 25 * kMs) << "fastest " << dts[0] / 1e6 << " ms";
  EXPECT_LE(dts[3], 20 * kMs + kSlackNs) << "median " << dts[3] / 1e6 << " ms";
  RecordProperty("median_20ms_timeout_us", static_cast<int>(dts[3] / 1000));
  const int64_t t0 = monotonic_ns();
  EXPECT_EQ(b_->receive(0).kind, RecvKind::timeout);
  EXPECT_LE(monotonic_ns() - t0, 50 * kMs);
}

TEST_P(LinkSemantics, ErrorFramesArriveAsEvents) {
  ASSERT_TRUE(a_->send(make_bus_off_frame()).ok());
  ASSERT_TRUE(a_->send(make_error_passive_frame()).ok());
  ASSERT_TRUE(a_->send(data_frame(0x2A1)).ok());
  RecvResult r = b_->receive(100 * kMs);
  ASSERT_EQ(r.kind, RecvKind::event);
  EXPECT_TRUE(r.event.has(kEvBusOff));
  r = b_->receive(100 * kMs);
  ASSERT_EQ(r.kind, RecvKind::event);
  EXPECT_TRUE(r.event.has(kEvErrorPassive));
  r = b_->receive(100 * kMs);
  ASSERT_EQ(r.kind, RecvKind::frame);
  EXPECT_EQ(b_->stats().error_frames, 2u);
}

TEST_P(LinkSemantics, InjectedSendFailuresViaControlRecord) {
  ASSERT_TRUE(b_->send(make_sim_fail_sends(SendStatus::no_buffer_space, 3, 0)).ok());
  // a's receiver consumes the record (never returned) ...
  EXPECT_EQ(a_->receive(50 * kMs).kind, RecvKind::timeout);
  // ... and a's next 3 sends fail with ENOBUFS.
  for (int i = 0; i < 3; ++i) {
    const SendResult s = a_->send(data_frame(0x155));
    EXPECT_EQ(s.status, SendStatus::no_buffer_space);
    EXPECT_EQ(s.sys_errno, ENOBUFS);
  }
  EXPECT_TRUE(a_->send(data_frame(0x155)).ok());
  EXPECT_EQ(a_->stats().send_failures, 3u);
  // duration form: fail for 300 ms after the record is applied
  ASSERT_TRUE(b_->send(make_sim_fail_sends(SendStatus::link_down, 0, 300)).ok());
  const int64_t t0 = monotonic_ns();  // the 300 ms window starts after this
  EXPECT_EQ(a_->receive(0).kind, RecvKind::timeout);  // applies the record (already queued)
  const SendResult first = a_->send(data_frame(0x155));
  EXPECT_EQ(first.status, SendStatus::link_down);
  EXPECT_EQ(first.sys_errno, ENETDOWN);
  while (!a_->send(data_frame(0x155)).ok()) {
    ASSERT_LT(monotonic_ns() - t0, 3000 * kMs);
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
  EXPECT_GE(monotonic_ns() - t0, 300 * kMs);
}

TEST_P(LinkSemantics, PeerCloseReadsAsLinkDownThenClosed) {
  ASSERT_TRUE(a_->send(data_frame(0x2A1)).ok());
  a_->shutdown();
  RecvResult r = b_->receive(100 * kMs);
  ASSERT_EQ(r.kind, RecvKind::frame);  // queued data is still delivered
  r = b_->receive(100 * kMs);
  ASSERT_EQ(r.kind, RecvKind::event);
  EXPECT_TRUE(r.event.has(kEvLinkDown));
  EXPECT_EQ(b_->receive(100 * kMs).kind, RecvKind::closed);
  EXPECT_EQ(b_->send(data_frame(0x155)).status, SendStatus::link_down);
  EXPECT_EQ(a_->send(data_frame(0x155)).status, SendStatus::closed);
}

TEST_P(LinkSemantics, ShutdownWakesABlockedReceiver) {
  RecvKind got = RecvKind::timeout;
  std::atomic<int64_t> returned_at{0};
  std::thread t([&] {
    got = b_->receive(-1).kind;
    returned_at = monotonic_ns();
  });
  std::this_thread::sleep_for(std::chrono::milliseconds(30));
  const int64_t t0 = monotonic_ns();
  b_->shutdown();
  t.join();
  EXPECT_EQ(got, RecvKind::closed);
  // The receiver must have stayed blocked until the shutdown (a thread that starts late under load still
  // satisfies this; one that returned on its own does not).
  EXPECT_GE(returned_at.load(), t0) << "receive(-1) returned before shutdown()";
  EXPECT_LE(monotonic_ns() - t0, 500 * kMs) << "shutdown did not wake the receiver promptly";
  b_->shutdown();  // idempotent
}

TEST_P(LinkSemantics, ConcurrentSendAndReceive) {
  constexpr int kN = 3000;
  std::thread tx([&] {
    for (int i = 0; i < kN;) {
      if (a_->send(data_frame(0x251, static_cast<uint8_t>(i))).ok())
        ++i;
      else
        std::this_thread::sleep_for(std::chrono::microseconds(100));
    }
  });
  int got = 0;
  while (got < kN) {
    const RecvResult r = b_->receive(500 * kMs);
    ASSERT_EQ(r.kind, RecvKind::frame);
    EXPECT_EQ(r.frame.data[0], static_cast<uint8_t>(got));
    ++got;
  }
  tx.join();
}

TEST_P(LinkSemantics, RejectsOversizedFrames) {
  CanFrame f = data_frame(0x155);
  f.len = 9;
  EXPECT_EQ(a_->send(f).status, SendStatus::invalid_frame);
}

INSTANTIATE_TEST_SUITE_P(Backends, LinkSemantics, ::testing::Values(0, 1),
                         [](const auto& info) { return info.param == 0 ? "memory" : "seqpacket"; });

// --------------------------------------------------------------------------------------------- memory-only --
TEST(MemoryTransport, ManualClockAndLocalInjection) {
  int64_t clock = 1000;
  auto [a, b] = MemoryTransport::create_pair("m", 4, [&] { return clock; });
  ASSERT_TRUE(a->send(data_frame(0x2A1)).ok());
  clock = 2000;
  const RecvResult r = b->receive(0);
  ASSERT_EQ(r.kind, RecvKind::frame);
  EXPECT_EQ(r.stamp_ns, 2000);
  // local injection: 2 failures, then for 500 ns of the manual clock
  a->fail_sends(SendStatus::no_buffer_space, 2, 500);
  EXPECT_EQ(a->send(data_frame(0x155)).status, SendStatus::no_buffer_space);
  EXPECT_EQ(a->send(data_frame(0x155)).status, SendStatus::no_buffer_space);
  EXPECT_EQ(a->send(data_frame(0x155)).status, SendStatus::no_buffer_space);  // still inside 500 ns
  clock = 2600;
  EXPECT_TRUE(a->send(data_frame(0x155)).ok());
  // capacity 4: the 5th queued frame would block
  for (int i = 0; i < 3; ++i) EXPECT_TRUE(a->send(data_frame(0x155)).ok());
  EXPECT_EQ(a->send(data_frame(0x155)).status, SendStatus::would_block);
  EXPECT_EQ(b->pending(), 4u);
  LinkEvent ev;
  ev.bits = kEvAckError;
  b->inject_event(ev);
  const RecvResult e = b->receive(0);
  ASSERT_EQ(e.kind, RecvKind::event);
  EXPECT_TRUE(e.event.has(kEvAckError));
}

// ------------------------------------------------------------------------------------------ seqpacket-only --
TEST(SeqpacketTransport, AdoptRejectsNonSeqpacket) {
  int fds[2];
  ASSERT_EQ(::socketpair(AF_UNIX, SOCK_STREAM, 0, fds), 0);
  auto r = SeqpacketTransport::adopt(fds[0]);
  EXPECT_FALSE(r.is_ok());
  EXPECT_NE(r.message().find("SOCK_SEQPACKET"), std::string::npos) << r.message();
  ::close(fds[1]);
  EXPECT_FALSE(SeqpacketTransport::adopt(-1).is_ok());
}

TEST(SeqpacketTransport, MalformedRecordsAreDroppedAndCounted) {
  auto fds = SeqpacketTransport::make_socketpair();
  ASSERT_TRUE(fds.is_ok());
  auto t = SeqpacketTransport::adopt(fds->first);
  ASSERT_TRUE(t.is_ok());
  const char junk[5] = {1, 2, 3, 4, 5};
  ASSERT_EQ(::send(fds->second, junk, sizeof junk, 0), 5);
  CanFrame f = data_frame(0x2A8, 9);
  ASSERT_EQ(::send(fds->second, &f, sizeof f, 0), 16);
  const RecvResult r = (*t)->receive(100 * kMs);
  ASSERT_EQ(r.kind, RecvKind::frame);
  EXPECT_EQ(r.frame.data[0], 9);
  EXPECT_EQ((*t)->stats().malformed, 1u);
  ::close(fds->second);
}

TEST(SeqpacketTransport, NamedSocketListenConnect) {
  const std::string path = "/tmp/lewam_hal_test_" + std::to_string(::getpid()) + ".sock";
  // connect() before the listener exists retries until it appears
  std::unique_ptr<SeqpacketTransport> client;
  std::thread c([&] {
    auto r = SeqpacketTransport::connect(path, 2000 * kMs);
    ASSERT_TRUE(r.is_ok()) << r.message();
    client = std::move(*r);
  });
  std::this_thread::sleep_for(std::chrono::milliseconds(20));
  auto l = SeqpacketListener::listen(path);
  ASSERT_TRUE(l.is_ok()) << l.message();
  auto server = (*l)->accept(2000 * kMs);
  ASSERT_TRUE(server.is_ok()) << server.message();
  c.join();
  ASSERT_TRUE(client);
  ASSERT_TRUE(client->send(data_frame(0x471, 7)).ok());
  const RecvResult r = (*server)->receive(100 * kMs);
  ASSERT_EQ(r.kind, RecvKind::frame);
  EXPECT_EQ(r.frame.id, 0x471u);
  EXPECT_FALSE(SeqpacketTransport::connect("/tmp/lewam_no_such_socket_x", 20 * kMs).is_ok());
  EXPECT_FALSE((*l)->accept(10 * kMs).is_ok());
}

TEST(SeqpacketTransport, FullPeerBufferIsWouldBlockNotABlock) {
  auto p = SeqpacketTransport::create_pair("full");
  ASSERT_TRUE(p.is_ok());
  const int64_t t0 = monotonic_ns();
  SendResult last;
  for (int i = 0; i < 100000; ++i) {
    last = p->first->send(data_frame(0x2A1));
    if (!last.ok()) break;
  }
  EXPECT_EQ(last.status, SendStatus::would_block);
  EXPECT_LT(monotonic_ns() - t0, 2000 * kMs);
}

// ------------------------------------------------------------------------------------------- CAN link info --
namespace {
// Build an RTM_NEWLINK message by hand (RTA macros), like the kernel's answer for a gs_usb can0.
struct NlBuilder {
  alignas(nlmsghdr) uint8_t buf[1024] = {};
  size_t len = NLMSG_HDRLEN + NLMSG_ALIGN(sizeof(ifinfomsg));
  rtattr* put(unsigned type, const void* data, size_t n) {
    auto* a = reinterpret_cast<rtattr*>(buf + len);
    a->rta_type = static_cast<unsigned short>(type);
    a->rta_len = static_cast<unsigned short>(RTA_LENGTH(n));
    if (n) std::memcpy(RTA_DATA(a), data, n);
    len += RTA_ALIGN(a->rta_len);
    return a;
  }
  rtattr* begin(unsigned type) { return put(type, nullptr, 0); }
  void end(rtattr* a) { a->rta_len = static_cast<unsigned short>(buf + len - reinterpret_cast<uint8_t*>(a)); }
  void finish(int ifindex, unsigned flags) {
    auto* h = reinterpret_cast<nlmsghdr*>(buf);
    h->nlmsg_len = static_cast<uint32_t>(len);
    h->nlmsg_type = RTM_NEWLINK;
    auto* i = reinterpret_cast<ifinfomsg*>(buf + NLMSG_HDRLEN);
    i->ifi_index = ifindex;
    i->ifi_flags = flags;
  }
};
}  // namespace

TEST(CanLinkInfo, ParsesARealCanDeviceAnswer) {
  NlBuilder b;
  b.put(IFLA_IFNAME, "can_left", 9);
  rtattr* li = b.begin(IFLA_LINKINFO);
  b.put(IFLA_INFO_KIND, "can", 4);
  rtattr* data = b.begin(IFLA_INFO_DATA);
  can_bittiming bt{};
  bt.bitrate = 1000000;
  b.put(IFLA_CAN_BITTIMING, &bt, sizeof bt);
  const uint32_t st = CAN_STATE_ERROR_PASSIVE;
  b.put(IFLA_CAN_STATE, &st, sizeof st);
  const uint32_t rms = 100;
  b.put(IFLA_CAN_RESTART_MS, &rms, sizeof rms);
  can_berr_counter bc{130, 7};
  b.put(IFLA_CAN_BERR_COUNTER, &bc, sizeof bc);
  b.end(data);
  b.end(li);
  b.finish(5, IFF_UP | IFF_RUNNING);
  CanLinkInfo info;
  ASSERT_TRUE(parse_link_message(b.buf, b.len, info));
  EXPECT_EQ(info.name, "can_left");
  EXPECT_EQ(info.ifindex, 5);
  EXPECT_TRUE(info.up);
  EXPECT_EQ(info.kind, "can");
  EXPECT_TRUE(info.has_bitrate);
  EXPECT_EQ(info.bitrate, 1000000u);
  EXPECT_EQ(info.state, CanState::error_passive);
  EXPECT_EQ(info.restart_ms, 100u);
  EXPECT_EQ(info.tx_errors, 130);
  EXPECT_EQ(info.rx_errors, 7);
  EXPECT_TRUE(check_can_link(info).is_ok());
  info.bitrate = 500000;
  const lewam::Status s = check_can_link(info);
  ASSERT_FALSE(s.is_ok());
  EXPECT_NE(s.message().find("500000"), std::string::npos) << s.message();
  info.bitrate = 1000000;
  info.state = CanState::bus_off;
  EXPECT_NE(check_can_link(info).message().find("BUS-OFF"), std::string::npos);
  info.up = false;
  EXPECT_NE(check_can_link(info).message().find("DOWN"), std::string::npos);
  // truncated / wrong type
  EXPECT_FALSE(parse_link_message(b.buf, 8, info));
  reinterpret_cast<nlmsghdr*>(b.buf)->nlmsg_type = RTM_DELLINK;
  EXPECT_FALSE(parse_link_message(b.buf, b.len, info));
}

TEST(CanLinkInfo, VcanSkipsBitrate) {
  CanLinkInfo v;
  v.name = "vcan0";
  v.up = true;
  v.kind = "vcan";
  EXPECT_TRUE(check_can_link(v).is_ok());
  v.kind = "";
  EXPECT_FALSE(check_can_link(v).is_ok());  // e.g. lo or eth0: not a CAN device
}

TEST(CanLinkInfo, QueriesTheKernel) {
  auto lo = query_can_link("lo");
  ASSERT_TRUE(lo.is_ok()) << lo.message();
  EXPECT_EQ(lo->name, "lo");
  EXPECT_TRUE(lo->up);
  EXPECT_FALSE(lo->has_bitrate);
  EXPECT_FALSE(check_can_link(*lo).is_ok());
  auto none = query_can_link("can_nosuch0");
  ASSERT_FALSE(none.is_ok());
  EXPECT_NE(none.message().find("no such interface"), std::string::npos);
}

// recv() returns 0 for a zero-length SEQPACKET record too. A live peer's empty record is a malformed
// frame (counted, skipped), not a closed link; the real close still reads as link down.
TEST(SeqpacketTransport, ZeroLengthRecordIsMalformedNotLinkDown) {
  auto fds = SeqpacketTransport::make_socketpair();
  ASSERT_TRUE(fds.is_ok());
  auto t = SeqpacketTransport::adopt(fds->first);
  ASSERT_TRUE(t.is_ok());
  ASSERT_EQ(::send(fds->second, "", 0, 0), 0);
  ASSERT_EQ(::send(fds->second, "", 0, 0), 0);
  CanFrame f = data_frame(0x2A8, 4);
  ASSERT_EQ(::send(fds->second, &f, sizeof f, 0), 16);
  RecvResult r = (*t)->receive(100 * kMs);
  ASSERT_EQ(r.kind, RecvKind::frame);
  EXPECT_EQ(r.frame.data[0], 4);
  EXPECT_EQ((*t)->stats().malformed, 2u);
  ASSERT_EQ(::send(fds->second, "", 0, 0), 0);
  EXPECT_EQ((*t)->receive(30 * kMs).kind, RecvKind::timeout);  // still up
  ::close(fds->second);
  r = (*t)->receive(100 * kMs);
  ASSERT_EQ(r.kind, RecvKind::event);
  EXPECT_TRUE(r.event.has(kEvLinkDown));
}

// listen() replaces only a stale socket; a regular file or a live socket at the path is refused and kept.
TEST(SeqpacketTransport, ListenReplacesOnlyAStaleSocket) {
  const std::string path = "/tmp/lewam_hal_stale_" + std::to_string(::getpid()) + ".sock";
  ::unlink(path.c_str());
  {  // a regular file
    FILE* f = std::fopen(path.c_str(), "w");
    ASSERT_TRUE(f);
    std::fputs("keep me", f);
    std::fclose(f);
    auto l = SeqpacketListener::listen(path);
    ASSERT_FALSE(l.is_ok());
    EXPECT_NE(l.message().find("exists and is not a socket"), std::string::npos) << l.message();
    struct stat st {};
    ASSERT_EQ(::stat(path.c_str(), &st), 0);
    EXPECT_TRUE(S_ISREG(st.st_mode));
    ::unlink(path.c_str());
  }
  {  // a live socket (absolute and relative spellings)
    auto live = SeqpacketListener::listen(path);
    ASSERT_TRUE(live.is_ok()) << live.message();
    auto again = SeqpacketListener::listen(path);
    ASSERT_FALSE(again.is_ok());
    EXPECT_NE(again.message().find("is a live socket"), std::string::npos) << again.message();
    char cwd[4096];
    ASSERT_TRUE(::getcwd(cwd, sizeof cwd));
    ASSERT_EQ(::chdir("/tmp"), 0);
    auto rel = SeqpacketListener::listen(path.substr(5));
    ASSERT_EQ(::chdir(cwd), 0);
    EXPECT_FALSE(rel.is_ok());
    // The live listener still works (a connect() probe would have been accepted as its one client).
    std::thread c([&] { (void)SeqpacketTransport::connect(path, 1000 * kMs); });
    EXPECT_TRUE((*live)->accept(1000 * kMs).is_ok());
    c.join();
  }  // destroyed: its own socket file is removed
  struct stat st {};
  EXPECT_NE(::lstat(path.c_str(), &st), 0);
  {  // a stale socket: bound, then the process "died" without unlinking
    const int s = ::socket(AF_UNIX, SOCK_SEQPACKET, 0);
    sockaddr_un a{};
    a.sun_family = AF_UNIX;
    std::memcpy(a.sun_path, path.c_str(), path.size() + 1);
    ASSERT_EQ(::bind(s, reinterpret_cast<sockaddr*>(&a), sizeof a), 0);
    ::close(s);
    auto l = SeqpacketListener::listen(path);
    EXPECT_TRUE(l.is_ok()) << l.message();
  }
}
