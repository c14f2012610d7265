// fuzz-checkpoint-config: one JSON document of an upstream checkpoint → exporter::build_config, with the other four
// documents taken from the synthetic tiny model (real upstream-layout configs), then what export_model does with an
// accepted config before it reads tensors: the reader's validate_config, the Euler schedule, the arena plan.
// Input: byte 0 picks the document (low 3 bits mod 5: model_index, predictor, vision_encoder, scheduler, stats) and
// the dtype (bit 3: bf16); the rest is the JSON text, parsed as read_json does (a malformed text is refused there).
// Invariants: no crash or exception escapes; a config build_config accepts passes validate_config (the exporter
// never writes a file the runtime refuses); an accepted schedule is finite, has steps + 1 sigmas ending at 0.
#include <cmath>
#include <nlohmann/json.hpp>
#include <string>

#include "fuzz_support.h"
#include "lewam/exporter/export.h"
#include "lewam/format/weight_file.h"
#include "backend.h"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace lewam::exporter;
  if (size < 1) return 0;
  static const Checkpoint base = [] {
    Checkpoint ck;
    synthetic_configs(SyntheticKind::tiny, 1, ck);
    return ck;
  }();
  Checkpoint ck;
  ck.model_index = base.model_index;
  ck.predictor = base.predictor;
  ck.encoder = base.encoder;
  ck.scheduler = base.scheduler;
  ck.stats = base.stats;
  ck.model_index_path = base.model_index_path;
  ck.predictor_path = base.predictor_path;
  ck.encoder_path = base.encoder_path;
  ck.scheduler_path = base.scheduler_path;
  ck.stats_path = base.stats_path;
  nlohmann::json* slots[5] = {&ck.model_index, &ck.predictor, &ck.encoder, &ck.scheduler, &ck.stats};
  nlohmann::json doc;
  try {
    doc = nlohmann::json::parse(data + 1, data + size);
  } catch (const std::exception&) {
    return 0;  // load_checkpoint_dir: "malformed JSON"
  }
  if (!doc.is_object()) return 0;  // load_checkpoint_dir: "expected a JSON object at top level"
  *slots[(data[0] & 7) % 5] = std::move(doc);

  ExportOptions opt;
  if (data[0] & 8) opt.dtype = lewam::WeightDtype::bf16;
  auto cfg = build_config(ck, opt);
  if (!cfg) {
    FUZZ_CHECK(!cfg.message().empty(), "a refused config must say why");
    return 0;
  }
  const lewam::Status valid = lewam::format::validate_config(*cfg);
  FUZZ_CHECK(valid.is_ok(), "build_config accepted a config the reader refuses: %s", valid.message().c_str());

  SchedulerParams sp;
  sp.num_train_timesteps = cfg->schedule.num_train_timesteps;
  if (ck.scheduler.contains("shift_terminal") && ck.scheduler["shift_terminal"].is_number() &&
      ck.scheduler["shift_terminal"].get<double>() != 0.0)
    sp.shift_terminal = ck.scheduler["shift_terminal"].get<double>();
  auto sched = flow_match_euler_schedule(cfg->schedule.steps, 1.0, sp);
  if (sched) {
    FUZZ_CHECK(sched->sigmas.size() == cfg->schedule.steps + 1 && sched->dt.size() == cfg->schedule.steps,
               "schedule sizes %zu/%zu for %u steps", sched->sigmas.size(), sched->dt.size(), cfg->schedule.steps);
    FUZZ_CHECK(sched->sigmas.back() == 0.0f, "terminal sigma %g", static_cast<double>(sched->sigmas.back()));
    for (float v : sched->sigmas) FUZZ_CHECK(std::isfinite(v), "non-finite sigma");
    for (float v : sched->dt) FUZZ_CHECK(std::isfinite(v), "non-finite dt");
  } else {
    FUZZ_CHECK(!sched.message().empty(), "a refused schedule must say why");
  }
  // Every logical buffer of the graph is sized from the config alone (must not trap on any accepted config).
  for (size_t b = 0; b < lewam::model::kBufCount; ++b)
    (void)lewam::model::buffer_floats(*cfg, static_cast<lewam::model::Buf>(b));
  return 0;
}
