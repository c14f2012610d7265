// Test helpers: a PiperArm wired to an in-process FakePiperArm over a SOCK_SEQPACKET socketpair, plus a tap on the
// simulator's side that decodes every command frame the simulated arm receives.
#pragma once

#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <functional>
#include <memory>
#include <mutex>
#include <thread>
#include <vector>

#include "lewam/hal/fake_piper.h"
#include "lewam/hal/piper_arm.h"
#include "lewam/hal/piper_codec.h"
#include "lewam/hal/seqpacket_transport.h"

namespace lewam::hal::test {

inline void sleep_ms(double ms) { std::this_thread::sleep_for(std::chrono::microseconds(static_cast<int64_t>(ms * 1000))); }

// Wraps the simulator's transport: every frame the simulated arm receives passes through `on_rx` first.
class TapTransport final : public CanTransport {
 public:
  explicit TapTransport(CanTransport& inner) : inner_(inner) {}
  SendResult send(const CanFrame& f) noexcept override { return inner_.send(f); }
  RecvResult receive(int64_t timeout_ns) noexcept override {
    RecvResult r = inner_.receive(timeout_ns);
    if (r.kind == RecvKind::frame) {
      std::lock_guard<std::mutex> lk(mu_);
      frames_.push_back({r.stamp_ns, r.frame});
    }
    return r;
  }
  void shutdown() noexcept override { inner_.shutdown(); }
  TransportStats stats() const noexcept override { return inner_.stats(); }
  const char* name() const noexcept override { return inner_.name(); }

  struct Rx {
    int64_t stamp;
    CanFrame frame;
  };
  std::vector<Rx> frames() const {
    std::lock_guard<std::mutex> lk(mu_);
    return frames_;
  }
  size_t count_ids(uint32_t lo, uint32_t hi, int64_t after_ns = 0) const {
    std::lock_guard<std::mutex> lk(mu_);
    size_t n = 0;
    for (const Rx& r : frames_)
      if (r.frame.std_id() >= lo && r.frame.std_id() <= hi && r.stamp > after_ns) ++n;
    return n;
  }

 private:
  CanTransport& inner_;
  mutable std::mutex mu_;
  std::vector<Rx> frames_;
};

// Short timeouts so failing start-ups stay within a test's few seconds; watchdog thresholds are the WatchdogConfig
// defaults (docs/piper-protocol.md §10).
inline PiperArmConfig fast_config() {
  PiperArmConfig c;
  c.name = "test";
  c.enable_timeout_ns = 1'000'000'000;
  c.gripper_enable_timeout_ns = 500'000'000;
  c.mode_timeout_ns = 300'000'000;
  c.rest_timeout_ns = 4'000'000'000;
  c.disable_timeout_ns = 1'000'000'000;
  return c;
}

struct SimArm {
  std::unique_ptr<SeqpacketTransport> driver_end, sim_end;
  std::unique_ptr<TapTransport> tap;
  std::unique_ptr<FakePiperArm> fake;
  std::unique_ptr<PiperArm> arm;

  explicit SimArm(PiperArmConfig cfg = fast_config(), FakePiperConfig fcfg = {}) {
    auto pair = SeqpacketTransport::create_pair("test");
    if (!pair) {
      ADD_FAILURE() << pair.message();
      return;
    }
    driver_end = std::move(pair.value().first);
    sim_end = std::move(pair.value().second);
    tap = std::make_unique<TapTransport>(*sim_end);
    fake = std::make_unique<FakePiperArm>(*tap, fcfg);
    fake->start();
    arm = std::make_unique<PiperArm>(*driver_end, cfg);
  }
  ~SimArm() {
    if (arm) {
      Status s = arm->shutdown(StopMode::hold);
      (void)s;
    }
    arm.reset();
    if (fake) fake->stop();
    if (sim_end) sim_end->shutdown();
  }
  std::string cmd(const std::string& line) { return fake->handle_command(line); }
  // Wait (at most 1 s) until the simulated arm has received every frame the driver sent so far.
  bool drain() {
    for (int k = 0; k < 1000; ++k) {
      if (tap->frames().size() >= driver_end->stats().frames_sent) return true;
      sleep_ms(1);
    }
    return false;
  }
};

template <class Pred>
bool eventually(Pred pred, double timeout_ms = 1000) {
  const int64_t end = monotonic_ns() + static_cast<int64_t>(timeout_ms * 1e6);
  while (!pred()) {
    if (monotonic_ns() > end) return pred();
    sleep_ms(1);
  }
  return true;
}

// Poll until the arm latched a fault or `timeout_ms` passed, while optionally streaming `target` at 30 Hz.
// Returns the latched fault (cause none on timeout).
inline ArmFault wait_fault(PiperArm& arm, double timeout_ms, const ArmVector* stream = nullptr) {
  const int64_t end = monotonic_ns() + static_cast<int64_t>(timeout_ms * 1e6);
  int64_t next_cmd = monotonic_ns();
  while (monotonic_ns() < end) {
    ArmFault f = arm.fault();
    if (f.cause != FaultCause::none) return f;
    if (stream && monotonic_ns() >= next_cmd) {
      (void)arm.command(*stream);
      next_cmd += 33'333'333;
    }
    sleep_ms(0.2);
  }
  return arm.fault();
}

inline ArmVector measured(const PiperArm& arm) {
  ArmState s;
  arm.read_state(s);
  ArmVector v;
  for (int j = 0; j < kJointsPerArm; ++j) v[j] = s.q[j];
  v[kJointsPerArm] = s.gripper_m;
  return v;
}

}  // namespace lewam::hal::test
