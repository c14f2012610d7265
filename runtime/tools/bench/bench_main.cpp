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

Flops count_flops(const lewam::ModelConfig& c) {
  const auto& e = c.encoder;
  const auto& p = c.predictor;
  const double S = e.image_size, ps = e.patch_size, g = S / ps, Pe = g * g, E = e.hidden, Fe = e.mlp;
  const double D = p.token_dim, I = double(p.heads) * p.dim_head, F = p.mlp;
  const double P = p.context_length, depth = p.depth;
  Flops f;
  f.encoder = 2 * Pe * E * (3 * ps * ps) +
              e.layers * (2 * Pe * E * 3 * E + 4 * Pe * Pe * E + 2 * Pe * E * E + 4 * Pe * E * Fe);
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

int main(int argc, char** argv) {
  std::string weights, synthetic, dtype = "f32", isa, actions_out;
  int iterations = 5, warmup = 1, threads = 2, pin = -1, future_offset = 0;
  bool json = false;
  lewam::model::BackendKind backend = lewam::model::BackendKind::automatic;
  bool f32_attention = false;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto need = [&]() -> std::string {
      if (i + 1 >= argc) {
        std::cerr << "lewam-bench: missing value after " << a << "\n" << kUsage;
        std::exit(2);
      }
      return argv[++i];
    };
    // Strict integers (lewam/cli.h): std::stoi took "2.7" as 2 and "5abc" as 5.
    auto integer = [&](long long lo, long long hi) {
      long long v = 0;
      std::string err;
      if (!lewam::cli::parse_int(a, need(), lo, hi, v, err)) {
        std::cerr << "lewam-bench: " << err << "\n";
        std::exit(2);
      }
      return static_cast<int>(v);
    };
    try {
      if (a == "--weights") weights = need();
      else if (a == "--synthetic") synthetic = need();
      else if (a == "--dtype") dtype = need();
      else if (a == "--iterations") iterations = integer(1, 1000000);
      else if (a == "--warmup") warmup = integer(0, 1000000);
      else if (a == "--threads") threads = integer(1, 16);  // model::kMaxThreads
      else if (a == "--pin") pin = integer(0, 1023);
      else if (a == "--isa") isa = need();
      else if (a == "--backend") {
        const std::string v = need();
        if (!lewam::model::backend_kind_from_name(v, backend)) {
          std::cerr << "lewam-bench: --backend: expected cpu, gles or auto, got '" << v << "'\n";
          return 2;
        }
      }
      else if (a == "--json") json = true;
      else if (a == "--f32-attention") f32_attention = true;
      else if (a == "--actions-out") actions_out = need();
      else if (a == "--future-offset") future_offset = integer(1, 1 << 20);
      else if (a == "-h" || a == "--help") {
        std::cout << kUsage;
        return 0;
      } else {
        std::cerr << "lewam-bench: unknown option " << a << "\n" << kUsage;
        return 2;
      }
    } catch (const std::exception&) {
      std::cerr << "lewam-bench: " << a << " expects an integer\n" << kUsage;
      return 2;
    }
  }
  if (iterations < 1 || warmup < 0 || threads < 1) {
    std::cerr << "lewam-bench: --iterations >= 1, --warmup >= 0, --threads >= 1\n";
    return 2;
  }
  if (dtype != "f32" && dtype != "bf16" && dtype != "int8") {
    std::cerr << "lewam-bench: --dtype f32|bf16|int8\n";
    return 2;
  }
  if (!isa.empty()) {
    lewam::kernels::Isa k{};
    if (!lewam::kernels::isa_from_name(isa.c_str(), k)) {
      std::cerr << "lewam-bench: unknown --isa " << isa << " (portable, avx2, avx512f, avx512bf16, neon or neonbf16)\n";
      return 2;
    }
    lewam::kernels::set_isa(k);
    if (lewam::kernels::active_isa() != k) {
      std::cerr << "lewam-bench: --isa " << isa << " is not supported by this CPU (best: "
                << lewam::kernels::isa_name(lewam::kernels::detected_isa()) << ")\n";
      return 2;
    }
  }
  if (weights.empty() && synthetic.empty()) synthetic = "full";
  if (weights.empty()) {
    if (synthetic != "full" && synthetic != "tiny") {
      std::cerr << "lewam-bench: --synthetic full|tiny\n";
      return 2;
    }
    const std::string dir = share_dir(argv[0]);
    weights = dir + "/bench-" + synthetic + "-" + dtype + ".lwm";
    if (!std::filesystem::exists(weights)) {
      std::filesystem::create_directories(dir);
      std::cerr << "lewam-bench: exporting synthetic " << synthetic << " (" << dtype << ") to " << weights << "\n";
      auto ck = lewam::exporter::make_synthetic_checkpoint(
          synthetic == "full" ? lewam::exporter::SyntheticKind::full : lewam::exporter::SyntheticKind::tiny, 1);
      lewam::exporter::ExportOptions eo;
      eo.dtype = dtype == "bf16"   ? lewam::WeightDtype::bf16
                 : dtype == "int8" ? lewam::WeightDtype::int8
                                   : lewam::WeightDtype::f32;
      eo.progress = true;
      auto r = lewam::exporter::export_model(ck, weights, eo);
      if (!r) {
        std::cerr << "lewam-bench: export failed: " << r.message() << "\n";
        return 1;
      }
    }
  }

  lewam::PolicyOptions opt;
  opt.threads = threads;
  opt.first_cpu = pin;
  opt.backend = backend;
  opt.f32_attention = f32_attention;
  const auto t0 = std::chrono::steady_clock::now();
  auto created = lewam::Policy::create(weights, opt);
  const double load_ms = std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count();
  if (!created) {
    std::cerr << "lewam-bench: " << created.message() << "\n";
    return 1;
  }
  lewam::Policy& p = **created;
  const auto& cfg = p.config();

  std::mt19937 gen(1);
  std::vector<uint8_t> img[3];
  for (auto& v : img) {
    v.resize(320 * 240 * 3);
    for (auto& b : v) b = static_cast<uint8_t>(gen() & 0xff);
  }
  lewam::ImageView views[3];
  for (int c = 0; c < 3; ++c) views[c] = {img[c].data(), 320, 240, 960};
  std::vector<float> out(static_cast<size_t>(p.horizon() * p.action_dim()));

  const size_t steps = cfg.schedule.steps;
  std::vector<double> pre, enc, fuse, vproj, prefill, step_all, total, cpu;
  auto cpu_ms_now = [] {
    rusage r{};
    getrusage(RUSAGE_SELF, &r);
    return (static_cast<double>(r.ru_utime.tv_sec + r.ru_stime.tv_sec) * 1e3 +
            static_cast<double>(r.ru_utime.tv_usec + r.ru_stime.tv_usec) / 1e3);
  };
  std::vector<std::vector<double>> per_step(steps);
  std::vector<double> part_ms[lewam::kEulerParts], gap_ms;  // per iteration: ms per step
  // The world model's future pass after each chunk (wall time of predict_future, its download included).
  const bool future = p.has_world_model();
  if (future_offset == 0) future_offset = std::min(24, p.horizon());
  if (future && future_offset > p.horizon()) {
    std::cerr << "lewam-bench: --future-offset " << future_offset << " is outside [1, " << p.horizon() << "]\n";
    return 2;
  }
  std::vector<float> future_out(future ? static_cast<size_t>(cfg.predictor.context_length) * cfg.encoder.hidden : 0);
  std::vector<double> future_ms;
  for (int it = 0; it < warmup + iterations; ++it) {
    const double c0 = cpu_ms_now();
    const auto st = p.infer(views[0], views[1], views[2], 0, nullptr, out.data());
    const double c1 = cpu_ms_now();
    if (st != lewam::InferStatus::ok) {
      std::cerr << "lewam-bench: infer failed: " << lewam::to_string(st) << "\n";
      return 1;
    }
    if (it == 0 && !actions_out.empty() && !write_actions(actions_out, out, p.horizon(), p.action_dim())) {
      std::cerr << "lewam-bench: cannot write " << actions_out << "\n";
      return 1;
    }
    if (future) {
      const auto f0 = std::chrono::steady_clock::now();
      const auto fs = p.predict_future(future_offset, future_out.data());
      if (fs != lewam::InferStatus::ok) {
        std::cerr << "lewam-bench: predict_future failed: " << lewam::to_string(fs) << "\n";
        return 1;
      }
      if (it >= warmup)
        future_ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - f0).count());
    }
    if (it < warmup) continue;
    const auto& t = p.last_timings();
    cpu.push_back(c1 - c0);
    pre.push_back(t.preprocess_ns / 1e6);
    enc.push_back(t.encoder_ns / 1e6);
    fuse.push_back(t.adafuse_ns / 1e6);
    vproj.push_back(t.vision_proj_ns / 1e6);
    prefill.push_back(t.prefill_ns / 1e6);
    total.push_back(t.total_ns / 1e6);
    int64_t gap_ns = t.steps_ns;
    for (size_t q = 0; q < lewam::kEulerParts; ++q) {
      part_ms[q].push_back(steps ? t.euler_part_ns[q] / 1e6 / static_cast<double>(steps) : 0.0);
      gap_ns -= t.euler_part_ns[q];
    }
    gap_ms.push_back(steps ? gap_ns / 1e6 / static_cast<double>(steps) : 0.0);
    for (size_t k = 0; k < steps && k < 64; ++k) {
      per_step[k].push_back(t.step_ns[k] / 1e6);
      step_all.push_back(t.step_ns[k] / 1e6);
    }
  }
  rusage ru{};
  getrusage(RUSAGE_SELF, &ru);
  const double rss_mb = static_cast<double>(ru.ru_maxrss) / 1024.0;
  double load1 = 0;
  if (getloadavg(&load1, 1) != 1) load1 = -1;
  const Flops fl = count_flops(cfg);
  const double steps_flops = fl.step * static_cast<double>(steps);
  const double total_flops = fl.encoder + fl.vision_proj + fl.prefill + steps_flops;
  auto gflops = [](double flops, double ms) { return ms > 0 ? flops / (ms * 1e6) : 0.0; };

  struct Row {
    const char* name;
    double ms, flops;
  };
  const double step_med = median(step_all);
  const std::vector<Row> rows = {{"preprocess", median(pre), 0},
                                 {"encoder", median(enc), fl.encoder},
                                 {"adafuse", median(fuse), 0},
                                 {"vision_proj", median(vproj), fl.vision_proj},
                                 {"prefill", median(prefill), fl.prefill},
                                 {"euler_step", step_med, fl.step},
                                 {"total", median(total), total_flops}};
  const char* isa_used = lewam::kernels::isa_name(lewam::kernels::active_isa());
  // Roofline: probed after the timed runs (so the probe's read buffer is not in the peak RSS above) on the same
  // thread count: the peak of the instruction the active GEMM path issues, and the streaming read bandwidth.
  // int8 files: the integer dot product's peak (their GEMM FLOPs are the int8 multiply-adds; attention stays f32).
  const lewam::kernels::WType wt = cfg.weight_dtype == lewam::WeightDtype::bf16   ? lewam::kernels::WType::bf16
                                   : cfg.weight_dtype == lewam::WeightDtype::int8 ? lewam::kernels::WType::i8
                                                                                  : lewam::kernels::WType::f32;
  const double peak = lewam::kernels::probe_peak_gflops(lewam::kernels::active_isa(), wt, threads);
  const double read_gbs = lewam::kernels::probe_read_gbs(size_t{512} << 20, threads);
  const double step_bytes = step_weight_bytes(cfg);
  // % of the bound that applies: compute for the GEMM-heavy stages; for an Euler step the larger of its two bounds,
  // streaming its weights once (read) and its FLOPs at the peak (compute): with 32 action rows the bf16 step's
  // FLOPs take longer at the probed peak than its weight bytes at the probed bandwidth on this class of CPU.
  // The probes measure the CPU: for another backend no bound is printed.
  const bool cpu_backend = p.backend_name().rfind("cpu", 0) == 0;
  double step_flops = 0, step_ms = 0;
  for (const auto& r : rows)
    if (std::string(r.name) == "euler_step") {
      step_flops = r.flops;
      step_ms = r.ms;
    }
  const double step_read_ms = read_gbs > 0 ? step_bytes / (read_gbs * 1e9) * 1e3 : 0;
  const double step_compute_ms = peak > 0 ? step_flops / (peak * 1e9) * 1e3 : 0;
  const bool step_read_bound = step_read_ms >= step_compute_ms;
  auto bound_pct = [&](const Row& r) -> double {
    if (!cpu_backend) return 0;
    if (std::string(r.name) == "euler_step") return r.ms > 0 ? 100.0 * std::max(step_read_ms, step_compute_ms) / r.ms : 0;
    if (r.flops <= 0 || peak <= 0 || std::string(r.name) == "total") return 0;
    return 100.0 * gflops(r.flops, r.ms) / peak;
  };
  // An Euler step by part (synchronous backends): median ms per step of each part, and its % of the compute bound.
  const auto part_fl = euler_part_flops(cfg);
  double part_med[lewam::kEulerParts] = {}, part_sum = 0;
  for (size_t q = 0; q < lewam::kEulerParts; ++q) part_sum += (part_med[q] = median(part_ms[q]));
  const bool parts_timed = part_sum > 0;
  auto part_pct = [&](size_t q) {
    return cpu_backend && peak > 0 && part_fl[q] > 0 && part_med[q] > 0 ? 100.0 * gflops(part_fl[q], part_med[q]) / peak
                                                                        : 0.0;
  };
  if (json) {
    nlohmann::json j;
    j["weights"] = weights;
    j["dtype"] = dtype_name(cfg.weight_dtype);
    j["threads"] = threads;
    j["isa"] = isa_used;
    j["backend"] = p.backend_name();
    j["iterations"] = iterations;
    j["warmup"] = warmup;
    for (const auto& r : rows)
      j["stages"][r.name] = {{"median_ms", r.ms}, {"gflop", r.flops / 1e9}, {"gflops", gflops(r.flops, r.ms)},
                             {"pct_of_bound", bound_pct(r)}};
    j["probe"] = {{"peak_gflops", peak}, {"read_gbs", read_gbs}, {"step_weight_bytes", step_bytes}};
    j["euler_step_bounds_ms"] = {{"read", step_read_ms}, {"compute", step_compute_ms},
                                 {"pct_of_read_bound", step_ms > 0 ? 100.0 * step_read_ms / step_ms : 0.0},
                                 {"pct_of_compute_bound", step_ms > 0 ? 100.0 * step_compute_ms / step_ms : 0.0}};
    for (size_t k = 0; k < steps; ++k) j["euler_steps_median_ms"].push_back(median(per_step[k]));
    if (parts_timed) {
      for (size_t q = 0; q < lewam::kEulerParts; ++q)
        j["euler_step_parts"][lewam::to_string(static_cast<lewam::EulerPart>(q))] = {
            {"median_ms_per_step", part_med[q]}, {"gflop", part_fl[q] / 1e9}, {"pct_of_compute_bound", part_pct(q)}};
      j["euler_step_between_parts_ms"] = median(gap_ms);
    }
    j["cpu_ms_per_chunk"] = median(cpu);
    j["load_average_1min"] = load1;
    j["peak_rss_mb"] = rss_mb;
    j["arena_bytes"] = p.arena_bytes();
    j["weight_bytes"] = p.weight_bytes();
    j["load_ms"] = load_ms;
    if (future) j["future_pass"] = {{"offset", future_offset}, {"median_ms", median(future_ms)}};
    std::cout << j.dump(1) << "\n";
    return 0;
  }
  std::printf("lewam-bench: %s (%s weights), backend %s, %d threads, kernels %s, %d iterations after %d warm-up\n",
              weights.c_str(), dtype_name(cfg.weight_dtype), p.backend_name().c_str(),
              threads, isa_used, iterations, warmup);
  std::printf("roofline probe (%d threads): %s peak %.1f GFLOP/s, streaming read %.1f GB/s; an Euler step streams "
              "%.3f GB of weights\n", threads, isa_used, peak, read_gbs, step_bytes / 1e9);
  std::printf("euler step bounds: read %.2f ms (%.1f%% reached), compute %.2f ms (%.1f%% reached): %s-bound\n",
              step_read_ms, step_ms > 0 ? 100.0 * step_read_ms / step_ms : 0.0, step_compute_ms,
              step_ms > 0 ? 100.0 * step_compute_ms / step_ms : 0.0, step_read_bound ? "read" : "compute");
  if (!cpu_backend) std::printf("(backend %s: the probes measure the CPU, so no %% of bound is printed)\n",
                                p.backend_name().c_str());
  std::printf("%-12s %12s %10s %10s %8s %s\n", "stage", "median ms", "GFLOP", "GFLOP/s", "% bound", "bound");
  for (const auto& r : rows) {
    const double pct = bound_pct(r);
    const char* kind = std::string(r.name) == "euler_step" ? (step_read_bound ? "read" : "compute")
                       : pct > 0 ? "compute" : "";
    if (r.flops > 0 && pct > 0)
      std::printf("%-12s %12.3f %10.2f %10.1f %7.1f%% %s\n", r.name, r.ms, r.flops / 1e9, gflops(r.flops, r.ms), pct, kind);
    else if (r.flops > 0)
      std::printf("%-12s %12.3f %10.2f %10.1f %8s\n", r.name, r.ms, r.flops / 1e9, gflops(r.flops, r.ms), "-");
    else
      std::printf("%-12s %12.3f %10s %10s %8s\n", r.name, r.ms, "-", "-", "-");
  }
  if (parts_timed) {
    std::printf("euler step by part (median over the iterations of ms per step, each part's blocks summed; %zu blocks):\n",
                static_cast<size_t>(cfg.predictor.depth));
    for (size_t q = 0; q < lewam::kEulerParts; ++q) {
      const char* name = lewam::to_string(static_cast<lewam::EulerPart>(q));
      if (part_fl[q] > 0 && part_pct(q) > 0)
        std::printf("  %-14s %9.3f %10.2f %10.1f %7.1f%% compute\n", name, part_med[q], part_fl[q] / 1e9,
                    gflops(part_fl[q], part_med[q]), part_pct(q));
      else if (part_fl[q] > 0)
        std::printf("  %-14s %9.3f %10.2f %10.1f %8s\n", name, part_med[q], part_fl[q] / 1e9,
                    gflops(part_fl[q], part_med[q]), "-");
      else
        std::printf("  %-14s %9.3f %10s %10s %8s\n", name, part_med[q], "-", "-", "-");
    }
    std::printf("  %-14s %9.3f (a step's time outside the parts)\n", "between parts", median(gap_ms));
  }
  std::printf("process CPU time per chunk %.1f ms (%.1f GFLOP per CPU-second); 1-min load average %.2f\n",
              median(cpu), median(cpu) > 0 ? total_flops / (median(cpu) * 1e6) : 0.0, load1);
  if (future)
    std::printf("future pass (k=%d) ms %.3f median (predict_future after each chunk; not in total)\n", future_offset,
                median(future_ms));
  std::printf("euler steps (median ms each):");
  for (size_t k = 0; k < steps; ++k) std::printf(" %.2f", median(per_step[k]));
  std::printf("\npeak RSS %.1f MB, arena %.2f MB, weights %.3f GB, load %.1f ms\n", rss_mb,
              static_cast<double>(p.arena_bytes()) / 1048576.0, static_cast<double>(p.weight_bytes()) / 1e9, load_ms);
  return 0;
}
