#include "lewam/hal/dual_arm.h"

#include <cmath>
#include <thread>
#include <utility>

#include "lewam/hal/socketcan_transport.h"

namespace lewam::hal {

Status DualArm::validate(const DualArmConfig& c) {
  if (Status s = c.left.limits.validate("left arm configured limits"); !s) return s;
  if (Status s = c.right.limits.validate("right arm configured limits"); !s) return s;
  return Status::ok();
}

Result<std::unique_ptr<DualArm>> DualArm::create(const DualArmConfig& config) {
  if (Status s = validate(config); !s) return s;
  std::array<std::unique_ptr<CanTransport>, 2> links;
  for (int side = 0; side < 2; ++side) {
    SocketCanOptions o;
    o.interface = side == 0 ? config.left_interface : config.right_interface;
    auto t = SocketCanTransport::open(o);
    if (!t) return Status::error(std::string(side == 0 ? "left" : "right") + " arm: " + t.message());
    links[side] = std::move(t).value();
  }
  return create(config, std::move(links));
}

Result<std::unique_ptr<DualArm>> DualArm::create(const DualArmConfig& config,
                                                 std::array<std::unique_ptr<CanTransport>, 2> links,
                                                 std::array<std::unique_ptr<ArmSimulator>, 2> simulators) {
  std::unique_ptr<DualArm> d(new DualArm(config));
  d->sims_ = std::move(simulators);  // from here on the destructor stops them
  DualArmConfig& c = d->cfg_;
  if (c.left.name == "arm") c.left.name = "left";
  if (c.right.name == "arm") c.right.name = "right";
  if (Status s = validate(c); !s) return s;
  const PiperArmConfig* pcfg[2] = {&c.left, &c.right};
  for (int side = 0; side < 2; ++side) {
    if (!links[side]) return Status::error(std::string(side == 0 ? "left" : "right") + " arm: no transport");
  }
  for (int side = 0; side < 2; ++side) {
    d->arms_[side] = std::make_unique<PiperArm>(std::move(links[side]), *pcfg[side]);
    d->ctx_[side] = SideCtx{d.get(), side};
    d->arms_[side]->set_fault_listener(&DualArm::on_fault, &d->ctx_[side]);
  }
  return d;
}

DualArm::~DualArm() {
  if (!shut_down_ && arms_[0] && arms_[1]) {
    Status s = shutdown(StopMode::hold);
    (void)s;
  }
  release_sims();
}

void DualArm::on_fault(void* ctx, const PiperArm&, ArmFault f) {
  auto* c = static_cast<SideCtx*>(ctx);
  DualArm* self = c->self;
  if (self->cfg_.fault_policy != DualFaultPolicy::hold_both) return;
  if (f.cause == FaultCause::other_arm) return;
  PiperArm* other = self->arms_[1 - c->side].get();
  if (!other) return;
  // An operator stop applies to the whole system as itself; anything else holds the other arm as other_arm.
  if (f.cause == FaultCause::operator_stop) other->latch_fault(FaultCause::operator_stop, static_cast<uint32_t>(c->side));
  else other->latch_fault(FaultCause::other_arm, static_cast<uint32_t>(c->side));
}

Status DualArm::start() {
  Status res[2];
  std::thread t([&] { res[0] = arms_[0]->start(); });
  res[1] = arms_[1]->start();
  t.join();
  if (res[0] && res[1]) return Status::ok();
  // One arm could not start: the system cannot run; hold the one that did.
  hold();
  std::string msg = "dual-arm start-up failed:";
  if (!res[0]) msg += " [left] " + res[0].message();
  if (!res[1]) msg += " [right] " + res[1].message();
  return Status::error(msg);
}

bool DualArm::read_state(DualArmState& out) const noexcept {
  bool ok = true;
  uint64_t seq = 0;
  for (int s = 0; s < 2; ++s) {
    ok = arms_[s]->read_state(out.arm[s]) && ok;
    seq += arms_[s]->state_version();
  }
  out.seq = seq;
  return ok;
}

CommandResult DualArm::command(const DualVector& target) noexcept {
  // Validate all 14 values first so a bad half never lets the other half move alone.
  for (int i = 0; i < kDualDof; ++i) {
    if (!std::isfinite(target[i])) {
      const int side = i / kDofPerArm;
      // Let the arm that owns the bad value account for it (counts, latches invalid_target per its config).
      ArmVector a;
      for (int k = 0; k < kDofPerArm; ++k) a[k] = target[side * kDofPerArm + k];
      CommandResult r = arms_[side]->command(a);
      return r == CommandResult::sent ? CommandResult::rejected_non_finite : r;
    }
  }
  const bool both = cfg_.fault_policy == DualFaultPolicy::hold_both;
  if (both) {
    const CommandResult g0 = arms_[0]->gate(), g1 = arms_[1]->gate();
    if (g0 == CommandResult::not_running || g1 == CommandResult::not_running) return CommandResult::not_running;
    if (g0 != CommandResult::sent || g1 != CommandResult::sent) {
      // One side is held or faulted: the other must not move either.
      if (arms_[0]->fault().cause != FaultCause::none || arms_[1]->fault().cause != FaultCause::none) hold();
      return CommandResult::holding;
    }
  }
  if (both) {
    for (int s = 0; s < 2; ++s) {
      const PiperArmConfig& pc = s == 0 ? cfg_.left : cfg_.right;
      if (pc.out_of_range != OutOfRangePolicy::reject) continue;
      const ArmLimits& L = arms_[s]->limits();
      for (int k = 0; k < kDofPerArm; ++k) {
        const double v = target[s * kDofPerArm + k];
        if (v < L.lower[k] || v > L.upper[k]) return CommandResult::rejected_out_of_range;
      }
    }
  }
  CommandResult r[2];
  for (int s = 0; s < 2; ++s) {
    ArmVector a;
    for (int k = 0; k < kDofPerArm; ++k) a[k] = target[s * kDofPerArm + k];
    r[s] = arms_[s]->command(a);
  }
  auto rank = [](CommandResult c) {
    switch (c) {
      case CommandResult::sent: return 0;
      case CommandResult::rejected_out_of_range: return 1;
      case CommandResult::rejected_non_finite: return 2;
      case CommandResult::holding: return 3;
      case CommandResult::not_running: return 4;
    }
    return 4;
  };
  return rank(r[0]) >= rank(r[1]) ? r[0] : r[1];
}

void DualArm::hold() noexcept {
  arms_[0]->hold();
  arms_[1]->hold();
}

void DualArm::latch_fault(FaultCause cause) noexcept {
  arms_[0]->latch_fault(cause, 0);
  arms_[1]->latch_fault(cause, 1);
}

Status DualArm::shutdown(StopMode mode) {
  if (shut_down_) return Status::ok();
  if (!arms_[0] || !arms_[1]) return Status::error("dual-arm shutdown: not created");
  Status res[2];
  std::thread t([&] { res[0] = arms_[0]->shutdown(mode); });
  res[1] = arms_[1]->shutdown(mode);
  t.join();
  shut_down_ = true;
  release_sims();
  if (res[0] && res[1]) return Status::ok();
  std::string msg = "dual-arm shutdown:";
  if (!res[0]) msg += " [left] " + res[0].message();
  if (!res[1]) msg += " [right] " + res[1].message();
  return Status::error(msg);
}

void DualArm::release_sims() {
  for (auto& sim : sims_) {
    if (sim) sim->stop();
  }
}

Limits DualArm::limits() const {
  Limits l;
  for (int s = 0; s < 2; ++s) {
    const ArmLimits& a = arms_[s]->limits();
    for (int k = 0; k < kDofPerArm; ++k) {
      l.lower[s * kDofPerArm + k] = a.lower[k];
      l.upper[s * kDofPerArm + k] = a.upper[k];
      l.max_step[s * kDofPerArm + k] = a.max_step[k];
    }
  }
  return l;
}

Status DualArm::sim_command(Side side, std::string_view line, std::string* reply) {
  const int s = static_cast<int>(side);
  if (sims_[s]) return sims_[s]->command(line, reply);
  return Status::error(std::string("sim_command: the ") + (s == 0 ? "left" : "right") +
                       " arm has no simulator (a real arm on SocketCAN)");
}

}  // namespace lewam::hal
