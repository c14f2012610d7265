// lewam-export: upstream LeWAM checkpoint directory (or a synthetic model) → .lwm weight file.
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cerrno>
#include <cstdint>
#include <cstring>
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
      "                    [--steps N] [--shift S] -o MODEL.lwm\n"
      "CHECKPOINT_DIR is the upstream diffusers layout: model_index.json, predictor/{config.json,\n"
      "diffusion_pytorch_model.safetensors}, vision_encoder/{config.json,model.safetensors},\n"
      "scheduler/scheduler_config.json, stats/dataset_stats.json. A component's safetensors may be sharded\n"
      "(NAME.safetensors.index.json and its shards). --stats replaces stats/dataset_stats.json, --encoder\n"
      "vision_encoder/ (a transformers I-JEPA folder); --tasks stores the task names of a task_name_to_id.json\n"
      "in the file, so the tools and Python accept --task NAME as well as --task ID.\n"
      "--no-world-model: leave out the future.* tensors (for runtimes that predate the world model).\n",
      f);
}

// SIGINT/SIGTERM/SIGHUP/SIGQUIT during an export: delete the unfinished temporary next to -o, then die of the
// signal as before (a killed export once left its PATH.tmp behind).
void on_signal(int sig) {
  lewam::format::remove_unfinished_outputs();
  ::signal(sig, SIG_DFL);
  ::raise(sig);
}

}  // namespace

int main(int argc, char** argv) {
  using namespace lewam;
  using namespace lewam::exporter;
  std::string input, output, synthetic;
  uint64_t seed = 1;
  double outliers = 1.0;  // --synthetic-outliers: the synthetic encoder's LayerNorm-gain outlier channels
  ExportOptions opt;
  CheckpointOptions copt;
  opt.progress = true;
  for (int i = 1; i < argc; ++i) {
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
    if (a == "-h" || a == "--help") {
      usage(stdout);
      return 0;
    } else if (a == "-o" || a == "--output") {
      output = value("output file");
    } else if (a == "--dtype") {
      const std::string v = value("f32|bf16|int8");
      if (v == "f32") opt.dtype = WeightDtype::f32;
      else if (v == "bf16") opt.dtype = WeightDtype::bf16;
      else if (v == "int8") opt.dtype = WeightDtype::int8;
      else bad(v.c_str(), "f32, bf16 or int8");
    } else if (a == "--steps") {
      opt.steps = static_cast<uint32_t>(integer(1, 10000));
    } else if (a == "--shift") {
      double s = 0;
      std::string err;
      if (!lewam::cli::parse_double(a, value("S"), 1e-6, 1e6, s, err)) {
        std::fprintf(stderr, "lewam-export: %s\n", err.c_str());
        return 2;
      }
      opt.shift = s;
    } else if (a == "--action-mode") {
      const std::string v = value("absolute|delta");
      if (v == "absolute") opt.action_mode = ActionMode::absolute_joints;
      else if (v == "delta") opt.action_mode = ActionMode::delta_joints;
      else bad(v.c_str(), "absolute or delta");
    } else if (a == "--execute-steps") {
      opt.execute_steps = static_cast<uint32_t>(integer(1, 1000000));
    } else if (a == "--synthetic") {
      synthetic = value("full|tiny");
      if (synthetic != "full" && synthetic != "tiny") bad(synthetic.c_str(), "full or tiny");
    } else if (a == "--stats") {
      copt.stats = value("dataset_stats.json");
    } else if (a == "--encoder") {
      copt.encoder = value("I-JEPA folder");
    } else if (a == "--tasks") {
      copt.tasks = value("task_name_to_id.json");
    } else if (a == "--smooth") {
      opt.smooth = true;
    } else if (a == "--no-world-model") {
      opt.world_model = false;
    } else if (a == "--synthetic-outliers") {
      std::string err;
      if (!lewam::cli::parse_double(a, value("GAIN"), 1.0, 1000.0, outliers, err)) {
        std::fprintf(stderr, "lewam-export: %s\n", err.c_str());
        return 2;
      }
    } else if (a == "--seed") {
      seed = static_cast<uint64_t>(integer(0, INT64_MAX));
    } else if (a == "--quiet") {
      opt.progress = false;
    } else if (!a.empty() && a[0] == '-') {
      std::fprintf(stderr, "lewam-export: unknown option %s\n", a.c_str());
      usage(stderr);
      return 2;
    } else if (input.empty()) {
      input = a;
    } else {
      std::fprintf(stderr, "lewam-export: unexpected argument %s\n", a.c_str());
      return 2;
    }
  }
  if (output.empty() || (input.empty() == synthetic.empty())) {
    std::fprintf(stderr, "lewam-export: need -o MODEL.lwm and exactly one of CHECKPOINT_DIR or --synthetic\n");
    usage(stderr);
    return 2;
  }
  for (int sig : {SIGINT, SIGTERM, SIGHUP, SIGQUIT}) {
    struct sigaction sa {};
    sa.sa_handler = on_signal;
    sigemptyset(&sa.sa_mask);
    ::sigaction(sig, &sa, nullptr);
  }
  if (!synthetic.empty() && (!copt.stats.empty() || !copt.encoder.empty())) {
    std::fprintf(stderr, "lewam-export: --stats and --encoder apply to CHECKPOINT_DIR only\n");
    return 2;
  }
  if (opt.smooth && opt.dtype != WeightDtype::int8) {
    std::fprintf(stderr, "lewam-export: --smooth applies to --dtype int8 only\n");
    return 2;
  }
  const auto t0 = std::chrono::steady_clock::now();
  Checkpoint ck;
  if (!synthetic.empty()) {
    ck = make_synthetic_checkpoint(synthetic == "full" ? SyntheticKind::full : SyntheticKind::tiny, seed,
                                   static_cast<float>(outliers));
    if (!copt.tasks.empty())
      if (Status s = read_task_names(copt.tasks, ck.task_names); !s) {
        std::fprintf(stderr, "lewam-export: %s\n", s.message().c_str());
        return 1;
      }
  } else {
    auto r = load_checkpoint_dir(input, copt);
    if (!r) {
      std::fprintf(stderr, "lewam-export: %s\n", r.message().c_str());
      return 1;
    }
    ck = std::move(*r);
  }
  auto rep = export_model(ck, output, opt);
  if (!rep) {
    std::fprintf(stderr, "lewam-export: %s\n", rep.message().c_str());
    return 1;
  }
  const double s = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  const auto& c = rep->config;
  std::fprintf(stderr,
               "lewam-export: wrote %s (%.3f GB, %s, %llu of %llu checkpoint parameters used, %u steps, shift %g) in "
               "%.1f s\n",
               output.c_str(), double(rep->file_bytes) / 1e9, c.weight_dtype == WeightDtype::bf16 ? "bf16" : c.weight_dtype == WeightDtype::int8 ? "int8" : "f32",
               static_cast<unsigned long long>(rep->parameters),
               static_cast<unsigned long long>(rep->checkpoint_parameters), c.schedule.steps, double(c.schedule.shift),
               s);
  return 0;
}
