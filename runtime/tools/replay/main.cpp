// lewam-replay: re-runs every inference of a flight recording (lewam-run --record DIR) with the recorded frames,
// task, noise and guidance, and compares each chunk with the recorded one (docs/deployment.md "Flight recorder").
#include <cmath>
#include <cstdio>
#include <cstring>
#include <string>
#include <vector>

#include "lewam/cli.h"
#include "lewam/control/monitor.h"
#include "lewam/control/recorder.h"
#include "lewam/control/timing_plot.h"
#include "lewam/kernels/kernels.h"
#include "lewam/policy.h"

using namespace lewam;
using namespace lewam::control;

namespace {

const char* kUsage = R"(usage: lewam-replay DIR [options]
       lewam-replay --calibrate DIR... --alpha A --out FILE

Re-runs every recorded inference of DIR (written by lewam-run --record DIR) with the recorded camera frames, task,
noise and RTC guidance, and compares each chunk with the one recorded. Prints "N of N chunks bit-identical", or the
worst absolute and relative error of every chunk that differs. Before anything runs, the recording must be whole:
every record from this recording (its id), none missing, duplicated, renumbered or out of order, and the manifest's
final record count present. Options take "--opt VALUE" or "--opt=VALUE", each at most once.

  --weights FILE   weight file (default: the one named in DIR/manifest.json); its checksum must match the recording's
  --backend B      cpu, gles or auto (default: the recording's backend; bit-identity needs the same one)
  --partial        replay an incomplete recording (a killed run, records lost to a full disk): the records present,
                   saying what is missing
  --threads N      policy worker threads (default: the recording's; the result does not depend on it)
  --isa NAME       kernel path: portable, avx2, avx512f, avx512bf16, neon, neonbf16 (default: the recording's when this CPU
                   has it)
  --tolerance X    accept chunks within X (max |a - b| / max(1, |b|)) instead of bit-identical
  --monitor-map F  also draw the per-patch world-model surprise of the recording's worst comparable chunk over its
                   camera canvas as the PNG F (needs records of version 3 with monitor scores)
  --help           this text

World-model monitor calibration (docs/deployment.md §World-model monitor):
  --calibrate      every DIR is a recording of one good rollout (lewam-run --record, monitor on); each is verified
                   whole, its score is its largest comparable surprise, and the threshold is the
                   ceil((n+1)(1-A))-th smallest of the n rollout scores (split conformal: a good rollout exceeds it
                   with probability <= A). All recordings must come from one weight file, whose checksum the file
                   keeps: lewam-run refuses the threshold with any other weights
  --alpha A        false-alarm rate per rollout, in (0, 1); needs n >= 1/A - 1 rollouts (A = 0.1: 9)
  --out FILE       the threshold file (JSON) to write

Exit status: 0 every chunk bit-identical (or within --tolerance) / the threshold written, 1 a chunk differs, 2 the
recording or the weights were refused (missing manifest, checksum mismatch, truncated or corrupt record; for
--calibrate also mixed weights, no comparable score, too few rollouts for A), 64 usage error.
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

struct Options {
  std::string dir, weights, backend, isa;
  std::vector<std::string> dirs;  // every positional argument (--calibrate takes several)
  int threads = 0;
  double tolerance = -1, alpha = -1;
  bool partial = false, calibrate = false;
  std::string out, monitor_map;
};

Options parse(int argc, char** argv) {
  Options o;
  cli::ArgParser p(argc, argv, usage_error);
  while (p.next()) {
    std::string err;
    if (p.is("--help") || p.is("-h")) {
      std::fputs(kUsage, stdout);
      std::exit(0);
    } else if (p.is("--weights")) {
      o.weights = p.value();
    } else if (p.is("--backend")) {
      o.backend = p.value();
      model::BackendKind k{};
      if (!model::backend_kind_from_name(o.backend, k)) usage_error("--backend: expected cpu, gles or auto, got '" + o.backend + "'");
    } else if (p.is("--isa")) {
      o.isa = p.value();
    } else if (p.is("--threads")) {
      long long n = 0;
      if (!cli::parse_int("--threads", p.value(), 1, 256, n, err)) usage_error(err);
      o.threads = static_cast<int>(n);
    } else if (p.is("--tolerance")) {
      if (!cli::parse_double("--tolerance", p.value(), 0.0, 1e9, o.tolerance, err)) usage_error(err);
    } else if (p.is("--partial")) {
      p.flag();
      o.partial = true;
    } else if (p.is("--calibrate")) {
      p.flag();
      o.calibrate = true;
    } else if (p.is("--alpha")) {
      if (!cli::parse_double("--alpha", p.value(), 1e-6, 0.999999, o.alpha, err)) usage_error(err);
    } else if (p.is("--out")) {
      o.out = p.value();
    } else if (p.is("--monitor-map")) {
      o.monitor_map = p.value();
    } else if (!p.positional()) {
      p.unknown();
    } else {
      o.dirs.push_back(p.name());
    }
  }
  if (o.dirs.empty()) usage_error("no recording directory");
  if (o.calibrate) {
    if (o.alpha < 0) usage_error("--calibrate: needs --alpha A");
    if (o.out.empty()) usage_error("--calibrate: needs --out FILE");
    if (!o.weights.empty() || !o.backend.empty() || !o.isa.empty() || o.threads || o.tolerance >= 0 || o.partial ||
        !o.monitor_map.empty())
      usage_error("--calibrate: takes only recording directories, --alpha and --out");
    return o;
  }
  if (o.alpha >= 0 || !o.out.empty()) usage_error("--alpha / --out: only with --calibrate");
  if (o.dirs.size() > 1) usage_error("one recording directory only (got '" + o.dirs[0] + "' and '" + o.dirs[1] + "')");
  o.dir = o.dirs[0];
  return o;
}

// The kernel path: asked for, else the recording's when this CPU has it (bit-identity needs the same path).
// Returns an exit status, or -1 to go on.
int select_isa(const Options& o, const Manifest& m) {
  const std::string want_isa = !o.isa.empty() ? o.isa : m.isa;
  if (want_isa.empty()) return -1;
  kernels::Isa target{};
  if (!kernels::isa_from_name(want_isa.c_str(), target)) {
    if (!o.isa.empty()) usage_error("--isa: unknown path '" + o.isa + "'");
    std::fprintf(stderr, "lewam-replay: warning: the recording's ISA '%s' is unknown to this build\n", m.isa.c_str());
    return -1;
  }
  kernels::set_isa(target);
  if (kernels::active_isa() != target) {
    if (!o.isa.empty()) return refuse("--isa " + o.isa + ": this CPU cannot run it");
    std::fprintf(stderr, "lewam-replay: warning: this CPU lacks the recording's ISA %s; replaying on %s\n",
                 m.isa.c_str(), kernels::isa_name(kernels::active_isa()));
  }
  return -1;
}

// Compares every record's chunk with a fresh inference; prints the per-chunk errors and the verdict.
int compare(Policy& policy, const std::vector<RecordData>& records, const std::vector<std::string>& files,
            double tolerance) {
  std::vector<float> out(static_cast<size_t>(policy.horizon() * policy.action_dim()));
  size_t identical = 0, within = 0;
  double worst_abs = 0, worst_rel = 0;
  for (size_t k = 0; k < records.size(); ++k) {
    const RecordData& r = records[k];
    const std::string name = files[k].substr(files[k].find_last_of('/') + 1);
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

// --calibrate: the threshold file from recordings of good rollouts.
int calibrate(const Options& o) {
  auto c = calibrate_from_recordings(o.dirs, o.alpha);
  if (!c) return refuse(c.message());
  for (size_t i = 0; i < o.dirs.size(); ++i) {
    std::printf("  %s: max comparable surprise %.6g over %zu scored chunks\n", o.dirs[i].c_str(), c->rollout_scores[i],
                c->comparable[i]);
  }
  const MonitorThreshold& t = c->threshold;
  if (Status s = write_monitor_threshold(o.out, t); !s) return refuse(s.message());
  std::printf("lewam-replay: threshold %.6g (rank %llu of %llu rollouts, alpha %g), weights %s bytes %llu -> %s\n",
              t.threshold, static_cast<unsigned long long>(t.rank),
              static_cast<unsigned long long>(t.calibration_rollouts), t.alpha, hex32(t.weights_body_crc32c).c_str(),
              static_cast<unsigned long long>(t.weights_bytes), o.out.c_str());
  return 0;
}

// --monitor-map: the worst comparable chunk's per-patch map over its canvas.
int draw_worst_map(const Options& o, const std::vector<RecordData>& records) {
  const RecordData* worst = nullptr;
  for (const RecordData& r : records) {
    if (r.scored && r.comparable && r.map_h > 0 && (!worst || r.surprise > worst->surprise)) worst = &r;
  }
  if (!worst) return refuse(o.dir + ": --monitor-map: no record with a comparable score and a per-patch map");
  if (Status s = write_monitor_map(*worst, CanvasConfig{}, o.monitor_map); !s) return refuse(s.message());
  std::printf("lewam-replay: monitor map of request %u (surprise %.6g) -> %s\n", worst->request,
              static_cast<double>(worst->surprise), o.monitor_map.c_str());
  return -1;
}

}  // namespace

int main(int argc, char** argv) {
  const Options o = parse(argc, argv);
  if (o.calibrate) return calibrate(o);
  auto manifest = read_manifest(o.dir);
  if (!manifest) return refuse(manifest.message());
  const Manifest& m = *manifest;
  const std::string weights = o.weights.empty() ? m.weights_path : o.weights;
  Manifest given;
  if (Status s = read_weights_identity(weights, given); !s) return refuse(s.message());
  if (given.weights_body_crc32c != m.weights_body_crc32c || given.weights_header_crc32c != m.weights_header_crc32c ||
      given.weights_bytes != m.weights_bytes) {
    return refuse(weights + " is not the weight file of this recording: checksum " + hex32(given.weights_body_crc32c) +
                  " (" + std::to_string(given.weights_bytes) + " bytes), the recording used " +
                  hex32(m.weights_body_crc32c) + " (" + std::to_string(m.weights_bytes) + " bytes, " + m.weights_path +
                  ")");
  }
  if (int rc = select_isa(o, m); rc >= 0) return rc;
  if (m.build != recorder_build_version())
    std::fprintf(stderr, "lewam-replay: note: recorded by build %s, replaying with %s (bit-identity is expected on the same build)\n",
                 m.build.c_str(), recorder_build_version());

  auto files = list_records(o.dir);
  if (!files) return refuse(files.message());
  // Every record is verified (CRC, sizes, recording id, sequence) before anything runs: a damaged or incomplete
  // recording is refused as a whole.
  std::vector<RecordData> records;
  for (const std::string& f : *files) {
    auto r = read_record(f);
    if (!r) return refuse(r.message());
    records.push_back(std::move(*r));
  }
  std::string notes;
  if (Status s = check_recording(m, records, o.partial, notes); !s) return refuse(o.dir + ": " + s.message());
  if (!notes.empty()) std::fprintf(stderr, "lewam-replay: %s\n", notes.c_str());
  if (records.empty()) return refuse(o.dir + ": no records (req-*.lwr)");
  if (!o.monitor_map.empty()) {
    if (int rc = draw_worst_map(o, records); rc >= 0) return rc;
  }

  PolicyOptions po;
  po.threads = o.threads > 0 ? o.threads : (m.threads > 0 ? m.threads : 2);
  const std::string backend = o.backend.empty() ? m.backend : o.backend;
  if (!model::backend_kind_from_name(backend, po.backend))
    return refuse(o.dir + "/manifest.json: backend '" + backend + "' is unknown to this build");
  auto p = Policy::create(weights, po);
  if (!p) return refuse("cannot load the policy: " + p.message());
  Policy& policy = **p;
  std::printf("lewam-replay: %s: %zu records, weights %s, isa %s, %d threads, backend %s\n", o.dir.c_str(),
              records.size(), weights.c_str(), kernels::isa_name(kernels::active_isa()), po.threads,
              policy.backend_name().c_str());
  return compare(policy, records, *files, o.tolerance);
}
