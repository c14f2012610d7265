// DualArm from the production driver alone (this test links lewam_hal, not the simulator): the arms on transports the
// caller made, with and without an ArmSimulator at the far end. What DualArm owes a simulator: commands forwarded,
// stop() once the arms are shut down, destruction after the arms, and the same when create() fails.
#include <gtest/gtest.h>

#include <algorithm>
#include <array>
#include <memory>
#include <string>
#include <utility>
#include <vector>

#include "lewam/hal/dual_arm.h"
#include "lewam/hal/memory_transport.h"

// The production driver exports its own headers and the core's, none of the simulator's (hal/sim/include).
#if __has_include("lewam/hal/fake_piper.h") || __has_include("lewam/hal/sim_dual_arm.h")
#error "lewam_hal must not put the simulator headers on its users' include path"
#endif

namespace lewam::hal {
namespace {

// Records what DualArm does to it; `log` outlives it.
class RecordingSimulator final : public ArmSimulator {
 public:
  RecordingSimulator(std::string name, std::vector<std::string>& log) : name_(std::move(name)), log_(log) {}
  ~RecordingSimulator() override { log_.push_back(name_ + " destroyed"); }
  Status command(std::string_view line, std::string* reply) override {
    log_.push_back(name_ + " command " + std::string(line));
    if (line == "bad") return Status::error(name_ + ": error: unknown command");
    if (reply) *reply = "ok " + name_;
    return Status::ok();
  }
  void stop() override { log_.push_back(name_ + " stop"); }

 private:
  std::string name_;
  std::vector<std::string>& log_;
};

// Two links whose far ends the test keeps (nothing answers on them: the arms are never started).
struct Links {
  std::array<std::unique_ptr<CanTransport>, 2> driver;
  std::array<std::unique_ptr<MemoryTransport>, 2> far;
  Links() {
    for (int s = 0; s < 2; ++s) {
      auto [a, b] = MemoryTransport::create_pair(s == 0 ? "left" : "right");
      driver[s] = std::move(a);
      far[s] = std::move(b);
    }
  }
};

TEST(DualArmLinks, RealArmsHaveNoSimulator) {
  Links l;
  auto r = DualArm::create(DualArmConfig{}, std::move(l.driver));
  ASSERT_TRUE(r) << r.message();
  DualArm& d = *r.value();
  EXPECT_FALSE(d.simulated());
  EXPECT_EQ(d.simulator(Side::left), nullptr);
  EXPECT_EQ(d.arm(Side::left).config().name, "left");  // default "arm" names become left / right
  EXPECT_EQ(d.arm(Side::right).config().name, "right");
  std::string reply = "untouched";
  Status st = d.sim_command(Side::right, "snapshot", &reply);
  ASSERT_FALSE(st);
  EXPECT_NE(st.message().find("right arm has no simulator"), std::string::npos) << st.message();
  EXPECT_EQ(reply, "untouched");
}

TEST(DualArmLinks, MissingTransportIsAClearError) {
  Links l;
  l.driver[1].reset();
  auto r = DualArm::create(DualArmConfig{}, std::move(l.driver));
  ASSERT_FALSE(r);
  EXPECT_EQ(r.message(), "right arm: no transport");
}

TEST(DualArmLinks, CommandsGoToThatArmsSimulatorWhichOutlivesTheArms) {
  std::vector<std::string> log;
  {
    Links l;
    std::array<std::unique_ptr<ArmSimulator>, 2> sims = {std::make_unique<RecordingSimulator>("L", log),
                                                          std::make_unique<RecordingSimulator>("R", log)};
    auto r = DualArm::create(DualArmConfig{}, std::move(l.driver), std::move(sims));
    ASSERT_TRUE(r) << r.message();
    DualArm& d = *r.value();
    EXPECT_TRUE(d.simulated());
    std::string reply;
    ASSERT_TRUE(d.sim_command(Side::right, "snapshot", &reply));
    EXPECT_EQ(reply, "ok R");
    Status bad = d.sim_command(Side::left, "bad");
    ASSERT_FALSE(bad);
    EXPECT_EQ(bad.message(), "L: error: unknown command");
    EXPECT_EQ(log, (std::vector<std::string>{"R command snapshot", "L command bad"}));
    log.clear();
  }  // never started: the destructor stops both simulators, then destroys them after the arms
  ASSERT_GE(log.size(), 4u);
  EXPECT_EQ(log[0], "L stop");
  EXPECT_EQ(log[1], "R stop");
  EXPECT_EQ(std::count(log.begin(), log.end(), "L destroyed"), 1);
  EXPECT_EQ(std::count(log.begin(), log.end(), "R destroyed"), 1);
}

TEST(DualArmLinks, FailedCreateStopsAndDestroysTheSimulators) {
  std::vector<std::string> log;
  Links l;
  DualArmConfig c;
  c.right.limits.lower[3] = c.right.limits.upper[3];  // degenerate range: refused
  std::array<std::unique_ptr<ArmSimulator>, 2> sims = {std::make_unique<RecordingSimulator>("L", log),
                                                        std::make_unique<RecordingSimulator>("R", log)};
  auto r = DualArm::create(c, std::move(l.driver), std::move(sims));
  ASSERT_FALSE(r);
  EXPECT_NE(r.message().find("right arm configured limits"), std::string::npos) << r.message();
  EXPECT_EQ(log, (std::vector<std::string>{"L stop", "R stop", "R destroyed", "L destroyed"}));
  EXPECT_FALSE(DualArm::validate(c));
  EXPECT_TRUE(DualArm::validate(DualArmConfig{}));
}

}  // namespace
}  // namespace lewam::hal
