// lewam-infer: one inference from three PNGs (the contract: docs/model.md §11).
//   lewam-infer --weights MODEL.lwm --head H.png --left L.png --right R.png --task N
//               [--noise NOISE.f32] [--output ACTIONS.json] [--threads N] [--dump-stages DIR]
//               [--guide-target T.f32 --guide-delay D --guide-horizon S [--guide-max-weight B]]
//               [--backend cpu|gles|auto] [--isa portable|avx2|avx512f|avx512bf16|neon|neonbf16]
// --backend: which backend runs the graph (default auto: GLES on a hardware GPU, else CPU); the choice is printed
// on stderr. --isa forces a CPU kernel path (parity tests run every path the CPU has).
// --guide-*: RTC guidance toward committed actions (Policy ChunkGuidance); T.f32 holds float32 [rows][action_dim]
// in policy units (what ACTIONS.json holds), 1 <= rows <= horizon.
// --future-offset K --future-out F.f32: the world model's predicted features of the frame K action rows ahead
// (Policy::predict_future, float32 [patches][encoder dim]); --observed-out F.f32: this observation's own features
// (Policy::observed_features). --dump-future K1,K2,..: with --dump-stages, also observed.f32 and future_kK.f32 there.
// Exit codes: 0 ok, 1 failure (file, image, model), 2 usage.
#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cctype>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <iostream>
#include <memory>
#include <optional>
#include <nlohmann/json.hpp>
#include <string>
#include <vector>

#include "lewam/cli.h"
#include "lewam/format/weight_file.h"
#include "lewam/image_io.h"
#include "lewam/kernels/kernels.h"
#include "lewam/policy.h"

namespace {

const char* kUsage =
    "usage: lewam-infer --weights MODEL.lwm --head H.png --left L.png --right R.png --task ID|NAME\n"
    "                   [--noise NOISE.f32] [--output ACTIONS.json] [--threads N] [--dump-stages DIR]\n"
    "                   [--guide-target T.f32 --guide-delay D --guide-horizon S [--guide-max-weight B]]\n"
    "                   [--backend cpu|gles|auto] [--isa portable|avx2|avx512f|avx512bf16|neon|neonbf16]\n"
    "                   [--f32-attention] [--future-offset K --future-out F.f32] [--observed-out F.f32]\n"
    "                   [--dump-future K1,K2,...]\n"
    "  --task: a task id, or its name for a file exported with --tasks\n"
    "  --backend: what runs the graph (default auto: GLES on a hardware GPU, else CPU; printed on stderr)\n"
    "  --isa: force a CPU kernel path (one this CPU supports)\n"
    "  --f32-attention: CPU, bf16 and int8 files: attention in f32 where it would run in bf16 (avx512bf16,\n"
    "                   neonbf16); the int8 parity tests check the int8 arithmetic with it\n"
    "  --guide-target: float32 [rows][action_dim] actions (policy units) the chunk's rows 0..rows-1 are guided to\n"
    "  --guide-delay D: rows [0, D) get full weight; --guide-horizon S >= D: rows [D, S) a decaying weight\n"
    "  --guide-max-weight B: cap of the guidance weight (default 10)\n"
    "  --future-offset K --future-out F.f32: the world model's predicted features of the frame K action rows\n"
    "                   ahead (1 <= K <= horizon; float32 [patches][encoder dim]); needs a file with the head\n"
    "  --observed-out F.f32: this observation's features (the encoder's final LayerNorm output), same layout\n"
    "  --dump-future K1,K2,..: with --dump-stages, also observed.f32 and future_kK.f32 for each K there\n";

[[noreturn]] void usage_error(const std::string& msg) {
  std::cerr << "lewam-infer: " << msg << "\n" << kUsage;
  std::exit(2);
}
int fail(const std::string& msg) {
  std::cerr << "lewam-infer: " << msg << "\n";
  return 1;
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

struct Args {
  std::string weights, head, left, right, noise_path, output, dump_dir, guide_path, task;
  long threads = 2;
  bool have_task = false, f32_attention = false;
  long guide_delay = -1, guide_horizon = -1;
  long future_offset = 0;  // 0 = none
  std::string future_out, observed_out;
  std::vector<long> dump_future;
  double guide_beta = lewam::ChunkGuidance::kDefaultMaxGuidanceWeight;
  lewam::model::BackendKind backend = lewam::model::BackendKind::automatic;
};

long integer(lewam::cli::ArgParser& p, long long lo, long long hi) {
  long long t = 0;
  std::string err;  // lewam/cli.h: a whole integer (99999999999 must not wrap to 1215752191)
  if (!lewam::cli::parse_int(p.name(), p.value(), lo, hi, t, err)) usage_error(err);
  return static_cast<long>(t);
}

void select_isa(const std::string& v) {
  lewam::kernels::Isa isa;
  if (!lewam::kernels::isa_from_name(v.c_str(), isa))
    usage_error("--isa: expected portable, avx2, avx512f, avx512bf16, neon or neonbf16, got '" + v + "'");
  bool supported = false;
  for (lewam::kernels::Isa s : lewam::kernels::supported_isas()) supported = supported || s == isa;
  if (!supported) {
    std::cerr << "lewam-infer: --isa " << v << ": this CPU does not support it\n";
    std::exit(1);
  }
  lewam::kernels::set_isa(isa);
}

// "1,8,24": offsets >= 1 (the horizon is checked after loading)
std::vector<long> offsets(const std::string& name, const std::string& v) {
  std::vector<long> out;
  size_t at = 0;
  while (at <= v.size()) {
    const size_t comma = std::min(v.find(',', at), v.size());
    long long k = 0;
    std::string err;
    if (!lewam::cli::parse_int(name, v.substr(at, comma - at), 1, 1 << 20, k, err)) usage_error(err);
    out.push_back(static_cast<long>(k));
    at = comma + 1;
  }
  return out;
}

Args parse(int argc, char** argv) {
  Args a;
  lewam::cli::ArgParser p(argc, argv, usage_error);
  while (p.next()) {
    if (p.is("-h") || p.is("--help")) {
      std::cout << kUsage;
      std::exit(0);
    }
    if (p.is("--weights")) a.weights = p.value();
    else if (p.is("--head")) a.head = p.value();
    else if (p.is("--left")) a.left = p.value();
    else if (p.is("--right")) a.right = p.value();
    else if (p.is("--noise")) a.noise_path = p.value();
    else if (p.is("--output")) a.output = p.value();
    else if (p.is("--dump-stages")) a.dump_dir = p.value();
    else if (p.is("--backend")) {
      const std::string v = p.value();
      if (!lewam::model::backend_kind_from_name(v, a.backend)) usage_error("--backend: expected cpu, gles or auto, got '" + v + "'");
    } else if (p.is("--isa")) select_isa(p.value());
    else if (p.is("--task")) {  // an id, or a name (starts with a letter or '_'): resolved after loading
      a.task = p.value(), a.have_task = true;
      long long id = 0;
      std::string err;
      const bool name = std::isalpha(static_cast<unsigned char>(a.task[0])) || a.task[0] == '_';
      if (!name && !lewam::cli::parse_int(p.name(), a.task, 0, 65535, id, err)) usage_error(err);
    }
    else if (p.is("--threads")) a.threads = integer(p, 1, 16);
    else if (p.is("--f32-attention")) p.flag(), a.f32_attention = true;
    else if (p.is("--future-offset")) a.future_offset = integer(p, 1, 1 << 20);  // the horizon: after loading
    else if (p.is("--future-out")) a.future_out = p.value();
    else if (p.is("--observed-out")) a.observed_out = p.value();
    else if (p.is("--dump-future")) a.dump_future = offsets(p.name(), p.value());
    else if (p.is("--guide-target")) a.guide_path = p.value();
    else if (p.is("--guide-delay")) a.guide_delay = integer(p, 0, 1 << 20);
    else if (p.is("--guide-horizon")) a.guide_horizon = integer(p, 0, 1 << 20);
    else if (p.is("--guide-max-weight")) {
      std::string err;
      if (!lewam::cli::parse_double("--guide-max-weight", p.value(), 0.0, 1e6, a.guide_beta, err)) usage_error(err);
    } else p.unknown();
  }
  if (a.weights.empty()) usage_error("--weights is required");
  if (a.head.empty() || a.left.empty() || a.right.empty()) usage_error("--head, --left and --right are required");
  if (!a.have_task) usage_error("--task is required");
  if (!a.guide_path.empty() && (a.guide_delay < 0 || a.guide_horizon < 0))
    usage_error("--guide-target needs --guide-delay and --guide-horizon");
  if (a.guide_path.empty() && (a.guide_delay >= 0 || a.guide_horizon >= 0))
    usage_error("--guide-delay / --guide-horizon need --guide-target");
  if (!a.guide_path.empty() && a.guide_horizon < a.guide_delay) usage_error("--guide-horizon must be >= --guide-delay");
  if ((a.future_offset > 0) != !a.future_out.empty()) usage_error("--future-offset and --future-out go together");
  if (!a.dump_future.empty() && a.dump_dir.empty()) usage_error("--dump-future needs --dump-stages");
  return a;
}

// The intermediate tensors --dump-stages writes, sized from the file's config.
struct Stages {
  std::vector<float> enc_in, layers, fused, vtok, vel, xnorm;
  lewam::StageCapture cap;
  void allocate(const auto& cfg, size_t H, size_t A) {  // the file's ModelConfig
    const size_t S = cfg.encoder.image_size, grid = S / cfg.encoder.patch_size, Pe = grid * grid;
    const size_t E = cfg.encoder.hidden, L = cfg.encoder.layers, P = cfg.predictor.context_length;
    enc_in.resize(3 * S * S);
    layers.resize(L * Pe * E);
    fused.resize(Pe * E);
    vtok.resize(P * cfg.predictor.token_dim);
    vel.resize(H * A);
    xnorm.resize(H * A);
    cap.encoder_input = enc_in.data();
    cap.encoder_layers = layers.data();
    cap.fused = fused.data();
    cap.vision_tokens = vtok.data();
    cap.first_velocity = vel.data();
    cap.normalized_actions = xnorm.data();
  }
  bool write(const std::string& dir, const std::vector<float>& actions, std::string& err) const {
    const std::pair<const char*, const std::vector<float>*> files[] = {
        {"encoder_input.f32", &enc_in}, {"encoder_layers.f32", &layers}, {"fused.f32", &fused},
        {"vision_tokens.f32", &vtok},   {"first_velocity.f32", &vel},    {"normalized_actions.f32", &xnorm},
        {"actions.f32", &actions}};
    for (const auto& [name, v] : files)
      if (!write_f32(dir + "/" + name, *v, err)) return err += " (does --dump-stages " + dir + " exist?)", false;
    return true;
  }
};

// One inference: the named steps main() runs; each returns an error message or nothing.
struct Infer {
  explicit Infer(const Args& args) : a(args) {}
  const Args& a;
  std::unique_ptr<lewam::Policy> policy;
  int task = -1;
  size_t H = 0, A = 0;
  cv::Mat img[3];
  lewam::ImageView views[3];
  std::vector<float> noise, guide_target, actions;
  lewam::ChunkGuidance guide;
  Stages stages;

  using Step = std::optional<std::string>;
  Step load_policy() {
    lewam::PolicyOptions opt;
    opt.threads = static_cast<int>(a.threads);
    opt.backend = a.backend;
    opt.f32_attention = a.f32_attention;
    auto p = lewam::Policy::create(a.weights, opt);
    if (!p) return p.message();
    policy = std::move(p.value());
    // The names live in the file (lewam-export --tasks); the Policy has checked it already.
    auto wf = lewam::format::WeightFile::open(a.weights, {.verify_checksums = false, .lock_memory = false});
    if (!wf) return wf.message();
    auto id = lewam::format::resolve_task(a.task, (*wf)->task_names(), policy->config().predictor.num_tasks);
    if (!id) return "--task: " + id.message();
    task = *id;
    H = static_cast<size_t>(policy->horizon());
    A = static_cast<size_t>(policy->action_dim());
    const bool wants_world = a.future_offset > 0 || !a.observed_out.empty() || !a.dump_future.empty();
    if (wants_world && !policy->has_world_model())
      return a.weights + " has no world-model head (future.* tensors): --future-offset, --observed-out and "
             "--dump-future need a file exported from a checkpoint with next_feature_head, mask_token and "
             "query_pos_embed";
    std::vector<long> ks = a.dump_future;
    if (a.future_offset > 0) ks.push_back(a.future_offset);
    for (long k : ks)
      if (k > static_cast<long>(H))
        return "future offset " + std::to_string(k) + " is out of range: the model's horizon is " +
               std::to_string(H) + " (1.." + std::to_string(H) + ")";
    return std::nullopt;
  }
  // The world model's outputs of the inference just run (each file float32 [patches][encoder dim]).
  Step write_world_model() {
    if (a.future_offset == 0 && a.observed_out.empty() && a.dump_future.empty()) return std::nullopt;
    const auto& cfg = policy->config();
    const size_t grid = cfg.encoder.image_size / cfg.encoder.patch_size;
    std::vector<float> feat(grid * grid * cfg.encoder.hidden);
    std::string err;
    auto future = [&](long k, const std::string& path) -> Step {
      const lewam::InferStatus st = policy->predict_future(static_cast<int>(k), feat.data());
      if (st != lewam::InferStatus::ok)
        return "predict_future(" + std::to_string(k) + ") failed: " + lewam::to_string(st) +
               (st == lewam::InferStatus::backend_failed ? ": " + policy->backend_failure() : std::string());
      if (!write_f32(path, feat, err)) return err;
      return std::nullopt;
    };
    auto observed = [&](const std::string& path) -> Step {
      const lewam::InferStatus st = policy->observed_features(feat.data());
      if (st != lewam::InferStatus::ok) return std::string("observed_features failed: ") + lewam::to_string(st);
      if (!write_f32(path, feat, err)) return err;
      return std::nullopt;
    };
    if (a.future_offset > 0)
      if (Step e = future(a.future_offset, a.future_out)) return e;
    if (!a.observed_out.empty())
      if (Step e = observed(a.observed_out)) return e;
    for (long k : a.dump_future)
      if (Step e = future(k, a.dump_dir + "/future_k" + std::to_string(k) + ".f32")) return e;
    if (!a.dump_future.empty())
      if (Step e = observed(a.dump_dir + "/observed.f32")) return e;
    return std::nullopt;
  }
  Step load_images() {
    const char* roles[3] = {"head", "left", "right"};
    const std::string* paths[3] = {&a.head, &a.left, &a.right};
    for (int c = 0; c < 3; ++c) {
      if (lewam::Status s = lewam::image::load_rgb(*paths[c], roles[c], img[c]); !s) return s.message();
      views[c] = lewam::image::view_of(img[c]);
    }
    return std::nullopt;
  }
  Step read_noise() {
    if (a.noise_path.empty()) return std::nullopt;
    const size_t expected = H * A * sizeof(float);
    size_t size = 0;
    std::string err;
    if (!read_floats(a.noise_path, "noise file", expected, noise, size, err)) return err;
    if (size != expected)
      return "noise file " + a.noise_path + " has " + std::to_string(size) + " bytes, expected " +
             std::to_string(expected) + " (float32 [" + std::to_string(H) + "][" + std::to_string(A) + "])";
    return std::nullopt;
  }
  Step read_guidance() {
    if (a.guide_path.empty()) return std::nullopt;
    const size_t row = A * sizeof(float);
    size_t size = 0;
    std::string err;
    if (!read_floats(a.guide_path, "guidance target", H * row, guide_target, size, err)) return err;
    if (size == 0 || size % row != 0 || size / row > H)
      return "guidance target " + a.guide_path + " has " + std::to_string(size) + " bytes, expected float32 [rows][" +
             std::to_string(A) + "] with 1 <= rows <= " + std::to_string(H);
    guide_target.resize(H * A, 0.0f);
    guide.target = guide_target.data();
    guide.target_rows = static_cast<int>(size / row);
    guide.delay = static_cast<int>(a.guide_delay);
    guide.execution_horizon = static_cast<int>(a.guide_horizon);
    guide.max_guidance_weight = static_cast<float>(a.guide_beta);
    return std::nullopt;
  }
  Step run() {
    if (!a.dump_dir.empty()) stages.allocate(policy->config(), H, A);
    actions.assign(H * A, 0.0f);
    // Printed once every input has been checked, so an input error is the first line on stderr.
    std::cerr << "lewam-infer: backend " << policy->backend_name() << " (--backend "
              << lewam::model::to_string(a.backend) << ")\n";
    const lewam::InferStatus st =
        policy->infer(views[0], views[1], views[2], task, noise.empty() ? nullptr : noise.data(),
                      actions.data(), a.dump_dir.empty() ? nullptr : &stages.cap, a.guide_path.empty() ? nullptr : &guide);
    if (st == lewam::InferStatus::backend_failed)
      return std::string("inference failed: ") + lewam::to_string(st) + ": " + policy->backend_failure();
    if (st != lewam::InferStatus::ok) return std::string("inference failed: ") + lewam::to_string(st);
    if (std::string err; !a.dump_dir.empty() && !stages.write(a.dump_dir, actions, err)) return err;
    return std::nullopt;
  }
  Step write_output() const {
    const auto& t = policy->last_timings();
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
    j["weights"] = a.weights;
    if (!a.guide_path.empty())
      j["guidance"] = {{"target", a.guide_path},  {"target_rows", guide.target_rows},
                       {"delay", guide.delay},    {"execution_horizon", guide.execution_horizon},
                       {"max_guidance_weight", guide.max_guidance_weight}};
    j["timings_ms"] = {{"preprocess", t.preprocess_ns / 1e6}, {"encoder", t.encoder_ns / 1e6},
                       {"adafuse", t.adafuse_ns / 1e6},       {"vision_proj", t.vision_proj_ns / 1e6},
                       {"prefill", t.prefill_ns / 1e6},       {"steps", t.steps_ns / 1e6},
                       {"total", t.total_ns / 1e6}};
    // A path that is not UTF-8 shows as U+FFFD: JSON strings are UTF-8, and a throwing dump would lose the actions.
    const std::string text = j.dump(1, ' ', false, nlohmann::json::error_handler_t::replace);
    if (a.output.empty()) {
      std::cout << text << "\n";
      return std::nullopt;
    }
    std::ofstream f(a.output);
    f << text << "\n";
    if (!f) return "cannot write " + a.output;
    return std::nullopt;
  }
};

}  // namespace

int main(int argc, char** argv) {
  const Args args = parse(argc, argv);
  Infer run(args);
  for (Infer::Step (Infer::*step)() : {&Infer::load_policy, &Infer::load_images, &Infer::read_noise,
                                       &Infer::read_guidance, &Infer::run, &Infer::write_world_model}) {
    if (Infer::Step err = (run.*step)()) return fail(*err);
  }
  if (Infer::Step err = run.write_output()) return fail(*err);
  return 0;
}
