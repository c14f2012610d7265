// lewam_consumer_arms: what an outside program does with lewam::hal, lewam::hal_sim and lewam::control. Two simulated
// arms (in-process, sim_thread) as a DualArm, started; the safety layer on top refuses a target with a NaN and sends
// the measured pose; then the arms are shut down holding. Exit 0 only if every step did what it should.
#include <cmath>
#include <cstdio>

#include "lewam/control/safety.h"
#include "lewam/hal/sim_dual_arm.h"

namespace {
int fail(const char* what, const lewam::Status& s) {
  std::fprintf(stderr, "lewam_consumer_arms: %s: %s\n", what, s.message().c_str());
  return 1;
}
}  // namespace

int main() {
  lewam::hal::SimDualArmConfig config;
  config.backend = lewam::hal::DualBackend::sim_thread;
  auto created = lewam::hal::create_dual_arm(config);
  if (!created) return fail("create_dual_arm", created.status());
  lewam::hal::DualArm& arms = *created.value();
  if (lewam::Status s = arms.start(); !s) return fail("start", s);
  lewam::hal::DualArmState state;
  if (!arms.read_state(state)) return fail("read_state", lewam::Status::error("no complete state"));

  lewam::control::SafetyLayer safety(arms);
  if (lewam::Status s = safety.init(state.measured()); !s) return fail("safety init", s);
  lewam::hal::DualVector target = state.measured();
  target[3] = NAN;
  const uint16_t refused = safety.submit(target);
  const uint16_t sent = safety.submit(state.measured());
  if (!(refused & lewam::control::kSafetyNonFinite) || (sent & (lewam::control::kSafetyNonFinite |
                                                                 lewam::control::kSafetyHalRefused))) {
    std::fprintf(stderr, "lewam_consumer_arms: safety flags %u (NaN target), %u (measured pose)\n", refused, sent);
    return 1;
  }
  if (lewam::Status s = safety.shutdown(lewam::hal::StopMode::hold); !s) return fail("shutdown", s);
  std::printf("lewam_consumer_arms: %s dual arm started; the safety layer refused a NaN target (flags %u) and sent "
              "the measured pose (flags %u); shut down holding\n",
              lewam::hal::to_string(config.backend), refused, sent);
  return 0;
}
