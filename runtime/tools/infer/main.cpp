// lewam-infer: one inference from three PNGs (the contract: docs/model.md §11).
//   lewam-infer --weights MODEL.lwm --head H.png --left L.png --right R.png --task N
//               [--noise NOISE.f32] [--output ACTIONS.json] [--threads N] [--dump-stages DIR]
//               [--guide-target T.f32 --guide-delay D --guide-horizon S [--guide-max-weight B]]
//               [--backend cpu|gles|auto] [--isa portable|avx2|avx512f|avx512bf16|neon|neonbf16]
// --backend: which backend runs the graph (default auto: GLES on a hardware GPU, else CPU); the choice is printed
// on stderr. --isa forces a CPU kernel path (parity tests run every path the CPU has).
// --guide-*: RTC guidance toward committed actions (Policy ChunkGuidance); T.f32 holds float32 [rows][action_dim]
// in policy units (what ACTIONS.json holds), 1 <= rows <= horizon.
// Exit codes: 0 ok, 1 failure (file, image, model), 2 usage.
#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <iostream>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "lewam/cli.h"
#include "lewam/image_io.h"
#include "lewam/kernels/kernels.h"
#include "lewam/policy.h"

namespace {

const char* kUsage =
    "usage: lewam-infer --weights MODEL.lwm --head H.png --left L.png --right R.png --task N\n"
    "                   [--noise NOISE.f32] [--output ACTIONS.json] [--threads N] [--dump-stages DIR]\n"
    "                   [--guide-target T.f32 --guide-delay D --guide-horizon S [--guide-max-weight B]]\n"
    "                   [--backend cpu|gles|auto] [--isa portable|avx2|avx512f|avx512bf16|neon|neonbf16]\n"
    "  --backend: what runs the graph (default auto: GLES on a hardware GPU, else CPU; printed on stderr)\n"
    "  --isa: force a CPU kernel path (one this CPU supports)\n"
    "  --guide-target: float32 [rows][action_dim] actions (policy units) the chunk's rows 0..rows-1 are guided to\n"
    "  --guide-delay D: rows [0, D) get full weight; --guide-horizon S >= D: rows [D, S) a decaying weight\n"
    "  --guide-max-weight B: cap of the guidance weight (default 10)\n";

int usage(const std::string& msg) {
  std::cerr << "lewam-infer: " << msg << "\n" << kUsage;
  return 2;
}
int fail(const std::string& msg) {
  std::cerr << "lewam-infer: " << msg << "\n";
  return 1;
}

bool parse_int(const std::string& s, long& out) {
  char* end = nullptr;
  errno = 0;
  out = std::strtol(s.c_str(), &end, 10);
  return errno == 0 && end && *end == '\0' && !s.empty();
}

// A whole finite number in [lo, hi].
bool parse_real(const std::string& s, double lo, double hi, double& out) {
  char* end = nullptr;
  errno = 0;
  out = std::strtod(s.c_str(), &end);
  return errno == 0 && end && *end == '\0' && !s.empty() && std::isfinite(out) && out >= lo && out <= hi;
}

// Reads a whole raw float32 file (noise, guidance target). O_NONBLOCK + fstat first: a FIFO would block the open
// and a directory once read as 9223372036854775807 bytes. Sets err (naming `what` and the path) on failure.
bool read_floats(const std::string& path, const std::string& what, size_t max_bytes, std::vector<float>& out,
                 size_t& bytes, std::string& err) {
  const int fd = ::open(path.c_str(), O_RDONLY | O_CLOEXEC | O_NONBLOCK);
  if (fd < 0) {
    err = "cannot open " + what + " " + path + ": " + std::strerror(errno);
    return false;
  }
  struct stat st {};
  if (::fstat(fd, &st) != 0 || !S_ISREG(st.st_mode)) {
    err = what + " " + path + (S_ISDIR(st.st_mode) ? ": is a directory" : ": not a regular file (FIFO, socket or device)");
    ::close(fd);
    return false;
  }
  bytes = static_cast<size_t>(st.st_size);
  if (bytes > max_bytes) {
    ::close(fd);
    return true;  // the caller's size check names the expected size
  }
  out.assign((bytes + 3) / 4, 0.0f);
  size_t got = 0;
  while (got < bytes) {
    const ssize_t r = ::read(fd, reinterpret_cast<char*>(out.data()) + got, bytes - got);
    if (r < 0 && errno == EINTR) continue;
    if (r <= 0) break;
    got += static_cast<size_t>(r);
  }
  ::close(fd);
  if (got != bytes) {
    err = "cannot read " + what + " " + path;
    return false;
  }
  return true;
}

bool write_f32(const std::string& path, const std::vector<float>& v, std::string& err) {
  std::ofstream f(path, std::ios::binary);
  f.write(reinterpret_cast<const char*>(v.data()), static_cast<std::streamsize>(v.size() * sizeof(float)));
  if (!f) {
    err = "cannot write " + path;
    return false;
  }
  return true;
}

}  // namespace

int main(int argc, char** argv) {
  std::string weights, head, left, right, noise_path, output, dump_dir, guide_path;
  long task = -1, threads = 2;
  bool have_task = false;
  long guide_delay = -1, guide_horizon = -1;
  double guide_beta = lewam::ChunkGuidance::kDefaultMaxGuidanceWeight;
  lewam::model::BackendKind backend = lewam::model::BackendKind::automatic;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "-h" || a == "--help") {
      std::cout << kUsage;
      return 0;
    }
    if (i + 1 >= argc) return usage("missing value after " + a);
    const std::string v = argv[++i];
    if (a == "--weights") weights = v;
    else if (a == "--head") head = v;
    else if (a == "--left") left = v;
    else if (a == "--right") right = v;
    else if (a == "--noise") noise_path = v;
    else if (a == "--output") output = v;
    else if (a == "--dump-stages") dump_dir = v;
    else if (a == "--backend") {
      if (!lewam::model::backend_kind_from_name(v, backend))
        return usage("--backend: expected cpu, gles or auto, got '" + v + "'");
    } else if (a == "--isa") {
      lewam::kernels::Isa isa;
      if (!lewam::kernels::isa_from_name(v.c_str(), isa))
        return usage("--isa: expected portable, avx2, avx512f, avx512bf16, neon or neonbf16, got '" + v + "'");
      bool supported = false;
      for (lewam::kernels::Isa s : lewam::kernels::supported_isas()) supported = supported || s == isa;
      if (!supported) return fail("--isa " + v + ": this CPU does not support it");
      lewam::kernels::set_isa(isa);
    } else if (a == "--task") {
      long long t = 0;
      std::string err;  // lewam/cli.h: a whole integer; the file's task count is checked after loading
      if (!lewam::cli::parse_int(a, v, 0, 65535, t, err)) return usage(err);
      task = static_cast<long>(t);
      have_task = true;
    } else if (a == "--threads") {
      long long t = 0;
      std::string err;  // 99999999999 once reached the policy as 1215752191
      if (!lewam::cli::parse_int(a, v, 1, 16, t, err)) return usage(err);
      threads = static_cast<long>(t);
    } else if (a == "--guide-target") {
      guide_path = v;
    } else if (a == "--guide-delay" || a == "--guide-horizon") {
      long& n = a == "--guide-delay" ? guide_delay : guide_horizon;
      if (!parse_int(v, n) || n < 0 || n > (1 << 20)) return usage(a + " expects an integer in [0, 1048576], got '" + v + "'");
    } else if (a == "--guide-max-weight") {
      if (!parse_real(v, 0.0, 1e6, guide_beta)) return usage("--guide-max-weight expects a number in [0, 1e6], got '" + v + "'");
    } else {
      return usage("unknown option " + a);
    }
  }
  if (weights.empty()) return usage("--weights is required");
  if (head.empty() || left.empty() || right.empty()) return usage("--head, --left and --right are required");
  if (!have_task) return usage("--task is required");
  if (!guide_path.empty() && (guide_delay < 0 || guide_horizon < 0))
    return usage("--guide-target needs --guide-delay and --guide-horizon");
  if (guide_path.empty() && (guide_delay >= 0 || guide_horizon >= 0))
    return usage("--guide-delay / --guide-horizon need --guide-target");
  if (!guide_path.empty() && guide_horizon < guide_delay)
    return usage("--guide-horizon must be >= --guide-delay");

  lewam::PolicyOptions opt;
  opt.threads = static_cast<int>(threads);
  opt.backend = backend;
  auto policy = lewam::Policy::create(weights, opt);
  if (!policy) return fail(policy.message());
  lewam::Policy& p = **policy;
  const auto& cfg = p.config();
  if (task < 0 || task >= static_cast<long>(cfg.predictor.num_tasks))
    return fail("--task " + std::to_string(task) + " is out of range: the model has " +
                std::to_string(cfg.predictor.num_tasks) + " tasks (0.." + std::to_string(cfg.predictor.num_tasks - 1) +
                ")");

  cv::Mat img[3];
  const char* roles[3] = {"head", "left", "right"};
  const std::string paths[3] = {head, left, right};
  for (int c = 0; c < 3; ++c) {
    if (lewam::Status s = lewam::image::load_rgb(paths[c], roles[c], img[c]); !s) return fail(s.message());
  }
  lewam::ImageView views[3];
  for (int c = 0; c < 3; ++c) views[c] = lewam::image::view_of(img[c]);

  const size_t H = static_cast<size_t>(p.horizon()), A = static_cast<size_t>(p.action_dim());
  std::vector<float> noise;
  if (!noise_path.empty()) {
    const size_t expected = H * A * sizeof(float);
    size_t size = 0;
    std::string err;
    if (!read_floats(noise_path, "noise file", expected, noise, size, err)) return fail(err);
    if (size != expected)
      return fail("noise file " + noise_path + " has " + std::to_string(size) + " bytes, expected " +
                  std::to_string(expected) + " (float32 [" + std::to_string(H) + "][" + std::to_string(A) + "])");
  }

  std::vector<float> guide_target;
  lewam::ChunkGuidance guide;
  if (!guide_path.empty()) {
    const size_t row = A * sizeof(float);
    size_t size = 0;
    std::string err;
    if (!read_floats(guide_path, "guidance target", H * row, guide_target, size, err)) return fail(err);
    if (size == 0 || size % row != 0 || size / row > H)
      return fail("guidance target " + guide_path + " has " + std::to_string(size) +
                  " bytes, expected float32 [rows][" + std::to_string(A) + "] with 1 <= rows <= " + std::to_string(H));
    guide_target.resize(H * A, 0.0f);
    guide.target = guide_target.data();
    guide.target_rows = static_cast<int>(size / row);
    guide.delay = static_cast<int>(guide_delay);
    guide.execution_horizon = static_cast<int>(guide_horizon);
    guide.max_guidance_weight = static_cast<float>(guide_beta);
  }

  const size_t S = cfg.encoder.image_size, grid = S / cfg.encoder.patch_size, Pe = grid * grid;
  const size_t E = cfg.encoder.hidden, L = cfg.encoder.layers, P = cfg.predictor.context_length;
  const size_t D = cfg.predictor.token_dim;
  std::vector<float> enc_in, layers, fused, vtok, vel, xnorm;
  lewam::StageCapture cap;
  const bool dump = !dump_dir.empty();
  if (dump) {
    enc_in.resize(3 * S * S);
    layers.resize(L * Pe * E);
    fused.resize(Pe * E);
    vtok.resize(P * D);
    vel.resize(H * A);
    xnorm.resize(H * A);
    cap.encoder_input = enc_in.data();
    cap.encoder_layers = layers.data();
    cap.fused = fused.data();
    cap.vision_tokens = vtok.data();
    cap.first_velocity = vel.data();
    cap.normalized_actions = xnorm.data();
  }
  std::vector<float> actions(H * A);
  // Printed once every input has been checked, so an input error is the first line on stderr.
  std::cerr << "lewam-infer: backend " << p.backend_name() << " (--backend " << lewam::model::to_string(backend)
            << ")\n";
  const lewam::InferStatus st = p.infer(views[0], views[1], views[2], static_cast<int>(task),
                                        noise.empty() ? nullptr : noise.data(), actions.data(), dump ? &cap : nullptr,
                                        guide_path.empty() ? nullptr : &guide);
  if (st == lewam::InferStatus::backend_failed)
    return fail(std::string("inference failed: ") + lewam::to_string(st) + ": " + p.backend_failure());
  if (st != lewam::InferStatus::ok) return fail(std::string("inference failed: ") + lewam::to_string(st));

  if (dump) {
    std::string err;
    const std::pair<const char*, const std::vector<float>*> files[] = {
        {"encoder_input.f32", &enc_in}, {"encoder_layers.f32", &layers}, {"fused.f32", &fused},
        {"vision_tokens.f32", &vtok},   {"first_velocity.f32", &vel},    {"normalized_actions.f32", &xnorm},
        {"actions.f32", &actions}};
    for (const auto& [name, v] : files)
      if (!write_f32(dump_dir + "/" + name, *v, err)) return fail(err + " (does --dump-stages " + dump_dir + " exist?)");
  }

  const auto& t = p.last_timings();
  nlohmann::json j;
  j["actions"] = nlohmann::json::array();
  for (size_t i = 0; i < H; ++i) {
    nlohmann::json row = nlohmann::json::array();
    for (size_t k = 0; k < A; ++k) row.push_back(actions[i * A + k]);
    j["actions"].push_back(row);
  }
  j["horizon"] = H;
  j["action_dim"] = A;
  j["task"] = task;
  j["weights"] = weights;
  if (!guide_path.empty())
    j["guidance"] = {{"target", guide_path},     {"target_rows", guide.target_rows},
                     {"delay", guide.delay},     {"execution_horizon", guide.execution_horizon},
                     {"max_guidance_weight", guide.max_guidance_weight}};
  j["timings_ms"] = {{"preprocess", t.preprocess_ns / 1e6}, {"encoder", t.encoder_ns / 1e6},
                     {"adafuse", t.adafuse_ns / 1e6},       {"vision_proj", t.vision_proj_ns / 1e6},
                     {"prefill", t.prefill_ns / 1e6},       {"steps", t.steps_ns / 1e6},
                     {"total", t.total_ns / 1e6}};
  const std::string text = j.dump(1);
  if (output.empty()) {
    std::cout << text << "\n";
  } else {
    std::ofstream f(output);
    f << text << "\n";
    if (!f) return fail("cannot write " + output);
  }
  return 0;
}
