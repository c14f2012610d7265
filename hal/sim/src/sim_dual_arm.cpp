#include "lewam/hal/sim_dual_arm.h"

#include <unistd.h>

#include <climits>
#include <utility>

#include "lewam/hal/fake_piper_process.h"
#include "lewam/hal/seqpacket_transport.h"

namespace lewam::hal {

namespace {

const char* side_name(int side) { return side == 0 ? "left" : "right"; }

// lewam-fake-piper next to the running executable (/proc/self/exe), the build tree's and the package's layout.
std::string default_fake_piper_path() {
  char buf[PATH_MAX];
  const ssize_t n = ::readlink("/proc/self/exe", buf, sizeof buf - 1);
  std::string dir = ".";
  if (n > 0) {
    buf[n] = 0;
    const std::string p(buf);
    const size_t slash = p.rfind('/');
    if (slash != std::string::npos) dir = p.substr(0, slash);
  }
  return dir + "/lewam-fake-piper";
}

// sim_thread: a FakePiperArm thread on the simulator's end of a socketpair.
class ThreadSimulator final : public ArmSimulator {
 public:
  ThreadSimulator(std::unique_ptr<SeqpacketTransport> peer, const FakePiperConfig& config, int side)
      : side_(side), peer_(std::move(peer)), fake_(std::make_unique<FakePiperArm>(*peer_, config)) {
    fake_->start();
  }
  ~ThreadSimulator() override { stop(); }

  Status command(std::string_view line, std::string* reply) override {
    const std::string r = fake_->handle_command(line);
    if (reply) *reply = r;
    if (r.rfind("error", 0) == 0) return Status::error("sim " + std::string(side_name(side_)) + ": " + r);
    return Status::ok();
  }
  void stop() override {
    fake_->stop();
    peer_->shutdown();
  }
  FakePiperArm& arm() noexcept { return *fake_; }

 private:
  int side_;
  // Declaration order = reverse destruction order: the arm goes before the transport it uses.
  std::unique_ptr<SeqpacketTransport> peer_;
  std::unique_ptr<FakePiperArm> fake_;
};

// sim_process: a lewam-fake-piper child (its CAN link was handed to the driver by take_transport()).
class ProcessSimulator final : public ArmSimulator {
 public:
  explicit ProcessSimulator(std::unique_ptr<FakePiperProcess> process) : proc_(std::move(process)) {}
  ~ProcessSimulator() override { stop(); }

  Status command(std::string_view line, std::string* reply) override {
    auto r = proc_->command(std::string(line));
    if (reply) *reply = r ? *r : r.message();
    return r ? Status::ok() : r.status();
  }
  void stop() override { proc_->finish(); }
  pid_t pid() const noexcept { return proc_->pid(); }

 private:
  std::unique_ptr<FakePiperProcess> proc_;
};

}  // namespace

const char* to_string(DualBackend b) noexcept {
  switch (b) {
    case DualBackend::socketcan: return "socketcan";
    case DualBackend::sim_thread: return "sim_thread";
    case DualBackend::sim_process: return "sim_process";
  }
  return "unknown";
}

bool parse_backend(std::string_view s, DualBackend& out) noexcept {
  if (s == "socketcan") out = DualBackend::socketcan;
  else if (s == "sim_thread") out = DualBackend::sim_thread;
  else if (s == "sim_process") out = DualBackend::sim_process;
  else return false;
  return true;
}

Result<std::unique_ptr<DualArm>> create_dual_arm(const SimDualArmConfig& c) {
  if (c.backend == DualBackend::socketcan) return DualArm::create(c);
  if (c.backend != DualBackend::sim_thread && c.backend != DualBackend::sim_process)
    return Status::error("dual arm: unknown back end " + std::to_string(static_cast<int>(c.backend)));
  if (Status s = DualArm::validate(c); !s) return s;
  std::array<std::unique_ptr<CanTransport>, 2> links;
  std::array<std::unique_ptr<ArmSimulator>, 2> sims;
  for (int side = 0; side < 2; ++side) {
    if (c.backend == DualBackend::sim_thread) {
      auto pair = SeqpacketTransport::create_pair(side == 0 ? "sim_left" : "sim_right");
      if (!pair) return pair.status();
      auto& pr = pair.value();
      links[side] = std::move(pr.first);
      FakePiperConfig fc = side == 0 ? c.sim_left : c.sim_right;
      if (side == 1 && fc.name == "left") fc.name = "right";
      sims[side] = std::make_unique<ThreadSimulator>(std::move(pr.second), fc, side);
    } else {
      const std::string path = c.fake_piper_path.empty() ? default_fake_piper_path() : c.fake_piper_path;
      std::vector<std::string> args = {"--name", side_name(side)};
      const auto& extra = side == 0 ? c.sim_left_args : c.sim_right_args;
      args.insert(args.end(), extra.begin(), extra.end());
      auto sp = FakePiperProcess::spawn(path, args);
      if (!sp) return Status::error(std::string(side_name(side)) + " simulator: " + sp.message());
      std::unique_ptr<FakePiperProcess> proc = std::move(sp).value();
      links[side] = proc->take_transport();
      sims[side] = std::make_unique<ProcessSimulator>(std::move(proc));
    }
  }
  return DualArm::create(c, std::move(links), std::move(sims));
}

FakePiperArm* sim_arm(DualArm& arms, Side side) noexcept {
  auto* t = dynamic_cast<ThreadSimulator*>(arms.simulator(side));
  return t ? &t->arm() : nullptr;
}

pid_t sim_pid(const DualArm& arms, Side side) noexcept {
  const auto* p = dynamic_cast<const ProcessSimulator*>(arms.simulator(side));
  return p ? p->pid() : -1;
}

}  // namespace lewam::hal
