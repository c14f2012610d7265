// lewam-replay: re-runs every inference of a flight recording (lewam-run --record DIR) with the recorded frames,
// task, noise and guidance, and compares each chunk with the recorded one (docs/deployment.md "Flight recorder").
#include <cmath>
#include <cstdio>
#include <cstring>
#include <string>
#include <vector>

#include "lewam/cli.h"
#include "lewam/control/recorder.h"
#include "lewam/kernels/kernels.h"
#include "lewam/policy.h"

using namespace lewam;
using namespace lewam::control;

namespace {

const char* kUsage = R"(usage: lewam-replay DIR [options]

Re-runs every recorded inference of DIR (written by lewam-run --record DIR) with the recorded camera frames, task,
noise and RTC guidance, and compares each chunk with the one recorded. Prints "N of N chunks bit-identical", or the
worst absolute and relative error of every chunk that differs.

  --weights FILE   weight file (default: the one named in DIR/manifest.json); its checksum must match the recording's
  --backend cpu    inference backend (only cpu in this build)
  --threads N      policy worker threads (default: the recording's; the result does not depend on it)
  --isa NAME       kernel path: portable, avx2, avx512f, avx512bf16, neon, neonbf16 (default: the recording's when this CPU
                   has it)
  --tolerance X    accept chunks within X (max |a - b| / max(1, |b|)) instead of bit-identical
  --help           this text

Exit status: 0 every chunk bit-identical (or within --tolerance), 1 a chunk differs, 2 the recording or the weights
were refused (missing manifest, checksum mismatch, truncated or corrupt record), 64 usage error.
)";

[[noreturn]] void usage_error(const std::string& msg) {
  std::fprintf(stderr, "lewam-replay: %s (see --help)\n", msg.c_str());
  std::exit(64);
}

int refuse(const std::string& msg) {
  std::fprintf(stderr, "lewam-replay: refused: %s\n", msg.c_str());
  return 2;
}

std::string hex32(uint32_t v) {
  char b[16];
  std::snprintf(b, sizeof(b), "%08x", v);
  return b;
}

}  // namespace

int main(int argc, char** argv) {
  std::string dir, weights, backend = "cpu", isa;
  int threads = 0;
  double tolerance = -1;
  for (int i = 1; i < argc; ++i) {
    const std::string o = argv[i];
    auto val = [&]() -> std::string {
      if (i + 1 >= argc) usage_error(o + " needs a value");
      return argv[++i];
    };
    std::string err;
    if (o == "--help" || o == "-h") {
      std::fputs(kUsage, stdout);
      return 0;
    } else if (o == "--weights") {
      weights = val();
    } else if (o == "--backend") {
      backend = val();
    } else if (o == "--isa") {
      isa = val();
    } else if (o == "--threads") {
      long long n = 0;
      if (!cli::parse_int(o, val(), 1, 256, n, err)) usage_error(err);
      threads = static_cast<int>(n);
    } else if (o == "--tolerance") {
      if (!cli::parse_double(o, val(), 0.0, 1e9, tolerance, err)) usage_error(err);
    } else if (!o.empty() && o[0] == '-') {
      usage_error("unknown option " + o);
    } else if (dir.empty()) {
      dir = o;
    } else {
      usage_error("one recording directory only (got '" + dir + "' and '" + o + "')");
    }
  }
  if (dir.empty()) usage_error("no recording directory");
  if (backend != "cpu") usage_error("--backend: this build has only cpu, got '" + backend + "'");

  auto manifest = read_manifest(dir);
  if (!manifest) return refuse(manifest.message());
  const Manifest& m = *manifest;
  if (weights.empty()) weights = m.weights_path;
  Manifest given;
  if (Status s = read_weights_identity(weights, given); !s) return refuse(s.message());
  if (given.weights_body_crc32c != m.weights_body_crc32c || given.weights_header_crc32c != m.weights_header_crc32c ||
      given.weights_bytes != m.weights_bytes) {
    return refuse(weights + " is not the weight file of this recording: checksum " + hex32(given.weights_body_crc32c) +
                  " (" + std::to_string(given.weights_bytes) + " bytes), the recording used " +
                  hex32(m.weights_body_crc32c) + " (" + std::to_string(m.weights_bytes) + " bytes, " + m.weights_path +
                  ")");
  }
  // The kernel path: asked for, else the recording's when this CPU has it (bit-identity needs the same path).
  const std::string want_isa = !isa.empty() ? isa : m.isa;
  if (!want_isa.empty()) {
    kernels::Isa target{};
    if (!kernels::isa_from_name(want_isa.c_str(), target)) {
      if (!isa.empty()) usage_error("--isa: unknown path '" + isa + "'");
      std::fprintf(stderr, "lewam-replay: warning: the recording's ISA '%s' is unknown to this build\n", m.isa.c_str());
    } else {
      kernels::set_isa(target);
      if (kernels::active_isa() != target) {
        if (!isa.empty()) return refuse("--isa " + isa + ": this CPU cannot run it");
        std::fprintf(stderr, "lewam-replay: warning: this CPU lacks the recording's ISA %s; replaying on %s\n",
                     m.isa.c_str(), kernels::isa_name(kernels::active_isa()));
      }
    }
  }
  if (m.build != recorder_build_version())
    std::fprintf(stderr, "lewam-replay: note: recorded by build %s, replaying with %s (bit-identity is expected on the same build)\n",
                 m.build.c_str(), recorder_build_version());

  auto files = list_records(dir);
  if (!files) return refuse(files.message());
  // Every record is verified (CRC, sizes) before anything runs: a damaged recording is refused as a whole.
  std::vector<RecordData> records;
  for (const std::string& f : *files) {
    auto r = read_record(f);
    if (!r) return refuse(r.message());
    records.push_back(std::move(*r));
  }
  if (records.empty()) return refuse(dir + ": no records (req-*.lwr)");

  PolicyOptions po;
  po.threads = threads > 0 ? threads : (m.threads > 0 ? m.threads : 2);
  auto p = Policy::create(weights, po);
  if (!p) return refuse("cannot load the policy: " + p.message());
  Policy& policy = **p;
  std::printf("lewam-replay: %s: %zu records, weights %s, isa %s, %d threads\n", dir.c_str(), records.size(),
              weights.c_str(), kernels::isa_name(kernels::active_isa()), po.threads);

  std::vector<float> out(static_cast<size_t>(policy.horizon() * policy.action_dim()));
  size_t identical = 0, within = 0;
  double worst_abs = 0, worst_rel = 0;
  for (size_t k = 0; k < records.size(); ++k) {
    const RecordData& r = records[k];
    const std::string name = (*files)[k].substr((*files)[k].find_last_of('/') + 1);
    if (r.horizon != policy.horizon() || r.action_dim != policy.action_dim()) {
      return refuse(name + ": horizon/action_dim " + std::to_string(r.horizon) + "/" + std::to_string(r.action_dim) +
                    " differ from the weights' " + std::to_string(policy.horizon()) + "/" +
                    std::to_string(policy.action_dim()));
    }
    const ChunkGuidance g = r.guidance();
    const InferStatus st = policy.infer(r.view(0), r.view(1), r.view(2), r.task_id, r.noise.data(), out.data(), nullptr,
                                        r.guide_rows > 0 ? &g : nullptr);
    if (st != r.status) {
      std::printf("  %s: status %s, recorded %s\n", name.c_str(), to_string(st), to_string(r.status));
      continue;
    }
    if (std::memcmp(out.data(), r.actions.data(), out.size() * sizeof(float)) == 0) {
      ++identical;
      ++within;
      continue;
    }
    double max_abs = 0, max_rel = 0;
    for (size_t i = 0; i < out.size(); ++i) {
      const double a = out[i], b = r.actions[i];
      const double d = std::fabs(a - b);
      if (!(d <= max_abs)) max_abs = d;  // NaN propagates
      const double rel = d / std::max(1.0, std::fabs(b));
      if (!(rel <= max_rel)) max_rel = rel;
    }
    worst_abs = std::max(worst_abs, max_abs);
    worst_rel = std::max(worst_rel, max_rel);
    if (tolerance >= 0 && max_rel <= tolerance) ++within;
    std::printf("  %s: max abs err %.3g, max rel err %.3g%s\n", name.c_str(), max_abs, max_rel,
                tolerance >= 0 && max_rel <= tolerance ? " (within tolerance)" : "");
  }
  std::printf("%zu of %zu chunks bit-identical\n", identical, records.size());
  if (identical != records.size()) {
    std::printf("worst abs err %.3g, worst rel err %.3g", worst_abs, worst_rel);
    if (tolerance >= 0) std::printf("; %zu of %zu within tolerance %g", within, records.size(), tolerance);
    std::printf("\n");
  }
  const bool pass = identical == records.size() || (tolerance >= 0 && within == records.size());
  return pass ? 0 : 1;
}
