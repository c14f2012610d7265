// lewam-export: upstream LeWAM checkpoint directory (or a synthetic model) → .lwm weight file.
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cerrno>
#include <cstdint>
#include <cstring>
#include <optional>
#include <string>

#include <signal.h>

#include "lewam/cli.h"
#include "lewam/exporter/export.h"
#include "lewam/format/weight_file.h"

namespace {

void usage(FILE* f) {
  std::fputs(
      "usage: lewam-export CHECKPOINT_DIR -o MODEL.lwm [--dtype f32|bf16|int8] [--steps N] [--shift S]\n"
      "                    [--action-mode absolute|delta] [--execute-steps N] [--smooth] [--no-world-model]\n"
      "                    [--stats DATASET_STATS.json] [--encoder IJEPA_DIR] [--tasks TASK_NAME_TO_ID.json]\n"
      "       lewam-export --synthetic full|tiny [--seed N] [--synthetic-outliers GAIN] [--dtype f32|bf16|int8]\n"
      "                    [--steps N] [--shift S] [--stats DATASET_STATS.json] -o MODEL.lwm\n"
      "CHECKPOINT_DIR is the upstream diffusers layout: model_index.json, predictor/{config.json,\n"
      "diffusion_pytorch_model.safetensors}, vision_encoder/{config.json,model.safetensors},\n"
      "scheduler/scheduler_config.json, stats/dataset_stats.json. A component's safetensors may be sharded\n"
      "(NAME.safetensors.index.json and its shards). --stats replaces stats/dataset_stats.json, --encoder\n"
      "vision_encoder/ (a transformers I-JEPA folder); --tasks stores the task names of a task_name_to_id.json\n"
      "in the file, so the tools and Python accept --task NAME as well as --task ID.\n"
      "--no-world-model: leave out the future.* tensors (for runtimes that predate the world model).\n"
      "With --synthetic, --stats gives the random weights a robot's action statistics (weights/\n"
      "piper-sim-stats.json: actions near the simulated arms' start pose), in place of random ones.\n",
      f);
}

// SIGINT/SIGTERM/SIGHUP/SIGQUIT during an export: delete the unfinished temporary next to -o, then die of the
// signal as before (a killed export once left its PATH.tmp behind).
void on_signal(int sig) {
  lewam::format::remove_unfinished_outputs();
  ::signal(sig, SIG_DFL);
  ::raise(sig);
}

struct Args {
  std::string input, output, synthetic;
  uint64_t seed = 1;
  double outliers = 1.0;  // --synthetic-outliers: the synthetic encoder's LayerNorm-gain outlier channels
  lewam::exporter::ExportOptions opt;
  lewam::exporter::CheckpointOptions copt;
};

// One option with its value (argv[i + 1] when it takes one, i advanced past it). An exit code when the program ends
// here (help: 0, usage: 2).
std::optional<int> parse_option(int argc, char** argv, int& i, Args& r) {
  using lewam::WeightDtype;
  const std::string a = argv[i];
  auto value = [&](const char* what) -> const char* {
    if (i + 1 >= argc) {
      std::fprintf(stderr, "lewam-export: %s needs a value (%s)\n", a.c_str(), what);
      std::exit(2);
    }
    return argv[++i];
  };
  auto bad = [&](const char* v, const char* expected) {
    std::fprintf(stderr, "lewam-export: %s %s: expected %s\n", a.c_str(), v, expected);
    std::exit(2);
  };
  // Strict numbers (lewam/cli.h): the whole string, finite, in range, else exit 2 naming the range.
  auto integer = [&](long long lo, long long hi) -> long long {
    long long n = 0;
    std::string err;
    if (!lewam::cli::parse_int(a, value("N"), lo, hi, n, err)) {
      std::fprintf(stderr, "lewam-export: %s\n", err.c_str());
      std::exit(2);
    }
    return n;
  };
  auto real = [&](const char* what, double lo, double hi, double& out) {
    std::string err;
    if (!lewam::cli::parse_double(a, value(what), lo, hi, out, err)) {
      std::fprintf(stderr, "lewam-export: %s\n", err.c_str());
      std::exit(2);
    }
  };
  auto& opt = r.opt;
  if (a == "-h" || a == "--help") {
    usage(stdout);
    return 0;
  } else if (a == "-o" || a == "--output") {
    r.output = value("output file");
  } else if (a == "--dtype") {
    const std::string v = value("f32|bf16|int8");
    if (v == "f32") opt.dtype = WeightDtype::f32;
    else if (v == "bf16") opt.dtype = WeightDtype::bf16;
    else if (v == "int8") opt.dtype = WeightDtype::int8;
    else bad(v.c_str(), "f32, bf16 or int8");
  } else if (a == "--steps") {
    opt.steps = static_cast<uint32_t>(integer(1, 10000));
  } else if (a == "--shift") {
    double sh = 0;
    real("S", 1e-6, 1e6, sh);
    opt.shift = sh;
  } else if (a == "--action-mode") {
    const std::string v = value("absolute|delta");
    if (v == "absolute") opt.action_mode = lewam::ActionMode::absolute_joints;
    else if (v == "delta") opt.action_mode = lewam::ActionMode::delta_joints;
    else bad(v.c_str(), "absolute or delta");
  } else if (a == "--execute-steps") {
    opt.execute_steps = static_cast<uint32_t>(integer(1, 1000000));
  } else if (a == "--synthetic") {
    r.synthetic = value("full|tiny");
    if (r.synthetic != "full" && r.synthetic != "tiny") bad(r.synthetic.c_str(), "full or tiny");
  } else if (a == "--stats") {
    r.copt.stats = value("dataset_stats.json");
  } else if (a == "--encoder") {
    r.copt.encoder = value("I-JEPA folder");
  } else if (a == "--tasks") {
    r.copt.tasks = value("task_name_to_id.json");
  } else if (a == "--smooth") {
    opt.smooth = true;
  } else if (a == "--no-world-model") {
    opt.world_model = false;
  } else if (a == "--synthetic-outliers") {
    real("GAIN", 1.0, 1000.0, r.outliers);
  } else if (a == "--seed") {
    r.seed = static_cast<uint64_t>(integer(0, INT64_MAX));
  } else if (a == "--quiet") {
    opt.progress = false;
  } else if (!a.empty() && a[0] == '-') {
    std::fprintf(stderr, "lewam-export: unknown option %s\n", a.c_str());
    usage(stderr);
    return 2;
  } else if (r.input.empty()) {
    r.input = a;
  } else {
    std::fprintf(stderr, "lewam-export: unexpected argument %s\n", a.c_str());
    return 2;
  }
  return std::nullopt;
}

// The whole command line, then the combinations that cannot work. An exit code when the program ends here.
std::optional<int> parse(int argc, char** argv, Args& r) {
  r.opt.progress = true;
  for (int i = 1; i < argc; ++i)
    if (auto rc = parse_option(argc, argv, i, r)) return rc;
  if (r.output.empty() || (r.input.empty() == r.synthetic.empty())) {
    std::fprintf(stderr, "lewam-export: need -o MODEL.lwm and exactly one of CHECKPOINT_DIR or --synthetic\n");
    usage(stderr);
    return 2;
  }
  if (!r.synthetic.empty() && !r.copt.encoder.empty()) {
    std::fprintf(stderr, "lewam-export: --encoder applies to CHECKPOINT_DIR only\n");
    return 2;
  }
  if (r.opt.smooth && r.opt.dtype != lewam::WeightDtype::int8) {
    std::fprintf(stderr, "lewam-export: --smooth applies to --dtype int8 only\n");
    return 2;
  }
  return std::nullopt;
}

// The synthetic checkpoint (with the task names of --tasks), or the checkpoint folder.
lewam::Result<lewam::exporter::Checkpoint> load(const Args& r) {
  using namespace lewam::exporter;
  using R = lewam::Result<Checkpoint>;
  if (r.synthetic.empty()) return load_checkpoint_dir(r.input, r.copt);
  Checkpoint ck = make_synthetic_checkpoint(r.synthetic == "full" ? SyntheticKind::full : SyntheticKind::tiny, r.seed,
                                            static_cast<float>(r.outliers));
  if (!r.copt.tasks.empty())
    if (lewam::Status s = read_task_names(r.copt.tasks, ck.task_names); !s) return R(s);
  if (!r.copt.stats.empty())
    if (lewam::Status s = replace_stats(ck, r.copt.stats); !s) return R(s);
  return R(std::move(ck));
}

}  // namespace

int main(int argc, char** argv) {
  using namespace lewam;
  Args args;
  if (auto rc = parse(argc, argv, args)) return *rc;
  for (int sig : {SIGINT, SIGTERM, SIGHUP, SIGQUIT}) {
    struct sigaction sa {};
    sa.sa_handler = on_signal;
    sigemptyset(&sa.sa_mask);
    ::sigaction(sig, &sa, nullptr);
  }
  const auto t0 = std::chrono::steady_clock::now();
  auto ck = load(args);
  if (!ck) {
    std::fprintf(stderr, "lewam-export: %s\n", ck.message().c_str());
    return 1;
  }
  auto rep = exporter::export_model(*ck, args.output, args.opt);
  if (!rep) {
    std::fprintf(stderr, "lewam-export: %s\n", rep.message().c_str());
    return 1;
  }
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const auto& c = rep->config;
  std::fprintf(stderr,
               "lewam-export: wrote %s (%.3f GB, %s, %llu of %llu checkpoint parameters used, %u steps, shift %g) in "
               "%.1f s\n",
               args.output.c_str(), double(rep->file_bytes) / 1e9,
               c.weight_dtype == WeightDtype::bf16 ? "bf16" : c.weight_dtype == WeightDtype::int8 ? "int8" : "f32",
               static_cast<unsigned long long>(rep->parameters),
               static_cast<unsigned long long>(rep->checkpoint_parameters), c.schedule.steps, double(c.schedule.shift),
               s);
  return 0;
}
