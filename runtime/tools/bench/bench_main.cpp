// lewam-bench: whole-model stage latencies on a .lwm (or the full-size synthetic model, exported on demand).
//   lewam-bench [--weights M.lwm | --synthetic full|tiny] [--dtype f32|bf16|int8] [--iterations N] [--warmup N]
//               [--threads N] [--pin CPU] [--json] [--isa portable|avx2|avx512f|avx512bf16|neon|neonbf16] [--actions-out FILE]
//               [--f32-attention]
// Prints per-stage median latency and GFLOP/s (FLOPs counted from the config), peak RSS, arena, weights, load time.
#include <sys/resource.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cstdlib>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <iostream>
#include <nlohmann/json.hpp>
#include <optional>
#include <random>
#include <string>
#include <vector>

#include "lewam/cli.h"
#include "lewam/kernels/kernels.h"
#include "lewam/kernels/probe.h"
#include "lewam/policy.h"
#include "lewam/exporter/export.h"

namespace {

const char* kUsage =
    "usage: lewam-bench [--weights M.lwm | --synthetic full|tiny] [--dtype f32|bf16|int8] [--iterations N] [--warmup N]\n"
    "                   [--threads N] [--pin CPU] [--json] [--isa portable|avx2|avx512f|avx512bf16|neon|neonbf16]\n"
    "                   [--backend cpu|gles|auto]  (default auto: GLES on a hardware GPU, else CPU)\n"
    "                   [--actions-out FILE]   (actions of the first call, as {\"actions\": [...]}, for parity checks)\n"
    "                   [--f32-attention]      (CPU, bf16 model: f32 K/V and attention products instead of bf16)\n"
    "                   [--future-offset K]    (a file with the world-model head: time predict_future(K) after each\n"
    "                                           chunk; default min(24, horizon))\n"
    "  --synthetic exports the seeded (seed 1) synthetic model to <build>/share/lewam/bench-<kind>-<dtype>.lwm once\n";

double median(std::vector<double> v) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  const size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

const char* dtype_name(lewam::WeightDtype d) {
  return d == lewam::WeightDtype::bf16 ? "bf16" : d == lewam::WeightDtype::int8 ? "int8" : "f32";
}

struct Flops {
  double encoder = 0, vision_proj = 0, prefill = 0, step = 0;
};

// Weight bytes one Euler step streams: every block's qkv, out, fc1, fc2 and the action in/out projections (the
// AdaLN modulations are computed once per task for all steps, so their weights are not read per step).
double step_weight_bytes(const lewam::ModelConfig& c) {
  const auto& p = c.predictor;
  const double D = p.token_dim, I = double(p.heads) * p.dim_head, F = p.mlp, A = p.action_dim;
  const double blocks = p.depth * (3 * I * D + I * D + 2 * D * F);
  const double ends = (A * 4 * D + 4 * D * D) + (D * 4 * D + 4 * D * A);  // action in / out: f32 in an int8 file
  if (c.weight_dtype == lewam::WeightDtype::int8) return blocks * 1.0 + ends * 4.0;
  return (blocks + ends) * (c.weight_dtype == lewam::WeightDtype::bf16 ? 2.0 : 4.0);
}

// The FLOPs of each lewam::EulerPart of one step (the action in/out MLPs are D → 4D → D-shaped; the attention
// multiplies all P + H keys, the causal mask applies after the products). They sum to Flops::step.
std::array<double, lewam::kEulerParts> euler_part_flops(const lewam::ModelConfig& c) {
  const auto& p = c.predictor;
  const double D = p.token_dim, I = double(p.heads) * p.dim_head, F = p.mlp, A = p.action_dim, H = p.horizon;
  const double P = p.context_length, depth = p.depth;
  std::array<double, lewam::kEulerParts> f{};
  f[size_t(lewam::EulerPart::action_in)] = 2 * H * (A * 4 * D + 4 * D * D);
  f[size_t(lewam::EulerPart::norm_qkv)] = depth * 2 * H * D * 3 * I;
  f[size_t(lewam::EulerPart::attention_out)] = depth * (4 * H * (P + H) * I + 2 * H * I * D);
  f[size_t(lewam::EulerPart::norm_ffn)] = depth * 4 * H * D * F;
  f[size_t(lewam::EulerPart::action_out)] = 2 * H * (D * 4 * D + 4 * D * A);
  return f;
}

// The FLOPs of each lewam::EncoderPart (the final LayerNorm counts none). They sum to Flops::encoder.
std::array<double, lewam::kEncoderParts> encoder_part_flops(const lewam::ModelConfig& c) {
  const auto& e = c.encoder;
  const double S = e.image_size, ps = e.patch_size, g = S / ps, Pe = g * g, E = e.hidden, Fe = e.mlp, L = e.layers;
  std::array<double, lewam::kEncoderParts> f{};
  f[size_t(lewam::EncoderPart::patch_embed)] = 2 * Pe * E * (3 * ps * ps);
  f[size_t(lewam::EncoderPart::norm_qkv)] = L * 2 * Pe * E * 3 * E;
  f[size_t(lewam::EncoderPart::attention_out)] = L * (4 * Pe * Pe * E + 2 * Pe * E * E);
  f[size_t(lewam::EncoderPart::norm_mlp)] = L * 4 * Pe * E * Fe;
  return f;
}

Flops count_flops(const lewam::ModelConfig& c) {
  const auto& p = c.predictor;
  const double E = c.encoder.hidden, D = p.token_dim, I = double(p.heads) * p.dim_head, F = p.mlp;
  const double P = p.context_length, depth = p.depth;
  Flops f;
  for (double part : encoder_part_flops(c)) f.encoder += part;
  f.vision_proj = 2 * P * (E * 4 * D + 4 * D * D);
  const double pre_layer = 2 * P * D * 3 * I + 4 * P * P * I + 2 * P * I * D + 4 * P * D * F;
  f.prefill = (depth - 1) * pre_layer + 2 * P * D * 3 * I;  // last block: K/V only
  for (double part : euler_part_flops(c)) f.step += part;
  return f;
}

std::string share_dir(const char* argv0) {
  std::error_code ec;
  auto exe = std::filesystem::canonical("/proc/self/exe", ec);
  if (ec) exe = std::filesystem::absolute(argv0);
  return (exe.parent_path().parent_path() / "share" / "lewam").string();
}

}  // namespace

// The first call's actions (fixed seeded images, the policy's built-in noise generator at its default seed), so
// that two builds of lewam-bench (host and arm64 under qemu) can be compared on the same inputs.
bool write_actions(const std::string& path, const std::vector<float>& a, int horizon, int dim) {
  std::FILE* f = std::fopen(path.c_str(), "w");
  if (!f) return false;
  std::fputs("{\"actions\": [", f);
  for (int h = 0; h < horizon; ++h) {
    std::fputs(h ? ",\n [" : "\n [", f);
    for (int d = 0; d < dim; ++d) std::fprintf(f, d ? ", %.9g" : "%.9g", static_cast<double>(a[size_t(h * dim + d)]));
    std::fputs("]", f);
  }
  std::fputs("\n]}\n", f);
  return std::fclose(f) == 0;
}

namespace {

struct Args {
  std::string weights, synthetic, dtype = "f32", isa, actions_out;
  int iterations = 5, warmup = 1, threads = 2, pin = -1, future_offset = 0;
  bool json = false, f32_attention = false;
  lewam::model::BackendKind backend = lewam::model::BackendKind::automatic;
};

// Parses the command line into a; returns an exit code when the program should end here (help: 0, usage: 2).
std::optional<int> parse(int argc, char** argv, Args& a) {
  for (int i = 1; i < argc; ++i) {
    const std::string o = argv[i];
    auto need = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::cerr << "lewam-bench: missing value after " << o << "\n" << kUsage;
        std::exit(2);
      }
      return argv[++i];
    };
    // Strict integers (lewam/cli.h): std::stoi took "2.7" as 2 and "5abc" as 5.
    auto integer = [&](long long lo, long long hi) {
      long long v = 0;
      std::string err;
      if (!lewam::cli::parse_int(o, need(), lo, hi, v, err)) {
        std::cerr << "lewam-bench: " << err << "\n";
        std::exit(2);
      }
      return static_cast<int>(v);
    };
    if (o == "--weights") a.weights = need();
    else if (o == "--synthetic") a.synthetic = need();
    else if (o == "--dtype") a.dtype = need();
    else if (o == "--iterations") a.iterations = integer(1, 1000000);
    else if (o == "--warmup") a.warmup = integer(0, 1000000);
    else if (o == "--threads") a.threads = integer(1, 16);  // model::kMaxThreads
    else if (o == "--pin") a.pin = integer(0, 1023);
    else if (o == "--isa") a.isa = need();
    else if (o == "--backend") {
      const std::string v = need();
      if (!lewam::model::backend_kind_from_name(v, a.backend)) {
        std::cerr << "lewam-bench: --backend: expected cpu, gles or auto, got '" << v << "'\n";
        return 2;
      }
    }
    else if (o == "--json") a.json = true;
    else if (o == "--f32-attention") a.f32_attention = true;
    else if (o == "--actions-out") a.actions_out = need();
    else if (o == "--future-offset") a.future_offset = integer(1, 1 << 20);
    else if (o == "-h" || o == "--help") {
      std::cout << kUsage;
      return 0;
    } else {
      std::cerr << "lewam-bench: unknown option " << o << "\n" << kUsage;
      return 2;
    }
  }
  if (a.dtype != "f32" && a.dtype != "bf16" && a.dtype != "int8") {
    std::cerr << "lewam-bench: --dtype f32|bf16|int8\n";
    return 2;
  }
  return std::nullopt;
}

// --isa: forces a kernel path this CPU has; false (message printed) otherwise.
bool select_isa(const std::string& isa) {
  if (isa.empty()) return true;
  lewam::kernels::Isa k{};
  if (!lewam::kernels::isa_from_name(isa.c_str(), k)) {
    std::cerr << "lewam-bench: unknown --isa " << isa << " (portable, avx2, avx512f, avx512bf16, neon or neonbf16)\n";
    return false;
  }
  lewam::kernels::set_isa(k);
  if (lewam::kernels::active_isa() != k) {
    std::cerr << "lewam-bench: --isa " << isa << " is not supported by this CPU (best: "
              << lewam::kernels::isa_name(lewam::kernels::detected_isa()) << ")\n";
    return false;
  }
  return true;
}

// Without --weights: the synthetic model's file in the build's share folder, exported once. An exit code on failure.
std::optional<int> ensure_weights(Args& a, const char* argv0) {
  if (a.weights.empty() && a.synthetic.empty()) a.synthetic = "full";
  if (!a.weights.empty()) return std::nullopt;
  if (a.synthetic != "full" && a.synthetic != "tiny") {
    std::cerr << "lewam-bench: --synthetic full|tiny\n";
    return 2;
  }
  const std::string dir = share_dir(argv0);
  a.weights = dir + "/bench-" + a.synthetic + "-" + a.dtype + ".lwm";
  if (std::filesystem::exists(a.weights)) return std::nullopt;
  std::filesystem::create_directories(dir);
  std::cerr << "lewam-bench: exporting synthetic " << a.synthetic << " (" << a.dtype << ") to " << a.weights << "\n";
  auto ck = lewam::exporter::make_synthetic_checkpoint(
      a.synthetic == "full" ? lewam::exporter::SyntheticKind::full : lewam::exporter::SyntheticKind::tiny, 1);
  lewam::exporter::ExportOptions eo;
  eo.dtype = a.dtype == "bf16"   ? lewam::WeightDtype::bf16
             : a.dtype == "int8" ? lewam::WeightDtype::int8
                                 : lewam::WeightDtype::f32;
  eo.progress = true;
  auto r = lewam::exporter::export_model(ck, a.weights, eo);
  if (!r) {
    std::cerr << "lewam-bench: export failed: " << r.message() << "\n";
    return 1;
  }
  return std::nullopt;
}

// What the timed iterations measured, each vector one value per iteration (ms).
struct Samples {
  std::vector<double> pre, enc, fuse, vproj, prefill, step_all, total, cpu, gap, future;
  std::vector<std::vector<double>> per_step;
  std::vector<double> part[lewam::kEulerParts];  // ms per step of each part
  std::vector<double> enc_part[lewam::kEncoderParts], enc_gap;  // ms per chunk of each encoder part, and the rest
  // The backend's GPU time per stage (Policy::gpu_stage_timings) of the iterations that have one (GLES).
  std::vector<double> gpu[lewam::kStages], gpu_total;
  std::vector<std::vector<double>> gpu_step;
  const char* gpu_method = "";
};

double cpu_ms_now() {
  rusage r{};
  getrusage(RUSAGE_SELF, &r);
  return (static_cast<double>(r.ru_utime.tv_sec + r.ru_stime.tv_sec) * 1e3 +
          static_cast<double>(r.ru_utime.tv_usec + r.ru_stime.tv_usec) / 1e3);
}

void add_timings(const lewam::StageTimings& t, size_t steps, Samples& s) {
  s.pre.push_back(t.preprocess_ns / 1e6);
  s.enc.push_back(t.encoder_ns / 1e6);
  s.fuse.push_back(t.adafuse_ns / 1e6);
  s.vproj.push_back(t.vision_proj_ns / 1e6);
  s.prefill.push_back(t.prefill_ns / 1e6);
  s.total.push_back(t.total_ns / 1e6);
  int64_t gap_ns = t.steps_ns;
  for (size_t q = 0; q < lewam::kEulerParts; ++q) {
    s.part[q].push_back(steps ? t.euler_part_ns[q] / 1e6 / static_cast<double>(steps) : 0.0);
    gap_ns -= t.euler_part_ns[q];
  }
  s.gap.push_back(steps ? gap_ns / 1e6 / static_cast<double>(steps) : 0.0);
  int64_t enc_gap_ns = t.encoder_ns;
  for (size_t q = 0; q < lewam::kEncoderParts; ++q) {
    s.enc_part[q].push_back(t.encoder_part_ns[q] / 1e6);
    enc_gap_ns -= t.encoder_part_ns[q];
  }
  s.enc_gap.push_back(enc_gap_ns / 1e6);
  for (size_t k = 0; k < steps && k < 64; ++k) {
    s.per_step[k].push_back(t.step_ns[k] / 1e6);
    s.step_all.push_back(t.step_ns[k] / 1e6);
  }
}

void add_gpu_timings(const lewam::GpuStageTimings& g, Samples& s) {
  if (!g.valid) return;
  s.gpu_method = g.method;
  for (size_t q = 0; q < lewam::kStages; ++q) s.gpu[q].push_back(g.stage_ns[q] / 1e6);
  s.gpu_total.push_back(g.total_ns / 1e6);
  for (int k = 0; k < g.steps && k < 64; ++k) {
    if (s.gpu_step.size() <= static_cast<size_t>(k)) s.gpu_step.resize(static_cast<size_t>(k) + 1);
    s.gpu_step[static_cast<size_t>(k)].push_back(g.step_ns[k] / 1e6);
  }
}

// Warm-up and timed calls on seeded 320x240 images; the world model's future pass (wall time of predict_future, its
// download included) after each chunk when the file has the head. An exit code on failure.
std::optional<int> run_iterations(lewam::Policy& p, Args& a, Samples& s) {
  std::mt19937 gen(1);
  std::vector<uint8_t> img[3];
  for (auto& v : img) {
    v.resize(320 * 240 * 3);
    for (auto& b : v) b = static_cast<uint8_t>(gen() & 0xff);
  }
  lewam::ImageView views[3];
  for (int c = 0; c < 3; ++c) views[c] = {img[c].data(), 320, 240, 960};
  std::vector<float> out(static_cast<size_t>(p.horizon() * p.action_dim()));
  const size_t steps = p.config().schedule.steps;
  s.per_step.assign(steps, {});
  const bool future = p.has_world_model();
  if (a.future_offset == 0) a.future_offset = std::min(24, p.horizon());
  if (future && a.future_offset > p.horizon()) {
    std::cerr << "lewam-bench: --future-offset " << a.future_offset << " is outside [1, " << p.horizon() << "]\n";
    return 2;
  }
  std::vector<float> future_out(future ? static_cast<size_t>(p.config().predictor.context_length) * p.config().encoder.hidden : 0);
  for (int it = 0; it < a.warmup + a.iterations; ++it) {
    const double c0 = cpu_ms_now();
    const auto st = p.infer(views[0], views[1], views[2], 0, nullptr, out.data());
    const double c1 = cpu_ms_now();
    if (st != lewam::InferStatus::ok) {
      std::cerr << "lewam-bench: infer failed: " << lewam::to_string(st) << "\n";
      return 1;
    }
    if (it == 0 && !a.actions_out.empty() && !write_actions(a.actions_out, out, p.horizon(), p.action_dim())) {
      std::cerr << "lewam-bench: cannot write " << a.actions_out << "\n";
      return 1;
    }
    if (future) {
      const auto f0 = std::chrono::steady_clock::now();
      const auto fs = p.predict_future(a.future_offset, future_out.data());
      if (fs != lewam::InferStatus::ok) {
        std::cerr << "lewam-bench: predict_future failed: " << lewam::to_string(fs) << "\n";
        return 1;
      }
      if (it >= a.warmup)
        s.future.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - f0).count());
    }
    if (it < a.warmup) continue;
    s.cpu.push_back(c1 - c0);
    add_timings(p.last_timings(), steps, s);
    add_gpu_timings(p.gpu_stage_timings(), s);  // after the future pass: its record includes it
  }
  return std::nullopt;
}

double gflops(double flops, double ms) { return ms > 0 ? flops / (ms * 1e6) : 0.0; }

struct Row {
  const char* name;
  double ms, flops;
};

// The figures both outputs print: medians, FLOP counts, the roofline probes and the bounds derived from them.
struct Report {
  const char* isa = "";
  bool cpu_backend = false, future = false, parts_timed = false, step_read_bound = false;
  double load_ms = 0, rss_mb = 0, load1 = 0, total_flops = 0;
  double peak = 0, read_gbs = 0, step_bytes = 0, step_ms = 0, step_read_ms = 0, step_compute_ms = 0;
  std::vector<Row> rows;
  std::array<double, lewam::kEulerParts> part_fl{}, part_med{};
  std::array<double, lewam::kEncoderParts> enc_part_fl{}, enc_part_med{};
  bool enc_parts_timed = false;
  size_t steps = 0;

  double bound_pct(const Row& r) const {
    if (!cpu_backend) return 0;
    if (std::string(r.name) == "euler_step") return r.ms > 0 ? 100.0 * std::max(step_read_ms, step_compute_ms) / r.ms : 0;
    if (r.flops <= 0 || peak <= 0 || std::string(r.name) == "total") return 0;
    return 100.0 * gflops(r.flops, r.ms) / peak;
  }
  double pct(double flops, double ms) const {
    return cpu_backend && peak > 0 && flops > 0 && ms > 0 ? 100.0 * gflops(flops, ms) / peak : 0.0;
  }
  double part_pct(size_t q) const { return pct(part_fl[q], part_med[q]); }
  double enc_part_pct(size_t q) const { return pct(enc_part_fl[q], enc_part_med[q]); }
};

Report analyse(const lewam::Policy& p, const Args& a, const Samples& s, double load_ms) {
  Report r;
  const auto& cfg = p.config();
  rusage ru{};
  getrusage(RUSAGE_SELF, &ru);
  r.rss_mb = static_cast<double>(ru.ru_maxrss) / 1024.0;
  if (getloadavg(&r.load1, 1) != 1) r.load1 = -1;
  r.load_ms = load_ms;
  r.steps = cfg.schedule.steps;
  r.future = p.has_world_model();
  const Flops fl = count_flops(cfg);
  r.total_flops = fl.encoder + fl.vision_proj + fl.prefill + fl.step * static_cast<double>(r.steps);
  r.rows = {{"preprocess", median(s.pre), 0},          {"encoder", median(s.enc), fl.encoder},
            {"adafuse", median(s.fuse), 0},            {"vision_proj", median(s.vproj), fl.vision_proj},
            {"prefill", median(s.prefill), fl.prefill}, {"euler_step", median(s.step_all), fl.step},
            {"total", median(s.total), r.total_flops}};
  r.isa = lewam::kernels::isa_name(lewam::kernels::active_isa());
  // Roofline: probed after the timed runs (so the probe's read buffer is not in the peak RSS above) on the same
  // thread count: the peak of the instruction the active GEMM path issues, and the streaming read bandwidth.
  // int8 files: the integer dot product's peak (their GEMM FLOPs are the int8 multiply-adds; attention stays f32).
  const lewam::kernels::WType wt = cfg.weight_dtype == lewam::WeightDtype::bf16   ? lewam::kernels::WType::bf16
                                   : cfg.weight_dtype == lewam::WeightDtype::int8 ? lewam::kernels::WType::i8
                                                                                  : lewam::kernels::WType::f32;
  r.peak = lewam::kernels::probe_peak_gflops(lewam::kernels::active_isa(), wt, a.threads);
  r.read_gbs = lewam::kernels::probe_read_gbs(size_t{512} << 20, a.threads);
  r.step_bytes = step_weight_bytes(cfg);
  // % of the bound that applies: compute for the GEMM-heavy stages; for an Euler step the larger of its two bounds,
  // streaming its weights once (read) and its FLOPs at the peak (compute): with 32 action rows the bf16 step's
  // FLOPs take longer at the probed peak than its weight bytes at the probed bandwidth on this class of CPU.
  // The probes measure the CPU: for another backend no bound is printed.
  r.cpu_backend = p.backend_name().rfind("cpu", 0) == 0;
  r.step_ms = r.rows[5].ms;
  r.step_read_ms = r.read_gbs > 0 ? r.step_bytes / (r.read_gbs * 1e9) * 1e3 : 0;
  r.step_compute_ms = r.peak > 0 ? fl.step / (r.peak * 1e9) * 1e3 : 0;
  r.step_read_bound = r.step_read_ms >= r.step_compute_ms;
  // An Euler step by part (synchronous backends): median ms per step of each part, and its % of the compute bound.
  r.part_fl = euler_part_flops(cfg);
  double part_sum = 0;
  for (size_t q = 0; q < lewam::kEulerParts; ++q) part_sum += (r.part_med[q] = median(s.part[q]));
  r.parts_timed = part_sum > 0;
  r.enc_part_fl = encoder_part_flops(cfg);
  double enc_sum = 0;
  for (size_t q = 0; q < lewam::kEncoderParts; ++q) enc_sum += (r.enc_part_med[q] = median(s.enc_part[q]));
  r.enc_parts_timed = enc_sum > 0;
  return r;
}

void print_json(const lewam::Policy& p, const Args& a, const Samples& s, const Report& r) {
  nlohmann::json j;
  j["weights"] = a.weights;
  j["dtype"] = dtype_name(p.config().weight_dtype);
  j["threads"] = a.threads;
  j["isa"] = r.isa;
  j["backend"] = p.backend_name();
  j["iterations"] = a.iterations;
  j["warmup"] = a.warmup;
  for (const auto& row : r.rows)
    j["stages"][row.name] = {{"median_ms", row.ms}, {"gflop", row.flops / 1e9}, {"gflops", gflops(row.flops, row.ms)},
                             {"pct_of_bound", r.bound_pct(row)}};
  j["probe"] = {{"peak_gflops", r.peak}, {"read_gbs", r.read_gbs}, {"step_weight_bytes", r.step_bytes}};
  j["euler_step_bounds_ms"] = {{"read", r.step_read_ms}, {"compute", r.step_compute_ms},
                               {"pct_of_read_bound", r.step_ms > 0 ? 100.0 * r.step_read_ms / r.step_ms : 0.0},
                               {"pct_of_compute_bound", r.step_ms > 0 ? 100.0 * r.step_compute_ms / r.step_ms : 0.0}};
  for (size_t k = 0; k < r.steps; ++k) j["euler_steps_median_ms"].push_back(median(s.per_step[k]));
  if (r.parts_timed) {
    for (size_t q = 0; q < lewam::kEulerParts; ++q)
      j["euler_step_parts"][lewam::to_string(static_cast<lewam::EulerPart>(q))] = {
          {"median_ms_per_step", r.part_med[q]}, {"gflop", r.part_fl[q] / 1e9}, {"pct_of_compute_bound", r.part_pct(q)}};
    j["euler_step_between_parts_ms"] = median(s.gap);
  }
  if (r.enc_parts_timed) {
    for (size_t q = 0; q < lewam::kEncoderParts; ++q)
      j["encoder_parts"][lewam::to_string(static_cast<lewam::EncoderPart>(q))] = {
          {"median_ms", r.enc_part_med[q]}, {"gflop", r.enc_part_fl[q] / 1e9}, {"pct_of_compute_bound", r.enc_part_pct(q)}};
    j["encoder_between_parts_ms"] = median(s.enc_gap);
  }
  j["cpu_ms_per_chunk"] = median(s.cpu);
  j["load_average_1min"] = r.load1;
  j["peak_rss_mb"] = r.rss_mb;
  j["arena_bytes"] = p.arena_bytes();
  j["weight_bytes"] = p.weight_bytes();
  j["load_ms"] = r.load_ms;
  if (r.future) j["future_pass"] = {{"offset", a.future_offset}, {"median_ms", median(s.future)}};
  if (!s.gpu_total.empty()) {
    nlohmann::json g;
    g["method"] = s.gpu_method;
    g["chunks"] = s.gpu_total.size();
    for (size_t q = 0; q < lewam::kStages; ++q) g["median_ms"][lewam::to_string(static_cast<lewam::Stage>(q))] = median(s.gpu[q]);
    g["median_ms"]["total"] = median(s.gpu_total);
    for (const auto& k : s.gpu_step) g["euler_steps_median_ms"].push_back(median(k));
    j["gpu_stages"] = g;
  }
  std::cout << j.dump(1) << "\n";
}

void print_stage_table(const Report& r) {
  std::printf("%-12s %12s %10s %10s %8s %s\n", "stage", "median ms", "GFLOP", "GFLOP/s", "% bound", "bound");
  for (const auto& row : r.rows) {
    const double pct = r.bound_pct(row);
    const char* kind = std::string(row.name) == "euler_step" ? (r.step_read_bound ? "read" : "compute")
                       : pct > 0 ? "compute" : "";
    if (row.flops > 0 && pct > 0)
      std::printf("%-12s %12.3f %10.2f %10.1f %7.1f%% %s\n", row.name, row.ms, row.flops / 1e9, gflops(row.flops, row.ms),
                  pct, kind);
    else if (row.flops > 0)
      std::printf("%-12s %12.3f %10.2f %10.1f %8s\n", row.name, row.ms, row.flops / 1e9, gflops(row.flops, row.ms), "-");
    else
      std::printf("%-12s %12.3f %10s %10s %8s\n", row.name, row.ms, "-", "-", "-");
  }
}

// One line of a by-part table: ms, GFLOP, GFLOP/s and % of the compute bound where the part has FLOPs.
void print_part(const Report& r, const char* name, double ms, double flops) {
  const double pct = r.pct(flops, ms);
  if (flops > 0 && pct > 0)
    std::printf("  %-14s %9.3f %10.2f %10.1f %7.1f%% compute\n", name, ms, flops / 1e9, gflops(flops, ms), pct);
  else if (flops > 0)
    std::printf("  %-14s %9.3f %10.2f %10.1f %8s\n", name, ms, flops / 1e9, gflops(flops, ms), "-");
  else
    std::printf("  %-14s %9.3f %10s %10s %8s\n", name, ms, "-", "-", "-");
}

void print_parts(const Report& r, const Samples& s, size_t depth, size_t enc_layers) {
  if (r.enc_parts_timed) {
    std::printf("encoder by part (median over the iterations of ms per chunk, each part's blocks summed; %zu blocks):\n",
                enc_layers);
    for (size_t q = 0; q < lewam::kEncoderParts; ++q)
      print_part(r, lewam::to_string(static_cast<lewam::EncoderPart>(q)), r.enc_part_med[q], r.enc_part_fl[q]);
    std::printf("  %-14s %9.3f (the encoder's time outside the parts)\n", "between parts", median(s.enc_gap));
  }
  if (!r.parts_timed) return;
  std::printf("euler step by part (median over the iterations of ms per step, each part's blocks summed; %zu blocks):\n",
              depth);
  for (size_t q = 0; q < lewam::kEulerParts; ++q)
    print_part(r, lewam::to_string(static_cast<lewam::EulerPart>(q)), r.part_med[q], r.part_fl[q]);
  std::printf("  %-14s %9.3f (a step's time outside the parts)\n", "between parts", median(s.gap));
}

// The backend's own GPU clock per stage (GLES timer queries), next to the host-clock table above.
void print_gpu(const Samples& s) {
  if (s.gpu_total.empty()) return;
  std::printf("GPU time per stage (%s), median of %zu chunks:\n", s.gpu_method, s.gpu_total.size());
  for (size_t q = 0; q < lewam::kStages; ++q) {
    const auto st = static_cast<lewam::Stage>(q);
    std::printf("  %-13s %10.4f ms%s\n", lewam::to_string(st), median(s.gpu[q]),
                st == lewam::Stage::preprocess ? "  (CPU preprocessing + upload)"
                : st == lewam::Stage::future   ? "  (predict_future after each chunk)"
                                               : "");
  }
  std::printf("  %-13s %10.4f ms\n", "total", median(s.gpu_total));
  std::printf("  euler steps (ms each):");
  for (const auto& k : s.gpu_step) std::printf(" %.4f", median(k));
  std::printf("\n");
}

void print_text(const lewam::Policy& p, const Args& a, const Samples& s, const Report& r) {
  std::printf("lewam-bench: %s (%s weights), backend %s, %d threads, kernels %s, %d iterations after %d warm-up\n",
              a.weights.c_str(), dtype_name(p.config().weight_dtype), p.backend_name().c_str(), a.threads, r.isa,
              a.iterations, a.warmup);
  const bool int8 = p.config().weight_dtype == lewam::WeightDtype::int8;
  std::printf("roofline probe (%d threads): %s %s peak %.1f %s, streaming read %.1f GB/s; an Euler step streams "
              "%.3f GB of weights\n", a.threads, r.isa, int8 ? "int8 dot-product" : "GEMM instruction", r.peak,
              int8 ? "GOP/s" : "GFLOP/s", r.read_gbs, r.step_bytes / 1e9);
  std::printf("euler step bounds: read %.2f ms (%.1f%% reached), compute %.2f ms (%.1f%% reached): %s-bound\n",
              r.step_read_ms, r.step_ms > 0 ? 100.0 * r.step_read_ms / r.step_ms : 0.0, r.step_compute_ms,
              r.step_ms > 0 ? 100.0 * r.step_compute_ms / r.step_ms : 0.0, r.step_read_bound ? "read" : "compute");
  if (!r.cpu_backend)
    std::printf("(backend %s: the probes measure the CPU, so no %% of bound is printed)\n", p.backend_name().c_str());
  print_stage_table(r);
  print_parts(r, s, p.config().predictor.depth, p.config().encoder.layers);
  std::printf("process CPU time per chunk %.1f ms (%.1f GFLOP per CPU-second); 1-min load average %.2f\n",
              median(s.cpu), median(s.cpu) > 0 ? r.total_flops / (median(s.cpu) * 1e6) : 0.0, r.load1);
  if (r.future)
    std::printf("future pass (k=%d) ms %.3f median (predict_future after each chunk; not in total)\n", a.future_offset,
                median(s.future));
  std::printf("euler steps (median ms each):");
  for (size_t k = 0; k < r.steps; ++k) std::printf(" %.2f", median(s.per_step[k]));
  std::printf("\npeak RSS %.1f MB, arena %.2f MB, weights %.3f GB, load %.1f ms\n", r.rss_mb,
              static_cast<double>(p.arena_bytes()) / 1048576.0, static_cast<double>(p.weight_bytes()) / 1e9, r.load_ms);
  print_gpu(s);
}

}  // namespace

int main(int argc, char** argv) {
  Args a;
  if (auto rc = parse(argc, argv, a)) return *rc;
  if (!select_isa(a.isa)) return 2;
  if (auto rc = ensure_weights(a, argv[0])) return *rc;
  lewam::PolicyOptions opt;
  opt.threads = a.threads;
  opt.first_cpu = a.pin;
  opt.backend = a.backend;
  opt.f32_attention = a.f32_attention;
  const auto t0 = std::chrono::steady_clock::now();
  auto created = lewam::Policy::create(a.weights, opt);
  const double load_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  if (!created) {
    std::cerr << "lewam-bench: " << created.message() << "\n";
    return 1;
  }
  lewam::Policy& p = **created;
  Samples s;
  if (auto rc = run_iterations(p, a, s)) return *rc;
  const Report r = analyse(p, a, s, load_ms);
  if (a.json)
    print_json(p, a, s, r);
  else
    print_text(p, a, s, r);
  return 0;
}
